"""sim_node with the sim backends of tof_node, mocap_node and camera_node: every topic they own,
at its rate, and the ground truth of every fabric layer on /mocap/shape."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import wait_until

pytestmark = pytest.mark.graph


def _rate(probe, topic: str, what: float, slack: float, timeout: float = 30.0) -> float:
    """Wait until ``topic`` arrives at >= slack * what Hz (over the last 2 s)."""
    wait_until(lambda: probe.count(topic) > 20, timeout, f'{topic} to arrive')
    wait_until(lambda: probe.rate(topic) >= slack * what, timeout,
               lambda: f'{topic} at >= {slack * what:.0f} Hz (now {probe.rate(topic):.1f})')
    return probe.rate(topic)


def test_sim_tof_mocap_publish_the_contract_topics_at_rate(procs, probe, capsys):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import CameraInfo, FluidPressure, Image, Range
    from std_msgs.msg import Float64MultiArray

    from inflasense_common.contract import qos
    from inflasense_common.stamps import to_ns
    from inflasense_sim.state import STATE_LABEL, STATE_LEN, SimState
    for topic, cls in (('/sim/state', Float64MultiArray), ('/sim/pose', PoseStamped),
                       ('/sim/pressure', FluidPressure), ('/tof/range', Range),
                       ('/mocap/pose', PoseStamped), ('/mocap/shape', PoseArray),
                       ('/diagnostics', DiagnosticArray),
                       ('/camera/image_raw', Image), ('/camera/camera_info', CameraInfo)):
        # a deep queue: on a loaded machine the probe's own callbacks fall behind, and a keep-last
        # queue of the publisher's depth would drop stamps the assertions below look for
        probe.subscribe(topic, cls, QoSProfile(depth=2000, reliability=qos(topic).reliability))
    sim = procs.node('inflasense_sim.node', '-p', 'scenario:=lateral', '-p', 'seed:=3')
    tof = procs.node('inflasense_tof.node', '-p', 'backend:=sim')
    mocap = procs.node('inflasense_mocap_bridge.node', '-p', 'backend:=sim')
    # a modest frame rate: rendering shares two cores with the rest of the graph
    cam = procs.node('inflasense_camera.node', '-p', 'backend:=sim', '-p', 'framerate:=10.0')
    rates = {t: _rate(probe, t, hz, slack) for t, hz, slack in (
        ('/sim/state', 100, 0.8), ('/sim/pose', 200, 0.8), ('/sim/pressure', 200, 0.8),
        ('/mocap/pose', 200, 0.7), ('/tof/range', 50, 0.7), ('/camera/image_raw', 10, 0.6))}
    with capsys.disabled():
        print('\nrates (Hz): ' + ', '.join(f'{t} {r:.0f}' for t, r in rates.items()))
    # /sim/state: the 200 Hz states in messages of state_batch (2) at 100 Hz, none missing
    wait_until(lambda: probe.count('/sim/state') >= 100, 20, '100 /sim/state messages')
    msgs = probe.messages('/sim/state')[-100:]
    assert msgs[-1].layout.dim[-1].label == STATE_LABEL
    t = [st.t_ns for m in msgs for st in SimState.batch_from_array(m.data)]
    assert len(t) > 1.5 * 100 and max(len(m.data) for m in msgs) >= 2 * STATE_LEN
    steps = np.diff(t)
    # every state in order on the 5 ms grid; a gap only where the sim skipped ahead (overload)
    assert np.all(steps > 0) and np.all(steps % 5_000_000 == 0)
    assert np.mean(steps == 5_000_000) > 0.95
    assert abs(t[-1] * 1e-9 - time.time()) < 2.0            # stamps are wall time
    pose = probe.messages('/sim/pose')[-1]
    assert pose.header.frame_id == 'inflasense_base' and 0.005 < pose.pose.position.z < 0.12
    pr = probe.messages('/sim/pressure')[-1]
    assert 101000 < pr.fluid_pressure < 102500              # absolute Pa
    rng = probe.messages('/tof/range')[-1]
    assert rng.radiation_type == Range.INFRARED and rng.header.frame_id == 'inflasense_tof'
    assert rng.field_of_view == pytest.approx(0.44)
    finite = [m.range for m in probe.messages('/tof/range') if math.isfinite(m.range)]
    assert finite and all(0.0 <= r <= 0.2 for r in finite)
    # mocap is the sim's poi with sub-mm error, matched by stamp
    def matched() -> list:
        sim_by_t = {to_ns(m.header.stamp): m.pose.position for m in probe.messages('/sim/pose')}
        return [(m.pose.position, sim_by_t[to_ns(m.header.stamp)])
                for m in probe.messages('/mocap/pose') if to_ns(m.header.stamp) in sim_by_t]
    wait_until(lambda: len(matched()) > 50, 20, 'more than 50 mocap poses matched by stamp')
    pairs = matched()
    assert max(abs(a.z - b.z) for a, b in pairs) < 1e-3
    # /mocap/shape: every layer of the state each mocap frame measured, beside its pose
    from inflasense_sim.mocap_model import true_shape

    def shapes_matched() -> list:
        states = {st.t_ns: st for m in probe.messages('/sim/state')
                  for st in SimState.batch_from_array(m.data)}
        return [(m, states[to_ns(m.header.stamp)]) for m in probe.messages('/mocap/shape')
                if to_ns(m.header.stamp) in states]
    wait_until(lambda: len(shapes_matched()) > 50, 20,
               'more than 50 /mocap/shape messages matched to /sim/state by stamp')
    pose_stamps = {to_ns(m.header.stamp) for m in probe.messages('/mocap/pose')}
    for m, st in shapes_matched():
        assert len(m.poses) == 4 and m.header.frame_id == 'inflasense_base'
        t = to_ns(m.header.stamp)
        assert t in pose_stamps or t > max(pose_stamps)     # each beside its frame's pose
        for pose, (tp, _) in zip(m.poses, true_shape(st), strict=True):
            p = pose.position
            assert max(abs(p.x - tp[0]), abs(p.y - tp[1]), abs(p.z - tp[2])) < 1e-3
    # camera frames are stamped with the state they show: a sim state's stamp
    img = probe.messages('/camera/image_raw')[-1]
    assert to_ns(img.header.stamp) % 1_000_000 == 0 and img.encoding == 'mono8'
    assert probe.count('/camera/camera_info') > 0
    # diagnostics of all the nodes, the sim saying it keeps real time
    names = {'/sim_node', '/tof_node', '/mocap_node', '/camera_node'}
    wait_until(lambda: names <= {st.name for d in probe.messages('/diagnostics')
                                 for st in d.status}, 10, 'diagnostics of the four nodes')
    simdiag = [st for d in probe.messages('/diagnostics') for st in d.status
               if st.name == '/sim_node'][-1]
    kv = {v.key: v.value for v in simdiag.values}
    def stamp_rate(topic: str) -> float:
        ts = sorted(to_ns(m.header.stamp) for m in probe.messages(topic))
        return (len(ts) - 1) / ((ts[-1] - ts[0]) * 1e-9)

    def steps_ms(topic: str) -> np.ndarray:
        ts = np.array(sorted(to_ns(m.header.stamp) for m in probe.messages(topic)))
        return np.diff(ts) / 1e6
    by_stamp = {t: stamp_rate(t) for t in ('/sim/pose', '/mocap/pose', '/tof/range')}
    # one state per 5 ms of sim time; a starved process skips ahead (rarely), never bunches
    sim_steps = steps_ms('/sim/pose')
    assert np.median(sim_steps) == 5.0 and np.mean(sim_steps == 5.0) > 0.9
    moc_steps = steps_ms('/mocap/pose')
    assert np.median(moc_steps) == 5.0 and np.mean(moc_steps == 5.0) > 0.8
    with capsys.disabled():
        print('rates by stamps (Hz): ' + ', '.join(f'{t} {r:.1f}' for t, r in by_stamp.items()))
        print(f"sim_node: lag {kv['lag_ms']} ms, cpu {kv['cpu_fraction']}, "
              f"skips {kv['skips']} ({kv['skipped_s']} s)")
    assert float(kv['sim_time_s']) > 1.0
    for p in (sim, tof, mocap, cam):
        assert p.popen.poll() is None, p.output[-2000:]


def test_control_scenario_applies_the_valve_duties(procs, probe):
    import rclpy  # noqa: F401
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    from inflasense_common.contract import qos
    probe.subscribe('/sim/pressure', FluidPressure, qos('/sim/pressure'))
    procs.node('inflasense_sim.node', '-p', 'scenario:=control')
    wait_until(lambda: probe.count('/sim/pressure') > 10, 30, '/sim/pressure')
    p0 = probe.messages('/sim/pressure')[-1].fluid_pressure
    pub = probe.node.create_publisher(Float32MultiArray, '/valves/duty', qos('/valves/duty'))
    msg = Float32MultiArray(data=[0.3, 0.0])
    msg.layout.dim = [MultiArrayDimension(label='valve', size=2, stride=2)]

    def pressed() -> bool:
        pub.publish(msg)
        return probe.messages('/sim/pressure')[-1].fluid_pressure > p0 + 100.0
    wait_until(pressed, 30, 'the pressure to rise under 30 % inlet duty', poll=0.05)
