"""estimator_node with the shape head and the guard, as a real process: /estimate/pose,
/estimate/shape and /estimate/quality for every image, equal to the offline prediction (the
point of interest and the lid's centre blended with the SVRs' point); an image unlike the
training data is flagged, and so is one whose SVRs' and head's points part by more than the
model's disagreement threshold."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_until
from helpers.pipeline_bags import position_m, render

from inflasense_estimator.model import PositionModel, fit_model
from inflasense_estimator.shape import Z90, layer_slice, quat_to_rotvec_deg
from inflasense_estimator.train import fit_shape
from inflasense_features import extract_features

H, W = 120, 160


def _shape_targets(pos_m: np.ndarray) -> np.ndarray:
    """poi (mm) and four layers that follow it: centres at a quarter, half, ... of it, tilted
    with the lateral offset."""
    mm = pos_m * 1000.0
    cols = [mm]
    for i in range(4):
        f = (i + 1) / 4
        cols.append(np.c_[mm[:, 0] * f, mm[:, 1] * f, mm[:, 2] * f,
                          -mm[:, 1] * 0.5 * f, mm[:, 0] * 0.5 * f, np.zeros(len(mm))])
    return np.hstack(cols)


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    pos = position_m(np.arange(400) / 10.0, seed=7)
    X = np.array([extract_features(render(p, H, W), 3) for p in pos])
    base = fit_model(X, pos * 1000.0, 3)
    model, _ = fit_shape(base, X, _shape_targets(pos), progress=False, landmarks=200)
    # weights of the SVRs in the point of interest (calibration runs would set them)
    model.shape.poi_blend = np.array([0.5, 0.25, 1.0])
    # the disagreement check (calibration runs would set it): its threshold at the training
    # images' median, so that it flags some ordinary images and passes others
    Z = model.standardize(X)
    svr, head = model.to_xyz(model.predict_standardized_mm(Z)), model.shape.predict(Z)[0]
    model.guard.disagree_scale = np.std(svr - head[:, :3], axis=0)
    model.guard.disagree_threshold = float(np.median(model.guard.disagreement(svr, head)))
    return model.save(tmp_path_factory.mktemp('model') / 'm.npz')


def _image(arr, stamp_ns):
    from sensor_msgs.msg import Image

    from inflasense_common.images import array_to_image
    from inflasense_common.stamps import fill_stamp
    msg = array_to_image(arr, 'mono8', Image())
    fill_stamp(msg.header.stamp, stamp_ns)
    msg.header.frame_id = 'inflasense_camera'
    return msg


def _ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_pose_shape_and_quality_of_every_image(procs, probe, model_file):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
    from sensor_msgs.msg import Image
    procs.node('inflasense_features.node', '-p', 'S:=3', '-p', f'width:={W}',
               '-p', f'height:={H}')
    procs.node('inflasense_estimator.node', '-p', f'model_path:={model_file}')
    for topic, cls in (('/estimate/position', PointStamped),
                       ('/estimate/pose', PoseWithCovarianceStamped),
                       ('/estimate/shape', PoseArray), ('/estimate/quality', DiagnosticArray),
                       ('/diagnostics', DiagnosticArray)):
        probe.subscribe(topic, cls)
    pub = probe.node.create_publisher(Image, '/camera/image_raw', 10)
    pos = position_m(np.arange(12) / 10.0 + 0.05, seed=8)
    imgs = [render(p, H, W) for p in pos]
    # an image unlike any of training: the pattern inverted (a failed light would darken it)
    imgs.append(255 - imgs[0])
    stamps = [2_000_000_000 + k * 10_000_000 for k in range(len(imgs))]
    model = PositionModel.load(model_file)

    def offline(img):
        """(guard score, head's outputs and sd, SVRs' point, disagreement) as the node
        computes them."""
        vec = extract_features(img, 3).astype(np.float32).astype(np.float64)
        Z = model.standardize(vec)
        score = model.guard.score(Z)
        y, sd = model.shape.predict(Z, score)
        svr = model.to_xyz(model.predict_standardized_mm(Z))
        return score, y, sd, svr, float(model.guard.disagreement(svr, y)[0])
    # the warm-up image (sent until the node answers, so counted an unknown number of times in
    # the diagnostics) is one the guard passes
    def passes(img) -> bool:
        score, _, _, _, dis = offline(img)
        return not model.guard.flags(score, dis)[0]
    warm = next(img for img in imgs if passes(img))

    def answered():
        if probe.count('/estimate/quality'):
            return True
        if pub.get_subscription_count():
            pub.publish(_image(warm, 1_000_000_000))
        return False
    wait_until(answered, 60, 'the quality of the warm-up image', poll=0.3)

    def got(topic):
        return {_ns(m): m for m in probe.messages(topic)}
    for k, img in enumerate(imgs):
        pub.publish(_image(img, stamps[k]))
        wait_until(lambda t=stamps[k]: all(t in got(tp) for tp in (
            '/estimate/pose', '/estimate/shape', '/estimate/quality')), 20,
            f'pose, shape and quality of image {k}')
    kinds = []
    for k, t in enumerate(stamps):
        score, y, sd, svr, dis = offline(imgs[k])
        head_poi = y[0, :3].copy()
        y = model.shape.blend_poi(y, svr)
        y, sd = y[0], sd[0]
        assert not np.allclose(y[:3], head_poi, atol=1e-6)    # the blend moved it
        pose = got('/estimate/pose')[t]
        assert pose.header.frame_id == 'inflasense_camera'
        p = pose.pose.pose.position
        assert np.allclose([p.x, p.y, p.z], y[:3] / 1000.0, atol=1e-9)
        cov = np.asarray(pose.pose.covariance).reshape(6, 6)
        assert np.allclose(np.diag(cov)[:3], (sd[:3] / 1000.0) ** 2, rtol=1e-9)
        lid = layer_slice(3)
        assert np.allclose(np.diag(cov)[3:], np.radians(sd[lid][3:]) ** 2, rtol=1e-9)
        assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0
        o = pose.pose.pose.orientation
        assert np.allclose(quat_to_rotvec_deg(np.array([o.x, o.y, o.z, o.w]))[0], y[lid][3:],
                           atol=1e-6)
        shape = got('/estimate/shape')[t]
        assert len(shape.poses) == 4
        for i, ps in enumerate(shape.poses):
            c = y[layer_slice(i)][:3] / 1000.0
            assert np.allclose([ps.position.x, ps.position.y, ps.position.z], c, atol=1e-9)
        q = got('/estimate/quality')[t].status[0]
        vals = {kv.key: kv.value for kv in q.values}
        assert float(vals['score']) == pytest.approx(float(score[0]), rel=1e-5)
        assert float(vals['threshold']) == pytest.approx(model.guard.threshold, rel=1e-5)
        assert float(vals['disagreement']) == pytest.approx(dis, rel=1e-4, abs=1e-6)
        assert float(vals['disagreement_threshold']) == pytest.approx(
            model.guard.disagree_threshold, rel=1e-5)
        far = k == len(imgs) - 1
        assert (float(score[0]) > model.guard.threshold) == far, (k, vals)
        apart = dis > model.guard.disagree_threshold
        kinds.append((far, apart))
        flagged = far or apart
        assert vals['flagged'] == ('true' if flagged else 'false'), (k, vals)
        assert q.level == (DiagnosticStatus.WARN if flagged else DiagnosticStatus.OK)
        if far:
            # the interval widens with the distance from the training data
            assert np.all(sd[:3] > model.shape.q90[:3] / Z90 * 2)

    # among the ordinary images, the disagreement alone flagged some and passed others
    assert {apart for far, apart in kinds[:-1]} == {True, False}, kinds

    def diag_flagged():
        for msg in reversed(probe.messages('/diagnostics')):
            for st in msg.status:
                if 'estimator_node' in st.name:
                    return {kv.key: kv.value for kv in st.values}.get('flagged')
        return None
    n_flagged = str(sum(far or apart for far, apart in kinds))
    wait_until(lambda: diag_flagged() == n_flagged, 10,
               f'the diagnostics to count {n_flagged} flagged images')


def test_with_the_lid_fit_each_feature_vector_waits_for_its_image_or_goes_without(
        procs, probe, model_file, tmp_path):
    """With ``lid_pattern_file``, estimator_node joins each feature vector with its image by
    stamp and fits the lid in it (these synthetic images have no lid dots: every fit runs, none
    is accepted, so the head's own pose is published); a feature vector whose image never
    comes is still estimated, without a fit, once it has waited IMAGE_WAIT_S."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import CameraInfo, Image

    from inflasense_common.images import array_to_image
    from inflasense_common.stamps import fill_stamp
    from inflasense_estimator.node import IMAGE_WAIT_S
    from inflasense_features.features import features_to_blocks
    from inflasense_sim.camera_model import FisheyeRenderer
    from inflasense_sim.pattern import lid_pattern
    lid = tmp_path / 'lid.yaml'
    lid_pattern().save(lid)
    procs.node('inflasense_features.node', '-p', 'S:=3', '-p', f'width:={W}',
               '-p', f'height:={H}')
    procs.node('inflasense_estimator.node', '-p', f'model_path:={model_file}',
               '-p', f'lid_pattern_file:={lid}', '-p', 'lid_fit_period_s:=0.0')
    probe.subscribe('/estimate/shape', PoseArray)
    probe.subscribe('/diagnostics', DiagnosticArray)
    pub = probe.node.create_publisher(Image, '/camera/image_raw', 10)
    info_pub = probe.node.create_publisher(CameraInfo, '/camera/camera_info', 10)
    feat_pub = probe.node.create_publisher(Image, '/features', 10)
    info = CameraInfo()
    cal = FisheyeRenderer().camera_info()
    info.distortion_model, info.k, info.d = 'equidistant', list(cal['K']), list(cal['D'])
    pos = position_m(np.arange(6) / 10.0 + 0.05, seed=9)
    imgs = [render(p, H, W) for p in pos]

    def shapes():
        return {_ns(m): m for m in probe.messages('/estimate/shape')}

    def answered():
        if probe.count('/estimate/shape'):
            return True
        if pub.get_subscription_count():
            info_pub.publish(info)
            pub.publish(_image(imgs[0], 1_000_000_000))
        return False
    wait_until(answered, 60, 'the shape of the warm-up image', poll=0.3)

    def lid_values():
        for msg in reversed(probe.messages('/diagnostics')):
            for st in msg.status:
                if 'estimator_node' in st.name:
                    return {kv.key: kv.value for kv in st.values}
        return {}
    def calibrated():
        info_pub.publish(info)
        return lid_values().get('lid_camera') == 'calibrated'
    wait_until(calibrated, 10, 'the node to take the calibration', poll=0.2)

    def steady():
        """Two reports in a row with the same count of fits: no warm-up image is still in the
        chain (they come a second apart)."""
        reps = [{kv.key: kv.value for kv in st.values}
                for msg in probe.messages('/diagnostics') for st in msg.status
                if 'estimator_node' in st.name]
        return (len(reps) >= 2 and reps[-1].get('lid_camera') == 'calibrated'
                and reps[-1].get('lid_fits') == reps[-2].get('lid_fits'))
    wait_until(steady, 15, 'the count of lid fits to settle', poll=0.2)
    fits0 = int(lid_values()['lid_fits'])
    stamps = [2_000_000_000 + k * 10_000_000 for k in range(len(imgs))]
    for k, img in enumerate(imgs):
        info_pub.publish(info)
        pub.publish(_image(img, stamps[k]))
    wait_until(lambda: set(stamps) <= shapes().keys(), 20, 'the shape of every image')
    # published in stamp order, each image fitted once
    order = [t for t in (_ns(m) for m in probe.messages('/estimate/shape')) if t in stamps]
    assert order == stamps
    wait_until(lambda: int(lid_values()['lid_fits']) == fits0 + len(imgs), 10,
               f'{len(imgs)} lid fits in the diagnostics (from {fits0})')
    assert lid_values()['lid_fits_accepted'] == '0'
    # a feature vector with no image at all: estimated after its wait, without a fit
    vec = extract_features(imgs[1], 3).astype(np.float32)
    msg = array_to_image(features_to_blocks(vec, 3).astype(np.float32), '32FC1', Image())
    fill_stamp(msg.header.stamp, 3_000_000_000)
    feat_pub.publish(msg)
    wait_until(lambda: 3_000_000_000 in shapes(), 4 * IMAGE_WAIT_S + 5,
               'the shape of a feature vector without its image')
    assert int(lid_values()['lid_fits']) == fits0 + len(imgs)
