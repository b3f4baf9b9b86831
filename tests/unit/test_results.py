"""The results generator (``inflasense results``) on small inputs made here: the tables in order,
the stamp, the replaced file, and one error line for a missing or wrong input."""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from inflasense_bringup import results

EVAL = {
    'bag': 'bags/reproduce/seed1/lateral_test', 'undisturbed_s': 19.0, 'S': 3,
    'tof': {'samples': 2496, 'invalid': 0, 'z_rmse_mm': 4.6, 'z_rmse_mm_undisturbed': 1.01,
            'z_rmse_mm_disturbed': 5.83},
    'frames': 500, 'estimated': 500, 'missing': 0, 'no_ground_truth': 0,
    'rmse_mm': {'x': 0.6154, 'y': 0.724, 'z': 0.65},
    'max_error_mm': {'x': 2.8, 'y': 3.4, 'z': 2.5, 'norm': 4.4},
    'latency_ms': {'p50': 6.78, 'p99': 10.56, 'max': 14.5, 'n': 500},
    'rate_hz': 40.06, 'z_rmse_mm_undisturbed': 0.447, 'z_rmse_mm_disturbed': 0.748,
}
CONTROL = {
    'bag': 'bags/reproduce/control_20260101_120000', 'undisturbed_s': None,
    'control': {'z_rmse_camera_vs_mocap_mm': 0.571, 'z_bias_camera_vs_mocap_mm': -0.43,
                'n_steps': 7, 'n_steps_without_settled': 0, 'settled_rmse_mm': 0.585,
                'settled_rmse_camera_mm': 0.437,
                'max_settled_rmse_mm': 0.94, 'max_overshoot_mm': 1.08,
                'max_settling_time_s': 5.2, 'osc_p2p_50mm_mm': 0.344,
                'max_pressure_gauge_pa': 291.5, 'truth_topic': '/mocap/pose',
                'max_sim_pressure_gauge_pa': 295.8, 'figure': None},
    'frames': 1925, 'estimated': 1925, 'missing': 0, 'no_ground_truth': 2,
    'rmse_mm': {'x': 0.49, 'y': 0.42, 'z': 0.57},
    'latency_ms': {'p50': None, 'p99': None, 'max': None, 'n': 0},
}
TRAIN = """\
trained on 9000 pairs from 9000 images of 1 bag(s) (0 without ground truth within 10 ms, \
0 bad images)
  bags/reproduce/seed1/collect: 9000 images, 9000 pairs, 0 dropped, 0 bad
features 28.2 s; fit of 3 SVRs on 9000 samples 1.9 s (2.5 s CPU)
  x: eps 0.96 C 112.5 gamma 0.06, 650 support vectors
  y: eps 0.96 C 112.5 gamma 0.06, 777 support vectors
  z: eps 1 C 189 gamma 0.005, 546 support vectors
model (S=3) written to bags/reproduce/seed1/model.npz
total 30.2 s
"""
SEARCH_CSV = """\
axis,S,eps,C,gamma,n_samples,cv_rmse_mm,cv_rmse_std_mm,final,best
x,1,0.96,112.5,0.54,9000,7.8500,0.1,1,1
y,1,0.96,112.5,0.54,9000,9.7200,0.1,1,1
z,1,1.0,189.0,0.045,9000,1.4400,0.1,1,1
x,3,0.96,112.5,0.06,9000,0.2900,0.01,1,1
x,3,0.5,112.5,0.06,9000,0.3500,0.01,1,0
y,3,0.96,112.5,0.06,9000,0.3300,0.01,1,1
z,3,1.0,189.0,0.005,9000,0.3000,0.01,1,1
"""
BENCH = {
    'sections': {
        'features': {'features_ms': 2.7}, 'plant': {'real_time_factor': 350.0},
        'record': {'lost_total': 0, 'write_mb_per_s': 30.8},
        'graph': {'fps': 100.0}, 'sim_graph': {'camera_fps': 48.0, 'sim_skips': 0,
                                               'estimates_missing': 0},
        'render': {'error': 'RuntimeError: no display'},
    },
    'machine': {'cpus': 2, 'probe_ms_start': 2.13, 'probe_ms_end': 2.03,
                'probe_2core_ms_start': 2.4, 'probe_2core_ms_end': 2.5},
    'features_ms': 2.7, 'features_two_thread_ms': 1.85, 'reference_ms': 7.69,
    'features_equal': True, 'predict_ms': 0.026, 'train_s': 6.8,
    'graph': {'fps': 100.0, 'dropped': 0, 'latency_ms': {'p50': 3.78, 'p99': 5.43},
              'sent': 2000, 'estimated': 2000},
}


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    results.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture
def demo_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A directory laid out as scripts/demo and scripts/results leave it, as the cwd."""
    run = tmp_path / 'bags' / 'reproduce' / 'seed1'
    run.mkdir(parents=True)
    (run / 'eval.json').write_text(json.dumps(EVAL))
    (run / 'train.txt').write_text(TRAIN)
    (run / 'model_search_search.csv').write_text(SEARCH_CSV)
    out = tmp_path / 'bags' / 'reproduce'
    older = dict(CONTROL, control=dict(CONTROL['control'], z_rmse_camera_vs_mocap_mm=9.99))
    (out / 'control_20251231_090000.json').write_text(json.dumps(older))
    (out / 'control_20260101_120000.json').write_text(json.dumps(CONTROL))
    (out / 'bench.json').write_text(json.dumps(BENCH))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_defaults_write_the_tables_in_order_and_the_stamp(demo_dir: Path) -> None:
    assert results.main(_parse([])) == 0
    text = (demo_dir / 'docs' / 'results.md').read_text()
    heads = [ln for ln in text.splitlines() if ln.startswith('## ')]
    assert heads == ['## Against the paper', '## Training', '## Replay evaluation',
                     '## Beyond the paper', '## Closed loop', '## Speed']
    assert 'The model has no shape head' in text
    # the paper table, from inflasense_bringup.paper's side_by_side, as Markdown
    assert '| camera RMSE x (mm), lateral test | 2.77 | 0.62 |' in text
    assert '| ToF z RMSE laterally disturbed (mm) | 6.19 | 5.83 |' in text
    assert '| training frames / test frames | 9000 / 500 | 9000 / 500 |' in text
    # the newest control JSON, not the older one
    assert '| closed loop: z RMSE camera vs mocap (mm) | 1.01 | 0.57 |' in text
    assert '9.99' not in text
    # the grid search of the CSV: best rows only
    assert '| 3 | 54 | 0.29 | 0.33 | 0.30 |' in text
    assert '| 1 | 6 | 7.85 | 9.72 | 1.44 |' in text
    # training, closed loop, speed
    assert '| fit of 3 SVRs (s wall / s CPU) | 1.9 / 2.5 |' in text
    assert '| y | 0.96 | 112.5 | 0.06 | 777 |' in text
    assert '| oscillation at the 50 mm step, peak to peak (mm) | 0.34 | < 1.0 | yes |' in text
    assert '| steps without a settled sample | 0 | 0 | yes |' in text
    assert '| highest pressure, plant (gauge Pa) | 296 | < 400 | yes |' in text
    assert '| features, 640x480, one thread (ms) | 2.7 | <= 5 | yes |' in text
    assert '| speed-up over that reference | 2.85 | >= 2.5 | yes |' in text
    assert '| live sim graph: camera images per second kept | 48 | >= 50 | NO |' in text
    assert '- `render`: RuntimeError: no display' in text
    # the stamp: CPU model and count, the bench's probe, date, commit
    assert f'- machine: {results.cpu_model()}, {os.cpu_count()} CPU' in text
    assert '2.13 ms before the sections, 2.03 ms after' in text
    assert re.search(r'^- date: \d{4}-\d\d-\d\d \d\d:\d\d UTC$', text, re.M)
    assert '- commit: unknown (not a git checkout)' in text
    assert text.index('- commit:') < text.index('## Against the paper')


def test_beyond_the_paper_with_the_shape_head_and_the_fault_runs(demo_dir: Path) -> None:
    run = demo_dir / 'bags' / 'reproduce' / 'seed1'
    shape = {'shape': {'rmse_mm': [0.6, 1.3, 2.2, 3.5], 'tilt_rmse_deg': [1.0, 1.9, 2.7, 3.1]},
             'pose': {'rmse_mm': {'x': 2.49, 'y': 1.61, 'z': 2.47}, 'tilt_rmse_deg': 3.11},
             'uncertainty': {'coverage_90': {'x': 0.932, 'y': 0.88, 'z': 0.862}},
             'ood': {'false_alarm_rate': 0.0}}
    (run / 'eval.json').write_text(json.dumps({**EVAL, **shape}))
    fault = {'ood': {'fault': 'smear', 'fault_at_s': 10.0, 'detection_rate': 0.885,
                     'faulted_frames': 200, 'false_alarm_rate': 0.0},
             'pose': {'rmse_mm': {'x': 9.0, 'y': 8.0, 'z': 7.0}}}
    (run / 'fault_smear.json').write_text(json.dumps(fault))
    assert results.main(_parse([])) == 0
    text = (demo_dir / 'docs' / 'results.md').read_text()
    assert '| lid tilt RMSE (deg) | 3.11 | <= 1 |' in text
    assert '| layer centre 3-D RMSE, base up, the lid last (mm) | 0.60 / 1.30 / 2.20 / 3.50 |' \
        in text
    assert '| 90 % intervals holding the truth x / y / z | 93.2% / 88.0% / 86.2% | 85-95 % |' \
        in text
    assert '88.5% of 200; 0.00%; 9.00 / 8.00 / 7.00 | flagged; <= 1 % |' in text


def test_rerun_replaces_the_file(demo_dir: Path) -> None:
    out = demo_dir / 'docs' / 'results.md'
    out.parent.mkdir()
    out.write_text('stale figures\n')
    assert results.main(_parse([])) == 0
    text = out.read_text()
    assert 'stale' not in text and text.startswith('# Results\n')
    assert sorted(p.name for p in out.parent.iterdir()) == ['results.md']


def test_without_bench_and_search(demo_dir: Path) -> None:
    (demo_dir / 'bags/reproduce/seed1/model_search_search.csv').unlink()
    (demo_dir / 'bags/reproduce/bench.json').unlink()
    assert results.main(_parse(['--no-bench', '-o', 'r.md'])) == 0
    text = (demo_dir / 'r.md').read_text()
    assert '## Speed' not in text and 'Grid search' not in text and 'machine probe' not in text
    assert '## Closed loop' in text


@pytest.mark.parametrize('missing, command', [
    ('bags/reproduce/seed1/eval.json', 'scripts/demo'),
    ('bags/reproduce/seed1/train.txt', 'scripts/demo'),
    ('bags/reproduce/bench.json', 'inflasense bench'),
])
def test_a_missing_input_is_one_line_naming_it_and_its_command(
        demo_dir: Path, missing: str, command: str) -> None:
    (demo_dir / missing).unlink()
    with pytest.raises(results.ResultsError) as err:
        results.main(_parse([]))
    msg = str(err.value)
    assert '\n' not in msg and missing in msg and f'`{command}' in msg
    assert not (demo_dir / 'docs' / 'results.md').exists()


def test_no_control_json_names_the_pattern_and_the_demo(demo_dir: Path) -> None:
    for p in (demo_dir / 'bags/reproduce').glob('control_*.json'):
        p.unlink()
    with pytest.raises(results.ResultsError, match=r'control_<date>_<time>\.json.*scripts/demo'):
        results.main(_parse([]))


def test_named_inputs_that_are_missing_or_wrong(demo_dir: Path) -> None:
    with pytest.raises(results.ResultsError, match='nosuch.csv.*scripts/demo --search'):
        results.main(_parse(['--search-csv', 'nosuch.csv']))
    (demo_dir / 'garbage.json').write_text('{"control": ')
    with pytest.raises(results.ResultsError, match='garbage.json: not JSON'):
        results.main(_parse(['--control', 'garbage.json']))
    (demo_dir / 'eval_only.json').write_text(json.dumps(EVAL))
    with pytest.raises(results.ResultsError, match='eval_only.json: no "control" figures'):
        results.main(_parse(['--control', 'eval_only.json']))
    (demo_dir / 'notes.txt').write_text('nothing trained here\n')
    with pytest.raises(results.ResultsError, match='notes.txt: not the output of inflasense'):
        results.main(_parse(['--train', 'notes.txt']))


def test_the_verb_prints_one_line_and_exits_1(demo_dir: Path) -> None:
    (demo_dir / 'bags/reproduce/seed1/eval.json').unlink()
    run = subprocess.run([sys.executable, '-m', 'inflasense_bringup.cli', 'results'],
                         capture_output=True, text=True, timeout=120, cwd=demo_dir)
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and 'eval.json' in lines[0] and 'Traceback' not in run.stderr
    assert lines[0].startswith('inflasense results: error: ')


def test_commit_stamp_of_a_git_checkout(tmp_path: Path) -> None:
    def git(*a: str) -> None:
        subprocess.run(['git', '-c', 'user.name=t', '-c', 'user.email=t@t', *a], cwd=tmp_path,
                       check=True, capture_output=True)
    git('init', '-q')
    (tmp_path / 'f.txt').write_text('a\n')
    git('add', 'f.txt')
    git('commit', '-q', '-m', 'one')
    head = subprocess.run(['git', 'rev-parse', '--short=12', 'HEAD'], cwd=tmp_path, check=True,
                          capture_output=True, text=True).stdout.strip()
    assert results.git_commit(tmp_path) == head
    (tmp_path / '.gitignore').write_text('out/\n')
    git('add', '.gitignore')
    git('commit', '-q', '-m', 'two')
    head = subprocess.run(['git', 'rev-parse', '--short=12', 'HEAD'], cwd=tmp_path, check=True,
                          capture_output=True, text=True).stdout.strip()
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'figures.json').write_text('{}\n')      # ignored outputs: clean
    assert results.git_commit(tmp_path) == head
    (tmp_path / 'new_module.py').write_text('x = 1\n')          # a new source file: dirty
    assert results.git_commit(tmp_path) == head + '+dirty'
    (tmp_path / 'new_module.py').unlink()
    (tmp_path / 'f.txt').write_text('b\n')
    assert results.git_commit(tmp_path) == head + '+dirty'


def test_cpu_model_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / 'cpuinfo'
    info.write_text('processor\t: 0\nvendor_id\t: GenuineIntel\n'
                    'model name\t: Intel(R) Core(TM) i7-8550U CPU @ 1.80GHz\n')
    assert results.cpu_model(info) == 'Intel(R) Core(TM) i7-8550U CPU @ 1.80GHz'
    assert results.cpu_model(tmp_path / 'none')   # falls back to platform, never empty


def test_every_seed_reproduced_beside_the_run(demo_dir: Path) -> None:
    reproduce = demo_dir / 'bags' / 'reproduce'
    shape = {'shape': {'rmse_mm': [0.6, 1.3, 2.2, 3.5]},
             'pose': {'rmse_mm': {'x': 2.49, 'y': 1.61, 'z': 2.47}, 'tilt_rmse_deg': 3.11},
             'uncertainty': {'coverage_90': {'x': 0.932, 'y': 0.88, 'z': 0.862}},
             'ood': {'false_alarm_rate': 0.0}}
    out = demo_dir / 'docs' / 'results.md'
    (reproduce / 'seed1' / 'eval.json').write_text(json.dumps({**EVAL, **shape}))
    assert results.main(_parse([])) == 0
    assert '## Every seed reproduced' not in out.read_text()        # one seed: no table
    for name, tilt in (('seed10', 2.5), ('seed3', 2.67)):
        run = reproduce / name
        run.mkdir()
        (run / 'eval.json').write_text(json.dumps(
            {**EVAL, **shape, 'pose': {**shape['pose'], 'tilt_rmse_deg': tilt}}))
    (reproduce / 'seed3' / 'fault_smear.json').write_text(json.dumps(
        {'ood': {'detection_rate': 0.9}}))
    (reproduce / 'seed2').mkdir()                  # no evaluation: not a row
    assert results.main(_parse([])) == 0
    text = out.read_text()
    rows = [ln for ln in text.split('## Every seed reproduced')[1].split('##')[0].splitlines()
            if ln.startswith('| `seed')]
    assert [r.split('|')[1].strip() for r in rows] == ['`seed1`', '`seed3`', '`seed10`']
    assert '| 2.67 |' in rows[1] and '| smear 90% |' in rows[1] and '| n/a |' in rows[0]
    assert '93.2% / 88.0% / 86.2%' in rows[2]
    assert text.index('## Every seed reproduced') < text.index('## Closed loop')
    assert 'bags/reproduce/seed3/eval.json' in text.splitlines()[-1]     # among the inputs
