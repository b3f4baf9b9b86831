"""estimator_node: /features -> the model's position of the point of interest on
/estimate/position (geometry_msgs/PointStamped, metres, header of the image).

With a model that has the shape head and the guard (trained on bags with /mocap/shape), every
feature vector also gives, with the same header:

- /estimate/pose (geometry_msgs/PoseWithCovarianceStamped): the point of interest and the lid's
  orientation, from the shape head, the point moved toward the SVRs' estimate by the model's
  per-axis weights (learned on calibration runs; the lid's centre on /estimate/shape moves with
  it); the covariance's diagonal holds the calibrated variances (x, y, z in m^2, rotation about
  x, y, z in rad^2), the rest is 0.
- /estimate/shape (geometry_msgs/PoseArray): every layer's centre and orientation, base up, the
  lid last (the order of /mocap/shape).
- /estimate/quality (diagnostic_msgs/DiagnosticArray): one status 'estimator_node: image
  quality', OK while the image is like the training data, WARN when the guard flags it (its
  score above the threshold, or the SVRs' point and the shape head's further apart than the
  model's disagreement threshold); values ``score``, ``threshold``, ``flagged`` and, with a
  model of format version 4 or later, ``disagreement`` and ``disagreement_threshold``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import (
    PointStamped,
    PoseArray,
    PoseWithCovarianceStamped,
)
from sensor_msgs.msg import Image

from inflasense_common.contract import qos
from inflasense_common.diagnostics import Diagnostics, RateCounter, stream_status
from inflasense_common.errors import InflasenseError
from inflasense_common.graph_node import GraphNode
from inflasense_common.images import image_to_array
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.messages import pose_array, quality_array
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import to_ns
from inflasense_features.features import blocks_to_features

from .model import PositionModel
from .shape import layer_slice, rotvec_deg_to_quat

#: sim time: how far the plant may run ahead of the last message handled (s, 5 frames at 50 Hz)
LOCKSTEP_LEAD_S = 0.1

@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of estimator_node."""

    model_path: str = field(default='', metadata={
        'description': 'model file written by `inflasense train` (.npz)'})
    axes: str = field(default='xyz', metadata={
        'description': "'xyz', or 'z' only (the paper's faster mode; x and y are NaN)"})

    guard_threshold: float = field(default=0.0, metadata={
        'description': "the guard's threshold on the quality score (0: the one learned in "
                       'training, stored in the model file)'})

    def validate(self) -> None:
        check(bool(self.model_path), 'model_path', 'the path of a model file', self.model_path)
        check(self.axes in ('xyz', 'z'), 'axes', "'xyz' or 'z'", self.axes)
        check(math.isfinite(self.guard_threshold) and self.guard_threshold >= 0.0,
              'guard_threshold', '>= 0 (0: the model\'s own)', self.guard_threshold)


class EstimatorNode(GraphNode):
    """Predicts the position from every feature vector; bad vectors are counted and skipped."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimator_node', **kwargs)
        self.cfg = declare_config(self, EstimatorConfig)
        self.model = PositionModel.load(self.cfg.model_path).subset(self.cfg.axes)
        self.rate = RateCounter()
        self.rejected = 0
        self.last_error = ''
        self._pub = self.create_publisher(PointStamped, '/estimate/position',
                                          qos('/estimate/position'))
        self.shape = self.model.shape
        self.guard = self.model.guard
        self.threshold = (self.cfg.guard_threshold or self.guard.threshold
                          if self.guard is not None else math.nan)
        self.flagged = 0
        self.last_score = math.nan
        self.last_disagreement = math.nan
        self.last_flagged = False
        if self.shape is not None:
            self._n_layers = self.shape.n_layers
            # the first frame must not pay for scipy's import (a few hundred ms)
            rotvec_deg_to_quat(np.zeros((1, 3)))
            self._pose_pub = self.create_publisher(PoseWithCovarianceStamped, '/estimate/pose',
                                                   qos('/estimate/pose'))
            self._shape_pub = self.create_publisher(PoseArray, '/estimate/shape',
                                                    qos('/estimate/shape'))
        if self.guard is not None:
            self._quality_pub = self.create_publisher(DiagnosticArray, '/estimate/quality',
                                                      qos('/estimate/quality'))
        self.create_subscription(Image, '/features', self._on_features, qos('/features'))
        # lockstep: the plant may run this far ahead of the last message handled
        self.lockstep = LockstepReporter(self, state_lead_s=LOCKSTEP_LEAD_S)
        self.lockstep.join()
        self._diag = Diagnostics(self, self._status)
        extra = ''.join([', shape and pose' if self.shape is not None else '',
                         f', guard at {self.threshold:.3g}' if self.guard is not None else ''])
        self.get_logger().info(f'estimator_node ready: {self.cfg.model_path} '
                               f'(S={self.model.S}, axes {self.model.axis_names}{extra})')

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
        est = self.model.estimate(self.model.standardize(vec))
        out = PointStamped()
        out.header = msg.header
        out.point.x, out.point.y, out.point.z = (float(v) / 1000.0 for v in est.xyz_mm[0])
        self._pub.publish(out)
        if est.shape is not None:
            self._publish_shape(msg.header, est.shape[0], est.shape_sd[0])
        if est.score is not None:       # no head: the disagreement is NaN, no check
            self._publish_quality(msg.header, float(est.score[0]), float(est.disagreement[0]))
        self.rate.tick()

    def _publish_shape(self, header: Any, y: np.ndarray, sd: np.ndarray) -> None:
        n = self._n_layers
        rv = np.stack([y[layer_slice(i)][3:] for i in range(n)])
        quats = rotvec_deg_to_quat(rv)
        arr = pose_array(header, ((y[layer_slice(i)][:3] / 1000.0, quats[i]) for i in range(n)))
        self._shape_pub.publish(arr)
        pose = PoseWithCovarianceStamped()
        pose.header = header
        p = pose.pose.pose
        p.position.x, p.position.y, p.position.z = (float(v) / 1000.0 for v in y[:3])
        p.orientation = arr.poses[-1].orientation
        lid = layer_slice(n - 1)
        var = np.concatenate([(sd[:3] / 1000.0) ** 2, np.radians(sd[lid][3:]) ** 2])
        cov = np.zeros(36)
        cov[::7] = var
        pose.pose.covariance = cov.tolist()
        self._pose_pub.publish(pose)

    def _publish_quality(self, header: Any, score: float, disagreement: float) -> None:
        g = self.guard
        flagged = bool(g.flags(score, disagreement, self.threshold))    # NaN is flagged too
        self.last_score = score
        self.last_disagreement = disagreement
        self.last_flagged = flagged
        self.flagged += flagged
        check = (None if g.disagree_scale is None or math.isnan(disagreement)
                 else (disagreement, g.disagree_threshold))
        out = quality_array(header, score, self.threshold, flagged, check)
        self._quality_pub.publish(out)

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        extra: dict[str, Any] = {}
        if self.guard is not None:
            extra = {'guard_threshold': f'{self.threshold:.4g}',
                     'quality_score': f'{self.last_score:.4g}', 'flagged': self.flagged}
            if self.guard.disagree_scale is not None:
                extra['disagreement'] = f'{self.last_disagreement:.4g}'
                extra['disagreement_threshold'] = f'{self.guard.disagree_threshold:.4g}'
        level, text, values = stream_status(self.rate, self.rejected, self.last_error,
                                            model=self.cfg.model_path, axes=self.cfg.axes,
                                            shape=self.shape is not None, **extra)
        if self.last_flagged and level == 0:
            level, text = 1, 'the last image is out of distribution (guard)'
        return level, text, values


def main(args: list[str] | None = None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
