"""Lockstep simulation: the nodes of a sim graph tell the simulator how far they have come.

In lockstep (sim_node's ``lockstep: true``, every other node with ``use_sim_time: true``) the
simulator advances only as fast as the graph answers, so what happens in simulated time does not
depend on the machine's speed. Each *participant* node publishes on ``/sim/lockstep`` (one with a
clock lead, a controller, on ``/sim/lockstep/answers``; diagnostic_msgs/DiagnosticStatus,
``name`` = the node's name) after its steps:

``next_ns``
    the sim instant (ns, the clock of ``/clock``) of its next step not yet done; a node driven by
    its input messages (camera, features, estimator, ToF, mocap) reports the stamp of the last
    message it handled + 1 ns.
``state_lead_ns``
    the plant may compute states up to ``next_ns + state_lead_ns`` (inclusive); ``-1``: no bound.
    pressure_node reports 0: the plant never integrates past an instant whose valve duty is not
    decided. Sensors report a few frame periods: how far they may fall behind.
``clock_lead_ns``
    ``/clock`` may reach ``u`` only while ``u < next_ns + clock_lead_ns``; ``-1``: no bound. A
    controller whose step at ``s`` publishes its answer stamped ``s + D`` (the instant it takes
    effect) reports ``D``, so no node acts at ``s + D`` before that answer went out.
``sim_state``
    ``1`` if the node reads ``/sim/state`` (a sim backend): the simulator waits for that many
    matched readers before it starts.
``matched``
    ``topic=n;...``: how many subscribers each of the node's publishers has matched. Until sim
    time starts the node repeats its report every 0.2 s; the simulator starts once every
    publisher has matched every subscriber of its topic the simulator sees, so no first
    message is lost to a reader that the writer has not matched yet (a volatile writer sends a
    reader only what comes after the match).
answers
    a controller's report carries its answer, the command that takes effect at ``next_ns``
    (``pressure_setpoint_pa`` of elongation_ctrl_node, ``elongation_setpoint_m`` of
    setpoint_sequence; empty: no command), and pressure_node's its duty (``valve_duty``
    ``inlet,outlet``, in force until ``next_ns``). The consumers take these commands from the
    reports, so a command and the permission to use it come in one message: messages on
    different topics are not ordered, not even from one sender. The command topics still carry
    every command (for recordings and for users); a consumer on sim time ignores there the ones
    a participant's reports carry too (stamped on sim time) and applies a command stamped on the
    wall clock (a user's) at its next step.
``wants`` / ``subscribed``
    a node that subscribes as publishers appear (the recorder): the topics it is to take and
    those it has subscribed; the simulator starts once it has subscribed every one of them
    that has a publisher.

Within one sim instant the order is therefore fixed: the plant's state, the sensors' samples of
it, the estimates, then the controllers, whose answers take effect one control period later, as
the real rig's capture-to-valve latency does. The simulator's side of the rule is
:class:`LockstepBarrier`; a node's side is :class:`LockstepReporter`.
"""
from __future__ import annotations

import bisect
import dataclasses
import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

#: the topic of the participants' reports
LOCKSTEP_TOPIC = '/sim/lockstep'
#: ... of those with a clock lead (controllers): the only ones a :class:`LockstepGate` reads
ANSWERS_TOPIC = '/sim/lockstep/answers'
#: sim time 0 in ns since the epoch (2023-11-14T22:13:20Z): the stamps of every lockstep run and
#: of ``generate`` start here, whole seconds, so that every period of whole ms divides it
SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000
NO_LEAD = -1
#: ``next_ns`` of a participant that has left the run
LEFT_NS = 2 ** 62
#: the commands a report can carry
ANSWER_KEYS = frozenset({'pressure_setpoint_pa', 'elongation_setpoint_m', 'valve_duty'})
#: stamps from here to a year later are sim time (the wall clock is years past it)
_SIM_SPAN_NS = 365 * 86400 * 1_000_000_000
#: topics whose matches do not matter for the start (their readers come and go), and that
#: carry no data between participants
NOT_WATCHED = frozenset({LOCKSTEP_TOPIC, ANSWERS_TOPIC, '/rosout', '/parameter_events',
                         '/diagnostics'})


def sim_time_active(node: Any) -> bool:
    """Whether ``node`` runs on ``/clock`` (its ``use_sim_time`` parameter)."""
    try:
        return bool(node.get_parameter('use_sim_time').value)
    except Exception:  # a node without the parameter (tests' fakes): wall clock
        return False


def now_ns(node: Any) -> int:
    """The node's clock (sim time when ``use_sim_time``), ns."""
    return int(node.get_clock().now().nanoseconds)


def lockstep_qos(depth: int = 1) -> Any:
    """Reliable, transient local: a simulator started later gets each participant's latest
    report. Writers keep their last one; the simulator's reader needs a deep history, because
    a keyless topic's keep-last history is shared by all writers (one report would overwrite
    another's before the executor took it)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class LockstepReporter:
    """A participant's reports on ``/sim/lockstep`` (does nothing on the wall clock).

    Args:
        node: the participant node.
        state_lead_s: see the module docstring (None: no bound).
        clock_lead_s: see the module docstring (None: no bound).
        sim_state: the node reads /sim/state.
        inputs: ``() -> (wanted topics, subscribed topics)`` of a node that subscribes as
            publishers appear.
    """

    def __init__(self, node: Any, *, state_lead_s: float | None = None,
                 clock_lead_s: float | None = None, sim_state: bool = False,
                 inputs: Any = None) -> None:
        self.active = sim_time_active(node)
        self.next_ns = 0
        self.reports = 0
        self._node = node
        self._pub = None
        self._state_lead = NO_LEAD if state_lead_s is None else int(round(state_lead_s * 1e9))
        self._clock_lead = NO_LEAD if clock_lead_s is None else int(round(clock_lead_s * 1e9))
        self._sim_state = int(bool(sim_state))
        self._inputs = inputs
        self._joined = False
        if self.active:
            from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
            from rclpy.clock import Clock, ClockType
            self._msg_type, self._kv = DiagnosticStatus, KeyValue
            topic = ANSWERS_TOPIC if self._clock_lead >= 0 else LOCKSTEP_TOPIC
            self._pub = node.create_publisher(DiagnosticStatus, topic, lockstep_qos())
            self._repeat = node.create_timer(0.2, self._repeat_until_started,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _repeat_until_started(self) -> None:
        if not self._joined:
            return
        if now_ns(self._node) > 0:          # sim time runs: the match counts are settled
            self._repeat.cancel()
            return
        self.report(self.next_ns)

    def _matched(self) -> str:
        out = []
        for pub in list(getattr(self._node, 'publishers', ())):
            topic = pub.topic_name
            if topic not in NOT_WATCHED:
                out.append(f'{topic}={pub.get_subscription_count()}')
        return ';'.join(sorted(out))

    def join(self) -> None:
        """The first report: nothing done yet (the simulator counts it from its start)."""
        self._joined = True
        self.report(0)

    def report(self, next_ns: int, **answers: str) -> None:
        """Tell the simulator that the next step of this node is at ``next_ns``; ``answers``
        are the commands of the step (see the module docstring)."""
        if self._pub is None:
            return
        self.next_ns = int(next_ns)
        kv = self._kv
        starting = now_ns(self._node) == 0
        extra = []
        if self._inputs is not None and starting:
            wants, subscribed = self._inputs()
            extra = [kv(key='wants', value=';'.join(sorted(wants))),
                     kv(key='subscribed', value=';'.join(sorted(subscribed)))]
        msg = self._msg_type(name=self._node.get_name(), message='lockstep', values=[
            kv(key='next_ns', value=str(self.next_ns)),
            kv(key='state_lead_ns', value=str(self._state_lead)),
            kv(key='clock_lead_ns', value=str(self._clock_lead)),
            kv(key='sim_state', value=str(self._sim_state)),
            kv(key='matched', value=self._matched() if starting else ''), *extra,
            *(kv(key=k, value=v) for k, v in answers.items())])
        self._pub.publish(msg)
        self.reports += 1

    def leave(self, timeout_s: float = 2.0) -> None:
        """The last report of a node that stops taking part (it constrains nothing more),
        acknowledged by its readers (bounded) before the node may go: a reliable sample still
        unacknowledged when its writer is destroyed is lost, and whoever waits for this node
        would wait for good."""
        self.report(LEFT_NS)
        if self._pub is not None:
            from rclpy.duration import Duration
            self._pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def done(self, stamp_ns: int) -> None:
        """A message-driven participant handled the message stamped ``stamp_ns``.

        It reports once it is half its state lead past its last report (every message with no
        lead): the simulator's bound then lags the last message handled by at most half the
        lead, and the reports cost their readers less (mocap handles 200 states a sim second).
        """
        step = self._state_lead // 2 if self._state_lead > 0 else 0
        if stamp_ns + 1 > self.next_ns + step or (self.next_ns == 0 and stamp_ns >= 0):
            self.report(stamp_ns + 1)


@dataclass
class Progress:
    """What the simulator knows of one participant."""

    next_ns: int = 0
    state_lead_ns: int = NO_LEAD
    clock_lead_ns: int = NO_LEAD
    sim_state: bool = False
    matched: tuple[tuple[str, int], ...] = ()
    wants: tuple[str, ...] = ()
    subscribed: tuple[str, ...] = ()
    answers: tuple[tuple[str, str], ...] = ()


def parse_report(msg: Any) -> tuple[str, Progress]:
    """(name, progress) of a /sim/lockstep message.

    Raises:
        ValueError: a value is missing or not an integer.
    """
    values = {kv.key: kv.value for kv in msg.values}
    try:
        matched = tuple((t, int(n)) for t, _, n in
                        (item.rpartition('=') for item in values.get('matched', '').split(';')
                         if item))
        def topics(key: str) -> tuple[str, ...]:
            return tuple(t for t in values.get(key, '').split(';') if t)
        return str(msg.name).lstrip('/'), Progress(
            int(values['next_ns']), int(values['state_lead_ns']), int(values['clock_lead_ns']),
            values.get('sim_state', '0') == '1', matched, topics('wants'), topics('subscribed'),
            tuple((k, v) for k, v in values.items() if k in ANSWER_KEYS))
    except (KeyError, ValueError) as exc:
        raise ValueError(f'{LOCKSTEP_TOPIC} report of {msg.name!r} is malformed: {exc}') from None


class LockstepBarrier:
    """The simulator's rule: how far the plant and ``/clock`` may go given the reports.

    Args:
        participants: the node names to wait for (every one must have reported before the
            simulation starts).
        start_ns: sim instant of the start; a report below it counts as the start.
    """

    def __init__(self, participants: Iterable[str], start_ns: int) -> None:
        self.expected = tuple(dict.fromkeys(p.lstrip('/') for p in participants))
        self.start_ns = int(start_ns)
        self.progress: dict[str, Progress] = {}
        self.readers: dict[str, frozenset[str]] = {}

    def link(self, readers: dict[str, Iterable[str]]) -> None:
        """Who takes whose messages: ``readers[p]``, the participants that subscribe to a
        topic participant ``p`` publishes (the graph at the start; names outlive a respawn)."""
        self.readers = {p.lstrip('/'): frozenset(r.lstrip('/') for r in rs) - {p.lstrip('/')}
                        for p, rs in readers.items()}

    def downstream(self, name: str) -> list[str]:
        """The participants that take, directly or through others, what ``name`` publishes."""
        seen: list[str] = []
        todo = [name]
        while todo:
            for r in sorted(self.readers.get(todo.pop(), ())):
                if r != name and r not in seen:
                    seen.append(r)
                    todo.append(r)
        return seen

    def update(self, name: str, progress: Progress, now_ns: int | None = None) -> list[str]:
        """Take a report of ``name``; returns the participants it released (see below).

        A report never moves a participant back, except a join (``next_ns`` 0) after it had
        gone on: that is the node respawned (a fault). It starts again from ``now_ns``, the
        simulator's present, as it gets only the states from now on. What the dead node held
        and what it would have published before that instant never comes: every message-driven
        participant downstream of it (a state lead, no clock lead: features and estimates of a
        respawned camera) goes on from there too, or the plant would wait for them for good.
        Controllers are not released: they step without their inputs after a while.
        """
        released: list[str] = []
        if name in self.expected:
            old = self.progress.get(name)
            if old is not None and progress.next_ns < old.next_ns:
                rejoin = progress.next_ns == 0 and now_ns is not None
                progress = dataclasses.replace(
                    progress, next_ns=max(old.next_ns, now_ns) if rejoin else old.next_ns)
                if rejoin:
                    released = self._release(self.downstream(name), progress.next_ns)
            self.progress[name] = progress
        return released

    def _release(self, names: Iterable[str], next_ns: int) -> list[str]:
        out = []
        for n in names:
            p = self.progress.get(n)
            if (p is not None and p.state_lead_ns > 0 and p.clock_lead_ns < 0
                    and p.next_ns < next_ns):
                self.progress[n] = dataclasses.replace(p, next_ns=next_ns)
                out.append(n)
        return out

    def missing(self) -> list[str]:
        """Participants that have not reported yet."""
        return [p for p in self.expected if p not in self.progress]

    def unmatched(self, subscribers: Any, publishers: Any = None) -> list[str]:
        """``name topic m/n`` for each participant publisher that matched fewer subscribers
        than ``subscribers(topic)`` (how many the simulator sees), and ``name topic`` for each
        wanted topic with ``publishers(topic)`` > 0 that a participant has not subscribed."""
        out = []
        for name, p in self.progress.items():
            if publishers is not None:
                out += [f'{name} {t} not subscribed' for t in p.wants
                        if t not in p.subscribed and publishers(t) > 0]
            for topic, n in p.matched:
                want = subscribers(topic)
                if n < want:
                    out.append(f'{name} {topic} {n}/{want}')
        return out

    def sim_state_readers(self) -> int:
        return sum(1 for p in self.progress.values() if p.sim_state)

    def _next(self, p: Progress) -> int:
        return max(p.next_ns, self.start_ns)

    def state_horizon(self) -> float:
        """The last instant (ns) the plant may compute a state for (inf: no bound)."""
        h = math.inf
        for p in self.progress.values():
            if p.state_lead_ns >= 0:
                h = min(h, self._next(p) + p.state_lead_ns)
        return h

    def clock_allows(self, u_ns: int) -> bool:
        """Whether ``/clock`` may show ``u_ns``."""
        return all(u_ns < self._next(p) + p.clock_lead_ns for p in self.progress.values()
                   if p.clock_lead_ns >= 0)

    def blocking(self, state_ns: int, clock_ns: int) -> list[str]:
        """The participants that keep the state ``state_ns`` or the clock ``clock_ns`` back."""
        out = []
        for name, p in self.progress.items():
            if p.state_lead_ns >= 0 and state_ns > self._next(p) + p.state_lead_ns:
                out.append(name)
            elif p.clock_lead_ns >= 0 and clock_ns >= self._next(p) + p.clock_lead_ns:
                out.append(name)
        return out


class StepClock:
    """Seconds for a node's control library: sim time since ``SIM_EPOCH_NS`` on ``/clock``,
    ``time.monotonic()`` on the wall clock (whose stamps are not used for control)."""

    def __init__(self, node: Any) -> None:
        self.sim = sim_time_active(node)
        self._node = node

    def now_ns(self) -> int:
        """The node's clock (ns)."""
        return now_ns(self._node)

    def now_s(self) -> float:
        if self.sim:
            return (now_ns(self._node) - SIM_EPOCH_NS) * 1e-9
        return time.monotonic()

    def stamp_s(self, stamp_ns: int) -> float:
        """A message stamp on the scale of :meth:`now_s` (sim time only)."""
        return (int(stamp_ns) - SIM_EPOCH_NS) * 1e-9


class StepGrid:
    """The instants of a periodic step on sim time: each multiple of ``period_ns`` up to now,
    once. /clock may skip a tick (its subscription keeps the last message only); the lockstep
    keeps it from passing a step's instant before that step is done, so none is lost."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = int(period_ns)
        self.next_ns: int | None = None

    def due(self, now_ns: int) -> list[int]:
        """The step instants not yet handed out up to ``now_ns``, oldest first."""
        if self.next_ns is None:
            self.next_ns = now_ns - now_ns % self.period_ns
        out = []
        while self.next_ns <= now_ns:
            out.append(self.next_ns)
            self.next_ns += self.period_ns
        return out


class StampQueue:
    """Sim time: inputs kept by their stamps and taken when the step of their instant runs.

    Messages of different senders come in any order; the queue stays sorted by stamp (an
    input that arrives out of order goes to its place; equal stamps keep their arrival order).
    """

    def __init__(self) -> None:
        self._q: deque[tuple[int, Any]] = deque()

    def push(self, stamp_ns: int, value: Any) -> None:
        q = self._q
        if q and q[-1][0] > stamp_ns:
            i = bisect.bisect_right([e[0] for e in q], stamp_ns)
            q.insert(i, (stamp_ns, value))
        else:
            q.append((stamp_ns, value))

    def take(self, u_ns: int) -> list[tuple[int, Any]]:
        """The ``(stamp, value)`` pairs stamped at or before ``u_ns``, oldest first."""
        out = []
        q = self._q
        while q and q[0][0] <= u_ns:
            out.append(q.popleft())
        return out

    def __len__(self) -> int:
        return len(self._q)


class PendingSteps:
    """Sim time: the step instants that /clock has passed and that wait for their inputs.

    Each instant gets a wall-clock deadline when it becomes due (``wait_s`` later); a node
    whose inputs do not come by then steps without them (``overdue``) rather than stop the
    whole lockstep.
    """

    def __init__(self, period_ns: int, wait_s: float) -> None:
        self._grid = StepGrid(period_ns)
        self._wait_s = float(wait_s)
        self._q: deque[tuple[int, float]] = deque()

    def add_due(self, now_ns: int) -> None:
        """Queue the step instants up to ``now_ns`` not queued before."""
        deadline = time.monotonic() + self._wait_s
        self._q.extend((t, deadline) for t in self._grid.due(now_ns))

    @property
    def head_ns(self) -> int | None:
        """The oldest waiting instant (None: none waits)."""
        return self._q[0][0] if self._q else None

    def pop(self) -> int:
        return self._q.popleft()[0]

    def overdue(self) -> bool:
        """The oldest waiting instant has passed its deadline."""
        return bool(self._q) and time.monotonic() > self._q[0][1]

    def __bool__(self) -> bool:
        return bool(self._q)


class LockstepGate:
    """A participant's own check that the answers meant for an instant have come.

    /clock reaching ``u`` means the simulator had every report that allows it, but not that
    this node has the answers those reports stand for: they come from other processes, and
    messages of different senders are not ordered. A node that acts on other participants'
    answers (pressure_node on elongation_ctrl_node's, which acts on setpoint_sequence's) keeps
    their reports too and steps at ``u`` only once the same rule holds for what it received:
    each participant sends its answer before its report, one sender to one reader.

    Args:
        node: the participant.
        on_change: called (in the executor) after each report, to run the steps now allowed.
    """

    def __init__(self, node: Any, on_change: Any = None) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        self._me = node.get_name()
        self._others: dict[str, Progress] = {}
        self._answers: dict[str, deque[tuple[int, str]]] = {}
        self._on_change = on_change
        node.create_subscription(DiagnosticStatus, ANSWERS_TOPIC, self._on_report,
                                 lockstep_qos(depth=1000))

    def _on_report(self, msg: Any) -> None:
        try:
            name, progress = parse_report(msg)
        except ValueError:
            return
        if name == self._me or progress.clock_lead_ns < 0:
            return
        old = self._others.get(name)
        if old is None or progress.next_ns > old.next_ns:
            self._others[name] = progress
            for key, value in progress.answers:
                self._answers.setdefault(key, deque()).append((progress.next_ns, value))
            if self._on_change is not None:
                self._on_change()

    def allows(self, u_ns: int) -> bool:
        """Whether every answer meant for instant ``u_ns`` or before has come."""
        return all(u_ns < max(p.next_ns, SIM_EPOCH_NS) + p.clock_lead_ns
                   for p in self._others.values())

    def supplies(self, key: str) -> bool:
        """Whether a participant's reports carry commands ``key``."""
        return key in self._answers

    def take(self, key: str, u_ns: int) -> list[tuple[int, str]]:
        """The commands ``key`` that take effect at ``u_ns`` or before, oldest first:
        (instant, value); each is handed out once."""
        q = self._answers.get(key)
        out = []
        while q and q[0][0] <= u_ns:
            out.append(q.popleft())
        return out


def on_sim_time(stamp_ns: int) -> bool:
    """Whether a stamp is on sim time (the lockstep's scale), not on the wall clock."""
    return SIM_EPOCH_NS <= stamp_ns < SIM_EPOCH_NS + _SIM_SPAN_NS
