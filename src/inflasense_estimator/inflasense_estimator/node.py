"""estimator_node: /features -> the model's position of the point of interest on
/estimate/position (geometry_msgs/PointStamped, metres, header of the image)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from sensor_msgs.msg import Image

from inflasense_common.contract import qos
from inflasense_common.diagnostics import Diagnostics, RateCounter, stream_status
from inflasense_common.errors import InflasenseError
from inflasense_common.images import image_to_array
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import to_ns
from inflasense_features.features import blocks_to_features

from .model import PositionModel

#: sim time: how far the plant may run ahead of the last message handled (s, 5 frames at 50 Hz)
LOCKSTEP_LEAD_S = 0.1

@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of estimator_node."""

    model_path: str = field(default='', metadata={
        'description': 'model file written by `inflasense train` (.npz)'})
    axes: str = field(default='xyz', metadata={
        'description': "'xyz', or 'z' only (the paper's faster mode; x and y are NaN)"})

    def validate(self) -> None:
        check(bool(self.model_path), 'model_path', 'the path of a model file', self.model_path)
        check(self.axes in ('xyz', 'z'), 'axes', "'xyz' or 'z'", self.axes)


class EstimatorNode(Node):
    """Predicts the position from every feature vector; bad vectors are counted and skipped."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimator_node', **kwargs)
        self.cfg = declare_config(self, EstimatorConfig)
        self.model = PositionModel.load(self.cfg.model_path).subset(self.cfg.axes)
        self._cols = {a: i for i, a in enumerate(self.model.axes)}
        self.rate = RateCounter()
        self.rejected = 0
        self.last_error = ''
        self._pub = self.create_publisher(PointStamped, '/estimate/position',
                                          qos('/estimate/position'))
        self.create_subscription(Image, '/features', self._on_features, qos('/features'))
        # lockstep: the plant may run this far ahead of the last message handled
        self.lockstep = LockstepReporter(self, state_lead_s=LOCKSTEP_LEAD_S)
        self.lockstep.join()
        self._diag = Diagnostics(self, self._status)
        self.get_logger().info(f'estimator_node ready: {self.cfg.model_path} '
                               f'(S={self.model.S}, axes {self.model.axis_names})')

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.last_error = why
        self.get_logger().error(f'/features: skipped a message: {why}',
                                throttle_duration_sec=5.0)

    def _on_features(self, msg: Image) -> None:
        try:
            self._handle(msg)
        finally:
            self.lockstep.done(to_ns(msg.header.stamp))

    def _handle(self, msg: Image) -> None:
        if msg.encoding != '32FC1':
            self._reject(f'encoding {msg.encoding!r}, expected 32FC1')
            return
        try:
            vec, s = blocks_to_features(image_to_array(msg))
        except InflasenseError as exc:
            self._reject(str(exc))
            return
        if s != self.model.S:
            self._reject(f'features for S={s}, the model takes S={self.model.S}')
            return
        if not np.isfinite(vec).all():
            self._reject('non-finite feature values')
            return
        r_mm = self.model.predict_mm(vec)
        out = PointStamped()
        out.header = msg.header
        out.point.x, out.point.y, out.point.z = (
            float(r_mm[self._cols[a]]) / 1000.0 if a in self._cols else math.nan
            for a in 'xyz')
        self._pub.publish(out)
        self.rate.tick()

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        return stream_status(self.rate, self.rejected, self.last_error,
                             model=self.cfg.model_path, axes=self.cfg.axes)


def main(args: list[str] | None = None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
