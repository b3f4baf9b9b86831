"""`inflasense evaluate` end to end: a bag replayed through real nodes, figures and files."""
from __future__ import annotations

import json

import pytest
from conftest import run_cli
from helpers.pipeline_bags import write_synthetic_bag

from inflasense_estimator.train import train


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp('eval')
    train_bag = write_synthetic_bag(d / 'train', 300, seed=1)
    test_bag = write_synthetic_bag(d / 'test', 80, seed=2, tof_tilt_after_s=4.0)
    model = train([train_bag], d / 'm.npz', progress=False).model_path
    return d, test_bag, model


def test_evaluate_reports_every_frame_and_writes_json_and_plots(setup):
    d, bag, model = setup
    cal = d / 'cal.json'
    assert run_cli('tof', 'calibrate', str(bag), '-o', str(cal), '--until', '4').returncode == 0
    out = d / 'r.json'
    proc = run_cli('evaluate', str(bag), '--model', str(model), '--rate', '4', '--json',
                   str(out), '--report', str(d / 'rep'), '--tof-calibration', str(cal),
                   '--undisturbed', '4', timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = json.loads(out.read_text())
    assert res['frames'] == 80 and res['estimated'] == 80 and res['missing'] == 0
    assert all(0 < res['rmse_mm'][a] < 6 for a in 'xyz'), res['rmse_mm']
    assert 0 < res['latency_ms']['p50'] <= res['latency_ms']['p99'] < 1000
    assert res['tof']['z_rmse_mm_disturbed'] > res['tof']['z_rmse_mm_undisturbed']
    assert 'camera RMSE (mm)' in proc.stdout and 'ToF' in proc.stdout
    for f in ('estimate_vs_truth.png', 'error_distribution.png', 'error_vs_elongation.png',
              'tof_vs_camera.png'):
        assert (d / 'rep' / f).stat().st_size > 1000


def test_evaluate_bad_inputs_one_line(setup, tmp_path):
    d, bag, model = setup
    for args, words in (
            (['--model', str(tmp_path / 'none.npz')], 'no such model file'),
            ([], '--model is required'),
            (['--model', str(model), '--tof-calibration', str(tmp_path / 'c.json')],
             'no such calibration')):
        proc = run_cli('evaluate', str(bag), *args, timeout=60)
        assert proc.returncode == 1 and words in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
    noimg = write_synthetic_bag(tmp_path / 'noimg', 5, images=False)
    proc = run_cli('evaluate', str(noimg), '--model', str(model), timeout=60)
    assert proc.returncode == 1 and '/camera/image_raw' in proc.stderr
    assert '/tof/range' in proc.stderr          # names what the bag has
