"""The nuisance ablation: how much of the camera's error each of the rig's nuisances makes.

Each variant generates its own training run (scenario ``collect``) and test run (``lateral``,
another seed) with the same seeds, trains the paper's model (S = 3, the paper's
hyperparameters) and predicts the test images with the same feature and model code the nodes
run (offline: no replay, the figures are those of the replay). Variants:

* ``all``: every nuisance; ``none``: none; ``-NAME``: all but that one.
* with ``asymmetry``: the paper's open question on x vs y, each variant with every nuisance:
  ``camera turned 90 deg`` (the image's rectangle turned against the axes: its long side
  along y instead of x), ``square image`` (480 x 480, the same lens: no rectangle),
  ``another pattern`` (another stencil layout) and ``isotropic fabric`` (the same fold slip
  along x and y).

The share a nuisance accounts for, per axis, is ``(all^2 - without^2) / (all^2 - none^2)``: the
part of the error variance the nuisances add that goes away without it (shares need not add up
to 100 %: the nuisances interact).
"""
from __future__ import annotations

import functools
import json
import math
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

AXES = ('x', 'y', 'z')


@dataclass(frozen=True)
class Variant:
    """One ablation run: which nuisances, and what else differs from the default rig."""

    name: str
    nuisances: str = 'all'
    renderer: dict[str, Any] = field(default_factory=dict)
    strengths: dict[str, float] = field(default_factory=dict)


def variants(asymmetry: bool = False) -> list[Variant]:
    from inflasense_sim.nuisance import NUISANCES
    out = [Variant('all'), Variant('none', 'none')]
    out += [Variant(f'-{n}', f'all,-{n}') for n in NUISANCES]
    if asymmetry:
        from inflasense_sim.camera_model import ELP_F_PX_640, MOUNT_YAW_RAD
        out += [Variant('camera turned 90 deg',
                        renderer={'mount_yaw_rad': MOUNT_YAW_RAD + math.pi / 2}),
                Variant('square image', renderer={'width': 480, 'height': 480,
                                                  'f_px': ELP_F_PX_640}),
                Variant('another pattern', renderer={'pattern_seed': 7}),
                Variant('isotropic fabric', strengths={'fold_weft_ratio': 1.0})]
    return out


def run_variant(v: Variant, out: Path, frames: int, test_frames: int, seed: int,
                progress: bool = False) -> dict[str, Any]:
    """Generate, train and test one variant in ``out`` (replaced); its RMSE per axis (mm)."""
    import numpy as np

    from inflasense_estimator.dataset import load_dataset
    from inflasense_estimator.model import fit_model
    from inflasense_estimator.train import default_params
    from inflasense_sim.dataset import GenerateSpec, generate, renderer_with
    from inflasense_sim.nuisance import NuisanceParams
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t0 = time.perf_counter()
    factory: Callable[[int], Any] = functools.partial(renderer_with, dict(v.renderer))
    params = replace(NuisanceParams(), **v.strengths) if v.strengths else None
    for name, scenario, n, s in (('collect', 'collect', frames, seed * 10 + 1),
                                 ('test', 'lateral', test_frames, seed * 10 + 3)):
        generate(out / name, GenerateSpec(scenario, n, s, nuisances=v.nuisances),
                 renderer_factory=factory, progress=progress, nuisance_params=params)
    train = load_dataset([out / 'collect'], sizes=(3,), progress=progress)
    test = load_dataset([out / 'test'], sizes=(3,), progress=progress)
    model = fit_model(train.features[3], train.y_mm, 3, default_params(3))
    err = model.predict_mm(test.features[3]) - test.y_mm
    rmse = np.sqrt((err ** 2).mean(axis=0))
    z = test.y_mm[:, 2]
    low = z < 20.0
    res = {'variant': v.name, 'nuisances': v.nuisances, 'renderer': v.renderer,
           'strengths': v.strengths, 'train_pairs': train.n, 'test_pairs': test.n,
           'rmse_mm': dict(zip(AXES, (round(float(r), 3) for r in rmse), strict=True)),
           'rmse_below_20mm_mm': (dict(zip(AXES, (round(float(r), 3) for r in np.sqrt(
               (err[low] ** 2).mean(axis=0))), strict=True)) if low.any() else None),
           'rmse_from_20mm_mm': dict(zip(AXES, (round(float(r), 3) for r in np.sqrt(
               (err[~low] ** 2).mean(axis=0))), strict=True)),
           'frames_below_20mm': int(low.sum()), 'seconds': round(time.perf_counter() - t0, 1)}
    return res


def shares(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Per ``-NAME`` variant and axis: the share (%) of the added error variance it removes."""
    by = {r['variant']: r['rmse_mm'] for r in results}
    if 'all' not in by or 'none' not in by:
        return {}
    out: dict[str, dict[str, float | None]] = {}
    for name, rm in by.items():
        if not name.startswith('-'):
            continue
        row: dict[str, float | None] = {}
        for ax in AXES:
            added = by['all'][ax] ** 2 - by['none'][ax] ** 2
            row[ax] = (round(100.0 * (by['all'][ax] ** 2 - rm[ax] ** 2) / added, 1)
                       if added > 1e-9 else None)
        out[name[1:]] = row
    return out


def _share_cell(name: str, sh: dict[str, dict[str, float | None]]) -> str:
    """``x / y / z`` shares (%) of a ``-NAME`` variant, empty for the others."""
    if not (name.startswith('-') and name[1:] in sh):
        return ''
    return ' / '.join('-' if v is None else f'{v:.0f}' for v in sh[name[1:]].values())


def table(results: Sequence[dict[str, Any]]) -> str:
    """The printed table: RMSE per axis, x/y, and the shares."""
    sh = shares(results)
    lines = [f'{"variant":24s} {"x":>6s} {"y":>6s} {"z":>6s} {"x/y":>5s}   share of the added '
             'error variance x / y / z (%)']
    for r in results:
        rm = r['rmse_mm']
        ratio = rm['x'] / rm['y'] if rm['y'] > 0 else math.nan
        name = r['variant']
        lines.append(f'{name:24s} {rm["x"]:6.2f} {rm["y"]:6.2f} {rm["z"]:6.2f} {ratio:5.2f}   '
                     f'{_share_cell(name, sh)}')
    return '\n'.join(lines)


def _trio(d: dict[str, float] | None) -> str:
    return '-' if not d else ', '.join(f'{d[a]:.2f}' for a in AXES)


def markdown(results: Sequence[dict[str, Any]], frames: int, test_frames: int, seed: int,
             command: str) -> str:
    """The ablation as a generated document: provenance, the command, the tables."""
    from .results import stamp
    sh = shares(results)
    lines = ['# Nuisance ablation', '',
             f'Generated by `{command}`. Do not edit: re-running replaces this file. The '
             'figures depend on neither the speed nor the load of the machine (generation, '
             'features and fits are deterministic for the seeds); another CPU can round the last '
             'bits of its floating-point arithmetic otherwise, which can move the last digits. '
             'The stamp says which code made them.', '',
             *stamp(None), '',
             f'Each variant: {frames} training frames (scenario `collect`, seed {seed * 10 + 1}),'
             f' {test_frames} test frames (`lateral`, seed {seed * 10 + 3}), S = 3 with the '
             "paper's hyperparameters, the nodes' feature and model code (offline). RMSE in "
             'mm; the paper: x 2.77, y 1.65, z 2.33. "Share" is the part of the error variance '
             'the nuisances add (all against none) that goes away without that one.', '',
             '| variant | RMSE x | RMSE y | RMSE z | x / y | below 20 mm (x, y, z) | from 20 mm '
             '(x, y, z) | share x / y / z (%) |', '|---|---|---|---|---|---|---|---|']
    for r in results:
        rm = r['rmse_mm']
        lo, hi = r.get('rmse_below_20mm_mm'), r['rmse_from_20mm_mm']
        name = r['variant']
        lines.append(f'| {name} | {rm["x"]:.2f} | {rm["y"]:.2f} | {rm["z"]:.2f} | '
                     f'{rm["x"] / rm["y"]:.2f} | {_trio(lo)} | {_trio(hi)} | '
                     f'{_share_cell(name, sh)} |')
    n_low = {r['frames_below_20mm'] for r in results}
    lines += ['', f'Test frames below 20 mm elongation: {", ".join(map(str, sorted(n_low)))}.',
              '']
    return '\n'.join(lines)


def run(out: str | Path, frames: int = 3000, test_frames: int = 500, seed: int = 1,
        asymmetry: bool = False, only: Sequence[str] | None = None,
        progress: bool = True, echo: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every variant in turn (``only``: those names), results in ``out/ablation.json``."""
    from tqdm import tqdm
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [v for v in variants(asymmetry) if not only or v.name in only]
    results = []
    for v in tqdm(todo, desc='ablation', unit='variant', disable=not progress):
        res = run_variant(v, out / v.name.replace(' ', '_'), frames, test_frames, seed)
        results.append(res)
        rm = res['rmse_mm']
        echo(f'{v.name}: RMSE x {rm["x"]:.2f}, y {rm["y"]:.2f}, z {rm["z"]:.2f} mm '
             f'({res["seconds"]:.0f} s)')
        (out / 'ablation.json').write_text(json.dumps(
            {'frames': frames, 'test_frames': test_frames, 'seed': seed, 'results': results,
             'shares_pct': shares(results)}, indent=2) + '\n')
        for name in ('collect', 'test'):     # the bags are large; the figures are kept
            shutil.rmtree(out / v.name.replace(' ', '_') / name, ignore_errors=True)
    return results


__all__ = ['Variant', 'markdown', 'run', 'run_variant', 'shares', 'table', 'variants']
