"""Lockstep simulation: the nodes of a sim graph tell the simulator how far they have come.

In lockstep (sim_node's ``lockstep: true``, every other node with ``use_sim_time: true``) the
simulator advances only as fast as the graph answers, so what happens in simulated time does not
depend on the machine's speed. Each *participant* node publishes on ``/sim/lockstep``
(diagnostic_msgs/DiagnosticStatus, ``name`` = the node's name) after every step:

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

import dataclasses
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

#: the topic of the participants' reports
LOCKSTEP_TOPIC = '/sim/lockstep'
#: sim time 0 in ns since the epoch (2023-11-14T22:13:20Z): the stamps of every lockstep run and
#: of ``generate`` start here, whole seconds, so that every period of whole ms divides it
SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000
NO_LEAD = -1
#: ``next_ns`` of a participant that has left the run
LEFT_NS = 2 ** 62
#: publishers whose matches do not matter for the start (their readers come and go)
_NOT_WATCHED = frozenset({LOCKSTEP_TOPIC, '/rosout', '/parameter_events', '/diagnostics'})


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
            self._pub = node.create_publisher(DiagnosticStatus, LOCKSTEP_TOPIC, lockstep_qos())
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
            if topic not in _NOT_WATCHED:
                out.append(f'{topic}={pub.get_subscription_count()}')
        return ';'.join(sorted(out))

    def join(self) -> None:
        """The first report: nothing done yet (the simulator counts it from its start)."""
        self._joined = True
        self.report(0)

    def report(self, next_ns: int) -> None:
        """Tell the simulator that the next step of this node is at ``next_ns``."""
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
            kv(key='matched', value=self._matched() if starting else ''), *extra])
        self._pub.publish(msg)
        self.reports += 1

    def leave(self) -> None:
        """The last report of a node that stops taking part (it constrains nothing more)."""
        self.report(LEFT_NS)

    def done(self, stamp_ns: int) -> None:
        """A message-driven participant handled the message stamped ``stamp_ns``."""
        if stamp_ns + 1 > self.next_ns:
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
            values.get('sim_state', '0') == '1', matched, topics('wants'), topics('subscribed'))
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

    def update(self, name: str, progress: Progress, now_ns: int | None = None) -> None:
        """Take a report of ``name``.

        A report never moves a participant back, except a join (``next_ns`` 0) after it had
        gone on: that is the node respawned (a fault). It starts again from ``now_ns``, the
        simulator's present, as it gets only the states from now on.
        """
        if name in self.expected:
            old = self.progress.get(name)
            if old is not None and progress.next_ns < old.next_ns:
                rejoin = progress.next_ns == 0 and now_ns is not None
                progress = dataclasses.replace(
                    progress, next_ns=max(old.next_ns, now_ns) if rejoin else old.next_ns)
            self.progress[name] = progress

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
