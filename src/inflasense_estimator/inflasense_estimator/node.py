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

With ``lid_pattern_file`` (the lid's painted dots, :class:`.lidfit.LidPattern`) the node also
takes /camera/image_raw and /camera/camera_info, joins each feature vector with its image by
stamp, and fits the lid's dots in the image from the shape head's estimate
(:class:`.lidfit.LidFitter`, tracking from the last accepted fit), once every
``lid_fit_period_s`` of image time; the images between get the last accepted fit's correction
while it holds (``lid_fit_hold_s``, :class:`.lidfit.FitSchedule`). An accepted fit (with the
standard deviations ``lid_fit_sd_mm`` and ``lid_fit_sd_deg``) updates every layer of the
head's estimate (:meth:`.shape.ShapeHead.condition_on_lid`): /estimate/shape, the lid's
orientation on /estimate/pose and its rotation variances are the updated ones;
/estimate/position, the point of interest and the guard are unchanged.
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import (
    PointStamped,
    PoseArray,
    PoseWithCovarianceStamped,
)
from rclpy.clock import Clock, ClockType
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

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

from .lidfit import FisheyeCamera, FitSchedule, LidFit, LidPattern, require_shape_head
from .model import PositionModel
from .shape import layer_slice, rotvec_deg_to_quat

#: sim time: how far the plant may run ahead of the last message handled (s, 5 frames at 50 Hz)
LOCKSTEP_LEAD_S = 0.1
#: with the lid fit: images kept for their feature vectors (the chain's depth), and how long
#: (wall s) a feature vector waits for its image before it is handled without the fit
IMAGE_BUFFER = 100
IMAGE_WAIT_S = 0.5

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

    lid_pattern_file: str = field(default='', metadata={
        'description': "the lid's painted dots (lid_pattern.yaml: `inflasense generate` writes "
                       'it beside each bag; on the rig, the stencil measured): the lid is fitted '
                       "to them (see lid_fit_period_s); empty: the shape head's lid alone"})
    lid_fit_sd_mm: tuple[float, ...] = field(default=(1.5, 0.5, 0.25), metadata={
        'description': "an accepted lid fit's standard deviation of the lid's centre x, y, z "
                       '(mm)'})
    lid_fit_sd_deg: tuple[float, ...] = field(default=(0.25, 0.5), metadata={
        'description': "an accepted lid fit's standard deviation of the lid's tilt, rotation x "
                       'and y (deg)'})
    lid_fit_period_s: float = field(default=0.1, metadata={
        'description': 'the least time (image stamps) from one lid fit to the next; the images '
                       "between get the last accepted fit's correction (0: fit every image)"})
    lid_fit_hold_s: float = field(default=0.3, metadata={
        'description': "how long (image stamps) an accepted fit's correction is carried to the "
                       'images not fitted'})
    lid_fit_track: bool = field(default=True, metadata={
        'description': "start each lid fit from the last accepted one (false: from the shape "
                       "head's estimate every time)"})

    def validate(self) -> None:
        check(bool(self.model_path), 'model_path', 'the path of a model file', self.model_path)
        for name in ('lid_fit_period_s', 'lid_fit_hold_s'):
            v = getattr(self, name)
            check(math.isfinite(v) and 0.0 <= v <= 10.0, name, 'in [0, 10] s', v)
        for name, n in (('lid_fit_sd_mm', 3), ('lid_fit_sd_deg', 2)):
            v = getattr(self, name)
            check(len(v) == n and all(math.isfinite(x) and x > 0.0 for x in v), name,
                  f'{n} values > 0', list(v))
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
        self._lid = None
        if self.cfg.lid_pattern_file:
            require_shape_head(self.model, self.cfg.model_path, 'lid_pattern_file')
            self._lid = LidPattern.load(self.cfg.lid_pattern_file)
            self._lid_sd = np.r_[self.cfg.lid_fit_sd_mm, self.cfg.lid_fit_sd_deg]
            self._fitter = None
            self._camera_key: tuple = ()
            self._camera_state = 'no /camera/camera_info yet'
            self._last_fit: LidFit | None = None
            self._schedule = FitSchedule(self.cfg.lid_fit_period_s, self.cfg.lid_fit_hold_s)
            self.lid_carried = 0
            self.lid_fits = self.lid_accepted = self.lid_tracked = 0
            self.lid_fit_ms = math.nan
            self._images: OrderedDict[int, Image] = OrderedDict()
            self._waiting: OrderedDict[int, tuple[float, Image]] = OrderedDict()
            # the image subscription first: when both are ready, the image is taken first
            self.create_subscription(
                Image, '/camera/image_raw', self._on_image,
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_BUFFER,
                           reliability=ReliabilityPolicy.RELIABLE))
            self.create_subscription(CameraInfo, '/camera/camera_info', self._on_camera_info,
                                     qos('/camera/camera_info'))
            self.create_timer(IMAGE_WAIT_S / 5, self._flush_waiting,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_subscription(Image, '/features', self._on_features, qos('/features'))
        # lockstep: the plant may run this far ahead of the last message handled
        self.lockstep = LockstepReporter(self, state_lead_s=LOCKSTEP_LEAD_S)
        self.lockstep.join()
        self._diag = Diagnostics(self, self._status)
        extra = ''.join([', shape and pose' if self.shape is not None else '',
                         f', guard at {self.threshold:.3g}' if self.guard is not None else '',
                         f', lid fit to {len(self._lid.dots_xy_m)} dots'
                         if self._lid is not None else ''])
        self.get_logger().info(f'estimator_node ready: {self.cfg.model_path} '
                               f'(S={self.model.S}, axes {self.model.axis_names}{extra})')

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.last_error = why
        self.get_logger().error(f'/features: skipped a message: {why}',
                                throttle_duration_sec=5.0)

    def _on_features(self, msg: Image) -> None:
        stamp = to_ns(msg.header.stamp)
        if self._lid is not None:
            image = self._images.pop(stamp, None)
            newest = next(reversed(self._images), None)
            if image is None and self._image_may_come(stamp, newest):
                if stamp in self._waiting:          # the same stamp twice: the first goes on
                    self._handle_done(self._waiting.pop(stamp)[1], stamp, None)
                self._waiting[stamp] = (time.monotonic(), msg)
                return
            self._handle_done(msg, stamp, image)
            return
        self._handle_done(msg, stamp, None)

    def _image_may_come(self, stamp: int, newest: int | None) -> bool:
        """Whether to wait for the image of ``stamp``: not once a later image came, nor while
        no image could be fitted (no calibration yet) or nothing publishes images."""
        if newest is not None and newest > stamp:
            return False
        return (self._fitter is not None
                and self.count_publishers('/camera/image_raw') > 0)

    def _handle_done(self, msg: Image, stamp: int, image: Image | None) -> None:
        try:
            self._handle(msg, image)
        finally:
            self.lockstep.done(stamp)

    def _on_image(self, msg: Image) -> None:
        stamp = to_ns(msg.header.stamp)
        # feature vectors waiting for this image, and those whose image did not come
        while self._waiting and next(iter(self._waiting)) <= stamp:
            t, (_w, fmsg) = self._waiting.popitem(last=False)
            self._handle_done(fmsg, t, msg if t == stamp else None)
            if t == stamp:
                return
        self._images[stamp] = msg
        while len(self._images) > IMAGE_BUFFER:
            self._images.popitem(last=False)

    def _flush_waiting(self) -> None:
        """Feature vectors whose image has not come within IMAGE_WAIT_S: without the fit."""
        now = time.monotonic()
        while self._waiting and now - next(iter(self._waiting.values()))[0] > IMAGE_WAIT_S:
            t, (_w, fmsg) = self._waiting.popitem(last=False)
            self._handle_done(fmsg, t, None)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        key = (msg.distortion_model, tuple(msg.k), tuple(msg.d))
        if key == self._camera_key:
            return
        self._camera_key = key
        try:
            cam = FisheyeCamera.from_camera_info(msg)
        except ValueError as exc:
            self._fitter = None
            self.last_error = f'/camera/camera_info: {exc}; no lid fit'
            self._camera_state = f'refused: {exc}'
            self.get_logger().error(self.last_error)
            return
        self._camera_state = 'calibrated'
        self._fitter = self._lid.fitter(cam)
        self._last_fit = None

    def _with_lid_fit(self, stamp: int, image: Image | None, y: np.ndarray, sd: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The head's outputs updated by the lid fit of this image when one is due, else by
        the last accepted fit's correction while it holds."""
        lid = layer_slice(self._n_layers - 1).start + np.arange(5)
        correction = None
        if image is not None and self._fitter is not None and self._schedule.due(stamp):
            fit = self._fit_lid(image, y)
            if fit is not None:
                correction = np.r_[fit.centre_mm, fit.rotvec_deg[:2]] - y[lid]
            self._schedule.done(stamp, correction)
        else:
            correction = self._schedule.carried(stamp)
            self.lid_carried += correction is not None
        if correction is None:
            return y, sd
        return self.shape.condition_on_lid(y, sd, y[lid] + correction, self._lid_sd)

    def _fit_lid(self, image: Image, y: np.ndarray) -> LidFit | None:
        """The lid fitted in ``image`` from the head's output row ``y``; None when no fit ran or
        it was not accepted."""
        try:
            img = image_to_array(image)
        except InflasenseError as exc:
            self._reject_image(str(exc))
            return None
        n = self._n_layers
        layers = [y[layer_slice(i)] for i in range(n)]
        t0 = time.perf_counter()
        fit = self._fitter.fit(img, layers[-1], layers[:-1],
                               self._last_fit if self.cfg.lid_fit_track else None)
        self.lid_fit_ms = (time.perf_counter() - t0) * 1e3
        self.lid_fits += 1
        self.lid_accepted += fit.accepted
        self.lid_tracked += fit.tracked
        self._last_fit = fit if fit.accepted else None
        return fit if fit.accepted else None

    def _reject_image(self, why: str) -> None:
        self.last_error = f'/camera/image_raw: {why}; no lid fit for it'
        self.get_logger().error(self.last_error, throttle_duration_sec=5.0)

    def _handle(self, msg: Image, image: Image | None = None) -> None:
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
            y, sd = est.shape[0], est.shape_sd[0]
            if self._lid is not None:
                y, sd = self._with_lid_fit(to_ns(msg.header.stamp), image, y, sd)
            self._publish_shape(msg.header, y, sd)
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
        if self._lid is not None:
            extra.update(lid_fits=self.lid_fits, lid_fits_accepted=self.lid_accepted,
                         lid_fits_tracked=self.lid_tracked, lid_fits_carried=self.lid_carried,
                         lid_fit_ms=f'{self.lid_fit_ms:.1f}',
                         lid_camera=self._camera_state)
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
