"""The elongation loop's feedback guard in the live sim graph, in lockstep, with real processes.

Input handling: sim_node, mocap_node (sim), pressure_node, elongation_ctrl_node (camera
feedback), setpoint_sequence and tests/helpers/estimate_source.py in estimator_node's place
(the three /estimate/* topics from the mocap pose, bad in a window of sim time: the estimate
15 mm short and flagged, or with a large z std). With the guard the pressure setpoint holds
from the onset, vents hold_timeout_s later and resumes once the feedback is trusted again;
without it the loop chases the bad estimate.

End to end: ``inflasense launch sim`` (camera, features, estimator_node with its guard on a
model trained on a small generated data set) with the simulator's ``smear`` fault from
fault_at_s: the estimator's frames turn untrusted, the controller holds while the estimate runs
off, then vents.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from conftest import ROOT, run_cli, wait_until

from inflasense_bag.bagio import BagReader, deserialize
from inflasense_common.contract import P_ATM_PA
from inflasense_common.lockstep import SIM_EPOCH_NS
from inflasense_common.stamps import to_ns

pytestmark = pytest.mark.graph

PARAMS = str(ROOT / 'src' / 'inflasense_bringup' / 'config' / 'sim.yaml')
SOURCE = ROOT / 'tests' / 'helpers' / 'estimate_source.py'
PERIOD_S = 0.02
Z_SP = 0.05
BAD_FROM_S, BAD_UNTIL_S = 8.0, 12.0
HOLD_TIMEOUT_S = 2.0
VENT_RESUME_S = 1.0
DURATION_S = 15.0
PARTICIPANTS = ('mocap_node', 'estimate_source', 'pressure_node', 'elongation_ctrl_node',
                'setpoint_sequence')


def sim_s(stamp) -> float:
    return (to_ns(stamp) - SIM_EPOCH_NS) * 1e-9


def run_loop(procs, probe, *, guard: bool, bad: str = 'flag'):
    """The lockstep graph with the estimate source, to the end of DURATION_S of sim time.

    Returns ({answer stamp s: gauge Pa}, the controller's process)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure
    probe.subscribe('/pressure/setpoint', FluidPressure, qos=5000)
    probe.subscribe('/diagnostics', DiagnosticArray, qos=100)
    sim_time = ('-p', 'use_sim_time:=true')
    sim = procs.node('inflasense_sim.node', '--params-file', PARAMS, '-p', 'lockstep:=true',
                     '-p', 'lockstep_participants:=[' + ', '.join(PARTICIPANTS) + ']',
                     '-p', f'duration_s:={DURATION_S}', name='sim_node')
    procs.node('inflasense_mocap_bridge.node', '--params-file', PARAMS, *sim_time,
               name='mocap_node')
    procs.start([sys.executable, str(SOURCE), '--ros-args', *sim_time,
                 '-p', f'bad_from_s:={BAD_FROM_S}', '-p', f'bad_until_s:={BAD_UNTIL_S}',
                 '-p', f'bad:={bad}'], name='estimate_source')
    procs.node('inflasense_pressure.node', '--params-file', PARAMS, *sim_time,
               name='pressure_node')
    ctrl = procs.node('inflasense_elongation_ctrl.node', '--params-file', PARAMS, *sim_time,
                      '-p', 'feedback:=camera', '-p', f'guard:={str(guard).lower()}',
                      '-p', f'hold_timeout_s:={HOLD_TIMEOUT_S}',
                      '-p', f'vent_resume_s:={VENT_RESUME_S}', name='elongation_ctrl_node')
    procs.node('inflasense_elongation_ctrl.setpoint_sequence', '--params-file', PARAMS,
               *sim_time, '-p', f'z_m:=[{Z_SP}]', '-p', 'hold_s:=60.0',
               '-p', 'start_delay_s:=0.5', '-p', 'exit_when_done:=false',
               name='setpoint_sequence')
    wait_until(lambda: sim.popen.poll() is not None, 240,
               lambda: f'{DURATION_S:g} s of sim time\n' + sim.output[-2000:])
    assert sim.ended_cleanly(), sim.output[-2000:]
    assert 'stepping without' not in ctrl.output, ctrl.output[-2000:]
    answers = {round(sim_s(m.header.stamp), 3): m.fluid_pressure - P_ATM_PA
               for m in probe.messages('/pressure/setpoint')}
    # one answer a control period from the loop's start to the end: none lost on the way
    ts = sorted(answers)
    assert ts[-1] >= DURATION_S - PERIOD_S
    assert len(ts) == round((ts[-1] - ts[0]) / PERIOD_S) + 1
    return answers, ctrl


def between(answers, t0, t1):
    """The values stamped in [t0, t1) (s, to the ms)."""
    return [p for t, p in sorted(answers.items()) if t0 - 5e-4 <= t < t1 - 5e-4]


def ctrl_status(probe):
    out = []
    for arr in probe.messages('/diagnostics'):
        for st in arr.status:
            if st.name.endswith('elongation_ctrl_node'):
                out.append((st.message, {kv.key: kv.value for kv in st.values}))
    return out


@pytest.mark.parametrize('bad', ['flag', 'std'])
def test_controller_input_handling_holds_then_vents_then_resumes(procs, probe, bad):
    answers, ctrl = run_loop(procs, probe, guard=True, bad=bad)
    # the answer stamped t comes from the step at t - 20 ms on the frame of that instant:
    # the one stamped BAD_FROM_S is the last on a trusted frame
    p_onset = answers[BAD_FROM_S]
    assert 100.0 < p_onset < 300.0                   # the loop was holding 50 mm
    held = between(answers, BAD_FROM_S + PERIOD_S, BAD_FROM_S + HOLD_TIMEOUT_S + PERIOD_S)
    assert len(held) == round(HOLD_TIMEOUT_S / PERIOD_S)
    print(f'onset {p_onset:.1f} Pa, held {min(held):.1f} .. {max(held):.1f} Pa')
    assert max(abs(p - p_onset) for p in held) <= 0.5, held
    # vented from the step at BAD_FROM_S + HOLD_TIMEOUT_S (sim time: exactly there)
    t_vent = min(t for t, p in answers.items() if t > BAD_FROM_S and p == 0.0)
    assert t_vent == pytest.approx(BAD_FROM_S + HOLD_TIMEOUT_S + PERIOD_S, abs=PERIOD_S + 1e-6)
    t_back = BAD_UNTIL_S + VENT_RESUME_S + PERIOD_S
    assert all(p == 0.0 for p in between(answers, t_vent, t_back - PERIOD_S))
    # trusted again for vent_resume_s: the loop takes over (from the vented state: no jump
    # above what the feedforward and the held trim ask for)
    resumed = between(answers, t_back + PERIOD_S, DURATION_S)
    assert resumed and min(resumed) > 50.0 and max(resumed) < 350.0
    ctrl.wait_for_output('feedback guard: tracking -> holding', 10)
    ctrl.wait_for_output('feedback guard: holding -> vented', 10)
    ctrl.wait_for_output('feedback guard: vented -> tracking', 10)
    reason = 'image flagged out of distribution' if bad == 'flag' else 'z std 6.00 mm'
    assert reason in ctrl.output
    # /diagnostics: the state, its reason and the changes counted
    wait_until(lambda: any(v.get('guard_changes') == '3' for _, v in ctrl_status(probe)), 10,
               "the controller's diagnostics after the run")
    _, values = [s for s in ctrl_status(probe) if s[1].get('guard_changes') == '3'][-1]
    assert values['guard'] == 'tracking'
    assert values['guard_inputs'] == '/estimate/quality /estimate/pose'


def test_without_the_guard_the_loop_chases_the_bad_estimate(procs, probe):
    answers, ctrl = run_loop(procs, probe, guard=False)
    p_onset = answers[BAD_FROM_S]
    during = between(answers, BAD_FROM_S + PERIOD_S, BAD_FROM_S + HOLD_TIMEOUT_S + PERIOD_S)
    print(f'onset {p_onset:.1f} Pa, unguarded {min(during):.1f} .. {max(during):.1f} Pa')
    # the estimate reads 15 mm short: the loop pushes the pressure up after it, and no vent
    assert max(during) > p_onset + 15.0
    assert min(between(answers, BAD_FROM_S, BAD_UNTIL_S)) > 50.0
    assert 'feedback guard' not in ctrl.output


class EstimateStream:
    """The three /estimate/* topics at 50 Hz from a timer of the probe (wall clock), the
    position of a fixed elongation; ``bad`` switches on the flag and a 15 mm shortfall,
    ``quality`` off stops the quality messages (the positions go on), ``z_sp`` is the setpoint
    it publishes."""

    def __init__(self, probe, z_m: float) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped

        from inflasense_common.contract import qos
        self._types = PointStamped, PoseWithCovarianceStamped
        node = probe.node
        self._node = node
        self._pos = node.create_publisher(PointStamped, '/estimate/position',
                                          qos('/estimate/position'))
        self._pose = node.create_publisher(PoseWithCovarianceStamped, '/estimate/pose',
                                           qos('/estimate/pose'))
        self._quality = node.create_publisher(DiagnosticArray, '/estimate/quality',
                                              qos('/estimate/quality'))
        self._sp = node.create_publisher(PointStamped, '/elongation/setpoint',
                                         qos('/elongation/setpoint'))
        self.z_m = z_m
        self.z_sp = Z_SP
        self.quality = True
        self.bad = False
        self.t_bad: float | None = None
        node.create_timer(PERIOD_S, self._tick)

    def set_bad(self, bad: bool) -> None:
        import time
        self.bad = bad
        self.t_bad = time.monotonic() if bad else None

    def _tick(self) -> None:
        from inflasense_common.messages import quality_array
        point_t, pose_t = self._types
        stamp = self._node.get_clock().now().to_msg()
        sp = point_t()
        sp.header.stamp = stamp
        sp.point.z = self.z_sp
        self._sp.publish(sp)
        pos = point_t()
        pos.header.stamp, pos.header.frame_id = stamp, 'inflasense_base'
        pos.point.z = self.z_m - (0.015 if self.bad else 0.0)
        pose = pose_t()
        pose.header = pos.header
        pose.pose.pose.position = pos.point
        cov = [0.0] * 36
        cov[14] = 0.001 ** 2
        pose.pose.covariance = cov
        quality = quality_array(pos.header, 7.5 if self.bad else 0.8, 3.0, self.bad)
        # the position first: the controller must wait for the other two
        self._pos.publish(pos)
        self._pose.publish(pose)
        if self.quality:
            self._quality.publish(quality)


def test_controller_input_handling_on_the_wall_clock(procs, probe):
    """No simulator: the probe publishes the estimates at 50 Hz (a fixed elongation), the
    controller holds on the flagged frames, then vents after hold_timeout_s of wall time; a
    new setpoint once vented is tried open loop, and vented again; frames whose quality stops
    coming are not trusted either."""
    import time

    from sensor_msgs.msg import FluidPressure
    probe.subscribe('/pressure/setpoint', FluidPressure, qos=5000)
    src = EstimateStream(probe, Z_SP)
    ctrl = procs.node('inflasense_elongation_ctrl.node', '--params-file', PARAMS,
                      '-p', 'feedback:=camera', '-p', f'hold_timeout_s:={HOLD_TIMEOUT_S}',
                      name='elongation_ctrl_node')
    ctrl.wait_for_output('feedback guard inputs: /estimate/quality, /estimate/pose', 20)
    wait_until(lambda: probe.count('/pressure/setpoint') > 100, 20, 'the loop to run')

    def gauge_since(t0: float) -> list[float]:
        return [m.fluid_pressure - P_ATM_PA for t, m in probe.received['/pressure/setpoint']
                if t >= t0]
    src.set_bad(True)
    t_bad = src.t_bad
    ctrl.wait_for_output('feedback guard: tracking -> holding', 5)
    p_held = wait_until(lambda: gauge_since(t_bad + 0.3), 5, 'setpoints of the hold')[0]
    assert p_held > 100.0
    wait_until(lambda: 0.0 in gauge_since(t_bad), HOLD_TIMEOUT_S + 2.0, 'the vent')
    t_vent = next(t for t, m in probe.received['/pressure/setpoint']
                  if t >= t_bad and m.fluid_pressure == P_ATM_PA)
    assert HOLD_TIMEOUT_S - 0.1 < t_vent - t_bad < HOLD_TIMEOUT_S + 0.6
    held = [p for p in gauge_since(t_bad + 0.3) if p != 0.0]
    assert max(abs(p - p_held) for p in held) <= 0.5
    ctrl.wait_for_output('feedback guard: holding -> vented', 5)
    # a new setpoint while vented: tried open loop on its feedforward once the vent has lasted
    # hold_timeout_s, then vented again
    t_new = time.monotonic()
    src.z_sp = 0.06
    ctrl.wait_for_output('feedback guard: vented -> holding: new setpoint while vented',
                         HOLD_TIMEOUT_S + 3.0)
    tried = wait_until(lambda: [p for p in gauge_since(t_new) if p != 0.0], 2,
                       'the new setpoint tried')
    assert tried[0] > p_held + 5.0           # the feedforward of 60 mm, not the held 50 mm's
    wait_until(lambda: sum('feedback guard: holding -> vented' in ln for ln in ctrl.lines) == 2,
               HOLD_TIMEOUT_S + 2.0, 'the second vent')
    src.set_bad(False)
    ctrl.wait_for_output('feedback guard: vented -> tracking', 5)
    t_ok = time.monotonic()
    wait_until(lambda: any(p > 50.0 for p in gauge_since(t_ok)), 5, 'the loop to resume')
    # the estimator's quality stops while its positions go on: a hold, not a chase
    src.quality = False
    ctrl.wait_for_output('feedback guard: tracking -> holding: no quality for this image', 5)


# -- end to end: a simulator fault, the estimator's guard, the controller's -----------------

FAULT = 'smear'
FAULT_AT_S = 6.0
E2E_DURATION_S = 12.0


@pytest.fixture(scope='module')
def trained_model(tmp_path_factory) -> Path:
    """A model (with the estimator's guard) trained on a small generated collect data set."""
    tmp = tmp_path_factory.mktemp('guard_model')
    r = run_cli('generate', '-o', str(tmp / 'train'), '--scenario', 'collect', '--frames',
                '300', '--seed', '3', '--workers', '2', '--no-progress', timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    r = run_cli('train', str(tmp / 'train'), '-o', str(tmp / 'model.npz'), '--quiet',
                timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp / 'model.npz'


#: the small model (300 training frames) is less certain than a full one: its z std reaches
#: ~13 mm on ordinary frames of the deflated actuator, and its learned quality threshold sits
#: far above the scores of ordinary frames (3-8). The smeared frames pass both limits below
#: within a second of the fault's onset.
E2E_MAX_Z_STD_M = 0.02
E2E_QUALITY_THRESHOLD = 10.0


def test_a_simulator_fault_flagged_by_the_estimator_holds_then_vents_the_loop(
        trained_model, tmp_path):
    bag = tmp_path / 'fault'
    r = run_cli('launch', 'sim', '--duration', f'{E2E_DURATION_S:g}', '--record', str(bag),
                '-p', f'estimator_node.model_path:={trained_model}',
                '-p', f'sim_node.fault:={FAULT}', '-p', f'sim_node.fault_at_s:={FAULT_AT_S}',
                '-p', f'setpoint_sequence.z_m:=[{Z_SP}]', '-p', 'setpoint_sequence.hold_s:=60.0',
                '-p', f'elongation_ctrl_node.hold_timeout_s:={HOLD_TIMEOUT_S}',
                '-p', f'elongation_ctrl_node.max_z_std_m:={E2E_MAX_Z_STD_M}',
                '-p', f'estimator_node.guard_threshold:={E2E_QUALITY_THRESHOLD}', timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    answers: dict[float, float] = {}
    estimate: dict[float, float] = {}
    truth: dict[float, float] = {}
    untrusted: list[float] = []        # flagged, or z std above the controller's limit
    with BagReader(bag) as reader:
        for m in reader.messages():
            if m.topic not in ('/pressure/setpoint', '/estimate/quality', '/estimate/pose',
                               '/estimate/position', '/sim/pose'):
                continue
            msg = deserialize(m.data, m.msgtype)
            t = round(sim_s(msg.header.stamp), 3)
            if m.topic == '/pressure/setpoint':
                answers[t] = msg.fluid_pressure - P_ATM_PA
            elif m.topic == '/estimate/position':
                estimate[t] = msg.point.z
            elif m.topic == '/sim/pose':
                truth[t] = msg.pose.position.z
            elif m.topic == '/estimate/quality':
                if any(st.level[0] >= 1 for st in msg.status):
                    untrusted.append(t)
            elif not msg.pose.covariance[14] <= E2E_MAX_Z_STD_M ** 2:
                untrusted.append(t)
    assert any(t >= FAULT_AT_S for t in untrusted), 'the estimator flagged no frame'
    t_flag = min(t for t in untrusted if t >= FAULT_AT_S)
    # before the fault the loop tracked: it never vented once it had started
    started = min(t for t, p in answers.items() if p > 0.0)
    assert started < FAULT_AT_S - 2.0
    assert all(p > 0.0 for p in between(answers, started, FAULT_AT_S))
    # it vents within a deadline of the fault (the smear ramps in over about a second, so
    # the first untrusted frames may come and go before they stay) ...
    t_vent = min(t for t, p in answers.items() if t > FAULT_AT_S and p == 0.0)
    assert t_flag + HOLD_TIMEOUT_S <= t_vent <= FAULT_AT_S + HOLD_TIMEOUT_S + 2.0
    # ... after holding its last trusted setpoint for hold_timeout_s
    held = between(answers, t_vent - HOLD_TIMEOUT_S, t_vent)
    assert len(held) == round(HOLD_TIMEOUT_S / PERIOD_S)
    assert 50.0 < held[0] < 350.0 and max(held) - min(held) <= 0.5
    # the estimate went far off meanwhile: a loop on it would have chased it
    t_hold = t_vent - HOLD_TIMEOUT_S - PERIOD_S
    window = [t for t in estimate if t_hold <= t < t_vent - PERIOD_S and t in truth]
    assert max(abs(estimate[t] - truth[t]) for t in window) > 0.010
    print(f'first untrusted frame {t_flag:.2f} s, held {held[0]:.1f} Pa, vented from '
          f'{t_vent:.2f} s; estimate off by up to '
          f'{max(abs(estimate[t] - truth[t]) for t in window) * 1000:.1f} mm meanwhile')
    # and stays vented while the lens stays smeared
    assert all(p == 0.0 for p in between(answers, t_vent, E2E_DURATION_S))
    assert 'feedback guard: holding -> vented' in r.stderr
