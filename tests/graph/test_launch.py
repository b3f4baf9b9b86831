"""``inflasense launch`` with real rclpy nodes (tests/helpers/launch_talker.py): prefixed output,
respawn after SIGKILL, clean shutdown with no process left, failure reporting, --record."""
from __future__ import annotations

import os
import re
import signal
from pathlib import Path

import psutil
import pytest
from conftest import ROOT, wait_until

from inflasense_bag.bagio import BagReader

pytestmark = pytest.mark.graph

HELPERS = ROOT / 'tests' / 'helpers'
# Graph deadlines have slack: a node's start (python + rclpy + discovery) takes seconds on a
# loaded 2-core machine.
START_S = 45.0


@pytest.fixture
def env():
    e = dict(os.environ)
    e['PYTHONPATH'] = os.pathsep.join(p for p in (str(HELPERS), e.get('PYTHONPATH')) if p)
    return e


def talkers(tmp_path: Path, extra_nodes: str = '', extra_params: str = '') -> Path:
    (tmp_path / 'params.yaml').write_text(
        '/**:\n  ros__parameters:\n    rate_hz: 20.0\n'
        'talker_a:\n  ros__parameters:\n    topic: /launch_test/a\n'
        'talker_b:\n  ros__parameters:\n    topic: /launch_test/b\n' + extra_params)
    path = tmp_path / 'profile.yaml'
    path.write_text('description: two talkers\nparams: params.yaml\nnodes:\n'
                    '  - {name: talker_a, module: launch_talker}\n'
                    '  - {name: talker_b, module: launch_talker, respawn: true,'
                    ' respawn_delay_s: 0.5}\n' + extra_nodes)
    return path


def started(output: str, name: str) -> list[int]:
    return [int(p) for p in re.findall(
        rf'\[launch\] (?:started|respawned) {name} \(pid (\d+)\)', output)]


def senders(probe, topic: str) -> set[int]:
    """pids of the processes whose messages arrived on ``topic``."""
    return {int(m.data.split()[1]) for m in probe.messages(topic)}


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_launch_respawns_a_killed_node_and_stops_cleanly(tmp_path, env, procs, probe):
    from std_msgs.msg import String
    probe.subscribe('/launch_test/a', String)
    probe.subscribe('/launch_test/b', String)
    p = procs.cli('launch', '--profile-file', str(talkers(tmp_path)), env=env)
    # Prefixed output: stdout (print) and stderr (the rclpy logger) of each node.
    p.wait_for_output('[talker_a] talker talker_a up on /launch_test/a', START_S)
    p.wait_for_output('[talker_b] talker talker_b up on /launch_test/b', START_S)
    wait_until(lambda: any(re.match(r'\[talker_b\] \[INFO\] \[[\d.]+\] \[talker_b\]: publishing',
                                    ln) for ln in p.lines), 10, 'the logger line of talker_b')
    wait_until(lambda: probe.count('/launch_test/a') > 5 and probe.count('/launch_test/b') > 5,
               START_S, 'both talkers to be heard')
    (a_pid,), (b_pid,) = started(p.output, 'talker_a'), started(p.output, 'talker_b')
    assert senders(probe, '/launch_test/b') == {b_pid}
    descendants = {c.pid for c in psutil.Process(p.popen.pid).children(recursive=True)}
    assert {a_pid, b_pid} <= descendants

    os.kill(b_pid, signal.SIGKILL)
    wait_until(lambda: len(started(p.output, 'talker_b')) == 2, 2.0,
               lambda: f'talker_b to be respawned; got:\n{p.output[-1500:]}')
    new_b = started(p.output, 'talker_b')[1]
    assert new_b != b_pid
    wait_until(lambda: new_b in senders(probe, '/launch_test/b'), START_S,
               'the respawned talker_b to publish')
    assert '[launch] talker_b exited with status -9 (SIGKILL); respawning in 0.5 s' in p.lines
    assert not gone(a_pid), 'talker_a must be left alone'

    descendants |= {c.pid for c in psutil.Process(p.popen.pid).children(recursive=True)}
    p.signal(signal.SIGINT)
    assert p.popen.wait(30) == 0, p.output[-2000:]
    assert any(ln.startswith('[launch] done (received SIGINT): every process stopped cleanly')
               for ln in p.lines), p.output[-2000:]
    for pid in descendants:
        wait_until(lambda pid=pid: gone(pid), 10, f'launched process {pid} to be gone')


def test_a_crashing_node_fails_the_launch_and_is_named(tmp_path, env, procs):
    profile = talkers(tmp_path, '  - {name: talker_c, module: launch_talker}\n',
                      'talker_c:\n  ros__parameters:\n    topic: /launch_test/c\n'
                      '    crash_after_s: 1.0\n')
    p = procs.cli('launch', '--profile-file', str(profile), '--duration', '120', env=env)
    rc = p.popen.wait(START_S + 30)
    assert rc == 1, p.output[-2000:]
    assert '[talker_c] RuntimeError: talker_c crashes on purpose' in p.lines
    assert p.lines[-1] == ('inflasense launch: error: talker_c exited with status 1 (its last '
                           'line: RuntimeError: talker_c crashes on purpose)')
    assert '[launch] shutting down (talker_c failed)' in p.lines
    pids = started(p.output, 'talker_a') + started(p.output, 'talker_b')
    assert pids and all(gone(pid) for pid in pids)


def test_a_teardown_cut_short_by_its_watchdog_warns_and_the_launch_exits_0(tmp_path, env, procs):
    """talker_c's destroy_node never returns, as a middleware teardown that hangs: run_node's
    watchdog prints the stacks and ends it; the launch names it in a warning, not a failure."""
    profile = talkers(tmp_path, '  - {name: talker_c, module: launch_talker}\n',
                      'talker_c:\n  ros__parameters:\n    topic: /launch_test/c\n'
                      '    hang_in_teardown: true\n')
    p = procs.cli('launch', '--profile-file', str(profile), env=env)
    for name in ('talker_a', 'talker_b', 'talker_c'):
        p.wait_for_output(f'[{name}] talker {name} up on /launch_test/', START_S)
    p.signal(signal.SIGINT)
    assert p.popen.wait(30) == 0, p.output[-3000:]
    assert '[talker_c] talker talker_c hangs in destroy_node' in p.lines
    assert '[talker_c] Timeout (0:00:04)!' in p.lines
    assert any(ln.startswith('[talker_c] ') and ln.endswith(' in destroy_node') for ln in p.lines)
    assert ('[launch] warning: talker_c: its middleware teardown (rclpy destroy_node, context '
            'shutdown) overran and its watchdog cut it short (stacks above), after the node had '
            'stopped and closed') in p.lines
    done = [ln for ln in p.lines if ln.startswith('[launch] done (received SIGINT): every '
                                                   'process stopped cleanly; the watchdog cut '
                                                   'short the middleware teardown of ')]
    assert len(done) == 1 and 'talker_c' in done[0], p.output[-2000:]


def test_record_keeps_the_bag_of_the_whole_run(tmp_path, env, procs, probe):
    from diagnostic_msgs.msg import DiagnosticArray
    probe.subscribe('/diagnostics', DiagnosticArray)
    bag = tmp_path / 'run'
    p = procs.cli('launch', '--profile-file', str(talkers(tmp_path)), '--record', str(bag),
                  env=env)
    # /diagnostics of both talkers (2 Hz each) is a contract topic, hence recorded.
    p.wait_for_output("[record] Subscribed to topic '/diagnostics'", START_S)

    def heard() -> set[str]:
        return {m.status[0].name for m in probe.messages('/diagnostics')}
    wait_until(lambda: heard() >= {'/talker_a', '/talker_b'}, START_S, 'both talkers')
    n0 = probe.count('/diagnostics')
    wait_until(lambda: probe.count('/diagnostics') >= n0 + 8, 30, 'two more seconds of talk')
    p.signal(signal.SIGINT)
    assert p.popen.wait(60) == 0, p.output[-2000:]
    # The recorder is stopped last: its final lines come after every node stopped.
    rec_last = max(i for i, ln in enumerate(p.lines) if ln.startswith('[record] '))
    node_last = max(i for i, ln in enumerate(p.lines) if ln.startswith('[talker_'))
    assert rec_last > node_last
    from inflasense_bag.bagio import deserialize
    msgs = [deserialize(m.data, m.msgtype) for m in BagReader(bag).messages(['/diagnostics'])]
    names = [m.status[0].name for m in msgs]
    # How soon the recorder matches each publisher is discovery's business (seconds under
    # load): the launcher's part is that the bag is complete and holds the run.
    assert len(names) >= 3 and set(names) <= {'/talker_a', '/talker_b'}, names
