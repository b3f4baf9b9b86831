"""The paper's position model: standardized features -> three RBF SVRs for x, y, z (mm); and
beside it, when the training data hold every layer's pose, the shape head, its intervals and the
out-of-distribution guard (:mod:`inflasense_estimator.shape`).

Training uses scikit-learn (``make_pipeline(StandardScaler(), SVR(...))`` per axis, so the
scaler is refitted inside every cross-validation fold); prediction is plain numpy from the
learned arrays, so a model file is data only:

- ``MODEL.npz`` (``numpy.load(..., allow_pickle=False)``) holding ``mean``, ``std`` and per axis
  ``<a>_sv`` (support vectors, standardized space) and ``<a>_dual`` (dual coefficients), plus
  ``meta_json``: the UTF-8 bytes of a JSON object with the format and feature versions, S, the
  per-axis intercept, gamma, eps and C, and what the model was trained on.
- Format version 2 adds, optionally, the shape head (``shape_*`` arrays, ``meta.shape``) and the
  guard (``guard_reference``, ``meta.guard``); version 3 the weights of the SVRs in the shape
  head's point of interest (``shape_poi_blend``); version 4 the guard's disagreement check
  (``meta.guard.disagree_scale``, ``disagree_threshold``); version 5, optionally, the second
  moments of the head's held-out errors (``shape_error_cov``, which the lid fit's update
  uses). Version 1 files (the SVRs only), version 2 files (the weights 0: the head's own
  point), version 3 files (no disagreement check) and version 4 files (no error covariance)
  are still read; a file of a newer version is refused.

Loading checks every field (shapes, finite values, versions, S) and raises :class:`ModelError`
with a one-line message naming the file.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_common.errors import InflasenseError
from inflasense_features.features import FEATURE_VERSION, n_features

from .shape import Guard, ShapeHead, guard_from_arrays, head_from_arrays

MODEL_FORMAT = 'inflasense-svr'
MODEL_FORMAT_VERSION = 5
#: versions this build reads
READABLE_VERSIONS = (1, 2, 3, 4, 5)
AXES = ('x', 'y', 'z')


class ModelError(InflasenseError):
    """A model file that is missing, corrupt, or made for other features."""


@dataclass(frozen=True)
class SvrParams:
    """Hyperparameters of one RBF SVR (targets in mm, features standardized)."""

    eps: float
    C: float
    gamma: float


#: The paper's hyperparameters for S = 3.
PAPER_PARAMS: dict[str, SvrParams] = {
    'x': SvrParams(eps=0.96, C=112.5, gamma=0.060),
    'y': SvrParams(eps=0.96, C=112.5, gamma=0.060),
    'z': SvrParams(eps=1.00, C=189.0, gamma=0.005),
}


@dataclass(frozen=True)
class SvrAxis:
    """One learned regressor: f(z) = dual . exp(-gamma |sv - z|^2) + intercept (mm)."""

    support_vectors: np.ndarray    # (n_sv, n_features) float64, standardized space
    dual_coef: np.ndarray          # (n_sv,) float64
    intercept: float
    params: SvrParams


def make_pipeline_for(p: SvrParams, cache_mb: float = 1024.0) -> Any:
    """The scikit-learn pipeline of one axis (scaler fitted inside CV).

    A kernel cache big enough for 9000 samples (libsvm keeps float32 kernel rows: 9000^2 x 4 B
    = 324 MB) halves the fit time against libsvm's 200 MB default.
    """
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVR
    return make_pipeline(StandardScaler(), SVR(kernel='rbf', C=p.C, epsilon=p.eps,
                                               gamma=p.gamma, cache_size=cache_mb))


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shape a model (stored in the model file)."""
    import cv2
    import sklearn
    return {'numpy': np.__version__, 'scikit-learn': sklearn.__version__,
            'opencv': cv2.__version__}


@dataclass(frozen=True)
class Estimate:
    """What :meth:`PositionModel.estimate` gives for n standardized rows: the SVRs' point (n, 3)
    (mm), the shape head's outputs and their standard deviations (n, outputs) or None, the
    guard's score (n,) or None, and the disagreement of the two regressions (n,)."""

    xyz_mm: np.ndarray
    shape: np.ndarray | None
    shape_sd: np.ndarray | None
    score: np.ndarray | None
    disagreement: np.ndarray


class PositionModel:
    """Standardization + one SVR per axis, evaluated in numpy.

    Args:
        S: pooling grid size of the features it takes.
        mean, std: the standardization (``(features - mean) / std``).
        axes: ``{'x': SvrAxis, ...}``; any non-empty subset of x, y, z.
        meta: provenance (training bags, frame counts, CV scores, versions).
    """

    def __init__(self, S: int, mean: np.ndarray, std: np.ndarray,
                 axes: Mapping[str, SvrAxis], meta: Mapping[str, Any] | None = None,
                 shape: ShapeHead | None = None, guard: Guard | None = None) -> None:
        self.S = int(S)
        self.shape = shape
        self.guard = guard
        self.mean = np.asarray(mean, dtype=np.float64)
        self.std = np.asarray(std, dtype=np.float64)
        self.axes = {a: axes[a] for a in AXES if a in axes}
        self.meta = dict(meta or {})
        self._prepare()

    # The kernel distances of every axis come from one stacked matrix: x and y share gamma in
    # the paper and many support vectors, and one matrix-vector product is cheaper than three.
    def _prepare(self) -> None:
        self._inv_std = 1.0 / self.std
        self._sv = np.ascontiguousarray(np.vstack([ax.support_vectors
                                                   for ax in self.axes.values()]))
        self._sv_sq = np.einsum('ij,ij->i', self._sv, self._sv)
        self._slices: list[tuple[slice, float, np.ndarray, float]] = []
        start = 0
        for ax in self.axes.values():
            n = ax.support_vectors.shape[0]
            self._slices.append((slice(start, start + n), ax.params.gamma, ax.dual_coef,
                                 ax.intercept))
            start += n

    @property
    def axis_names(self) -> str:
        return ''.join(self.axes)

    @property
    def n_features(self) -> int:
        return n_features(self.S)

    def subset(self, axes: str) -> PositionModel:
        """A model that predicts only ``axes`` (e.g. 'z', the paper's 50 Hz mode).

        Raises:
            ModelError: an axis this model does not have.
        """
        missing = [a for a in axes if a not in self.axes]
        if not axes or missing:
            raise ModelError(f'axes {axes!r}: the model has only {self.axis_names!r}')
        guard = self.guard
        if guard is not None and guard.disagree_scale is not None and set(axes) != set(AXES):
            # the disagreement's threshold is one of all three axes' distance: off with fewer
            guard = dataclasses.replace(guard, disagree_scale=None, disagree_threshold=math.inf)
        return PositionModel(self.S, self.mean, self.std, {a: self.axes[a] for a in axes},
                             self.meta, self.shape, guard)

    def to_xyz(self, r_mm: np.ndarray) -> np.ndarray:
        """Positions (n, len(axes)) of :meth:`predict_mm` as (n, 3) x, y, z columns, NaN for
        an axis this model does not have."""
        r_mm = np.atleast_2d(r_mm)
        out = np.full((r_mm.shape[0], 3), np.nan)
        for k, a in enumerate(self.axes):
            out[:, AXES.index(a)] = r_mm[:, k]
        return out

    def standardize(self, X: np.ndarray) -> np.ndarray:
        """Raw feature rows -> the standardized space of the heads and the guard (2-D)."""
        X = np.asarray(X, dtype=np.float64)
        if X.shape[-1] != self.n_features or X.ndim > 2:
            raise ModelError(f'expected {self.n_features} features (S={self.S}), '
                             f'got shape {X.shape}')
        return (np.atleast_2d(X) - self.mean) * self._inv_std

    def predict_mm(self, X: np.ndarray) -> np.ndarray:
        """Positions (mm) of feature rows.

        Args:
            X: (n, 6 S^2) or (6 S^2,) raw (unstandardized) features.

        Returns:
            (n, len(axes)) or (len(axes),) float64, columns in x, y, z order.
        """
        one = np.ndim(X) == 1
        out = self.predict_standardized_mm(self.standardize(X))
        return out[0] if one else out

    def predict_standardized_mm(self, Z: np.ndarray) -> np.ndarray:
        """Positions (mm), (n, len(axes)), of rows already :meth:`standardize`-d (2-D)."""
        d2 = self._sv_sq[None, :] - 2.0 * (Z @ self._sv.T) + np.einsum('ij,ij->i', Z, Z)[:, None]
        np.maximum(d2, 0.0, out=d2)
        out = np.empty((Z.shape[0], len(self._slices)))
        for k, (sl, gamma, dual, b) in enumerate(self._slices):
            out[:, k] = np.exp(-gamma * d2[:, sl]) @ dual + b
        return out

    def estimate(self, Z: np.ndarray) -> Estimate:
        """Everything the model gives for rows already :meth:`standardize`-d (2-D), as
        estimator_node publishes it: the SVRs' point, and with a shape head its outputs (the
        point of interest blended with the SVRs') and their standard deviations, and with a
        guard the score and the disagreement (NaN without a head)."""
        xyz_mm = self.to_xyz(self.predict_standardized_mm(Z))     # NaN: no such axis
        score = None if self.guard is None else self.guard.score(Z)
        y = sd = None
        disagreement = np.full(Z.shape[0], np.nan)
        if self.shape is not None:
            y, sd = self.shape.predict(Z, score)
            if self.guard is not None:
                disagreement = self.guard.disagreement(xyz_mm, y)
            y = self.shape.blend_poi(y, xyz_mm)
        return Estimate(xyz_mm, y, sd, score, disagreement)

    # -- files --------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the model file (``.npz``, no pickle); returns its path."""
        path = Path(path)
        meta = dict(self.meta)
        meta.update({
            'format': MODEL_FORMAT, 'format_version': MODEL_FORMAT_VERSION,
            'feature_version': FEATURE_VERSION, 'S': self.S, 'n_features': self.n_features,
            'axes': {a: {'intercept': ax.intercept, 'gamma': ax.params.gamma,
                         'eps': ax.params.eps, 'C': ax.params.C,
                         'n_support': int(ax.support_vectors.shape[0])}
                     for a, ax in self.axes.items()},
        })
        if self.shape is not None:
            meta['shape'] = self.shape.meta()
        if self.guard is not None:
            meta['guard'] = self.guard.meta()
        arrays: dict[str, np.ndarray] = {
            'meta_json': np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8),
            'mean': self.mean, 'std': self.std}
        for a, ax in self.axes.items():
            arrays[f'{a}_sv'] = ax.support_vectors
            arrays[f'{a}_dual'] = ax.dual_coef
        for part in (self.shape, self.guard):
            if part is not None:
                arrays.update(part.arrays())
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, 'wb') as fh:   # a file object: numpy would otherwise append '.npz'
            np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, S: int | None = None) -> PositionModel:
        """Read and validate a model file.

        Args:
            path: the ``.npz`` written by :meth:`save`.
            S: refuse a model for another grid size (None: any).

        Raises:
            ModelError: missing, unreadable, inconsistent, or for other features.
        """
        path = Path(path)
        if not path.is_file():
            raise ModelError(f'{path}: no such model file')
        if not zipfile.is_zipfile(path):
            raise ModelError(f'{path}: not a model file (not an .npz archive)')
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ModelError(f'{path}: not a readable model file ({exc})') from None
        return _from_arrays(path, arrays, S)


def _from_arrays(path: Path, arrays: dict[str, np.ndarray], S: int | None) -> PositionModel:
    def fail(what: str) -> ModelError:
        return ModelError(f'{path}: {what}')

    try:
        meta = json.loads(arrays['meta_json'].astype(np.uint8).tobytes().decode())
    except KeyError:
        raise fail('no meta_json: not an inflasense model file') from None
    except (ValueError, UnicodeDecodeError):
        raise fail('corrupt metadata (meta_json is not JSON)') from None
    if not isinstance(meta, dict) or meta.get('format') != MODEL_FORMAT:
        raise fail('not an inflasense model file')
    version = meta.get('format_version')
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        *first, last = map(str, READABLE_VERSIONS)
        raise fail(f'model format version {version!r}, this build reads '
                   f'{", ".join(first)} and {last}')
    if meta.get('feature_version') != FEATURE_VERSION:
        raise fail(f'trained on feature version {meta.get("feature_version")!r}, '
                   f'these features are version {FEATURE_VERSION}')
    ms = meta.get('S')
    if not isinstance(ms, int) or isinstance(ms, bool) or ms < 1:
        raise fail(f'bad grid size S {ms!r}')
    if S is not None and ms != S:
        raise fail(f'model is for S={ms}, features have S={S}')
    nf = n_features(ms)
    if meta.get('n_features') != nf:
        raise fail(f'n_features {meta.get("n_features")!r} does not match S={ms} ({nf})')

    def arr(key: str, shape: tuple[int | None, ...]) -> np.ndarray:
        if key not in arrays:
            raise fail(f'missing array {key!r}')
        a = arrays[key]
        if a.dtype.kind not in 'fi' or a.ndim != len(shape) or any(
                want is not None and got != want
                for got, want in zip(a.shape, shape, strict=True)):
            raise fail(f'array {key!r} has shape {a.shape} {a.dtype}, expected {shape}')
        a = a.astype(np.float64)
        if not np.isfinite(a).all():
            raise fail(f'array {key!r} has non-finite values')
        return a

    mean, std = arr('mean', (nf,)), arr('std', (nf,))
    if (std <= 0).any():
        raise fail('standard deviations must be > 0')
    axes_meta = meta.get('axes')
    if not isinstance(axes_meta, dict) or not axes_meta or set(axes_meta) - set(AXES):
        raise fail(f'bad axes {axes_meta!r}')
    axes: dict[str, SvrAxis] = {}
    for a, am in axes_meta.items():
        try:
            vals = {k: float(am[k]) for k in ('intercept', 'gamma', 'eps', 'C')}
        except (KeyError, TypeError, ValueError):
            raise fail(f'axis {a}: intercept, gamma, eps and C expected') from None
        if not all(np.isfinite(list(vals.values()))) or vals['gamma'] <= 0:
            raise fail(f'axis {a}: bad values {vals}')
        sv = arr(f'{a}_sv', (None, nf))
        dual = arr(f'{a}_dual', (sv.shape[0],))
        if sv.shape[0] == 0:
            raise fail(f'axis {a}: no support vectors')
        axes[a] = SvrAxis(sv, dual, vals['intercept'],
                          SvrParams(vals['eps'], vals['C'], vals['gamma']))
    shape = guard = None
    if version >= 2 and meta.get('shape') is not None:
        if not isinstance(meta['shape'], dict):
            raise fail('bad shape metadata')
        shape = head_from_arrays(arrays, meta['shape'], nf, fail, with_blend=version >= 3,
                                 with_cov=version >= 5)
    if version >= 2 and meta.get('guard') is not None:
        if not isinstance(meta['guard'], dict):
            raise fail('bad guard metadata')
        guard = guard_from_arrays(arrays, meta['guard'], nf, fail, with_disagreement=version >= 4)
    extra = {k: v for k, v in meta.items() if k not in ('axes', 'shape', 'guard')}
    return PositionModel(ms, mean, std, axes, extra, shape, guard)


# -- training ---------------------------------------------------------------------------------

def pipeline_to_axis(pipe: Any, params: SvrParams) -> tuple[SvrAxis, np.ndarray, np.ndarray]:
    """A fitted (StandardScaler, SVR) pipeline -> (SvrAxis, scaler mean, scaler std)."""
    scaler, svr = pipe[0], pipe[-1]
    axis = SvrAxis(np.asarray(svr.support_vectors_, dtype=np.float64).copy(),
                   np.asarray(svr.dual_coef_, dtype=np.float64).ravel().copy(),
                   float(svr.intercept_[0]), params)
    return axis, np.asarray(scaler.mean_, float), np.asarray(scaler.scale_, float)


def fit_model(X: np.ndarray, Y_mm: np.ndarray, S: int,
              params: Mapping[str, SvrParams] | None = None, *, n_jobs: int = 2,
              axes: Sequence[str] = AXES, meta: Mapping[str, Any] | None = None
              ) -> PositionModel:
    """Fit standardization and one SVR per axis.

    Args:
        X: (n, 6 S^2) features.
        Y_mm: (n, 3) ground truth x, y, z in mm.
        S: grid size of the features.
        params: per-axis hyperparameters (default: the paper's).
        n_jobs: axes fitted in parallel threads (libsvm releases the GIL).
        axes: which axes to fit.
        meta: provenance to store; ``fit_s`` (wall time of the fit) is added.
    """
    from joblib import Parallel, delayed
    X = np.asarray(X, dtype=np.float64)
    Y_mm = np.asarray(Y_mm, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != n_features(S) or Y_mm.shape != (X.shape[0], 3):
        raise ModelError(f'fit: X {X.shape} and Y {Y_mm.shape} do not fit S={S}')
    params = dict(params or PAPER_PARAMS)
    col = {a: i for i, a in enumerate(AXES)}

    def one(a: str) -> Any:
        return make_pipeline_for(params[a]).fit(X, Y_mm[:, col[a]])

    # z first: it usually keeps the most support vectors, so with 2 workers it runs beside x
    # and then y instead of being the lone tail of the batch.
    order = sorted(axes, key=lambda a: a != 'z')
    t0, cpu0 = time.perf_counter(), time.process_time()
    fitted = Parallel(n_jobs=min(n_jobs, len(axes)), backend='threading')(
        delayed(one)(a) for a in order)
    fit_s = time.perf_counter() - t0
    fit_cpu_s = time.process_time() - cpu0
    pipes = [fitted[order.index(a)] for a in axes]
    out: dict[str, SvrAxis] = {}
    mean = std = None
    for a, pipe in zip(axes, pipes, strict=True):
        out[a], mean, std = pipeline_to_axis(pipe, params[a])
    info = dict(meta or {})
    info.update({'fit_s': round(fit_s, 3), 'fit_cpu_s': round(fit_cpu_s, 3),
                 'n_train': int(X.shape[0]),
                 'versions': library_versions()})
    return PositionModel(S, mean, std, out, info)
