"""An estimate source for testing elongation_ctrl_node's input handling on sim time.

It takes estimator_node's place in a lockstep graph without a camera: for every /mocap/pose
sample on the 20 ms frame grid it publishes, with that stamp, /estimate/position (the mocap z,
plus ``bias_m`` while bad), /estimate/pose (covariance[14] the z variance) and
/estimate/quality (the status estimator_node publishes), the position first, so the controller
must wait for the other two. From ``bad_from_s`` until ``bad_until_s`` (s of sim time) the
frames are bad as ``bad`` says: ``flag`` (quality WARN), ``std`` (z std ``bad_std_m``) or
``both``. It takes part in the lockstep as estimator_node does (a message-driven participant).

Run: ``python tests/helpers/estimate_source.py --ros-args -p use_sim_time:=true -p ...``
"""
from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped

from inflasense_common.contract import qos
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import SIM_EPOCH_NS, LockstepReporter
from inflasense_common.messages import quality_array
from inflasense_common.node_main import run_node
from inflasense_common.stamps import to_ns

FRAME_NS = 20_000_000


class EstimateSource(GraphNode):
    """/mocap/pose -> the three /estimate/* topics, bad in a window of sim time."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimate_source', **kwargs)
        p = {name: self.declare_parameter(name, default).value for name, default in (
            ('bad_from_s', math.inf), ('bad_until_s', math.inf), ('bias_m', -0.015),
            ('bad', 'flag'), ('std_m', 0.001), ('bad_std_m', 0.006))}
        if p['bad'] not in ('flag', 'std', 'both'):
            raise SystemExit(f"parameter 'bad' must be flag, std or both, got {p['bad']!r}")
        self.p = p
        self._pos = self.create_publisher(PointStamped, '/estimate/position',
                                          qos('/estimate/position'))
        self._pose = self.create_publisher(PoseWithCovarianceStamped, '/estimate/pose',
                                           qos('/estimate/pose'))
        self._quality = self.create_publisher(DiagnosticArray, '/estimate/quality',
                                              qos('/estimate/quality'))
        self.create_subscription(PoseStamped, '/mocap/pose', self._on_mocap, qos('/mocap/pose'))
        self.lockstep = LockstepReporter(self, state_lead_s=0.1)
        self.lockstep.join()
        self.published = 0

    def _on_mocap(self, msg: PoseStamped) -> None:
        stamp = to_ns(msg.header.stamp)
        try:
            if (stamp - SIM_EPOCH_NS) % FRAME_NS == 0:
                self._publish(msg)
        finally:
            self.lockstep.done(stamp)

    def _publish(self, msg: PoseStamped) -> None:
        t = (to_ns(msg.header.stamp) - SIM_EPOCH_NS) * 1e-9
        bad = self.p['bad_from_s'] <= t < self.p['bad_until_s']
        flagged = bad and self.p['bad'] in ('flag', 'both')
        std = self.p['bad_std_m'] if bad and self.p['bad'] in ('std', 'both') else self.p['std_m']
        z = msg.pose.position.z + (self.p['bias_m'] if bad else 0.0)
        pos = PointStamped(header=msg.header)
        pos.point.x, pos.point.y, pos.point.z = (msg.pose.position.x, msg.pose.position.y, z)
        pose = PoseWithCovarianceStamped(header=msg.header)
        pose.pose.pose.position = pos.point
        pose.pose.pose.orientation = msg.pose.orientation
        cov = [0.0] * 36
        for i in range(6):
            cov[i * 7] = std ** 2 if i < 3 else 1e-4
        pose.pose.covariance = cov
        score = 7.5 if flagged else 0.8
        quality = quality_array(msg.header, score, 3.0, flagged)
        self._pos.publish(pos)
        self._pose.publish(pose)
        self._quality.publish(quality)
        self.published += 1


def main() -> int:
    return run_node(EstimateSource, sys.argv)


if __name__ == '__main__':
    raise SystemExit(main())
