"""The nuisance ablation: its share arithmetic, and a small run through the CLI."""
from __future__ import annotations

import json

import pytest
from conftest import run_cli

from inflasense_bringup.ablation import shares, table


def test_shares_are_the_part_of_the_added_variance_each_removal_takes_away():
    res = [{'variant': 'all', 'rmse_mm': {'x': 3.0, 'y': 2.0, 'z': 2.0}},
           {'variant': 'none', 'rmse_mm': {'x': 1.0, 'y': 1.0, 'z': 2.0}},
           {'variant': '-folds', 'rmse_mm': {'x': 2.0, 'y': 2.0, 'z': 1.5}}]
    sh = shares(res)
    assert sh == {'folds': {'x': pytest.approx(62.5), 'y': 0.0, 'z': None}}
    text = table(res)
    assert '-folds' in text and '62 / 0 / -' in text
    assert shares(res[:1]) == {}


def test_a_small_ablation_prints_its_table_and_writes_its_json(tmp_path):
    out = tmp_path / 'abl'
    r = run_cli('ablation', '-o', str(out), '--frames', '60', '--test-frames', '50',
                '--only', 'all,none,-led', '--no-progress', '--markdown',
                str(tmp_path / 'abl.md'), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads((out / 'ablation.json').read_text())
    names = [v['variant'] for v in data['results']]
    assert names == ['all', 'none', '-led']
    for v in data['results']:
        assert v['train_pairs'] == 60 and v['test_pairs'] == 50
        assert all(0.0 < v['rmse_mm'][ax] < 100.0 for ax in 'xyz')
    assert set(data['shares_pct']) == {'led'}
    assert 'variant' in r.stdout and '-led' in r.stdout
    doc = (tmp_path / 'abl.md').read_text()
    assert doc.startswith('# Nuisance ablation') and '- commit: ' in doc
    assert '`inflasense ablation -o ' in doc and '| -led |' in doc
    # the bags are removed, the figures kept
    assert not (out / 'all' / 'collect').exists()
    bad = run_cli('ablation', '-o', str(out), '--only', 'dust')
    assert bad.returncode == 1 and bad.stderr.strip().splitlines()[-1].startswith(
        'inflasense ablation: error: unknown variant(s) dust')
