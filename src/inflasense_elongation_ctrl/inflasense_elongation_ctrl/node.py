"""elongation_ctrl_node: 50 Hz PI on z toward /elongation/setpoint -> /pressure/setpoint.

Feedback (parameter ``feedback``): ``camera`` -> /estimate/position (PointStamped z),
``mocap`` -> /mocap/pose (PoseStamped position.z), ``tof`` -> /tof/range (Range, calibrated
z = tof_gain * range + tof_offset_m; +-inf readings are ignored, so they age into staleness).
Publishes /pressure/setpoint (FluidPressure, absolute Pa) at ``rate_hz`` once an elongation
setpoint has arrived; when the feedback is stale it vents (atmospheric setpoint) or holds the
last pressure (``stale_action``).

Camera feedback is guarded (``guard``, see :mod:`.guard`): estimator_node also publishes, per
image and with its stamp, /estimate/quality (DiagnosticArray, WARN: out of distribution) and
/estimate/pose (PoseWithCovarianceStamped, covariance[14] the z variance). A frame flagged, or
whose z standard deviation exceeds ``max_z_std_m``, is not trusted: the loop holds the last
trusted pressure setpoint (integrator frozen), vents after ``hold_timeout_s`` of it, and
resumes after ``resume_frames`` trusted frames (``vent_resume_s`` of them once vented); a new
setpoint is followed open loop on its feedforward while holding, and once vented starts a new
hold when the vent has lasted ``hold_timeout_s``. The quality and the covariance are waited for
only while their topics have a publisher (without one the loop runs as it would unguarded); a
part published but not come in time makes its frame untrusted. The state and its reason are in
/diagnostics, and each change is logged.

With ``use_sim_time`` (a lockstep simulation) the loop runs on /clock: its step at instant t waits
for the feedback stamped t (the estimate of the frame it belongs to, with its quality and
covariance when the guard takes them) and for setpoint_sequence's
report that the setpoints for t are out, takes the feedback and the elongation setpoints by
stamp, and publishes its answer stamped t + 1 / rate_hz, the instant pressure_node applies it.
Each step reports on /sim/lockstep, so /clock does not reach that instant before the answer went
out.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from inflasense_common.contract import P_ATM_PA, qos
from inflasense_common.diagnostics import OK, WARN, Diagnostics, RateCounter
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import (
    LockstepGate,
    LockstepReporter,
    PendingSteps,
    StampQueue,
    StepClock,
    on_sim_time,
)
from inflasense_common.messages import read_quality
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import fill_stamp, to_ns

from .controller import ElongationController, ElongationParams
from .guard import (
    Change,
    FeedbackGuard,
    Frame,
    FrameJoin,
    GuardedLoop,
    GuardParams,
    GuardState,
    Quality,
)

#: the command in this loop's lockstep reports (absolute Pa), and in the sequence's (m)
ANSWER_KEY = 'pressure_setpoint_pa'
SETPOINT_KEY = 'elongation_setpoint_m'

FEEDBACK_TOPICS = {
    'camera': ('/estimate/position', 'geometry_msgs.msg:PointStamped'),
    'mocap': ('/mocap/pose', 'geometry_msgs.msg:PoseStamped'),
    'tof': ('/tof/range', 'sensor_msgs.msg:Range'),
}
#: what the guard reads beside the camera feedback (same stamp: the image's)
QUALITY_TOPIC = '/estimate/quality'
POSE_TOPIC = '/estimate/pose'
#: index of the z variance in the 6x6 row-major covariance of /estimate/pose
Z_VAR_INDEX = 14


@dataclass(frozen=True)
class ElongationConfig:
    """Parameters of elongation_ctrl_node (pressures gauge Pa)."""

    feedback: str = field(default='camera', metadata={
        'description': 'feedback source: camera | mocap | tof'})
    rate_hz: float = field(default=50.0, metadata={'description': 'control rate (Hz)'})
    kp_pa_per_m: float = field(default=2500.0, metadata={
        'description': 'proportional gain (Pa per m)'})
    ki_pa_per_m_s: float = field(default=1500.0, metadata={
        'description': 'integral gain (Pa per m s)'})
    i_zone_m: float = field(default=0.0025, metadata={
        'description': 'errors beyond this (m) are integrated only once they lasted stuck_s '
                       'with the elongation not approaching faster than approach_rate_m_s'})
    approach_rate_m_s: float = field(default=0.0005, metadata={
        'description': 'see i_zone_m (m/s)'})
    stuck_s: float = field(default=2.0, metadata={'description': 'see i_zone_m (s)'})
    ff_z_m: tuple[float, ...] = field(default=(0.0, 0.1), metadata={
        'description': 'static curve knots: elongation (m), increasing'})
    ff_p_pa: tuple[float, ...] = field(default=(0.0, 400.0), metadata={
        'description': 'static curve knots: gauge pressure (Pa) at ff_z_m'})
    p_min_pa: float = field(default=0.0, metadata={'description': 'lowest pressure setpoint'})
    p_max_pa: float = field(default=350.0, metadata={
        'description': 'highest pressure setpoint (the pressure node clamps again)'})
    filter_hz: float = field(default=0.7, metadata={
        'description': 'feedback low-pass cut-off (Hz); 0: off'})
    i_deadband_m: float = field(default=0.0, metadata={
        'description': 'integrator input dead band (m)'})
    feedback_timeout_s: float = field(default=0.25, metadata={
        'description': 'watchdog: feedback stale after this (s)'})
    stale_action: str = field(default='vent', metadata={
        'description': 'stale feedback: hold (feedforward + frozen integrator, open loop), '
                       'then vent after vent_after_s (vent) or keep holding (hold)'})
    ref_tau_s: float = field(default=0.5, metadata={
        'description': 'reference model: the PI tracks the setpoint through this first-order '
                       'lag (s) while the feedforward steps at once; 0: off'})
    vent_after_s: float = field(default=1.0, metadata={
        'description': 'stale_action vent: how long a stale feedback holds before venting (s)'})
    tof_gain: float = field(default=1.0, metadata={
        'description': 'tof feedback: z = tof_gain * range + tof_offset_m'})
    tof_offset_m: float = field(default=0.0, metadata={'description': 'tof feedback offset (m)'})
    z_min_m: float = field(default=0.005, metadata={
        'description': 'lowest elongation setpoint accepted (m); others are refused'})
    z_max_m: float = field(default=0.100, metadata={
        'description': 'highest elongation setpoint accepted (m); others are refused'})
    lockstep_wait_s: float = field(default=5.0, metadata={
        'description': 'sim time: a step waits this long (s, wall) for the feedback of its '
                       'instant, then runs without it (counted in /diagnostics)'})
    guard: bool = field(default=True, metadata={
        'description': 'camera feedback: hold, then vent, while /estimate/quality flags the '
                       'frames or their z std (/estimate/pose covariance) exceeds max_z_std_m; '
                       'each topic is used while it has a publisher'})
    max_z_std_m: float = field(default=0.003, metadata={
        'description': 'guard: highest z standard deviation (m) of a trusted frame'})
    hold_timeout_s: float = field(default=2.0, metadata={
        'description': 'guard: vent after holding this long (s) on untrusted feedback'})
    resume_frames: int = field(default=5, metadata={
        'description': 'guard: trusted frames in a row that end a hold'})
    vent_resume_s: float = field(default=1.0, metadata={
        'description': 'guard: once vented, resume after the feedback was trusted this long (s)'})
    guard_wait_s: float = field(default=0.1, metadata={
        'description': 'guard, wall clock: a frame waits this long (s) for its quality and '
                       'covariance, then goes with what has come (on sim time it waits for '
                       'them as for the feedback)'})

    def validate(self) -> None:
        check(self.feedback in FEEDBACK_TOPICS, 'feedback', 'camera, mocap or tof',
              self.feedback)
        check(0 < self.rate_hz <= 500, 'rate_hz', 'in (0, 500]', self.rate_hz)
        check(len(self.ff_z_m) == len(self.ff_p_pa) >= 2, 'ff_p_pa',
              'as many values as ff_z_m (>= 2)', self.ff_p_pa)
        check(all(b > a for a, b in zip(self.ff_z_m, self.ff_z_m[1:], strict=False)), 'ff_z_m',
              'strictly increasing', self.ff_z_m)
        check(self.p_min_pa < self.p_max_pa, 'p_max_pa', 'above p_min_pa', self.p_max_pa)
        check(0.0 <= self.z_min_m < self.z_max_m <= 0.2, 'z_max_m',
              'above z_min_m (>= 0) and at most 0.2 m', (self.z_min_m, self.z_max_m))
        check(self.feedback_timeout_s > 0, 'feedback_timeout_s', '> 0', self.feedback_timeout_s)
        check(self.vent_after_s >= 0, 'vent_after_s', '>= 0', self.vent_after_s)
        check(self.ref_tau_s >= 0, 'ref_tau_s', '>= 0', self.ref_tau_s)
        check(self.stale_action in ('vent', 'hold'), 'stale_action', 'vent or hold',
              self.stale_action)
        check(self.filter_hz >= 0, 'filter_hz', '>= 0', self.filter_hz)
        check(self.i_zone_m > 0, 'i_zone_m', '> 0', self.i_zone_m)
        check(self.lockstep_wait_s > 0, 'lockstep_wait_s', '> 0', self.lockstep_wait_s)
        check(self.guard_wait_s >= 0, 'guard_wait_s', '>= 0', self.guard_wait_s)
        self.guard_params().validate()

    def guard_params(self) -> GuardParams:
        return GuardParams(max_z_std_m=self.max_z_std_m, hold_timeout_s=self.hold_timeout_s,
                           resume_frames=self.resume_frames, vent_resume_s=self.vent_resume_s)

    def params(self) -> ElongationParams:
        return ElongationParams(
            kp_pa_per_m=self.kp_pa_per_m, ki_pa_per_m_s=self.ki_pa_per_m_s,
            ff_z_m=tuple(self.ff_z_m), ff_p_pa=tuple(self.ff_p_pa), p_min_pa=self.p_min_pa,
            p_max_pa=self.p_max_pa, filter_hz=self.filter_hz, i_deadband_m=self.i_deadband_m,
            i_zone_m=self.i_zone_m, approach_rate_m_s=self.approach_rate_m_s,
            stuck_s=self.stuck_s,
            feedback_timeout_s=self.feedback_timeout_s, stale_action=self.stale_action,
            vent_after_s=self.vent_after_s, ref_tau_s=self.ref_tau_s,
            z_min_m=self.z_min_m, z_max_m=self.z_max_m)


def feedback_z(kind: str, msg: Any, cfg: ElongationConfig) -> float:
    """z (m) of a feedback message of source ``kind`` (non-finite for unusable readings)."""
    if kind == 'camera':
        return float(msg.point.z)
    if kind == 'mocap':
        return float(msg.pose.position.z)
    return cfg.tof_gain * float(msg.range) + cfg.tof_offset_m


def quality_of(msg: Any) -> Quality | None:
    """The image quality in a /estimate/quality DiagnosticArray (None: no such status; an
    estimator in a namespace prefixes its name)."""
    got = read_quality(msg)
    return None if got is None else Quality(*got)


class ElongationNode(GraphNode):
    """The elongation loop as a node (a thin shell over :class:`ElongationController` and
    :class:`~inflasense_elongation_ctrl.guard.FeedbackGuard`)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('elongation_ctrl_node', **kwargs)
        import importlib

        from geometry_msgs.msg import PointStamped
        from rclpy.clock import Clock, ClockType
        from sensor_msgs.msg import FluidPressure
        self.cfg = declare_config(self, ElongationConfig)
        self.ctrl = ElongationController(self.cfg.params())
        self.guard = FeedbackGuard(self.cfg.guard_params())
        self.guarded = self.cfg.guard and self.cfg.feedback == 'camera'
        self.loop = GuardedLoop(self.ctrl, self.guard if self.guarded else None)
        self.clock = StepClock(self)
        self._period_ns = int(round(1e9 / self.cfg.rate_hz))
        # sim time: inputs by stamp, applied when the step of their instant runs; the feedback
        # joined with its image's quality and covariance (wall clock too)
        self._setpoints = StampQueue()
        self._frames = FrameJoin()
        self._need_quality = False    # the guard's topics have a publisher: wait for them
        self._need_variance = False
        self._pending = PendingSteps(self._period_ns, self.cfg.lockstep_wait_s)
        self._last_step_ns = -1
        self._commanded: float | None = None      # the last step's pressure setpoint (gauge Pa)
        self.lockstep_timeouts = 0
        self.late_inputs = 0      # inputs meant for a step that had run already
        topic, type_path = FEEDBACK_TOPICS[self.cfg.feedback]
        mod, _, name = type_path.partition(':')
        self.create_subscription(PointStamped, '/elongation/setpoint', self._on_setpoint,
                                 qos('/elongation/setpoint'))
        self.create_subscription(getattr(importlib.import_module(mod), name), topic,
                                 self._on_feedback, qos(topic))
        if self.guarded:
            from diagnostic_msgs.msg import DiagnosticArray
            from geometry_msgs.msg import PoseWithCovarianceStamped
            self.create_subscription(DiagnosticArray, QUALITY_TOPIC, self._on_quality,
                                     qos(QUALITY_TOPIC))
            self.create_subscription(PoseWithCovarianceStamped, POSE_TOPIC, self._on_pose,
                                     qos(POSE_TOPIC))
            self._watch_guard_inputs()
        self._FluidPressure = FluidPressure
        self._pub = self.create_publisher(FluidPressure, '/pressure/setpoint',
                                          qos('/pressure/setpoint'))
        self._rate = RateCounter()
        self._fb_rate = RateCounter()
        self._diag = Diagnostics(self, self._status)
        self.create_timer(1.0 / self.cfg.rate_hz, self._tick)
        self.lockstep = LockstepReporter(self, clock_lead_s=1.0 / self.cfg.rate_hz)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.clock.sim:
            self._gate = LockstepGate(self, on_change=self._run_ready)
            self.create_timer(0.1, self._check_wait, clock=steady)
        if self.guarded:
            self.create_timer(0.1, self._watch_guard_inputs, clock=steady)
        self.lockstep.join()
        self.get_logger().info(f'elongation loop at {self.cfg.rate_hz:g} Hz on {topic} '
                               f'({self.cfg.feedback} feedback'
                               + (', guarded by ' + QUALITY_TOPIC + ' and ' + POSE_TOPIC
                                  if self.guarded else '') + ')')

    def _watch_guard_inputs(self) -> None:
        """Wait for the quality and covariance of each frame only while someone publishes
        them (an estimator without them leaves the loop as it is unguarded)."""
        q = self.count_publishers(QUALITY_TOPIC) > 0
        v = self.count_publishers(POSE_TOPIC) > 0
        if (q, v) != (self._need_quality, self._need_variance):
            self.get_logger().info(
                'feedback guard inputs: '
                + (', '.join(t for t, on in ((QUALITY_TOPIC, q), (POSE_TOPIC, v)) if on)
                   or 'none (unguarded)'))
        self._need_quality, self._need_variance = q, v

    def _on_feedback(self, msg: Any) -> None:
        z = feedback_z(self.cfg.feedback, msg, self.cfg)
        if not self.clock.sim:
            self._frames.add_position(to_ns(msg.header.stamp), z, time.monotonic())
            self._deliver_ready()
            return
        stamp = to_ns(msg.header.stamp)
        if stamp <= self._last_step_ns:
            self.late_inputs += 1
        self._frames.add_position(stamp, z)
        self._run_ready()

    def _on_quality(self, msg: Any) -> None:
        quality = quality_of(msg)
        if quality is None:
            return
        stamp = to_ns(msg.header.stamp)
        if self.clock.sim and stamp <= self._last_step_ns:
            self.late_inputs += 1
        self._frames.add_quality(stamp, quality)
        self._inputs_changed()

    def _on_pose(self, msg: Any) -> None:
        stamp = to_ns(msg.header.stamp)
        if self.clock.sim and stamp <= self._last_step_ns:
            self.late_inputs += 1
        self._frames.add_variance(stamp, float(msg.pose.covariance[Z_VAR_INDEX]))
        self._inputs_changed()

    def _inputs_changed(self) -> None:
        if self.clock.sim:
            self._run_ready()
        else:
            self._deliver_ready()

    def _deliver_ready(self) -> None:
        """Wall clock: the frames whose parts have come (or waited guard_wait_s) go in."""
        now = time.monotonic()
        for frame in self._frames.take_ready(now, self.cfg.guard_wait_s, self._need_quality,
                                             self._need_variance):
            self._deliver(frame, now)

    def _deliver(self, frame: Frame, t: float) -> None:
        """A feedback frame of (image) time ``t``: judged by the guard, to the filter if
        trusted."""
        fed, change = self.loop.frame(t, frame)
        if fed:
            self._fb_rate.tick()
        if change is not None:
            self._log_change(change)

    def _log_change(self, c: Change) -> None:
        text = f'feedback guard: {c.old.value} -> {c.new.value}: {c.reason}'
        log = self.get_logger()
        # one call site per new state: each is throttled on its own
        if c.new is GuardState.HOLDING:
            log.warning(text + ' (holding the last trusted pressure)', throttle_duration_sec=1.0)
        elif c.new is GuardState.VENTED:
            log.warning(text + ' (venting)', throttle_duration_sec=1.0)
        else:
            log.info(text, throttle_duration_sec=1.0)

    def _on_setpoint(self, msg: Any) -> None:
        if self.clock.sim:
            stamp = to_ns(msg.header.stamp)
            if on_sim_time(stamp) and self._gate.supplies(SETPOINT_KEY):
                return       # a participant's: its reports carry it (see _run_ready)
            if not on_sim_time(stamp):
                stamp = self.clock.now_ns()    # a user's, on the wall clock: at the next step
            elif stamp <= self._last_step_ns:
                self.late_inputs += 1
            self._setpoints.push(stamp, float(msg.point.z))
            return
        self._take_setpoint(float(msg.point.z))

    def _take_setpoint(self, z: float) -> None:
        if not self.loop.set_setpoint(z):
            self.get_logger().warning(
                f'/elongation/setpoint refused: z = {z!r} m (accepted: '
                f'{self.cfg.z_min_m:g} .. {self.cfg.z_max_m:g} m)', throttle_duration_sec=1.0)

    def _tick(self) -> None:
        if not self.clock.sim:
            self._deliver_ready()
            self._step(self.clock.now_s(), None)
            return
        self._pending.add_due(self.clock.now_ns())
        self._run_ready()

    def _inputs_in(self, u_ns: int) -> bool:
        """Sim time: the feedback stamped ``u_ns`` has come, with the parts the guard waits
        for (each sender publishes in stamp order)."""
        f = self._frames
        return (f.newest_position >= u_ns
                and (not self._need_quality or f.newest_quality >= u_ns)
                and (not self._need_variance or f.newest_variance >= u_ns))

    def _run_ready(self, force: bool = False) -> None:
        """Sim time: run the pending steps whose feedback has come (all of them with force)."""
        while self._pending and (force or (self._inputs_in(self._pending.head_ns)
                                           and self._gate.allows(self._pending.head_ns))):
            t_ns = self._pending.pop()
            self._last_step_ns = t_ns
            for stamp, value in self._gate.take(SETPOINT_KEY, t_ns):
                if value:
                    self._setpoints.push(stamp, float(value))
            for _, z in self._setpoints.take(t_ns):
                self._take_setpoint(z)
            for frame in self._frames.take(t_ns, self._need_quality, self._need_variance):
                self._deliver(frame, self.clock.stamp_s(frame.stamp_ns))
            p = self._step(self.clock.stamp_s(t_ns), t_ns + self._period_ns)
            self.lockstep.report(t_ns + self._period_ns, **{
                ANSWER_KEY: '' if p is None else repr(P_ATM_PA + p)})
            force = False

    def _check_wait(self) -> None:
        if self._pending.overdue():
            self.lockstep_timeouts += 1
            self.get_logger().warning(
                f'no {self.cfg.feedback} feedback or setpoints for sim time '
                f'{self.clock.stamp_s(self._pending.head_ns):.3f} s after '
                f'{self.cfg.lockstep_wait_s:g} s: stepping without them',
                throttle_duration_sec=5.0)
            self._run_ready(force=True)

    def _step(self, t: float, effective_ns: int | None) -> float | None:
        """One control step at ``t``; the answer (gauge Pa, None: none) is stamped
        ``effective_ns`` (now if None)."""
        was_stale = self.ctrl.stale
        p, change = self.loop.step(t)
        self._commanded = p
        if change is not None:
            self._log_change(change)
        if self.ctrl.stale != was_stale:
            if self.ctrl.stale:
                self.get_logger().warning(
                    f'{self.cfg.feedback} feedback stale: open loop on the feedforward'
                    + (f', venting after {self.cfg.vent_after_s:g} s'
                       if self.cfg.stale_action == 'vent' else ''))
            else:
                self.get_logger().info(f'{self.cfg.feedback} feedback back')
        if p is None:
            return None
        m = self._FluidPressure(fluid_pressure=P_ATM_PA + p, variance=0.0)
        if effective_ns is None:
            m.header.stamp = self.get_clock().now().to_msg()
        else:
            fill_stamp(m.header.stamp, effective_ns)
        m.header.frame_id = 'inflasense_base'
        self._pub.publish(m)
        self._rate.tick()
        return p

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        c = self.ctrl
        g = self.guard
        active = c.z_setpoint is not None
        if self.guarded and g.state is not GuardState.TRACKING:
            level, message = WARN, f'{g.state.value}: {g.reason}'
        elif c.stale and active:
            level, message = WARN, 'feedback stale'
        else:
            level, message = OK, 'ok'
        guard = {}
        if self.guarded:
            inputs = [t for t, on in ((QUALITY_TOPIC, self._need_quality),
                                      (POSE_TOPIC, self._need_variance)) if on]
            guard = {'guard': g.state.value, 'guard_reason': g.reason,
                     'guard_since_s': g.since_s, 'guard_changes': g.changes,
                     'guard_inputs': ' '.join(inputs) or 'none'}
        return level, message, {
            'rate_hz': f'{self._rate.rate_hz():.1f}',
            'feedback_rate_hz': f'{self._fb_rate.rate_hz():.1f}', 'feedback': self.cfg.feedback,
            'z_setpoint_m': c.z_setpoint, 'z_filtered_m': c.z_filtered,
            'pressure_setpoint_gauge_pa': self._commanded, 'integral_pa': c.integral_pa,
            **({'guard': 'off'} if not self.guarded else guard),
            **({'lockstep_timeouts': self.lockstep_timeouts, 'late_inputs': self.late_inputs}
               if self.clock.sim else {})}


def main(args: list[str] | None = None) -> int:
    return run_node(ElongationNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
