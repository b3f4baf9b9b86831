"""tof_node backend ``sim``: the VL6180X model measuring the simulator's newest state."""
from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from inflasense_sim.feed import FedBySimState, StateFeed
from inflasense_sim.state import SimState
from inflasense_sim.tof_model import TofModel, TofParams
from inflasense_tof.backends import RangeReading


class SimTof(FedBySimState):
    """Single shots of :class:`~inflasense_sim.tof_model.TofModel` on the states of ``feed``.

    Each :meth:`read` waits for a state newer than the last one measured, measures it and
    returns after the measurement's own duration (pre-calibration + convergence), as a real
    single shot would; the stamp is the instant of the state measured. In lockstep (the node on
    sim time) it measures the first state at or after each multiple of 1 / ``rate_hz`` in sim
    time instead, every one of them, and returns at once.

    Args:
        cfg: the node's config (reads ``seed`` and ``max_convergence_ms``).
        feed: where the node puts every /sim/state.
        seed: overrides ``cfg.seed``.
    """

    def __init__(self, cfg: Any = None, feed: StateFeed | None = None,
                 seed: int | None = None, lockstep: bool = False) -> None:
        self._feed = feed if feed is not None else StateFeed()
        seed = int(getattr(cfg, 'seed', 0) if seed is None else seed)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 0x70F]))
        conv = float(getattr(cfg, 'max_convergence_ms', 49.0))
        self._model = TofModel(TofParams(max_convergence_ms=conv))
        self._seq = 0
        self.lockstep = bool(lockstep)
        self._period_ns = int(round(1e9 / float(getattr(cfg, 'rate_hz', 50.0))))
        self._next_due: int | None = None
        self._queue: deque[SimState] = deque()
        self._reads = 0
        self._timeouts = 0
        self._open = False

    @classmethod
    def for_node(cls, node: Any, cfg: Any, on_bad_state: Any = None) -> SimTof:
        from inflasense_common.lockstep import sim_time_active
        from inflasense_sim.feed import subscribe_state_feed
        return cls(cfg, feed=subscribe_state_feed(node, on_bad_state),
                   lockstep=sim_time_active(node))

    def open(self) -> None:
        self._open = True

    def _read_lockstep(self, timeout_s: float) -> RangeReading | None:
        if not self._queue:
            got = self._feed.wait_since(self._seq, timeout_s)
            if not got:
                self._timeouts += 1
                return None
            self._seq = got[-1][0]
            for _, state in got:
                if self._next_due is None:
                    self._next_due = state.t_ns
                if state.t_ns >= self._next_due:
                    self._queue.append(state)
                    self._next_due += self._period_ns
            if not self._queue:
                return None
        state = self._queue.popleft()
        m = self._model.measure(state, self._rng)
        self._reads += 1
        return RangeReading(m.range_mm, m.status, state.t_ns)

    def read(self, timeout_s: float) -> RangeReading | None:
        if self.lockstep:
            return self._read_lockstep(timeout_s)
        t_end = time.monotonic() + timeout_s
        seq, state = self._feed.wait_next(self._seq, timeout_s)
        if state is None or seq == self._seq:
            self._timeouts += 1
            return None
        self._seq = seq
        m = self._model.measure(state, self._rng)
        # the result exists only after the sensor has converged
        time.sleep(max(0.0, min(m.duration_s, t_end - time.monotonic())))
        self._reads += 1
        return RangeReading(m.range_mm, m.status, state.t_ns)

    def close(self) -> None:
        self._open = False

    def status(self) -> dict[str, object]:
        return {'device': 'sim VL6180X', 'connected': self._open, 'reads': self._reads,
                'waits_without_state': self._timeouts}

    def __enter__(self) -> SimTof:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
