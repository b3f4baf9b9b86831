"""mocap_node backend ``sim``: the Vicon model tracking the simulator's newest state."""
from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from inflasense_mocap_bridge.backends import MocapSample
from inflasense_sim.feed import FedBySimState, StateFeed
from inflasense_sim.mocap_model import SHAPE_STREAM, MocapModel, MocapParams
from inflasense_sim.state import SimState


class SimMocap(FedBySimState):
    """Frames of :class:`~inflasense_sim.mocap_model.MocapModel` at up to ``rate_hz``.

    Each :meth:`read` takes the next state of ``feed`` (every one the feed kept) at least one
    frame period after the last frame, measures it (mocap world frame: identity to
    ``inflasense_base`` unless ``world_origin_m``/``world_quat_xyzw`` say otherwise) and returns
    it at once, with every fabric layer measured too (the sample's ``shape``, base up, lid
    last); the stamp is the state's instant (a latency-compensated stamp, as the Vicon
    backend gives with GetLatencyTotal). The system latency is not waited out: the
    /sim/state transport delay stands in for it.

    Args:
        cfg: the node's config (reads ``seed``; optional ``sim_rate_hz``).
        feed: where the node puts every /sim/state.
        seed: overrides ``cfg.seed``.
        params: model constants (default: the Vicon figures of docs/simulator.md).
    """

    def __init__(self, cfg: Any = None, feed: StateFeed | None = None,
                 seed: int | None = None, params: MocapParams | None = None) -> None:
        self._feed = feed if feed is not None else StateFeed()
        seed = int(getattr(cfg, 'seed', 0) if seed is None else seed)
        self._model = MocapModel(params, seed=seed)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF1C0]))
        # the layers' jitter from a stream of its own: the marker frame's draws stay as they are
        self._shape_rng = np.random.default_rng(np.random.SeedSequence([seed, SHAPE_STREAM]))
        self._period_ns = int(1e9 / float(getattr(cfg, 'sim_rate_hz', self._model.p.rate_hz)))
        self._seq = 0
        self._last_ns: int | None = None
        self._frame = 0
        self._queue: deque[SimState] = deque()
        self._open = False

    def open(self) -> None:
        self._open = True

    def read(self, timeout_s: float) -> MocapSample | None:
        t_end = time.monotonic() + timeout_s
        while not self._queue:
            left = t_end - time.monotonic()
            if left <= 0.0:
                return None
            got = self._feed.wait_since(self._seq, left)
            if not got:
                return None
            self._seq = got[-1][0]
            # the cameras run on their own clock: one state per frame period, none skipped
            # when the sim delivered several at once
            for _, state in got:
                if self._last_ns is None or state.t_ns - self._last_ns >= self._period_ns * 0.9:
                    self._queue.append(state)
                    self._last_ns = state.t_ns
        state = self._queue.popleft()
        pos, quat = self._model.measure(state, self._rng)
        shape = self._model.measure_shape(state, self._shape_rng)
        self._frame += 1
        return MocapSample(pos, quat, state.t_ns, False, self._frame, shape)

    def close(self) -> None:
        self._open = False

    def status(self) -> dict[str, object]:
        return {'device': 'sim Vicon', 'connected': self._open, 'frame': self._frame}

    def __enter__(self) -> SimMocap:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
