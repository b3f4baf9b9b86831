"""mocap_node: ground truth of the point of interest on /mocap/pose, in ``inflasense_base``.

The backend (``sim``, ``vicon``) gives frames in the mocap world; the node applies the static
transform world -> inflasense_base (parameters ``base_origin_m``, ``base_quat_xyzw``: the pose of
the base in the world, see :mod:`inflasense_mocap_bridge.transform`) and publishes
geometry_msgs/PoseStamped stamped with the frame's capture time. When the frame carries the poses
of the fabric layers (the sim backend always; the vicon backend with ``shape_subjects``), it
publishes them too, transformed alike, as geometry_msgs/PoseArray on /mocap/shape (base up, lid
last, the header of the /mocap/pose message; an occluded layer's pose NaN). The backend is read
in a thread of the node's own. Occluded frames (of the main subject) are not published (counted
in /diagnostics). With ``backend: sim`` the node subscribes /sim/state and feeds it to the sim
backend.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from inflasense_common.backend import create_backend
from inflasense_common.contract import FRAME_BASE, qos
from inflasense_common.diagnostics import ERROR, OK, WARN, Diagnostics
from inflasense_common.driver import DriverReadLoop
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.messages import pose_array, pose_stamped
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import fill_stamp

from .backends import BACKENDS, MocapSample


@dataclass(frozen=True)
class MocapConfig:
    """Parameters of mocap_node."""

    backend: str = field(default='sim', metadata={'description': 'sim | vicon'})
    frame_id: str = field(default=FRAME_BASE, metadata={'description': 'frame of the pose'})
    base_origin_m: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata={
        'description': 'origin of inflasense_base in the mocap world (m, x y z)'})
    base_quat_xyzw: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 1.0), metadata={
        'description': 'orientation of inflasense_base in the mocap world (x y z w)'})
    seed: int = field(default=0, metadata={'description': 'sim backend: noise seed'})
    vicon_host: str = field(default='localhost:801', metadata={
        'description': 'vicon: DataStream server host:port'})
    subject: str = field(default='inflasense', metadata={'description': 'vicon: subject name'})
    segment: str = field(default='', metadata={
        'description': "vicon: segment name ('' = the subject's root segment)"})
    shape_subjects: tuple[str, ...] = field(default=(), metadata={
        'description': 'vicon: one subject per fabric layer, base up, lid last, for /mocap/shape '
                       '(empty: no /mocap/shape)'})
    latency_compensation: bool = field(default=True, metadata={
        'description': 'vicon: stamp = receive time - GetLatencyTotal'})
    vicon_client: str = field(default='motioncapture', metadata={
        'description': 'vicon: DataStream client library (motioncapture | pyvicon_datastream)'})
    vicon_latency_s: float = field(default=0.0, metadata={
        'description': 'vicon: latency (s) subtracted when the client reports none'})
    vicon_restart_s: float = field(default=3.0, metadata={
        'description': 'vicon: restart the client worker after this long without frames (s)'})

    def validate(self) -> None:
        BACKENDS.check(self.backend)
        check(len(self.base_origin_m) == 3 and all(map(math.isfinite, self.base_origin_m)),
              'base_origin_m', '3 finite numbers', self.base_origin_m)
        check(len(self.base_quat_xyzw) == 4 and all(map(math.isfinite, self.base_quat_xyzw))
              and math.hypot(*self.base_quat_xyzw) > 1e-9, 'base_quat_xyzw',
              '4 finite numbers, not all 0', self.base_quat_xyzw)
        check(math.isfinite(self.vicon_latency_s) and 0.0 <= self.vicon_latency_s < 1.0,
              'vicon_latency_s', 'in [0, 1) s', self.vicon_latency_s)
        check(math.isfinite(self.vicon_restart_s) and self.vicon_restart_s > 0.0,
              'vicon_restart_s', '> 0 s', self.vicon_restart_s)
        names = list(self.shape_subjects)
        check(all(isinstance(n, str) and n.strip() for n in names)
              and len(set(names)) == len(names), 'shape_subjects',
              'distinct, non-empty Vicon subject names', self.shape_subjects)


def base_transform(cfg: MocapConfig) -> Callable[[MocapSample], MocapSample]:
    """world -> inflasense_base for the config's static transform (a no-op when identity)."""
    origin, quat = tuple(cfg.base_origin_m), tuple(cfg.base_quat_xyzw)
    if origin == (0.0, 0.0, 0.0) and quat == (0.0, 0.0, 0.0, 1.0):
        return lambda sample: sample      # the sim's default: no rotation to apply per frame
    # imported here, when a transform is configured: scipy.spatial is slow to import, and every
    # generate worker would pay for it
    from .transform import WorldToBase
    return WorldToBase(origin, quat).apply


def pose_msg(sample: MocapSample, frame_id: str = FRAME_BASE) -> Any:
    """geometry_msgs/PoseStamped of a sample (already in ``frame_id``)."""
    return pose_stamped(sample.stamp_ns, frame_id, sample.position, sample.orientation)


def shape_msg(sample: MocapSample, frame_id: str = FRAME_BASE) -> Any | None:
    """geometry_msgs/PoseArray of a sample's layers (already in ``frame_id``), header as
    :func:`pose_msg`'s; None when the sample carries no shape."""
    if sample.shape is None:
        return None
    msg = pose_array(None, sample.shape)
    fill_stamp(msg.header.stamp, sample.stamp_ns)
    msg.header.frame_id = frame_id
    return msg


class _PosePublishers:
    """/mocap/pose and, when a frame has one, /mocap/shape, as one publisher of the read loop
    (the pose first: a consumer of both has the pose when the shape of its frame arrives)."""

    def __init__(self, pose: Any, shape: Any) -> None:
        self.pose, self.shape = pose, shape

    def publish(self, msgs: tuple[Any, Any | None]) -> None:
        pose, shape = msgs
        self.pose.publish(pose)
        if shape is not None:
            self.shape.publish(shape)


class MocapNode(GraphNode):
    """Reads the backend in its own thread and publishes /mocap/pose and /mocap/shape."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('mocap_node', **kwargs)
        self.cfg = declare_config(self, MocapConfig)
        self.transform = base_transform(self.cfg)
        self._occluded = 0
        self.backend = create_backend(self, BACKENDS, self.cfg, on_bad_state=self._bad_state)
        # lockstep: the plant may run this far ahead of the last state measured
        self.lockstep = LockstepReporter(self, state_lead_s=0.1,
                                         sim_state=self.cfg.backend == 'sim')
        from geometry_msgs.msg import PoseArray, PoseStamped
        pub = _PosePublishers(
            self.create_publisher(PoseStamped, '/mocap/pose', qos('/mocap/pose')),
            self.create_publisher(PoseArray, '/mocap/shape', qos('/mocap/shape')))
        self._reader = DriverReadLoop(self, self.backend, pub, self._to_msg, name='mocap_read',
                                      lockstep=self.lockstep)
        self.backend.open()
        self._diag = Diagnostics(self, self._diagnostics, hardware_id=self.cfg.backend)
        self.lockstep.join()
        self._reader.start()

    def _bad_state(self, reason: str) -> None:
        self._reader.report(reason)

    def _to_msg(self, sample: MocapSample) -> tuple[Any, Any | None] | None:
        if sample.occluded:
            self._occluded += 1
            return None
        sample = self.transform(sample)
        return pose_msg(sample, self.cfg.frame_id), shape_msg(sample, self.cfg.frame_id)

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        rate, values = self._reader.values(occluded=self._occluded)
        if rate <= 0.0:
            return ERROR if self._reader.last_error else WARN, 'no frames', values
        return OK, 'ok', values

    def close(self) -> None:
        self._reader.stop()


def main(args: list[str] | None = None) -> int:
    return run_node(MocapNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
