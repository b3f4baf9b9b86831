"""mocap_node backend ``vicon``: a Vicon DataStream client, run in a worker process.

Client library: ``motioncapture`` (PyPI, IMRCLab's libmotioncapture bindings, a manylinux
wheel with the Vicon DataStream SDK compiled in). ``pyvicon-datastream`` was the other
candidate; its sdist downloads Boost from the network while it builds, so it does not install
here (nor on an offline lab PC). It is still supported as ``vicon_client: pyvicon_datastream``
where it is installed, because it exposes what motioncapture's Python API does not:
GetLatencyTotal, the Occluded flag and segments by name.

Why a worker process: motioncapture's Vicon ``connect`` loops inside C++ until the server
answers, holding the GIL (the whole interpreter freezes), and its
``waitForNextFrame`` blocks the same way when the stream stops. So the client runs in a child
process (``python -m inflasense_mocap_bridge.backends.vicon``) that prints one JSON line per
frame; this backend reads the lines in a thread and restarts the worker when it falls silent.

What each client gives, and how it becomes a :class:`MocapSample` (Vicon world frame, m):

- motioncapture: rigid bodies by subject name, position already in m (the library divides the
  SDK's mm by 1000), rotation (w, x, y, z); an occluded subject is simply missing from the
  frame; no latency: the stamp is the receive time minus ``vicon_latency_s``.
- pyvicon_datastream: GetSegmentGlobalTranslation in mm (None when occluded) -> m,
  GetSegmentGlobalRotationQuaternion, GetFrameNumber, GetLatencyTotal (s): the stamp is the
  receive time minus the SDK's latency.

An occluded subject yields a sample with ``occluded=True`` and the last pose seen (NaN before
the first), so the node can report the gap rather than publish a made-up pose.

The fabric layers (``shape_subjects``: one Vicon subject per layer, base up, lid last; see
docs/hardware.md for the markers): each subject's root segment, read from the same Vicon frame
as the main subject and in the same world frame, becomes the sample's ``shape``. An occluded
layer's pose is NaN (position and orientation) in an array that keeps its length, so that a
consumer still knows which layer is which and uses the layers it has; ``layers_occluded`` in the
status counts them. With no ``shape_subjects`` the samples carry no shape.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import os
import subprocess
import sys
import threading
import time
from typing import Any

from inflasense_common.driver import pop_within
from inflasense_common.errors import ConfigError

from . import MocapSample, Pose

CLIENTS = ('motioncapture', 'pyvicon_datastream')
_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)


class ViconMocap:
    """The Vicon backend (see module docstring).

    Reads from ``cfg``: ``vicon_host`` ('localhost:801'), ``subject`` ('inflasense'),
    ``segment`` ('' = the subject's root segment; motioncapture only knows segment == subject),
    ``shape_subjects`` (() = no shape: the subjects of the fabric layers, base up, lid last),
    ``vicon_client`` ('motioncapture'), ``latency_compensation`` (True), ``vicon_latency_s``
    (0.0: used when the client reports no latency), ``vicon_restart_s`` (3.0: restart the
    worker after this long without a frame).
    """

    def __init__(self, cfg: Any = None, *, python: str = sys.executable,
                 env: dict[str, str] | None = None) -> None:
        g = lambda name, default: getattr(cfg, name, default)  # noqa: E731
        self.host = str(g('vicon_host', 'localhost:801'))
        self.subject = str(g('subject', 'inflasense'))
        self.segment = str(g('segment', ''))
        self.shape_subjects = tuple(str(n) for n in g('shape_subjects', ()))
        self.client = str(g('vicon_client', 'motioncapture'))
        if self.client not in CLIENTS:
            raise ConfigError(f"parameter 'vicon_client' must be one of {', '.join(CLIENTS)}, "
                              f'got {self.client!r}')
        self.compensate = bool(g('latency_compensation', True))
        self.fixed_latency_s = float(g('vicon_latency_s', 0.0))
        self.restart_s = float(g('vicon_restart_s', 3.0))
        self._python = python
        self._env = env
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._watch: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._buf: collections.deque[MocapSample] = collections.deque(maxlen=64)
        self._last_pose: tuple[tuple[float, float, float], tuple[float, float, float, float]] = (
            _NAN3, _NAN4)
        self._last_frame_t = 0.0
        self._started_t = 0.0
        self.counts = {'frames': 0, 'occluded': 0, 'layers_occluded': 0, 'drops': 0,
                       'worker_starts': 0}
        self.last_error = ''
        self.worker_stderr = ''
        self.latency_s = math.nan

    # --- life cycle ---
    def open(self) -> None:
        """Start the worker; a Vicon that is not there yet is waited for, not an error."""
        self._stop.clear()
        self._watch = threading.Thread(target=self._watchdog, name='vicon-watch', daemon=True)
        self._watch.start()

    def close(self) -> None:
        self._stop.set()
        self._stop_worker()
        if self._watch is not None:
            self._watch.join(2.0)
            self._watch = None
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> ViconMocap:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start_worker(self) -> None:
        argv = [self._python, '-u', '-m', 'inflasense_mocap_bridge.backends.vicon',
                '--host', self.host, '--client', self.client]
        env = dict(self._env or os.environ)
        env['INFLASENSE_VICON_PARENT'] = str(os.getpid())
        self._proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, env=env, start_new_session=True)
        self._started_t = time.monotonic()
        self.counts['worker_starts'] += 1
        self._reader = threading.Thread(target=self._read_lines, args=(self._proc,),
                                        name='vicon-reader', daemon=True)
        self._reader.start()
        threading.Thread(target=self._read_stderr, args=(self._proc,), name='vicon-stderr',
                         daemon=True).start()

    def _stop_worker(self) -> None:
        p, self._proc = self._proc, None
        if p is None:
            return
        if p.poll() is None:
            p.kill()               # the SDK may be stuck in C++: only a kill ends it
        with contextlib.suppress(Exception):
            p.wait(3.0)
        if self._reader is not None:
            self._reader.join(2.0)

    def _watchdog(self) -> None:
        # every worker is started from this thread: PR_SET_PDEATHSIG ties a worker's life to
        # the thread that forked it, and this one lives until close()
        self._start_worker()
        while not self._stop.wait(0.1):
            p = self._proc
            silent = time.monotonic() - max(self._last_frame_t, self._started_t)
            dead = p is None or p.poll() is not None
            if dead or silent > self.restart_s:
                if not dead:
                    self.last_error = (f'no frame from Vicon {self.host} for {silent:.1f} s; '
                                       'restarting the DataStream client')
                self._stop_worker()
                if self._stop.wait(min(self.restart_s, 1.0)):
                    return
                self._start_worker()

    # --- worker output -> samples ---
    def _read_lines(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if 'error' in msg:
                self.last_error = str(msg['error'])
                continue
            self._on_frame(msg)

    def _read_stderr(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:       # drained so the worker never blocks on a full pipe
            if line.strip():
                self.worker_stderr = line.strip()

    def _on_frame(self, msg: dict[str, Any]) -> None:
        recv_ns = int(msg['t'])
        latency = msg.get('latency_s')
        if latency is None:
            latency = self.fixed_latency_s
        self.latency_s = float(latency)
        stamp = recv_ns - int(round(self.latency_s * 1e9)) if self.compensate else recv_ns
        bodies = msg.get('bodies', {})
        key = self.subject if not self.segment else f'{self.subject}/{self.segment}'
        body = bodies.get(key)
        if body is None and not self.segment:
            body = bodies.get(f'{self.subject}/{self.subject}')
        shape = self._shape(bodies) if self.shape_subjects else None
        if body is None:
            occluded = True
            pos, quat = self._last_pose
            self.counts['occluded'] += 1
            names = ', '.join(sorted(msg.get('bodies', {}))) or 'no subject'
            self.last_error = (f'{key!r} not in the frame (occluded, or misnamed: the stream '
                               f'has {names})')
        else:
            occluded = False
            pos, quat = (tuple(body[:3]), tuple(body[3:7]))
            self._last_pose = (pos, quat)  # type: ignore[assignment]
        sample = MocapSample(pos, quat, stamp, occluded, int(msg.get('n', 0)),  # type: ignore[arg-type]
                             shape)
        self._last_frame_t = time.monotonic()
        with self._cond:
            if len(self._buf) == self._buf.maxlen:
                self.counts['drops'] += 1
            self._buf.append(sample)
            self.counts['frames'] += 1
            if not occluded:
                self.last_error = ''
            self._cond.notify_all()

    def _shape(self, bodies: dict[str, list[float]]) -> tuple[Pose, ...]:
        """The layers' root-segment poses in a frame's bodies; NaN for an occluded layer."""
        out: list[Pose] = []
        for name in self.shape_subjects:
            body = bodies.get(name, bodies.get(f'{name}/{name}'))
            if body is None:
                self.counts['layers_occluded'] += 1
                out.append((_NAN3, _NAN4))
            else:
                out.append((tuple(body[:3]), tuple(body[3:7])))  # type: ignore[arg-type]
        return tuple(out)

    # --- MocapBackend ---
    def read(self, timeout_s: float) -> MocapSample | None:
        with self._cond:
            return pop_within(self._cond, self._buf, timeout_s, self._stop)

    @property
    def connected(self) -> bool:
        return self._last_frame_t > 0 and time.monotonic() - self._last_frame_t < 0.5

    def status(self) -> dict[str, object]:
        p = self._proc
        return {'host': self.host, 'client': self.client, 'subject': self.subject,
                'worker_pid': p.pid if p is not None else 0,
                'segment': self.segment or '(root)', 'connected': self.connected,
                'shape_subjects': ','.join(self.shape_subjects),
                'latency_ms': round(self.latency_s * 1e3, 3),
                'last_error': self.last_error, **self.counts}


# --- the worker process ---------------------------------------------------------------------
def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + '\n')
    sys.stdout.flush()


def _run_motioncapture(host: str) -> None:
    import motioncapture
    hostname = host.rsplit(':', 1)[0] if host.count(':') == 1 else host
    mc = motioncapture.connect('vicon', {'hostname': hostname})   # blocks until connected
    n = 0
    while True:
        mc.waitForNextFrame()
        t = time.time_ns()
        n += 1
        bodies = {}
        for name, rb in mc.rigidBodies.items():
            q = rb.rotation
            bodies[name] = [float(v) for v in rb.position] + [q.x, q.y, q.z, q.w]
        _emit({'t': t, 'n': n, 'bodies': bodies})


def _run_pyvicon(host: str) -> None:
    import pyvicon_datastream as pv
    client = pv.PyViconDatastream()
    while client.connect(host) != pv.Result.Success:
        time.sleep(0.5)
    client.enable_segment_data()
    client.set_stream_mode(pv.StreamMode.ServerPush)
    while True:
        if client.get_frame() != pv.Result.Success:
            time.sleep(0.001)
            continue
        t = time.time_ns()
        bodies: dict[str, list[float]] = {}
        for i in range(client.get_subject_count()):
            subject = client.get_subject_name(i)
            for j in range(client.get_segment_count(subject)):
                segment = client.get_segment_name(subject, j)
                tr = client.get_segment_global_translation(subject, segment)   # mm, None: occl.
                q = client.get_segment_global_quaternion(subject, segment)     # (w, x, y, z)
                if tr is None or q is None:
                    continue
                pose = [float(v) / 1000.0 for v in tr] + [float(q[1]), float(q[2]),
                                                           float(q[3]), float(q[0])]
                bodies[f'{subject}/{segment}'] = pose
                if segment == client.get_subject_root_segment_name(subject):
                    bodies[subject] = pose
        _emit({'t': t, 'n': int(client.get_frame_number()),
               'latency_s': float(client.get_latency_total()), 'bodies': bodies})


def _die_with_parent() -> None:
    """Have the kernel kill this worker when its parent dies (prctl PR_SET_PDEATHSIG): the SDK
    may sit in C++ holding the GIL for ever, where no Python-level check could run."""
    if not sys.platform.startswith('linux'):
        return
    import ctypes
    import signal
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, int(signal.SIGKILL))
    parent = os.environ.get('INFLASENSE_VICON_PARENT')
    if parent and os.getppid() != int(parent):      # the parent died before prctl took
        os._exit(0)


def worker_main(argv: list[str] | None = None) -> int:
    """The DataStream client loop: one JSON line per frame on stdout."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--host', required=True)
    ap.add_argument('--client', choices=CLIENTS, default='motioncapture')
    args = ap.parse_args(argv)
    _die_with_parent()
    try:
        (_run_motioncapture if args.client == 'motioncapture' else _run_pyvicon)(args.host)
    except ImportError as exc:
        _emit({'error': f'vicon_client {args.client!r} is not installed: {exc}'})
        return 3
    except (BrokenPipeError, KeyboardInterrupt):
        return 0
    return 0


if __name__ == '__main__':
    sys.exit(worker_main())
