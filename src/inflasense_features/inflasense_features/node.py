"""features_node: /camera/image_raw -> the paper's pooled features on /features (32FC1, 6S x S)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from sensor_msgs.msg import Image

from inflasense_common.contract import qos
from inflasense_common.diagnostics import Diagnostics, RateCounter, stream_status
from inflasense_common.graph_node import GraphNode
from inflasense_common.images import ImageError, array_to_image, image_to_array
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import to_ns

from .features import FeatureError, TwoThreadFeatures, extract_features, features_to_blocks

#: sim time: how far the plant may run ahead of the last message handled (s, 5 frames at 50 Hz)
LOCKSTEP_LEAD_S = 0.1

@dataclass(frozen=True)
class FeaturesConfig:
    """Parameters of features_node."""

    S: int = field(default=3, metadata={'description': 'pooling grid size (6 S^2 features)'})
    width: int = field(default=640, metadata={
        'description': 'expected image width (px); 0 accepts any'})
    height: int = field(default=480, metadata={
        'description': 'expected image height (px); 0 accepts any'})
    threads: int = field(default=2, metadata={
        'description': 'threads per image: 2 splits the adaptive threshold (same features, '
                       'less latency), 1 runs it all on the callback thread'})

    def validate(self) -> None:
        check(1 <= self.S <= 16, 'S', 'an integer in 1..16', self.S)
        check(self.threads in (1, 2), 'threads', '1 or 2', self.threads)
        check(self.width >= 0, 'width', '>= 0', self.width)
        check(self.height >= 0, 'height', '>= 0', self.height)


class FeaturesNode(GraphNode):
    """Computes the feature vector of every image; bad images are logged, counted, skipped."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('features_node', **kwargs)
        self.cfg = declare_config(self, FeaturesConfig)
        self.rate = RateCounter()
        self.rejected = 0
        self.last_error = ''
        self._two: TwoThreadFeatures | None = None
        if self.cfg.threads == 2:
            # our own two threads: OpenCV's pool on top of them would only contend for the cores
            cv2.setNumThreads(1)
            self._two = TwoThreadFeatures()
        self._extract = self._two or extract_features
        self._pub = self.create_publisher(Image, '/features', qos('/features'))
        self.create_subscription(Image, '/camera/image_raw', self._on_image,
                                 qos('/camera/image_raw'))
        # lockstep: the plant may run this far ahead of the last message handled
        self.lockstep = LockstepReporter(self, state_lead_s=LOCKSTEP_LEAD_S)
        self.lockstep.join()
        self._diag = Diagnostics(self, self._status)
        self.get_logger().info(f'features_node ready: S={self.cfg.S}, '
                               f'{self.cfg.threads} thread(s) per image')

    def _check_size(self, arr: np.ndarray) -> None:
        h, w = arr.shape[:2]
        if (self.cfg.width and w != self.cfg.width) or (self.cfg.height and h != self.cfg.height):
            raise ImageError(f'image {w}x{h}, expected {self.cfg.width}x{self.cfg.height}')

    def _on_image(self, msg: Image) -> None:
        try:
            self._handle(msg)
        finally:
            self.lockstep.done(to_ns(msg.header.stamp))

    def _handle(self, msg: Image) -> None:
        try:
            arr = image_to_array(msg)
            if msg.encoding not in ('mono8', 'bgr8'):
                raise ImageError(f'encoding {msg.encoding!r}, expected mono8 or bgr8')
            self._check_size(arr)
            vec = self._extract(arr, self.cfg.S)
        except (ImageError, FeatureError) as exc:
            self.rejected += 1
            self.last_error = str(exc)
            self.get_logger().error(f'/camera/image_raw: skipped an image: {exc}',
                                    throttle_duration_sec=5.0)
            return
        out = array_to_image(features_to_blocks(vec, self.cfg.S).astype(np.float32), '32FC1')
        out.header = msg.header
        self._pub.publish(out)
        self.rate.tick()

    def destroy_node(self) -> None:
        if self._two is not None:
            self._two.close()
        super().destroy_node()

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        return stream_status(self.rate, self.rejected, self.last_error, S=self.cfg.S)


def main(args: list[str] | None = None) -> int:
    return run_node(FeaturesNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
