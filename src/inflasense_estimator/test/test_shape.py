"""The shape head, its intervals and the guard: what they learn, what their files hold."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from inflasense_estimator.model import ModelError, PositionModel, fit_model
from inflasense_estimator.shape import (
    OUTPUTS,
    Z90,
    blocks,
    calibrate,
    conformal_factor,
    fit_guard,
    fit_poi_blend,
    layer_slice,
    quat_to_rotvec_deg,
    rotvec_deg_to_quat,
    tilt_error_deg,
)
from inflasense_estimator.train import fit_shape, shape_cv_summary


def _stack(n: int, seed: int, S: int = 2, noise_scale: float = 1.0):
    """Features of a latent bend (3 values) and the shape it gives, with noise that grows with
    the bend."""
    rng = np.random.default_rng(seed)
    lat = rng.uniform(-1, 1, (n, 3))
    W = np.random.default_rng(99).normal(size=(3, 6 * S * S))
    X = np.tanh(lat @ W) * 40 + 100 + rng.normal(0, 0.5, (n, 6 * S * S))
    cols = [lat[:, 0] * 12, lat[:, 1] * 12, 40 + lat[:, 2] * 25]
    for i in range(4):
        f = (i + 1) / 4
        cols += [lat[:, 0] * 12 * f, lat[:, 1] * 12 * f, 10 + (30 + lat[:, 2] * 25) * f,
                 -lat[:, 1] * 8 * f, lat[:, 0] * 8 * f, 0.0 * lat[:, 0]]
    Y = np.stack(cols, axis=1)
    # the error grows with the bend along x: the intervals must follow it
    Y = Y + rng.normal(0, 1, Y.shape) * noise_scale * (0.3 + np.abs(lat[:, :1]))
    return X, Y


@pytest.fixture(scope='module')
def trained():
    X, Y = _stack(1500, 0)
    base = fit_model(X, Y[:, :3], 2)
    model, cv = fit_shape(base, X, Y, progress=False, landmarks=400)
    return X, Y, model, cv


def test_rotation_vectors_round_trip_and_tilt_ignores_the_turn():
    rv = np.array([[3.0, -2.0, 10.0], [0.0, 0.0, 0.0], [-5.0, 1.0, -30.0]])
    assert np.allclose(quat_to_rotvec_deg(rotvec_deg_to_quat(rv)), rv, atol=1e-9)
    # a turn about the layer's own axis is no tilt; a tilt of 3 deg about x is 3 deg
    assert np.allclose(tilt_error_deg(np.zeros((1, 3)), [[0.0, 0.0, 25.0]]), 0.0, atol=1e-9)
    assert np.allclose(tilt_error_deg(np.zeros((1, 3)), [[3.0, 0.0, 0.0]]), 3.0, atol=1e-9)
    assert tilt_error_deg(np.zeros((1, 3)), [[3.0, 4.0, 0.0]])[0] == pytest.approx(5.0, abs=0.01)


def test_blocks_are_contiguous_and_cover_everything():
    parts = blocks(23, 5)
    assert np.array_equal(np.concatenate(parts), np.arange(23))
    assert all(np.all(np.diff(p) == 1) for p in parts)


def test_conformal_factor_is_the_finite_sample_quantile():
    ratio = np.arange(1, 11, dtype=float)[:, None]      # 10 samples
    # ceil(11 * 0.9) / 10 = 1.0: the largest
    assert conformal_factor(ratio)[0] == 10.0
    ratio = np.arange(1, 101, dtype=float)[:, None]
    assert conformal_factor(ratio)[0] == 91.0           # ceil(101 * 0.9) = 91


def test_the_head_learns_the_shape(trained):
    X, Y, model, cv = trained
    Xt, Yt = _stack(400, 1)
    y, sd = model.shape.predict(model.standardize(Xt))
    assert y.shape == sd.shape == (400, len(OUTPUTS))
    rmse = np.sqrt(np.mean((y - Yt) ** 2, axis=0))
    # the noise's RMS: sqrt(E[(0.3 + |u|)^2]) for u uniform in [-1, 1]
    noise = np.sqrt(0.09 + 0.3 + 1 / 3)
    assert np.all(rmse < 1.3 * noise), rmse
    # far below the spread of the targets that move
    moving = Yt.std(axis=0) > 5.0
    assert moving.sum() >= 6 and np.all(rmse[moving] < 0.2 * Yt.std(axis=0)[moving])
    assert len(cv['layer_rmse_mm']) == 4 and cv['lid_tilt_rmse_deg'] > 0


def test_intervals_cover_90_percent_of_a_new_draw_and_widen_far_from_the_data(trained):
    _, _, model, _ = trained
    Xt, Yt = _stack(3000, 2)
    Zt = model.standardize(Xt)
    y, sd = model.shape.predict(Zt, model.guard.score(Zt))
    inside = np.abs(y - Yt) <= Z90 * sd
    cover = inside.mean(axis=0)
    assert np.all((cover > 0.85) & (cover < 0.95)), cover
    # an image far from the training data gets wider intervals, in proportion to its distance
    far = model.standardize(Xt[:5] * 1.5)
    score = model.guard.score(far)
    _, sd_far = model.shape.predict(far, score)
    _, sd_plain = model.shape.predict(far)
    assert np.all(score > 2 * model.shape.score_ref)
    assert np.allclose(sd_far, sd_plain * (score / model.shape.score_ref)[:, None])


def test_calibration_runs_set_the_intervals_when_given():
    from inflasense_estimator.shape import ShapeHead
    rng = np.random.default_rng(0)
    head = ShapeHead(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2), np.ones(2), 1.0, 0.1,
                     0.1, ('a', 'b'))
    oof = rng.normal(0, 1, (4000, 2))
    scores = np.ones(4000)
    info = calibrate(head, oof, scores)
    assert head.q90 == pytest.approx([Z90, Z90], rel=0.06)
    assert 'q90_calibration' not in info
    # another session: output a twice as wide, b as narrow as the training run
    held = rng.normal(0, 1, (1000, 2)) * [2.0, 0.5]
    info = calibrate(head, oof, scores, [(held, np.ones(1000))])
    assert head.q90[0] == pytest.approx(2 * Z90, rel=0.1)
    assert head.q90[1] == pytest.approx(0.5 * Z90, rel=0.1)
    assert head.q90.tolist() == info['q90_calibration'] and info['source'] == 'calibration runs'
    assert info['q90_oof'][1] == pytest.approx(Z90, rel=0.06)      # reported beside them


def test_the_blend_weight_leans_on_whichever_estimate_erred_less():
    rng = np.random.default_rng(3)
    n = 4000
    truth_noise = rng.normal(0, 1, (n, 3))
    # x: the SVRs far better; y: the head far better; z: two independent errors of one size
    head = np.stack([truth_noise[:, 0] * 3, truth_noise[:, 1] * 0.3, rng.normal(0, 1, n)], 1)
    svr = np.stack([rng.normal(0, 0.3, n), rng.normal(0, 3, n), rng.normal(0, 1, n)], 1)
    w = fit_poi_blend(head, svr)
    assert w[0] > 0.95 and w[1] < 0.05 and w[2] == pytest.approx(0.5, abs=0.05)
    # the least-squares weight, checked against a fine scan
    grid = np.linspace(0, 1, 1001)
    best = [grid[np.argmin([np.mean((g * svr[:, k] + (1 - g) * head[:, k]) ** 2)
                            for g in grid])] for k in range(3)]
    assert w == pytest.approx(best, abs=2e-3)
    # an axis without an SVR (NaN) keeps the head: weight 0
    svr[:, 1] = np.nan
    assert fit_poi_blend(head, svr)[1] == 0.0


def test_the_blended_point_moves_the_lid_centre_with_it_and_nothing_else(trained):
    X, _, model, _ = trained
    head = model.shape
    y, _ = head.predict(model.standardize(X[:20]))
    svr = y[:, :3] + [4.0, -2.0, 1.0]
    saved = head.poi_blend.copy()
    try:
        head.poi_blend = np.array([0.5, 1.0, 0.0])
        out = head.blend_poi(y, svr)
        delta = np.array([2.0, -2.0, 0.0])
        lid = layer_slice(3)
        assert np.allclose(out[:, :3], y[:, :3] + delta)
        assert np.allclose(out[:, lid][:, :3], y[:, lid][:, :3] + delta)
        rest = np.ones(y.shape[1], bool)
        rest[:3] = False
        rest[lid.start:lid.start + 3] = False
        assert np.array_equal(out[:, rest], y[:, rest])
        # no SVR for x and y (the z-only mode): only z can move, and its weight is 0 here
        svr[:, :2] = np.nan
        assert np.array_equal(head.blend_poi(y, svr), y)
    finally:
        head.poi_blend = saved


def test_calibration_runs_set_the_blend_and_the_intervals_of_the_blended_point():
    X, Y = _stack(1500, 0)
    base = fit_model(X, Y[:, :3], 2)
    Xc, Yc = _stack(600, 7)
    model, cv = fit_shape(base, X, Y, progress=False, landmarks=400, calibration=[(Xc, Yc)])
    b = cv['poi_blend']
    w = np.array(b['weights'])
    assert np.array_equal(w, model.shape.poi_blend) and np.all((w >= 0) & (w <= 1))
    # the least-squares weight on the calibration run: no worse there than either estimate
    assert np.all(np.array(b['blend_rmse_mm']) <= np.minimum(b['head_rmse_mm'],
                                                             b['svr_rmse_mm']) + 1e-9)
    # the point's calibration quantile is that of the blended point's errors
    Zc = model.standardize(Xc)
    yb = model.shape.blend_poi(model.shape.predict(Zc)[0],
                               model.to_xyz(model.predict_standardized_mm(Zc)))
    ratio = np.abs(yb - Yc) / model.shape.scale(model.guard.score(Zc))[:, None]
    assert cv['intervals']['q90_calibration'] == pytest.approx(
        conformal_factor(ratio).tolist())
    # without calibration runs the head's own point is published
    assert 'poi_blend' not in fit_shape(base, X, Y, progress=False, landmarks=400)[1]


def test_the_guard_flags_what_it_never_saw_and_passes_what_it_did(trained):
    X, _, model, cv = trained
    Xt, _ = _stack(1000, 3)
    g = model.guard
    inside = g.score(model.standardize(Xt))
    assert np.mean(inside > g.threshold) <= 0.01
    # a failed light: a third of the features drop by 30 %
    dark = Xt.copy()
    dark[:, ::3] *= 0.7
    assert np.mean(g.score(model.standardize(dark)) > g.threshold) >= 0.99
    assert cv['guard_threshold'] == g.threshold


def test_guard_threshold_is_learned_out_of_fold():
    rng = np.random.default_rng(5)
    Z = rng.normal(size=(2000, 8))
    guard, oof = fit_guard(Z, reference=800)
    assert oof.shape == (2000,) and np.all(oof > 0)
    # the threshold lies above nearly every held-out score, by the margin
    assert np.mean(oof > guard.threshold) < 0.001
    assert guard.reference.shape == (800, 8)


def test_the_guard_weighs_a_narrow_direction_as_much_as_a_wide_one():
    rng = np.random.default_rng(6)
    # the training rows spread 10 along one axis and 0.1 along the other (rotated by 30 deg)
    a = np.radians(30)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Z = (rng.normal(size=(3000, 2)) * [10.0, 0.1]) @ rot.T
    guard, _ = fit_guard(Z, reference=1500)
    wide, narrow = rot @ [1.0, 0.0], rot @ [0.0, 1.0]
    # 1.5 off the data along the narrow axis is far (15 sigma); along the wide one it is not
    assert guard.score(narrow * 1.5)[0] > guard.threshold
    assert guard.score(wide * 1.5)[0] < guard.threshold


def test_version_3_file_round_trip(trained, tmp_path):
    X, _, model, _ = trained
    model.shape.poi_blend = np.array([0.25, 0.0, 1.0])
    path = model.save(tmp_path / 'm.npz')
    model.shape.poi_blend = np.zeros(3)
    back = PositionModel.load(path)
    assert back.shape.poi_blend.tolist() == [0.25, 0.0, 1.0]
    Z = back.standardize(X[:10])
    a, sa = back.shape.predict(Z)
    b, sb = model.shape.predict(model.standardize(X[:10]))
    assert np.array_equal(a, b) and np.array_equal(sa, sb)
    assert back.guard.threshold == model.guard.threshold
    assert np.array_equal(back.guard.score(Z), model.guard.score(Z))
    assert back.meta['train_range_mm']['x'][0] < 0 < back.meta['train_range_mm']['x'][1]
    # the z-only subset keeps the head and the guard
    assert back.subset('z').shape is back.shape


def _rewrite(src, dst, change):
    """A copy of the model file ``src`` at ``dst`` with ``change(arrays, meta)`` applied."""
    z = dict(np.load(src, allow_pickle=False))
    meta = json.loads(z.pop('meta_json').tobytes().decode())
    change(z, meta)
    with open(dst, 'wb') as fh:
        np.savez(fh, meta_json=np.frombuffer(json.dumps(meta).encode(), np.uint8), **z)
    return dst


def test_a_version_1_file_is_read_as_the_svrs_alone(trained, tmp_path):
    X, _, model, _ = trained
    path = model.save(tmp_path / 'm.npz')

    def to_v1(arrays, meta):
        for k in [k for k in arrays if k.startswith(('shape_', 'guard_'))]:
            del arrays[k]
        meta.pop('shape')
        meta.pop('guard')
        meta['format_version'] = 1
    old = PositionModel.load(_rewrite(path, tmp_path / 'v1.npz', to_v1))
    assert old.shape is None and old.guard is None
    assert np.array_equal(old.predict_mm(X[:5]), model.predict_mm(X[:5]))


def test_a_version_2_file_gives_the_heads_own_point(trained, tmp_path):
    _, _, model, _ = trained
    model.shape.poi_blend = np.array([0.5, 0.5, 0.5])
    path = model.save(tmp_path / 'm.npz')
    model.shape.poi_blend = np.zeros(3)

    def to_v2(arrays, meta):
        del arrays['shape_poi_blend']
        meta['format_version'] = 2
    old = PositionModel.load(_rewrite(path, tmp_path / 'v2.npz', to_v2))
    assert old.shape.poi_blend.tolist() == [0.0, 0.0, 0.0]


def test_a_version_3_file_has_no_disagreement_check(trained, tmp_path):
    _, _, model, _ = trained
    model.guard.disagree_scale = np.array([1.0, 2.0, 3.0])
    model.guard.disagree_threshold = 4.0
    try:
        path = model.save(tmp_path / 'm.npz')
    finally:      # the fixture is the module's
        model.guard.disagree_scale, model.guard.disagree_threshold = None, math.inf
    back = PositionModel.load(path)
    assert back.guard.disagree_scale.tolist() == [1.0, 2.0, 3.0]
    assert back.guard.disagree_threshold == 4.0

    def to_v3(arrays, meta):
        meta['format_version'] = 3
    # the threshold is one of all three axes' distance: a model of fewer axes has no check
    assert back.subset('z').guard.disagree_scale is None
    assert back.subset('z').guard.disagree_threshold == math.inf
    assert back.subset('zyx').guard.disagree_scale.tolist() == [1.0, 2.0, 3.0]
    assert back.subset('z').guard.threshold == back.guard.threshold
    old = PositionModel.load(_rewrite(path, tmp_path / 'v3.npz', to_v3))
    assert old.guard.disagree_scale is None and old.guard.disagree_threshold == math.inf
    assert old.guard.disagreement(np.ones((2, 3)), np.zeros((2, 9))).tolist() == [0.0, 0.0]


def test_the_disagreement_check_measures_each_axis_in_its_spread_and_flags_beyond_it():
    from inflasense_estimator.shape import Guard, fit_disagreement
    rng = np.random.default_rng(3)
    head = rng.normal(0, 10, (4000, 9))
    spread = np.array([2.0, 1.0, 0.5])
    svr = head[:, :3] + rng.normal(0, 1, (4000, 3)) * spread
    scale, thr = fit_disagreement(svr, head, quantile=0.99, margin=1.5)
    assert np.allclose(scale, spread, rtol=0.05)
    g = Guard(np.zeros((1, 3)), 1, 10.0, np.zeros(3), np.eye(3), scale, thr)
    d = g.disagreement(svr, head)
    assert np.mean(d > thr / 1.5) == pytest.approx(0.01, abs=0.003)   # the quantile
    assert np.mean(g.flags(np.zeros(4000), d)) < 0.002                  # its margin
    # 3 spreads apart along x alone, or along z alone, count the same
    one = np.zeros((1, 9))
    assert g.disagreement([[6.0, 0.0, 0.0]], one)[0] == pytest.approx(3.0, rel=0.05)
    assert g.disagreement([[0.0, 0.0, 1.5]], one)[0] == pytest.approx(3.0, rel=0.05)
    # an axis without an SVR (NaN) does not count
    assert g.disagreement([[np.nan, 0.0, 1.5]], one)[0] == pytest.approx(3.0, rel=0.05)
    far = [[thr * 2.0 * 1.1, 0.0, 0.0]]
    assert g.flags(0.0, g.disagreement(far, one)).tolist() == [True]
    assert bool(g.flags(np.nan, 0.0))                                     # NaN score
    assert not bool(g.flags(9.9, 0.0)) and bool(g.flags(10.1, 0.0))
    assert bool(g.flags(10.1, 0.0, threshold=11.0)) is False             # the override


def test_calibration_runs_set_the_disagreement_check():
    X, Y = _stack(1500, 0)
    base = fit_model(X, Y[:, :3], 2)
    Xc, Yc = _stack(600, 7)
    model, cv = fit_shape(base, X, Y, progress=False, landmarks=400, calibration=[(Xc, Yc)])
    g = model.guard
    Zc = model.standardize(Xc)
    svr, head = model.to_xyz(model.predict_standardized_mm(Zc)), model.shape.predict(Zc)[0]
    assert np.allclose(g.disagree_scale, np.std(svr - head[:, :3], axis=0))
    d = g.disagreement(svr, head)
    assert g.disagree_threshold == pytest.approx(1.5 * np.quantile(d, 0.99))
    assert cv['guard_disagree_threshold'] == g.disagree_threshold
    # without calibration runs the check is off
    model2, cv2 = fit_shape(base, X, Y, progress=False, landmarks=400)
    assert model2.guard.disagree_scale is None and 'guard_disagree_threshold' not in cv2


@pytest.mark.parametrize('change, words', [
    (lambda a, m: m.update(format_version=6),
     'format version 6, this build reads 1, 2, 3, 4 and 5'),
    (lambda a, m: a.__setitem__('shape_error_cov', a['shape_error_cov'][:3]),
     "'shape_error_cov' of shape"),
    (lambda a, m: a.__setitem__('shape_error_cov', a['shape_error_cov'] + np.triu(
        np.ones_like(a['shape_error_cov']), 1)), 'not a covariance'),
    (lambda a, m: a.__setitem__('shape_error_cov', -np.eye(len(a['shape_error_cov']))
                                + 0.5 * np.ones_like(a['shape_error_cov'])),
     'not a covariance'),
    (lambda a, m: m['guard'].update(disagree_scale=[1.0, 2.0], disagree_threshold=3.0),
     'guard: bad disagreement check'),
    (lambda a, m: m['guard'].update(disagree_scale=[1.0, -2.0, 1.0], disagree_threshold=3.0),
     'guard: bad disagreement check'),
    (lambda a, m: m['guard'].update(disagree_scale=[1.0, 2.0, 1.0],
                                    disagree_threshold=float('nan')),
     'guard: bad disagreement check'),
    (lambda a, m: m['guard'].update(disagree_scale=[1.0, 2.0, 1.0]),
     'guard: disagree_scale and disagree_threshold expected'),
    (lambda a, m: a.pop('shape_poi_blend'), "'shape_poi_blend' missing"),
    (lambda a, m: a.__setitem__('shape_poi_blend', np.array([0.5, 1.5, 0.0])),
     r'weights \[0.5, 1.5, 0.0\] must lie in \[0, 1\]'),
    (lambda a, m: a.pop('shape_weights'), "'shape_weights'"),
    (lambda a, m: a.__setitem__('shape_q90', -a['shape_q90']), 'interval factors'),
    (lambda a, m: m['shape'].pop('score_ref'), 'score_ref'),
    (lambda a, m: m['guard'].update(threshold=float('nan')), 'guard: bad values'),
    (lambda a, m: a.__setitem__('guard_reference', a['guard_reference'][:, :3]),
     'guard_reference'),
    (lambda a, m: a.pop('guard_whiten'), 'guard_whiten'),
    (lambda a, m: m['shape'].update(outputs='x'), 'outputs'),
])
def test_damaged_model_files_are_refused(trained, tmp_path, change, words):
    _, _, model, _ = trained
    path = model.save(tmp_path / 'm.npz')
    bad = _rewrite(path, tmp_path / 'bad.npz', change)
    with pytest.raises(ModelError, match=words):
        PositionModel.load(bad)


def test_cv_summary_reads_layers_and_lid_tilt():
    Y = np.zeros((10, 27))
    oof = Y.copy()
    oof[:, 3] = 3.0          # layer 0 centre off by 3 mm in x
    oof[:, 21 + 3] = 2.0     # the lid (layer 3) tilted 2 deg about x
    s = shape_cv_summary(oof, Y)
    assert s['layer_rmse_mm'] == pytest.approx([3.0, 0.0, 0.0, 0.0])
    assert s['lid_tilt_rmse_deg'] == pytest.approx(2.0)
    assert s['poi_rmse_mm'] == pytest.approx([0.0, 0.0, 0.0])


def test_the_error_moments_are_the_out_of_fold_errors_and_round_trip(trained, tmp_path):
    X, Y, model, _ = trained
    P = model.shape.error_cov
    n = model.shape.n_outputs
    assert P.shape == (n, n) and np.array_equal(P, P.T)
    assert (np.linalg.eigvalsh(P) > -1e-9).all()
    # the diagonal is the mean squared error: the intervals' scale, at the 90 % point
    rms = np.sqrt(np.diag(P))
    assert np.all((rms > 0.3 * model.shape.q90 / Z90) & (rms < 3.0 * model.shape.q90 / Z90))
    back = PositionModel.load(model.save(tmp_path / 'm.npz'))
    assert np.array_equal(back.shape.error_cov, P)

    def to_v4(arrays, meta):
        meta['format_version'] = 4
    old = PositionModel.load(_rewrite(tmp_path / 'm.npz', tmp_path / 'v4.npz', to_v4))
    assert old.shape.error_cov is None


def test_a_lid_measurement_moves_the_rings_as_their_errors_go_with_the_lids(trained):
    _, _, model, _ = trained
    head = replace(model.shape)
    n = head.n_outputs
    lid = layer_slice(head.n_layers - 1).start
    ring = layer_slice(head.n_layers - 2).start
    P = np.eye(n) * 0.01
    P[lid, lid] = 9.0                           # the lid's x error: sd 3 mm
    P[ring, ring] = 9.0 * 0.25 + 0.01           # the top ring's x error: half the lid's
    P[ring, lid] = P[lid, ring] = 9.0 * 0.5
    head.error_cov = P
    y = np.arange(n, dtype=np.float64)
    sd = head.q90 / Z90                         # an ordinary image: s = 1
    meas = y[lid:lid + 5] + np.array([4.0, 0.0, 0.0, 0.0, 0.0])
    out, out_sd = head.condition_on_lid(y, sd, meas, np.full(5, 0.01))
    assert out[lid] == pytest.approx(y[lid] + 4.0, abs=1e-3)
    assert out[ring] == pytest.approx(y[ring] + 2.0, abs=1e-2)
    assert np.array_equal(out[:3], y[:3]) and np.array_equal(out_sd[:3], sd[:3])
    others = np.setdiff1d(np.arange(3, n), [lid, ring])
    assert np.allclose(out[others], y[others], atol=1e-6)
    # an output the update does not reach keeps its calibrated interval; the lid's and the
    # ring's shrink by the update's variance ratio
    untouched = np.setdiff1d(others, np.arange(lid, lid + 5))       # not measured either
    assert np.allclose(out_sd[untouched], sd[untouched])
    assert out_sd[lid] == pytest.approx(sd[lid] * np.sqrt(0.01 ** 2 / 9.0), rel=0.05)
    assert out_sd[ring] == pytest.approx(sd[ring] * np.sqrt(0.01 / (9.0 * 0.25 + 0.01)),
                                         rel=0.1)
    # without the moments only the lid moves, to the variance-weighted mean
    head.error_cov = None
    out2, out2_sd = head.condition_on_lid(y, sd, meas, sd[lid:lid + 5])
    assert out2[lid] == pytest.approx(y[lid] + 2.0)
    assert np.array_equal(np.delete(out2, range(lid, lid + 5)), np.delete(y, range(lid, lid + 5)))
    assert out2_sd[lid] == pytest.approx(sd[lid] / np.sqrt(2.0))
