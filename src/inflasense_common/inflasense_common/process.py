"""Child processes: ending with their parent (Linux ``PR_SET_PDEATHSIG``), starting with the stop
signals held until the node runner takes them; and stop signals taken in a thread of their own
(:class:`StopSignals`)."""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable
from typing import Any

_PR_SET_PDEATHSIG = 1


def pdeathsig_preexec() -> Callable[[], None] | None:
    """A ``preexec_fn`` that has the child sent SIGTERM when its parent dies (Linux only).

    The parent is the thread that starts the child: call it from one that lives as long as the
    child should (the main thread).
    """
    if not sys.platform.startswith('linux'):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def setup() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        # The launcher may have died between fork and prctl: then nobody would signal us.
        if os.getppid() != parent:
            os._exit(1)
    return setup


def hold_stop_signals_preexec() -> None:
    """A ``preexec_fn`` that starts the child with SIGINT and SIGTERM blocked.

    For rclpy nodes: the mask survives exec, so a signal sent while the interpreter starts and
    imports stays pending until ``run_node`` unblocks it with its own handling in place (a
    stop during start-up is then a clean stop, status 0, not a traceback from an import).
    """
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


class StopSignals:
    """Stop signals (SIGINT and SIGTERM unless told) taken without running anything in the
    main thread.

    Python runs a signal handler in the main thread between two bytecodes, wherever that is:
    inside rclpy's executor, or while pybind11 converts the arguments of an rclpy call (an
    exception raised there surfaces as ``RuntimeError: Unable to convert call argument``).
    So the handler does nothing itself: the interpreter's C-level handler writes the signal
    number to a pipe (``signal.set_wakeup_fd``), and a thread of this object reads it and runs
    ``on_signal`` there: the node's urgent action, then the end of the spin.

    Nor may a handler take a lock: the main thread it interrupts may hold that lock (an
    ``Event.wait`` holds its condition's lock for a moment at every wake-up, and the handler
    would wait on it for ever). ``on_signal`` runs in the watcher thread, where it may.

    Construct it in the main thread; :meth:`close` restores the previous handlers.
    """

    def __init__(self, on_signal: Callable[[int], None],
                 signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self._on_signal = on_signal
        self.received: list[int] = []
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        self._old = {s: signal.signal(s, _ignore_in_main_thread) for s in signals}
        self._t = threading.Thread(target=self._watch, name='stop_signals', daemon=True)
        self._t.start()
        # a launcher may hold the signals blocked across exec until this point
        signal.pthread_sigmask(signal.SIG_UNBLOCK, set(self._old))

    def _watch(self) -> None:
        while True:
            try:
                data = os.read(self._r, 64)
            except OSError:
                return
            if not data:
                return
            for signum in data:
                self.received.append(signum)
                self._on_signal(signum)

    def close(self, restore_handlers: bool = True) -> None:
        """Stop watching. ``restore_handlers=False`` ignores the signals from now on (a process
        on its way out: the interpreter's finalization resets Python handlers to the default
        action, so a second SIGTERM would kill it; an ignored signal stays ignored)."""
        signal.set_wakeup_fd(self._old_fd)
        for s, h in self._old.items():
            if restore_handlers:
                signal.signal(s, h if h is not None else signal.SIG_DFL)
            else:
                signal.signal(s, signal.SIG_IGN)
        os.close(self._w)   # the watcher reads EOF and ends
        self._t.join(1.0)
        os.close(self._r)


def _ignore_in_main_thread(signum: int, frame: Any) -> None:
    """The Python-level handler: nothing (:class:`StopSignals` acts in its own thread)."""
