"""Replay of a bag's images through the real features and estimator nodes.

The nodes run as their own processes (``python -m inflasense_features.node`` ...) with
localhost discovery; this process publishes the recorded image bytes as they are (no
deserialization on the way out) with the bag's timing divided by ``rate``, and takes every
/estimate/position back. Latency is the receipt time of an estimate minus the publish time of
its image, both on this process's monotonic clock. Before the first frame a warm-up image (the
first frame with a stamp no frame has) is sent until its estimate returns, so that the whole
chain is matched and no frame is lost to discovery.
"""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_bag.bagio import (
    BagReader,
    MissingTopicError,
    deserialize,
    message_class,
    serialize,
)
from inflasense_common.contract import TOPICS, qos
from inflasense_common.errors import InflasenseError
from inflasense_common.messages import read_quality
from inflasense_common.process import pdeathsig_preexec
from inflasense_common.ros_env import ros_env
from inflasense_common.stamps import cdr_header_stamp_ns, fill_stamp, to_ns
from inflasense_estimator.dataset import IMAGE_TOPIC

INFO_TOPIC = '/camera/camera_info'

WARMUP_STAMP_NS = 1          # 1 ns after the epoch: no recorded image has it


class ReplayError(InflasenseError):
    """The node graph could not be started or did not answer."""


@dataclass
class ReplayResult:
    """What came back from the nodes."""

    stamps_ns: np.ndarray             # every image published (bag order)
    estimates: dict[int, np.ndarray]  # image stamp -> (x, y, z) m
    latency_ms: np.ndarray
    duration_s: float
    node_output: dict[str, str]
    #: image stamp -> row, for the topics of a model with the shape head and the guard:
    #: ``pose`` (x, y, z m, quaternion x y z w, variances x y z m^2, rx ry rz rad^2),
    #: ``shape`` (per layer x, y, z m, quaternion x y z w), ``quality`` (score, threshold,
    #: flagged 0/1)
    extra: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)


def pose_row(msg: Any) -> tuple[float, ...]:
    """/estimate/pose as (x, y, z, qx, qy, qz, qw, var x, y, z, rx, ry, rz)."""
    p, q, c = msg.pose.pose.position, msg.pose.pose.orientation, msg.pose.covariance
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w, *(float(c[7 * i]) for i in range(6)))


def shape_row(msg: Any) -> tuple[float, ...]:
    """A PoseArray as (x, y, z, qx, qy, qz, qw) per pose."""
    return tuple(v for p in msg.poses for v in (p.position.x, p.position.y, p.position.z,
                                                p.orientation.x, p.orientation.y,
                                                p.orientation.z, p.orientation.w))


def quality_row(msg: Any) -> tuple[float, float, float]:
    """/estimate/quality as (score, threshold, flagged 0/1) (NaN where a value is missing)."""
    got = read_quality(msg)
    if got is None:
        return (math.nan, math.nan, math.nan)
    flagged, score, threshold, _why = got

    def num(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            return math.nan
    return num(score), num(threshold), float(flagged)


#: the estimator's further topics (types from the contract) and how a message becomes a row
EXTRA_TOPICS = {
    'pose': ('/estimate/pose', pose_row),
    'shape': ('/estimate/shape', shape_row),
    'quality': ('/estimate/quality', quality_row),
}


class _NodeProc:
    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.lines: deque[str] = deque(maxlen=200)
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, env=ros_env(), start_new_session=True,
                                  preexec_fn=pdeathsig_preexec())
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip())

    def check_alive(self) -> None:
        if self.p.poll() is not None:
            self._t.join(2)
            last = self.lines[-1] if self.lines else '(no output)'
            raise ReplayError(f'{self.name} exited with status {self.p.returncode}: {last}')

    def stop(self) -> str:
        import signal
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._t.join(2)
        return '\n'.join(self.lines)


def node_argv(module: str, *params: str) -> list[str]:
    argv = [sys.executable, '-m', module, '--ros-args']
    for p in params:
        argv += ['-p', p]
    return argv


def replay(bag_path: str | Path, model_path: str | Path, S: int, *, rate: float = 1.0,
           start_timeout_s: float = 60.0, tail_timeout_s: float = 10.0,
           max_in_flight: int = 5, lid_pattern: str | Path | None = None,
           log=None) -> ReplayResult:
    """Play the bag's images into features_node -> estimator_node; collect the estimates.

    Args:
        bag_path: bag with /camera/image_raw.
        model_path: model file for estimator_node.
        S: grid size of the model (features_node's S).
        rate: playback speed factor on the recorded image timing.
        start_timeout_s: deadline for the nodes to start and answer the warm-up image.
        tail_timeout_s: after the last frame, how long to wait for missing estimates.
        max_in_flight: frames published but not yet estimated before the next one waits (up
            to 5 s). The nodes keep the last 10 messages (reliable, keep-last): on a starved
            machine a burst would overwrite frames in their queues; waiting keeps every frame
            and delays the schedule instead, and the latency is still measured from the
            actual publish time.
        lid_pattern: the lid's dots for estimator_node's lid fit (its ``lid_pattern_file``);
            the bag's /camera/camera_info is then played with its images (the fit needs the
            calibration and every image, so a fit slower than the images delays the schedule).

    Raises:
        ReplayError: a node exited (its last line is in the message) or did not answer.
    """
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Image


    say = log or (lambda _m: None)
    est_params = [f'model_path:={Path(model_path).resolve()}']
    if lid_pattern is not None:
        est_params.append(f'lid_pattern_file:={Path(lid_pattern).resolve()}')
    procs = [
        _NodeProc('features_node', node_argv('inflasense_features.node', f'S:={S}',
                                             'width:=0', 'height:=0')),
        _NodeProc('estimator_node', node_argv('inflasense_estimator.node', *est_params)),
    ]
    ctx = rclpy.Context()
    # Ctrl-C must raise here (and the finally stop the nodes), not just shut the context down
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'inflasense_evaluate_{id(ctx) % 100000}', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    received: dict[int, tuple[int, tuple[float, float, float]]] = {}
    lock = threading.Lock()

    def on_estimate(msg: PointStamped) -> None:
        now = time.monotonic_ns()
        with lock:
            received.setdefault(to_ns(msg.header.stamp), (now, (msg.point.x, msg.point.y,
                                                                msg.point.z)))

    pub = node.create_publisher(Image, IMAGE_TOPIC, qos(IMAGE_TOPIC))
    info_pub = (node.create_publisher(message_class(TOPICS[INFO_TOPIC].type), INFO_TOPIC,
                                      qos(INFO_TOPIC)) if lid_pattern is not None else None)
    node.create_subscription(PointStamped, '/estimate/position', on_estimate,
                             qos('/estimate/position'))
    extra: dict[str, dict[int, np.ndarray]] = {k: {} for k in EXTRA_TOPICS}
    for key, (topic, to_row) in EXTRA_TOPICS.items():
        def on_extra(msg: Any, key: str = key, to_row: Any = to_row) -> None:
            row = np.asarray(to_row(msg), dtype=np.float64)
            with lock:
                extra[key].setdefault(to_ns(msg.header.stamp), row)
        node.create_subscription(message_class(TOPICS[topic].type), topic, on_extra, qos(topic))
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and ctx.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    sent: dict[int, int] = {}
    stamps: list[int] = []
    outputs: dict[str, str] = {}
    try:
        with BagReader(bag_path) as bag:
            info_bytes = None
            if info_pub is not None:
                info = next(bag.messages([INFO_TOPIC]), None)
                if info is None:
                    raise MissingTopicError(f'{bag_path}: no {INFO_TOPIC}: the lid fit needs '
                                            "the camera's calibration")
                info_bytes = info.data
            frames = ((m.data, m.msgtype) for m in bag.messages([IMAGE_TOPIC]))
            first = next(frames, None)
            if first is None:
                raise MissingTopicError(f'{bag_path}: no images on {IMAGE_TOPIC}')
            warm = deserialize(*first)
            fill_stamp(warm.header.stamp, WARMUP_STAMP_NS)
            warm_bytes = serialize(warm)
            say('waiting for features_node and estimator_node ...')
            deadline = time.monotonic() + start_timeout_s
            next_warm = 0.0
            while WARMUP_STAMP_NS not in received:
                for p in procs:
                    p.check_alive()
                if time.monotonic() > deadline:
                    raise ReplayError(f'the nodes did not answer within {start_timeout_s:.0f} s')
                if pub.get_subscription_count() > 0 and time.monotonic() >= next_warm:
                    if info_pub is not None:
                        info_pub.publish(info_bytes)
                    pub.publish(warm_bytes)
                    next_warm = time.monotonic() + 0.5
                time.sleep(0.01)
            say('replaying ...')
            t_start = time.monotonic_ns()
            t_first_stamp: int | None = None

            def publish(data: bytes, stamp: int) -> None:
                nonlocal t_first_stamp
                if t_first_stamp is None:
                    t_first_stamp = stamp
                target = t_start + int((stamp - t_first_stamp) / rate)
                delay = (target - time.monotonic_ns()) / 1e9
                if delay > 0:
                    time.sleep(delay)
                give_up = time.monotonic() + 5.0
                while time.monotonic() < give_up:
                    with lock:
                        pending = sum(1 for t in stamps[-2 * max_in_flight:]
                                      if t not in received)
                    if pending < max_in_flight:
                        break
                    time.sleep(0.001)
                sent[stamp] = time.monotonic_ns()
                stamps.append(stamp)
                if info_pub is not None:
                    info_pub.publish(info_bytes)   # the calibration: the first one recorded
                pub.publish(data)

            for data, msgtype in _chain(first, frames):
                stamp = _image_stamp(data, msgtype)
                publish(data, stamp)
        t_end = time.monotonic_ns()
        deadline = time.monotonic() + tail_timeout_s
        want = set(stamps)
        last_n = -1
        while time.monotonic() < deadline:
            with lock:
                n = len(want & received.keys())
                # a model with the shape head publishes its pose, shape and quality just
                # after the position: wait for those of the last frames too
                extra_done = all(want <= rows.keys() for rows in extra.values() if rows)
            if n == len(want) and extra_done:
                break
            if n != last_n:      # still arriving: keep the full tail time from now
                last_n = n
                deadline = max(deadline, time.monotonic() + 2.0)
            time.sleep(0.05)
        duration_s = (max(t_end, _last_receipt(received, want)) - t_start) / 1e9
    finally:
        stop.set()
        spinner.join(2)
        for p in procs:
            outputs[p.name] = p.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    with lock:
        est = {t: np.asarray(v, dtype=np.float64) for t, (_r, v) in received.items()
               if t in sent}
        lat = np.asarray([(received[t][0] - sent[t]) / 1e6 for t in sent if t in received])
        extra = {k: {t: v for t, v in rows.items() if t in sent} for k, rows in extra.items()}
    return ReplayResult(np.asarray(stamps, dtype=np.int64), est, lat, duration_s, outputs,
                        {k: v for k, v in extra.items() if v})


def _chain(first, rest):
    yield first
    yield from rest


def _last_receipt(received: dict[int, tuple[int, object]], want: set[int]) -> int:
    ts = [received[t][0] for t in want if t in received]
    return max(ts) if ts else 0


def _image_stamp(data: bytes, msgtype: str) -> int:
    stamp = cdr_header_stamp_ns(data)
    if stamp is not None:
        return stamp
    return to_ns(deserialize(data, msgtype).header.stamp)
