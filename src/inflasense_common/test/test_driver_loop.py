"""DriverReadLoop's rule for a publish that fails: quiet during a shutdown, raised otherwise."""
from __future__ import annotations

import threading
import time

from inflasense_common.driver import DriverReadLoop


class _Context:
    def __init__(self, ok_for_s: float | None) -> None:
        self.t_fail: float | None = None
        self.ok_for_s = ok_for_s

    def ok(self) -> bool:
        if self.ok_for_s is None or self.t_fail is None:
            return True
        return time.monotonic() - self.t_fail < self.ok_for_s


class _Node:
    def __init__(self, ctx: _Context) -> None:
        self.context = ctx


class _Backend:
    def read(self, timeout_s: float) -> int:
        time.sleep(0.001)
        return 1

    def status(self) -> dict:
        return {}

    def close(self) -> None:
        pass


class _FailingPublisher:
    def __init__(self, ctx: _Context) -> None:
        self.ctx = ctx

    def publish(self, msg: object) -> None:
        self.ctx.t_fail = time.monotonic()
        raise RuntimeError('Unable to convert call argument')


def _run(ctx: _Context) -> list[BaseException]:
    errors: list[BaseException] = []
    old = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        loop = DriverReadLoop(_Node(ctx), _Backend(), _FailingPublisher(ctx), lambda i: i,
                              name='test_read')
        loop.start()
        loop._thread.join(5.0)
        assert not loop._thread.is_alive()
    finally:
        threading.excepthook = old
    return errors


def test_a_publish_failing_on_a_shut_down_context_ends_the_thread_quietly():
    # run_node shuts the context down only after the node is closed: a context that reads shut
    # down at the failure was shut down from elsewhere
    assert _run(_Context(ok_for_s=0.0)) == []


def test_a_publish_failing_without_a_shutdown_is_raised():
    errors = _run(_Context(ok_for_s=None))
    assert len(errors) == 1 and 'Unable to convert' in str(errors[0])


def test_the_device_error_shows_while_it_lasts_then_the_loop_error():
    backend = _Backend()
    status = {'last_error': 'VL6180X RESULT__INTERRUPT_STATUS_GPIO (0x04F) did not signal'}
    backend.status = lambda: dict(status)
    loop = DriverReadLoop(_Node(_Context(None)), backend, _FailingPublisher(_Context(None)),
                          lambda i: i, name='test_read')
    loop.report('bad /sim/state: 3 values')        # the loop's own, earlier
    assert '0x04F' in loop.values()[1]['last_error']
    status['last_error'] = ''                        # the device's next good data cleared it
    assert loop.values()[1]['last_error'] == 'bad /sim/state: 3 values'
