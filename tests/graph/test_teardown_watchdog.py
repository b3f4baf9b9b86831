"""A node whose middleware teardown blocks ends by itself, saying where it was blocked.

``run_node`` destroys the node under a C-level watchdog (``faulthandler``): the helper talker's
``destroy_node`` never returns, as a DDS teardown that hangs, and the process must still exit,
with status 1, the watchdog's stack dump naming ``destroy_node``, within the watchdog's timeout
and well before a launcher's SIGTERM/SIGKILL escalation would have ended it.
"""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from inflasense_common.node_main import TEARDOWN_TIMEOUT_S

pytestmark = pytest.mark.graph

HELPERS = Path(__file__).resolve().parents[1] / 'helpers'


@pytest.mark.parametrize('hang', [False, True])
def test_a_node_hanging_in_teardown_exits_by_itself(procs, hang):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(HELPERS), env.get('PYTHONPATH')) if p)
    p = procs.node('launch_talker', '-r', '__node:=teardown_talker', '-p',
                   f'hang_in_teardown:={str(hang).lower()}', env=env)
    p.wait_for_output('talker teardown_talker up on', 30)
    t0 = time.monotonic()
    p.signal(signal.SIGINT)
    rc = p.popen.wait(TEARDOWN_TIMEOUT_S + 20)
    took = time.monotonic() - t0
    if not hang:
        assert rc == 0, p.output[-2000:]
        assert 'Timeout' not in p.output
        return
    assert rc == 1, p.output[-2000:]
    assert 'talker teardown_talker hangs in destroy_node' in p.lines
    assert any(ln.startswith('Timeout (0:00:0') for ln in p.lines), p.output[-2000:]
    assert 'in destroy_node' in p.output
    assert TEARDOWN_TIMEOUT_S - 0.5 <= took < TEARDOWN_TIMEOUT_S + 10, took
    assert p.ended_cleanly(), 'the report of a stopped node, recognised as such'


def test_a_crash_is_printed_before_a_teardown_that_hangs_and_stays_a_failure(procs):
    """The node raises in its spin, then its destroy_node hangs: the traceback is printed before
    the watchdog ends the process, and that report is not taken for a stopped node's."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(HELPERS), env.get('PYTHONPATH')) if p)
    p = procs.node('launch_talker', '-r', '__node:=crash_talker', '-p', 'crash_after_s:=1.0',
                   '-p', 'hang_in_teardown:=true', env=env)
    rc = p.popen.wait(60)
    assert rc == 1, p.output[-2000:]
    crash = [i for i, ln in enumerate(p.lines)
             if ln == 'RuntimeError: crash_talker crashes on purpose']
    timeout = [i for i, ln in enumerate(p.lines) if ln.startswith('Timeout (0:00:0')]
    assert crash and timeout and crash[0] < timeout[0], p.output[-3000:]
    assert 'in _teardown' in p.output and 'in _teardown_of_a_stopped_node' not in p.output
    assert not p.ended_cleanly()
