"""The shape, pose, interval and guard figures of an evaluation, from known arrays."""
from __future__ import annotations

import json

import numpy as np
import pytest

from inflasense_analysis.evaluation import Z90, ShapeEval, fault_of
from inflasense_analysis.paper import beyond_the_paper


def _eval(n: int = 1000, seed: int = 0) -> ShapeEval:
    rng = np.random.default_rng(seed)
    true = np.zeros((n, 4, 6))
    true[:, :, 2] = [10.0, 20.0, 30.0, 40.0]
    est = true.copy()
    est[:, 1, 0] += 3.0                  # layer 1 off by 3 mm in x
    est[:, 3, 3] += 2.0                  # the lid tilted 2 deg about x
    poi = np.c_[np.zeros(n), np.zeros(n), np.full(n, 45.0)]
    std = np.full((n, 3), 1.0)
    err = rng.normal(0.0, 1.0, (n, 3)) * [1.0, 0.5, 2.0]     # x right, y too wide, z too narrow
    quality = np.c_[np.ones(n), np.full(n, 5.0), np.zeros(n)]
    faulted = np.zeros(n, bool)
    cut = n * 6 // 10
    faulted[cut:] = True
    quality[cut:, 2] = 1.0               # every faulted frame flagged ...
    quality[-1, 2] = np.nan              # ... but one without a quality message
    quality[:cut:100, 2] = 1.0           # and 1 % false alarms among the ordinary frames
    return ShapeEval(np.arange(n) * 10**8, est, true, poi + err, std,
                     np.zeros((n, 3)), poi, np.c_[np.zeros(n), np.full(n, 1.0), np.zeros(n)],
                     quality, faulted, 'smear', 60.0)


def test_summary_figures():
    s = _eval().summary()
    assert s['shape']['rmse_mm'] == pytest.approx([0.0, 3.0, 0.0, 0.0])
    assert s['shape']['tilt_rmse_deg'] == pytest.approx([0.0, 0.0, 0.0, 2.0])
    assert s['pose']['tilt_rmse_deg'] == pytest.approx(1.0)       # the true lid: 1 deg about y
    cov = s['uncertainty']['coverage_90']
    assert cov['x'] == pytest.approx(0.90, abs=0.03)
    assert cov['y'] > 0.99 and cov['z'] < 0.65
    ood = s['ood']
    assert ood['ordinary_frames'] == 600 and ood['faulted_frames'] == 399
    assert ood['false_alarm_rate'] == pytest.approx(0.01)
    assert ood['detection_rate'] == 1.0 and ood['fault'] == 'smear'
    text = beyond_the_paper(s, {'fault_smear': s})
    assert 'lid tilt RMSE' in text and 'fault smear: guard flagged 100.0%' in text


def test_the_interval_is_1_645_sigma():
    e = _eval(n=20)
    e.pose_est[:] = e.poi_true
    e.pose_est[:, 0] += Z90 * 0.999                   # just inside
    e.pose_est[:, 1] += Z90 * 1.001                   # just outside
    cov = e.summary()['uncertainty']['coverage_90']
    assert cov['x'] == 1.0 and cov['y'] == 0.0


def test_fault_of_reads_generate_json(tmp_path):
    assert fault_of(tmp_path) == ('', None)
    (tmp_path / 'generate.json').write_text(json.dumps({'fault': 'overpush', 'fault_at_s': 10}))
    assert fault_of(tmp_path) == ('overpush', 10.0)
    (tmp_path / 'generate.json').write_text(json.dumps({'fault': '', 'fault_at_s': 0.0}))
    assert fault_of(tmp_path) == ('', None)
