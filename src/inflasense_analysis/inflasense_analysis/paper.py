"""The paper's figures and a side-by-side table of a reproduction against them.

``inflasense paper EVAL_JSON [--model MODEL] [--search-csv CSV]`` prints the table from the
files ``scripts/reproduce`` writes.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from inflasense_common.errors import InflasenseError

#: Werner et al., vision-based proprioception of a soft inflatable actuator (the spec).
PAPER: dict[str, Any] = {
    'camera_rmse_mm': {'x': 2.77, 'y': 1.65, 'z': 2.33},       # while moved laterally
    'tof_rmse_mm': {'undisturbed': 1.37, 'disturbed': 6.19},  # VL6180X, linear calibration
    'train_frames': 9000, 'test_frames': 500,
    'train_s': 30.0,            # three regressors at S = 4, Intel i7-8550U
    'rate_hz': {'xyz': 40.0, 'z': 50.0},
    'S': 3,
}


class PaperError(InflasenseError):
    """An evaluation file that is not what ``inflasense evaluate --json`` writes."""


def read_eval_json(path: str | Path) -> dict[str, Any]:
    """The evaluation figures of ``inflasense evaluate --json``.

    Raises:
        FileNotFoundError: no such file. PaperError: not JSON, or not a JSON object.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PaperError(f'{path}: not JSON ({exc.__class__.__name__})') from None
    if not isinstance(data, dict):
        raise PaperError(f'{path}: expected a JSON object (made by inflasense evaluate --json)')
    return data


def _f(v: Any, fmt: str = '{:.2f}') -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return 'n/a'
    return fmt.format(v)


def side_by_side(ev: dict[str, Any], model_meta: dict[str, Any] | None = None,
                 search_best: dict[int, dict[str, float]] | None = None) -> str:
    """The reproduction's figures next to the paper's, one row per item."""
    meta = model_meta or {}
    rows: list[tuple[str, str, str]] = []
    r = ev.get('rmse_mm', {})
    for a in 'xyz':
        rows.append((f'camera RMSE {a} (mm), lateral test', _f(PAPER['camera_rmse_mm'][a]),
                     _f(r.get(a))))
    tof = ev.get('tof') or {}
    rows.append(('ToF z RMSE undisturbed (mm)', _f(PAPER['tof_rmse_mm']['undisturbed']),
                 _f(tof.get('z_rmse_mm_undisturbed'))))
    rows.append(('ToF z RMSE laterally disturbed (mm)', _f(PAPER['tof_rmse_mm']['disturbed']),
                 _f(tof.get('z_rmse_mm_disturbed'))))
    rows.append(('camera z RMSE undisturbed (mm)', 'n/a', _f(ev.get('z_rmse_mm_undisturbed'))))
    rows.append(('camera z RMSE laterally disturbed (mm)', 'n/a',
                 _f(ev.get('z_rmse_mm_disturbed'))))
    rows.append(('training frames / test frames',
                 f'{PAPER["train_frames"]} / {PAPER["test_frames"]}',
                 f'{meta.get("pairs", "n/a")} / {ev.get("frames", "n/a")}'))
    rows.append(('training time, 3 SVRs (s)', '~30 (S=4, i7-8550U)',
                 f'{_f(meta.get("fit_s"), "{:.1f}")} (S={meta.get("S", "?")}, 2 cores)'))
    # with the lid fit in every replayed image the replay waits for it; the live rate with
    # the fit is the benchmark's (graph_lid)
    rows.append(('estimates per second (replay' + (', with the lid fit)'
                                                   if ev.get('lid_pattern') else ')'),
                 '40 (xyz), 50 (z only)', _f(ev.get('rate_hz'), '{:.1f}')))
    lat = ev.get('latency_ms') or {}
    rows.append(('latency image -> estimate p50 / p99 (ms)', 'n/a',
                 f'{_f(lat.get("p50"))} / {_f(lat.get("p99"))}'))
    rows.append(('frames estimated', 'n/a', f'{ev.get("estimated")} of {ev.get("frames")}'))
    w = max(len(x[0]) for x in rows)
    lines = [f'{"":{w}}  {"paper":>20}  {"this run":>20}']
    lines += [f'{name:{w}}  {p:>20}  {o:>20}' for name, p, o in rows]
    if search_best:
        lines.append('')
        lines.append('grid search, best 5-fold CV RMSE (mm) per S:   x       y       z')
        for s in sorted(search_best):
            b = search_best[s]
            lines.append(f'  S = {s} ({6 * s * s:>2} features){"":22}'
                         f'{b["x"]:7.2f} {b["y"]:7.2f} {b["z"]:7.2f}')
    return '\n'.join(lines)


#: what the beyond-the-paper figures aim at (lid position: the paper's per-axis figures)
BEYOND_TARGETS = {'lid_tilt_deg': 1.0, 'layer_rmse_mm': 2.0, 'coverage': (0.85, 0.95),
                  'false_alarm': 0.01}


def beyond_the_paper(ev: dict[str, Any], faults: dict[str, dict[str, Any]] | None = None
                     ) -> str:
    """The shape, pose, interval and guard figures of an evaluation (and of fault runs)."""
    lines: list[str] = []
    shape, pose, unc, ood = (ev.get(k) or {} for k in ('shape', 'pose', 'uncertainty', 'ood'))
    if not (shape or pose or unc or ood or faults):
        return ''
    lines.append('beyond the paper (lateral test)                       target      this run')
    if pose:
        r = pose.get('rmse_mm', {})
        for a in 'xyz':
            lines.append(f'  lid pose position RMSE {a} (mm){"":22}<= '
                         f'{PAPER["camera_rmse_mm"][a]:<8.2f}{_f(r.get(a)):>8}')
        lines.append(f'  lid tilt RMSE (deg){"":33}<= {BEYOND_TARGETS["lid_tilt_deg"]:<8.1f}'
                     f'{_f(pose.get("tilt_rmse_deg")):>8}')
    if shape:
        cells = ' / '.join(_f(v) for v in shape.get('rmse_mm', []))
        lines.append(f'  layer centre 3-D RMSE, base up, lid last (mm)  <= '
                     f'{BEYOND_TARGETS["layer_rmse_mm"]:<6.1f} {cells}')
        cells = ' / '.join(_f(v) for v in shape.get('tilt_rmse_deg', []))
        lines.append(f'  layer tilt RMSE, base up (deg){"":24}{cells}')
    if unc:
        c = unc.get('coverage_90', {})
        lo, hi = BEYOND_TARGETS['coverage']
        lines.append(f'  90 % intervals holding the truth x / y / z      {lo:.0%}-{hi:.0%}   '
                     + ' / '.join(_f(c.get(a), '{:.1%}') for a in 'xyz'))
    if ood:
        lines.append(f'  guard false alarms on the test run{"":17}<= '
                     f'{BEYOND_TARGETS["false_alarm"]:<8.0%}'
                     f'{_f(ood.get("false_alarm_rate"), "{:.2%}"):>8}')
    for name, fe in sorted((faults or {}).items()):
        fo = fe.get('ood') or {}
        lines.append(f'  fault {fo.get("fault") or name}: guard flagged '
                     f'{_f(fo.get("detection_rate"), "{:.1%}")} of '
                     f'{fo.get("faulted_frames", "n/a")} faulted frames, false alarms '
                     f'{_f(fo.get("false_alarm_rate"), "{:.2%}")} of '
                     f'{fo.get("ordinary_frames", "n/a")} ordinary')
    return '\n'.join(lines)


def read_search_best(path: str | Path) -> dict[int, dict[str, float]]:
    """Best CV RMSE per (S, axis) from a ``*_search.csv`` written by ``train --search``."""
    out: dict[int, dict[str, float]] = {}
    with open(path, newline='') as fh:
        for row in csv.DictReader(fh):
            if row['best'] == '1':
                out.setdefault(int(row['S']), {})[row['axis']] = float(row['cv_rmse_mm'])
    return out
