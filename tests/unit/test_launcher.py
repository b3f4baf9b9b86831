"""The launcher's process manager with tiny helper processes (no ROS)."""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time

import psutil
import pytest
from conftest import wait_until

from inflasense_bringup.launcher import Launcher, LaunchError, ProcessSpec, Timeouts

PY = sys.executable
FAST = Timeouts(sigint_s=2.0, sigterm_s=2.0, sigkill_s=2.0, sigint_last_s=2.0)


def script(code: str) -> tuple[str, ...]:
    return (PY, '-c', textwrap.dedent(code))


SLEEPER = script('''
    import time
    print('ready', flush=True)
    time.sleep(60)
''')
# Ignores SIGINT (a node that hangs on Ctrl-C), prints 'ready' once it does.
STUBBORN = script('''
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print('ready', flush=True)
    time.sleep(60)
''')
DEAF = script('''
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    print('ready', flush=True)
    time.sleep(60)
''')


class Capture:
    """Sink and log of a Launcher; can stop it once some processes said 'ready'."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, str]] = []
        self.log_lines: list[str] = []
        self.launcher: Launcher | None = None
        self.stop_when_ready: set[str] = set()
        self._ready: set[str] = set()
        self._lock = threading.Lock()

    def sink(self, name: str, stream: str, line: str) -> None:
        with self._lock:
            self.lines.append((name, stream, line))
            if line == 'ready':
                self._ready.add(name)
                if self.stop_when_ready and self.stop_when_ready <= self._ready:
                    assert self.launcher is not None
                    self.launcher.request_stop('test: all ready')

    def log(self, message: str) -> None:
        with self._lock:
            self.log_lines.append(message)

    def make(self, specs: list[ProcessSpec], **kw) -> Launcher:
        kw.setdefault('timeouts', FAST)
        self.launcher = Launcher(specs, sink=self.sink, log=self.log, **kw)
        return self.launcher

    def of(self, name: str) -> list[tuple[str, str]]:
        return [(stream, line) for n, stream, line in self.lines if n == name]


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_output_lines_are_passed_on_per_process_and_stream():
    cap = Capture()
    specs = [ProcessSpec('a', script('''
                 import sys
                 print('one'); print('two', file=sys.stderr); print('three')
             ''')),
             ProcessSpec('b', script('print("hello from b")'))]
    result = cap.make(specs).run(30)
    assert result.ok, result.failures
    assert result.reason == 'every process has exited'
    assert [ln for s, ln in cap.of('a') if s == 'stdout'] == ['one', 'three']
    assert cap.of('a').count(('stderr', 'two')) == 1
    assert cap.of('b') == [('stdout', 'hello from b')]
    assert result.outcomes['a'].returncode == 0 and result.outcomes['a'].starts == 1


def test_default_sink_prefixes_lines_with_the_process_name(capfd):
    result = Launcher([ProcessSpec('talk', script('''
        import sys
        print('to out'); print('to err', file=sys.stderr)
    '''))]).run(30, handle_signals=False)
    assert result.ok
    out, err = capfd.readouterr()
    assert '[talk] to out' in out.splitlines()
    assert '[talk] to err' in err.splitlines()
    assert any(ln.startswith('[launch] started talk (pid ') for ln in err.splitlines())


def test_respawn_restarts_after_its_delay_until_the_duration():
    cap = Capture()
    spec = ProcessSpec('blip', script('print("ran")'), respawn=True, respawn_delay_s=0.3)
    t0 = time.monotonic()
    result = cap.make([spec]).run(2.0)
    elapsed = time.monotonic() - t0
    out = result.outcomes['blip']
    assert result.ok and result.reason.startswith('duration')
    assert out.starts >= 2, cap.log_lines
    assert len(set(out.pids)) == out.starts
    # Each run needs the delay first: no more starts than the duration allows.
    assert out.starts <= int(elapsed / 0.3) + 1
    assert cap.of('blip').count(('stdout', 'ran')) >= out.starts - 1
    assert any('respawning in 0.3 s' in m for m in cap.log_lines)


def test_a_failing_process_stops_the_launch_and_is_named():
    cap = Capture()
    specs = [ProcessSpec('sleeper', SLEEPER),
             ProcessSpec('bad', script('''
                 import sys, time
                 time.sleep(0.3)
                 print('boom: no device', file=sys.stderr)
                 sys.exit(3)
             '''))]
    t0 = time.monotonic()
    result = cap.make(specs).run(60)
    assert time.monotonic() - t0 < 20
    assert result.failures == ('bad exited with status 3',)
    assert result.reason == 'bad failed'
    assert result.outcomes['sleeper'].failure == ''
    assert result.outcomes['sleeper'].stop_signal == 'SIGINT'
    assert gone(result.outcomes['sleeper'].pids[0])
    assert any('its last line: boom: no device' in m for m in cap.log_lines)
    assert result.outcomes['bad'].last_line == 'boom: no device'


def test_keep_going_runs_on_after_a_failure_but_reports_it():
    cap = Capture()
    specs = [ProcessSpec('sleeper', SLEEPER), ProcessSpec('bad', script('raise SystemExit(4)'))]
    result = cap.make(specs, fail_fast=False).run(1.5)
    assert result.reason.startswith('duration')
    assert result.failures == ('bad exited with status 4',)
    assert result.outcomes['sleeper'].stop_signal == 'SIGINT'


def test_a_process_that_finishes_with_status_0_is_no_failure():
    cap = Capture()
    specs = [ProcessSpec('sleeper', SLEEPER), ProcessSpec('once', script('print("done")'))]
    result = cap.make(specs).run(1.5)
    assert result.ok and result.reason.startswith('duration')
    assert result.outcomes['once'].returncode == 0
    assert any(m == 'once finished (status 0)' for m in cap.log_lines)


def test_shutdown_escalates_sigint_then_sigterm_then_sigkill():
    cap = Capture()
    cap.stop_when_ready = {'polite', 'stubborn', 'deaf'}
    specs = [ProcessSpec('polite', SLEEPER), ProcessSpec('stubborn', STUBBORN),
             ProcessSpec('deaf', DEAF)]
    timeouts = Timeouts(sigint_s=0.5, sigterm_s=0.5, sigkill_s=3.0)
    result = cap.make(specs, timeouts=timeouts).run(60)
    o = result.outcomes
    assert o['polite'].stop_signal == 'SIGINT' and o['polite'].failure == ''
    assert o['stubborn'].stop_signal == 'SIGTERM' and o['stubborn'].failure == ''
    assert o['stubborn'].returncode == -signal.SIGTERM
    assert o['deaf'].stop_signal == 'SIGKILL' and o['deaf'].returncode == -signal.SIGKILL
    assert result.failures == ('deaf did not stop on SIGINT nor SIGTERM: killed',)
    assert all(gone(out.pids[0]) for out in o.values())


def test_a_second_stop_request_skips_the_wait():
    cap = Capture()
    cap.stop_when_ready = {'stubborn'}
    launcher = cap.make([ProcessSpec('stubborn', STUBBORN)],
                        timeouts=Timeouts(sigint_s=60.0, sigterm_s=60.0, sigkill_s=60.0))
    # Once the shutdown has sent SIGINT, ask again, as a second Ctrl-C would.
    threading.Thread(target=lambda: (
        wait_until(lambda: launcher._stop.is_set(), 30, 'the first stop'),
        time.sleep(0.2), launcher.request_stop('again')), daemon=True).start()
    t0 = time.monotonic()
    result = launcher.run(60)
    assert time.monotonic() - t0 < 30
    assert result.outcomes['stubborn'].stop_signal == 'SIGTERM'
    assert result.ok


def test_leftovers_of_a_process_group_are_killed():
    cap = Capture()
    # The child starts a grandchild that ignores SIGINT and SIGTERM, then dies on SIGINT.
    spec = ProcessSpec('parent', script(f'''
        import subprocess, time
        g = subprocess.Popen([{PY!r}, '-c', 'import signal, time; '
            'signal.signal(signal.SIGINT, signal.SIG_IGN); '
            'signal.signal(signal.SIGTERM, signal.SIG_IGN); '
            'print("ready", flush=True); time.sleep(60)'])
        print('grandchild', g.pid, flush=True)
        time.sleep(60)
    '''))
    cap.stop_when_ready = {'parent'}  # the grandchild's 'ready' comes on the parent's stdout
    result = cap.make([spec]).run(60)
    (gpid,) = [int(ln.split()[1]) for s, ln in cap.of('parent') if ln.startswith('grandchild')]
    wait_until(lambda: gone(gpid), 10, f'grandchild {gpid} to be killed')
    assert gone(result.outcomes['parent'].pids[0])


def test_processes_stopped_last_are_started_first_and_stopped_after_the_others():
    cap = Capture()
    cap.stop_when_ready = {'node', 'rec'}
    node = ProcessSpec('node', script('''
        import time
        try:
            print('ready', flush=True)
            time.sleep(60)
        except KeyboardInterrupt:
            time.sleep(0.5)  # a node taking a moment to stop
            print('node stopped', flush=True)
    '''))
    rec = ProcessSpec('rec', script('''
        import time
        try:
            print('ready', flush=True)
            time.sleep(60)
        except KeyboardInterrupt:
            print('rec got SIGINT', flush=True)
    '''), stop_last=True)
    result = cap.make([node, rec]).run(60)
    assert result.ok, result.failures
    assert cap.log_lines[0].startswith('started rec ')
    order = [ln for _, _, ln in cap.lines if ln in ('node stopped', 'rec got SIGINT')]
    assert order == ['node stopped', 'rec got SIGINT']


def test_a_respawned_process_that_keeps_crashing_is_given_up():
    cap = Capture()
    spec = ProcessSpec('crashy', script('raise SystemExit(1)'), respawn=True,
                       respawn_delay_s=0.05)
    result = cap.make([spec], crash_loop=(3, 10.0)).run(60)
    out = result.outcomes['crashy']
    assert out.starts == 3
    assert result.failures == (
        'crashy kept failing (3 times within 10 s of its start, last with status 1): '
        'not respawned again',)


def test_a_final_exit_status_is_not_respawned():
    cap = Capture()
    spec = ProcessSpec('misconfigured', script('''
        import sys
        print('error: parameter rate_hz must be > 0', file=sys.stderr)
        sys.exit(2)
    '''), respawn=True, respawn_delay_s=0.05, final_codes=frozenset({2}))
    result = cap.make([spec]).run(60)
    assert result.outcomes['misconfigured'].starts == 1
    assert result.failures == (
        'misconfigured exited with status 2: not respawned (it cannot mend by itself)',)
    assert result.outcomes['misconfigured'].last_line == 'error: parameter rate_hz must be > 0'


def test_a_command_that_cannot_start_is_a_failure():
    cap = Capture()
    result = cap.make([ProcessSpec('ghost', ('/nonexistent/inflasense-ghost',))]).run(30)
    assert len(result.failures) == 1
    assert result.failures[0].startswith('ghost could not be started: ')


def test_names_must_be_unique():
    with pytest.raises(LaunchError, match='unique: a'):
        Launcher([ProcessSpec('a', SLEEPER), ProcessSpec('a', SLEEPER)])


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='PR_SET_PDEATHSIG is Linux')
def test_children_die_with_a_killed_launcher():
    # A launcher in a process of its own, SIGKILLed: it cannot stop its children itself.
    code = textwrap.dedent(f'''
        from inflasense_bringup.launcher import Launcher, ProcessSpec
        Launcher([ProcessSpec('kid', {SLEEPER!r})]).run(60)
    ''')
    proc = subprocess.Popen([PY, '-c', code], stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith('[launch] started kid (pid '), line
        kid = int(line.split('pid ')[1].rstrip(')\n'))
        assert not gone(kid)
        proc.kill()
        proc.wait(10)
        wait_until(lambda: gone(kid), 10, f'child {kid} to die with its launcher')
    finally:
        if proc.poll() is None:
            proc.kill()


def test_python_interrupted_by_the_stop_itself_is_a_clean_stop():
    """SIGINT where no handler of the child's runs: Python prints KeyboardInterrupt and exits
    1; that is the stop asked for, while a child that exits 1 otherwise has failed."""
    def exits_1_on_sigint(last_words: str) -> tuple[str, ...]:
        return script(f'''
            import signal, sys, time
            def on_int(*_):
                print({last_words!r}, file=sys.stderr, flush=True)
                sys.exit(1)
            signal.signal(signal.SIGINT, on_int)
            print('ready', flush=True)
            time.sleep(60)
        ''')
    for last_words, ok in (('KeyboardInterrupt', True), ('could not save the state', False)):
        cap = Capture()
        result = cap.make([ProcessSpec('node', exits_1_on_sigint(last_words))]).run(1.0)
        out = result.outcomes['node']
        assert out.returncode == 1 and out.stop_signal == 'SIGINT'
        assert result.ok is ok, (out.failure, cap.log_lines)
        assert bool(out.failure) is not ok


def watchdog_report(*, frame: str = 'in _teardown_of_a_stopped_node', status: int = 1,
                    on_sigint: bool = True, once: str = '', header: bool = True,
                    stop_on: str = 'SIGINT') -> tuple[str, ...]:
    """A child that ends as ``run_node``'s teardown watchdog ends a node (faulthandler's report
    on stderr, then ``status``): on SIGINT, or by itself after 'ready'; with ``once`` (a file),
    only while that file does not exist yet (a respawn then runs until SIGINT and exits 0)."""
    report = ['Timeout (0:00:04)!' if header else 'Stack (most recent call first):',
              'Thread 0x00007f3ef5bca540 (most recent call first):',
              '  File "/x/site-packages/rclpy/node.py", line 1965 in destroy_node',
              '  File "/x/site-packages/inflasense_common/node_main.py", line 249 in _teardown',
              f'  File "/x/site-packages/inflasense_common/node_main.py", line 239 {frame}',
              '  File "/x/site-packages/inflasense_common/node_main.py", line 216 in run_node']
    return script(f'''
        import os, signal, sys, time
        once = {once!r}
        first = not once or not os.path.exists(once)
        if once:
            open(once, 'a').close()
        def end(*_):
            if not first:
                os._exit(0)
            sys.stderr.write({chr(10).join(report) + chr(10)!r})
            sys.stderr.flush()
            os._exit({status})
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.{stop_on}, end)
        print('ready', flush=True)
        if first and not {on_sigint!r}:
            end()
        time.sleep(60)
    ''')


@pytest.mark.parametrize('frame, status, header, cut', [
    ('in _teardown_of_a_stopped_node', 1, True, True),    # the watchdog's report and status
    ('in _teardown_of_a_stopped_node', 3, True, False),   # the report, but another status
    ('in _teardown_of_a_stopped_node', 1, False, False),  # a stack dump, not the watchdog's
    ('in _teardown', 1, True, False),   # the teardown after a crash or a failed close()
    ('in spin_once', 1, True, False),   # another faulthandler dump
])
def test_a_teardown_cut_short_by_its_watchdog_is_a_warning_not_a_failure(frame, status, header,
                                                                         cut):
    cap = Capture()
    cap.stop_when_ready = {'node'}
    result = cap.make([ProcessSpec('node', watchdog_report(frame=frame, status=status,
                                                           header=header))]).run(30)
    out = result.outcomes['node']
    assert out.returncode == status and out.stop_signal == 'SIGINT'
    assert out.teardown_cut_short is cut
    assert result.ok is cut, (out.failure, cap.log_lines)
    warned = [m for m in cap.log_lines if m.startswith('warning: node: its middleware teardown')]
    assert len(warned) == (1 if cut else 0), cap.log_lines
    if not cut:
        assert out.failure == f'exited with status {status} while stopping'


def test_a_node_that_ends_by_itself_with_its_teardown_cut_short_has_finished():
    """sim_node ends a lockstep launch by itself: a watchdog's end of its teardown still ends
    the launch as a finish, with the warning."""
    cap = Capture()
    specs = [ProcessSpec('sleeper', SLEEPER),
             ProcessSpec('ender', watchdog_report(on_sigint=False), ends_launch=True)]
    result = cap.make(specs).run(60)
    assert result.ok, (result.failures, cap.log_lines)
    assert result.reason == 'ender finished'
    assert result.outcomes['ender'].teardown_cut_short
    assert 'ender finished (status 1)' in cap.log_lines
    assert any(m.startswith('warning: ender: its middleware teardown') for m in cap.log_lines)


def test_a_respawned_node_whose_teardown_was_cut_short_starts_with_a_report_of_its_own(tmp_path):
    cap = Capture()
    spec = ProcessSpec('blip', watchdog_report(on_sigint=False, once=str(tmp_path / 'ran')),
                       respawn=True, respawn_delay_s=0.2)
    launcher = cap.make([spec])
    wait_stop = threading.Thread(target=lambda: (
        wait_until(lambda: len([ln for n, _, ln in cap.lines if ln == 'ready']) >= 2, 30,
                   'the respawn'), launcher.request_stop('test: respawned')), daemon=True)
    wait_stop.start()
    result = launcher.run(60)
    out = result.outcomes['blip']
    assert out.starts == 2 and result.ok, (result.failures, cap.log_lines)
    assert 'blip exited with status 1; respawning in 0.2 s' in cap.log_lines
    assert sum(m.startswith('warning: blip: its middleware teardown')
               for m in cap.log_lines) == 1
    assert out.returncode == 0 and not out.teardown_cut_short   # the second run's own


def test_a_watchdog_end_after_the_sigterm_is_not_reported_as_a_stop_by_sigterm():
    """SIGINT's wait can pass while the node closes and its teardown overruns: the launcher's
    SIGTERM then does nothing, the watchdog ends the node, and that is what the log says."""
    cap = Capture()
    cap.stop_when_ready = {'node'}
    result = cap.make([ProcessSpec('node', watchdog_report(stop_on='SIGTERM'))]).run(30)
    out = result.outcomes['node']
    assert result.ok and out.teardown_cut_short and out.stop_signal == 'SIGTERM', cap.log_lines
    assert not any('stopped by SIGTERM' in m for m in cap.log_lines), cap.log_lines
    assert any(m.startswith('warning: node: its middleware teardown') for m in cap.log_lines)
