"""Training the position model from bags, and the 5-fold cross-validated search over S and the
SVR hyperparameters.

The search runs one successive-halving grid search (scikit-learn's ``HalvingGridSearchCV``)
per axis and grid size: candidates are first scored on small subsets of the data and only the
best third goes on to three times as many samples, so the full 5-fold evaluation on all the
data is paid for a few candidates only. Grids are centred on the paper's values; gamma is given
relative to the paper's S = 3 (54 features) and scaled by 54 / (6 S^2) for other S, because the
squared distance of standardized features grows with their number.
"""
from __future__ import annotations

import csv
import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_features.features import n_features

from .dataset import Dataset, DatasetError
from .model import AXES, PAPER_PARAMS, PositionModel, SvrParams, fit_model, make_pipeline_for
from .shape import (
    N_LAYERS,
    OUTPUTS,
    calibrate,
    error_moments,
    fit_disagreement,
    fit_guard,
    fit_poi_blend,
    fit_shape_head,
    layer_slice,
    output_names,
    tilt_error_deg,
)

#: the shape head's kernel width at S = 3 (54 features; scaled by 54 / (6 S^2) like the SVRs'),
#: its ridge and landmarks: the best of a comparison on a 9000-frame collect run
#: (docs/estimator.md)
SHAPE_GAMMA_S3 = 0.015
SHAPE_ALPHA = 0.03
SHAPE_LANDMARKS = 2000

#: Multipliers of the paper's (eps, C, gamma) explored by ``--search``.
#: 3 x 3 x 3 = 27 candidates halve to 9, 3 and one survivor (factor 3): only that one is
#: scored on all the data, which costs about half of what 18 candidates (2 survivors) do.
SEARCH_EPS = (0.25, 0.5, 1.0)
SEARCH_C = (0.33, 1.0, 3.0)
SEARCH_GAMMA = (0.33, 1.0, 3.0)


def scaled_params(p: SvrParams, S: int) -> SvrParams:
    """The paper's S = 3 parameters carried to grid size S (gamma by 54 / (6 S^2))."""
    return SvrParams(p.eps, p.C, p.gamma * n_features(3) / n_features(S))


def default_params(S: int) -> dict[str, SvrParams]:
    """Per-axis hyperparameters for S without a search: the paper's, gamma scaled."""
    return {a: scaled_params(PAPER_PARAMS[a], S) for a in AXES}


@dataclass
class SearchRow:
    """One candidate of the search, as scored at the last halving step it reached."""

    axis: str
    S: int
    eps: float
    C: float
    gamma: float
    n_samples: int
    rmse_mm: float
    rmse_std_mm: float
    final: bool              # reached the last step (scored on all the data)


@dataclass
class SearchResult:
    """Best hyperparameters per (S, axis) and all scored candidates."""

    rows: list[SearchRow] = field(default_factory=list)
    best: dict[int, dict[str, SearchRow]] = field(default_factory=dict)
    seconds: float = 0.0
    cpu_s: float = 0.0       # CPU time of all threads: wall time on an idle machine ~ cpu_s / 2
    seconds_per_S: dict[int, float] = field(default_factory=dict)

    def best_S(self) -> int:
        """The S whose best per-axis CV RMSEs have the smallest sum of squares."""
        return min(self.best, key=lambda s: sum(r.rmse_mm ** 2 for r in self.best[s].values()))

    def params(self, S: int) -> dict[str, SvrParams]:
        return {a: SvrParams(r.eps, r.C, r.gamma) for a, r in self.best[S].items()}

    def table(self) -> str:
        """Printable table: per S the best CV RMSE per axis and its (eps, C, gamma)."""
        lines = [f'{"S":>2} {"feat":>4}  ' + '  '.join(
            f'{a + " rmse_mm":>10} {"eps":>5} {"C":>7} {"gamma":>8}' for a in AXES)]
        for s in sorted(self.best):
            cells = []
            for a in AXES:
                r = self.best[s][a]
                cells.append(f'{r.rmse_mm:10.3f} {r.eps:5.2f} {r.C:7.1f} {r.gamma:8.4f}')
            lines.append(f'{s:>2} {n_features(s):>4}  ' + '  '.join(cells))
        per = ', '.join(f'S={s} {t:.0f} s' for s, t in sorted(self.seconds_per_S.items()))
        lines.append(f'best S = {self.best_S()} (5-fold CV, {self.seconds:.0f} s wall: {per}; '
                     f'{self.cpu_s:.0f} s CPU)')
        return '\n'.join(lines)

    def write_csv(self, path: str | Path) -> None:
        with open(path, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['axis', 'S', 'eps', 'C', 'gamma', 'n_samples', 'cv_rmse_mm',
                        'cv_rmse_std_mm', 'final', 'best'])
            for r in self.rows:
                best = self.best.get(r.S, {}).get(r.axis) is r
                w.writerow([r.axis, r.S, r.eps, r.C, f'{r.gamma:.6g}', r.n_samples,
                            f'{r.rmse_mm:.4f}', f'{r.rmse_std_mm:.4f}', int(r.final), int(best)])


def _halving_fits(n_candidates: int, factor: int, splits: int) -> int:
    iters = 1 + int(math.floor(math.log(n_candidates, factor))) if n_candidates > 1 else 1
    return splits * sum(math.ceil(n_candidates / factor ** i) for i in range(iters))


def search(data: Dataset, sizes: Sequence[int] = (1, 2, 3, 4), *, folds: int = 5,
           n_jobs: int = 2, factor: int = 3, seed: int = 0, progress: bool = True,
           eps_mult: Sequence[float] = SEARCH_EPS, C_mult: Sequence[float] = SEARCH_C,
           gamma_mult: Sequence[float] = SEARCH_GAMMA) -> SearchResult:
    """K-fold successive-halving grid search per (S, axis) around the paper's values.

    Args:
        data: a dataset holding features for every S in ``sizes``.
        sizes: grid sizes to compare.
        folds: CV folds (the paper: 5).
        n_jobs: parallel fits (threads; libsvm releases the GIL).
        factor: halving factor.
    """
    from joblib import parallel_backend
    from sklearn.experimental import enable_halving_search_cv  # noqa: F401
    from sklearn.model_selection import HalvingGridSearchCV, KFold
    from tqdm import tqdm

    result = SearchResult()
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    n_cand = len(eps_mult) * len(C_mult) * len(gamma_mult)
    total = len(sizes) * len(AXES) * _halving_fits(n_cand, factor, folds)
    bar = tqdm(total=total, desc='search', unit='fit', disable=not progress, file=sys.stderr)
    lock = threading.Lock()

    def scorer(est: Any, X: np.ndarray, y: np.ndarray) -> float:
        # called once per fitted fold: the progress bar counts fits through it
        err = est.predict(X) - y
        with lock:
            bar.update()
        return -float(np.sqrt(np.mean(err ** 2)))

    cv = KFold(folds, shuffle=True, random_state=seed)
    col = {a: i for i, a in enumerate(AXES)}
    for s in sizes:
        t_s = time.perf_counter()
        X = data.features[s]
        result.best[s] = {}
        for a in AXES:
            base = scaled_params(PAPER_PARAMS[a], s)
            grid = {'svr__epsilon': [base.eps * m for m in eps_mult],
                    'svr__C': [base.C * m for m in C_mult],
                    'svr__gamma': [base.gamma * m for m in gamma_mult]}
            bar.set_postfix_str(f'S={s} {a}')
            hs = HalvingGridSearchCV(make_pipeline_for(base), grid, factor=factor, cv=cv,
                                     scoring=scorer, min_resources='exhaust',
                                     random_state=seed, refit=False, n_jobs=n_jobs,
                                     return_train_score=False,
                                     error_score='raise')
            with parallel_backend('threading', n_jobs=n_jobs):
                hs.fit(X, data.y_mm[:, col[a]])
            res = hs.cv_results_
            last = int(np.max(res['iter']))
            rows_by_cand: dict[tuple, SearchRow] = {}
            for k in range(len(res['params'])):
                p = res['params'][k]
                key = (p['svr__epsilon'], p['svr__C'], p['svr__gamma'])
                row = SearchRow(a, s, key[0], key[1], key[2], int(res['n_resources'][k]),
                                -float(res['mean_test_score'][k]),
                                float(res['std_test_score'][k]), int(res['iter'][k]) == last)
                rows_by_cand[key] = row      # later iterations overwrite earlier ones
            rows = list(rows_by_cand.values())
            result.rows.extend(rows)
            result.best[s][a] = min((r for r in rows if r.final), key=lambda r: r.rmse_mm)
        result.seconds_per_S[s] = time.perf_counter() - t_s
    bar.close()
    result.seconds = time.perf_counter() - t0
    result.cpu_s = time.process_time() - cpu0
    return result


@dataclass
class TrainReport:
    """What ``train`` did: the data, the fit, the search, the model file."""

    model_path: Path
    model: PositionModel
    data: Dataset
    features_s: float
    fit_s: float
    search: SearchResult | None = None
    shape_cv: dict[str, Any] | None = None
    shape_s: float = 0.0
    shape_asked: bool = True

    def text(self) -> str:
        lines = [f'trained on {self.data.summary()}']
        for b in self.data.per_bag:
            lines.append(f'  {b["bag"]}: {b["images"]} images, {b["pairs"]} pairs, '
                         f'{b["dropped"]} dropped, {b["rejected"]} bad')
        lines.append(f'features {self.features_s:.1f} s; fit of {len(self.model.axes)} SVRs on '
                     f'{self.data.n} samples {self.fit_s:.1f} s '
                     f'({self.model.meta.get("fit_cpu_s", float("nan")):.1f} s CPU)')
        for a, ax in self.model.axes.items():
            p = ax.params
            lines.append(f'  {a}: eps {p.eps:.3g} C {p.C:.4g} gamma {p.gamma:.4g}, '
                         f'{ax.support_vectors.shape[0]} support vectors')
        if self.search is not None:
            lines.append(self.search.table())
        if self.shape_cv is not None:
            cv = self.shape_cv
            lines.append(f'shape head and guard {self.shape_s:.1f} s; out-of-fold (5 blocks in '
                         f'time): poi RMSE ' + ' / '.join(f'{v:.2f}' for v in cv['poi_rmse_mm'])
                         + ' mm, layer centres ' + ' / '.join(f'{v:.2f}' for v in
                                                              cv['layer_rmse_mm'])
                         + f' mm, lid tilt {cv["lid_tilt_rmse_deg"]:.2f} deg; guard threshold '
                         f'{cv["guard_threshold"]:.3g}')
            if 'guard_disagree_threshold' in cv:
                lines.append('guard disagreement check (SVRs vs shape head, calibration runs): '
                             'spread ' + ' / '.join(f'{v:.2f}' for v in
                                                    cv['guard_disagree_scale_mm'])
                             + f' mm, threshold {cv["guard_disagree_threshold"]:.3g}')
            if 'poi_blend' in cv:
                b = cv['poi_blend']

                def mm(key: str) -> str:
                    return ' / '.join(f'{v:.2f}' for v in b[key])
                lines.append('point of interest: the SVRs weigh ' + ' / '.join(
                    f'{v:.2f}' for v in b['weights']) + ' (x / y / z) beside the shape head; '
                    f'on the calibration runs RMSE {mm("blend_rmse_mm")} mm (head '
                    f'{mm("head_rmse_mm")}, SVRs {mm("svr_rmse_mm")})')
        elif self.model.shape is None and self.shape_asked:
            lines.append('no /mocap/shape in the bags: the model has no shape head and no guard')
        lines.append(f'model (S={self.model.S}) written to {self.model_path}')
        return '\n'.join(lines)


def train(bags: Sequence[str | Path], out: str | Path, *, S: int = 3, do_search: bool = False,
          sizes: Sequence[int] = (1, 2, 3, 4), workers: int = 2, progress: bool = True,
          params: Mapping[str, SvrParams] | None = None,
          log: Callable[[str], None] | None = None,
          cache_dir: str | Path | None = None, shape: bool = True,
          calibration: Sequence[str | Path] = ()) -> TrainReport:
    """Read the bags, optionally search, fit and write the model file.

    With ``do_search`` the model gets the S and per-axis parameters with the best CV score and
    the search table is written beside it (``<model stem>_search.csv``); otherwise S and the
    paper's parameters (gamma scaled for S != 3) are used. ``calibration``: held-out bags (with
    /mocap/shape) of other sessions for the shape head's intervals.
    """
    from .dataset import load_dataset
    out = Path(out)
    if out.exists():
        raise FileExistsError(f'{out} exists already, not overwriting')
    if calibration and not shape:
        raise DatasetError('calibration bags are for the shape head, which --no-shape leaves '
                           'out')
    say = log or (lambda _m: None)
    grid_sizes = tuple(sorted(set(sizes))) if do_search else (int(S),)
    t0 = time.perf_counter()
    data = load_dataset(bags, grid_sizes, workers=workers, progress=progress,
                        cache_dir=cache_dir)
    features_s = time.perf_counter() - t0
    say(f'{data.summary()} (features {features_s:.1f} s)')
    found = None
    if do_search:
        found = search(data, grid_sizes, n_jobs=workers, progress=progress)
        S = found.best_S()
        params = found.params(S)
        found.write_csv(out.with_name(out.stem + '_search.csv'))
    params = dict(params or default_params(S))
    meta = {'bags': [str(b) for b in bags], 'images': data.images, 'pairs': data.n,
            'dropped': data.dropped, 'rejected': data.rejected, 'per_bag': data.per_bag,
            'features_s': round(features_s, 2)}
    if found is not None:
        meta['cv_rmse_mm'] = {a: r.rmse_mm for a, r in found.best[S].items()}
        meta['search_s'] = round(found.seconds, 1)
    model = fit_model(data.features[S], data.y_mm, S, params, n_jobs=workers, meta=meta)
    cv = None
    shape_s = 0.0
    if calibration and not (shape and data.shape is not None):
        raise DatasetError('calibration bags are for the shape head: the training bags need '
                         '/mocap/shape')
    if shape and data.shape is not None:
        t1 = time.perf_counter()
        held = []
        for bag in calibration:
            cal = load_dataset([bag], (S,), workers=workers, progress=progress,
                               cache_dir=cache_dir)
            if cal.shape is None:
                raise DatasetError(f'{bag}: a calibration bag needs /mocap/shape')
            Yc = np.hstack([cal.y_mm, cal.shape])
            keep = np.isfinite(Yc).all(axis=1)
            held.append((cal.features[S][keep], Yc[keep]))
        Y = np.hstack([data.y_mm, data.shape])
        keep = np.isfinite(Y).all(axis=1)      # images with every layer's ground truth
        model, cv = fit_shape(model, data.features[S][keep], Y[keep], progress=progress,
                              calibration=held)
        shape_s = time.perf_counter() - t1
        model.meta['shape_cv'] = cv
    model.save(out)
    return TrainReport(out, model, data, features_s, float(model.meta['fit_s']), found, cv,
                       shape_s, shape)


#: pattern-feature combinations compared by ``train --compare-features``: (name, grid sizes,
#: filters kept of G, A, D, E, C, M)
FEATURE_COMBOS: tuple[tuple[str, tuple[int, ...], str], ...] = (
    ('S=3, all six filters (the paper)', (3,), 'GADECM'),
    ('S=2, all six', (2,), 'GADECM'),
    ('S=4, all six', (4,), 'GADECM'),
    ('S=2+3+4, all six', (2, 3, 4), 'GADECM'),
    ('S=3, no edges (G A D E M)', (3,), 'GADEM'),
    ('S=4, grey and threshold (G A)', (4,), 'GA'),
)


def combo_features(data: Dataset, sizes: Sequence[int], filters: str) -> np.ndarray:
    """The feature columns of a combination: per grid size the kept filters' S x S blocks."""
    from inflasense_features.features import FILTER_NAMES
    parts = []
    for s in sizes:
        X = data.features[s]
        for k, name in enumerate(FILTER_NAMES):
            if name in filters:
                parts.append(X[:, k * s * s:(k + 1) * s * s])
    return np.hstack(parts)


def compare_features(data: Dataset, combos=FEATURE_COMBOS, *, progress: bool = True
                     ) -> list[dict[str, Any]]:
    """Blocked 5-fold CV of the shape head per pattern-feature combination.

    Each combination's features are standardized and the head's gamma scaled by 54 / (number
    of features), as for the SVRs. Returns one row per combination.
    """
    from tqdm import tqdm
    if data.shape is None:
        raise DatasetError('comparing features needs /mocap/shape in the bags')
    Y = np.hstack([data.y_mm, data.shape])
    rows = []
    for name, sizes, filters in tqdm(combos, desc='features', unit='combination',
                                     disable=not progress, file=sys.stderr):
        X = combo_features(data, sizes, filters)
        std = X.std(axis=0)
        Z = (X - X.mean(axis=0)) / np.where(std > 0, std, 1.0)
        t0 = time.perf_counter()
        _head, oof = fit_shape_head(Z, Y, gamma=SHAPE_GAMMA_S3 * n_features(3) / X.shape[1],
                                    alpha=SHAPE_ALPHA, landmarks=SHAPE_LANDMARKS)
        rows.append({'features': name, 'n_features': int(X.shape[1]),
                     'seconds': round(time.perf_counter() - t0, 1), **shape_cv_summary(oof, Y)})
    return rows


def compare_table(rows: Sequence[dict[str, Any]]) -> str:
    """The comparison as a Markdown table."""
    lines = ['| features | n | poi x / y / z (mm) | layer centres, base up (mm) '
             '| lid tilt (deg) |', '|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["features"]} | {r["n_features"]} | '
                     + ' / '.join(f'{v:.2f}' for v in r['poi_rmse_mm']) + ' | '
                     + ' / '.join(f'{v:.2f}' for v in r['layer_rmse_mm'])
                     + f' | {r["lid_tilt_rmse_deg"]:.2f} |')
    return '\n'.join(lines)


def compare_document(table: str, bags: Sequence[str | Path], pairs: int) -> str:
    """The comparison as a Markdown document, saying how it was made."""
    return '\n'.join([
        '# Pattern-feature combinations for the shape head', '',
        'Generated by `inflasense train BAG -o MODEL --compare-features FILE` on '
        + ', '.join(f'`{b}`' for b in bags) + f' ({pairs} images). Out-of-fold RMSE of the '
        'shape head (docs/estimator.md) in 5 contiguous blocks of time, per combination of '
        'grid sizes and filters (G grey, A adaptive threshold, D, E its dilation and erosion, '
        'C Canny edges, M bright threshold). Do not edit: re-running replaces this file.', '',
        table, ''])


def shape_cv_summary(oof: np.ndarray, Y: np.ndarray) -> dict[str, Any]:
    """Out-of-fold errors of the shape head: poi RMSE per axis, each layer's 3-D centre RMSE,
    the lid's tilt RMSE."""
    err = oof - Y
    n_layers = (Y.shape[1] - 3) // 6
    lay = [float(np.sqrt(np.mean(np.sum(err[:, layer_slice(i)][:, :3] ** 2, axis=1))))
           for i in range(n_layers)]
    lid = layer_slice(n_layers - 1)
    tilt = tilt_error_deg(oof[:, lid][:, 3:], Y[:, lid][:, 3:])
    return {'poi_rmse_mm': [float(v) for v in np.sqrt(np.mean(err[:, :3] ** 2, axis=0))],
            'layer_rmse_mm': lay, 'lid_tilt_rmse_deg': float(np.sqrt(np.mean(tilt ** 2)))}


def fit_shape(model: PositionModel, X: np.ndarray, Y: np.ndarray, *, progress: bool = True,
              gamma: float | None = None, alpha: float = SHAPE_ALPHA,
              landmarks: int = SHAPE_LANDMARKS,
              calibration: Sequence[tuple[np.ndarray, np.ndarray]] = ()
              ) -> tuple[PositionModel, dict[str, Any]]:
    """``model`` with a shape head and a guard fitted on raw features X and targets Y
    (poi mm, then per layer centre mm and rotation vector deg, as :data:`OUTPUTS`).

    ``calibration``: (X, Y) of held-out runs of other sessions for the intervals (besides the
    training run's out-of-fold errors).

    Returns:
        (the model, the out-of-fold summary for the report and the model file).
    """
    from tqdm import tqdm
    n_layers = (Y.shape[1] - 3) // 6
    if Y.shape[1] != 3 + 6 * n_layers or n_layers < 1:
        raise ValueError(f'shape targets: {Y.shape[1]} columns, expected 3 + 6 per layer')
    outputs = OUTPUTS if n_layers == N_LAYERS else output_names(n_layers)
    Z = model.standardize(X)
    g = SHAPE_GAMMA_S3 * n_features(3) / n_features(model.S) if gamma is None else gamma
    folds = 5
    with tqdm(total=folds + 1, desc='shape head', unit='fit', disable=not progress,
              file=sys.stderr, leave=False) as bar:
        head, oof = fit_shape_head(Z, Y, gamma=g, alpha=alpha, landmarks=landmarks,
                                   folds=folds, outputs=outputs, progress=bar.update)
    guard, guard_oof = fit_guard(Z, folds=folds)
    runs = []
    for Xc, Yc in calibration:
        Zc = model.standardize(Xc)
        runs.append((Yc, head.predict(Zc)[0], model.to_xyz(model.predict_standardized_mm(Zc)),
                     guard.score(Zc)))
    blend: dict[str, Any] = {}
    held = []
    if runs:
        # the SVRs' weight in the point of interest, from the calibration runs: their errors
        # are another session's, as a test run's will be
        yc, yh, ys = (np.vstack([r[k] for r in runs]) for k in range(3))
        head.poi_blend = fit_poi_blend(yh[:, :3] - yc[:, :3], ys - yc[:, :3])
        # the guard's second check: how far the SVRs' point and the head's part on other
        # sessions' runs
        guard.disagree_scale, guard.disagree_threshold = fit_disagreement(ys, yh)
        yb = head.blend_poi(yh, ys)
        # the intervals of what is published: the blended point (and lid), pooled over the runs
        held = [(yb - yc, np.concatenate([r[3] for r in runs]))]

        def rmse(y: np.ndarray) -> list[float]:
            return [float(v) for v in np.sqrt(np.nanmean((y - yc[:, :3]) ** 2, axis=0))]
        blend = {'weights': [float(v) for v in head.poi_blend], 'head_rmse_mm': rmse(yh[:, :3]),
                 'svr_rmse_mm': rmse(ys), 'blend_rmse_mm': rmse(yb[:, :3])}
    intervals = calibrate(head, oof - Y, guard_oof, held)
    # how the outputs' errors go together: another session's (the calibration runs') where
    # there are such runs, else the training run's out-of-fold errors
    err = -held[0][0] if held else Y - oof
    head.error_cov = error_moments(err)
    cv = shape_cv_summary(oof, Y)
    if blend:
        cv['poi_blend'] = blend
    if guard.disagree_scale is not None:
        cv['guard_disagree_threshold'] = guard.disagree_threshold
        cv['guard_disagree_scale_mm'] = [float(v) for v in guard.disagree_scale]
    cv.update({'guard_threshold': guard.threshold,
               'guard_oof_median': float(np.median(guard_oof)),
               'interval_q90': [float(v) for v in head.q90], 'intervals': intervals})
    meta = dict(model.meta)
    meta['train_range_mm'] = {a: [float(Y[:, i].min()), float(Y[:, i].max())]
                              for i, a in enumerate('xyz')}
    return PositionModel(model.S, model.mean, model.std, model.axes, meta, head, guard), cv
