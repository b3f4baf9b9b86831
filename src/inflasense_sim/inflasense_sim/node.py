"""sim_node: the simulated actuator, in lockstep with the graph or in real time.

Integrates the plant (1 kHz steps) with the hand scenario of parameter ``scenario`` (collect |
lateral | control) and ``seed``, and publishes the true state of every tick (200 Hz of sim time by
default): /sim/state (Float64MultiArray, layout label ``STATE_LABEL``, consecutive states in one
message, for the sim backends of camera_node, tof_node, mocap_node and pressure_node), /sim/pose
(PoseStamped of the point of interest in inflasense_base), /sim/pressure (FluidPressure, absolute
Pa) and /clock (rosgraph_msgs/Clock, every tick). In the ``control`` scenario it applies
/valves/duty (Float32MultiArray [inlet, outlet]), in lockstep the duty pressure_node's reports
carry.

``lockstep: true`` (what the sim profiles of ``inflasense launch`` set): sim time starts at
``SIM_EPOCH_NS`` and the plant advances only as far as the participants of
``lockstep_participants`` allow (``inflasense_common.lockstep``): every frame is estimated and
every control step answered, however slow the machine, and the same seed gives the same run.
With ``duration_s`` it stops at that sim time, lets the graph finish, logs the real-time factor
and exits.

``lockstep: false`` (the node's default, and ``launch --realtime``): the plant runs against the
wall clock (hardware in the loop, latency benchmarks); stamps are the wall time of the state,
and the graph's nodes stay on the wall clock.

``fault`` (with ``fault_at_s``) switches on an unseen condition (:mod:`inflasense_sim.faults`)
at that sim time: the camera-side faults travel in /sim/state's nuisance vector, so camera_node's
sim backend draws them as ``generate`` does.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float32MultiArray, Float64MultiArray, MultiArrayDimension

from inflasense_common.contract import FRAME_BASE, P_ATM_PA, qos
from inflasense_common.diagnostics import OK, WARN, Diagnostics, RateCounter
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import (
    ANSWERS_TOPIC,
    LOCKSTEP_TOPIC,
    NOT_WATCHED,
    SIM_EPOCH_NS,
    LockstepBarrier,
    lockstep_qos,
    parse_report,
)
from inflasense_common.messages import pose_stamped
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import fill_stamp

from .faults import FAULTS
from .nuisance import NUISANCES, NuisanceError, NuisanceParams, parse_nuisances
from .scenarios import SCENARIOS, Simulation
from .state import STATE_BATCH, STATE_LABEL, STATE_LEN, SimState

#: a tick that finds the plant further behind than this skips ahead instead of catching up
MAX_LAG_S = 0.25
#: lockstep, end of a run: the graph has finished once no report came for this long (s, wall)
DRAIN_QUIET_S = 1.0
#: ... or at the latest after this long (s, wall)
DRAIN_MAX_S = 15.0


@dataclass(frozen=True)
class SimConfig:
    """Parameters of sim_node."""

    scenario: str = field(default='control', metadata={
        'description': 'hand scenario: collect | lateral | control (valves from /valves/duty)'})
    seed: int = field(default=0, metadata={'description': 'seed of the scenario'})
    tick_s: float = field(default=0.005, metadata={
        'description': 'state period (s, whole ms): /sim/pose, /sim/pressure and the states '
                       'of /sim/state come at 1 / tick_s in sim time'})
    state_batch: int = field(default=STATE_BATCH, metadata={
        'description': 'real time: ticks per timer callback: the states they give go out in '
                       'one /sim/state message (every subscriber wakes 1 / (tick_s * '
                       'state_batch) times a second instead of 1 / tick_s); lockstep: the most '
                       'states in one message'})
    lockstep: bool = field(default=False, metadata={
        'description': 'advance only as far as the lockstep participants allow (sim time from '
                       'SIM_EPOCH_NS), as the sim profiles of inflasense launch run it; false: '
                       'run against the wall clock'})
    lockstep_participants: tuple[str, ...] = field(default=(), metadata={
        'description': 'lockstep: node names to wait for (each reports on /sim/lockstep); '
                       'none: the plant runs as fast as it can'})
    duration_s: float = field(default=0.0, metadata={
        'description': 'lockstep: stop at this sim time (s), let the graph finish, exit; 0: '
                       'run until stopped'})
    start_settle_s: float = field(default=1.0, metadata={
        'description': 'lockstep: start once every participant reported and the graph\'s '
                       'publishers and subscribers did not change for this long (s, wall)'})
    nuisances: str = field(default='all', metadata={
        'description': "the rig's nuisances (fabric folds, grip twist, camera mount play, LED "
                       "drift, the grip's push on the lid): all | none | a list such as "
                       "folds,led or all,-mount"})
    stall_warn_s: float = field(default=5.0, metadata={
        'description': 'lockstep: warn (naming who it waits for) after this long without '
                       'progress (s, wall)'})
    fault: str = field(default='', metadata={
        'description': "an unseen condition from fault_at_s on, never in training data: '' "
                       '(none) | led_failure | smear | mount_shift | overpush'})
    fault_at_s: float = field(default=0.0, metadata={
        'description': 'sim time (s) from which the fault is on'})

    def validate(self) -> None:
        check(self.scenario in SCENARIOS, 'scenario', f'one of {", ".join(SCENARIOS)}',
              self.scenario)
        check(0.001 <= self.tick_s <= 0.05, 'tick_s', 'in [0.001, 0.05] (whole ms)', self.tick_s)
        check(1 <= self.state_batch <= 10, 'state_batch', 'in 1..10', self.state_batch)
        check(self.duration_s >= 0, 'duration_s', '>= 0', self.duration_s)
        check(self.stall_warn_s > 0, 'stall_warn_s', '> 0', self.stall_warn_s)
        check(self.start_settle_s >= 0, 'start_settle_s', '>= 0', self.start_settle_s)
        try:
            parse_nuisances(self.nuisances)
        except NuisanceError:
            check(False, 'nuisances', 'all, none or a list of ' + ', '.join(NUISANCES),
                  self.nuisances)
        check(self.fault in ('', *FAULTS), 'fault', "'' or one of " + ', '.join(FAULTS),
              self.fault)
        check(math.isfinite(self.fault_at_s) and self.fault_at_s >= 0, 'fault_at_s',
              'a finite number >= 0', self.fault_at_s)


def state_msg(states: SimState | Sequence[SimState]) -> Any:
    """std_msgs/Float64MultiArray of one state or of consecutive states (oldest first).

    One state: one layout dim labelled STATE_LABEL. k states: dims ``states`` (k) and
    STATE_LABEL (the values of one state), row-major.
    """
    if isinstance(states, SimState):
        states = (states,)
    a = np.concatenate([st.to_array() for st in states])
    n = STATE_LEN
    msg = Float64MultiArray()
    inner = MultiArrayDimension(label=STATE_LABEL, size=n, stride=n)
    msg.layout.dim = [inner] if len(states) == 1 else [
        MultiArrayDimension(label='states', size=len(states), stride=len(a)), inner]
    msg.data = a.tolist()
    return msg


def sim_pose_msg(state: SimState) -> Any:
    """geometry_msgs/PoseStamped of the point of interest (inflasense_base)."""
    return pose_stamped(state.t_ns, FRAME_BASE, state.poi, state.quat)


def pressure_msg(state: SimState) -> Any:
    """sensor_msgs/FluidPressure of the true actuator pressure (absolute Pa)."""
    msg = FluidPressure(fluid_pressure=float(P_ATM_PA + state.p_gauge_pa), variance=0.0)
    fill_stamp(msg.header.stamp, state.t_ns)
    msg.header.frame_id = FRAME_BASE
    return msg


class SimNode(GraphNode):
    """Runs :class:`~inflasense_sim.scenarios.Simulation` in lockstep or against the wall clock."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sim_node', **kwargs)
        from rosgraph_msgs.msg import Clock
        self._Clock = Clock
        self.cfg = declare_config(self, SimConfig)
        self.sim = Simulation(self.cfg.scenario, self.cfg.seed, nuisances=NuisanceParams(
            enabled=parse_nuisances(self.cfg.nuisances)), fault=self.cfg.fault,
            fault_at_s=self.cfg.fault_at_s)
        self._pub_state = self.create_publisher(Float64MultiArray, '/sim/state',
                                                qos('/sim/state'))
        self._pub_pose = self.create_publisher(PoseStamped, '/sim/pose', qos('/sim/pose'))
        self._pub_p = self.create_publisher(FluidPressure, '/sim/pressure',
                                            qos('/sim/pressure'))
        self._pub_clock = self.create_publisher(Clock, '/clock', 100)
        # /valves/duty before /sim/lockstep: when both are ready in one executor pass, the duty
        # of a step is applied before the report that this step is done
        self.create_subscription(Float32MultiArray, '/valves/duty', self._on_duty,
                                 qos('/valves/duty'))
        self._tick_ns = int(round(self.cfg.tick_s * 1e3)) * 1_000_000   # whole ms
        self._rate = RateCounter()
        self._lock = threading.Lock()          # the plant: duty callbacks vs the stepping thread
        self._skips = 0
        self._skipped_s = 0.0
        self._lag_s = 0.0
        self._busy_s = 0.0
        self._duty_msgs = 0
        self._bad_duty = 0
        self._wall0 = time.monotonic()
        self._clock_ns = -1                    # last /clock published
        self._duty_from_reports = False        # lockstep: the duty comes with pressure's reports
        self._thread: threading.Thread | None = None
        self._running = True
        if self.cfg.lockstep:
            self._t0_ns = SIM_EPOCH_NS
            self.barrier = LockstepBarrier(self.cfg.lockstep_participants, SIM_EPOCH_NS)
            self._end_ns = (SIM_EPOCH_NS + int(round(self.cfg.duration_s * 1e9))
                            if self.cfg.duration_s > 0 else None)
            self._wake = threading.Event()
            self._last_report = time.monotonic()
            self._started_wall: float | None = None
            self._finished = ''
            self._waits: dict[str, float] = {}
            self._graph_seen: tuple[int, int] = (-1, -1)
            self._graph_since = time.monotonic()
            for topic in (LOCKSTEP_TOPIC, ANSWERS_TOPIC):
                self.create_subscription(type(self)._report_type(), topic, self._on_report,
                                         lockstep_qos(depth=1000))
            self._thread = threading.Thread(target=self._lockstep_loop, name='sim_lockstep',
                                            daemon=True)
            self._thread.start()
        else:
            # wall time of sim time 0, whole ms: stamps survive /sim/state's float64 s exactly
            self._t0_ns = time.time_ns() // 1_000_000 * 1_000_000
            self.create_timer(self.cfg.tick_s * self.cfg.state_batch, self._tick)
        self._diag = Diagnostics(self, self._diagnostics, hardware_id='sim')
        mode = (f'lockstep on {len(self.cfg.lockstep_participants)} participant(s)'
                if self.cfg.lockstep else 'real time')
        fault = (f', fault {self.cfg.fault} from {self.cfg.fault_at_s:g} s'
                 if self.cfg.fault else '')
        self.get_logger().info(f'scenario {self.cfg.scenario}, seed {self.cfg.seed}, {mode}'
                               f'{fault}')

    @staticmethod
    def _report_type() -> Any:
        from diagnostic_msgs.msg import DiagnosticStatus
        return DiagnosticStatus

    def _on_duty(self, msg: Any) -> None:
        d = list(msg.data)
        if len(d) < 2 or not (math.isfinite(d[0]) and math.isfinite(d[1])):
            # a NaN would pass the plant's clamp (min/max keep NaN) into the valve model
            self._bad_duty += 1
            self.get_logger().warning(f'/valves/duty ignored: {d!r} (expected [inlet, outlet] '
                                      'finite duties)', throttle_duration_sec=2.0)
            return
        self._duty_msgs += 1
        if self._duty_from_reports:
            return       # lockstep: pressure_node's reports carry its duty (_on_report)
        with self._lock:
            self.sim.set_duty(d[0], d[1])

    def _publish(self, states: list[SimState]) -> None:
        for st in states:
            self._pub_pose.publish(sim_pose_msg(st))
            self._pub_p.publish(pressure_msg(st))
            self._rate.tick()
        for i in range(0, len(states), self.cfg.state_batch):
            self._pub_state.publish(state_msg(states[i:i + self.cfg.state_batch]))

    def _publish_clock(self, t_ns: int) -> None:
        msg = self._Clock()
        fill_stamp(msg.clock, t_ns)
        self._pub_clock.publish(msg)
        self._clock_ns = t_ns

    # --- real time ---------------------------------------------------------------------------
    def _tick(self) -> None:
        c0 = time.perf_counter()
        now = time.time_ns()
        lag = (now - self._t0_ns - self.sim.t_ns) * 1e-9
        if lag > MAX_LAG_S:
            # too far behind (machine overloaded): jump the clock base instead of a burst
            jump = int((lag - self.cfg.tick_s) * 1e3) * 1_000_000
            self._t0_ns += jump
            self._skips += 1
            self._skipped_s += jump * 1e-9
        # one state per tick period of sim time, even when a tick came late: the streams stay
        # at their rate in sim time (stamps) whatever the scheduler did
        target = now - self._t0_ns
        states = []
        with self._lock:
            while self.sim.t_ns + self._tick_ns <= target:
                self.sim.advance_to(self.sim.t_ns + self._tick_ns)
                states.append(self.sim.state(t_ns=self._t0_ns + self.sim.t_ns))
        if states:
            self._publish(states)
            self._publish_clock(states[-1].t_ns)
        self._lag_s = (now - self._t0_ns - self.sim.t_ns) * 1e-9
        self._busy_s += time.perf_counter() - c0

    # --- lockstep ----------------------------------------------------------------------------
    def _on_report(self, msg: Any) -> None:
        try:
            name, progress = parse_report(msg)
        except ValueError as exc:
            self.get_logger().warning(str(exc), throttle_duration_sec=2.0)
            return
        duty = None
        text = dict(progress.answers).get('valve_duty')
        if text:
            try:
                duty = tuple(float(v) for v in text.split(','))
            except ValueError:
                duty = ()
            if len(duty) != 2 or not all(map(math.isfinite, duty)):
                self.get_logger().warning(f'{name}: duty {text!r} ignored (expected '
                                          '"inlet,outlet")', throttle_duration_sec=2.0)
                duty = None
        with self._lock:
            now = self._t0_ns + self.sim.t_ns if self._started_wall is not None else None
            released = self.barrier.update(name, progress, now)
            if duty is not None and name in self.barrier.expected:
                # the duty in force until its next step, with the permission to go on: one
                # message, so the plant never integrates an instant with the duty before
                self.sim.set_duty(*duty)
                self._duty_from_reports = True
        if released:
            self.get_logger().warning(
                f'lockstep: {name} joined again at sim time {(now - self._t0_ns) * 1e-9:.3f} s; '
                f'{", ".join(released)} go on from there (what {name} held or would have '
                'published before is lost)')
        self._last_report = time.monotonic()
        self._wake.set()

    def _ready_to_start(self) -> str:
        """'' once every participant reported and its sim topics matched, else what is awaited."""
        with self._lock:
            missing = self.barrier.missing()
            readers = self.barrier.sim_state_readers()
        if missing:
            return 'participants ' + ', '.join(missing)
        if self._pub_clock.get_subscription_count() < len(self.barrier.expected):
            return '/clock subscribers'
        if self._pub_state.get_subscription_count() < readers:
            return '/sim/state subscribers'
        # every writer has matched every reader there is: none loses a first message
        with self._lock:
            unmatched = self.barrier.unmatched(self.count_subscribers, self.count_publishers)
        for pub in (self._pub_state, self._pub_pose, self._pub_p, self._pub_clock):
            want = self.count_subscribers(pub.topic_name)
            if pub.get_subscription_count() < want:
                unmatched.append(f'sim_node {pub.topic_name} '
                                 f'{pub.get_subscription_count()}/{want}')
        if unmatched:
            return 'matches: ' + ', '.join(unmatched)
        # the graph settled: the participants' own publishers find their readers (and the
        # recorder its topics) before the first sample, or it would be lost to them
        graph = self._graph_size()
        now = time.monotonic()
        if graph != self._graph_seen:
            self._graph_seen, self._graph_since = graph, now
        if now - self._graph_since < self.cfg.start_settle_s:
            return 'the graph to settle'
        return ''

    def _participant_readers(self) -> dict[str, set[str]]:
        """For each participant, the participants subscribed to a topic it publishes."""
        expected = set(self.barrier.expected)
        readers: dict[str, set[str]] = {}
        for topic, _ in self.get_topic_names_and_types():
            if topic in NOT_WATCHED:
                continue
            subs = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)} & expected
            for pub in self.get_publishers_info_by_topic(topic):
                if pub.node_name in expected:
                    readers.setdefault(pub.node_name, set()).update(subs)
        return readers

    def _graph_size(self) -> tuple[int, int]:
        pubs = subs = 0
        for topic, _ in self.get_topic_names_and_types():
            pubs += self.count_publishers(topic)
            subs += self.count_subscribers(topic)
        return pubs, subs

    def _lockstep_loop(self) -> None:
        log = self.get_logger()
        t_wait = time.monotonic()
        while self._running:
            awaited = self._ready_to_start()
            if not awaited:
                break
            if time.monotonic() - t_wait > self.cfg.stall_warn_s:
                log.warning(f'lockstep: waiting for {awaited} to start')
                t_wait = time.monotonic()
            self._wake.wait(0.05)
            self._wake.clear()
        if not self._running:
            return
        readers = self._participant_readers()
        with self._lock:
            self.barrier.link(readers)
        self._started_wall = time.monotonic()
        log.info('lockstep: every participant is up, sim time starts')
        with self._lock:
            first = self.sim.state(t_ns=self._t0_ns + self.sim.t_ns)
        self._publish([first])
        last_progress = time.monotonic()
        while self._running:
            c0 = time.perf_counter()
            moved, who = self._lockstep_step()
            self._busy_s += time.perf_counter() - c0
            now = time.monotonic()
            if moved:
                last_progress = now
                continue
            if self._end_ns is not None and self._clock_ns >= self._end_ns:
                self._drain(now)
                return
            if now - last_progress > self.cfg.stall_warn_s:
                with self._lock:
                    who = self.barrier.blocking(self._t0_ns + self.sim.t_ns + self._tick_ns,
                                                self._clock_ns + self._tick_ns)
                log.warning(f'lockstep: no progress for {now - last_progress:.0f} s at sim time '
                            f'{self.sim.t_s:.3f} s, waiting for {", ".join(who) or "nobody"}')
                last_progress = now
            w0 = time.monotonic()
            self._wake.wait(0.5)
            self._wake.clear()
            for name in who:          # wall time the plant waited, per participant it waited for
                self._waits[name] = self._waits.get(name, 0.0) + time.monotonic() - w0

    def _lockstep_step(self) -> tuple[bool, list[str]]:
        """Compute and publish what the barrier allows now: (whether anything went out, the
        participants it waits for otherwise)."""
        states: list[SimState] = []
        who: list[str] = []
        with self._lock:
            horizon = self.barrier.state_horizon()
            if self._end_ns is not None:
                horizon = min(horizon, self._end_ns)
            if math.isfinite(horizon):
                # whole messages of state_batch states: the same run gives the same messages
                window = self._tick_ns * self.cfg.state_batch
                horizon = self._t0_ns + (int(horizon) - self._t0_ns) // window * window
            while self._t0_ns + self.sim.t_ns + self._tick_ns <= horizon:
                self.sim.advance_to(self.sim.t_ns + self._tick_ns)
                states.append(self.sim.state(t_ns=self._t0_ns + self.sim.t_ns))
                if len(states) >= self.cfg.state_batch:
                    break
            latest = self._t0_ns + self.sim.t_ns
            clocks = []
            u = self._clock_ns + self._tick_ns if self._clock_ns >= 0 else self._t0_ns
            while u <= latest and self.barrier.clock_allows(u):
                clocks.append(u)
                u += self._tick_ns
            if not states and not clocks:
                who = self.barrier.blocking(latest + self._tick_ns, u)
        if states:
            self._publish(states)
        for c in clocks:      # every tick: a timer due at each of them fires at each of them
            self._publish_clock(c)
        return bool(states or clocks), who

    def _drain(self, end_wall: float) -> None:
        """At the end: wait until the graph has answered the last instants, then exit."""
        t0 = time.monotonic()
        while self._running and time.monotonic() - t0 < DRAIN_MAX_S:
            if time.monotonic() - self._last_report > DRAIN_QUIET_S:
                break
            self._wake.wait(0.1)
            self._wake.clear()
        wall = end_wall - (self._started_wall or end_wall)
        sim_s = (self._clock_ns - self._t0_ns) * 1e-9
        rtf = sim_s / wall if wall > 0 else math.inf
        self._finished = (f'{sim_s:.3f} s of sim time in {wall:.1f} s '
                          f'(real-time factor {rtf:.2f})')
        waits = sorted(self._waits.items(), key=lambda kv: -kv[1])
        self.get_logger().info(f'lockstep: done, {self._finished}; waited for ' + (
            ', '.join(f'{n} {w:.1f} s' for n, w in waits[:4]) or 'nobody'))
        self._running = False
        import rclpy
        rclpy.try_shutdown(context=self.context)

    def real_time_factor(self) -> float:
        """Sim seconds per wall second since sim time started (lockstep)."""
        start = getattr(self, '_started_wall', None)
        if not start:
            return 0.0
        return (self._clock_ns - self._t0_ns) * 1e-9 / max(time.monotonic() - start, 1e-9)

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._wake.set()
            self._thread.join(2.0)

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        wall = max(time.monotonic() - self._wall0, 1e-9)
        values = {'scenario': self.cfg.scenario, 'seed': self.cfg.seed,
                  'fault': self.cfg.fault or 'none',
                  'fault_on': str(self.sim.fault.on(self.sim.t_s)).lower(),
                  'rate_hz': f'{self._rate.rate_hz():.1f}', 'sim_time_s': f'{self.sim.t_s:.3f}',
                  'cpu_fraction': f'{self._busy_s / wall:.3f}',
                  'duty_msgs': self._duty_msgs, 'bad_duty_msgs': self._bad_duty}
        if self.cfg.lockstep:
            values.update({'mode': 'lockstep', 'real_time_factor':
                           f'{self.real_time_factor():.3f}',
                           'waited_s': {k: round(v, 1) for k, v in sorted(self._waits.items())}})
            awaited = self._ready_to_start() if self._started_wall is None else ''
            if awaited:
                return WARN, f'waiting for {awaited}', values
            return OK, 'lockstep', values
        values.update({'mode': 'real time', 'lag_ms': f'{self._lag_s * 1e3:.2f}',
                       'skips': self._skips, 'skipped_s': f'{self._skipped_s:.3f}'})
        if self._skips:
            return WARN, f'fell behind real time {self._skips} times', values
        return OK, 'real time', values


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
