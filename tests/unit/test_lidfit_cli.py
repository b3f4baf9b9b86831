"""`inflasense lidfit`: the lid's dot fit on simulated frames, as a table or JSON."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli


def test_lidfit_prints_json_per_layout_and_band():
    r = run_cli('lidfit', '--frames', '40', '--every', '20', '--json', '--no-progress',
                timeout=240)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out['seed'] == 13 and out['min_matched'] >= 1
    assert out['fit_median_ms'] > 0
    rows = out['bands']
    assert [(b['layout'], b['above_mm']) for b in rows] == [
        (lay, z) for lay in ('paper', 'dense') for z in (0.0, 30.0, 40.0)]
    for b in rows:
        assert 0 <= b['accepted'] <= b['frames']
        assert b['frames'] == 2 or b['above_mm'] > 0
        # a band with no accepted fit has no fit figures (null, not NaN, in the JSON)
        if b['accepted'] == 0:
            assert b['tilt_rmse_deg'] is None and b['centre_rmse_mm'] == [None] * 3
    # the two frames of the dense lid fit to within a degree, the paper's lid does not fit
    dense = rows[3]
    assert dense['accepted'] == 2 and dense['tilt_rmse_deg'] < 1.0
    assert rows[0]['accepted'] == 0


def test_lidfit_table_and_bad_input():
    r = run_cli('lidfit', '--layout', 'dense', '--frames', '20', '--every', '10',
                '--no-progress', timeout=240)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith('dense')]
    assert len(lines) == 3 and 'seed 13' in r.stdout
    bad = run_cli('lidfit', '--every', '0', timeout=60)
    assert bad.returncode == 2 and 'must be >= 1' in bad.stderr
    assert 'Traceback' not in bad.stderr


@pytest.fixture(scope='module')
def dense_run(tmp_path_factory):
    """A small dense-lid training run, a lateral test run and a model with a shape head."""
    d = tmp_path_factory.mktemp('dense')
    for name, scenario, frames, seed in (('collect', 'collect', 800, 11),
                                         ('test', 'lateral', 60, 13)):
        r = run_cli('generate', '-o', str(d / name), '--scenario', scenario, '--frames',
                    str(frames), '--seed', str(seed), '--lid-layout', 'dense', '--workers', '1',
                    '--no-progress', timeout=600)
        assert r.returncode == 0, r.stderr
    r = run_cli('train', str(d / 'collect'), '-o', str(d / 'model.npz'), '--quiet',
                timeout=600)
    assert r.returncode == 0, r.stderr
    return d


def test_lidfit_of_a_bag_starts_from_the_shape_head(dense_run):
    r = run_cli('lidfit', '--bag', str(dense_run / 'test'), '--model',
                str(dense_run / 'model.npz'), '--every', '2', '--json', '--no-progress',
                timeout=600)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)['bands']
    assert [b['layout'] for b in rows] == ['dense'] * 3
    whole = rows[0]
    assert whole['frames'] == 30 and whole['accepted'] >= 10
    # the fits where accepted, the head elsewhere: a better tilt than the head's alone
    assert whole['with_start_tilt_rmse_deg'] < whole['start_tilt_rmse_deg']
    assert whole['tilt_rmse_deg'] < 1.0


def test_lidfit_of_a_bag_refuses_what_it_cannot_use(dense_run, tmp_path):
    r = run_cli('lidfit', '--bag', str(dense_run / 'test'), timeout=60)
    assert r.returncode == 1 and '--bag and --model go together' in r.stderr
    r = run_cli('lidfit', '--bag', str(tmp_path), '--model', str(dense_run / 'model.npz'),
                timeout=60)
    assert r.returncode == 1 and 'generate.json' in r.stderr
    assert 'Traceback' not in r.stderr
    r = run_cli('lidfit', '--bag', str(dense_run / 'test'), '--model',
                str(dense_run / 'model.npz'), '--layout', 'paper', '--seed', '4', timeout=60)
    assert r.returncode == 1 and '--layout, --seed: only without --bag' in r.stderr


def test_lidfit_of_a_bag_tracks_from_image_to_image(dense_run):
    r = run_cli('lidfit', '--bag', str(dense_run / 'test'), '--model',
                str(dense_run / 'model.npz'), '--every', '1', '--track', '--json',
                '--no-progress', timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    whole = out['bands'][0]
    assert out['track'] is True
    assert 1 <= whole['tracked'] <= whole['accepted'] <= whole['frames'] == 60
    assert whole['tilt_rmse_deg'] < 1.0
    assert whole['with_start_tilt_rmse_deg'] < whole['start_tilt_rmse_deg']


def _head_alone(bag, model_path):
    """The shape head's lid tilt RMSE (deg) and lid centre 3-D RMSE (mm) on every image of
    ``bag``, computed here as estimator_node computes the head's estimate."""
    from inflasense_bag.bagio import BagReader, deserialize
    from inflasense_common.images import image_to_array
    from inflasense_common.stamps import to_ns
    from inflasense_estimator.dataset import interpolate_truth, read_shape
    from inflasense_estimator.model import PositionModel
    from inflasense_estimator.shape import layer_slice, tilt_error_deg
    from inflasense_features.features import extract_features
    model = PositionModel.load(model_path)
    t_true, truth = read_shape(bag)[:2]
    n = model.shape.n_layers
    lid, true_lid = layer_slice(n - 1), slice(6 * (n - 1), 6 * n)   # /mocap/shape: 6 a layer
    tilt, centre = [], []
    with BagReader(bag) as reader:
        for m in reader.messages(['/camera/image_raw']):
            msg = deserialize(m.data, m.msgtype)
            true, ok = interpolate_truth(t_true, truth, np.array([to_ns(msg.header.stamp)]))
            vec = extract_features(image_to_array(msg), model.S).astype(np.float32)
            y = model.estimate(model.standardize(vec.astype(np.float64)[None])).shape[0]
            assert ok[0]
            tilt.append(tilt_error_deg(y[lid][3:], true[0][true_lid][3:])[0])
            centre.append(np.linalg.norm(y[lid][:3] - true[0][true_lid][:3]))
    return float(np.sqrt(np.mean(np.square(tilt)))), float(np.sqrt(np.mean(np.square(centre))))


def test_evaluate_with_the_lid_pattern_fits_the_lid_in_the_node_graph(dense_run, tmp_path):
    """The replay through features_node and estimator_node (processes) with the lid fit: every
    frame estimated, the lid's tilt and centre better than the shape head's alone, the point of
    interest the head's."""
    out = tmp_path / 'fit.json'
    r = run_cli('evaluate', str(dense_run / 'test'), '--model', str(dense_run / 'model.npz'),
                '--json', str(out), '--lid-pattern', str(dense_run / 'test' / 'lid_pattern.yaml'),
                timeout=600)
    assert r.returncode == 0, r.stderr
    fit = json.loads(out.read_text())
    assert fit['estimated'] == fit['frames'] == 60
    assert fit['lid_pattern'].endswith('lid_pattern.yaml')
    head_tilt, head_centre = _head_alone(dense_run / 'test', dense_run / 'model.npz')
    assert fit['pose']['tilt_rmse_deg'] < 0.8 * head_tilt
    assert fit['shape']['rmse_mm'][-1] < head_centre


def test_evaluate_refuses_a_bad_lid_pattern_in_one_line(dense_run, tmp_path):
    (tmp_path / 'lid.yaml').write_text('format: something else\n')
    r = run_cli('evaluate', str(dense_run / 'test'), '--model', str(dense_run / 'model.npz'),
                '--lid-pattern', str(tmp_path / 'lid.yaml'), timeout=120)
    assert r.returncode != 0 and 'not a lid pattern file' in r.stderr
    assert 'Traceback' not in r.stderr and 'waiting for' not in r.stderr
    r = run_cli('evaluate', str(dense_run / 'test'), '--lid-pattern',
                str(dense_run / 'test' / 'lid_pattern.yaml'), timeout=120)
    assert r.returncode != 0 and '--lid-pattern goes with --model' in r.stderr
