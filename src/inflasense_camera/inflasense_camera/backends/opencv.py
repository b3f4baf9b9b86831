"""camera_node backend ``opencv``: a V4L2 device (path or index), a video file or a URL.

Capture runs in its own thread at the device's rate, so camera_node's publishing never waits on
a blocking read (the usb_cam lesson, ROS-FACTS.md); :meth:`OpenCvCamera.read` only takes the
newest frame from a small buffer. For a device the buffer keeps the freshest frames and counts
the ones it overwrote (drops); a file is paced at its frame rate and never drops a frame.

Stamps are capture times in wall-clock ns. For a V4L2 device OpenCV's CAP_PROP_POS_MSEC is the
driver's buffer time (CLOCK_MONOTONIC), mapped to wall time with the monotonic->wall offset;
where it is not (other backends, files, where it is media time) the grab time is taken from
the monotonic clock and mapped the same way, so stamps never jump with a wall-clock step.

A lost device (unplugged, read failures) is released and reopened with exponential backoff,
and status() says so; a file ends cleanly (``ended``) or loops when ``loop`` is set.
"""
from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from typing import Any

import numpy as np

from inflasense_common.driver import pop_within
from inflasense_common.errors import ConfigError, InflasenseError

from . import Frame

#: pixel_format parameter -> V4L2 FOURCC
PIXEL_FORMATS = {'mjpeg': 'MJPG', 'yuyv': 'YUYV'}


class OpenCvCameraError(InflasenseError):
    """The camera source cannot be used (a missing file, a bad parameter)."""


def parse_source(device: str) -> tuple[int | str, str]:
    """``(what to give cv2.VideoCapture, kind)`` with kind 'v4l2', 'file' or 'url'."""
    d = str(device).strip()
    if d.isdigit():
        return int(d), 'v4l2'
    if d.startswith('/dev/'):
        return d, 'v4l2'
    if '://' in d:
        return d, 'url'
    return d, 'file'


def to_encoding(img: np.ndarray, encoding: str) -> np.ndarray:
    """A captured image as mono8 (H, W) or bgr8 (H, W, 3) uint8."""
    import cv2
    if encoding == 'mono8':
        if img.ndim == 3:
            return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img


class OpenCvCamera:
    """OpenCV capture in a thread (see the module docstring).

    Reads from ``cfg`` (camera_node's ``CameraConfig``, usb_cam-style names; defaults if
    absent): ``video_device`` ('/dev/video0': a path, an index, a video file or a URL),
    ``image_width`` (640), ``image_height`` (480), ``framerate`` (100.0, asked of a device),
    ``pixel_format`` ('mjpeg' | 'yuyv'), ``encoding`` ('mono8' | 'bgr8'), and where declared
    ``exposure`` (-1: leave the device's auto exposure), ``gain`` (-1: leave), ``loop``
    (False), ``file_framerate`` (0: a file plays at its own rate), ``queue_size`` (2).
    """

    def __init__(self, cfg: Any = None, *, backoff_s: tuple[float, float] = (0.5, 5.0)) -> None:
        g = lambda name, default: getattr(cfg, name, default)  # noqa: E731
        self.device = str(g('video_device', '/dev/video0'))
        self.source, self.kind = parse_source(self.device)
        self.width = int(g('image_width', 640))
        self.height = int(g('image_height', 480))
        self.fps = float(g('framerate', 100.0))
        self.file_fps = float(g('file_framerate', 0.0))
        fmt = str(g('pixel_format', 'mjpeg')).lower()
        if fmt not in PIXEL_FORMATS:
            raise ConfigError(f"parameter 'pixel_format' must be one of "
                                    f"{', '.join(PIXEL_FORMATS)}, got {fmt!r}")
        self.fourcc = PIXEL_FORMATS[fmt]
        self.encoding = str(g('encoding', 'mono8'))
        self.exposure = float(g('exposure', -1.0))
        self.gain = float(g('gain', -1.0))
        self.loop = bool(g('loop', False))
        if self.encoding not in ('mono8', 'bgr8'):
            raise ConfigError(f"parameter 'encoding' must be mono8 or bgr8, "
                                    f'got {self.encoding!r}')
        self._backoff = backoff_s
        self._buf: collections.deque[Frame] = collections.deque(
            maxlen=max(1, int(g('queue_size', 2))))
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cap: Any = None
        self.ended = False
        self.accepted: dict[str, object] = {}
        self.counts = {'frames': 0, 'drops': 0, 'read_failures': 0, 'decode_failures': 0,
                       'opens': 0, 'loops': 0}
        self.last_error = ''
        self.connected = False
        self._raw_mjpeg = False
        self._rate_t0 = time.monotonic()
        self._rate_n = 0
        self.capture_fps = 0.0
        # wall = monotonic + offset, fixed once so stamps follow the monotonic clock
        self._mono_to_wall_ns = time.time_ns() - time.monotonic_ns()

    # --- life cycle ---
    def open(self) -> None:
        """Start the capture thread. A missing file raises; a missing device is retried."""
        if self.kind == 'file' and not os.path.isfile(self.source):
            raise OpenCvCameraError(f'video file {self.source!r} does not exist')
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='opencv-capture', daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(3.0)
            self._thread = None
        self._release()

    def __enter__(self) -> OpenCvCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- consumer side ---
    def read(self, timeout_s: float) -> Frame | None:
        # after a file's end this still waits out the timeout: a caller polling in a loop must
        # not spin; a file reader waiting for room in the buffer is woken after the take
        with self._cond:
            return pop_within(self._cond, self._buf, timeout_s, self._stop, notify=True)

    def status(self) -> dict[str, object]:
        return {'device': self.device, 'kind': self.kind, 'connected': self.connected,
                'ended': self.ended, 'capture_fps': round(self.capture_fps, 2),
                'last_error': self.last_error, **self.accepted, **self.counts}

    # --- capture thread ---
    def _open_capture(self) -> bool:
        import cv2
        api = cv2.CAP_V4L2 if self.kind == 'v4l2' else cv2.CAP_ANY
        cap = cv2.VideoCapture(self.source, api)
        if not cap.isOpened():
            cap.release()
            self.last_error = f'cannot open {self.device!r}'
            return False
        if self.kind == 'v4l2':
            self._configure(cap)
        else:
            self.accepted = {'fps': cap.get(cv2.CAP_PROP_FPS),
                             'width': int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                             'height': int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                             'backend': cap.getBackendName()}
        self._cap = cap
        self.connected = True
        self.counts['opens'] += 1
        return True

    def _configure(self, cap: Any) -> None:
        """Ask for FOURCC, size, rate, exposure and gain; keep what the device accepted."""
        import cv2
        if self.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps > 0:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        exposure_ok = gain_ok = None
        if self.exposure >= 0:
            # V4L2 auto-exposure menu: 1 = manual, 3 = aperture priority (auto)
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
            exposure_ok = bool(cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure))
        if self.gain >= 0:
            gain_ok = bool(cap.set(cv2.CAP_PROP_GAIN, self.gain))
        # mono8 from MJPG: take the raw JPEG and decode only its luminance, which skips the
        # colour conversion of OpenCV's decode + cvtColor
        self._raw_mjpeg = (self.fourcc == 'MJPG' and self.encoding == 'mono8'
                           and bool(cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)))
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
        self.accepted = {
            'fourcc': ''.join(chr((code >> (8 * i)) & 0xFF) for i in range(4)),
            'width': int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            'height': int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            'fps': cap.get(cv2.CAP_PROP_FPS), 'backend': cap.getBackendName(),
            'exposure_set': exposure_ok, 'gain_set': gain_ok, 'raw_mjpeg': self._raw_mjpeg}

    def _release(self) -> None:
        if self._cap is not None:
            with contextlib.suppress(Exception):
                self._cap.release()
        self._cap = None
        self.connected = False

    def _stamp_ns(self, cap: Any, grab_mono_ns: int) -> int:
        import cv2
        if self.kind == 'v4l2':
            buf_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
            buf_ns = int(buf_ms * 1e6)
            # trust the driver's buffer time only if it is on the monotonic clock (within 1 s)
            if buf_ms > 0 and abs(buf_ns - grab_mono_ns) < 1_000_000_000:
                return buf_ns + self._mono_to_wall_ns
        return grab_mono_ns + self._mono_to_wall_ns

    def _run(self) -> None:
        import cv2
        delay = self._backoff[0]
        period = 0.0
        next_t = 0.0
        while not self._stop.is_set():
            if self._cap is None:
                if not self._open_capture():
                    self._stop.wait(delay)
                    delay = min(2 * delay, self._backoff[1])
                    continue
                delay = self._backoff[0]
                if self.kind == 'file':
                    rate = self.file_fps or float(self.accepted.get('fps') or 0) or 30.0
                    period = 1.0 / rate
                    next_t = time.monotonic()
            if self.kind == 'file':        # pace a file at its frame rate
                wait = next_t - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                next_t = max(next_t + period, time.monotonic() - period)
            cap = self._cap
            ok = cap.grab()
            grab_ns = time.monotonic_ns()
            img = cap.retrieve()[1] if ok else None
            if img is None:
                if self.kind == 'file':
                    if self.loop and self.counts['frames'] > 0:
                        self.counts['loops'] += 1
                        if not cap.set(cv2.CAP_PROP_POS_FRAMES, 0):
                            self._release()
                        continue
                    with self._cond:
                        self.ended = True
                        self._cond.notify_all()
                    self._release()
                    return
                self.counts['read_failures'] += 1
                self.last_error = f'{self.device!r}: no frame (device lost?), reopening'
                self._release()
                continue
            if self._raw_mjpeg and (img.ndim == 1 or img.shape[0] == 1):
                img = cv2.imdecode(img.reshape(-1), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    self.counts['decode_failures'] += 1
                    continue
            frame = Frame(to_encoding(img, self.encoding), self._stamp_ns(cap, grab_ns))
            self.last_error = ''       # a frame, not a reopen, is what clears a fault
            self._deliver(frame)

    def _deliver(self, frame: Frame) -> None:
        with self._cond:
            if self.kind == 'file':
                while len(self._buf) == self._buf.maxlen and not self._stop.is_set():
                    self._cond.wait(0.1)       # a file never drops: wait for the reader
            elif len(self._buf) == self._buf.maxlen:
                self.counts['drops'] += 1      # the oldest is overwritten: fresh data wins
            self._buf.append(frame)
            self.counts['frames'] += 1
            self._cond.notify_all()
        self._rate_n += 1
        now = time.monotonic()
        if now - self._rate_t0 >= 1.0:
            self.capture_fps = self._rate_n / (now - self._rate_t0)
            self._rate_t0, self._rate_n = now, 0
