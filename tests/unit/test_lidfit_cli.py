"""`inflasense lidfit`: the lid's dot fit on simulated frames, as a table or JSON."""
from __future__ import annotations

import json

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
