"""mocap_node with ``backend: vicon`` and config/hardware.yaml over a scripted Vicon: poses in
metres in inflasense_base through the static transform, latency-compensated stamps, occlusion
and a Vicon that goes away and comes back."""
from __future__ import annotations

import time

import pytest
from conftest import ROOT, wait_until
from fakes.fake_vicon import worker_env, write_scenario
from fakes.rig import diag

from inflasense_mocap_bridge.transform import WorldToBase

pytestmark = pytest.mark.graph
BODY_MM = [412.0, -87.5, 1203.0, 0.0, 0.0, 0.0, 1.0]
ORIGIN, QUAT = [0.4, -0.1, 1.15], [0.0, 0.0, 0.70710678, 0.70710678]   # base turned 90 deg


def test_mocap_node_on_vicon(procs, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    scen = tmp_path / 'vicon.json'
    write_scenario(scen, up=True, rate_hz=200, bodies={'inflasense': BODY_MM})
    probe.subscribe('/mocap/pose', PoseStamped)
    probe.subscribe('/diagnostics', DiagnosticArray)
    node = procs.node('inflasense_mocap_bridge.node', '--params-file',
                      str(ROOT / 'src/inflasense_bringup/config/hardware.yaml'),
                      '-p', f'base_origin_m:={ORIGIN}', '-p', f'base_quat_xyzw:={QUAT}',
                      env=worker_env(scen))
    wait_until(lambda: probe.count('/mocap/pose') >= 50, 60,
               lambda: f'/mocap/pose; node said:\n{node.output[-2000:]}')
    m = probe.messages('/mocap/pose')[-1]
    want = WorldToBase(tuple(ORIGIN), tuple(QUAT)).point([v / 1000 for v in BODY_MM[:3]])
    p = m.pose.position
    assert (p.x, p.y, p.z) == pytest.approx(want, abs=1e-9)
    assert want == pytest.approx((0.0125, -0.012, 0.053), abs=1e-9)      # by hand
    assert m.header.frame_id == 'inflasense_base'
    stamp = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
    assert 0 < time.time_ns() - stamp < 2e9

    write_scenario(scen, up=True, rate_hz=200, bodies={'inflasense': BODY_MM},
                   occluded=['inflasense'])
    wait_until(lambda: int(diag(probe, 'mocap_node').get('occluded', 0)) > 50, 20,
               lambda: f'occluded frames counted: {diag(probe, "mocap_node")}')
    n = probe.count('/mocap/pose')
    time.sleep(0.3)           # occluded frames are not published as poses
    assert probe.count('/mocap/pose') == n

    write_scenario(scen, up=False, bodies={'inflasense': BODY_MM})        # Vicon gone
    wait_until(lambda: diag(probe, 'mocap_node').get('connected') == 'False', 20,
               'connected False')
    write_scenario(scen, up=True, rate_hz=200, bodies={'inflasense': BODY_MM})
    wait_until(lambda: probe.count('/mocap/pose') > n + 50, 30, 'poses after the Vicon is back')
    node.stop()
    assert node.ended_cleanly(), node.output[-2000:]
