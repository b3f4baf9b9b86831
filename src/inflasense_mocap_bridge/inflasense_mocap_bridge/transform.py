"""The static transform from the mocap world to ``inflasense_base``, and how it is set (no ROS).

Frames: the Vicon world W; ``inflasense_base`` B, origin on the actuator axis directly above the
camera lens, z up along the axis (docs/architecture.md, the paper's frame I). The tracked Vicon
subject has its origin at the point of interest (POI) of the actuator's top, whose position in B
is the paper's r = (x, y, z). The transform is stored as the pose of B in W: ``translation_m``
(B's origin in W) and ``quaternion_xyzw`` (B's orientation in W), so that
``p_W = R p_B + t`` and ``p_B = R^T (p_W - t)``.

Setting it from the collapsed pose (:meth:`WorldToBase.from_collapsed`): with the actuator
vented and fully collapsed, the POI sits on the axis at a height h0 above the lens that is
measured once by hand (``collapsed_height_m``). The axis is taken as the subject's z axis at
that moment (``align='subject'``: the top plate is perpendicular to the axis; B's x and y then
follow the subject's) or as the world's z axis (``align='world'``: an actuator mounted upright,
B's axes parallel to W's). Then R is that orientation and ``t = p_collapsed - R (0, 0, h0)``:
the collapsed POI maps to (0, 0, h0), and z in B is the lens-to-POI height.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .backends import MocapSample


@dataclass(frozen=True)
class WorldToBase:
    """Pose of ``inflasense_base`` in the mocap world (m, quaternion x, y, z, w)."""

    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        q = np.asarray(self.quaternion_xyzw, float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise ValueError(f'base quaternion must be 4 finite numbers, not all 0: '
                             f'{self.quaternion_xyzw!r}')
        if len(self.translation_m) != 3 or not all(map(math.isfinite, self.translation_m)):
            raise ValueError(f'base origin must be 3 finite numbers: {self.translation_m!r}')

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.quaternion_xyzw)

    def point(self, p_world: Iterable[float]) -> tuple[float, float, float]:
        """A world point (m) in ``inflasense_base``."""
        p = self.rotation.inv().apply(np.asarray(list(p_world), float) - self.translation_m)
        return (float(p[0]), float(p[1]), float(p[2]))

    def orientation(self, q_world_xyzw: Iterable[float]) -> tuple[float, float, float, float]:
        """A world orientation (x, y, z, w) in ``inflasense_base``; NaN stays NaN."""
        q = np.asarray(list(q_world_xyzw), float)
        if not np.all(np.isfinite(q)):
            return (math.nan,) * 4  # type: ignore[return-value]
        r = (self.rotation.inv() * Rotation.from_quat(q)).as_quat()
        return (float(r[0]), float(r[1]), float(r[2]), float(r[3]))

    def apply(self, sample: MocapSample) -> MocapSample:
        """The sample in ``inflasense_base``, its layers' poses too (stamp, occlusion and frame
        number kept)."""
        shape = sample.shape
        if shape is not None:
            shape = tuple((self.point(p), self.orientation(q)) for p, q in shape)
        return sample._replace(position=self.point(sample.position),
                               orientation=self.orientation(sample.orientation), shape=shape)

    @classmethod
    def from_collapsed(cls, position_m: Iterable[float], orientation_xyzw: Iterable[float],
                       collapsed_height_m: float, align: str = 'subject') -> WorldToBase:
        """The transform that puts the collapsed POI at (0, 0, ``collapsed_height_m``).

        Args:
            position_m: the POI in the world with the actuator collapsed (m).
            orientation_xyzw: the subject's orientation then (used when ``align='subject'``).
            collapsed_height_m: lens-to-POI height of the collapsed actuator (m, >= 0).
            align: 'subject' (axis = the subject's z) or 'world' (axis = the world's z).
        """
        if align not in ('subject', 'world'):
            raise ValueError(f"align must be 'subject' or 'world', got {align!r}")
        if not collapsed_height_m >= 0:
            raise ValueError(f'collapsed height must be >= 0 m, got {collapsed_height_m}')
        rot = (Rotation.from_quat(list(orientation_xyzw)) if align == 'subject'
               else Rotation.identity())
        t = np.asarray(list(position_m), float) - rot.apply([0.0, 0.0, collapsed_height_m])
        q = rot.as_quat()
        return cls(tuple(float(v) for v in t),  # type: ignore[arg-type]
                   tuple(float(v) for v in q))  # type: ignore[arg-type]

    def to_params(self) -> dict[str, list[float]]:
        """The mocap_node parameters that hold this transform."""
        return {'base_origin_m': [round(v, 6) for v in self.translation_m],
                'base_quat_xyzw': [round(v, 8) for v in self.quaternion_xyzw]}


def average_pose(samples: Iterable[MocapSample]) -> tuple[tuple[float, float, float],
                                                           tuple[float, float, float, float],
                                                           float]:
    """Mean position, mean orientation and position spread (m, RMS) of the unoccluded samples.

    Raises:
        ValueError: no unoccluded sample.
    """
    good = [s for s in samples if not s.occluded and all(map(math.isfinite, s.position))]
    if not good:
        raise ValueError('no unoccluded mocap sample to average')
    p = np.array([s.position for s in good], float)
    mean = p.mean(axis=0)
    spread = float(np.sqrt(((p - mean) ** 2).sum(axis=1).mean()))
    q = Rotation.from_quat(np.array([s.orientation for s in good], float)).mean().as_quat()
    return ((float(mean[0]), float(mean[1]), float(mean[2])),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])), spread)
