"""Write docs/results.md: the demo's figures against the paper, stamped with machine and commit.

Reads what ``scripts/demo`` writes under bags/reproduce/ (the replay evaluation ``eval.json``,
the output of ``inflasense train`` ``train.txt``, with ``--search`` the grid-search CSV, and the
newest closed-loop ``control_*.json``) and the JSON of ``inflasense bench --json FILE``, and
writes one Markdown file: first the table against the paper, then training, the grid search,
the replay, the closed loop and the speed. The stamp names the CPU model, the number of CPUs,
the benchmark's machine probe, the date and the git commit (``+dirty`` when a file that git
does not ignore differs from it or is new). Re-running replaces the file. A missing input is
one error line naming the file and the command that makes it. Paths are relative to the
current directory (the repository root, where scripts/demo writes).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import re
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from inflasense_analysis.paper import read_search_best, side_by_side
from inflasense_analysis.targets import SPEED_TARGETS
from inflasense_common.errors import InflasenseError

__all__ = ['ResultsError', 'Inputs', 'add_arguments', 'main', 'render', 'parse_train_output',
           'find_inputs', 'stamp']

DEMO_OUT = Path('bags/reproduce')
DEFAULT_RUN = DEMO_OUT / 'seed1'
DEFAULT_BENCH = DEMO_OUT / 'bench.json'
DEFAULT_OUTPUT = Path('docs/results.md')
SEARCH_CSV = 'model_search_search.csv'

#: The command that makes each input, for the error line of a missing one.
MAKES = {
    'eval': 'scripts/demo',
    'train': 'scripts/demo',
    'search': 'scripts/demo --search',
    'control': 'scripts/demo',
    'bench': 'inflasense bench --model bags/reproduce/model.npz --json bags/reproduce/bench.json',
}


class ResultsError(InflasenseError):
    """An input of the results report is missing or is not what its producer writes."""


@dataclass(frozen=True)
class Inputs:
    """The files the report is made from (``search`` and ``bench`` may be None)."""

    eval_json: Path
    train_txt: Path
    control_json: Path
    search_csv: Path | None = None
    bench_json: Path | None = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--run', type=Path, default=DEFAULT_RUN, metavar='DIR',
                        help=f'directory of eval.json, train.txt and {SEARCH_CSV} '
                             f'(default {DEFAULT_RUN}, what scripts/demo writes)')
    parser.add_argument('--eval', type=Path, metavar='FILE',
                        help='evaluation JSON (inflasense evaluate --json; default RUN/eval.json)')
    parser.add_argument('--train', type=Path, metavar='FILE',
                        help='output of inflasense train (default RUN/train.txt)')
    parser.add_argument('--search-csv', type=Path, metavar='FILE',
                        help=f'grid-search CSV of inflasense train --search (default '
                             f'RUN/{SEARCH_CSV} if it exists)')
    parser.add_argument('--control', type=Path, metavar='FILE',
                        help=f'closed-loop evaluation JSON (default: the newest '
                             f'{DEMO_OUT}/control_*.json)')
    parser.add_argument('--bench', type=Path, default=DEFAULT_BENCH, metavar='FILE',
                        help=f'JSON of inflasense bench --json (default {DEFAULT_BENCH})')
    parser.add_argument('--no-bench', action='store_true',
                        help='leave the speed table out (no benchmark JSON needed)')
    parser.add_argument('-o', '--output', type=Path, default=DEFAULT_OUTPUT, metavar='FILE',
                        help=f'Markdown file to write, replaced if it exists '
                             f'(default {DEFAULT_OUTPUT})')


def main(args: argparse.Namespace) -> int:
    inputs = find_inputs(args)
    text = render(inputs)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text(text)
    tmp.replace(out)
    print(f'wrote {out}')
    return 0


# --- inputs ---------------------------------------------------------------------------------

def _missing(path: Path, what: str, key: str) -> ResultsError:
    return ResultsError(f'{path}: no such file ({what}; made by `{MAKES[key]}`)')


def find_inputs(args: argparse.Namespace) -> Inputs:
    """The input files named by ``args`` (or their defaults), each checked to exist.

    Raises:
        ResultsError: a required file is missing; the message names it and its command.
    """
    run = Path(args.run)
    ev = Path(args.eval) if args.eval else run / 'eval.json'
    if not ev.is_file():
        raise _missing(ev, 'the replay evaluation', 'eval')
    train = Path(args.train) if args.train else run / 'train.txt'
    if not train.is_file():
        raise _missing(train, 'the output of inflasense train', 'train')
    search: Path | None
    if args.search_csv:
        search = Path(args.search_csv)
        if not search.is_file():
            raise _missing(search, 'the grid-search table', 'search')
    else:
        search = run / SEARCH_CSV if (run / SEARCH_CSV).is_file() else None
    if args.control:
        control = Path(args.control)
    else:
        found = sorted(p for p in DEMO_OUT.glob('control_*.json') if p.is_file())
        control = found[-1] if found else DEMO_OUT / 'control_<date>_<time>.json'
    if not control.is_file():
        raise _missing(control, 'the closed-loop evaluation', 'control')
    bench: Path | None = None
    if not getattr(args, 'no_bench', False):
        bench = Path(args.bench)
        if not bench.is_file():
            raise _missing(bench, 'the benchmark figures', 'bench')
    return Inputs(ev, train, control, search, bench)


def _load_json(path: Path, key: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f'{path}: not JSON ({exc.__class__.__name__} at line '
                           f'{getattr(exc, "lineno", "?")}; made by `{MAKES[key]}`)') from None
    if not isinstance(data, dict):
        raise ResultsError(f'{path}: expected a JSON object (made by `{MAKES[key]}`)')
    return data


_FIT = re.compile(r'fit of (\d+) SVRs on (\d+) samples ([\d.]+) s \(([\d.]+|nan) s CPU\)')
_FEATURES = re.compile(r'^features ([\d.]+) s;')
_AXIS = re.compile(r'^\s+([xyz]): eps (\S+) C (\S+) gamma (\S+), (\d+) support vectors')
_MODEL = re.compile(r'^model \(S=(\d+)\) written to (.+)$')
_TRAINED = re.compile(r'^trained on (\d+) pairs from (\d+) images')
_TOTAL = re.compile(r'^total ([\d.]+) s')


def parse_train_output(text: str, path: str | Path = 'train output') -> dict[str, Any]:
    """The figures of ``inflasense train``'s printed report.

    Returns:
        ``pairs``, ``images``, ``features_s``, ``fit_s``, ``fit_cpu_s``, ``n_svr``, ``S``,
        ``model``, ``total_s`` (those found) and ``axes``: per axis ``eps``, ``C``, ``gamma``,
        ``support_vectors``.

    Raises:
        ResultsError: no fit line or no model line (not the output of ``inflasense train``).
    """
    out: dict[str, Any] = {'axes': {}}
    for line in text.splitlines():
        if m := _TRAINED.match(line):
            out['pairs'], out['images'] = int(m[1]), int(m[2])
        if m := _FEATURES.match(line):
            out['features_s'] = float(m[1])
        if m := _FIT.search(line):
            out['n_svr'], out['samples'] = int(m[1]), int(m[2])
            out['fit_s'], out['fit_cpu_s'] = float(m[3]), float(m[4])
        if m := _AXIS.match(line):
            out['axes'][m[1]] = {'eps': float(m[2]), 'C': float(m[3]), 'gamma': float(m[4]),
                                 'support_vectors': int(m[5])}
        if m := _MODEL.match(line):
            out['S'], out['model'] = int(m[1]), m[2].strip()
        if m := _TOTAL.match(line):
            out['total_s'] = float(m[1])
    if 'fit_s' not in out or 'S' not in out:
        raise ResultsError(f'{path}: not the output of inflasense train (no "fit of ... SVRs" '
                           f'or "model (S=...)" line; made by `{MAKES["train"]}`)')
    out.setdefault('pairs', out.get('samples'))
    return out


# --- the stamp ------------------------------------------------------------------------------

def cpu_model(cpuinfo: Path = Path('/proc/cpuinfo')) -> str:
    """The CPU's model name from /proc/cpuinfo (else what platform knows, else 'unknown')."""
    try:
        for line in cpuinfo.read_text(errors='replace').splitlines():
            key, _, value = line.partition(':')
            if key.strip() in ('model name', 'Hardware', 'Processor') and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or 'unknown'


def git_commit(cwd: Path | None = None) -> str:
    """``git rev-parse --short HEAD``, with ``+dirty`` when a file git does not ignore differs
    from it or is new."""
    def git(*a: str) -> str:
        return subprocess.run(('git', *a), cwd=cwd, capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
    try:
        commit = git('rev-parse', '--short=12', 'HEAD')
        dirty = git('status', '--porcelain')
    except (OSError, subprocess.SubprocessError):
        return 'unknown (not a git checkout)'
    return commit + ('+dirty' if dirty else '')


def stamp(bench: dict[str, Any] | None, *, now: _dt.datetime | None = None,
          cwd: Path | None = None) -> list[str]:
    """The lines that say where and when the figures were made."""
    now = now or _dt.datetime.now(_dt.UTC)
    cpus = os.cpu_count()
    machine = f'{cpu_model()}, {cpus} CPU{"s" if cpus != 1 else ""} (os.cpu_count)'
    lines = [f'- machine: {machine}, {platform.system()} {platform.release()}, '
             f'Python {platform.python_version()}']
    m = (bench or {}).get('machine') or {}
    if 'probe_ms_start' in m:
        lines.append(
            '- machine probe of `inflasense bench` (one fixed 57 x 57 float Gaussian, one '
            f'thread): {_num(m.get("probe_ms_start"))} ms before the sections, '
            f'{_num(m.get("probe_ms_end"))} ms after; on both cores at once '
            f'{_num(m.get("probe_2core_ms_start"))} / {_num(m.get("probe_2core_ms_end"))} ms')
    lines.append(f'- date: {now.strftime("%Y-%m-%d %H:%M UTC")}')
    lines.append(f'- commit: {git_commit(cwd)}')
    return lines


# --- formatting -----------------------------------------------------------------------------

def _num(v: Any, fmt: str = '{:.2f}') -> str:
    if v is None or isinstance(v, bool):
        return 'n/a' if v is None else ('yes' if v else 'no')
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return 'n/a'
        return fmt.format(v)
    return str(v)


def _xyz(d: dict[str, Any], fmt: str = '{:.2f}') -> str:
    """The x, y and z values of ``d`` as 'x / y / z'."""
    return ' / '.join(_num(d.get(a), fmt) for a in 'xyz')


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    def cell(s: str) -> str:
        return str(s).replace('|', '\\|')
    out = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    out += ['| ' + ' | '.join(cell(c) for c in r) + ' |' for r in rows]
    return out


def _columns(text: str) -> list[list[str]]:
    """Rows of a fixed-width text table whose columns are two or more spaces apart."""
    return [re.split(r'\s{2,}', ln.strip()) for ln in text.splitlines() if ln.strip()]


def _ok(v: Any, pred: Callable[[Any], bool] | None) -> str:
    if pred is None or v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ''
    try:
        return 'yes' if pred(v) else 'NO'
    except TypeError:
        return ''


# --- the sections ---------------------------------------------------------------------------

def paper_section(ev: dict[str, Any], train: dict[str, Any], control: dict[str, Any],
                  search_best: dict[int, dict[str, float]] | None) -> list[str]:
    """The reproduction against the paper: the replay table of ``paper.side_by_side`` and the
    closed-loop figures the paper gives."""
    meta = {'pairs': train.get('pairs'), 'fit_s': train.get('fit_s'), 'S': train.get('S')}
    rows = _columns(side_by_side(ev, meta))[1:]   # the first line is the column header
    for r in rows:
        if len(r) != 3:
            raise ResultsError(f'the paper table has a row that is not 3 columns: {r}')
    c = control.get('control') or {}
    rows.append(['closed loop: z RMSE camera vs mocap (mm)', '1.01',
                 _num(c.get('z_rmse_camera_vs_mocap_mm'))])
    rows.append(['closed loop: oscillation at the 50 mm step, peak to peak (mm)', '~2',
                 _num(c.get('osc_p2p_50mm_mm'))])
    lines = ['## Against the paper', '',
             f'The test run replayed through features_node and estimator_node '
             f'(`{ev.get("bag", "?")}`, {ev.get("frames", "?")} frames, model S = '
             f'{ev.get("S", train.get("S"))}), the calibrated ToF on the same run, and the '
             f'closed loop on camera feedback (`{control.get("bag", "?")}`).', '']
    lines += _table(['figure', 'paper', 'this run'], rows)
    if search_best:
        lines += ['', 'Grid search (`inflasense train --search`), best 5-fold CV RMSE (mm) per '
                  'S; the paper chose S = 3:', '']
        lines += _table(['S', 'features', 'x', 'y', 'z'], [
            [str(s), str(6 * s * s), *(_num(search_best[s].get(a)) for a in 'xyz')]
            for s in sorted(search_best)])
    return lines


def train_section(train: dict[str, Any], path: Path) -> list[str]:
    lines = ['## Training', '',
             f'`inflasense train`, S = {train["S"]}, the paper\'s hyperparameters '
             f'(`{path}`):', '']
    rows = [['training pairs (image with ground truth)', _num(train.get('pairs'), '{}')],
            ['feature extraction (s)', _num(train.get('features_s'), '{:.1f}')],
            [f'fit of {train.get("n_svr", 3)} SVRs (s wall / s CPU)',
             f'{_num(train.get("fit_s"), "{:.1f}")} / {_num(train.get("fit_cpu_s"), "{:.1f}")}']]
    lines += _table(['figure', 'value'], rows)
    if train['axes']:
        lines += ['']
        lines += _table(['axis', 'eps', 'C', 'gamma', 'support vectors'], [
            [a, _num(p['eps'], '{:g}'), _num(p['C'], '{:g}'), _num(p['gamma'], '{:g}'),
             str(p['support_vectors'])] for a, p in sorted(train['axes'].items())])
    return lines


def _by_elongation_rows(by: dict[str, Any]) -> list[list[str]]:
    rows = []
    for key, what in (('below_20mm', 'below'), ('from_20mm', 'from')):
        part = by.get(key)
        if part:
            rows.append([f'camera RMSE x / y / z {what} 20 mm true elongation (mm; frames)',
                         _xyz(part) + f' ({part.get("frames")})'])
    return rows


def replay_section(ev: dict[str, Any]) -> list[str]:
    r, mx, lat = ev.get('rmse_mm') or {}, ev.get('max_error_mm') or {}, ev.get('latency_ms') or {}
    tof = ev.get('tof') or {}
    rows = [
        ['frames, estimated, missing', f'{ev.get("frames")}, {ev.get("estimated")}, '
                                       f'{ev.get("missing")}'],
        ['camera RMSE x / y / z (mm)', _xyz(r)],
        ['camera max error x / y / z, norm (mm)',
         _xyz(mx) + f', {_num(mx.get("norm"))}'],
        *_by_elongation_rows(ev.get('by_elongation') or {}),
        [f'camera z RMSE undisturbed (first {_num(ev.get("undisturbed_s"), "{:g}")} s) / '
         'disturbed (mm)', f'{_num(ev.get("z_rmse_mm_undisturbed"))} / '
                           f'{_num(ev.get("z_rmse_mm_disturbed"))}'],
        ['ToF z RMSE whole run / undisturbed / disturbed (mm)',
         f'{_num(tof.get("z_rmse_mm"))} / {_num(tof.get("z_rmse_mm_undisturbed"))} / '
         f'{_num(tof.get("z_rmse_mm_disturbed"))}'],
        ['ToF samples, invalid', f'{tof.get("samples", "n/a")}, {tof.get("invalid", "n/a")}'],
        ['estimates per second during the replay' + (' (with the lid fit)'
                                                      if ev.get('lid_pattern') else ''),
         _num(ev.get('rate_hz'), '{:.1f}')],
        ['latency image -> estimate p50 / p99 / max (ms)',
         f'{_num(lat.get("p50"))} / {_num(lat.get("p99"))} / {_num(lat.get("max"))}'],
    ]
    return ['## Replay evaluation', '',
            '`inflasense evaluate BAG --model MODEL --tof-calibration CAL` on the test run; '
            'the latency is from the image stamp to the receipt of its estimate.', '',
            *_table(['figure', 'value'], rows)]


def _fault_evals(run: Path) -> dict[str, dict[str, Any]]:
    """The evaluations of the fault runs beside the replay's (``fault_<name>.json``)."""
    out = {}
    for p in sorted(run.glob('fault_*.json')):
        try:
            out[p.stem[len('fault_'):]] = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
    return out


def beyond_section(ev: dict[str, Any], faults: dict[str, dict[str, Any]]) -> list[str]:
    """Every layer, the lid's pose, the intervals and the guard (docs/estimator.md)."""
    shape, pose, unc, ood = (ev.get(k) or {} for k in ('shape', 'pose', 'uncertainty', 'ood'))
    if not (shape or pose or unc or ood):
        return ['## Beyond the paper', '', 'The model has no shape head (its training bags held '
                'no /mocap/shape).']
    r = pose.get('rmse_mm') or {}
    cov = unc.get('coverage_90') or {}
    rows = [['lid position RMSE x / y / z (mm), /estimate/pose',
             _xyz(r), '<= 2.77 / 1.65 / 2.33'],
            ['lid tilt RMSE (deg)', _num(pose.get('tilt_rmse_deg')), '<= 1'],
            ['layer centre 3-D RMSE, base up, the lid last (mm)',
             ' / '.join(_num(v) for v in shape.get('rmse_mm') or []), '<= 2 each'],
            ['layer tilt RMSE, base up (deg)',
             ' / '.join(_num(v) for v in shape.get('tilt_rmse_deg') or []), ''],
            ['90 % intervals holding the truth x / y / z',
             _xyz(cov, '{:.1%}'), '85-95 %'],
            ['guard false alarms on the test run', _num(ood.get('false_alarm_rate'), '{:.2%}'),
             '<= 1 %']]
    for name, fe in faults.items():
        fo = fe.get('ood') or {}
        fr = (fe.get('pose') or {}).get('rmse_mm') or {}
        rows.append([f'fault `{name}` (from {_num(fo.get("fault_at_s"), "{:g}")} s): flagged '
                     'share of faulted frames; false alarms on its ordinary frames; lid RMSE '
                     'x / y / z (mm)',
                     f'{_num(fo.get("detection_rate"), "{:.1%}")} of '
                     f'{fo.get("faulted_frames", "?")}; '
                     f'{_num(fo.get("false_alarm_rate"), "{:.2%}")}; '
                     + _xyz(fr), 'flagged; <= 1 %'])
    lines = ['## Beyond the paper', '',
             'The shape head, its calibrated intervals and the out-of-distribution guard on the '
             'same test run, and the guard on a lateral run of each simulator fault '
             '(docs/estimator.md). The lid position is that of /estimate/pose: the shape '
             'head\'s point of interest blended per axis with the SVRs\' by the weights the '
             'calibration run gave:', '']
    return lines + _table(['figure', 'this run', 'target'], rows)


def seed_runs(run: Path) -> list[tuple[Path, dict[str, Any]]]:
    """(path, contents) of the evaluations of ``run`` and of the other seeds beside it
    (``seed*/eval.json``, e.g. ``scripts/reproduce --seed N``) whose model has the shape head,
    in seed order."""
    def key(p: Path) -> tuple[int, str]:
        digits = ''.join(c for c in p.parent.name if c.isdigit())
        return (int(digits) if digits else 0, p.parent.name)
    found = []
    for p in sorted({run / 'eval.json', *run.parent.glob('seed*/eval.json')}, key=key):
        try:
            ev = json.loads(p.read_text()) if p.is_file() else None
        except (OSError, ValueError):
            continue
        if isinstance(ev, dict) and isinstance(ev.get('pose'), dict):
            found.append((p, ev))
    return found


def seeds_section(evals: Sequence[tuple[Path, dict[str, Any]]]) -> list[str]:
    """The figures of the section above for every seed reproduced (nothing for fewer than 2)."""
    if len(evals) < 2:
        return []
    rows = []
    for p, ev in evals:
        cam = ev.get('rmse_mm') or {}
        pose = ev.get('pose') or {}
        r = pose.get('rmse_mm') or {}
        cov = (ev.get('uncertainty') or {}).get('coverage_90') or {}
        faults = _fault_evals(p.parent)
        caught = ', '.join(f'{name} {_num((fe.get("ood") or {}).get("detection_rate"), "{:.0%}")}'
                           for name, fe in faults.items())
        rows.append([f'`{p.parent.name}`', str(ev.get('frames', '?')),
                     _xyz(cam), _xyz(r),
                     _num(pose.get('tilt_rmse_deg')),
                     ' / '.join(_num(v) for v in (ev.get('shape') or {}).get('rmse_mm') or []),
                     _xyz(cov, '{:.1%}'),
                     _num((ev.get('ood') or {}).get('false_alarm_rate'), '{:.2%}'),
                     caught or 'n/a'])
    return ['## Every seed reproduced', '',
            'The same figures for each `scripts/reproduce --seed N` run found beside it (each '
            'its own training, calibration, test and fault runs; the test run is another seed '
            'than the training run):', '',
            *_table(['run', 'test frames', 'camera RMSE x / y / z (mm)',
                     'lid pose RMSE x / y / z (mm)', 'lid tilt RMSE (deg)',
                     'layer centres RMSE, base up (mm)', '90 % coverage x / y / z',
                     'guard false alarms', 'faulted frames flagged'], rows)]


def control_section(control: dict[str, Any]) -> list[str]:
    c = control.get('control') or {}
    rmse = control.get('rmse_mm') or {}
    rows = [
        ['z RMSE camera vs mocap (mm)', _num(c.get('z_rmse_camera_vs_mocap_mm')), '<= 1.0',
         _ok(c.get('z_rmse_camera_vs_mocap_mm'), lambda v: v <= 1.0)],
        ['z bias camera vs mocap (mm)', _num(c.get('z_bias_camera_vs_mocap_mm')), '', ''],
        ['settled tracking RMSE, truth vs setpoint (mm)', _num(c.get('settled_rmse_mm')),
         '<= 1.0', _ok(c.get('settled_rmse_mm'), lambda v: v <= 1.0)],
        ['settled tracking RMSE, camera vs setpoint (mm)',
         _num(c.get('settled_rmse_camera_mm')), '', ''],
        ['worst step, settled RMSE (mm)', _num(c.get('max_settled_rmse_mm')), '', ''],
        ['oscillation at the 50 mm step, peak to peak (mm)', _num(c.get('osc_p2p_50mm_mm')),
         '< 1.0', _ok(c.get('osc_p2p_50mm_mm'), lambda v: v < 1.0)],
        ['worst overshoot (mm)', _num(c.get('max_overshoot_mm')), '', ''],
        ['worst settling time into +-1 mm (s)', _num(c.get('max_settling_time_s'), '{:.1f}'),
         '', ''],
        ['highest pressure, sensor (gauge Pa)', _num(c.get('max_pressure_gauge_pa'), '{:.0f}'),
         '< 400', _ok(c.get('max_pressure_gauge_pa'), lambda v: v < 400)],
        ['highest pressure, plant (gauge Pa)',
         _num(c.get('max_sim_pressure_gauge_pa'), '{:.0f}'), '< 400',
         _ok(c.get('max_sim_pressure_gauge_pa'), lambda v: v < 400)],
        ['steps', _num(c.get('n_steps'), '{}'), '', ''],
        # a step without ground truth in its settled window has no settled figures: the
        # figures above leave it out
        ['steps without a settled sample', _num(c.get('n_steps_without_settled'), '{}'), '0',
         _ok(c.get('n_steps_without_settled'), lambda v: v == 0)],
        ['estimates recorded, of them without ground truth',
         f'{_num(control.get("estimated"), "{}")}, {_num(control.get("no_ground_truth"), "{}")}',
         '', ''],
        ['camera RMSE x / y / z over the run (mm)', _xyz(rmse),
         '', ''],
    ]
    return ['## Closed loop', '',
            '`inflasense launch sim --duration 60 --record BAG` on camera feedback (the '
            "`sim` profile's setpoint_sequence: the paper's step series), then "
            '`inflasense evaluate BAG`. A step counts as settled in its last 40 %. The launch '
            'runs in lockstep on sim time (60 s of sim time, every 50 Hz frame estimated and '
            'answered), so these figures depend on neither the speed nor the load of the '
            'machine: on one machine a run repeats to the last digit, also with both cores busy. '
            'Another CPU can round the last bits of its floating-point arithmetic otherwise (the '
            'vector instructions OpenCV and numpy choose for it), and a closed loop carries such '
            'a difference on, so there the figures can differ. The real-time factor is in the '
            'speed table.', '',
            *_table(['figure', 'this run', 'target', 'met'], rows)]


def _speed_value(v: Any) -> str:
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return 'n/a'
        return f'{v:.3g}' if abs(v) < 100 else f'{v:.0f}'
    return str(v)


def speed_section(bench: dict[str, Any], path: Path) -> list[str]:
    rows = []
    for row in SPEED_TARGETS:
        v = row.value(bench)
        if row.label is None or v is None:
            continue
        rows.append([row.label, _speed_value(v), row.target, _ok(v, row.ok)])
    secs = bench.get('sections') or {}
    lines = ['## Speed', '',
             f'`inflasense bench` (`{path}`): sections '
             f'{", ".join(f"`{s}`" for s in secs) or "none"}. Figures depend on the machine and '
             'on what else runs on it (see the machine probe above).', '']
    lines += _table(['figure', 'measured', 'target', 'met'], rows)
    errors = [f'- `{s}`: {o["error"]}' for s, o in secs.items()
              if isinstance(o, dict) and 'error' in o]
    if errors:
        lines += ['', 'Sections that failed:', '', *errors]
    return lines


def render(inputs: Inputs, *, now: _dt.datetime | None = None) -> str:
    """The whole Markdown document."""
    ev = _load_json(inputs.eval_json, 'eval')
    control = _load_json(inputs.control_json, 'control')
    if not isinstance(control.get('control'), dict):
        raise ResultsError(f'{inputs.control_json}: no "control" figures (not the evaluation of '
                           f'a closed-loop recording; made by `{MAKES["control"]}`)')
    if not isinstance(ev.get('rmse_mm'), dict):
        raise ResultsError(f'{inputs.eval_json}: no "rmse_mm" (not the JSON of inflasense '
                           f'evaluate --model; made by `{MAKES["eval"]}`)')
    train = parse_train_output(inputs.train_txt.read_text(errors='replace'), inputs.train_txt)
    search = read_search_best(inputs.search_csv) if inputs.search_csv else None
    bench = _load_json(inputs.bench_json, 'bench') if inputs.bench_json else None
    lines = ['# Results', '',
             'Generated by `inflasense results` (`scripts/results` runs the demo if its outputs '
             'are missing, the benchmark, then this) from the outputs of `scripts/demo` in '
             'simulation. Do not edit: re-running replaces this file.', '',
             *stamp(bench, now=now), '',
             *paper_section(ev, train, control, search), '',
             *train_section(train, inputs.train_txt), '',
             *replay_section(ev), '',
             *beyond_section(ev, _fault_evals(inputs.eval_json.parent)), '']
    seeds = seed_runs(inputs.eval_json.parent)
    section = seeds_section(seeds)
    others = [p for p, _ in seeds if p != inputs.eval_json] if section else []
    if section:
        lines += [*section, '']
    lines += [*control_section(control)]
    if bench is not None and inputs.bench_json is not None:
        lines += ['', *speed_section(bench, inputs.bench_json)]
    lines += ['', 'Inputs: ' + ', '.join(f'`{p}`' for p in (
        inputs.eval_json, inputs.train_txt, inputs.search_csv, inputs.control_json,
        inputs.bench_json, *others) if p is not None) + '.']
    return '\n'.join(lines) + '\n'
