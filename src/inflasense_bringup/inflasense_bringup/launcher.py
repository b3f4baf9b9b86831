"""Process manager of ``inflasense launch``: one child process per node, as ros2 launch does.

Every child runs in a session (and process group) of its own, so a Ctrl-C in the terminal reaches
only the launcher, which then stops the children in order: SIGINT to each child's group, SIGTERM
after a timeout, SIGKILL after another. Processes marked ``stop_last`` (the recorder) are stopped
only once all the others are gone, so the bag holds everything they published. On Linux every
child also gets ``PR_SET_PDEATHSIG``: if the launcher itself dies, even by SIGKILL, its children
are sent SIGTERM, so no orphan is left behind.

Each line a child prints on stdout or stderr is passed on with the prefix ``[name]``. A child
marked ``respawn`` is started again after its delay whenever it exits; one that keeps crashing
right after its start is given up. A child that is not respawned and exits with an error is a
failure: by default (``fail_fast``) the whole launch then stops and the result names it.

No rclpy here: the library starts plain processes and is tested with tiny helper processes.
"""
from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import IO, TextIO

from inflasense_common.errors import InflasenseError
from inflasense_common.node_main import TEARDOWN_TIMEOUT_STATUS, TeardownReport
from inflasense_common.process import StopSignals, hold_stop_signals_preexec, pdeathsig_preexec

__all__ = ['LaunchError', 'LaunchResult', 'Launcher', 'Outcome', 'ProcessSpec', 'Timeouts',
           'CLEAN_STOP_CODES']

#: Exit statuses that count as a clean stop once the launcher asked a child to stop:
#: 0 (rclpy nodes catch the SIGINT), or the default death by SIGINT/SIGTERM (a node that had
#: not yet installed its handlers), as negative signal numbers or as the shell's 128 + n.
CLEAN_STOP_CODES = frozenset({0, -signal.SIGINT, -signal.SIGTERM,
                              128 + signal.SIGINT, 128 + signal.SIGTERM})

#: The last line a Python child prints when the stop's SIGINT lands where no handler of its own
#: runs (in the interpreter's start-up or shutdown, before or after its node's handlers): it then
#: exits with status 1 instead of dying by the signal, and has stopped as asked all the same.
PYTHON_INTERRUPTED = 'KeyboardInterrupt'

_POLL_S = 0.02
#: how long the output of an exited child whose status is its teardown watchdog's is still read
_READERS_AFTER_EXIT_S = 2.0


class LaunchError(InflasenseError):
    """A launch that cannot start (bad profile, params file, options) or that failed."""


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of a launch.

    Attributes:
        name: label of its output lines (``[name]``) and of its reports; unique in a launch.
        argv: the command line.
        respawn: start it again whenever it exits (any status) while the launch runs.
        respawn_delay_s: wait before a respawn (s).
        final_codes: exit statuses that are never respawned: the process failed for good (a
            node's configuration error, status 2 from ``run_node``, will not mend by itself).
        stop_last: stop it only after every other process has stopped (the recorder).
        env: its environment (default: the launcher's).
        cwd: its working directory (default: the launcher's).
        hold_signals: start it with SIGINT/SIGTERM blocked (an rclpy node: ``run_node``
            unblocks them once it handles them; see :func:`hold_stop_signals_preexec`).
        ends_launch: its exit with status 0 ends the launch (a lockstep simulator that ran
            its ``duration_s``).
    """

    name: str
    argv: tuple[str, ...]
    respawn: bool = False
    respawn_delay_s: float = 1.0
    final_codes: frozenset[int] = frozenset()
    stop_last: bool = False
    env: Mapping[str, str] | None = None
    cwd: str | None = None
    hold_signals: bool = False
    ends_launch: bool = False


@dataclass(frozen=True)
class Timeouts:
    """How long each step of the shutdown waits before the next, harder, signal (s)."""

    sigint_s: float = 5.0
    sigterm_s: float = 5.0
    sigkill_s: float = 5.0
    #: SIGINT wait of ``stop_last`` processes: the recorder may need a while to finish its bag.
    sigint_last_s: float = 20.0


@dataclass(frozen=True)
class Outcome:
    """What became of one child.

    Attributes:
        name: the process name.
        starts: how many times it was started (1 + respawns).
        pids: the pid of every start, in order.
        returncode: exit status of its last run (negative: killed by that signal), None if it
            never ran.
        failure: why it counts as failed ('' if it did not).
        stop_signal: the signal that finally stopped it during shutdown ('' if it had exited).
        last_line: the last non-empty line it printed (its error message, often).
        teardown_cut_short: its last run ended by its teardown watchdog (``run_node``'s): the
            node had stopped, the middleware's teardown overran; a warning, not a failure.
    """

    name: str
    starts: int
    pids: tuple[int, ...]
    returncode: int | None
    failure: str = ''
    stop_signal: str = ''
    last_line: str = ''
    teardown_cut_short: bool = False


@dataclass(frozen=True)
class LaunchResult:
    """The end of a launch: why it stopped and what became of every process."""

    reason: str
    outcomes: Mapping[str, Outcome]

    @property
    def failures(self) -> tuple[str, ...]:
        """One message per failed process, naming it."""
        return tuple(f'{o.name} {o.failure}' for o in self.outcomes.values() if o.failure)

    @property
    def ok(self) -> bool:
        return not self.failures


def _describe_status(rc: int) -> str:
    if rc < 0:
        try:
            return f'status {rc} ({signal.Signals(-rc).name})'
        except ValueError:
            return f'status {rc}'
    return f'status {rc}'


class _Child:
    """Book-keeping of one spec: its current process, its output readers, its history."""

    def __init__(self, spec: ProcessSpec) -> None:
        self.spec = spec
        self.popen: subprocess.Popen[bytes] | None = None
        self.readers: list[threading.Thread] = []
        self.pids: list[int] = []
        self.started_at = 0.0
        self.next_start_at: float | None = None  # a respawn is due then
        self.returncode: int | None = None
        self.failure = ''
        self.stop_signal = ''
        self.quick_failures = 0
        self.done = False  # exited for good (or never to be started again)
        self.tail: collections.deque[str] = collections.deque(maxlen=5)
        self.teardown = TeardownReport()  # of its current run

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.returncode is None

    @property
    def last_line(self) -> str:
        """The last non-empty line it printed, stripped ('' if none)."""
        return next((ln.strip() for ln in reversed(self.tail) if ln.strip()), '')

    def outcome(self) -> Outcome:
        last = self.last_line
        return Outcome(self.spec.name, len(self.pids), tuple(self.pids), self.returncode,
                       self.failure, self.stop_signal, last,
                       self.teardown.cut_short(self.returncode))


LineSink = Callable[[str, str, str], None]


class Launcher:
    """Starts, watches, respawns and stops a set of child processes.

    Call :meth:`run` from the thread that should own the children (the main thread in the CLI):
    on Linux a child's death signal fires when the *thread* that started it ends, and every start,
    respawn included, happens in the thread that runs :meth:`run`.

    Args:
        specs: the processes, started in this order (``stop_last`` ones are also started first
            among equals: they are expected before the others, as the recorder is).
        sink: receives ``(name, stream, line)`` for each output line of a child (``stream`` is
            'stdout' or 'stderr'); default: print ``[name] line`` on the same stream.
        log: receives the launcher's own messages; default: ``[launch] ...`` on stderr.
        timeouts: the shutdown escalation.
        fail_fast: stop the launch when a process that is not respawned fails.
        crash_loop: ``(count, seconds)``: a respawned process that failed ``count`` times in a row
            within ``seconds`` of its start is not respawned again and counts as failed.
    """

    def __init__(self, specs: Sequence[ProcessSpec], *, sink: LineSink | None = None,
                 log: Callable[[str], None] | None = None, timeouts: Timeouts = Timeouts(),
                 fail_fast: bool = True, crash_loop: tuple[int, float] = (5, 3.0)) -> None:
        names = [s.name for s in specs]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise LaunchError(f'process names must be unique: {", ".join(dupes)}')
        self._children = [_Child(s) for s in specs]
        self._sink = sink or self._print_line
        self._log = log or self._print_log
        self._timeouts = timeouts
        self._fail_fast = fail_fast
        self._crash_loop = crash_loop
        self._out_lock = threading.Lock()
        self._stop = threading.Event()
        self._stop_reason = ''
        self._hurry = 0  # signals received during shutdown: each skips a wait
        self._preexec = pdeathsig_preexec()

    # -- output ---------------------------------------------------------------------------

    def _print_line(self, name: str, stream: str, line: str) -> None:
        out: TextIO = sys.stdout if stream == 'stdout' else sys.stderr
        with self._out_lock:
            try:
                out.write(f'[{name}] {line}\n')
                out.flush()
            except (BrokenPipeError, ValueError):  # our own output was closed: keep running
                pass

    def _print_log(self, message: str) -> None:
        self._print_line('launch', 'stderr', message)

    def _pump(self, child: _Child, pipe: IO[bytes], stream: str,
              report: TeardownReport) -> None:
        with pipe:
            for raw in iter(pipe.readline, b''):
                line = raw.decode('utf-8', errors='replace').rstrip('\r\n')
                child.tail.append(line)
                report.feed(line)       # of this run (a respawn has a report of its own)
                self._sink(child.spec.name, stream, line)

    # -- control --------------------------------------------------------------------------

    def request_stop(self, reason: str = 'stop requested') -> None:
        """Ask :meth:`run` to shut everything down (thread-safe; not from a signal handler: it
        takes the stop event's lock, see :meth:`_install_signals`).

        A further request while the shutdown is under way skips the current wait, so that a
        second Ctrl-C escalates to the next signal as ros2 launch does.
        """
        if self._stop.is_set():
            self._hurry += 1
            return
        self._stop_reason = reason
        self._stop.set()

    def run(self, duration_s: float | None = None, *, handle_signals: bool = True
            ) -> LaunchResult:
        """Start every process, watch them until a stop, then shut them all down.

        The launch stops after ``duration_s`` (if given), on SIGINT/SIGTERM/SIGHUP (with
        ``handle_signals``, main thread only), on a failure (with ``fail_fast``), or when every
        process has exited for good.

        Args:
            duration_s: run this long (s), then shut down.
            handle_signals: install handlers for SIGINT, SIGTERM and SIGHUP for the duration of
                the run (the previous handlers are restored afterwards).

        Returns:
            Why the launch stopped and the outcome of every process.
        """
        signals = self._install_signals() if handle_signals else None
        try:
            t0 = time.monotonic()
            for child in sorted(self._children, key=lambda c: not c.spec.stop_last):
                if self._stop.is_set():
                    break
                self._start(child)
            while not self._stop.is_set():
                now = time.monotonic()
                if duration_s is not None and now - t0 >= duration_s:
                    self.request_stop(f'duration of {duration_s:g} s reached')
                    break
                self._watch(now)
                if all(c.done for c in self._children):
                    self.request_stop('every process has exited')
                    break
                self._stop.wait(_POLL_S)
            self._log(f'shutting down ({self._stop_reason})')
        finally:
            self._shutdown()
            if signals is not None:
                signals.close()
        return LaunchResult(self._stop_reason, {c.spec.name: c.outcome() for c in self._children})

    # -- internals ------------------------------------------------------------------------

    def _install_signals(self) -> StopSignals | None:
        """SIGINT, SIGTERM and SIGHUP ask for the stop from a thread of their own (none outside
        the main thread): ``request_stop`` takes the stop event's lock, which the main thread
        may hold at the moment a signal interrupts it."""
        if threading.current_thread() is not threading.main_thread():
            return None
        return StopSignals(lambda signum: self.request_stop(
            f'received {signal.Signals(signum).name}'),
            (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))

    def _preexec_for(self, spec: ProcessSpec) -> Callable[[], None] | None:
        if not spec.hold_signals:
            return self._preexec
        pdeath = self._preexec

        def setup() -> None:
            hold_stop_signals_preexec()
            if pdeath is not None:
                pdeath()
        return setup

    def _start(self, child: _Child) -> None:
        spec = child.spec
        child.next_start_at = None
        try:
            popen = subprocess.Popen(
                list(spec.argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, env=None if spec.env is None else dict(spec.env),
                cwd=spec.cwd, start_new_session=True, preexec_fn=self._preexec_for(spec))
        except OSError as exc:
            self._fail(child, f'could not be started: {exc}', last_words=False)
            return
        child.popen = popen
        child.started_at = time.monotonic()
        child.pids.append(popen.pid)
        child.returncode = None
        child.teardown = TeardownReport()
        child.readers = []
        for pipe, stream in ((popen.stdout, 'stdout'), (popen.stderr, 'stderr')):
            assert pipe is not None
            t = threading.Thread(target=self._pump, args=(child, pipe, stream, child.teardown),
                                 daemon=True,
                                 name=f'launch-{spec.name}-{stream}')
            t.start()
            child.readers.append(t)
        what = 'respawned' if len(child.pids) > 1 else 'started'
        self._log(f'{what} {spec.name} (pid {popen.pid})')

    def _reap(self, child: _Child) -> int | None:
        """The exit status if the child's process has exited (it is then reaped)."""
        assert child.popen is not None
        rc = child.popen.poll()
        if rc is None:
            return None
        child.returncode = rc
        # Leftovers of its group (a grandchild) must not outlive it.
        self._signal_group(child, signal.SIGKILL)
        # its last lines (a watchdog's report) are read before its status is judged
        for t in child.readers:
            t.join(_READERS_AFTER_EXIT_S if rc == TEARDOWN_TIMEOUT_STATUS else 0.5)
        return rc

    def _watch(self, now: float) -> None:
        for child in self._children:
            if child.done:
                continue
            if child.next_start_at is not None:
                if now >= child.next_start_at:
                    self._start(child)
                continue
            if child.popen is None or child.popen.returncode is not None:
                continue
            rc = self._reap(child)
            if rc is None:
                continue
            self._on_exit(child, rc, now)

    def _on_exit(self, child: _Child, rc: int, now: float) -> None:
        spec = child.spec
        status = _describe_status(rc)
        if self._cut_short(child, rc):
            rc = 0
        if spec.respawn and rc in spec.final_codes:
            self._fail(child, f'exited with {status}: not respawned (it cannot mend by itself)')
            return
        if spec.respawn:
            count, window = self._crash_loop
            quick = rc != 0 and now - child.started_at < window
            child.quick_failures = child.quick_failures + 1 if quick else 0
            if child.quick_failures >= count:
                self._fail(child, f'kept failing ({count} times within {window:g} s of its '
                                  f'start, last with {status}): not respawned again')
                return
            self._log(f'{spec.name} exited with {status}; respawning in '
                      f'{spec.respawn_delay_s:g} s')
            child.next_start_at = now + spec.respawn_delay_s
            return
        if rc == 0:
            child.done = True
            self._log(f'{spec.name} finished ({status})')
            if spec.ends_launch:
                self.request_stop(f'{spec.name} finished')
            return
        self._fail(child, f'exited with {status}')

    def _fail(self, child: _Child, failure: str, *, last_words: bool = True) -> None:
        """``child`` is done for good with ``failure``: logged (with its last output line), and
        the whole launch stopped when it fails fast."""
        child.done = True
        child.failure = failure
        tail = self._last_words(child) if last_words else ''
        self._log(f'{child.spec.name} {failure}{tail}')
        if self._fail_fast:
            self.request_stop(f'{child.spec.name} failed')

    @staticmethod
    def _last_words(child: _Child) -> str:
        last = child.last_line
        return f'; its last line: {last}' if last else ''

    @staticmethod
    def _interrupted(child: _Child, rc: int) -> bool:
        """Whether a status 1 is Python's answer to the stop's SIGINT itself (its last line
        ``KeyboardInterrupt``), not a failure of the child's own."""
        return (rc == 1 and child.stop_signal == 'SIGINT'
                and child.last_line == PYTHON_INTERRUPTED)

    def _cut_short(self, child: _Child, rc: int) -> bool:
        """Whether status ``rc`` is the child's teardown watchdog (logged as a warning): its
        node had stopped and closed, the middleware's teardown overran and was cut short."""
        if not child.teardown.cut_short(rc):
            return False
        self._log(f'warning: {child.spec.name}: its middleware teardown (rclpy destroy_node, '
                  f'context shutdown) overran and its watchdog cut it short (stacks above), '
                  f'after the node had stopped and closed')
        return True

    def _signal_group(self, child: _Child, sig: int) -> None:
        if child.popen is None:
            return
        try:
            os.killpg(child.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def _shutdown(self) -> None:
        for child in self._children:
            child.next_start_at = None  # no respawn during the shutdown
        first = [c for c in self._children if not c.spec.stop_last]
        last = [c for c in self._children if c.spec.stop_last]
        self._stop_all(first, self._timeouts.sigint_s)
        self._stop_all(last, self._timeouts.sigint_last_s)

    def _stop_all(self, children: list[_Child], sigint_s: float) -> None:
        t = self._timeouts
        steps = ((signal.SIGINT, sigint_s), (signal.SIGTERM, t.sigterm_s),
                 (signal.SIGKILL, t.sigkill_s))
        targets = [c for c in children if c.running]
        for sig, timeout in steps:
            alive = [c for c in targets if c.popen is not None and c.popen.poll() is None]
            if not alive:
                break
            for c in alive:
                c.stop_signal = sig.name
                self._signal_group(c, sig)
            hurry = self._hurry
            deadline = time.monotonic() + timeout
            while (any(c.popen is not None and c.popen.poll() is None for c in alive)
                   and time.monotonic() < deadline and self._hurry == hurry):
                time.sleep(_POLL_S)
        for c in targets:
            c.done = True
            rc = self._reap(c)
            if rc is None:
                c.failure = 'could not be stopped, even by SIGKILL'
                self._log(f'{c.spec.name} {c.failure}')
            elif c.stop_signal == 'SIGKILL':
                c.failure = 'did not stop on SIGINT nor SIGTERM: killed'
                self._log(f'{c.spec.name} {c.failure}')
            elif rc not in CLEAN_STOP_CODES and not self._interrupted(c, rc):
                if not self._cut_short(c, rc):  # the watchdog's end: a warning of its own
                    c.failure = f'exited with {_describe_status(rc)} while stopping'
                    self._log(f'{c.spec.name} {c.failure}{self._last_words(c)}')
            elif c.stop_signal == 'SIGTERM':
                self._log(f'{c.spec.name} ignored SIGINT; stopped by SIGTERM')
