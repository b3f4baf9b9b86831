"""The simulator's true state, shared by the plant, the sensor models and the sim backends.

``sim_node`` publishes it on ``/sim/state`` (std_msgs/Float64MultiArray, layout label
``STATE_LABEL``): every 200 Hz state, several consecutive ones per message (oldest first; data is k
whole state vectors), so the sim backends of camera_node, tof_node, mocap_node and pressure_node
render and measure exactly the states the plant went through. All lengths in metres, angles in
radians, in the frame ``inflasense_base`` (origin on the actuator axis directly above the lens, z
up).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import faults as _faults
from . import nuisance as _nuisance

N_BELLOWS = 4
STATE_LABEL = 'inflasense_sim_state_v4'
_LAYER_FIELDS = 5   # x, y, z, tilt_x, tilt_y
#: states per /sim/state message (sim_node's default ``state_batch``; generate writes the same)
STATE_BATCH = 2
#: the nuisance vector: N_BELLOWS sheets of ``nuisance.SHEET_FIELDS`` values, then the rig's
#: from RIG_AT (offsets ``nuisance.SEAT_DX`` ... ``nuisance.LID_PRESS``), then the fault block
#: from FAULT_AT (offsets ``faults.FAULT_ON`` ... ``faults.SHIFT_TILT_Y``)
RIG_AT = _nuisance.rig_at(N_BELLOWS)
FAULT_AT = _nuisance.size(N_BELLOWS)
NUISANCE_LEN = FAULT_AT + _faults.FAULT_FIELDS
#: values of one state vector: t_s, p_gauge, the layers, poi (3), quat (4), the nuisances
STATE_LEN = 2 + N_BELLOWS * _LAYER_FIELDS + 7 + NUISANCE_LEN


@dataclass(frozen=True)
class LayerPose:
    """Pose of the fabric layer the camera sees at the top of one bellow.

    ``x, y, z``: centre of the layer's circular cut-out (m); ``tilt_x, tilt_y``: rotation of the
    layer about the base x and y axes (rad). Layer 0 is the first bellow above the lens; the last
    layer is the closed top lid (no cut-out), carrying the reflective tape of the ToF sensor on
    the inside and the mocap marker frame on the outside.
    """

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    tilt_x: float = 0.0
    tilt_y: float = 0.0


@dataclass(frozen=True)
class SimState:
    """One instant of the plant.

    Attributes:
        t_ns: simulation time (int ns).
        p_gauge_pa: actuator gauge pressure (Pa).
        layers: N_BELLOWS layer poses, bottom to top.
        poi: point of interest (centre of the marker frame above the top lid), (x, y, z) in m.
        quat: orientation of the top lid (x, y, z, w).
        nuisance: what else the camera sees of the rig (:mod:`inflasense_sim.nuisance`: the
            fabric's folds, the grip's twist, the camera's seat, the LED level; then the fault
            block of :mod:`inflasense_sim.faults`); zeros: none.
    """

    t_ns: int = 0
    p_gauge_pa: float = 0.0
    layers: tuple[LayerPose, ...] = field(default_factory=lambda: tuple(
        LayerPose(z=0.01 * (i + 1)) for i in range(N_BELLOWS)))
    poi: tuple[float, float, float] = (0.0, 0.0, 0.05)
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    nuisance: tuple[float, ...] = (0.0,) * NUISANCE_LEN

    def to_array(self) -> np.ndarray:
        """Flat float64 vector: [t_s, p_gauge, layers (5 each), poi (3), quat (4), nuisance]."""
        vals = [self.t_ns * 1e-9, self.p_gauge_pa]
        for lay in self.layers:
            vals += [lay.x, lay.y, lay.z, lay.tilt_x, lay.tilt_y]
        vals += list(self.poi) + list(self.quat)
        nu = list(self.nuisance)
        if len(nu) != NUISANCE_LEN:
            raise ValueError(f'nuisance vector must have {NUISANCE_LEN} values, got {len(nu)}')
        return np.asarray(vals + nu, dtype=np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray | list[float], t_ns: int | None = None) -> SimState:
        """Inverse of :meth:`to_array` (``t_ns`` overrides the stored time when given)."""
        a = np.asarray(a, dtype=np.float64)
        n = STATE_LEN
        if a.shape != (n,):
            raise ValueError(f'sim state vector must have {n} values, got {a.shape}')
        layers = tuple(LayerPose(*map(float, a[2 + i * 5: 7 + i * 5])) for i in range(N_BELLOWS))
        k = 2 + N_BELLOWS * _LAYER_FIELDS
        # t_s as float64 near 1.7e9 s (wall time) keeps ~0.2 us: round to whole us, so that the
        # plant's ms-aligned stamps come back exactly and match /sim/pose to the ns
        return cls(t_ns=int(round(a[0] * 1e6)) * 1000 if t_ns is None else int(t_ns),
                   p_gauge_pa=float(a[1]), layers=layers,
                   poi=(float(a[k]), float(a[k + 1]), float(a[k + 2])),
                   quat=tuple(float(v) for v in a[k + 3: k + 7]),  # type: ignore[arg-type]
                   nuisance=tuple(float(v) for v in a[k + 7:]))

    @classmethod
    def batch_from_array(cls, a: np.ndarray | list[float]) -> list[SimState]:
        """The states of a /sim/state vector: k >= 1 whole state vectors, oldest first."""
        a = np.asarray(a, dtype=np.float64)
        n = STATE_LEN
        if a.ndim != 1 or a.size == 0 or a.size % n:
            raise ValueError(f'sim state vector must hold k x {n} values, got {a.shape}')
        return [cls.from_array(a[i:i + n]) for i in range(0, a.size, n)]

    @property
    def elongation_m(self) -> float:
        """z of the point of interest (m)."""
        return self.poi[2]
