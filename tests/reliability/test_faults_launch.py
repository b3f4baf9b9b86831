"""Faults under a running ``inflasense launch sim`` (the whole closed loop, real processes).

- SIGKILL of each node the profile marks respawn (camera, features, estimator, tof, mocap): the
  launcher starts it again within 2 s, its topic flows again and so do the other nodes' (in
  lockstep: the simulator goes on once the new node joins, and so do the nodes downstream of it
  that waited for what it held when it died); the others are left alone.
- SIGKILL of a node not marked respawn (elongation_ctrl_node, a controller): the launch stops,
  names it and its status in one line, exits 1, and the valves end in the safe state.
- With ``--keep-going --realtime``: a camera that stops delivering (SIGSTOP) makes the
  elongation loop go open loop and then vent (setpoint 0 Pa gauge) and recover when frames
  come back (SIGCONT); a mocap dropout stops only /mocap/pose; SIGKILL of elongation_ctrl_node
  leaves pressure_node without setpoints: its own watchdog vents the actuator.
"""
from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest
from conftest import wait_until
from helpers.reliability_model import sim_model

from inflasense_common.contract import P_ATM_PA
from inflasense_common.stamps import to_ns

pytestmark = pytest.mark.graph

START_S = 90.0        # nine nodes starting on a loaded 2-core machine
SAFE = (0.0, 1.0)
RESPAWNED = {'camera_node': '/camera/camera_info', 'features_node': '/features',
             'estimator_node': '/estimate/position', 'tof_node': '/tof/range',
             'mocap_node': '/mocap/pose'}


@pytest.fixture(scope='module')
def model_path(tmp_path_factory) -> Path:
    return sim_model(tmp_path_factory.mktemp('model'))


def pids(proc, name: str) -> list[int]:
    return [int(p) for p in re.findall(rf'\[launch\] (?:started|respawned) {name} \(pid (\d+)\)',
                                       proc.output)]


def subscribe_all(probe):
    from geometry_msgs.msg import PointStamped, PoseStamped
    from sensor_msgs.msg import CameraInfo, FluidPressure, Image, Range
    from std_msgs.msg import Float32MultiArray
    for topic, cls in (('/camera/camera_info', CameraInfo), ('/features', Image),
                       ('/estimate/position', PointStamped), ('/tof/range', Range),
                       ('/mocap/pose', PoseStamped), ('/valves/duty', Float32MultiArray),
                       ('/pressure/setpoint', FluidPressure), ('/sim/pressure', FluidPressure)):
        probe.subscribe(topic, cls, qos=100)


def launch(procs, probe, model: Path, *extra: str):
    subscribe_all(probe)
    p = procs.cli('launch', 'sim', '-p', f'estimator_node.model_path:={model}', *extra)
    wait_until(lambda: all(probe.count(t) > 3 for t in RESPAWNED.values())
               and probe.count('/pressure/setpoint') > 3, START_S,
               lambda: 'every topic of the sim graph to flow\n' + '\n'.join(p.lines[-30:]))
    return p


def flows_again(probe, topic: str, after: float, timeout: float, what: str, launched) -> None:
    """A message on ``topic`` that arrived after the monotonic time ``after``; else a failure
    that shows the launch's last lines (which node did what, at the moment of the failure)."""
    try:
        wait_until(lambda: any(t > after for t, _ in probe.received[topic][-5:]), timeout, what)
    except pytest.fail.Exception:
        pytest.fail(f'timed out after {timeout:.1f} s waiting for {what}; the launch\'s last '
                    'lines:\n' + '\n'.join(launched.lines[-40:]))


def gauge(probe, topic: str) -> list[float]:
    return [m.fluid_pressure - P_ATM_PA for m in probe.messages(topic)]


def test_sigkill_of_every_node_kind_under_launch_sim(procs, probe, model_path):
    p = launch(procs, probe, model_path)
    others = {n: pids(p, n)[-1] for n in ('sim_node', 'pressure_node', 'elongation_ctrl_node')}
    respawn_s = {}
    for name in RESPAWNED:
        (old,) = pids(p, name)
        t_kill = time.monotonic()
        os.kill(old, signal.SIGKILL)
        wait_until(lambda n=name: len(pids(p, n)) == 2, 2.0,
                   lambda n=name: f'{n} to be respawned within 2 s\n' + '\n'.join(p.lines[-10:]))
        respawn_s[name] = time.monotonic() - t_kill
        assert f'[launch] {name} exited with status -9 (SIGKILL); respawning in 1 s' in p.lines
        t_new = time.monotonic()
        # its own topic, and every other: nothing downstream waits for what it held
        for other in RESPAWNED.values():
            flows_again(probe, other, t_new + 0.5, START_S, f'{other} after {name} respawned', p)
    print('respawn after SIGKILL (s):', {n: round(v, 2) for n, v in respawn_s.items()})
    for name, pid in others.items():               # never touched
        assert pids(p, name) == [pid]

    # a node that is not respawned: the launch reports it and stops everything, valves safe
    os.kill(others['elongation_ctrl_node'], signal.SIGKILL)
    assert p.popen.wait(60) == 1, '\n'.join(p.lines[-30:])
    assert p.lines[-1].startswith(
        'inflasense launch: error: elongation_ctrl_node exited with status -9 (SIGKILL)'), \
        p.lines[-5:]
    assert '[launch] shutting down (elongation_ctrl_node failed)' in p.lines
    duties = [tuple(m.data) for m in probe.messages('/valves/duty')]
    assert duties[-1] == SAFE, duties[-5:]
    assert not any('Traceback' in ln for ln in p.lines), p.output[-3000:]


def test_camera_and_mocap_dropouts_and_a_crashed_controller(procs, probe, model_path):
    # on the wall clock: in lockstep a stopped camera stops sim time with it, and nothing goes
    # stale (the reaction to a dropout is a real-time matter)
    p = launch(procs, probe, model_path, '--keep-going', '--realtime')
    cam, mocap, ctrl = (pids(p, n)[-1] for n in ('camera_node', 'mocap_node',
                                                 'elongation_ctrl_node'))
    wait_until(lambda: max(gauge(probe, '/sim/pressure')[-20:], default=0.0) > 60.0, 60,
               'the loop to inflate the actuator')

    # the camera stops delivering: open loop on the feedforward, then vent; back when it is back
    os.kill(cam, signal.SIGSTOP)
    try:
        t_stop = time.monotonic()
        p.wait_for_output('[elongation_ctrl_node] [WARN]', 10)
        wait_until(lambda: any('camera feedback stale' in ln for ln in p.lines), 10,
                   'the stale-feedback warning')
        wait_until(lambda: any(t > t_stop and m.fluid_pressure - P_ATM_PA == 0.0
                               for t, m in probe.received['/pressure/setpoint'][-10:]), 10,
                   'the elongation loop to command venting (0 Pa gauge)')
        n_est = probe.count('/estimate/position')
        assert pids(p, 'camera_node') == [cam]    # a stopped process is not restarted
    finally:
        os.kill(cam, signal.SIGCONT)
    t_cont = time.monotonic()
    flows_again(probe, '/estimate/position', t_cont, 30, 'estimates after SIGCONT', p)
    assert probe.count('/estimate/position') > n_est
    wait_until(lambda: any('camera feedback back' in ln for ln in p.lines), 15,
               'the loop to take its feedback back')

    # a mocap dropout: ground truth stops, the loop (camera feedback) goes on
    os.kill(mocap, signal.SIGSTOP)
    try:
        t_stop = time.monotonic()
        stop_ns = time.time_ns()
        time_gap = t_stop + 1.5
        wait_until(lambda: time.monotonic() > time_gap, 5, '1.5 s of dropout')
        # nothing is published while it is stopped: no pose stamped (wall clock, --realtime)
        # after the stop, beyond a batch of states; what was in flight may still be arriving
        late = [to_ns(m.header.stamp) for m in probe.messages('/mocap/pose')
                if to_ns(m.header.stamp) > stop_ns + 100_000_000]
        assert not late, f'{len(late)} /mocap/pose stamped after the SIGSTOP'
        flows_again(probe, '/estimate/position', t_stop + 0.5, 10, 'estimates during dropout', p)
    finally:
        os.kill(mocap, signal.SIGCONT)
    flows_again(probe, '/mocap/pose', time.monotonic(), 20, '/mocap/pose after the dropout', p)

    # the elongation controller crashes: pressure_node's own watchdog vents
    wait_until(lambda: max(gauge(probe, '/sim/pressure')[-20:], default=0.0) > 60.0, 60,
               'the actuator inflated again')
    os.kill(ctrl, signal.SIGKILL)
    t_kill = time.monotonic()
    p.wait_for_output('[launch] elongation_ctrl_node exited with status -9 (SIGKILL)', 10)
    n0 = probe.count('/valves/duty')
    wait_until(lambda: SAFE in [tuple(m.data) for m in probe.messages('/valves/duty')[n0:]], 10,
               'the safe duty after the controller died')
    t_safe = next(t for t, m in probe.received['/valves/duty'][n0:] if tuple(m.data) == SAFE)
    print(f'safe duty {t_safe - t_kill:.2f} s after SIGKILL of elongation_ctrl_node')
    assert t_safe - t_kill < 0.5 + 1.0          # setpoint_timeout_s 0.5, slack for the load
    p.wait_for_output('run -> stale_setpoint', 10)
    wait_until(lambda: gauge(probe, '/sim/pressure')[-1] < 40.0, 30, 'the actuator to vent')
    k = probe.count('/valves/duty')
    wait_until(lambda: probe.count('/valves/duty') > k + 50, 10, 'more duties')
    assert all(tuple(m.data) == SAFE for m in probe.messages('/valves/duty')[k:])
    assert pids(p, 'elongation_ctrl_node') == [ctrl]       # not respawned
    assert p.popen.poll() is None                          # --keep-going: the rest runs on
    p.signal(signal.SIGINT)
    assert p.popen.wait(60) == 1, '\n'.join(p.lines[-20:])  # a node failed during the run
    assert not any('Traceback' in ln for ln in p.lines), p.output[-3000:]


def test_repeated_clean_stops_of_launch_sim(procs, probe, model_path):
    """Stops of the whole busy graph (SIGINT, SIGTERM, SIGINT) once every topic flows: exit 0,
    every process stopped cleanly, no traceback (shutdown races of rcl show up here)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        p = launch(procs, probe, model_path)
        p.signal(sig)
        rc = p.popen.wait(60)
        p._t.join(2)
        assert rc == 0, '\n'.join(p.lines[-30:])
        assert any('every process stopped cleanly' in ln for ln in p.lines), p.lines[-5:]
        assert not any('Traceback' in ln for ln in p.lines), p.output[-3000:]
        for topic in list(probe.received):
            probe.received[topic].clear()
