"""Playing a rosbag2 bag back onto live topics, as ``ros2 bag play`` does.

Messages are published as the raw CDR bytes the bag holds, with the original timing (log-time
deltas divided by ``rate``) and with the QoS recorded in the metadata (reliable/transient-local
only when every recorded offer was; reliable keep-last 10 when the bag records none), with a
depth that holds every message of the topic (up to :data:`MAX_DEPTH`): a reader that matches
the player's writer late (discovery completes on the writer's side first) asks for what it
missed, and the writer still has it. Before the first message the player waits, bounded, until
its publishers and the subscribers already running have matched each other (at least
``min_discovery_s``; see :func:`_wait_discovery` for why). At the end it waits (bounded) until
every reliable message is acknowledged by every matched reader, so the last messages are not
lost with the writer either.

:func:`play_bag` creates an rclpy context and node of its own and leaves the caller's rclpy
state alone: call it from a process that already has rclpy initialized with its own node
(from any thread; its default context and executor are not used), or run ``inflasense play``
as a subprocess. It does not install signal handlers; pass a ``stop`` event to end it early.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inflasense_common.errors import InflasenseError
from inflasense_common.stamps import fill_stamp

from .bagio import BagError, BagReader, UnknownTypeError, message_class, qos_to_rclpy

__all__ = ['CLOCK_TOPIC', 'MAX_DEPTH', 'PlayOptions', 'PlayResult', 'play_bag', 'use_fast_acks']

#: publisher history depth at most this (a topic with more messages keeps the last ones)
MAX_DEPTH = 10000


@dataclass(frozen=True)
class PlayOptions:
    """How to play.

    Attributes:
        rate: playback speed factor (2.0 = twice as fast).
        loop: start again at the end, until stopped.
        topics: only these topics (empty: all).
        start_offset_s: skip the first S seconds of the bag.
        delay_s: wait S seconds (after discovery) before the first message.
        wait_subscribers: wait until every publisher has matched at least this many
            subscribers (0: only those the graph already shows).
        discovery_timeout_s: bound of the wait for subscribers before the first message (s).
        ack_timeout_s: bound of the wait for reliable messages to be acknowledged at the end.
        min_depth: publisher history depth at least this (bursts at high rate).
        settle_s: the graph must stay unchanged this long before playing starts (s).
        min_discovery_s: discovery lasts at least this (s), for the subscribers to match the
            writers in their turn.
        match_grace_s: after the publishers matched, this long for the subscribers to match
            them in their turn (s).
        clock_hz: > 0: publish /clock (rosgraph_msgs/Clock) at this rate from the start of
            playback, the bag time of the playback position (log times of the bag), for nodes
            with ``use_sim_time``; a /clock recorded in the bag is then not played.
    """

    rate: float = 1.0
    loop: bool = False
    topics: tuple[str, ...] = ()
    start_offset_s: float = 0.0
    delay_s: float = 0.0
    wait_subscribers: int = 0
    discovery_timeout_s: float = 10.0
    ack_timeout_s: float = 5.0
    min_depth: int = 100
    settle_s: float = 1.5
    min_discovery_s: float = 3.5
    match_grace_s: float = 0.3
    clock_hz: float = 0.0

    def validate(self) -> None:
        if not self.rate > 0:
            raise InflasenseError(f'rate must be > 0, got {self.rate}')
        if self.start_offset_s < 0 or self.delay_s < 0 or self.wait_subscribers < 0:
            raise InflasenseError('start offset, delay and wait-subscribers must be >= 0')
        if self.clock_hz < 0:
            raise InflasenseError(f'clock rate must be > 0 Hz, got {self.clock_hz}')


@dataclass
class PlayResult:
    """What a playback published."""

    path: Path
    published: dict[str, int] = field(default_factory=dict)  # topic -> messages published
    skipped: dict[str, tuple[int, str]] = field(default_factory=dict)  # topic -> (n, why)
    matched: dict[str, int] = field(default_factory=dict)    # topic -> subscribers matched
    duration_s: float = 0.0
    discovery_s: float = 0.0
    loops: int = 0
    stopped: bool = False

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def summary_lines(self) -> list[str]:
        lines = [f'Published {self.total} messages from {self.path} in {self.duration_s:.2f} s'
                 + (' (stopped)' if self.stopped else '')
                 + f' after {self.discovery_s:.2f} s of discovery']
        for t in sorted(self.published):
            lines.append(f'  {t}: {self.published[t]} published '
                         f'({self.matched.get(t, 0)} subscribers)')
        for t, (n, why) in sorted(self.skipped.items()):
            lines.append(f'  {t}: {n} NOT published: {why}')
        return lines


_FAST_ACKS_XML = '''<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="inflasense_player_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
'''


def use_fast_acks() -> bool:
    """Make this process's Fast DDS writers ask for acknowledgements every 50 ms.

    Fast DDS's default heartbeat period is 3 s, so the wait for the last reliable messages to
    be acknowledged takes up to 3 s; heartbeats go out only while messages are unacknowledged,
    so a short period costs little. Effective only before the process's first rclpy context
    is initialized, and only when the user has no Fast DDS profiles file of their own; the
    ``play`` verb calls it first thing. Returns whether the profile was set.
    """
    import atexit
    import tempfile
    if any(os.environ.get(v) for v in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_DEFAULT_PROFILES_FILE')):
        return False
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return False
    with tempfile.NamedTemporaryFile('w', prefix='inflasense_player_', suffix='.xml',
                                     delete=False) as f:
        f.write(_FAST_ACKS_XML)
    atexit.register(lambda: os.path.exists(f.name) and os.unlink(f.name))
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = f.name
    return True


def _compatible_subscribers(node: Any, topic: str, pub: Any) -> int:
    """Subscriptions the graph shows on ``topic`` whose QoS can match ``pub``'s."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    mine = pub.qos_profile
    n = 0
    for info in node.get_subscriptions_info_by_topic(topic):
        q = info.qos_profile
        if q.reliability == ReliabilityPolicy.RELIABLE and \
                mine.reliability != ReliabilityPolicy.RELIABLE:
            continue
        if q.durability == DurabilityPolicy.TRANSIENT_LOCAL and \
                mine.durability != DurabilityPolicy.TRANSIENT_LOCAL:
            continue
        n += 1
    return n


def _wait_discovery(node: Any, pubs: dict[str, Any], opts: PlayOptions,
                    stop: threading.Event) -> float:
    """Wait until each publisher matched every subscriber the graph shows (bounded); returns
    the seconds waited.

    Discovery of subscribers that already run takes a moment after our participant appears,
    and up to ~3 s when a discovery message was lost (measured: 0.1 s or 2-3 s, about half
    the time each, with Fast DDS 2.14 on localhost), so the graph must also be quiet for
    ``settle_s``. The subscribers' side is as slow: a reader that has not matched the writer
    drops what it sends, and the writer's repair comes as a burst that a shallow keep-last
    reader (depth 10) cannot hold; so the wait lasts at least ``min_discovery_s`` (also when
    ``wait_subscribers`` says how many to expect), and ``match_grace_s`` after the last match.
    """
    t0 = time.monotonic()
    if not pubs:
        return 0.0
    # asked for N subscribers: once they are there, only a short settle for any others
    settle_s = min(opts.settle_s, 0.2) if opts.wait_subscribers else opts.settle_s
    min_s = opts.min_discovery_s
    last_change = t0
    last: dict[str, tuple[int, int]] = {}
    while not stop.is_set():
        now = time.monotonic()
        state = {t: (_compatible_subscribers(node, t, p), p.get_subscription_count())
                 for t, p in pubs.items()}
        if state != last:
            last, last_change = state, now
        ok = all(matched >= max(graph, opts.wait_subscribers)
                 for graph, matched in state.values())
        if ok and now - last_change >= settle_s and now - t0 >= min_s:
            if any(matched for _, matched in state.values()):
                stop.wait(opts.match_grace_s)
            return time.monotonic() - t0
        if now - t0 > opts.discovery_timeout_s:
            return now - t0
        time.sleep(0.02)
    return time.monotonic() - t0


CLOCK_TOPIC = '/clock'


class _BagClock:
    """/clock at ``hz``: the bag time of the playback position (``bag_t0`` at wall ``t0``,
    advancing ``rate`` times as fast as the wall clock)."""

    def __init__(self, node: Any, hz: float, rate: float, stop: threading.Event) -> None:
        from rosgraph_msgs.msg import Clock
        self._Clock = Clock
        self._pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
        self._period = 1.0 / hz
        self._rate = rate
        self._base: tuple[float, int] | None = None
        self._halt = threading.Event()
        self._stop = stop
        self._thread = threading.Thread(target=self._run, name='bag-clock', daemon=True)
        self.published = 0

    def start(self, t0: float, bag_t0: int) -> None:
        """(Re)start at the bag time ``bag_t0`` (a loop starts again at the bag's start)."""
        self._base = (t0, bag_t0)
        if not self._thread.is_alive():
            self._thread.start()

    def _run(self) -> None:
        while not (self._halt.is_set() or self._stop.is_set()):
            base = self._base
            if base is not None:
                t0, bag_t0 = base
                msg = self._Clock()
                fill_stamp(msg.clock, bag_t0 + int((time.monotonic() - t0) * self._rate * 1e9))
                self._pub.publish(msg)
                self.published += 1
            self._halt.wait(self._period)

    def stop(self) -> None:
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(1.0)


def play_bag(path: str | Path, *, rate: float = 1.0, loop: bool = False,
             topics: Sequence[str] = (), start_offset_s: float = 0.0, delay_s: float = 0.0,
             wait_subscribers: int = 0, discovery_timeout_s: float = 10.0,
             clock_hz: float = 0.0, stop: threading.Event | None = None,
             log: Callable[[str], None] | None = None) -> PlayResult:
    """Publish the messages of the bag at ``path``; returns per-topic counts.

    Args:
        path: bag directory, metadata.yaml, or .mcap/.db3 file.
        rate, loop, topics, start_offset_s, delay_s, wait_subscribers, discovery_timeout_s,
            clock_hz: see :class:`PlayOptions`.
        stop: set it (from another thread or a signal handler) to end early.
        log: progress lines (None: quiet).

    Raises:
        BagError: the bag cannot be read or a named topic is not in it.
    """
    opts = PlayOptions(rate=rate, loop=loop, topics=tuple(topics), start_offset_s=start_offset_s,
                       delay_s=delay_s, wait_subscribers=wait_subscribers,
                       discovery_timeout_s=discovery_timeout_s, clock_hz=clock_hz)
    opts.validate()
    stop = stop if stop is not None else threading.Event()
    say = log or (lambda s: None)
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    with BagReader(path) as reader:
        for w in reader.warnings:
            say(f'[WARN] {w}')
        info = reader.topic_info
        want = list(opts.topics) or sorted(info)
        if opts.clock_hz and CLOCK_TOPIC in want:
            want.remove(CLOCK_TOPIC)
            say(f'[WARN] not playing the recorded {CLOCK_TOPIC}: --clock publishes it')
        if unknown := [t for t in want if t not in info]:
            raise BagError(f'{reader.path}: no topic {", ".join(unknown)} in this bag '
                           f'(it has {", ".join(sorted(info)) or "no topics"})')
        result = PlayResult(reader.path)
        classes: dict[str, Any] = {}
        for t in want:
            try:
                classes[t] = message_class(info[t].msgtype)
            except UnknownTypeError as exc:
                result.skipped[t] = (info[t].count, str(exc))
                say(f'[WARN] cannot publish {t}: {exc}; its {info[t].count} messages are '
                    f'skipped')
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = rclpy.create_node(f'inflasense_player_{os.getpid()}_{id(result) % 10000}',
                                     context=ctx, enable_rosout=False,
                                     start_parameter_services=False)
            pubs: dict[str, Any] = {}
            for t, cls in classes.items():
                # deep enough for every message of the topic: none is dropped unacknowledged
                depth = min(max(opts.min_depth, info[t].count), MAX_DEPTH)
                prof = qos_to_rclpy(info[t].qos, min_depth=depth)
                pubs[t] = node.create_publisher(cls, t, prof)
                result.published[t] = 0
            result.discovery_s = _wait_discovery(node, pubs, opts, stop)
            result.matched = {t: p.get_subscription_count() for t, p in pubs.items()}
            short = {t: n for t, n in result.matched.items() if n < opts.wait_subscribers}
            if short:
                say(f'[WARN] fewer than {opts.wait_subscribers} subscribers after '
                    f'{opts.discovery_timeout_s:g} s: ' +
                    ', '.join(f'{t} ({n})' for t, n in sorted(short.items())))
            if opts.delay_s:
                stop.wait(opts.delay_s)
            t_start = time.monotonic()
            first_ns = reader.start_ns + int(opts.start_offset_s * 1e9)
            clock = _BagClock(node, opts.clock_hz, opts.rate, stop) if opts.clock_hz else None
            while pubs and not stop.is_set():
                t0 = time.monotonic()
                bag_t0: int | None = None
                for m in reader.messages(want, start_ns=first_ns):
                    if stop.is_set():
                        break
                    pub = pubs.get(m.topic)
                    if pub is None:
                        continue
                    if bag_t0 is None:
                        bag_t0 = m.t_ns
                        if clock is not None:
                            clock.start(t0, bag_t0)
                    due = t0 + (m.t_ns - bag_t0) / 1e9 / opts.rate
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                    pub.publish(m.data)
                    result.published[m.topic] += 1
                else:
                    result.loops += 1
                    if opts.loop:
                        continue
                    break
                break
            if clock is not None:
                clock.stop()
            result.stopped = stop.is_set()
            # every reliable message acknowledged by every reader matched by now (late ones
            # included) before the writers go; bounded, as a reader may have died
            ack_deadline = time.monotonic() + opts.ack_timeout_s
            for t, p in pubs.items():
                if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE and \
                        result.published[t] and p.get_subscription_count():
                    left = max(0.0, ack_deadline - time.monotonic())
                    if not p.wait_for_all_acked(Duration(seconds=left)):
                        say(f'[WARN] {t}: not every message acknowledged after '
                            f'{opts.ack_timeout_s:g} s')
            result.duration_s = time.monotonic() - t_start
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return result
