"""A small /diagnostics publisher every node uses at 1 Hz: rate, drops and backend status."""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

OK, WARN, ERROR, STALE = 0, 1, 2, 3


class RateCounter:
    """Counts events and reports their rate over the last report period."""

    def __init__(self) -> None:
        self.total = 0
        self._last_total = 0
        self._last_t = time.monotonic()

    def tick(self, n: int = 1) -> None:
        self.total += n

    def rate_hz(self) -> float:
        now = time.monotonic()
        dt = max(now - self._last_t, 1e-9)
        rate = (self.total - self._last_total) / dt
        self._last_total, self._last_t = self.total, now
        return rate


def stream_status(rate: RateCounter, rejected: int, last_error: str,
                  **values: Any) -> tuple[int, str, dict[str, Any]]:
    """Status of a node that turns every input message into one output (features, estimator).

    OK until it rejects an input, WARN once it has, ERROR while it has rejected every input so
    far; the message is the last rejection's reason.
    """
    level = OK if not rejected else (ERROR if not rate.total else WARN)
    return level, last_error or 'ok', {
        'rate_hz': round(rate.rate_hz(), 2), 'published': rate.total, 'rejected': rejected,
        **values}


class Diagnostics:
    """Publishes one DiagnosticStatus of ``node`` on /diagnostics every ``period_s`` (wall time;
    the header stamp is the node's clock).

    ``status_fn`` returns ``(level, message, {key: value})``; values are turned into strings.
    """

    def __init__(self, node: Any, status_fn: Callable[[], tuple[int, str, dict[str, Any]]],
                 period_s: float = 1.0, hardware_id: str = '') -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from .contract import qos
        self._node = node
        self._fn = status_fn
        self._hw = hardware_id
        from rclpy.clock import Clock, ClockType
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos('/diagnostics'))
        # on the steady clock: a node on sim time reports while the simulation waits, too
        self._timer = node.create_timer(period_s, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        level, message, values = self._fn()
        st = DiagnosticStatus(level=bytes([level]), name=self._node.get_fully_qualified_name(),
                              message=message, hardware_id=self._hw)
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(arr)
