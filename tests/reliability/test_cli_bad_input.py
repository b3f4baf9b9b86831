"""Bad input at every verb of the ``inflasense`` command: a non-zero exit, one line on stderr
(or argparse's short usage message) that names what is wrong, and never a traceback.

The bad files are made once per module: a truncated and a garbage .mcap, a .db3 that is not
SQLite, a bag directory without its metadata.yaml, metadata.yaml of garbage YAML, a model file
of random bytes and a model trained for another S, a params file with a YAML error.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES, ROOT

TALKER_MCAP = FIXTURES / 'talker_mcap'
TALKER_DB3 = FIXTURES / 'talker_sqlite3'


@pytest.fixture(scope='module')
def bad(tmp_path_factory) -> dict[str, Path]:
    """Every bad file of the table, by name."""
    d = tmp_path_factory.mktemp('bad')
    out: dict[str, Path] = {}
    rng = np.random.default_rng(8)
    raw = (TALKER_MCAP / 'talker.mcap').read_bytes()

    trunc = d / 'truncated'
    trunc.mkdir()
    shutil.copy(TALKER_MCAP / 'metadata.yaml', trunc / 'metadata.yaml')
    (trunc / 'talker.mcap').write_bytes(raw[:len(raw) // 3])
    out['truncated_bag'] = trunc
    out['truncated_mcap'] = trunc / 'talker.mcap'

    garbage = d / 'garbage.mcap'
    garbage.write_bytes(rng.bytes(4096))
    out['garbage_mcap'] = garbage
    g_db3 = d / 'garbage.db3'
    g_db3.write_bytes(rng.bytes(4096))
    out['garbage_db3'] = g_db3

    nometa = d / 'nometa'
    nometa.mkdir()
    shutil.copy(TALKER_MCAP / 'talker.mcap', nometa / 'talker.mcap')
    out['no_metadata'] = nometa

    badmeta = d / 'badmeta'
    badmeta.mkdir()
    shutil.copy(TALKER_MCAP / 'talker.mcap', badmeta / 'talker.mcap')
    (badmeta / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n  : : :\n')
    out['garbage_metadata'] = badmeta

    empty_dir = d / 'empty_dir'
    empty_dir.mkdir()
    out['empty_dir'] = empty_dir

    model = d / 'model.npz'
    model.write_bytes(rng.bytes(2048))
    out['garbage_model'] = model
    pickle_model = d / 'pickle.npz'
    np.savez(pickle_model, payload=np.array([object()], dtype=object))
    out['pickle_model'] = pickle_model

    badgen = d / 'badgen'
    badgen.mkdir()
    shutil.copy(TALKER_MCAP / 'talker.mcap', badgen / 'talker.mcap')
    shutil.copy(TALKER_MCAP / 'metadata.yaml', badgen / 'metadata.yaml')
    (badgen / 'generate.json').write_text('{"lid_layout": ')
    out['garbage_generate_json'] = badgen

    params = d / 'params.yaml'
    params.write_text('camera_node:\n  ros__parameters:\n    framerate: [1, 2\n')
    out['bad_params'] = params
    out['existing'] = d          # an existing output path
    out['missing'] = d / 'no' / 'such' / 'thing'
    return out


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    return subprocess.run([sys.executable, '-m', 'inflasense_bringup.cli', *args],
                          capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=str(ROOT))


# (verb arguments with {name} for a bad file, words the error must contain, case-insensitive)
CASES: list[tuple[str, list[str], list[str]]] = [
    ('launch-unknown-profile', ['launch', 'nosuch'], ['nosuch']),
    ('launch-bad-params-file', ['launch', 'sim', '--config', '{bad_params}', '--print'],
     ['params.yaml', 'line']),
    ('launch-missing-params-file', ['launch', 'sim', '--config', '{missing}', '--print'],
     ['thing']),
    ('launch-bad-override', ['launch', 'sim', '-p', 'camera_node.framerate', '--print'],
     ['camera_node.framerate']),
    ('launch-override-unknown-node', ['launch', 'sim', '-p', 'nosuch_node.x:=1', '--print'],
     ['nosuch_node']),
    ('launch-no-model', ['launch', 'sim', '-p', "estimator_node.model_path:=''", '--print'],
     ['model_path']),
    ('launch-negative-duration', ['launch', 'sim', '--duration', '-5', '--print'],
     ['duration']),
    ('launch-skip-unknown', ['launch', 'sim', '--skip', 'nosuch_node', '--print'],
     ['nosuch_node']),
    ('record-existing-output', ['record', '-o', '{existing}', '/x'], ['exists']),
    ('record-bad-storage', ['record', '-s', 'tape', '-o', '{missing}', '/x'], ['tape']),
    ('record-no-topics', ['record', '-o', '{missing}'], ['topic']),
    ('record-bad-regex', ['record', '-e', '([', '-o', '{missing}'], ['regular expression']),
    ('record-bad-topic-name', ['record', '-o', '{missing}', 'no topic name'],
     ['no topic name']),
    ('record-negative-duration', ['record', '-d', '-1', '-o', '{missing}', '/x'], ['-1']),
    ('play-missing-bag', ['play', '{missing}'], ['no such']),
    ('play-truncated-bag', ['play', '{truncated_bag}'], ['talker.mcap']),
    ('play-garbage-mcap', ['play', '{garbage_mcap}'], ['garbage.mcap']),
    ('play-garbage-db3', ['play', '{garbage_db3}'], ['garbage.db3']),
    ('play-no-metadata', ['play', '{no_metadata}'], ['metadata.yaml']),
    ('play-garbage-metadata', ['play', '{garbage_metadata}'], ['metadata']),
    ('train-no-metadata', ['train', '{no_metadata}', '-o', '{missing}'], ['metadata.yaml']),
    ('play-bad-rate', ['play', '-r', '0', str(TALKER_MCAP)], ['rate']),
    ('play-nan-rate', ['play', '-r', 'nan', str(TALKER_MCAP)], ['rate']),
    ('play-unknown-topic', ['play', '--topics', '/nosuch', '--', str(TALKER_MCAP)],
     ['/nosuch']),
    ('echo-garbage-bag', ['echo', '--bag', '{garbage_mcap}', '/topic'], ['garbage.mcap']),
    ('echo-bag-unknown-topic', ['echo', str(TALKER_MCAP), '/nosuch'], ['/nosuch']),
    ('echo-bad-field', ['echo', str(TALKER_MCAP), '/topic', '--field', 'nosuch'], ['nosuch']),
    ('echo-bad-count', ['echo', str(TALKER_MCAP), '/topic', '--count', '-3'], ['count']),
    ('hz-bad-window', ['hz', '-w', '0', '/x'], ['window']),
    ('hz-not-a-topic', ['hz', 'no topic name'], ['no topic name']),
    ('info-missing', ['info', '{missing}'], ['no such']),
    ('info-no-metadata', ['info', '{no_metadata}'], ['metadata.yaml']),
    ('info-garbage-metadata', ['info', '{garbage_metadata}'], ['metadata']),
    ('info-truncated-mcap', ['info', '{truncated_mcap}'], ['talker.mcap']),
    ('info-garbage-db3', ['info', '{garbage_db3}'], ['garbage.db3']),
    ('info-empty-dir', ['info', '{empty_dir}'], ['empty_dir']),
    ('generate-unknown-scenario', ['generate', '-o', '{missing}', '--scenario', 'nosuch',
                                   '--frames', '5'], ['nosuch']),
    ('generate-zero-frames', ['generate', '-o', '{missing}', '--scenario', 'collect',
                              '--frames', '0'], ['frames']),
    ('generate-existing-output', ['generate', '-o', '{existing}', '--scenario', 'collect',
                                  '--frames', '5'], ['exists']),
    ('generate-bad-rate', ['generate', '-o', '{missing}', '--scenario', 'collect',
                           '--frames', '5', '--rate', '-1'], ['rate']),
    ('generate-unknown-nuisance', ['generate', '-o', '{missing}', '--scenario', 'collect',
                                   '--frames', '5', '--nuisances', 'folds,dust'], ['dust']),
    ('ablation-unknown-variant', ['ablation', '-o', '{missing}', '--only', 'all,dust'],
     ['dust']),
    ('ablation-too-few-frames', ['ablation', '-o', '{missing}', '--frames', '10'],
     ['frames']),
    ('train-garbage-bag', ['train', '{garbage_mcap}', '-o', '{missing}'], ['garbage.mcap']),
    ('train-bag-without-images', ['train', str(TALKER_MCAP), '-o', '{missing}'],
     ['talker_mcap']),
    ('train-bad-S', ['train', str(TALKER_MCAP), '-o', '{missing}', '--S', '0'], ['S']),
    ('evaluate-garbage-model', ['evaluate', str(TALKER_MCAP), '--model', '{garbage_model}'],
     ['model.npz']),
    ('evaluate-pickle-model', ['evaluate', str(TALKER_MCAP), '--model', '{pickle_model}'],
     ['pickle.npz']),
    ('evaluate-truncated-bag', ['evaluate', '{truncated_bag}', '--model', '{garbage_model}'],
     ['truncated']),
    ('evaluate-missing-lid-pattern', ['evaluate', str(TALKER_MCAP), '--model',
                                      '{garbage_model}', '--lid-pattern', '{missing}'],
     ['lid pattern']),
    ('evaluate-lid-pattern-a-folder', ['evaluate', str(TALKER_MCAP), '--lid-pattern',
                                       '{garbage_metadata}'], ['lid pattern']),
    ('calibrate-tof-no-tof', ['tof', 'calibrate', str(TALKER_MCAP), '-o', '{missing}'],
     ['/tof/range']),
    ('calibrate-tof-garbage', ['tof', 'calibrate', '{garbage_db3}', '-o', '{missing}'],
     ['garbage.db3']),
    ('bench-unknown-section', ['bench', '--only', 'nosuch'], ['nosuch']),
    ('bench-negative-settle', ['bench', '--only', 'sim_graph', '--settle-seconds', '-2'],
     ['--settle-seconds', '-2']),
    ('bench-zero-lid-fps', ['bench', '--only', 'graph_lid', '--lid-fps', '0'], ['--lid-fps']),
    ('bench-garbage-model', ['bench', '--only', 'predict', '--model', '{garbage_model}'],
     ['model.npz']),
    ('paper-missing', ['paper', '{missing}'], ['no such']),
    ('paper-garbage', ['paper', '{garbage_db3}'], ['garbage.db3']),
    ('results-missing-run', ['results', '--run', '{missing}', '--no-bench'], ['thing']),
    ('tof-no-subcommand', ['tof'], ['COMMAND']),
    ('tof-read-bad-address', ['tof', 'read', '--address', '0x99'], ['0x99']),
    ('tof-offset-bad-target', ['tof', 'calibrate-offset', '--target-mm', '-5'], ['-5']),
    ('camera-calibrate-bad-board', ['camera', 'calibrate', '--source', '{missing}', '--board',
                                    'nine', '--square-mm', '25', '-o', '{missing}'], ['nine']),
    ('camera-calibrate-missing-source', ['camera', 'calibrate', '--source', '{missing}',
                                         '--board', '9x6', '--square-mm', '25', '-o',
                                         '{missing}'], ['thing']),
    ('mocap-set-origin-bad-height', ['mocap', 'set-origin', '--collapsed-height-mm', '-3'],
     ['-3']),
    ('identify-feedforward-no-topics', ['identify', 'feedforward', str(TALKER_MCAP)],
     ['/pressure/measured']),
    ('identify-static-curve-garbage', ['identify', 'static-curve', '{garbage_db3}'],
     ['garbage.db3']),
    ('generate-unknown-lid-layout', ['generate', '-o', '{missing}', '--scenario', 'collect',
                                     '--frames', '5', '--lid-layout', 'sparse'], ['sparse']),
    ('lidfit-zero-every', ['lidfit', '--every', '0'], ['every']),
    ('lidfit-bag-without-model', ['lidfit', '--bag', str(TALKER_MCAP)], ['--model']),
    ('lidfit-bag-not-generated', ['lidfit', '--bag', '{empty_dir}', '--model',
                                  '{garbage_model}'], ['generate.json']),
    ('lidfit-garbage-generate-json', ['lidfit', '--bag', '{garbage_generate_json}', '--model',
                                      '{garbage_model}'], ['generate.json']),
    ('lidfit-sim-option-with-bag', ['lidfit', '--bag', '{empty_dir}', '--model',
                                    '{garbage_model}', '--seed', '4'], ['--seed']),
    ('no-verb', [], ['verb']),
    ('unknown-verb', ['frobnicate'], ['frobnicate']),
]


def _stderr_ok(err: str) -> bool:
    """One line, or argparse's usage message (usage lines, then one ``error:`` line)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if len(lines) == 1:
        return True
    return (bool(lines) and lines[0].startswith('usage:') and 'error:' in lines[-1]
            and len(lines) <= 12)


@pytest.mark.parametrize('args,words', [(a, w) for _, a, w in CASES],
                         ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_and_no_traceback(bad, args, words):
    argv = [a.format(**{k: str(v) for k, v in bad.items()}) for a in args]
    res = _run(argv)
    both = res.stdout + res.stderr
    assert res.returncode != 0, both[-2000:]
    assert 'Traceback' not in both, both[-3000:]
    assert _stderr_ok(res.stderr), res.stderr[-3000:]
    # the error line: stderr's last; bench reports a failed section in its table (stdout)
    said = [res.stderr.strip().splitlines()[-1].lower()] + [
        ln.lower() for ln in res.stdout.splitlines() if 'error' in ln.lower()]
    for w in words:
        assert any(w.lower() in ln for ln in said), (w, both[-2000:])


def test_the_table_covers_every_verb():
    from inflasense_bringup.cli import VERBS
    covered = {a[0] for _, a, _ in CASES if a}
    assert covered >= set(VERBS), set(VERBS) - covered
