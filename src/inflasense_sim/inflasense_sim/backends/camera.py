"""camera_node backend ``sim``: the simulated ELP camera rendering the plant's state.

A frame-clock thread of its own takes the newest :class:`~inflasense_sim.state.SimState` from the
:class:`~inflasense_sim.feed.StateFeed` at ``framerate`` and gives it to one of ``render_threads``
threads rendering with :class:`~inflasense_sim.camera_model.FisheyeRenderer`;
:meth:`SimCamera.read` hands out the frames in stamp order. The stamp of a frame is the ``t_ns`` of
the state it shows (its capture time), and its noise is drawn from ``default_rng([seed, t_ns])``:
the same state gives the same image in every run, whatever the thread timing. A state is rendered
once: without a new state no frame comes (the plant is the clock). With ``pixel_format: yuyv`` the
rate is capped where USB 2.0 caps the real camera's uncompressed stream.

Everything the frame shows comes from the state: the plant, the rig's nuisances and the run's
fault (an LED out, a smeared lens, a slipped camera: :mod:`inflasense_sim.faults`), so a faulted
sim_node run gives the images ``inflasense generate --fault`` writes.

In lockstep (the node on sim time) there is no frame clock: every state at or after the next
frame instant (multiples of the frame period in sim time) is rendered, none skipped, and the
renders wait for the reader instead of overwriting unread frames.
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Any

import numpy as np

from inflasense_camera.backends import Frame
from inflasense_common.errors import ConfigError, InflasenseError
from inflasense_sim.feed import FedBySimState

#: Highest YUYV frame rate at 640x480 over USB 2.0 (Hz) [D, docs/simulator.md: ~30-40 fps], scaled
#: with the pixel count for other sizes; MJPEG reaches 100-120 fps [S].
YUYV_MAX_FPS_640x480 = 40.0


class SimCameraError(InflasenseError):
    """The simulated camera cannot run (no feed, bad size)."""


class SimCamera(FedBySimState):
    """Renders the newest simulator state at ``cfg.framerate`` in its own thread.

    Args:
        cfg: camera_node's ``CameraConfig`` (image_width, image_height, framerate, encoding,
            pixel_format (mjpeg: JPEG artefacts at ``jpeg_quality``), seed, render_threads).
        feed: where the node puts every /sim/state.
        renderer: a ready renderer (tests); default one built from ``cfg``.
    """

    def __init__(self, cfg: Any, feed: Any = None, renderer: Any = None,
                 lockstep: bool = False) -> None:
        if feed is None:
            raise SimCameraError('the sim camera needs a StateFeed (feed=...)')
        self.cfg = cfg
        self.feed = feed
        fps = float(cfg.framerate)
        if cfg.pixel_format == 'yuyv':    # uncompressed frames: the USB 2.0 link is the limit
            cap = YUYV_MAX_FPS_640x480 * 640 * 480 / (int(cfg.image_width) *
                                                      int(cfg.image_height))
            fps = min(fps, cap)
        self.fps = fps
        self.period_s = 1.0 / fps
        self.period_ns = int(round(1e9 / fps))
        self.lockstep = bool(lockstep)
        self.encoding = str(cfg.encoding)
        self.seed = int(cfg.seed)
        self._renderer = renderer
        self.threads = int(getattr(cfg, 'render_threads', 1))
        # finished frames not yet read: one per render thread may complete at once
        self._frames: collections.deque[Frame] = collections.deque(maxlen=self.threads + 1)
        self._pending: collections.deque[Any] = collections.deque()   # renders, stamp order
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool: Any = None
        self.rendered = 0
        self.drops = 0          # frames overwritten before anyone read them
        self.late = 0           # periods the render thread missed (rendering too slow)
        self._render_s = 0.0
        self.last_error = ''

    @classmethod
    def for_node(cls, node: Any, cfg: Any, on_bad_state: Any = None) -> SimCamera:
        from inflasense_common.lockstep import sim_time_active
        from inflasense_sim.feed import subscribe_state_feed
        return cls(cfg, feed=subscribe_state_feed(node, on_bad_state),
                   lockstep=sim_time_active(node))

    def open(self) -> None:
        if self._thread is not None:
            return
        if self._renderer is None:
            from inflasense_sim.camera_model import FisheyeRenderer
            jpeg = int(self.cfg.jpeg_quality) if self.cfg.pixel_format == 'mjpeg' else 0
            try:
                self._renderer = FisheyeRenderer(int(self.cfg.image_width),
                                                 int(self.cfg.image_height), seed=self.seed,
                                                 jpeg_quality=jpeg)
            except ValueError as exc:
                raise ConfigError(f'sim camera: {exc}') from None
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run_lockstep if self.lockstep else self._run, name='sim_camera',
            daemon=True)
        self._thread.start()

    def camera_info(self) -> dict:
        """The renderer's intrinsics (CameraInfo content)."""
        if self._renderer is None:
            raise SimCameraError('sim camera not open')
        return self._renderer.camera_info()

    def _run(self) -> None:
        """The frame clock: at every period the newest new state goes to a free render thread.

        With ``render_threads`` > 1 the renders of consecutive frames overlap (OpenCV and the
        big numpy operations release the GIL), so the frame rate is not bound by one frame's
        render time; frames still come out in stamp order.
        """
        from concurrent.futures import ThreadPoolExecutor
        pool = self._pool = ThreadPoolExecutor(self.threads,
                                               thread_name_prefix='sim_camera_render')
        seq = 0
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now < next_t:
                    self._stop.wait(next_t - now)
                    continue
                next_t += self.period_s
                if next_t < now - self.period_s:     # fell behind by more than a period
                    self.late += 1
                    next_t = now + self.period_s
                new_seq, state = self.feed.wait_next(seq, timeout_s=self.period_s)
                if state is None or new_seq == seq:
                    continue
                with self._cond:
                    busy = len(self._pending) >= self.threads
                if busy:                             # every render thread still at work
                    self.late += 1
                    continue
                seq = new_seq
                fut = pool.submit(self._render, state)
                with self._cond:
                    self._pending.append(fut)
                fut.add_done_callback(self._collect)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _run_lockstep(self) -> None:
        """Every state at or after the next frame instant, rendered in turn (no frame clock)."""
        from concurrent.futures import ThreadPoolExecutor
        pool = self._pool = ThreadPoolExecutor(self.threads,
                                               thread_name_prefix='sim_camera_render')
        seq = 0
        next_due: int | None = None
        try:
            while not self._stop.is_set():
                got = self.feed.wait_since(seq, 0.1)
                if not got:
                    continue
                if got[0][0] > seq + 1 and seq:
                    self.drops += got[0][0] - seq - 1      # states the feed no longer had
                seq = got[-1][0]
                for _, state in got:
                    if next_due is None:
                        next_due = int(state.t_ns)
                    if state.t_ns < next_due:
                        continue
                    next_due += self.period_ns
                    with self._cond:      # room for one more frame, or wait for the reader
                        while (len(self._pending) + len(self._frames) > self.threads
                               and not self._stop.is_set()):
                            self._cond.wait(0.1)
                        if self._stop.is_set():
                            return
                        fut = pool.submit(self._render, state)
                        self._pending.append(fut)
                    fut.add_done_callback(self._collect)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _render(self, state: Any) -> Frame | None:
        t0 = time.perf_counter()
        try:
            img = self._renderer.render(state, np.random.default_rng([self.seed, state.t_ns]),
                                        self.encoding)
        except Exception as exc:  # a bad state must not kill the camera
            self.last_error = f'{type(exc).__name__}: {exc}'
            return None
        with self._cond:                             # render threads add up concurrently
            self._render_s += time.perf_counter() - t0
        return Frame(img, int(state.t_ns))

    def _collect(self, _done: Any) -> None:
        """Hand out the finished renders at the head of the queue, in stamp order."""
        with self._cond:
            while self._pending and self._pending[0].done():
                fut = self._pending.popleft()
                frame = None if fut.cancelled() else fut.result()
                if frame is None:
                    continue
                self.rendered += 1
                if len(self._frames) == self._frames.maxlen:
                    self.drops += 1                  # the oldest unread frame is overwritten
                self._frames.append(frame)
                self._cond.notify_all()

    def read(self, timeout_s: float) -> Frame | None:
        """The oldest frame not yet read (frames come in stamp order), or None on timeout."""
        with self._cond:
            if not self._frames:
                self._cond.wait(timeout_s)
            frame = self._frames.popleft() if self._frames else None
            if frame is not None:
                self._cond.notify_all()        # a lockstep render may wait for the room
            return frame

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()         # a lockstep render waiting for room
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._pool is not None:
            # the clock thread shuts its pool down on its way out; should it still be blocked,
            # this does, or the interpreter would wait at exit for the idle workers for good
            self._pool.shutdown(wait=False, cancel_futures=True)

    def status(self) -> dict[str, object]:
        ms = 1e3 * self._render_s / self.rendered if self.rendered else 0.0
        return {'device': 'sim (FisheyeRenderer)', 'fps': f'{self.fps:g}',
                'render_threads': self.threads, 'rendered': self.rendered,
                'drops': self.drops, 'late': self.late, 'render_ms': f'{ms:.2f}',
                'last_error': self.last_error}

    def __enter__(self) -> SimCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
