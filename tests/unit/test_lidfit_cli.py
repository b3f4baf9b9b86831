"""`inflasense lidfit`: the lid's dot fit on simulated frames, as a table or JSON."""
from __future__ import annotations

import json

from conftest import run_cli


def test_lidfit_prints_json_per_layout_and_band():
    r = run_cli('lidfit', '--frames', '40', '--every', '20', '--json', '--no-progress',
                timeout=240)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out['seed'] == 13 and out['min_matched'] >= 1
    rows = out['bands']
    assert [(b['layout'], b['above_mm']) for b in rows] == [
        (lay, z) for lay in ('paper', 'dense') for z in (0.0, 30.0, 40.0)]
    for b in rows:
        assert 0 <= b['accepted'] <= b['frames']
        assert b['frames'] == 2 or b['above_mm'] > 0
        # a band with no accepted fit has no fit figures (null, not NaN, in the JSON)
        if b['accepted'] == 0:
            assert b['tilt_rmse_deg'] is None and b['centre_rmse_mm'] == [None] * 3


def test_lidfit_table_and_bad_input():
    r = run_cli('lidfit', '--layout', 'dense', '--frames', '20', '--every', '10',
                '--no-progress', timeout=240)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith('dense')]
    assert len(lines) == 3 and 'seed 13' in r.stdout
    bad = run_cli('lidfit', '--every', '0', timeout=60)
    assert bad.returncode == 2 and 'must be >= 1' in bad.stderr
    assert 'Traceback' not in bad.stderr
