"""A stand-in for ``cv2.VideoCapture`` on a V4L2 device: property negotiation and unplugging.

It behaves like OpenCV's V4L2 capture as documented: ``set`` returns whether the device took
the value, ``get`` reads back what is in force (a device that cannot do the requested rate or
size keeps its nearest mode), CAP_PROP_POS_MSEC is the buffer time on CLOCK_MONOTONIC (ms),
``grab`` fails once the device is gone, and a gone device cannot be opened.
"""
from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np


class FakeCamera:
    """The device: what it can do and whether it is plugged in."""

    def __init__(self, max_fps: float = 60.0, modes: tuple = ((640, 480), (1280, 720)),
                 fourccs: tuple = ('MJPG', 'YUYV'), manual_exposure: bool = True) -> None:
        self.max_fps = max_fps
        self.modes = modes
        self.fourccs = fourccs
        self.manual_exposure = manual_exposure
        self.raw_mjpeg = True       # CAP_PROP_CONVERT_RGB = 0 gives the JPEG buffer as is
        self.plugged = True
        self.streaming = True       # False: it opens but delivers no frame (a stalled stream)
        self.frames = 0
        self.sets: list[tuple[int, float]] = []


class FakeVideoCapture:
    camera: FakeCamera | None = None     # set by the test

    def __init__(self, source: Any, api: int = 0) -> None:
        cam = self.camera
        self._open = cam is not None and cam.plugged
        self.api = api
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: 1280.0, cv2.CAP_PROP_FRAME_HEIGHT: 720.0,
                      cv2.CAP_PROP_FPS: 30.0,
                      cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*'YUYV')),
                      cv2.CAP_PROP_EXPOSURE: 100.0, cv2.CAP_PROP_GAIN: 0.0,
                      cv2.CAP_PROP_CONVERT_RGB: 1.0}
        self._t = 0.0

    def isOpened(self) -> bool:  # noqa: N802
        return self._open

    def getBackendName(self) -> str:  # noqa: N802
        return 'V4L2'

    def set(self, prop: int, value: float) -> bool:
        cam = self.camera
        assert cam is not None
        cam.sets.append((prop, value))
        if prop == cv2.CAP_PROP_FOURCC:
            code = int(value)
            name = ''.join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
            if name not in cam.fourccs:
                return False
        elif prop == cv2.CAP_PROP_FPS:
            value = min(value, cam.max_fps)
        elif prop == cv2.CAP_PROP_FRAME_WIDTH:
            if value not in [m[0] for m in cam.modes]:
                return False
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            if value not in [m[1] for m in cam.modes]:
                return False
        elif prop == cv2.CAP_PROP_EXPOSURE and not cam.manual_exposure:
            return False
        elif prop == cv2.CAP_PROP_CONVERT_RGB and not cam.raw_mjpeg:
            return False
        self.props[prop] = float(value)
        return True

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self._t
        return self.props.get(prop, 0.0)

    def grab(self) -> bool:
        cam = self.camera
        if cam is None or not cam.plugged or not self._open:
            return False
        time.sleep(1.0 / self.props[cv2.CAP_PROP_FPS])
        if not cam.streaming:
            return False
        self._t = time.monotonic_ns() / 1e6 - 2.0     # exposure ended 2 ms before dequeue
        cam.frames += 1
        return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        cam = self.camera
        if cam is None or not cam.plugged:
            return False, None
        w = int(self.props[cv2.CAP_PROP_FRAME_WIDTH])
        h = int(self.props[cv2.CAP_PROP_FRAME_HEIGHT])
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 2] = 100 + cam.frames % 100    # red channel counts frames
        fourcc = int(self.props[cv2.CAP_PROP_FOURCC])
        if not self.props[cv2.CAP_PROP_CONVERT_RGB] and fourcc == cv2.VideoWriter_fourcc(*'MJPG'):
            buf = cv2.imencode('.jpg', img)[1].reshape(1, -1)   # raw buffer: one row of bytes
            return True, np.concatenate([buf, np.zeros((1, 64), np.uint8)], 1)  # + padding
        return True, img

    def release(self) -> None:
        self._open = False
