"""The Vicon motion-capture system (T40-S cameras, 200 Hz) as a measurement model.

Pure library (no ROS). It measures the point of interest (the centre of the marker frame on the
grip) and the lid's orientation, in the mocap system's own world frame, with the errors the
datasheet-level figures give: a static error of 0.15 mm mean absolute (a per-session bias of the
reconstructed marker-frame centre, fixed for a seed) [S], frame-to-frame variability below
0.025 mm (white jitter) [S], and an end-to-end latency of ~6.5 ms [S: comparable 200 Hz system,
6-7 ms]. The world frame is ``inflasense_base`` moved by ``world_from_base`` (default identity,
so mocap_node's default transform maps it back exactly).

It measures every fabric layer too (:meth:`MocapModel.measure_shape`, /mocap/shape): on the rig
each ring carries a small rigid marker set of its own (docs/hardware.md), tracked like the marker
frame, so each layer gets the same figures: a static bias of its own (one per layer, fixed for a
seed) and the same jitter. A layer's true pose (:func:`true_shape`) is the centre of its cut-out
(the lid's centre for the last) with the orientation of its tilts; the lid's is ``SimState.quat``,
which carries the grip's twist.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plant import _quat_from_tilts  # the plant's own: a ring's orientation built as the lid's
from .state import N_BELLOWS, SimState

RATE_HZ = 200.0                   # [S] Vicon T40-S as used in the paper
#: seed-sequence key of the layers' jitter stream (the sim backend's and generate's)
SHAPE_STREAM = 0x5A9E


@dataclass(frozen=True)
class MocapParams:
    """Constants of the mocap model (SI units)."""

    rate_hz: float = RATE_HZ
    static_mae_m: float = 0.15e-3   # [S] static mean absolute error
    jitter_m: float = 0.02e-3       # [S] variability < 0.025 mm
    jitter_rad: float = 0.0003      # [A] orientation jitter of a 3-marker frame ~40 mm wide
    latency_s: float = 0.0065       # [S] 6-7 ms end to end
    world_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)   # base origin in the world
    world_quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # base in world


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotate(q: tuple[float, ...], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return r @ v


#: one pose: position (m), orientation (x, y, z, w)
Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]


def true_shape(state: SimState) -> tuple[Pose, ...]:
    """The true pose of every layer of ``state`` in ``inflasense_base``, base up, lid last.

    A ring's orientation is that of its tilts (as the plant builds the lid's); the lid's is
    ``state.quat``, which includes the grip's twist about the lid's axis.
    """
    out: list[Pose] = []
    last = len(state.layers) - 1
    for i, lay in enumerate(state.layers):
        quat = state.quat if i == last else _quat_from_tilts(lay.tilt_x, lay.tilt_y)
        out.append(((lay.x, lay.y, lay.z), tuple(float(c) for c in quat)))  # type: ignore[arg-type]
    return tuple(out)


class MocapModel:
    """Vicon frames of the marker frame on a :class:`SimState`.

    Args:
        params: model constants.
        seed: fixes the session's static bias.
    """

    def __init__(self, params: MocapParams | None = None, seed: int = 0) -> None:
        self.p = params or MocapParams()
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7C0]))
        # a bias vector whose components have mean |.| = static MAE (half-normal mean
        # sigma*sqrt(2/pi) = MAE)
        self.bias_m = rng.normal(0.0, self.p.static_mae_m * math.sqrt(math.pi / 2), 3)
        # the layers' marker sets: a bias of their own each, from a stream of their own (the
        # marker frame's bias above stays what it was for the seed)
        layer_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7C1]))
        self.layer_bias_m = layer_rng.normal(
            0.0, self.p.static_mae_m * math.sqrt(math.pi / 2), (N_BELLOWS, 3))

    def _observe(self, position: tuple[float, ...], quat: tuple[float, ...], bias: np.ndarray,
                 rng: np.random.Generator) -> Pose:
        """One rigid marker set at ``position``, ``quat`` (base frame), seen in the mocap world."""
        p = self.p
        pos = np.asarray(position, dtype=float) + bias + rng.normal(0.0, p.jitter_m, 3)
        dq = rng.normal(0.0, p.jitter_rad / 2.0, 3)
        q = _quat_mul(quat, (float(dq[0]), float(dq[1]), float(dq[2]), 1.0))
        n = math.sqrt(sum(c * c for c in q))
        q = tuple(c / n for c in q)
        world = _rotate(p.world_quat_xyzw, pos) + np.asarray(p.world_origin_m)
        qw = _quat_mul(p.world_quat_xyzw, q)
        return (float(world[0]), float(world[1]), float(world[2])), qw

    def measure(self, state: SimState, rng: np.random.Generator) -> Pose:
        """(position (m), orientation (x, y, z, w)) of the marker frame in the mocap world."""
        return self._observe(state.poi, state.quat, self.bias_m, rng)

    def measure_shape(self, state: SimState, rng: np.random.Generator) -> tuple[Pose, ...]:
        """The pose of every layer (:func:`true_shape`) in the mocap world, base up, lid last.

        Draws from ``rng`` only: give it a stream of its own to leave the marker frame's
        measurements as they are without the layers.
        """
        return tuple(self._observe(pos, quat, self.layer_bias_m[i], rng)
                     for i, (pos, quat) in enumerate(true_shape(state)))


__all__ = ['MocapModel', 'MocapParams', 'Pose', 'RATE_HZ', 'SHAPE_STREAM', 'true_shape']
