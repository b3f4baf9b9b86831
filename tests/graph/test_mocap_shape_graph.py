"""mocap_node with ``backend: vicon`` and ``shape_subjects`` over a scripted Vicon: every fabric
layer on /mocap/shape in inflasense_base, beside /mocap/pose, an occluded ring NaN."""
from __future__ import annotations

import math

import pytest
from conftest import ROOT, wait_until
from fakes.fake_vicon import RING_SUBJECTS, ring_bodies, worker_env, write_scenario
from fakes.rig import diag

from inflasense_mocap_bridge.transform import WorldToBase

pytestmark = pytest.mark.graph
BODY_MM = [412.0, -87.5, 1233.0, 0.0, 0.0, 0.0, 1.0]
ORIGIN, QUAT = [0.4, -0.1, 1.15], [0.0, 0.0, 0.70710678, 0.70710678]   # base turned 90 deg


def test_mocap_node_publishes_the_layers_of_the_shape_subjects(procs, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped

    from inflasense_common.stamps import to_ns
    scen = tmp_path / 'vicon.json'
    rings = ring_bodies()
    write_scenario(scen, up=True, rate_hz=200, bodies={'inflasense': BODY_MM, **rings})
    probe.subscribe('/mocap/pose', PoseStamped)
    probe.subscribe('/mocap/shape', PoseArray)
    probe.subscribe('/diagnostics', DiagnosticArray)
    subjects = '[' + ','.join(RING_SUBJECTS) + ']'
    node = procs.node('inflasense_mocap_bridge.node', '--params-file',
                      str(ROOT / 'src/inflasense_bringup/config/hardware.yaml'),
                      '-p', f'base_origin_m:={ORIGIN}', '-p', f'base_quat_xyzw:={QUAT}',
                      '-p', f'shape_subjects:={subjects}', env=worker_env(scen))
    wait_until(lambda: probe.count('/mocap/shape') >= 50, 60,
               lambda: f'/mocap/shape; node said:\n{node.output[-2000:]}')
    tf = WorldToBase(tuple(ORIGIN), tuple(QUAT))
    m = probe.messages('/mocap/shape')[-1]
    assert m.header.frame_id == 'inflasense_base' and len(m.poses) == 4
    for pose, name in zip(m.poses, RING_SUBJECTS, strict=True):
        b = rings[name]
        want_p = tf.point([v / 1000 for v in b[:3]])
        want_q = tf.orientation(b[3:7])
        p, q = pose.position, pose.orientation
        assert (p.x, p.y, p.z) == pytest.approx(want_p, abs=1e-9)
        assert (q.x, q.y, q.z, q.w) == pytest.approx(want_q, abs=1e-7)
    zs = [p.position.z for p in m.poses]
    assert zs == sorted(zs) and zs[0] > 0.0                 # base up, above the base's origin
    # the header of a /mocap/pose message: the same frame, the same stamp
    stamps = {to_ns(p.header.stamp) for p in probe.messages('/mocap/pose')}
    assert to_ns(m.header.stamp) in stamps

    write_scenario(scen, up=True, rate_hz=200, bodies={'inflasense': BODY_MM, **rings},
                   occluded=['ring2'])

    def holed() -> bool:
        last = probe.messages('/mocap/shape')[-1].poses
        return math.isnan(last[1].position.x)
    wait_until(holed, 20, 'ring2 NaN on /mocap/shape')
    last = probe.messages('/mocap/shape')[-1]
    assert len(last.poses) == 4 and math.isnan(last.poses[1].orientation.w)
    assert all(math.isfinite(last.poses[i].position.z) for i in (0, 2, 3))
    wait_until(lambda: int(diag(probe, 'mocap_node').get('layers_occluded', 0)) > 10, 20,
               lambda: f'occluded layers counted: {diag(probe, "mocap_node")}')
    node.stop()
    assert node.ended_cleanly(), node.output[-2000:]
