"""camera_node: publishes /camera/image_raw and /camera/camera_info from a backend.

The backend captures in a thread of its own (a V4L2 device, a file, or the simulator's
renderer); a publisher thread of this node takes each frame as it comes and publishes the image
and its CameraInfo with the same header (stamp = the backend's capture time), so publishing
never waits on a blocking read and the executor stays free for /sim/state and the diagnostics.
"""
from __future__ import annotations

import threading
from typing import Any

from sensor_msgs.msg import CameraInfo, Image

from inflasense_common.backend import create_backend
from inflasense_common.contract import qos
from inflasense_common.diagnostics import ERROR, OK, WARN, Diagnostics, RateCounter
from inflasense_common.graph_node import GraphNode
from inflasense_common.images import array_to_image
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.node_main import run_node
from inflasense_common.params import declare_config
from inflasense_common.stamps import fill_stamp

from .backends import BACKENDS
from .calibration import choose_calibration, fill_camera_info
from .config import CameraConfig


class CameraNode(GraphNode):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('camera_node', **kwargs)
        self.cfg = declare_config(self, CameraConfig)
        self.bad_states = 0
        self.backend = create_backend(self, BACKENDS, self.cfg, on_bad_state=self._bad_state)
        self.backend.open()
        self.calib, self.calib_source = choose_calibration(self.cfg, self.backend)
        self.pub_image = self.create_publisher(Image, '/camera/image_raw',
                                               qos('/camera/image_raw'))
        self.pub_info = self.create_publisher(CameraInfo, '/camera/camera_info',
                                              qos('/camera/camera_info'))
        self._info = fill_camera_info(CameraInfo(), self.calib)
        # lockstep: the plant may run four frames ahead of the last frame published
        self.lockstep = LockstepReporter(self, state_lead_s=4.0 / self.cfg.framerate,
                                         sim_state=self.cfg.backend == 'sim')
        self.lockstep.join()
        self.rate = RateCounter()
        self.wrong_size = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name='camera_publish',
                                        daemon=True)
        self._thread.start()
        self.diag = Diagnostics(self, self._status, hardware_id=self.cfg.camera_name)
        self.get_logger().info(
            f'camera_node: backend {self.cfg.backend}, {self.cfg.image_width}x'
            f'{self.cfg.image_height} {self.cfg.encoding} at {self.cfg.framerate:g} Hz, '
            f'camera_info from {self.calib_source}')

    def _bad_state(self, reason: str) -> None:
        self.bad_states += 1

    def _publish_loop(self) -> None:
        while not self._stop.is_set():
            frame = self.backend.read(0.1)
            if frame is None:
                continue
            img = frame.image
            if img.shape[0] != self.cfg.image_height or img.shape[1] != self.cfg.image_width:
                self.wrong_size += 1     # the device gave another size than asked
            msg = Image()
            fill_stamp(msg.header.stamp, frame.stamp_ns)
            msg.header.frame_id = self.cfg.frame_id
            array_to_image(img, self.cfg.encoding, msg)
            self._info.header = msg.header
            try:
                self.pub_image.publish(msg)
                self.pub_info.publish(self._info)
            except Exception:   # context shut down while publishing: leave quietly
                # (run_node shuts it down only after close(); this is a shutdown from elsewhere)
                if self._stop.is_set() or not self.context.ok():
                    return
                raise
            self.rate.tick()
            self.lockstep.done(frame.stamp_ns)

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        st = dict(self.backend.status())
        rate = self.rate.rate_hz()
        st.update({'rate_hz': f'{rate:.1f}', 'published': self.rate.total,
                   'framerate': self.cfg.framerate, 'camera_info': self.calib_source})
        if self.bad_states:
            st['bad_states'] = self.bad_states
        if self.wrong_size:
            st['wrong_size'] = self.wrong_size
        if rate == 0.0:
            return (WARN if self.cfg.backend == 'sim' else ERROR), 'no frames', st
        if rate < 0.8 * self.cfg.framerate and not self.lockstep.active:   # sim time: RTF
            return WARN, f'rate {rate:.1f} Hz below {self.cfg.framerate:g} Hz', st
        return OK, 'ok', st

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.backend.close()


def main(args: list[str] | None = None) -> int:
    return run_node(CameraNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
