"""A thread-safe holder of the newest simulator state.

A driver node with ``backend: sim`` subscribes to ``/sim/state`` and puts every state into a
``StateFeed`` (:func:`subscribe_state_feed`); the sim backend (which never sees the node) reads
it. This keeps backends free of
ROS, as on hardware.
"""
from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from inflasense_common.contract import qos

from .state import SimState


class StateFeed:
    """Newest :class:`SimState`, with a condition to wait for the next one."""

    def __init__(self, history: int = 256) -> None:
        self._cond = threading.Condition()
        self._state: SimState | None = None
        self._seq = 0
        # the last few states, for a reader that must see every one (mocap at the sim's rate)
        self._hist: deque[tuple[int, SimState]] = deque(maxlen=history)
        self._listeners: list[Callable[[], None]] = []

    def add_listener(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` after each :meth:`put_many` (in the putting thread, the executor's)."""
        self._listeners.append(fn)

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest state, None before the first."""
        with self._cond:
            return None if self._state is None else self._state.t_ns

    def put(self, state: SimState) -> None:
        self.put_many((state,))

    def put_many(self, states: Sequence[SimState]) -> None:
        """Add consecutive states (oldest first) and wake the readers once."""
        if not states:
            return
        with self._cond:
            for state in states:
                self._seq += 1
                self._hist.append((self._seq, state))
            self._state = states[-1]
            self._cond.notify_all()
        for fn in self._listeners:
            fn()

    def wait_next(self, after_seq: int, timeout_s: float) -> tuple[int, SimState | None]:
        """Block until a state newer than ``after_seq`` arrives (or timeout): (seq, state)."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > after_seq, timeout=timeout_s)
            return self._seq, self._state

    def wait_since(self, after_seq: int, timeout_s: float) -> list[tuple[int, SimState]]:
        """Every kept state newer than ``after_seq``, oldest first, waiting up to ``timeout_s``
        for one to arrive ([] on timeout); states older than the history are lost."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > after_seq, timeout=timeout_s)
            return [(q, s) for q, s in self._hist if q > after_seq]


def subscribe_state_feed(node: Any,
                         on_bad_state: Callable[[str], None] | None = None) -> StateFeed:
    """A :class:`StateFeed` that ``node`` fills with every state of every /sim/state message.

    Args:
        node: the rclpy node of the driver whose sim backend reads the feed.
        on_bad_state: called with a reason for a /sim/state message that is no state vector.
    """
    from std_msgs.msg import Float64MultiArray

    feed = StateFeed()

    def on_state(msg: Any) -> None:
        try:
            feed.put_many(SimState.batch_from_array(msg.data))
        except ValueError as exc:
            if on_bad_state is not None:
                on_bad_state(f'/sim/state: {exc}')
    node.create_subscription(Float64MultiArray, '/sim/state', on_state, qos('/sim/state'))
    return feed


class FedBySimState:
    """Mixin of the sim backends: built by ``create_backend`` with a feed of /sim/state.

    ``inflasense_common.backend.create_backend`` calls :meth:`for_node`, which subscribes the
    node and passes the feed as ``feed=``; the backend itself never sees the node.
    """

    @classmethod
    def for_node(cls, node: Any, cfg: Any,
                 on_bad_state: Callable[[str], None] | None = None) -> Any:
        return cls(cfg, feed=subscribe_state_feed(node, on_bad_state))
