"""Benchmarks behind ``inflasense bench``: figures printed and written as JSON, not timed tests.

The graph benchmark is end to end: this process plays the camera images of a bag (by default
200 frames that ``inflasense generate`` writes at 100 Hz) at a fixed rate, each freshly stamped
so that latency is image stamp -> estimate receipt on one clock; real ``features_node`` and
``estimator_node`` processes turn them into estimates, and this process counts what comes back. The
other sections call the benchmark functions of the packages that own the code being measured.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_bag.bagio import BagReader, MissingTopicError, deserialize
from inflasense_common.contract import qos
from inflasense_common.errors import InflasenseError
from inflasense_common.process import pdeathsig_preexec
from inflasense_common.ros_env import ros_env
from inflasense_common.stamps import cdr_header_stamp_ns, fill_stamp, to_ns


class BenchError(InflasenseError):
    """A benchmark could not run (a node did not start, no model ...)."""


def percentiles_ms(values_s: list[float]) -> dict[str, float]:
    """p50 / p99 / max of a list of durations (s), in ms; NaN when empty."""
    if not values_s:
        return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
    a = np.asarray(values_s) * 1e3
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` (MB)."""
    import psutil
    return psutil.Process(pid).memory_info().rss / 1e6


#: how the benchmarks run ``inflasense`` verbs as child processes: the argv prefix of the command
#: (e.g. ``[sys.executable, '-m', 'inflasense_bringup.cli']``), given by the caller, which is the
#: command itself; this package sits below it and does not import it
Cli = Sequence[str]


def _run_cli(cli: Cli, *args: str, env: dict[str, str]) -> None:
    out = subprocess.run([*cli, *args], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise BenchError(f'inflasense {" ".join(args)} failed: {out.stderr.strip()[-500:]}')


def make_model(cli: Cli, workdir: Path, frames: int = 1000, seed: int = 7) -> Path:
    """Generate a small `collect` data set and train a model on it (for the graph benchmark)."""
    env = ros_env()
    bag = workdir / 'bench_collect'
    model = workdir / 'bench_model'
    _run_cli(cli, 'generate', '-o', str(bag), '--scenario', 'collect', '--frames', str(frames),
             '--seed', str(seed), env=env)
    _run_cli(cli, 'train', str(bag), '-o', str(model), env=env)
    return model


def make_image_bag(cli: Cli, workdir: Path, frames: int = 200, rate_hz: float = 100.0,
                   seed: int = 3) -> Path:
    """A camera bag for the graph benchmark: ``frames`` images of the collect scenario written by
    ``inflasense generate`` at ``rate_hz``."""
    bag = workdir / 'bench_images'
    _run_cli(cli, 'generate', '-o', str(bag), '--scenario', 'collect', '--frames', str(frames),
             '--seed', str(seed), '--rate', f'{rate_hz:g}', env=ros_env())
    return bag


def bag_image_messages(bag: Path, limit: int = 200) -> list[Any]:
    """The first ``limit`` /camera/image_raw messages of ``bag`` (sensor_msgs/Image).

    Raises:
        BenchError: the bag has no images on /camera/image_raw.
    """
    out = []
    with BagReader(bag) as reader:
        if '/camera/image_raw' not in reader.topics:
            raise MissingTopicError(f'{bag}: no /camera/image_raw to play')
        for m in reader.messages(['/camera/image_raw']):
            out.append(deserialize(m.data, m.msgtype))
            if len(out) >= limit:
                break
    if not out:
        raise MissingTopicError(f'{bag}: /camera/image_raw holds no message')
    return out


def graph_benchmark(model: Path, bag: Path, *, fps: float = 100.0, seconds: float = 20.0,
                    warmup_s: float = 2.0, lid_pattern: Path | None = None,
                    progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Stream images at ``fps`` through real features/estimator processes; measure the result.

    The images are the /camera/image_raw messages of ``bag`` (:func:`bag_image_messages`),
    played in a loop and restamped as they are sent. With ``lid_pattern`` estimator_node fits
    the lid (its ``lid_pattern_file``, its default period), and the bag's first
    /camera/camera_info goes with each image.

    Returns:
        ``{'fps_target', 'fps', 'sent', 'estimated', 'dropped', 'latency_ms': {p50, p99, max},
        'images': {bag, distinct}, 'rss_mb': {node: [start, end]}}``; frames sent in the warm-up
        are not counted.
    """
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions


    say = progress or (lambda s: None)
    msgs = bag_image_messages(bag)
    env = ros_env()
    nodes = {
        'features_node': [sys.executable, '-m', 'inflasense_features.node', '--ros-args',
                          '-r', '__node:=features_node'],
        'estimator_node': [sys.executable, '-m', 'inflasense_estimator.node', '--ros-args',
                           '-r', '__node:=estimator_node', '-p', f'model_path:={model}'],
    }
    info = None
    if lid_pattern is not None:
        nodes['estimator_node'] += ['-p', f'lid_pattern_file:={Path(lid_pattern).resolve()}']
        with BagReader(bag) as reader:
            first = next(reader.messages(['/camera/camera_info']), None)
        if first is None:
            raise MissingTopicError(f'{bag}: no /camera/camera_info for the lid fit')
        info = deserialize(first.data, first.msgtype)
    procs = {n: subprocess.Popen(a, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True,
                                 preexec_fn=pdeathsig_preexec()) for n, a in nodes.items()}
    ctx = rclpy.Context()
    # Ctrl-C must raise here (and the finally stop the nodes), not just shut the context down
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('inflasense_bench', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    sent_at: dict[int, float] = {}
    latencies: list[float] = []
    got: set[int] = set()
    lock = threading.Lock()

    def on_estimate(msg: PointStamped) -> None:
        now = time.time_ns()
        k = to_ns(msg.header.stamp)
        with lock:
            if k in sent_at and k not in got:
                got.add(k)
                latencies.append((now - k) * 1e-9)

    from sensor_msgs.msg import Image
    pub = node.create_publisher(Image, '/camera/image_raw', qos('/camera/image_raw'))
    info_pub = None
    if info is not None:
        from sensor_msgs.msg import CameraInfo
        info_pub = node.create_publisher(CameraInfo, '/camera/camera_info',
                                         qos('/camera/camera_info'))
    node.create_subscription(PointStamped, '/estimate/position', on_estimate,
                             qos('/estimate/position'))
    # a model with the shape head also publishes the pose (and the shape and the quality) of
    # every image: count them, the node's rate covers all of it
    from geometry_msgs.msg import PoseWithCovarianceStamped
    poses: set[int] = set()

    def on_pose(msg: Any) -> None:
        k = to_ns(msg.header.stamp)
        with lock:
            if k in sent_at:
                poses.add(k)
    node.create_subscription(PoseWithCovarianceStamped, '/estimate/pose', on_pose,
                             qos('/estimate/pose'))
    spin = threading.Thread(target=lambda: ex.spin(), daemon=True)
    spin.start()
    try:
        say('waiting for the nodes to start and match')
        deadline = time.monotonic() + 60
        while True:
            for name, p in procs.items():
                if p.poll() is not None:
                    raise BenchError(f'{name} exited with status {p.returncode}: '
                                     f'{(p.stderr.read() if p.stderr else "").strip()[-400:]}')
            if (pub.get_subscription_count() > 0
                    and node.count_publishers('/estimate/position') > 0):
                break
            if time.monotonic() > deadline:
                raise BenchError('features_node / estimator_node did not match within 60 s')
            time.sleep(0.05)
        rss_start: dict[str, float] = {}
        period = 1.0 / fps
        total = int((warmup_s + seconds) * fps)
        n_warm = int(warmup_s * fps)
        say(f'streaming {total} images at {fps:g} fps ({warmup_s:g} s warm-up)')
        t0 = time.perf_counter()
        measured_keys: list[int] = []
        for i in range(total):
            target = t0 + i * period
            while (d := target - time.perf_counter()) > 0:
                time.sleep(min(d, 0.002))
            if i == n_warm:
                rss_start = {n: rss_mb(p.pid) for n, p in procs.items()}
                t_meas = time.perf_counter()
            m = msgs[i % len(msgs)]
            now = time.time_ns()
            fill_stamp(m.header.stamp, now)
            with lock:
                if i >= n_warm:
                    sent_at[now] = time.perf_counter()
                    measured_keys.append(now)
            if info_pub is not None:
                fill_stamp(info.header.stamp, now)
                info_pub.publish(info)
            pub.publish(m)
        t_sent = time.perf_counter() - t_meas
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            with lock:
                if len(got) >= len(measured_keys):
                    break
            time.sleep(0.02)
        rss_end = {n: rss_mb(p.pid) for n, p in procs.items()}
        with lock:
            n_got = len(got)
            n_pose = len(poses)
            lat = list(latencies)
        return {
            'fps_target': fps,
            'fps': len(measured_keys) / t_sent if t_sent > 0 else float('nan'),
            'sent': len(measured_keys),
            'estimated': n_got,
            'dropped': len(measured_keys) - n_got,
            'poses': n_pose,
            'latency_ms': percentiles_ms(lat),
            'images': {'bag': str(bag), 'distinct': len(msgs)},
            'rss_mb': {n: [round(rss_start[n], 1), round(rss_end[n], 1)] for n in procs},
        }
    finally:
        ex.shutdown(timeout_sec=1)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(2)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)


def temp_workdir() -> tempfile.TemporaryDirectory[str]:
    return tempfile.TemporaryDirectory(prefix='inflasense_bench_')


def _descendants(pid: int) -> dict[str, int]:
    """node name -> pid of the launcher's children (from their ``__node:=`` argument)."""
    import psutil
    out: dict[str, int] = {}
    for child in psutil.Process(pid).children(recursive=True):
        try:
            cmd = child.cmdline()
        except psutil.Error:
            continue
        for a in cmd:
            if a.startswith('__node:='):
                out[a.split(':=', 1)[1]] = child.pid
    return out


def lockstep_benchmark(cli: Cli, sim_seconds: float = 20.0, *, model: Path,
                       params: Sequence[str] = (),
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``inflasense launch sim --duration SIM_SECONDS`` in lockstep: the real-time factor
    sim_node reports, and the estimates per sim second a subscriber of this process receives
    (camera at 50 Hz: every 20 ms frame has one)."""
    import re

    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    say = progress or (lambda s: None)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('inflasense_lockstep_bench', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stamps: list[int] = []
    node.create_subscription(PointStamped, '/estimate/position',
                             lambda data: stamps.append(cdr_header_stamp_ns(data) or 0),
                             qos('/estimate/position'), raw=True)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        argv = [*cli, 'launch', 'sim', '--duration', f'{sim_seconds:g}',
                '-p', f'estimator_node.model_path:={Path(model).resolve()}']
        for p in params:
            argv += ['-p', p]
        say(f'lockstep: {sim_seconds:g} s of sim time')
        t0 = time.monotonic()
        r = subprocess.run(argv, env=ros_env(), capture_output=True, text=True,
                           timeout=max(600.0, sim_seconds * 30), preexec_fn=pdeathsig_preexec())
        wall = time.monotonic() - t0
    finally:
        ex.shutdown(timeout_sec=1)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    m = re.search(r'of sim time in ([\d.]+) s \(real-time factor ([\d.]+)\); waited for (.*)',
                  r.stderr)
    if r.returncode != 0 or m is None:
        raise BenchError(f'launch sim (lockstep) failed ({r.returncode}): {r.stderr[-500:]}')
    got = sorted(set(stamps))
    span_s = (got[-1] - got[0]) * 1e-9 if len(got) > 1 else 0.0
    # this subscriber takes no part in the lockstep: it may miss the first estimates, so the
    # rate is over the stamps it got, and the gaps in them are counted
    frames = int(round(span_s * 50)) + 1 if got else 0
    return {'sim_seconds': sim_seconds, 'sim_wall_s': float(m.group(1)),
            'real_time_factor': float(m.group(2)), 'waited_for': m.group(3).strip(),
            'launch_wall_s': round(wall, 1), 'estimates': len(got),
            'estimates_per_sim_s': round((len(got) - 1) / span_s, 2) if span_s else 0.0,
            'estimates_missing_in_span': max(frames - len(got), 0)}


def soak_benchmark(cli: Cli, seconds: float = 600.0, profile: str = 'sim', *,
                   model: Path | None = None,
                   settle_s: float = 20.0, sample_s: float = 10.0,
                   params: Sequence[str] = (),
                   progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run ``inflasense launch PROFILE --realtime`` for ``seconds``; follow every image to its
    estimate.

    Every /camera/image_raw stamp must come back on /features and /estimate/position (reliable
    topics; the estimates copy the image header). Resident memory of each node is sampled every
    ``sample_s`` after a settling time; growth = last sample - first sample. The nodes' last
    /diagnostics tell whether each kept up: the sim's skips (real time), the camera's late
    periods and drops.

    Args:
        params: ``NODE.PARAM:=VALUE`` overrides for the launch (``-p``).
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Image


    say = progress or (lambda s: None)
    env = ros_env()
    extra = ['-p', f'estimator_node.model_path:={Path(model).resolve()}'] if model else []
    for p in params:
        extra += ['-p', p]
    launcher = subprocess.Popen(
        [*cli, 'launch', profile, '--realtime',
         '--duration', str(seconds + settle_s + 5), *extra],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=pdeathsig_preexec())
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('inflasense_soak', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen: dict[str, set[int]] = {'/camera/image_raw': set(), '/features': set(),
                                 '/estimate/position': set()}
    counting = threading.Event()
    lock = threading.Lock()

    def counter(topic: str) -> Callable[[bytes], None]:
        def cb(data: bytes) -> None:
            if counting.is_set() and (stamp := cdr_header_stamp_ns(data)) is not None:
                with lock:
                    seen[topic].add(stamp)
        return cb

    node.create_subscription(Image, '/camera/image_raw', counter('/camera/image_raw'),
                             qos('/camera/image_raw'), raw=True)
    node.create_subscription(Image, '/features', counter('/features'), qos('/features'),
                             raw=True)
    node.create_subscription(PointStamped, '/estimate/position', counter('/estimate/position'),
                             qos('/estimate/position'), raw=True)
    diag: dict[str, dict[str, Any]] = {}

    def on_diag(msg: Any) -> None:
        with lock:
            for st in msg.status:
                diag[st.name.lstrip('/')] = {'level': int.from_bytes(st.level, 'little')
                                             if isinstance(st.level, bytes) else int(st.level),
                                             'message': st.message,
                                             **{kv.key: kv.value for kv in st.values}}
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, qos('/diagnostics'))
    spin = threading.Thread(target=lambda: ex.spin(), daemon=True)
    spin.start()
    samples: list[tuple[float, dict[str, float]]] = []
    try:
        say(f'settling {settle_s:g} s')
        time.sleep(settle_s)
        if launcher.poll() is not None:
            raise BenchError(f'launch {profile} exited early ({launcher.returncode}): '
                             f'{(launcher.stderr.read() if launcher.stderr else "")[-500:]}')
        pids = _descendants(launcher.pid)
        counting.set()
        t0 = time.monotonic()
        ended: set[str] = set()

        def sample() -> dict[str, float]:
            # a node may finish by design (setpoint_sequence exits after its last step)
            out = {}
            for n, pid in pids.items():
                try:
                    out[n] = rss_mb(pid)
                except Exception:  # psutil.NoSuchProcess: it has exited
                    ended.add(n)
            return out

        while (el := time.monotonic() - t0) < seconds:
            samples.append((el, sample()))
            say(f'{el:5.0f}/{seconds:g} s  images {len(seen["/camera/image_raw"])}')
            time.sleep(min(sample_s, max(seconds - el, 0.01)))
        samples.append((seconds, sample()))
        counting.clear()
        time.sleep(1.0)   # let the last estimates of counted images arrive
        with lock:
            imgs = set(seen['/camera/image_raw'])
            feats = set(seen['/features'])
            ests = set(seen['/estimate/position'])
        # the last second of images may still be in flight when counting stopped
        cutoff = max(imgs) - 1_000_000_000 if imgs else 0
        imgs = {s for s in imgs if s <= cutoff and s >= min(imgs) + 1_000_000_000}
        first, last = samples[0][1], samples[-1][1]
        with lock:
            sim, cam = dict(diag.get('sim_node', {})), dict(diag.get('camera_node', {}))
            levels = {n: d['level'] for n, d in diag.items()}
        return {
            'sim_skips': int(sim['skips']) if 'skips' in sim else None,
            'camera': {k: cam.get(k) for k in ('fps', 'render_threads', 'rendered', 'late',
                                               'drops', 'render_ms')},
            'diagnostic_levels': levels,
            'profile': profile, 'seconds': seconds,
            'images': len(imgs), 'camera_fps': len(imgs) / max(seconds - 2.0, 1e-9),
            'features_missing': len(imgs - feats), 'estimates_missing': len(imgs - ests),
            'rss_mb': {n: {'start': round(first[n], 1), 'end': round(last[n], 1),
                           'growth': round(last[n] - first[n], 2)}
                       for n in first if n in last},
            'ended': sorted(ended),
        }
    finally:
        ex.shutdown(timeout_sec=1)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if launcher.poll() is None:
            launcher.send_signal(2)
            try:
                launcher.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, 9)
