"""A stop signal that lands while the main thread holds a lock does not hang the process.

Python runs a signal handler in the main thread, between two bytecodes. A handler that sets a
``threading.Event`` takes the event's lock, and ``Event.wait`` holds that same lock for a
moment at every wake-up: a signal landing then leaves the handler waiting for a lock that its
own thread holds, for ever (a launcher stuck this way never stops its nodes). Every stop-signal
handler of the project acts in a thread of its own (``inflasense_common.process.StopSignals``);
each case below holds the event's lock in the main thread while its signal lands, in a process
of its own, and must still see the stop.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

PRELUDE = '''
import os, signal, sys, threading, time

def land(sig, event):
    with event._cond:                   # the lock that Event.wait holds at each wake-up
        os.kill(os.getpid(), sig)
        time.sleep(0.3)                 # a Python-level handler would run in here
    print('stopped' if event.wait(5) else 'no stop', flush=True)
'''

CASES = {
    'StopSignals': '''
        from inflasense_common.process import StopSignals
        stop = threading.Event()
        signals = StopSignals(lambda _s: stop.set())
        land(signal.SIGTERM, stop)
        signals.close()
    ''',
    'launcher': '''
        from inflasense_bringup.launcher import Launcher
        launcher = Launcher([])
        signals = launcher._install_signals()
        land(signal.SIGHUP, launcher._stop)
        print(launcher._stop_reason, flush=True)
        signals.close()
    ''',
    'install_stop_signals': '''
        from inflasense_bag.recorder import install_stop_signals
        stop = threading.Event()
        restore = install_stop_signals(stop)
        land(signal.SIGINT, stop)
        restore()
    ''',
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_a_stop_signal_while_the_main_thread_holds_the_events_lock(case):
    code = PRELUDE + textwrap.dedent(CASES[case])
    try:
        r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{case}: the process hung on its signal handler')
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.split()
    assert lines[0] == 'stopped', r.stdout + r.stderr[-2000:]
    if case == 'launcher':
        assert r.stdout.splitlines()[1] == 'received SIGHUP'
