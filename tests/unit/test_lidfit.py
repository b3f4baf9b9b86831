"""The lid's pose fitted to its painted dots (inflasense_estimator.lidfit) on the simulator's
images, and the lid layouts it is a study of."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from inflasense_bringup.lidfit import sim_fitter, study_sim
from inflasense_common.errors import ConfigError
from inflasense_estimator.lidfit import MIN_MATCHED, FisheyeCamera, LidPattern, detect_dots
from inflasense_estimator.shape import tilt_error_deg
from inflasense_sim import pattern as pt
from inflasense_sim.camera_model import FisheyeRenderer, rotation, state_for
from inflasense_sim.nuisance import SHEET_FIELDS
from inflasense_sim.scenarios import with_nuisance
from inflasense_sim.state import NUISANCE_LEN


def test_the_dense_lid_is_spaced_inside_its_disc_and_leaves_the_rings_alone():
    dense = pt.layer_pattern(3)
    assert np.array_equal(dense.dots_xy_m, pt.layer_pattern(3, lid_layout='dense').dots_xy_m)
    paper = pt.layer_pattern(3, lid_layout='paper')
    assert len(dense.dots_xy_m) == pt.DENSE_LID_DOTS > len(paper.dots_xy_m)
    r = np.hypot(*dense.dots_xy_m.T)
    assert r.max() <= pt.DENSE_LID_RADIUS_M
    assert np.all(np.abs(r - dense.ring_radius_m) > pt.RING_WIDTH_M / 2 + pt.DOT_DIAMETER_M / 2)
    d = np.linalg.norm(dense.dots_xy_m[:, None] - dense.dots_xy_m[None], axis=2)
    d[np.diag_indices_from(d)] = np.inf
    assert d.min() >= pt.DENSE_LID_SPACING_M - 1e-12
    for i in range(3):           # the rings are painted the same either way
        assert np.array_equal(pt.layer_pattern(i, lid_layout='dense').dots_xy_m,
                              pt.layer_pattern(i, lid_layout='paper').dots_xy_m)
    with pytest.raises(ValueError, match='lid layout'):
        pt.layer_pattern(3, lid_layout='sparse')
    with pytest.raises(ValueError, match='lid layout'):
        FisheyeRenderer(lid_layout='sparse')


def test_the_dense_lid_changes_only_the_lid_in_the_image():
    st = state_for(0.060)
    a = FisheyeRenderer(noise=False, jpeg_quality=0, lid_layout='paper').render(st).astype(int)
    b = FisheyeRenderer(noise=False, jpeg_quality=0, lid_layout='dense').render(st).astype(int)
    changed = np.abs(a - b) > 20
    assert changed.sum() > 500
    v, u = np.nonzero(changed)          # the lid is seen through the cut-outs, mid-image
    assert np.hypot(u - 319.5, v - 239.5).max() < 200


def test_the_calibrated_camera_is_the_renderers():
    ren = FisheyeRenderer(mount_yaw_rad=np.radians(30.0))
    cam = FisheyeCamera.from_camera_info(ren.camera_info(), ren.mount_rotation)
    p = np.random.default_rng(0).uniform([-0.05, -0.05, 0.01], [0.05, 0.05, 0.1], (40, 3))
    assert np.abs(cam.project(p) - ren.project(p)).max() < 1e-6
    rays = cam.rays(ren.project(p))
    assert np.abs(rays - p / np.linalg.norm(p, axis=1, keepdims=True)).max() < 1e-6
    assert np.isnan(cam.project(np.array([[0.0, 0.0, -0.01]]))).all()   # behind the lens
    with pytest.raises(ValueError, match='equidistant'):
        FisheyeCamera.from_camera_info({**ren.camera_info(), 'distortion_model': 'plumb_bob'})
    # the message itself, as estimator_node gets it, is the same camera
    from sensor_msgs.msg import CameraInfo
    info = ren.camera_info()
    msg = CameraInfo(k=info['K'], d=info['D'], distortion_model=info['distortion_model'])
    from_msg = FisheyeCamera.from_camera_info(msg, ren.mount_rotation)
    assert np.array_equal(from_msg.project(p), cam.project(p))


def _tilted(slip_m: float = 0.0, turn_deg: float = 0.0):
    st = state_for(0.065, lateral_m=(0.010, -0.004), tilt=np.radians([8.0, -5.0]))
    nu = np.zeros(NUISANCE_LEN)
    nu[3 * SHEET_FIELDS + 0] = slip_m
    nu[3 * SHEET_FIELDS + 2] = np.radians(turn_deg)
    return with_nuisance(st, tuple(nu))


def _poses(st):
    """Each layer's centre (mm) and rotation vector (deg), as the shape head gives them."""
    out = []
    for q in st.layers:
        r, _ = cv2.Rodrigues(rotation(q.tilt_x, q.tilt_y))
        out.append(np.r_[q.x * 1e3, q.y * 1e3, q.z * 1e3, np.degrees(r.ravel())])
    return out


def test_a_colour_image_gives_the_dots_of_its_grey_one():
    st = _tilted()
    ren = FisheyeRenderer(seed=3, noise=False, jpeg_quality=0, lid_layout='dense')
    grey, bgr = detect_dots(ren.render(st)), detect_dots(ren.render(st, encoding='bgr8'))
    assert len(grey) >= MIN_MATCHED
    near = np.linalg.norm(grey[:, None] - bgr[None], axis=2).min(1) < 0.5
    assert near.mean() > 0.9


def test_detected_dots_are_the_lid_dots_where_they_are_projected():
    st = _tilted()
    ren = FisheyeRenderer(seed=3, noise=False, lid_layout='dense')
    fitter = sim_fitter(ren)
    poses = _poses(st)
    lid = poses[-1]
    slope = (lid[2] - poses[-2][2]) * 1e-3 / 2 / pt.OUTER_RADIUS_M
    blobs = fitter.in_view(detect_dots(ren.render(st)), poses[:-1])
    proj = fitter.project(np.r_[lid[:5], 0.0, 0.0, 0.0, slope])
    near = np.linalg.norm(proj[:, None] - blobs[None], axis=2).min(1) < 1.5
    assert near.sum() >= MIN_MATCHED
    # most blobs in view are the lid's dots; the rest are short dashes of its ring, which the
    # match leaves out
    on_dot = np.linalg.norm(blobs[:, None] - proj[None], axis=2).min(1) < 1.5
    assert on_dot.mean() > 0.7


@pytest.mark.parametrize('slip_m, turn_deg', [(0.0, 0.0), (0.005, 4.0)])
def test_the_fit_finds_a_tilted_lid_from_a_start_off_by_mm_and_degrees(slip_m, turn_deg):
    st = _tilted(slip_m, turn_deg)
    ren = FisheyeRenderer(seed=5, lid_layout='dense')          # image noise and MJPEG on
    poses = _poses(st)
    lid = poses[-1]
    start = lid + np.array([2.5, -2.5, 2.0, 3.0, -3.0, 0.0])
    assert tilt_error_deg(start[3:], lid[3:])[0] > 4.0
    fit = sim_fitter(ren).fit(ren.render(st), start, poses[:-1])
    assert fit.accepted and fit.matched >= MIN_MATCHED
    assert fit.residual_px < 1.5
    assert tilt_error_deg(fit.rotvec_deg, lid[3:])[0] < 0.5
    # the paint's slip along x trades with the centre's x; y and z stay pinned
    assert abs(fit.centre_mm[1] - lid[1]) < 1.0 and abs(fit.centre_mm[2] - lid[2]) < 1.0


def test_the_paper_lid_matches_fewer_dots_than_the_dense_one_and_a_blank_image_none():
    st = _tilted()
    poses = _poses(st)
    lid = poses[-1]
    fits = {}
    for layout in ('paper', 'dense'):
        ren = FisheyeRenderer(seed=5, lid_layout=layout)
        fits[layout] = sim_fitter(ren).fit(ren.render(st), lid, poses[:-1])
    assert fits['paper'].matched < fits['dense'].matched / 2
    for fit in fits.values():          # an accepted fit is the lid's pose
        assert fit.accepted
        assert np.abs(fit.centre_mm - lid[:3]).max() < 0.5
        assert np.abs(fit.rotvec_deg[:2] - lid[3:5]).max() < 0.2
    ren = FisheyeRenderer(seed=5, lid_layout='paper')
    blank = sim_fitter(ren).fit(np.zeros((480, 640), np.uint8), lid, poses[:-1])
    assert not blank.accepted and blank.matched == 0
    assert np.array_equal(blank.rotvec_deg[:2], lid[3:5])       # the start, untouched


def test_study_reports_per_band_and_is_reproducible():
    a = study_sim(seed=13, frames=300, every=60, lid_layout='dense')
    b = study_sim(seed=13, frames=300, every=60, lid_layout='dense')
    assert a.tilt_err == b.tilt_err and len(a.z_mm) == len(a.fit_s) == 5
    rows = a.summary((0.0, 1e6))
    assert rows[0]['frames'] == 5 and rows[1]['frames'] == 0
    assert rows[0]['accepted'] == sum(a.accepted)
    acc = np.asarray(a.accepted)
    fused = np.where(acc, a.tilt_err, a.start_tilt_err)
    assert rows[0]['with_start_tilt_rmse_deg'] == pytest.approx(np.sqrt(np.mean(fused ** 2)))


def test_tracking_starts_from_the_previous_fit_and_falls_back_when_it_fails():
    ren = FisheyeRenderer(seed=5, lid_layout='dense')
    fitter = sim_fitter(ren)
    first = _tilted(0.004, 2.0)
    poses = _poses(first)
    a = fitter.fit(ren.render(first), poses[-1] + [1.5, -1.5, 1.0, 2.0, -2.0, 0.0], poses[:-1])
    assert a.accepted and not a.tracked and a.params is not None
    # the next image: the lid moved on a little, the paint slipped a little more
    st = state_for(0.066, lateral_m=(0.0105, -0.0042), tilt=np.radians([8.5, -5.5]))
    nu = np.zeros(NUISANCE_LEN)
    nu[3 * SHEET_FIELDS + 0], nu[3 * SHEET_FIELDS + 2] = 0.0045, np.radians(2.3)
    st = with_nuisance(st, tuple(nu))
    poses = _poses(st)
    lid = poses[-1]
    start = lid + [1.5, -1.5, 1.0, 2.0, -2.0, 0.0]
    img = ren.render(st)
    b = fitter.fit(img, start, poses[:-1], previous=a)
    assert b.accepted and b.tracked
    assert tilt_error_deg(b.rotvec_deg, lid[3:])[0] < 0.5
    # a previous fit far from this image: tracking fails, the whole fit runs and finds it
    wrong = replace(a, params=a.params + np.r_[0, 0, 0, 0, 0, 9.0, 12.0, 0, 0])
    c = fitter.fit(img, start, poses[:-1], previous=wrong)
    assert c.accepted and not c.tracked
    assert tilt_error_deg(c.rotvec_deg, lid[3:])[0] < 0.5
    # a previous fit that was not accepted is not tracked from
    d = fitter.fit(img, start, poses[:-1], previous=replace(a, accepted=False))
    assert not d.tracked


def test_the_numpy_projection_is_opencvs_fisheye_model_for_stacks_of_points():
    rng = np.random.default_rng(4)
    K = np.array([[310.0, 0.0, 321.0], [0.0, 305.0, 238.0], [0.0, 0.0, 1.0]])
    D = np.array([0.05, -0.02, 0.004, -0.001])
    cam = FisheyeCamera(K.ravel(), D)
    p = rng.uniform([-0.08, -0.08, 0.002], [0.08, 0.08, 0.1], (3, 50, 3))
    ref, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    uv = cam.project(p)
    assert uv.shape == (3, 50, 2)
    assert np.abs(uv.reshape(-1, 2) - ref.reshape(-1, 2)).max() < 1e-6
    assert np.array_equal(cam.project(p[0]), uv[0])


def test_the_fitters_projection_is_the_lids_dots_tilted_through_opencvs_camera():
    fitter = sim_fitter(FisheyeRenderer())
    from inflasense_estimator.lidfit import rotvec_matrix
    p = np.array([4.0, -2.0, 55.0, 6.0, -3.0, 5.0, 1.5, -0.5, 0.15])
    c, s = np.cos(np.radians(p[5])), np.sin(np.radians(p[5]))
    f = fitter.dots - p[6:8] * 1e-3
    f = np.stack([c * f[:, 0] + s * f[:, 1], -s * f[:, 0] + c * f[:, 1]], axis=1)
    cos_a = np.sqrt(1.0 - p[8] ** 2)
    local = np.c_[f * cos_a, -np.hypot(f[:, 0], f[:, 1]) * p[8]]
    world = p[:3] * 1e-3 + local @ rotvec_matrix((p[3], p[4], 0.0)).T
    ref, _ = cv2.fisheye.projectPoints(world.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                       fitter.camera.K, fitter.camera.D)
    assert np.abs(fitter.project(p) - ref.reshape(-1, 2)).max() < 1e-6


def test_blobs_taken_back_onto_the_sheet_are_the_stencils_dots():
    fitter = sim_fitter(FisheyeRenderer())
    for p in ([4.0, -2.0, 55.0, 6.0, -3.0, 0.0, 0.0, 0.0, 0.15],
              [-6.0, 3.0, 12.0, -4.0, 2.0, 0.0, 0.0, 0.0, 0.0]):      # near the lens, flat
        p = np.asarray(p)
        px = fitter.project(p)
        seen = np.isfinite(px).all(1)
        back = fitter.on_sheet(px[seen], p)
        assert seen.sum() > len(fitter.dots) / 2
        assert np.abs(back - fitter.dots[seen] * 1e3).max() < 1e-6
    # rays in front of the lens never meet a sheet behind it
    below = np.r_[0.0, 0.0, -10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
    assert np.isnan(fitter.on_sheet(np.array([[319.5, 239.5], [100.0, 200.0]]), below)).all()


def test_dots_seen_obliquely_may_be_more_elongated():
    fitter = sim_fitter(FisheyeRenderer())
    far = np.r_[0.0, 0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
    near = np.r_[0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert fitter.elongation_for(far) == pytest.approx(3.0)     # round dots: the floor
    assert 5.0 < fitter.elongation_for(near) <= 12.0


def test_the_fit_finds_a_lid_near_the_lens_whose_paint_slipped_far():
    # a collapsed stack: the lid 12 mm above the lens, its slack paint slipped 8 mm along the
    # weft and turned; each dot's image moves by another amount there
    st = state_for(0.017, lateral_m=(0.002, -0.001), tilt=np.radians([3.0, -2.0]))
    nu = np.zeros(NUISANCE_LEN)
    nu[3 * SHEET_FIELDS + 0] = -0.008
    nu[3 * SHEET_FIELDS + 2] = np.radians(2.0)
    st = with_nuisance(st, tuple(nu))
    ren = FisheyeRenderer(seed=5, lid_layout='dense')          # image noise and MJPEG on
    poses = _poses(st)
    lid = poses[-1]
    start = lid + np.array([1.5, -1.0, 1.0, 2.0, -2.0, 0.0])
    fit = sim_fitter(ren).fit(ren.render(st), start, poses[:-1])
    assert fit.accepted and fit.matched >= MIN_MATCHED
    assert tilt_error_deg(fit.rotvec_deg, lid[3:])[0] < 0.5
    assert abs(fit.centre_mm[1] - lid[1]) < 1.0 and abs(fit.centre_mm[2] - lid[2]) < 1.0


def test_the_fitters_stacked_projection_is_row_by_row():
    fitter = sim_fitter(FisheyeRenderer())
    rng = np.random.default_rng(1)
    P = np.r_[5.0, -3.0, 60.0, 4.0, -6.0, 2.0, 1.0, -0.5, 0.2] + rng.normal(0, 1, (4, 9))
    idx = np.array([0, 3, 7, 20])
    stacked = fitter.project(P, idx)
    assert stacked.shape == (4, 4, 2)
    for k in range(4):
        assert np.allclose(stacked[k], fitter.project(P[k])[idx], atol=1e-9)


def test_dots_found_in_a_region_are_the_whole_images_there():
    st = _tilted()
    img = FisheyeRenderer(seed=3).render(st)
    whole = detect_dots(img)
    roi = (200.0, 150.0, 420.0, 330.0)
    part = detect_dots(img, roi)
    inside = whole[(whole[:, 0] >= roi[0]) & (whole[:, 0] <= roi[2])
                   & (whole[:, 1] >= roi[1]) & (whole[:, 1] <= roi[3])]
    assert len(part) == len(inside) >= MIN_MATCHED
    assert np.allclose(np.sort(part, axis=0), np.sort(inside, axis=0), atol=1e-9)
    assert len(detect_dots(img, (700.0, 10.0, 800.0, 50.0))) == 0      # outside the image


def test_the_lid_pattern_file_round_trips_and_bad_files_are_one_line(tmp_path):
    pat = pt.lid_pattern()
    assert len(pat.dots_xy_m) == pt.DENSE_LID_DOTS
    pat.save(tmp_path / 'lid.yaml')
    back = LidPattern.load(tmp_path / 'lid.yaml')
    assert np.abs(back.dots_xy_m - pat.dots_xy_m).max() < 1e-8
    assert (back.cutout_radius_m, back.sheet_radius_m) == (pt.CUTOUT_RADIUS_M, pt.OUTER_RADIUS_M)
    text = (tmp_path / 'lid.yaml').read_text()
    cases = {'missing.yaml': None, 'not_yaml.yaml': 'a: [1, 2\n', 'other.yaml': 'format: x\n',
             'few.yaml': text.split('dots_xy_m:')[0] + 'dots_xy_m: [[0.0, 0.0]]\n',
             'negative.yaml': text.replace('cutout_radius_m: 0.03', 'cutout_radius_m: -0.03'),
             'no_dots.yaml': text.split('dots_xy_m:')[0]}
    for name, body in cases.items():
        if body is not None:
            (tmp_path / name).write_text(body)
        with pytest.raises(ConfigError) as exc:
            LidPattern.load(tmp_path / name)
        msg = str(exc.value)
        assert name in msg and '\n' not in msg


def test_a_model_without_a_shape_head_cannot_start_the_fit():
    from types import SimpleNamespace

    from inflasense_estimator.lidfit import require_shape_head
    with pytest.raises(ConfigError, match=r'^--lid-pattern: .* m\.npz has none$'):
        require_shape_head(SimpleNamespace(shape=None), 'm.npz', '--lid-pattern')
    require_shape_head(SimpleNamespace(shape=object()), 'm.npz', '--lid-pattern')


def test_the_fit_schedule_fits_once_a_period_and_carries_the_last_correction_a_while():
    from inflasense_estimator.lidfit import FitSchedule
    ms = 1_000_000
    s = FitSchedule(period_s=0.1, hold_s=0.25)
    assert s.due(0) and s.carried(0) is None             # nothing fitted yet
    s.done(0, np.array([1.0, 0, 0, 0, 0]))
    assert [s.due(t * ms) for t in (20, 99, 100, 140)] == [False, False, True, True]
    assert s.carried(40 * ms)[0] == 1.0 and s.carried(250 * ms)[0] == 1.0
    assert s.carried(251 * ms) is None and s.carried(-1) is None
    s.done(100 * ms, None)                               # not accepted: the old one still holds
    assert not s.due(150 * ms) and s.due(200 * ms) and s.carried(200 * ms)[0] == 1.0
    s.done(200 * ms, np.array([3.0, 0, 0, 0, 0]))
    assert s.carried(420 * ms)[0] == 3.0
    # stamps that start again (a clock reset): the schedule starts again
    assert s.due(10 * ms) and s.carried(10 * ms) is None
    every = FitSchedule(period_s=0.0, hold_s=0.0)
    every.done(5, None)
    assert every.due(5) and every.due(6) and every.carried(5) is None
