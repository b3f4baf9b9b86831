"""Evaluation figures from matched arrays, the bag's scenario span and the printed table."""
from __future__ import annotations

import json

import numpy as np
import yaml
from helpers.pipeline_bags import write_synthetic_bag

from inflasense_analysis import evaluation as ev
from inflasense_bag.series import read_series
from inflasense_estimator.dataset import IMAGE_TOPIC

NS = 1_000_000_000


def test_summary_reports_missing_frames_and_splits(tmp_path):
    t = (np.arange(10) * NS // 10).astype(np.int64)
    truth = np.zeros((10, 3))
    est = np.zeros((10, 3))
    est[:, 2] = [1, -1, 1, -1, 1, 3, -3, 3, -3, 3]
    est[4] = np.nan                     # no estimate for frame 4
    cam = ev.CameraEval(t, est, truth, np.array([1.0, 2.0, 3.0]), duration_s=2.0)
    s = cam.summary(0, split_s=0.45)
    assert (s['frames'], s['estimated'], s['missing']) == (10, 9, 1)
    assert s['rmse_mm']['z'] == np.sqrt((4 * 1 + 5 * 9) / 9)
    assert s['max_error_mm']['z'] == 3.0 and s['max_error_mm']['norm'] == 3.0
    assert s['z_rmse_mm_undisturbed'] == 1.0 and s['z_rmse_mm_disturbed'] == 3.0
    assert s['latency_ms']['p50'] == 2.0 and s['rate_hz'] == 4.5
    text = ev.format_table({'bag': 'b', 'camera': s, 'undisturbed_s': 0.45})
    assert 'missing 1' in text and 'WARNING: 1 of 10 frames got no estimate' in text
    assert 'p50 2.00 ms, p99' in text and '(3 estimates)' in text
    # a control recording's estimates carry no receipt times: say so, not "nan ms"
    rec = ev.CameraEval(t, est, truth, np.array([]), duration_s=2.0).summary(0)
    text = ev.format_table({'bag': 'b', 'camera': rec})
    assert 'latency image -> estimate: not measured' in text and 'nan' not in text
    ev.write_json(tmp_path / 'r.json', ev.flatten_for_json({'bag': 'b', 'camera': s}))
    back = json.loads((tmp_path / 'r.json').read_text())
    assert back['frames'] == 10 and back['estimated'] == 9 and set(back['rmse_mm']) == set('xyz')


def test_camera_eval_matches_by_stamp(tmp_path):
    bag = write_synthetic_bag(tmp_path / 'b', 20, seed=5)
    stamps = read_series(bag, {IMAGE_TOPIC: lambda m: ()})[IMAGE_TOPIC].t_ns
    assert stamps.size == 20
    truth_t, truth_p = ev.read_truth(bag)
    pos, _ = ev.interpolate_truth(truth_t, truth_p, stamps)
    est = {int(t): p + 0.001 for t, p in zip(stamps[:-1], pos[:-1], strict=True)}  # +1 mm
    cam = ev.camera_eval(bag, stamps, est, np.zeros(0))
    s = cam.summary(int(stamps[0]))
    assert s['missing'] == 1
    assert all(abs(s['rmse_mm'][a] - 1.0) < 1e-6 for a in 'xyz')


def test_undisturbed_span_from_metadata(tmp_path):
    bag = write_synthetic_bag(tmp_path / 'b', 3)
    assert ev.undisturbed_span_s(bag) is None
    meta_path = bag / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    meta['rosbag2_bagfile_information']['custom_data'] = {'inflasense.scenario': 'lateral'}
    meta_path.write_text(yaml.safe_dump(meta))
    assert ev.undisturbed_span_s(bag) == 19.0
    meta['rosbag2_bagfile_information']['custom_data']['inflasense.undisturbed_s'] = '12.5'
    meta_path.write_text(yaml.safe_dump(meta))
    assert ev.undisturbed_span_s(bag) == 12.5
    # what `inflasense generate` writes beside a bag
    other = write_synthetic_bag(tmp_path / 'g', 3)
    (other / 'generate.json').write_text(json.dumps({'scenario': 'lateral',
                                                     'undisturbed_until_s': 17.0}))
    assert ev.undisturbed_span_s(other) == 17.0


def test_errors_split_at_20mm_and_binned_by_true_elongation():
    t = (np.arange(6) * NS // 10).astype(np.int64)
    truth = np.array([[0, 0, 12.0], [0, 0, 15.0], [0, 0, 25.0], [0, 0, 28.0], [0, 0, 61.0],
                      [0, 0, np.nan]])
    est = truth.copy()
    est[:, 0] = [3.0, -3.0, 1.0, -1.0, 2.0, 0.0]
    est[5] = [0.0, 0.0, 50.0]
    by = ev.CameraEval(t, est, truth, np.array([])).by_elongation()
    assert by['below_20mm'] == {'frames': 2, 'x': 3.0, 'y': 0.0, 'z': 0.0}
    assert by['from_20mm']['frames'] == 3                 # the frame without truth: neither
    assert by['from_20mm']['x'] == np.sqrt((1 + 1 + 4) / 3)
    bins = {(b['from_mm'], b['to_mm']): b for b in by['bins']}
    assert bins[(10.0, 20.0)]['frames'] == 2 and bins[(20.0, 30.0)]['x'] == 1.0
    assert bins[(60.0, 70.0)]['x'] == 2.0 and bins[(30.0, 40.0)]['frames'] == 0
    summary = ev.CameraEval(t, est, truth, np.array([])).summary(0)
    assert summary['by_elongation'] == by
