"""Pairing images with ground truth, training from bags, the grid search and the train verb."""
from __future__ import annotations

import csv

import numpy as np
import pytest
from conftest import run_cli
from helpers.pipeline_bags import write_synthetic_bag

from inflasense_bag.bagio import MissingTopicError
from inflasense_estimator.dataset import interpolate_truth, load_dataset
from inflasense_estimator.model import PositionModel
from inflasense_estimator.train import search, train

MS = 1_000_000


def test_interpolation_between_neighbours_and_the_10_ms_rule():
    t = np.array([0, 5, 10, 40, 45], dtype=np.int64) * MS
    p = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0], [40, 0, 0], [45, 0, 0]], float)
    q = np.array([0, 2, 5, 7, 25, 42, 45, 50, -1], dtype=np.int64) * MS
    pos, ok = interpolate_truth(t, p, q)
    assert ok.tolist() == [True, True, True, True, False, True, True, False, False]
    assert np.allclose(pos[ok, 0], [0, 2, 5, 7, 42, 45])
    assert np.isnan(pos[~ok]).all()
    # a gap of 30 ms: 12 ms from one side is too far even if the other is close
    _, ok2 = interpolate_truth(t, p, np.array([12 * MS, 38 * MS]))
    assert not ok2.any()
    nan_p = p.copy()
    nan_p[1] = np.nan
    _, ok3 = interpolate_truth(t, nan_p, np.array([3 * MS]))
    assert not ok3[0]


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('bags')
    return (write_synthetic_bag(d / 'train', 400, seed=1),
            write_synthetic_bag(d / 'test', 60, seed=2))


def test_dataset_pairs_images_and_counts_drops(tmp_path, bags):
    ds = load_dataset([bags[0]], sizes=(2, 3), workers=1, progress=False)
    assert ds.n == 400 and ds.dropped == 0 and ds.images == 400
    assert ds.features[2].shape == (400, 24) and ds.features[3].shape == (400, 54)
    assert 15.0 < ds.y_mm[:, 2].min() < ds.y_mm[:, 2].max() < 65.0
    # images after the end of the ground truth are dropped and counted (frames at 0.01 + k/10 s)
    write_synthetic_bag(tmp_path / 'late', 30, seed=3, truth_until_s=2.0)
    ds2 = load_dataset([tmp_path / 'late'], workers=2, progress=False)
    assert (ds2.n, ds2.dropped, ds2.images) == (20, 10, 30)
    assert ds2.per_bag[0]['dropped'] == 10


def test_bag_without_ground_truth_or_images_names_its_topics(tmp_path):
    write_synthetic_bag(tmp_path / 'notruth', 5, truth=False)
    with pytest.raises(MissingTopicError) as err:
        load_dataset([tmp_path / 'notruth'], progress=False)
    assert '/mocap/pose' in str(err.value) and '/camera/image_raw (Image, 5)' in str(err.value)
    write_synthetic_bag(tmp_path / 'noimg', 5, images=False)
    with pytest.raises(MissingTopicError, match='/camera/image_raw.*the bag has.*/mocap/pose'):
        load_dataset([tmp_path / 'noimg'], progress=False)


def test_train_then_model_predicts_held_out_bag(tmp_path, bags):
    rep = train([bags[0]], tmp_path / 'm.npz', S=3, workers=2, progress=False)
    assert rep.model_path.exists() and 'trained on 400 pairs' in rep.text()
    model = PositionModel.load(tmp_path / 'm.npz', S=3)
    assert model.meta['bags'] == [str(bags[0])] and model.meta['pairs'] == 400
    test = load_dataset([bags[1]], sizes=(3,), workers=1, progress=False)
    err = model.predict_mm(test.features[3]) - test.y_mm
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    # clearly better than predicting the mean (z, the big motion, much better)
    assert (rmse < 0.8 * test.y_mm.std(axis=0)).all(), rmse
    assert rmse[2] < 0.3 * test.y_mm[:, 2].std(), rmse
    with pytest.raises(FileExistsError):
        train([bags[0]], tmp_path / 'm.npz', progress=False)


def test_search_scores_every_size_and_picks_the_best(bags):
    ds = load_dataset([bags[0]], sizes=(1, 2), workers=1, progress=False)
    res = search(ds, (1, 2), folds=3, n_jobs=2, progress=False,
                 eps_mult=(1.0,), C_mult=(0.33, 1.0), gamma_mult=(0.33, 1.0, 3.0))
    assert set(res.best) == {1, 2} and all(set(b) == {'x', 'y', 'z'} for b in res.best.values())
    for s, per_axis in res.best.items():
        for a, row in per_axis.items():
            finals = [r for r in res.rows if r.S == s and r.axis == a and r.final]
            assert row.rmse_mm == min(r.rmse_mm for r in finals)
            assert 0.9 * ds.n <= row.n_samples <= ds.n
    assert res.best_S() in (1, 2) and 'best S =' in res.table()


def test_train_verb_with_search_writes_table(tmp_path, bags):
    out = tmp_path / 'ms.npz'
    proc = run_cli('train', str(bags[0]), '-o', str(out), '--search', '--quiet', timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert 'best S =' in proc.stdout and 'trained on 400 pairs' in proc.stdout
    rows = list(csv.DictReader(open(tmp_path / 'ms_search.csv')))
    assert {int(r['S']) for r in rows} == {1, 2, 3, 4}
    assert sum(int(r['best']) for r in rows) == 12
    model = PositionModel.load(out)
    assert model.S in (1, 2, 3, 4) and set(model.meta['cv_rmse_mm']) == {'x', 'y', 'z'}


def test_train_verb_bad_input_one_line(tmp_path):
    proc = run_cli('train', str(tmp_path / 'nobag'), '-o', str(tmp_path / 'm.npz'))
    assert proc.returncode == 1 and 'Traceback' not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and 'nobag' in proc.stderr


def test_feature_cache_is_reused_and_keyed_on_the_bag(tmp_path, bags, monkeypatch):
    import inflasense_estimator.dataset as dataset
    cache = tmp_path / 'cache'
    first = load_dataset([bags[1]], sizes=(3,), workers=1, progress=False, cache_dir=cache)
    files = list(cache.glob('*.npz'))
    assert len(files) == 1

    def no_features(*a, **k):
        raise AssertionError('features recomputed despite the cache')
    monkeypatch.setattr(dataset, 'image_features', no_features)
    again = load_dataset([bags[1]], sizes=(1, 4), workers=1, progress=False, cache_dir=cache)
    assert again.n == first.n and again.features[4].shape == (first.n, 96)
    monkeypatch.undo()
    both = load_dataset([bags[1]], sizes=(3,), workers=1, progress=False)
    assert np.array_equal(both.features[3], first.features[3])
    other = write_synthetic_bag(tmp_path / 'other', 10, seed=9)
    load_dataset([other], sizes=(3,), workers=1, progress=False, cache_dir=cache)
    assert len(list(cache.glob('*.npz'))) == 2


@pytest.fixture(scope='module')
def shape_bags(tmp_path_factory):
    """Two small generated runs of the simulator (they hold /mocap/shape)."""
    from inflasense_sim.dataset import GenerateSpec, generate
    d = tmp_path_factory.mktemp('shape_bags')
    out = []
    for name, scenario, seed in (('collect', 'collect', 31), ('cal', 'lateral', 32)):
        generate(d / name, GenerateSpec(scenario, 120, seed), workers=0, progress=False)
        out.append(d / name)
    return out


def test_dataset_pairs_every_layer_with_the_simulator_truth(shape_bags):
    from inflasense_bag.bagio import BagReader, deserialize
    from inflasense_estimator.dataset import load_dataset
    from inflasense_estimator.shape import rotvec_deg_to_quat
    from inflasense_sim.state import N_BELLOWS, SimState
    ds = load_dataset([shape_bags[0]], (3,), workers=1, progress=False)
    assert ds.shape is not None and ds.shape.shape == (ds.n, 6 * N_BELLOWS)
    truth = {}
    with BagReader(shape_bags[0]) as bag:
        for m in bag.messages(['/sim/state']):
            for st in SimState.batch_from_array(deserialize(m.data, m.msgtype).data):
                truth[st.t_ns] = st
    for k in range(0, ds.n, 17):
        st = truth[int(ds.stamps_ns[k])]
        for i, lay in enumerate(st.layers):
            got = ds.shape[k, 6 * i:6 * i + 6]
            # the centre within the mocap's error (0.15 mm mean absolute, a few sigma)
            assert np.allclose(got[:3], np.array([lay.x, lay.y, lay.z]) * 1000.0, atol=1.0)
        lid_q = rotvec_deg_to_quat(ds.shape[k, 6 * 3 + 3:6 * 3 + 6])[0]
        assert abs(abs(np.dot(lid_q, st.quat)) - 1.0) < 1e-4     # the lid carries the twist


def test_train_with_calibration_gives_the_shape_head_and_the_guard(tmp_path, shape_bags):
    from inflasense_estimator.model import PositionModel
    from inflasense_estimator.train import train
    rep = train([shape_bags[0]], tmp_path / 'm.npz', progress=False,
                calibration=[shape_bags[1]])
    m = PositionModel.load(tmp_path / 'm.npz')
    assert m.shape is not None and m.guard is not None
    iv = rep.shape_cv['intervals']
    assert iv['calibration_samples'] > 0 and len(iv['q90_calibration']) == 27
    assert np.allclose(m.shape.q90, np.maximum(iv['q90_calibration'], 1e-3))
    assert iv['source'] == 'calibration runs' and len(iv['q90_oof']) == 27
    # the error moments the lid fit's update uses: the calibration run's
    assert m.shape.error_cov.shape == (27, 27)
    assert np.array_equal(m.shape.error_cov, m.shape.error_cov.T)
    assert 'shape head and guard' in rep.text()
    # the calibration run also sets the SVRs' weights in the pose's point of interest
    assert m.shape.poi_blend.tolist() == rep.shape_cv['poi_blend']['weights']
    assert 'point of interest: the SVRs weigh' in rep.text()
    no = train([shape_bags[0]], tmp_path / 'n.npz', progress=False, shape=False)
    assert no.model.shape is None and 'no /mocap/shape' not in no.text()


def test_an_occluded_layer_is_left_out_of_the_shape_and_not_of_the_svrs(tmp_path):
    """A Vicon ring without a pose (NaN) costs that image its shape truth only."""
    from geometry_msgs.msg import Pose, PoseArray
    from helpers.pipeline_bags import NS

    from inflasense_bag.bagio import BagWriter
    from inflasense_common.stamps import fill_stamp
    from inflasense_estimator.dataset import read_shape
    bag = write_synthetic_bag(tmp_path / 'b', 30, seed=3)
    t0 = 1_700_000_000 * NS
    with BagWriter(tmp_path / 'shape') as w:
        w.add_topic('/mocap/shape', 'geometry_msgs/msg/PoseArray')
        for k in range(int(3.1 / 0.005)):
            t = t0 + k * 5_000_000
            msg = PoseArray()
            fill_stamp(msg.header.stamp, t)
            for i in range(4):
                p = Pose()
                p.position.z = 0.01 * (i + 1)
                p.orientation.w = 1.0
                if i == 2 and 1.0 <= k * 0.005 < 1.5:     # ring 2 occluded for 0.5 s
                    p.position.x = p.orientation.w = float('nan')
                msg.poses.append(p)
            w.write_msg('/mocap/shape', t, msg)
    # the same bag with its /mocap/shape: copy the synthetic bag's topics in
    from inflasense_bag.bagio import BagReader
    merged = tmp_path / 'merged'
    with BagWriter(merged) as w, BagReader(bag) as a, BagReader(tmp_path / 'shape') as b:
        for topic, (msgtype, _n) in {**a.topics, **b.topics}.items():
            w.add_topic(topic, msgtype)
        for m in sorted([*a.messages(), *b.messages()], key=lambda m: m.t_ns):
            w.write(m.topic, m.t_ns, m.data)
    t, v = read_shape(merged)
    assert np.isnan(v[:, 12:18]).any() and np.isfinite(v[:, 18:]).all()
    ds = load_dataset([merged], (3,), workers=1, progress=False)
    plain = load_dataset([bag], (3,), workers=1, progress=False)
    assert ds.n == plain.n                                   # the SVRs keep every image
    lost = ~np.isfinite(ds.shape).all(axis=1)
    assert 3 <= lost.sum() <= 7                              # 0.5 s of 10 Hz images
