"""The sim profile on sim time: /clock, lockstep order, the same run under load, real time.

Two ``inflasense launch sim --duration 3 --record`` runs with the same seed and model, the second
beside two CPU-bound processes, must record the same messages (every topic but /diagnostics, byte
for byte, in order); every 20 ms frame of sim time has its estimate, and the controller's answer
to it is stamped one control period later.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from conftest import run_cli, wait_until
from helpers.reliability_model import sim_model

from inflasense_bag.bagio import BagReader, deserialize
from inflasense_common.lockstep import SIM_EPOCH_NS
from inflasense_common.stamps import to_ns

pytestmark = pytest.mark.graph

MS = 1_000_000
DURATION_S = 3.0


@pytest.fixture(scope='module')
def model_path(tmp_path_factory) -> Path:
    return sim_model(tmp_path_factory.mktemp('model'))


def launch(bag: Path, model: Path, *extra: str, duration_s: float = DURATION_S) -> str:
    r = run_cli('launch', 'sim', '--duration', f'{duration_s:g}', '--record', str(bag),
                '-p', f'estimator_node.model_path:={model}', *extra, timeout=240)
    assert r.returncode == 0, r.stderr[-4000:]
    return r.stderr


def messages(bag: Path) -> dict[str, list[tuple[int, str, bytes]]]:
    out: dict[str, list[tuple[int, str, bytes]]] = defaultdict(list)
    with BagReader(bag) as reader:
        for m in reader.messages():
            if m.topic != '/diagnostics':
                out[m.topic].append((m.t_ns, m.msgtype, m.data))
    return out


def stamps(msgs: list[tuple[int, str, bytes]]) -> list[int]:
    return [to_ns(deserialize(data, msgtype).header.stamp) for _, msgtype, data in msgs]


#: where two_runs recorded (its value stays the messages)
_BAGS: dict[str, Path] = {}


@pytest.fixture(scope='module')
def two_runs(model_path, tmp_path_factory):
    tmp = tmp_path_factory.mktemp('lockstep')
    quiet = launch(tmp / 'quiet', model_path)
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
    try:
        loaded = launch(tmp / 'loaded', model_path)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    _BAGS['quiet'] = tmp / 'quiet'
    return (quiet, messages(tmp / 'quiet')), (loaded, messages(tmp / 'loaded'))


def test_every_frame_of_sim_time_is_estimated_and_stamped_in_sim_time(two_runs):
    (out, msgs), _ = two_runs
    frames = int(DURATION_S * 50) + 1
    assert stamps(msgs['/estimate/position']) == [SIM_EPOCH_NS + k * 20 * MS
                                                  for k in range(frames)]
    assert stamps(msgs['/features']) == stamps(msgs['/estimate/position'])
    assert len(msgs['/mocap/pose']) == len(msgs['/sim/pose']) == int(DURATION_S * 200) + 1
    assert stamps(msgs['/mocap/shape']) == stamps(msgs['/mocap/pose'])    # one beside each pose
    # the bag itself is stamped in sim time (the recorder on /clock)
    end = SIM_EPOCH_NS + int(DURATION_S * 1e9)
    assert all(SIM_EPOCH_NS <= t <= end for ms in msgs.values() for t, _, _ in ms)
    assert 'real-time factor' in out


def test_the_controller_answers_each_frame_one_control_period_later(two_runs):
    (_, msgs), _ = two_runs
    setpoints = stamps(msgs['/pressure/setpoint'])
    estimates = stamps(msgs['/estimate/position'])
    assert len(setpoints) > 50, 'the loop never started'
    # from its first answer on, one per frame, stamped with the instant it takes effect
    first = estimates.index(setpoints[0] - 20 * MS)
    assert setpoints == [t + 20 * MS for t in estimates[first:]]
    # the pressure loop acted at every 10 ms step: one duty each, plus the final safe one
    assert len(msgs['/valves/duty']) == int(DURATION_S * 100) + 2
    assert stamps(msgs['/pressure/measured']) == [SIM_EPOCH_NS + k * 10 * MS
                                                  for k in range(int(DURATION_S * 100) + 1)]


def test_a_loaded_machine_records_the_same_run(two_runs):
    (_, quiet), (loaded_out, loaded) = two_runs
    assert sorted(quiet) == sorted(loaded)
    for topic in quiet:
        # compared as messages: the CDR padding bytes of a string are not always the same
        a = [deserialize(d, t) for _, t, d in quiet[topic]]
        b = [deserialize(d, t) for _, t, d in loaded[topic]]
        assert len(a) == len(b), topic
        diff = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
        assert diff is None, f'{topic}: message {diff} of {len(a)} differs'
    assert 'real-time factor' in loaded_out


def test_realtime_runs_on_the_wall_clock(model_path, tmp_path, procs, probe):
    from geometry_msgs.msg import PointStamped

    from inflasense_common.contract import qos
    probe.subscribe('/estimate/position', PointStamped, qos('/estimate/position'))
    probe.subscribe('/elongation/setpoint', PointStamped, qos('/elongation/setpoint'))
    t0 = time.time_ns()
    bag = tmp_path / 'rt'
    run = procs.cli('launch', 'sim', '--realtime', '--record', str(bag),
                    '-p', f'estimator_node.model_path:={model_path}')
    # the nodes start within seconds, or tens of seconds on a loaded machine: run until the
    # recorder has subscribed (it subscribes as publishers appear, after the probe) to the
    # setpoints, which make the bag a control recording, and two of them (republished at
    # 2 Hz) have gone out since; and to the estimates, then 30 estimates more; then stop as a
    # user would (Ctrl-C)
    run.wait_for_output("[record] Subscribed to topic '/elongation/setpoint'", 120)
    t_sub = time.monotonic()
    wait_until(lambda: sum(t > t_sub for t, _ in probe.received['/elongation/setpoint']) >= 2
               or run.popen.poll() is not None, 30, 'two setpoints after the recorder subscribed')
    run.wait_for_output("[record] Subscribed to topic '/estimate/position'", 120)
    wait_until(lambda: probe.count('/estimate/position') >= 1 or run.popen.poll() is not None,
               120, 'estimates from the launch on the wall clock')
    n0 = probe.count('/estimate/position')
    wait_until(lambda: probe.count('/estimate/position') >= n0 + 30
               or run.popen.poll() is not None, 60, '30 estimates after the recorder subscribed')
    assert run.stop(timeout=40) == 0, run.output[-4000:]
    assert 'every process stopped cleanly' in run.output, run.output[-3000:]
    msgs = messages(bag)
    assert msgs.get('/elongation/setpoint'), sorted(msgs)    # a control recording
    est = stamps(msgs['/estimate/position'])
    assert len(est) >= 20           # the recorder may have matched the estimator after the probe
    assert all(t0 < t < time.time_ns() for t in est)     # capture times on the wall clock
    # evaluate takes a recording of either kind
    r = run_cli('evaluate', str(bag), '--json', str(tmp_path / 'rt.json'))
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / 'rt.json').read_text())['estimated'] == len(est)


def test_evaluate_takes_a_lockstep_recording(two_runs, tmp_path):
    (_, msgs), _ = two_runs
    bag = _BAGS['quiet']
    r = run_cli('evaluate', str(bag), '--json', str(tmp_path / 'q.json'))
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / 'q.json').read_text())
    assert out['estimated'] == len(msgs['/estimate/position'])
    assert 'control' in out


def test_the_simulator_names_the_participant_it_waits_for(procs):
    p = procs.node('inflasense_sim.node', '-p', 'lockstep:=true',
                   '-p', 'lockstep_participants:=[ghost_node]',
                   '-p', 'stall_warn_s:=0.5')
    p.wait_for_output('waiting for participants ghost_node', 30)


def test_play_clock_drives_a_sim_time_node_in_the_bag_time(procs, probe, tmp_path):
    """``play --clock``: /clock from the bag's time; an elongation loop on sim time steps in
    it, on the mocap poses of the bag, and answers stamped in it (one period later)."""
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure

    from inflasense_bag.bagio import BagWriter
    from inflasense_common.contract import qos
    from inflasense_common.messages import pose_stamped
    from inflasense_common.stamps import fill_stamp
    t0 = 1_600_000_000 * 1_000_000_000            # another epoch than the simulator's
    bag = tmp_path / 'replay'
    with BagWriter(bag) as w:
        w.add_topic('/mocap/pose', 'geometry_msgs/msg/PoseStamped')
        w.add_topic('/elongation/setpoint', 'geometry_msgs/msg/PointStamped')
        for k in range(400):                       # 2 s at 200 Hz
            t = t0 + k * 5 * MS
            w.write_msg('/mocap/pose', t, pose_stamped(t, 'inflasense_base', (0, 0, 0.04),
                                                       (0, 0, 0, 1)))
            if k % 50 == 0:
                sp = PointStamped()
                fill_stamp(sp.header.stamp, t)
                sp.point.z = 0.05
                w.write_msg('/elongation/setpoint', t, sp)
    probe.subscribe('/clock', Clock, qos=100)
    probe.subscribe('/pressure/setpoint', FluidPressure, qos('/pressure/setpoint'))
    procs.node('inflasense_elongation_ctrl.node', '-p', 'use_sim_time:=true',
               '-p', 'feedback:=mocap')
    play = procs.cli('play', str(bag), '--clock', '100', '--wait-subscribers', '1')
    wait_until(lambda: play.popen.poll() is not None, 60, 'play to finish')
    assert play.popen.returncode == 0, play.output
    clocks = [to_ns(m.clock) for m in probe.messages('/clock')]
    assert len(clocks) > 100 and clocks == sorted(clocks)
    assert t0 <= clocks[0] and clocks[-1] <= t0 + 2100 * MS
    wait_until(lambda: probe.count('/pressure/setpoint') > 20, 10, 'answers of the loop')
    answers = [to_ns(m.header.stamp) for m in probe.messages('/pressure/setpoint')]
    assert all(t0 < t <= t0 + 2100 * MS and (t - t0) % (20 * MS) == 0 for t in answers)


def test_a_participant_that_ends_does_not_hold_the_others(model_path, tmp_path):
    """setpoint_sequence ends with its series (exit_when_done): its last report releases the
    controllers that waited for its answers, and the run goes on to its end."""
    out = launch(tmp_path / 'seq', model_path, '-p', 'setpoint_sequence.hold_s:=0.4',
                 '-p', 'setpoint_sequence.start_delay_s:=0.2', duration_s=4.5)
    assert 'sequence done' in out
    assert 'stepping without' not in out and 'no progress' not in out, out[-3000:]
    assert len(messages(tmp_path / 'seq')['/estimate/position']) == int(4.5 * 50) + 1
