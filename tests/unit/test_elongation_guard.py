"""The elongation loop's feedback guard: holding on flagged or uncertain frames, venting after
the hold's timeout, resuming, no windup meanwhile, and the join of the estimator's three topics
by the image stamp."""
from __future__ import annotations

import math

import numpy as np
import pytest

from inflasense_common.errors import ConfigError
from inflasense_common.messages import QUALITY_STATUS
from inflasense_elongation_ctrl.controller import VENT_PA, ElongationController, ElongationParams
from inflasense_elongation_ctrl.guard import (
    FeedbackGuard,
    Frame,
    FrameJoin,
    GuardedLoop,
    GuardParams,
    GuardState,
    Quality,
    judge,
)

DT = 0.02
MS = 1_000_000
ZK = (0.01, 0.05, 0.09)
PK = (40.0, 200.0, 320.0)
GOOD = Quality(False, '0.8', '3.0')
BAD = Quality(True, '7.5', '3.0', 'score 7.5 > 3.0')
STD_OK = 0.001 ** 2          # 1 mm
STD_BAD = 0.006 ** 2         # 6 mm


class Bellows:
    """Pressure follows its setpoint with a 50 ms lag, z the static curve of the pressure with
    0.1 s lag."""

    def __init__(self) -> None:
        self.p = 0.0
        self.z = 0.01

    def step(self, p_set: float, dt: float) -> None:
        self.p += (p_set - self.p) * dt / 0.05
        self.z += (float(np.interp(self.p, PK, ZK)) - self.z) * dt / 0.1


def _ctrl() -> ElongationController:
    return ElongationController(ElongationParams(
        kp_pa_per_m=3000.0, ki_pa_per_m_s=20000.0, ff_z_m=ZK, ff_p_pa=PK, p_min_pa=0.0,
        p_max_pa=350.0, filter_hz=5.0, feedback_timeout_s=0.2, ref_tau_s=0.5))


def _loop(guarded: bool = True, **kw) -> GuardedLoop:
    return GuardedLoop(_ctrl(), FeedbackGuard(GuardParams(**kw)) if guarded else None)


def run(loop: GuardedLoop, plant: Bellows, t0: float, seconds: float, *, bias_m: float = 0.0,
        quality: Quality | None = GOOD, z_var: float | None = STD_OK):
    """Closed loop at 50 Hz: a frame of the plant's z (+ bias) with its quality and variance,
    then the step. Returns (times, outputs, integrals, states) of the steps."""
    ts, ps, integ, states = [], [], [], []
    for i in range(int(round(seconds / DT))):
        t = t0 + i * DT
        loop.frame(t, Frame(int(round(t * 1e9)), plant.z + bias_m, quality, z_var))
        p, _ = loop.step(t)
        for _ in range(4):
            plant.step(0.0 if p is None else p, DT / 4)
        ts.append(t)
        ps.append(p)
        integ.append(loop.ctrl.integral_pa)
        states.append(loop.state)
    return np.asarray(ts), np.asarray(ps), np.asarray(integ), states


def settled(guarded: bool = True, **kw) -> tuple[GuardedLoop, Bellows]:
    loop, plant = _loop(guarded, **kw), Bellows()
    loop.ctrl.set_setpoint(0.05)
    run(loop, plant, 0.0, 4.0)
    assert plant.z == pytest.approx(0.05, abs=0.0005)
    return loop, plant


def test_judge_flag_std_and_missing_parts():
    assert judge(Frame(0, 0.05, GOOD, STD_OK), 0.003) == (True, '')
    ok, why = judge(Frame(0, 0.05, BAD, STD_OK), 0.003)
    assert not ok and 'flagged' in why and '7.5 > 3.0' in why
    ok, why = judge(Frame(0, 0.05, GOOD, STD_BAD), 0.003)
    assert not ok and 'z std 6.00 mm > 3.00 mm' in why
    assert not judge(Frame(0, 0.05, GOOD, math.nan), 0.003)[0]
    assert not judge(Frame(0, 0.05, GOOD, -1e-6), 0.003)[0]
    # an estimator that publishes neither quality nor covariance: nothing held against it
    assert judge(Frame(0, 0.05, None, None), 0.003) == (True, '')
    assert judge(Frame(0, 0.05, None, STD_OK), 0.003)[0]
    # a part that is published but did not come for this image: nothing says it was fine
    ok, why = judge(Frame(0, 0.05, None, STD_OK, ('quality',)), 0.003)
    assert not ok and why == 'no quality for this image'


def test_params_are_validated_with_one_line_errors():
    for kw, name in ((dict(max_z_std_m=0.0), 'max_z_std_m'),
                     (dict(hold_timeout_s=-1.0), 'hold_timeout_s'),
                     (dict(resume_frames=0), 'resume_frames'),
                     (dict(vent_resume_s=math.nan), 'vent_resume_s')):
        with pytest.raises(ConfigError, match=name):
            FeedbackGuard(GuardParams(**kw))


@pytest.mark.parametrize('bad', ['flag', 'std'])
def test_holds_the_last_trusted_pressure_without_integrating(bad):
    loop, plant = settled()
    p_trusted = loop.ctrl.last_output_pa
    i_trusted = loop.ctrl.integral_pa
    z_filtered = loop.ctrl.z_filtered
    # the estimate reads 15 mm short: unguarded, the loop would push the pressure up
    kw = dict(quality=BAD) if bad == 'flag' else dict(z_var=STD_BAD)
    _, ps, integ, states = run(loop, plant, 4.0, 1.5, bias_m=-0.015, **kw)
    assert all(s is GuardState.HOLDING for s in states)
    assert np.all(ps == p_trusted)
    assert np.all(integ == i_trusted)
    assert loop.ctrl.z_filtered == z_filtered          # the bad estimates never reached it
    assert ('flagged' if bad == 'flag' else 'z std') in loop.guard.reason
    assert plant.z == pytest.approx(0.05, abs=0.0005)    # so the elongation stays


def test_without_the_guard_the_loop_chases_the_bad_estimate():
    loop, plant = settled(guarded=False)
    p_trusted = loop.ctrl.last_output_pa
    _, ps, _, _ = run(loop, plant, 4.0, 1.5, bias_m=-0.015, quality=BAD, z_var=STD_BAD)
    assert ps.max() > p_trusted + 30.0
    assert plant.z > 0.055


def test_vents_after_the_hold_timeout_and_not_before():
    loop, plant = settled(hold_timeout_s=2.0)
    ts, ps, _, states = run(loop, plant, 4.0, 3.0, bias_m=-0.015, quality=BAD)
    onset = 4.0
    holding = ts < onset + 2.0 - 1e-9
    assert all(s is GuardState.HOLDING for s, h in zip(states, holding, strict=True) if h)
    assert all(s is GuardState.VENTED for s, h in zip(states, holding, strict=True) if not h)
    assert np.all(ps[~holding] == VENT_PA) and np.all(ps[holding] > 100.0)
    assert 'untrusted for 2.00 s' in loop.guard.reason
    assert plant.p < 10.0                                  # the actuator vented


def test_a_hold_times_out_from_its_onset_whatever_few_good_frames_came_between():
    loop, plant = settled(hold_timeout_s=1.0, resume_frames=5)
    run(loop, plant, 4.0, 0.5, quality=BAD)
    run(loop, plant, 4.5, 3 * DT)                          # 3 good frames: not enough
    _, _, _, states = run(loop, plant, 4.5 + 3 * DT, 0.6, quality=BAD)
    assert loop.state is GuardState.VENTED
    assert states.index(GuardState.VENTED) * DT + 4.5 + 3 * DT == pytest.approx(5.0)


def test_a_hold_ends_after_resume_frames_trusted_frames_in_a_row():
    loop, plant = settled(resume_frames=5)
    run(loop, plant, 4.0, 0.5, quality=BAD)
    _, _, _, states = run(loop, plant, 4.5, 0.2)
    assert states[:4] == [GuardState.HOLDING] * 4
    assert states[4:] == [GuardState.TRACKING] * 6
    assert '5 trusted frames in a row' in loop.guard.reason


def test_vented_until_trusted_for_vent_resume_s_then_resumes_without_an_integral_jump():
    loop, plant = settled(hold_timeout_s=0.5, vent_resume_s=1.0, resume_frames=5)
    i_before = loop.ctrl.integral_pa
    run(loop, plant, 4.0, 2.0, quality=BAD)
    assert loop.state is GuardState.VENTED and plant.z < 0.02
    assert loop.ctrl.integral_pa == i_before                # nothing wound up while vented
    # trusted again (the actuator deflated): vented for vent_resume_s more, then tracking
    ts, ps, integ, states = run(loop, plant, 6.0, 4.0)
    k = states.index(GuardState.TRACKING)
    assert ts[k] - 6.0 == pytest.approx(1.0)
    assert np.all(ps[:k] == VENT_PA)
    assert 'trusted for 1.00 s' in loop.guard.reason
    # the first step back: the feedforward plus the trim learned before, no proportional
    # kick from the deflated elongation (the reference restarts from it)
    ff = float(np.interp(0.05, ZK, PK))
    assert ps[k] == pytest.approx(ff + i_before, abs=10.0)
    assert abs(integ[k] - i_before) < 5.0
    assert plant.z == pytest.approx(0.05, abs=0.001)        # and it tracks again


def test_a_start_on_untrusted_frames_is_open_loop_on_the_feedforward_until_they_are_trusted():
    loop, plant = _loop(hold_timeout_s=2.0, resume_frames=5), Bellows()
    # frames before the first setpoint: nothing to hold, and the untrusted ones stay out
    run(loop, plant, 0.0, 3.0, z_var=STD_BAD)
    assert loop.state is GuardState.TRACKING and loop.guard.changes == 0
    assert loop.ctrl.z_filtered is None
    loop.ctrl.set_setpoint(0.05)
    _, ps, _, states = run(loop, plant, 3.0, 1.0, z_var=STD_BAD)
    assert all(s is GuardState.HOLDING for s in states)
    assert np.all(ps == pytest.approx(float(np.interp(0.05, ZK, PK))))
    assert plant.z == pytest.approx(0.05, abs=0.002)      # the feedforward got it near
    _, _, _, states = run(loop, plant, 4.0, 2.0)           # trusted now: the loop takes over
    assert states[4] is GuardState.TRACKING and plant.z == pytest.approx(0.05, abs=0.0005)


def test_missing_quality_is_not_a_flag():
    loop, plant = settled()
    _, _, _, states = run(loop, plant, 4.0, 1.0, quality=None, z_var=None)
    assert all(s is GuardState.TRACKING for s in states) and loop.guard.changes == 0
    assert plant.z == pytest.approx(0.05, abs=0.0005)


def test_a_stopped_feedback_still_vents_a_hold():
    loop, plant = settled(hold_timeout_s=1.0)
    run(loop, plant, 4.0, 0.1, quality=BAD)
    for k in range(60):                                    # steps, no frames at all
        p, _ = loop.step(4.1 + k * DT)
    assert loop.state is GuardState.VENTED and p == VENT_PA


def test_a_hold_whose_frames_stop_vents_as_a_stale_feedback_does():
    """The estimator stops right after a flagged frame: the loop vents after the stale
    feedback's feedback_timeout_s + vent_after_s (1.2 s here), not the hold's 5 s."""
    loop, plant = settled(hold_timeout_s=5.0)
    run(loop, plant, 4.0, 0.1, quality=BAD)
    out = [loop.step(4.1 + k * DT)[0] for k in range(80)]  # 1.6 s of steps, no frames
    t = 4.1 + np.arange(80) * DT
    last_frame = 4.08
    stale = t - last_frame > 0.2 + 1.0
    assert all(p == VENT_PA for p, st in zip(out, stale, strict=True) if st)
    assert all(p > 100.0 for p, st in zip(out, stale, strict=True) if not st)
    assert loop.state is GuardState.HOLDING        # the guard's own timeout has not run out


def test_frame_join_by_stamp_in_any_order():
    j = FrameJoin()
    j.add_quality(20 * MS, BAD)                            # before its position
    j.add_position(20 * MS, 0.05)
    j.add_position(0, 0.04)                                # out of order
    j.add_variance(0, STD_OK)
    j.add_quality(0, GOOD)
    j.add_variance(20 * MS, STD_BAD)
    j.add_quality(60 * MS, GOOD)                           # no position yet
    assert j.complete(0, True, True) and j.complete(20 * MS, True, True)
    assert not j.complete(40 * MS, True, False)
    assert (j.newest_position, j.newest_quality, j.newest_variance) == (20 * MS, 60 * MS, 20 * MS)
    frames = j.take(20 * MS, True, True)
    assert frames == [Frame(0, 0.04, GOOD, STD_OK), Frame(20 * MS, 0.05, BAD, STD_BAD)]
    assert j.take(20 * MS) == [] and len(j) == 0
    j.add_position(40 * MS, 0.06)                          # its quality never comes
    assert j.take(40 * MS, True, False) == [Frame(40 * MS, 0.06, None, None, ('quality',))]
    j.add_position(60 * MS, 0.07)
    assert j.take(60 * MS) == [Frame(60 * MS, 0.07, GOOD, None)]     # nothing waited for


def test_frame_join_on_the_wall_clock_waits_for_the_parts_then_goes_without():
    j = FrameJoin()
    j.add_position(0, 0.04, arrival_s=10.0)
    j.add_position(20 * MS, 0.05, arrival_s=10.02)
    assert j.take_ready(10.03, 0.1, True, True) == []
    j.add_quality(0, GOOD)
    j.add_variance(0, STD_OK)
    assert j.take_ready(10.03, 0.1, True, True) == [Frame(0, 0.04, GOOD, STD_OK)]
    assert j.take_ready(10.05, 0.1, True, True) == []
    assert j.take_ready(10.13, 0.1, True, True) == [
        Frame(20 * MS, 0.05, None, None, ('quality', 'covariance'))]
    # nothing to wait for: at once
    j.add_position(40 * MS, 0.06, arrival_s=10.2)
    assert j.take_ready(10.2, 0.1, False, False) == [Frame(40 * MS, 0.06, None, None)]


def test_node_reads_the_quality_status_and_validates_its_parameters():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from inflasense_elongation_ctrl.node import ElongationConfig, quality_of

    def array(level: int, name: str = QUALITY_STATUS) -> DiagnosticArray:
        flagged = 'true' if level else 'false'
        return DiagnosticArray(status=[DiagnosticStatus(
            level=bytes([level]), name=name, values=[
                KeyValue(key='score', value='4.2'), KeyValue(key='threshold', value='3.0'),
                KeyValue(key='flagged', value=flagged)])])
    assert quality_of(array(1)) == Quality(True, '4.2', '3.0', 'score 4.2 > 3.0')
    assert quality_of(array(0)) == Quality(False, '4.2', '3.0', '')
    # a flagged NaN score is above no threshold: the reason still shows the figures
    nan = array(1)
    nan.status[0].values[0] = KeyValue(key='score', value='nan')
    assert quality_of(nan) == Quality(True, 'nan', '3.0', 'score nan, threshold 3.0')
    # flagged by the disagreement check, the score within its threshold: the reason says which
    apart = array(1)
    apart.status[0].values = [
        KeyValue(key='score', value='2.5'), KeyValue(key='threshold', value='3.0'),
        KeyValue(key='flagged', value='true'), KeyValue(key='disagreement', value='9.1'),
        KeyValue(key='disagreement_threshold', value='7.6')]
    q = quality_of(apart)
    assert q == Quality(True, '2.5', '3.0', 'SVRs and shape head apart 9.1 > 7.6')
    ok, why = judge(Frame(0, 0.05, q, STD_OK), 0.003)
    assert not ok
    assert why == 'image flagged out of distribution (SVRs and shape head apart 9.1 > 7.6)'
    assert quality_of(array(1, '/rig/estimator_node: image quality')).flagged
    assert quality_of(array(1, 'camera_node')) is None
    assert quality_of(DiagnosticArray()) is None
    cfg = ElongationConfig()
    assert cfg.guard and cfg.guard_params() == GuardParams()
    for kw, name in ((dict(max_z_std_m=-0.001), 'max_z_std_m'),
                     (dict(hold_timeout_s=math.inf), 'hold_timeout_s'),
                     (dict(guard_wait_s=-0.1), 'guard_wait_s')):
        with pytest.raises(ConfigError, match=name):
            ElongationConfig(**kw).validate()


def test_a_frame_whose_quality_never_comes_is_not_trusted():
    """The estimator publishes quality, but this frame's did not come in time: a hold, as a
    flagged frame would make, not a trusted frame."""
    loop, plant = settled()
    p_hold = loop.ctrl.last_output_pa
    j = FrameJoin()
    for k in range(10):
        t = 4.0 + k * DT
        j.add_position(int(round(t * 1e9)), plant.z + 0.01, arrival_s=t)   # 10 mm off
        for frame in j.take_ready(t + 0.2, 0.1, True, True):
            loop.frame(t, frame)
        loop.step(t)
    assert loop.state is GuardState.HOLDING and 'no quality and covariance' in loop.guard.reason
    assert loop.ctrl.last_output_pa == p_hold                 # nothing chased


def test_a_new_setpoint_during_a_hold_moves_to_its_feedforward():
    loop, plant = settled()
    run(loop, plant, 4.0, 0.2, quality=BAD)
    assert loop.state is GuardState.HOLDING
    assert loop.set_setpoint(0.07)
    _, ps, integ, states = run(loop, plant, 4.2, 0.5, quality=BAD)
    assert all(s is GuardState.HOLDING for s in states)
    ff = float(np.interp(0.07, ZK, PK))
    assert np.all(ps == pytest.approx(ff + integ[0]))         # open loop, integrator frozen
    assert np.all(integ == integ[0])


def test_a_new_setpoint_once_vented_tries_again_then_vents_again():
    """Vented at rest, where the estimate stays uncertain: the same setpoint, or one within
    0.5 mm, keeps it vented; a new one is tried open loop once the vent has lasted
    hold_timeout_s, for hold_timeout_s, then vented again; trusted frames on the way take the
    loop back to tracking, from the measured elongation (no proportional kick)."""
    loop, plant = settled(hold_timeout_s=0.5, resume_frames=5)
    run(loop, plant, 4.0, 1.5, z_var=STD_BAD)
    assert loop.state is GuardState.VENTED and plant.z < 0.02
    assert loop.set_setpoint(0.05) and loop.set_setpoint(0.0502)     # no news
    _, ps, _, states = run(loop, plant, 5.5, 0.5, z_var=STD_BAD)
    assert all(s is GuardState.VENTED for s in states) and np.all(ps == VENT_PA)
    assert loop.set_setpoint(0.04)
    ts, ps, _, states = run(loop, plant, 6.0, 1.0, z_var=STD_BAD)
    assert states[0] is GuardState.HOLDING and loop.guard.changes >= 3
    k = states.index(GuardState.VENTED)
    assert ts[k] - 6.0 == pytest.approx(0.5)
    assert np.all(ps[:k] == pytest.approx(float(np.interp(0.04, ZK, PK)) + loop.ctrl.integral_pa))
    assert np.all(ps[k:] == VENT_PA)
    # a new setpoint right after that vent waits for the vent to have lasted hold_timeout_s
    assert loop.set_setpoint(0.06)
    ts, ps, _, states = run(loop, plant, 7.0, 0.3, z_var=STD_BAD)
    j = states.index(GuardState.HOLDING)
    t_vent = 6.0 + 0.5
    assert ts[j] == pytest.approx(t_vent + 0.5) and np.all(ps[:j] == VENT_PA)
    # trusted frames now: back to tracking after resume_frames, the reference restarting from
    # the measured elongation
    ts, ps, _, states = run(loop, plant, 7.3, 3.0)
    k = states.index(GuardState.TRACKING)
    assert k == 4
    assert abs(ps[k] - ps[k - 1]) < 15.0
    assert plant.z == pytest.approx(0.06, abs=0.0005)
