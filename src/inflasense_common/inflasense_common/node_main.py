"""The ``main()`` of every node: init, spin, clean exit on Ctrl-C, SIGTERM or external shutdown.

A signal never raises into the running code: :class:`StopSignals` takes it in a thread of its
own, runs the node's ``on_stop_signal()`` if it has one (an urgent safe action), and ends the
spin; then the executor is shut down, the node is closed and destroyed while the context is
still up, and only then is the context shut down. Exit status 0 for a stop by signal.

The middleware's part of the teardown (``destroy_node``, the context's shutdown) runs under a
watchdog: should it block (it holds the GIL, so no Python thread could act), the interpreter's
C-level ``faulthandler`` prints every thread's stack and ends the process with status 1 after
``TEARDOWN_TIMEOUT_S``: a report that names where it blocked, instead of a silent hang that only
SIGKILL ends. When the node had stopped as asked and closed without error (its safe state, its
files), what was cut short is the middleware's bookkeeping: :class:`TeardownReport` recognises
that report in the process's output, and ``inflasense launch`` logs it as a warning, not as a
failure. A node that raised prints its traceback before the teardown and exits with 1.
"""
from __future__ import annotations

import re
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from .errors import InflasenseError
from .process import StopSignals
from .ros_env import apply_localhost_default

#: the longest the middleware's teardown of a node may take (s) before the process ends
#: itself (under the launcher's 5 s to SIGTERM)
TEARDOWN_TIMEOUT_S = 4.0
#: the exit status of a process whose teardown watchdog fired (``faulthandler``'s)
TEARDOWN_TIMEOUT_STATUS = 1

_WATCHDOG_HEADER = re.compile(r'Timeout \(\d+:\d\d:\d\d(\.\d+)?\)!')
_TEARDOWN_FRAME = re.compile(
    r'inflasense_common[/\\]node_main\.py", line \d+ in _teardown_of_a_stopped_node$')


class TeardownReport:
    """Tells, from a node process's output lines, whether its teardown watchdog fired.

    The watchdog's report is ``faulthandler``'s: the header ``Timeout (0:00:04)!``, then each
    thread's stack. The teardown of a node that stopped as asked and closed without error runs
    through :func:`_teardown_of_a_stopped_node`; any other (a crash, a failed ``close()``) does
    not, and stays a failure. Feed every line (in order, stderr at least); :meth:`cut_short` then
    judges the exit status.
    """

    def __init__(self) -> None:
        self._header = False
        self.fired = False

    def feed(self, line: str) -> None:
        """One output line of the process, without its line end."""
        line = line.strip()
        if _WATCHDOG_HEADER.fullmatch(line):
            self._header = True
        elif self._header and _TEARDOWN_FRAME.search(line):
            self.fired = True

    def cut_short(self, returncode: int | None) -> bool:
        """Whether ``returncode`` is the watchdog's: the node had stopped, its middleware
        teardown overran and was cut short."""
        return self.fired and returncode == TEARDOWN_TIMEOUT_STATUS


def run_node(factory: Callable[..., Any], args: Sequence[str] | None = None,
             *, threads: int = 1) -> int:
    """Create the node with ``factory()`` and spin it until SIGINT/SIGTERM or shutdown.

    On a signal, the node's ``on_stop_signal()`` (if any) runs at once in the signal thread,
    the spin ends, then ``node.close()`` (if any) and ``destroy_node()`` run, then the context
    is shut down. A signal during ``factory()`` stops the node as soon as it is built.

    A configuration error (``InflasenseError``) raised while the node is built is printed as one
    line on stderr and gives exit status 2, with no traceback: the launcher reports it.

    Args:
        factory: builds the node (after ``rclpy.init``).
        args: command line (default ``sys.argv``), ``--ros-args`` included.
        threads: > 1 spins a MultiThreadedExecutor with that many threads.

    Returns:
        The process exit status.
    """
    import threading

    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future
    apply_localhost_default()
    done = Future()
    lock = threading.Lock()
    state: dict[str, Any] = {'node': None, 'signalled': False}

    def urgent(node: Any) -> None:
        """The node's urgent stop action (pressure_node: valves safe), if it has one."""
        action = getattr(node, 'on_stop_signal', None)
        if action is None:
            return
        try:
            action()
        except Exception as exc:  # the stop goes on; close() repeats the safe action
            print(f'[{getattr(node, "get_name", lambda: "node")()}] on stop signal: '
                  f'{type(exc).__name__}: {exc}', file=sys.stderr, flush=True)

    def on_signal(signum: int) -> None:
        # in the StopSignals thread: the node's urgent action once, then the spin ends by
        # itself; the context stays up until the node is closed
        with lock:
            first = not state['signalled']
            state['signalled'] = True
            node = state['node']
        if first and node is not None:
            urgent(node)
        if not done.done():
            done.set_result(signum)

    signals = StopSignals(on_signal)
    rclpy.init(args=list(sys.argv if args is None else args),
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    status = 0
    stopped = False     # the spin ended as asked: a stop signal or an external shutdown
    try:
        node = factory()
        with lock:
            state['node'] = node
            signalled = state['signalled']
        if signalled:   # a signal during start-up: its urgent action now that the node exists
            urgent(node)
        else:
            executor = MultiThreadedExecutor(threads) if threads > 1 else SingleThreadedExecutor()
            executor.add_node(node)
            executor.spin_until_future_complete(done)
        stopped = True
    except ExternalShutdownException:
        stopped = True
    except InflasenseError as exc:
        name = getattr(factory, '__name__', 'node')
        print(f'[{name}] error: {exc}', file=sys.stderr, flush=True)
        status = 2
    except Exception:   # printed now: the teardown's watchdog could end the process before
        traceback.print_exc()
        status = 1
    finally:
        closed = False
        try:
            if executor is not None:
                # no callback runs from here on, and the executor lets go of the node's entities
                executor.shutdown(timeout_sec=TEARDOWN_TIMEOUT_S)
            if node is not None:
                close = getattr(node, 'close', None)
                if close is not None:
                    close()
            closed = True
        except Exception:
            traceback.print_exc()
            status = 1
        finally:
            if stopped and closed:
                _teardown_of_a_stopped_node(node, rclpy.try_shutdown)
            else:
                _teardown(node, rclpy.try_shutdown)
            signals.close(restore_handlers=False)
    return status


def _teardown_of_a_stopped_node(node: Any, shutdown: Callable[[], Any]) -> None:
    """:func:`_teardown` of a node that stopped as asked and closed without error: its name in
    the watchdog's stacks is what :class:`TeardownReport` recognises."""
    _teardown(node, shutdown)


def _teardown(node: Any, shutdown: Callable[[], Any]) -> None:
    """``node.destroy_node()`` then ``shutdown()`` under the C-level watchdog (module doc): a
    hang prints ``Timeout (0:00:04)!`` and every thread's stack on stderr, then exits with
    ``TEARDOWN_TIMEOUT_STATUS``."""
    import faulthandler
    try:
        sys.stderr.flush()
        faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S, exit=True, file=sys.stderr)
        armed = True
    except (ValueError, OSError, AttributeError):   # io.UnsupportedOperation is both
        armed = False                   # no stderr file descriptor: no watchdog
    try:
        try:
            if node is not None:
                node.destroy_node()
        finally:
            shutdown()
    finally:
        if armed:
            faulthandler.cancel_dump_traceback_later()
