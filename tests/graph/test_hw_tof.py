"""tof_node with ``backend: labjack`` and config/hardware.yaml, over a scripted T7 + VL6180X.

The node process imports the stand-in ``labjack.ljm`` (tests/fakes/pymods); the test moves the
target, takes it away, stops the interrupt and unplugs the T7 through the scenario file.
"""
from __future__ import annotations

import math

import pytest
from conftest import ROOT, wait_until
from fakes.rig import child_env, diag, write_json

pytestmark = pytest.mark.graph


def test_tof_node_on_labjack_ranges_reports_faults_and_recovers(procs, probe, tmp_path):
    pytest.importorskip('inflasense_tof.node')
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import Range
    scen = tmp_path / 't7.json'
    write_json(scen, plugged=True, distance_mm=80)
    env = child_env(INFLASENSE_FAKE_T7=str(scen),
                     INFLASENSE_FAKE_T7_STATE=str(tmp_path / 'state.json'))
    probe.subscribe('/tof/range', Range)
    probe.subscribe('/diagnostics', DiagnosticArray)
    hw = str(ROOT / 'src/inflasense_bringup/config/hardware.yaml')
    node = procs.node('inflasense_tof.node', '--params-file', hw,
                      env=env)

    def ranges():
        return [m.range for m in probe.messages('/tof/range')]

    wait_until(lambda: len(ranges()) >= 10, 60, lambda: f'/tof/range; node said:\n{node.output}')
    msg = probe.messages('/tof/range')[-1]
    assert msg.range == pytest.approx(0.080) and msg.radiation_type == Range.INFRARED
    assert msg.header.frame_id == 'inflasense_tof'

    write_json(scen, plugged=True, distance_mm=400)          # nothing in front: REP 117 +inf
    wait_until(lambda: math.isinf(ranges()[-1]) and ranges()[-1] > 0, 20, '+inf range')

    write_json(scen, plugged=True, distance_mm=80, never_interrupt=True)
    wait_until(lambda: '0x04F' in diag(probe, 'tof_node').get('last_error', ''), 20,
               lambda: f'the missing interrupt in /diagnostics: {diag(probe, "tof_node")}')
    # the fault stays reported through the sensor's re-initialisations: three reports later
    # (1 Hz) the newest still names it, and the node's level is ERROR
    n_diag = len(probe.messages('/diagnostics'))
    wait_until(lambda: len(probe.messages('/diagnostics')) >= n_diag + 3, 20,
               'three more /diagnostics reports')
    status = next(s for s in probe.messages('/diagnostics')[-1].status if 'tof_node' in s.name)
    values = {kv.key: kv.value for kv in status.values}
    assert '0x04F' in values['last_error'] and status.level == DiagnosticStatus.ERROR, values

    write_json(scen, plugged=False, distance_mm=80)          # T7 unplugged
    wait_until(lambda: diag(probe, 'tof_node').get('connected') == 'False', 20,
               lambda: f'connected False in /diagnostics: {diag(probe, "tof_node")}')
    n = len(ranges())

    write_json(scen, plugged=True, distance_mm=55)           # back (power-cycled VL6180X)
    wait_until(lambda: len(ranges()) > n + 5 and ranges()[-1] == pytest.approx(0.055), 30,
               'ranges after the T7 came back')
    wait_until(lambda: diag(probe, 'tof_node').get('connected') == 'True', 20,
               'connected True in /diagnostics again')
    assert node.popen.poll() is None
