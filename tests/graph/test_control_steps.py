"""The closed loop in simulation with real processes, on mocap feedback: ``inflasense launch sim``
in lockstep on sim time without the camera pipeline (sim_node, mocap_node (sim), pressure_node,
elongation_ctrl_node, setpoint_sequence and the recorder), a short step series, then the control
figures of ``inflasense evaluate`` on the recording.

Lockstep makes the figures the controller's own: the same on an idle or a loaded machine (the
sim-time tests prove the recordings identical), as long as no participant was stepped past. The
loop's figures on the wall clock depend on the machine's load and are not asserted here;
``launch --realtime`` is run by the sim-time tests.
"""
from __future__ import annotations

import json

import pytest
from conftest import run_cli

from inflasense_bag.bagio import BagReader, deserialize

pytestmark = pytest.mark.graph

STEPS_M = (0.040, 0.060, 0.050)
HOLD_S = 5.0
START_DELAY_S = 1.0
#: sim time of the run: the series, its start delay and a margin for the first feedback
DURATION_S = START_DELAY_S + HOLD_S * len(STEPS_M) + 1.0


def test_step_series_on_mocap_feedback(tmp_path):
    bag = tmp_path / 'steps'
    skip = [a for n in ('camera_node', 'features_node', 'estimator_node', 'tof_node')
            for a in ('--skip', n)]
    r = run_cli('launch', 'sim', '--duration', f'{DURATION_S:g}', '--record', str(bag), *skip,
                '-p', 'elongation_ctrl_node.feedback:=mocap',
                '-p', 'setpoint_sequence.z_m:=[' + ', '.join(map(str, STEPS_M)) + ']',
                '-p', f'setpoint_sequence.hold_s:={HOLD_S}',
                '-p', f'setpoint_sequence.start_delay_s:={START_DELAY_S}',
                '-p', 'setpoint_sequence.wait_for_feedback:=mocap', timeout=240)
    assert r.returncode == 0, r.stderr[-4000:]
    assert 'sequence done' in r.stderr, r.stderr[-3000:]
    # nobody was stepped past nor stalled: the run was in lockstep throughout
    assert 'stepping without' not in r.stderr and 'no progress' not in r.stderr, r.stderr[-3000:]
    out = tmp_path / 'steps.json'
    r = run_cli('evaluate', str(bag), '--json', str(out), timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    print(r.stdout)
    m = json.loads(out.read_text())['control']
    assert m['truth_topic'] == '/mocap/pose'
    assert m['n_steps'] == len(STEPS_M) and m['n_steps_without_settled'] == 0
    assert m['settled_rmse_mm'] <= 1.0
    assert m['osc_p2p_50mm_mm'] < 1.0
    assert m['max_pressure_gauge_pa'] < 400.0 and m['max_sim_pressure_gauge_pa'] < 400.0

    duties, setpoints, answers = [], [], 0
    with BagReader(bag) as reader:
        for msg in reader.messages():
            if msg.topic == '/valves/duty':
                duties.append(deserialize(msg.data, msg.msgtype))
            elif msg.topic == '/elongation/setpoint':
                setpoints.append(round(deserialize(msg.data, msg.msgtype).point.z, 6))
            elif msg.topic == '/pressure/setpoint':
                answers += 1
    assert list(dict.fromkeys(setpoints)) == list(STEPS_M)
    assert duties and duties[0].layout.dim[0].label == 'valve'
    assert all(len(d.data) == 2 and 0.0 <= min(d.data) and max(d.data) <= 1.0 for d in duties)
    # the controller answers every 20 ms step of sim time, the series and around it
    assert answers >= 50 * HOLD_S * len(STEPS_M)
