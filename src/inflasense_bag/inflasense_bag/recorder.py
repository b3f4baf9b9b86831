"""Recording live topics into a rosbag2 bag, as ``ros2 bag record`` does.

Subscriptions are raw (``raw=True``): CDR bytes go from DDS to the bag without deserialization,
stamped with the middleware's receive time; the callback only queues them and a writer thread
appends them, so a slow disk never blocks the executor. Each topic is subscribed once its
publishers are discovered, with the QoS rosbag2 adapts to their offers (reliable only when all
offer reliable, transient-local likewise) and the offers are recorded in the metadata.
Discovery goes on during the recording, so topics that appear later are recorded too.

A recording ends on its stop event (the verb sets it on SIGINT and SIGTERM), after
``duration_s`` or at ``max_size_bytes``; on every ending the queue is drained and the bag
closed, so its metadata agrees with its storage.

Usable as a library: :func:`record_to_bag` runs in any thread of any process, with an rclpy
context of its own (it does not touch the caller's rclpy state).
"""
from __future__ import annotations

import errno
import os
import queue
import re
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inflasense_common.errors import InflasenseError
from inflasense_common.process import StopSignals

from .bagio import (
    STORAGES,
    BagError,
    BagWriter,
    UnknownTypeError,
    message_class,
    qos_from_rclpy,
    typestore_for,
)
from .live import offer
from .topic_tools import adapt_qos, select_topics

__all__ = ['RecordOptions', 'RecordResult', 'Recorder', 'record_to_bag',
           'install_stop_signals']


@dataclass(frozen=True)
class RecordOptions:
    """What to record and when to stop.

    Attributes:
        topics: topic names to record (waited for until they appear).
        all_topics: record every topic (hidden ``_`` topics excepted), as ``-a``.
        regex: also record topics matching this (``re.search``), as ``-e``.
        exclude: do not record topics matching this (unless named), as ``-x``.
        storage: 'mcap' (default, as ros2 bag) or 'sqlite3'.
        duration_s: stop after this long (s); 0 = until stopped.
        max_size_bytes: stop once this many message bytes are written; 0 = no limit.
            (rosbag2 splits the bag into files instead; rosbags writes one file per bag.)
        depth: keep-last depth of each subscription (messages): room for the executor to fall
            behind (a loaded machine) without loss; memory is used only while it is behind
            (1000 640x480 mono8 images: 307 MB).
        discovery_period_s: how often the graph is polled for new topics and publishers (s).
        use_sim_time: stamp each message in the bag with the last /clock time received (as
            ``ros2 bag record --use-sim-time``); messages before the first /clock get its time.
            Otherwise the middleware's receive time (system clock).
        lockstep_name: with ``use_sim_time``, take part in a lockstep simulation as the node of
            this name: the simulator starts only once every named topic that has a publisher is
            subscribed (``inflasense_common.lockstep``), so the bag misses no first message.
    """

    topics: tuple[str, ...] = ()
    all_topics: bool = False
    regex: str | None = None
    exclude: str | None = None
    storage: str = 'mcap'
    duration_s: float = 0.0
    max_size_bytes: int = 0
    depth: int = 1000
    discovery_period_s: float = 0.1
    use_sim_time: bool = False
    lockstep_name: str = ''

    def validate(self) -> None:
        if not (self.topics or self.all_topics or self.regex):
            raise InflasenseError('nothing to record: name topics, or give -a or -e REGEX')
        if self.storage not in STORAGES:
            raise InflasenseError(f'unknown storage {self.storage!r} '
                                  f'(expected one of {", ".join(STORAGES)})')
        if self.duration_s < 0 or self.max_size_bytes < 0 or self.depth < 1:
            raise InflasenseError('duration and max size must be >= 0, depth >= 1')
        from rclpy.exceptions import NameValidationException
        from rclpy.validate_full_topic_name import validate_full_topic_name
        for t in self.topics:
            try:  # else it would wait for a publisher that no topic name can have
                validate_full_topic_name(_normalize(t))
            except NameValidationException as e:
                why = str(e).splitlines()[0].removeprefix('Invalid topic name: ').rstrip(':')
                raise InflasenseError(f'{t!r} is not a valid topic name: {why}') from None
        for pattern in (self.regex, self.exclude):
            if pattern is not None:
                try:  # before the bag is created: a typo leaves no empty bag behind
                    re.compile(pattern)
                except re.error as e:
                    raise InflasenseError(f'bad regular expression {pattern!r}: {e}') from None


@dataclass
class RecordResult:
    """What a recording wrote."""

    path: Path
    counts: dict[str, int] = field(default_factory=dict)   # topic -> messages written
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> why it was not recorded
    duration_s: float = 0.0
    size_bytes: int = 0
    stop_reason: str = ''
    peak_backlog: int = 0  # most messages waiting for the writer at once

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        """The final line: totals and per-topic counts."""
        per = ', '.join(f'{t}: {n}' for t, n in sorted(self.counts.items())) or 'no topics'
        return (f'Recorded {self.total} messages on {len(self.counts)} topics to {self.path} '
                f'in {self.duration_s:.1f} s ({self.size_bytes / 1e6:.1f} MB, peak backlog '
                f'{self.peak_backlog}) [{per}]')


_ADD = object()  # queue marker: add a topic to the bag
#: Free space kept on the output's disk for closing the bag (metadata, mcap summary, sqlite3).
DISK_RESERVE_BYTES = 256 * 1024


def install_stop_signals(stop: threading.Event) -> Callable[[], None]:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only); returns a restorer.

    ``stop`` is set from a thread of its own (:class:`StopSignals`), not from a Python signal
    handler: ``Event.set`` takes the event's lock, which the interrupted main thread may hold.
    """
    return StopSignals(lambda _signum: stop.set()).close


def _normalize(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


class Recorder:
    """One recording into a new bag at ``path``.

    Args:
        path: the bag directory to create (refused if it exists).
        options: what to record.
        log: where progress lines go (one line each).
    """

    def __init__(self, path: str | Path, options: RecordOptions,
                 log: Callable[[str], None] = print) -> None:
        options.validate()
        self.options = options
        self.log = log
        self.path = Path(path)
        self._q: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._ready = threading.Event()
        self._types: Any = None
        self._subs: dict[str, Any] = {}
        self._offers: dict[str, set[tuple[bool, bool]]] = {}
        self._qos_of: dict[str, tuple[bool, bool]] = {}
        self.result = RecordResult(self.path)
        self._stop = threading.Event()
        self._writer_error: BaseException | None = None
        self._early: deque[tuple[str, bytes]] = deque()

    # -- discovery ---------------------------------------------------------------------------

    def _own(self, info: Any) -> bool:
        return info.node_name == self._node.get_name() and \
            info.node_namespace == self._node.get_namespace()

    def _discover(self) -> None:
        names_types = dict(self._node.get_topic_names_and_types())
        o = self.options
        available = [t for t in names_types
                     if t in self._named or not any(p.startswith('_') for p in t.split('/'))]
        for topic in select_topics(available, topics=sorted(self._named), all_topics=o.all_topics,
                                   regex=o.regex, exclude=o.exclude):
            if topic in self.result.skipped:
                continue
            pubs = [i for i in self._node.get_publishers_info_by_topic(topic) if not self._own(i)]
            if not pubs:
                continue
            if topic in self._subs:
                self._check_new_offers(topic, pubs)
                continue
            self._subscribe(topic, pubs, names_types[topic])

    def _check_new_offers(self, topic: str, pubs: list[Any]) -> None:
        offers = {offer(i) for i in pubs}
        new = offers - self._offers[topic]
        if not new:
            return
        self._offers[topic] |= new
        reliable, transient = self._qos_of[topic]
        if (reliable and not all(r for r, _ in new)) or (transient and not all(t for _, t in new)):
            self.log(f'[WARN] a new publisher of {topic} offers a less strict QoS than the '
                     f'recording subscribed with; its messages are not recorded')

    def _skip(self, topic: str, why: str) -> None:
        self.result.skipped[topic] = why
        self.log(f'[WARN] not recording {topic}: {why}')

    def _subscribe(self, topic: str, pubs: list[Any], types: list[str]) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        if len(set(types)) > 1:
            self.log(f'[WARN] {topic} is published with several types ({", ".join(types)}); '
                     f'recording {types[0]}')
        msgtype = types[0]
        try:
            cls = message_class(msgtype)
        except UnknownTypeError as exc:
            self._skip(topic, f'{exc} (no Python message package for it)')
            return
        reliable, transient = adapt_qos(offer(i) for i in pubs)
        try:
            self._types = typestore_for([msgtype], self._types)
        except UnknownTypeError as exc:
            self._skip(topic, str(exc))
            return
        # the writer thread adds the connection before any message of it (the queue is FIFO)
        self._q.put((_ADD, topic, msgtype, [qos_from_rclpy(i.qos_profile) for i in pubs]))
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.options.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                        else DurabilityPolicy.VOLATILE))
        put = self._q.put
        if self.options.use_sim_time:
            clock = self._node.get_clock()
            early = self._early

            def on_message(data: bytes, info: dict[str, Any]) -> None:
                t = clock.now().nanoseconds
                if not t:                       # no /clock yet: wait for its first time
                    early.append((topic, data))
                    return
                while early:
                    top, d = early.popleft()
                    put((top, t, d))
                put((topic, t, data))
        else:
            def on_message(data: bytes, info: dict[str, Any]) -> None:
                # the middleware's receive time (ns, system clock), not the executor's later one
                put((topic, info.get('received_timestamp') or time.time_ns(), data))
        self._subs[topic] = self._node.create_subscription(cls, topic, on_message, profile,
                                                           raw=True)
        self._offers[topic] = {offer(i) for i in pubs}
        self._qos_of[topic] = (reliable, transient)
        self.result.counts.setdefault(topic, 0)
        self.log(f"Subscribed to topic '{topic}' ({msgtype}, "
                 f"{'reliable' if reliable else 'best effort'}"
                 f"{', transient local' if transient else ''})")

    # -- writing -----------------------------------------------------------------------------

    def _write_loop(self) -> None:
        """The writer thread: owns the bag (sqlite3 objects must stay in their thread)."""
        o = self.options
        try:
            self._writer = BagWriter(self.path, storage=o.storage)
        except BaseException as exc:
            self._writer_error = exc
            self._ready.set()
            return
        self._ready.set()
        counts = self.result.counts
        full = False
        try:
            while True:
                item = self._q.get()
                if item is None:
                    return
                if item[0] is _ADD:
                    _, topic, msgtype, qos = item
                    self._writer.add_topic(topic, msgtype, qos)
                    continue
                backlog = self._q.qsize()
                if backlog > self.result.peak_backlog:
                    self.result.peak_backlog = backlog
                if full:
                    continue  # what arrives after the size limit stays out of the bag
                topic, t_ns, data = item
                if self._disk_low(len(data)):
                    # stop while the bag can still be closed: a storage that hits ENOSPC loses
                    # its last chunk and summary (mcap) or its whole transaction (sqlite3)
                    full = True
                    self._writer_error = OSError(
                        errno.ENOSPC, 'the disk is almost full, recording stopped while the '
                        f'bag could still be closed ({shutil.disk_usage(self.path).free} '
                        'bytes free)')
                    self._stop.set()
                    continue
                self._writer.write(topic, t_ns, data)
                counts[topic] += 1
                if o.max_size_bytes and self._writer.bytes_written >= o.max_size_bytes:
                    full = True
                    self.result.stop_reason = f'reached max size {o.max_size_bytes} bytes'
                    self._stop.set()
        except BaseException as exc:  # keep the bag closable; the run reports it
            self._writer_error = exc
            self._stop.set()
        finally:
            try:
                self._writer.close()
            except Exception as exc:  # a full disk fails the last chunk or the metadata
                self._writer_error = self._writer_error or exc
                self._stop.set()

    def _disk_low(self, nbytes: int) -> bool:
        """Too little free space left to write ``nbytes`` more and still close the bag."""
        w = self._writer
        try:
            free = shutil.disk_usage(self.path).free
        except OSError:
            return False
        buffered = max(w.bytes_written - w.size_bytes(), 0)   # not on the disk yet
        return free < buffered + 2 * nbytes + DISK_RESERVE_BYTES

    # -- run ---------------------------------------------------------------------------------

    def run(self, stop: threading.Event | None = None) -> RecordResult:
        """Record until ``stop`` is set, the duration passes or the size is reached.

        Raises:
            BagError: the bag exists already, or writing failed.
        """
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        o = self.options
        self._named = {_normalize(t) for t in o.topics}
        writer = threading.Thread(target=self._write_loop, name='bag-writer', daemon=True)
        writer.start()
        self._ready.wait()
        if self._writer_error is not None:  # the bag could not be created (exists already...)
            writer.join()
            raise self._writer_error
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        t0 = time.monotonic()
        try:
            from rclpy.parameter import Parameter
            self._node = rclpy.create_node(
                o.lockstep_name or f'inflasense_recorder_{os.getpid()}', context=ctx,
                enable_rosout=False,
                start_parameter_services=False, parameter_overrides=[
                    Parameter('use_sim_time', Parameter.Type.BOOL, o.use_sim_time)])
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(self._node)
            if o.use_sim_time and o.lockstep_name:
                from inflasense_common.lockstep import LockstepReporter
                LockstepReporter(self._node, inputs=lambda: (
                    sorted(self._named), sorted(self._subs))).join()
            self.log(f'Recording to {self.path} ({o.storage})')
            next_discovery = 0.0
            waiting_logged = False
            while not self._stop.is_set() and not (stop is not None and stop.is_set()):
                now = time.monotonic()
                if o.duration_s and now - t0 >= o.duration_s:
                    self.result.stop_reason = f'duration {o.duration_s:g} s reached'
                    break
                if now >= next_discovery:
                    self._discover()
                    next_discovery = now + o.discovery_period_s
                    missing = self._named - set(self._subs) - set(self.result.skipped)
                    if missing and not waiting_logged and now - t0 > 2.0:
                        self.log(f'Waiting for topics to appear: {", ".join(sorted(missing))}')
                        waiting_logged = True
                executor.spin_once(timeout_sec=0.05)
            if not self.result.stop_reason:
                self.result.stop_reason = 'stopped'
            # Stop receiving first, then let the writer drain what was received.
            while self._early:        # /clock never came: their receive order, at time 0
                top, d = self._early.popleft()
                self._q.put((top, 0, d))
            for sub in self._subs.values():
                self._node.destroy_subscription(sub)
            self._subs.clear()
        finally:
            self._q.put(None)
            if writer.is_alive():
                writer.join()
            self.result.duration_s = time.monotonic() - t0
            self.result.size_bytes = sum(
                p.stat().st_size for p in self.path.iterdir() if p.is_file())
            try:
                self._node.destroy_node()
            except Exception:  # node never created
                pass
            rclpy.try_shutdown(context=ctx)
        if self._writer_error is not None:
            raise BagError(f'{self.path}: writing failed ({self._writer_error}); '
                           f'the bag holds what was written before')
        return self.result


def record_to_bag(path: str | Path, topics: Sequence[str] = (), *, all_topics: bool = False,
                  regex: str | None = None, exclude: str | None = None, storage: str = 'mcap',
                  duration_s: float = 0.0, max_size_bytes: int = 0,
                  stop: threading.Event | None = None, log: Callable[[str], None] = print,
                  handle_signals: bool = False) -> RecordResult:
    """Record ``topics`` (or all, or a regex) into a new bag at ``path``; returns the counts.

    Runs until ``stop`` is set (or the duration/size limit). With ``handle_signals`` (main
    thread only) SIGINT and SIGTERM end it cleanly too. The launcher can instead run
    ``inflasense record -o BAG TOPICS...`` as a child and send it SIGINT;
    the child prints :meth:`RecordResult.summary` as its last line.
    """
    opts = RecordOptions(topics=tuple(topics), all_topics=all_topics, regex=regex,
                         exclude=exclude, storage=storage, duration_s=duration_s,
                         max_size_bytes=max_size_bytes)
    rec = Recorder(path, opts, log=log)
    stop = stop if stop is not None else threading.Event()
    restore = install_stop_signals(stop) if handle_signals else None
    try:
        return rec.run(stop)
    finally:
        if restore is not None:
            restore()
