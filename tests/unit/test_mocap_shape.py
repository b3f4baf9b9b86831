"""Ground truth of every fabric layer: the Vicon model's layers, the sim backend's samples,
mocap_node's transform and message, the contract row of /mocap/shape."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from inflasense_mocap_bridge.backends import MocapSample
from inflasense_mocap_bridge.node import MocapConfig, base_transform, pose_msg, shape_msg
from inflasense_sim.mocap_model import MocapModel, MocapParams, true_shape
from inflasense_sim.plant import _quat_from_tilts, state_at
from inflasense_sim.state import N_BELLOWS

TWIST_RAD = math.radians(4.0)


def _twisted_state():
    """A lid pushed sideways and twisted by the grip 4 deg about its own axis (the twist as
    scenarios.with_nuisance applies it: the lid's quaternion turned about its z)."""
    s = state_at(0.06, (0.006, -0.003))
    x, y, z, w = s.quat
    c, k = math.cos(TWIST_RAD / 2), math.sin(TWIST_RAD / 2)      # q * (0, 0, k, c)
    quat = (x * c + y * k, y * c - x * k, w * k + z * c, w * c - z * k)
    return replace(s, quat=quat)


def _angle(q1, q2) -> float:
    """Rotation angle (rad) between two unit quaternions (x, y, z, w)."""
    d = abs(float(np.dot(q1, q2)))
    return 2.0 * math.acos(min(1.0, d))


def _yaw_about_lid_axis(q_lid, q_tilts) -> float:
    """The rotation about z that takes the tilts-only orientation to ``q_lid`` (rad)."""
    from scipy.spatial.transform import Rotation
    r = Rotation.from_quat(q_tilts).inv() * Rotation.from_quat(q_lid)
    rv = r.as_rotvec()
    return float(rv[2])


def test_true_shape_is_the_layers_base_up_with_the_lid_last_and_its_twist():
    s = _twisted_state()
    shape = true_shape(s)
    assert len(shape) == N_BELLOWS == 4
    for (pos, quat), lay in zip(shape, s.layers, strict=True):
        assert pos == (lay.x, lay.y, lay.z)
        assert np.linalg.norm(quat) == pytest.approx(1.0)
    zs = [p[2] for p, _ in shape]
    assert zs == sorted(zs) and zs[-1] == s.layers[-1].z      # base up, the lid last
    # rings: the orientation of their tilts (the side push leans them: not identity)
    for (_, quat), lay in zip(shape[:-1], s.layers[:-1], strict=True):
        assert quat == pytest.approx(_quat_from_tilts(lay.tilt_x, lay.tilt_y), abs=1e-12)
    assert any(_angle(q, (0, 0, 0, 1)) > 1e-3 for _, q in shape[:-1])
    # the lid: SimState.quat, which carries the grip's twist about the lid's axis
    lid_q = shape[-1][1]
    assert lid_q == pytest.approx(s.quat, abs=1e-12)
    lid = s.layers[-1]
    assert _yaw_about_lid_axis(lid_q, _quat_from_tilts(lid.tilt_x, lid.tilt_y)) == \
        pytest.approx(TWIST_RAD, abs=1e-9)


def test_every_layer_measured_within_the_vicon_noise():
    s = _twisted_state()
    truth = true_shape(s)
    biases = []
    for seed in range(30):
        mm = MocapModel(seed=seed)
        rng = np.random.default_rng(100 + seed)
        frames = [mm.measure_shape(s, rng) for _ in range(40)]
        pos = np.array([[p for p, _ in f] for f in frames])            # (40, 4, 3)
        quat = np.array([[q for _, q in f] for f in frames])
        assert pos.shape == (40, N_BELLOWS, 3)
        jitter = (pos - pos.mean(axis=0)).std()                         # pooled over layers, axes
        assert 0.015e-3 < jitter < 0.025e-3                             # variability < 0.025 mm
        err = pos.mean(axis=0) - np.array([p for p, _ in truth])
        assert np.abs(err).max() < 0.8e-3                               # a static bias, sub-mm
        biases.append(err)
        for i, (_, q_true) in enumerate(truth):                         # orientation jitter only
            assert max(_angle(q, q_true) for q in quat[:, i]) < 0.003
        # the lid's measured orientation keeps the twist (4 deg >> the jitter)
        lid = s.layers[-1]
        yaw = _yaw_about_lid_axis(quat[:, -1].mean(axis=0) / np.linalg.norm(
            quat[:, -1].mean(axis=0)), _quat_from_tilts(lid.tilt_x, lid.tilt_y))
        assert yaw == pytest.approx(TWIST_RAD, abs=0.002)
    biases = np.array(biases)                                           # (30, 4, 3)
    assert 0.08e-3 < np.mean(np.abs(biases)) < 0.25e-3                  # static MAE ~0.15 mm
    # one bias per layer, not one shared by all: the layers' errors differ
    assert np.abs(biases[:, 0] - biases[:, -1]).mean() > 0.05e-3


def test_layer_biases_are_fixed_for_the_seed_and_leave_the_marker_frame_alone():
    s = state_at(0.05)
    a, b, c = MocapModel(seed=7), MocapModel(seed=7), MocapModel(seed=8)
    assert np.array_equal(a.layer_bias_m, b.layer_bias_m)
    assert not np.array_equal(a.layer_bias_m, c.layer_bias_m)
    assert a.layer_bias_m.shape == (N_BELLOWS, 3)
    assert a.measure_shape(s, np.random.default_rng(1)) == b.measure_shape(
        s, np.random.default_rng(1))
    # the marker frame's bias is what it was for the seed, before the layers were measured
    old = np.random.default_rng(np.random.SeedSequence([7, 0x7C0])).normal(
        0.0, a.p.static_mae_m * math.sqrt(math.pi / 2), 3)
    assert np.array_equal(a.bias_m, old)


def test_layers_in_the_mocap_world_map_back_through_mocap_nodes_transform():
    half = math.radians(35) / 2
    q = (0.0, 0.0, math.sin(half), math.cos(half))
    p = MocapParams(world_origin_m=(0.4, -0.1, 0.9), world_quat_xyzw=q, jitter_m=0.0,
                    static_mae_m=0.0, jitter_rad=0.0)
    s = _twisted_state()
    model = MocapModel(p)
    pos, quat = model.measure(s, np.random.default_rng(0))
    shape = model.measure_shape(s, np.random.default_rng(0))
    assert shape[0][0][2] == pytest.approx(0.9 + s.layers[0].z)        # in the world: moved
    tf = base_transform(MocapConfig(base_origin_m=(0.4, -0.1, 0.9), base_quat_xyzw=q))
    back = tf(MocapSample(pos, quat, 11, False, 2, shape))
    assert back.stamp_ns == 11 and back.frame_number == 2
    for (bp, bq), (tp, tq) in zip(back.shape, true_shape(s), strict=True):
        assert bp == pytest.approx(tp, abs=1e-9)
        assert _angle(bq, tq) < 1e-7
    # an occluded layer stays NaN through the transform, the others are transformed
    nan = ((math.nan,) * 3, (math.nan,) * 4)
    holed = tf(MocapSample(pos, quat, 11, False, 2, (shape[0], nan, *shape[2:])))
    assert all(math.isnan(v) for v in (*holed.shape[1][0], *holed.shape[1][1]))
    assert holed.shape[0][0] == pytest.approx(true_shape(s)[0][0], abs=1e-9)
    # no shape: none after the transform either (and the identity leaves the sample as it is)
    assert tf(MocapSample(pos, quat, 11)).shape is None
    plain = MocapSample((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 5, False, 0, shape)
    assert base_transform(MocapConfig())(plain) is plain


def test_shape_message_has_the_pose_messages_header_and_every_layer():
    s = _twisted_state()
    shape = true_shape(s)
    sample = MocapSample(s.poi, s.quat, 1_700_000_000_123_000_000, False, 0, shape)
    pose, arr = pose_msg(sample), shape_msg(sample)
    assert arr.header == pose.header and arr.header.frame_id == 'inflasense_base'
    assert len(arr.poses) == 4
    for m, (p, q) in zip(arr.poses, shape, strict=True):
        assert (m.position.x, m.position.y, m.position.z) == p
        assert (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w) == q
    assert shape_msg(sample._replace(shape=None)) is None
    assert shape_msg(sample, 'other').header.frame_id == 'other'


def test_sim_backend_samples_carry_the_shape_of_the_state_they_measure():
    from inflasense_sim.backends.mocap import SimMocap
    from inflasense_sim.feed import StateFeed
    feed = StateFeed()
    b = SimMocap(seed=2, feed=feed)
    b.open()
    base = _twisted_state()
    states = [replace(base, t_ns=1_000_000_000 + k * 5_000_000) for k in range(3)]
    feed.put_many(states)
    got = [b.read(1.0) for _ in states]
    b.close()
    for sample, st in zip(got, states, strict=True):
        assert sample is not None and sample.stamp_ns == st.t_ns
        assert len(sample.shape) == N_BELLOWS
        for (p, q), (tp, tq) in zip(sample.shape, true_shape(st), strict=True):
            assert np.abs(np.subtract(p, tp)).max() < 0.8e-3
            assert _angle(q, tq) < 0.003
    # the marker frame's samples are the ones the backend gave before it measured the layers
    model, rng = MocapModel(seed=2), np.random.default_rng(np.random.SeedSequence([2, 0xF1C0]))
    assert (got[0].position, got[0].orientation) == model.measure(states[0], rng)


def test_contract_row_of_mocap_shape_is_like_mocap_poses():
    from inflasense_common.contract import RECORD_TOPICS, TOPICS
    shape, pose = TOPICS['/mocap/shape'], TOPICS['/mocap/pose']
    assert shape.type == 'geometry_msgs/msg/PoseArray'
    assert (shape.reliable, shape.depth, shape.rate_hz) == (pose.reliable, pose.depth,
                                                             pose.rate_hz)
    assert '/mocap/shape' in RECORD_TOPICS
