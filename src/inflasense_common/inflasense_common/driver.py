"""The read thread of a driver node: backend reads in, messages out, faults reported.

tof_node and mocap_node read a blocking backend (a VL6180X single shot, a Vicon frame, the sim's
state feed) in a thread of their own, so that the executor stays free for /diagnostics and, with
``backend: sim``, for /sim/state. A backend that raises does not kill the driver: the error is
kept for /diagnostics and the read is retried.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from .diagnostics import RateCounter


class DriverReadLoop:
    """``backend.read(timeout_s)`` in a loop, each item turned into a message and published.

    Args:
        node: the driver node (its context tells a shutdown from a publishing fault).
        backend: anything with ``read(timeout_s) -> item | None``, ``status() -> dict`` and
            ``close()``.
        publisher: where the messages go.
        to_msg: item -> message, or None for an item that publishes nothing (an occluded frame).
        name: the thread's name.
        period_s: > 0 paces the reads at this period (a sensor polled at its rate); not on sim
            time, where the backend picks the instants it measures.
        lockstep: a :class:`~inflasense_common.lockstep.LockstepReporter` told the stamp of every
            item read (its ``stamp_ns``), published or not.
    """

    def __init__(self, node: Any, backend: Any, publisher: Any,
                 to_msg: Callable[[Any], Any | None], *, name: str,
                 period_s: float = 0.0, lockstep: Any = None) -> None:
        self.node, self.backend, self.publisher, self.to_msg = node, backend, publisher, to_msg
        self.lockstep = lockstep
        active = lockstep is not None and lockstep.active
        self.period_s = 0.0 if active else float(period_s)
        self.rate = RateCounter()
        self.last_error = ''
        self._running = True
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def report(self, reason: str) -> None:
        """Keep ``reason`` as the last error /diagnostics shows (a bad /sim/state, say)."""
        self.last_error = reason

    def _loop(self) -> None:
        period = self.period_s
        next_t = time.monotonic()
        while self._running:
            try:
                item = self.backend.read(timeout_s=0.2)
            except Exception as exc:  # a backend fault must not kill the driver: report it
                self.last_error = f'{type(exc).__name__}: {exc}'
                time.sleep(0.1)
                continue
            if item is None:
                continue
            msg = self.to_msg(item)
            if msg is not None and self._running:
                try:
                    self.publisher.publish(msg)
                except Exception:  # the context shut down from elsewhere: leave quietly
                    if self._running and self.node.context.ok():
                        raise
                    return
                self.rate.tick()
            if self.lockstep is not None:
                self.lockstep.done(item.stamp_ns)
            if period > 0.0:
                next_t = max(next_t + period, time.monotonic() - period)
                time.sleep(max(0.0, next_t - time.monotonic()))

    def values(self, **extra: Any) -> tuple[float, dict[str, Any]]:
        """(rate in Hz, the diagnostics values: rate, count, ``extra``, backend status, error).

        ``last_error`` is the backend's while it reports one, else the loop's own last error.
        """
        rate = self.rate.rate_hz()
        values: dict[str, Any] = {'rate_hz': f'{rate:.1f}', 'published': self.rate.total, **extra}
        values.update(self.backend.status())
        # the device's own error while it has one (it is cleared by the device's next good
        # data); otherwise the loop's last (a rejected /sim/state, a backend exception)
        if self.last_error and not values.get('last_error'):
            values['last_error'] = self.last_error
        return rate, values

    def stop(self) -> None:
        """End the thread (within a read timeout) and close the backend."""
        self._running = False
        if self._thread.is_alive():
            self._thread.join(1.0)
        self.backend.close()


def pop_within(cond: threading.Condition, buf: Any, timeout_s: float,
               stop: threading.Event, *, notify: bool = False) -> Any | None:
    """The oldest item of ``buf`` (a deque guarded by ``cond``, which the caller holds).

    Waits up to ``timeout_s`` for one; None on timeout or once ``stop`` is set. ``notify``
    wakes the producer side after taking (a file reader waiting for room in the buffer).
    """
    deadline = time.monotonic() + timeout_s
    while not buf:
        left = deadline - time.monotonic()
        if left <= 0 or stop.is_set():
            return None
        cond.wait(left)
    item = buf.popleft()
    if notify:
        cond.notify_all()
    return item
