"""The whole stack from one image: every layer's pose, with calibrated intervals and a guard.

Three parts of a model file besides the paper's SVRs (:mod:`inflasense_estimator.model`):

- :class:`ShapeHead`: one multi-output kernel ridge regression over the same standardized
  features. The RBF kernel is approximated on ``m`` landmarks drawn from the training data
  (Nystroem); the head's weights fold the landmarks' whitening in, so a prediction is one kernel
  row (m exponentials) and one product with an (m, n_outputs) matrix. Its outputs
  (:data:`OUTPUTS`): the point of interest (mm) and, per layer from the base up (the lid last),
  the centre (mm) and the orientation as a rotation vector (deg; x, y are the tilts, z the turn
  about the actuator's axis).
- Calibrated intervals: split conformal calibration. Each output's interval is ``q s(x)``,
  where ``s(x) = max(1, d(x) / d_ref)`` grows with the image's distance ``d`` from the training
  data (the guard's score; ``d_ref`` its 90 % quantile on held-out training data, so nine in
  ten ordinary images keep the plain width) and ``q`` is the
  conformal quantile of ``|error| / s`` on held-out data: out-of-fold errors of the training run
  (cut into contiguous blocks of time, each predicted by a head fitted on the others: a block is
  a stretch of the run the fit never saw, as a new run is) or, when given, the errors on
  calibration runs of other sessions (:func:`calibrate`), which then set it. The published
  standard deviation is ``q s(x) / 1.645``, the sigma of a normal whose central 90 % interval
  is that one.
- :class:`Guard`: the image's distance from the training data, the mean Euclidean distance of
  its whitened features (the standardized features rotated onto the training data's principal
  axes and scaled to unit variance along each, so that a change along a direction the
  training data hardly vary in counts as much as one along the widest) to their ``k`` nearest
  neighbours in a reference subset of the training features. Its threshold is learned the
  same out-of-fold way: a high quantile of the held-out blocks' scores against the other
  blocks' references, times a margin.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

N_LAYERS = 4
#: z of the normal's 5 % / 95 % points: a 90 % central interval is +-1.645 sigma
Z90 = 1.6448536269514722
LAYER_FIELDS = ('x', 'y', 'z', 'rx', 'ry', 'rz')
#: the quantile of the held-out guard scores from which the intervals widen
SCALE_QUANTILE = 0.9
#: the narrowest interval half-width (mm or deg)
Q90_FLOOR = 1e-3


def output_names(n_layers: int = N_LAYERS) -> tuple[str, ...]:
    """Names of the shape head's outputs: poi.x..z, then layer<i>.x, y, z, rx, ry, rz."""
    return (('poi.x', 'poi.y', 'poi.z')
            + tuple(f'layer{i}.{f}' for i in range(n_layers) for f in LAYER_FIELDS))


OUTPUTS = output_names()


def layer_slice(i: int) -> slice:
    """Columns of layer ``i`` in the output vector."""
    return slice(3 + 6 * i, 9 + 6 * i)


# -- orientations as rotation vectors ----------------------------------------------------------

def quat_to_rotvec_deg(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) -> (n, 3) rotation vectors (deg); a row that is not a
    rotation (NaN, as an occluded Vicon subject's, or all zero) gives NaN."""
    from scipy.spatial.transform import Rotation
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0)
    out = np.full((q.shape[0], 3), np.nan)
    if ok.any():
        out[ok] = np.degrees(Rotation.from_quat(q[ok]).as_rotvec())
    return out


def rotvec_deg_to_quat(r: np.ndarray) -> np.ndarray:
    """(n, 3) rotation vectors (deg) -> (n, 4) quaternions (x, y, z, w)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(np.radians(np.atleast_2d(r))).as_quat()


def tilt_error_deg(r_est: np.ndarray, r_true: np.ndarray) -> np.ndarray:
    """Angle (deg) between the layer normals (the rotated z axes) of two rotation-vector arrays;
    NaN where either row has a NaN.

    The tilt, not the turn about the axis: a layer turned about its own normal has no tilt
    error.
    """
    from scipy.spatial.transform import Rotation
    a, b = np.atleast_2d(r_est), np.atleast_2d(r_true)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    out = np.full(ok.shape[0], np.nan)
    if ok.any():
        za = Rotation.from_rotvec(np.radians(a[ok])).apply([0.0, 0.0, 1.0])
        zb = Rotation.from_rotvec(np.radians(b[ok])).apply([0.0, 0.0, 1.0])
        out[ok] = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', za, zb), -1.0, 1.0)))
    return out


# -- the kernel head ---------------------------------------------------------------------------

def rbf_rows(Z: np.ndarray, centers: np.ndarray, centers_sq: np.ndarray, gamma: float
             ) -> np.ndarray:
    """exp(-gamma |z - c|^2) for every row of Z against every landmark."""
    d2 = centers_sq[None, :] - 2.0 * (Z @ centers.T) + np.einsum('ij,ij->i', Z, Z)[:, None]
    np.maximum(d2, 0.0, out=d2)
    return np.exp(-gamma * d2)


@dataclass
class ShapeHead:
    """Kernel ridge regression on Nystroem landmarks, with a scale head for the intervals.

    ``predict`` returns (values, standard deviations) in the units of :data:`OUTPUTS`.
    """

    centers: np.ndarray        # (m, n_features) standardized landmarks
    weights: np.ndarray        # (m, n_out): whitening folded into the ridge coefficients
    intercept: np.ndarray      # (n_out,)
    q90: np.ndarray            # (n_out,) conformal half-widths of the 90 % intervals at s = 1
    score_ref: float           # d_ref of the scale s(x) = max(1, d / d_ref)
    gamma: float
    alpha: float
    outputs: tuple[str, ...] = OUTPUTS
    #: per axis x, y, z, the weight of the SVRs' point of interest in the published one
    #: (:meth:`blend_poi`; 0: the head's own)
    poi_blend: np.ndarray | None = None
    #: (n_out, n_out) second moments of the published outputs' held-out errors (truth - head),
    #: how the layers' errors go together (:meth:`condition_on_lid`); None: not known
    error_cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.centers_sq = np.einsum('ij,ij->i', self.centers, self.centers)
        self.poi_blend = (np.zeros(3) if self.poi_blend is None
                          else np.asarray(self.poi_blend, dtype=np.float64).reshape(3))

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def n_layers(self) -> int:
        return (self.n_outputs - 3) // 6

    def blend_poi(self, y: np.ndarray, svr_mm: np.ndarray) -> np.ndarray:
        """The outputs ``y`` (n, n_out) of :meth:`predict` with the point of interest moved
        toward the SVRs' estimate ``svr_mm`` (n, 3; NaN for an axis without an SVR) by
        ``poi_blend`` per axis, and the lid's centre moved with it (the point of interest is on
        the lid). With the weights at 0, or no SVR for an axis, ``y`` is unchanged there."""
        delta = self.poi_blend * (np.asarray(svr_mm, dtype=np.float64) - y[:, :3])
        delta = np.where(np.isfinite(delta), delta, 0.0)
        out = np.array(y, dtype=np.float64)
        out[:, :3] += delta
        lid = layer_slice(self.n_layers - 1).start
        out[:, lid:lid + 3] += delta
        return out

    def kernel(self, Z: np.ndarray) -> np.ndarray:
        return rbf_rows(Z, self.centers, self.centers_sq, self.gamma)

    def condition_on_lid(self, y: np.ndarray, sd: np.ndarray, lid: np.ndarray,
                         lid_sd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One output row ``y`` (with its standard deviations ``sd``) updated by a measurement
        of the lid: ``lid`` its centre (mm) and tilt (rotation vector x, y, deg), ``lid_sd``
        their standard deviations (the lid fit's).

        The head's errors are taken as normal with the covariance :attr:`error_cov` scaled
        to this image's intervals (``sd``), and every layer's outputs are conditioned on the
        measurement (the Kalman update): the lid moves toward it, the rings by as much as their
        errors went with the lid's on held-out data. The point of interest is left as it is
        (its intervals are calibrated as published). Each updated output's standard deviation
        is its calibrated one times the square root of the update's variance ratio (posterior
        over prior), so one the update does not reach keeps its calibrated value. Without
        ``error_cov``, the outputs' variances alone: the lid alone moves. Returns the updated
        (y, sd)."""
        n_out = len(y)
        base = self.q90 / Z90
        if self.error_cov is not None:
            s = float(sd[-1] / base[-1]) if base[-1] > 0 else 1.0
            P = self.error_cov * s * s
        else:
            P = np.diag(np.asarray(sd, dtype=np.float64) ** 2)
        cols = layer_slice(self.n_layers - 1).start + np.arange(5)
        Hm = np.zeros((5, n_out))
        Hm[np.arange(5), cols] = 1.0
        S = Hm @ P @ Hm.T + np.diag(np.asarray(lid_sd, dtype=np.float64) ** 2)
        K = P @ Hm.T @ np.linalg.inv(S)
        K[:3] = 0.0                      # the point of interest keeps its calibrated intervals
        out = np.asarray(y, dtype=np.float64) + K @ (np.asarray(lid, dtype=np.float64)
                                                     - y[cols])
        prior = np.diag(P)
        var = prior - np.einsum('ij,jk,ik->i', K, Hm, P)
        # each calibrated standard deviation shrinks as the update shrinks its variance; one
        # the update does not reach keeps its calibrated value
        ratio = np.ones_like(prior)
        np.divide(np.clip(var, 0.0, None), prior, out=ratio, where=prior > 0)
        out_sd = np.array(sd, dtype=np.float64)
        out_sd[3:] = out_sd[3:] * np.sqrt(ratio[3:])
        return out, out_sd

    def scale(self, score: np.ndarray | float | None) -> np.ndarray:
        """s(x) of guard scores (1 without one)."""
        if score is None:
            return np.ones(1)
        return np.maximum(1.0, np.asarray(score, dtype=np.float64).reshape(-1) / self.score_ref)

    def predict(self, Z: np.ndarray, score: np.ndarray | float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(n, n_out) values and (n, n_out) standard deviations of standardized rows Z, whose
        guard scores are ``score`` (None: the intervals of an image like the training data)."""
        y = self.kernel(np.atleast_2d(Z)) @ self.weights + self.intercept
        sd = self.scale(score)[:, None] * (self.q90 / Z90)[None, :]
        return y, np.broadcast_to(sd, y.shape).copy()

    def arrays(self) -> dict[str, np.ndarray]:
        out = {'shape_centers': self.centers, 'shape_weights': self.weights,
               'shape_intercept': self.intercept, 'shape_q90': self.q90,
               'shape_poi_blend': self.poi_blend}
        if self.error_cov is not None:
            out['shape_error_cov'] = self.error_cov
        return out

    def meta(self) -> dict[str, Any]:
        return {'gamma': self.gamma, 'alpha': self.alpha, 'outputs': list(self.outputs),
                'landmarks': int(self.centers.shape[0]), 'score_ref': self.score_ref}


def _fit_ridge(K_nm: np.ndarray, K_mm: np.ndarray, Y: np.ndarray, alpha: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Ridge on Nystroem features K_nm K_mm^-1/2 with the whitening folded into the weights.

    Returns (weights (m, n_out), intercept (n_out,)).
    """
    # K_mm^-1/2 from its eigendecomposition, tiny eigenvalues dropped (as scikit-learn's
    # Nystroem does with its SVD)
    w, V = np.linalg.eigh(K_mm)
    keep = w > max(w.max(), 1.0) * 1e-10
    W = V[:, keep] / np.sqrt(w[keep])
    F = K_nm @ W
    mu_f, mu_y = F.mean(0), Y.mean(0)
    Fc = F - mu_f
    A = Fc.T @ Fc + alpha * np.eye(F.shape[1])
    coef = np.linalg.solve(A, Fc.T @ (Y - mu_y))
    weights = W @ coef
    return weights, mu_y - mu_f @ coef


def _landmarks(n: int, m: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(n, size=min(m, n), replace=False))


def blocks(n: int, k: int) -> list[np.ndarray]:
    """k contiguous blocks of ``range(n)`` (the out-of-fold split in time)."""
    return [b for b in np.array_split(np.arange(n), k) if b.size]


def conformal_factor(ratio: np.ndarray, level: float = 0.9) -> np.ndarray:
    """Per column, the finite-sample split-conformal quantile of |error| / scale: the
    ceil((n + 1) level)-th smallest of the n values (the largest when that exceeds n)."""
    n = ratio.shape[0]
    k = min(n, math.ceil((n + 1) * level))
    return np.sort(ratio, axis=0)[k - 1]


def fit_shape_head(Z: np.ndarray, Y: np.ndarray, *, gamma: float, alpha: float = 0.03,
                   landmarks: int = 2000, folds: int = 5, seed: int = 0,
                   outputs: Sequence[str] = OUTPUTS,
                   progress: Callable[[], None] | None = None
                   ) -> tuple[ShapeHead, np.ndarray]:
    """Fit the head on standardized features Z (n, f) and targets Y (n, n_out).

    The intervals are left at 1 (``q90``) and ``score_ref`` at 1: :func:`calibrate` sets them.

    Returns:
        (head, out-of-fold predictions (n, n_out), made on the :func:`blocks` of ``folds``).
    """
    n = Z.shape[0]
    rng = np.random.default_rng(seed)
    step = progress or (lambda: None)
    oof = np.empty_like(Y)
    for b in blocks(n, folds):
        mask = np.ones(n, bool)
        mask[b] = False
        idx = np.nonzero(mask)[0]
        c = Z[idx[_landmarks(idx.size, landmarks, rng)]]
        c_sq = np.einsum('ij,ij->i', c, c)
        wts, icpt = _fit_ridge(rbf_rows(Z[idx], c, c_sq, gamma), rbf_rows(c, c, c_sq, gamma),
                               Y[idx], alpha)
        oof[b] = rbf_rows(Z[b], c, c_sq, gamma) @ wts + icpt
        step()
    centers = Z[_landmarks(n, landmarks, rng)]
    c_sq = np.einsum('ij,ij->i', centers, centers)
    weights, intercept = _fit_ridge(rbf_rows(Z, centers, c_sq, gamma),
                                    rbf_rows(centers, centers, c_sq, gamma), Y, alpha)
    step()
    head = ShapeHead(centers, weights, intercept, np.ones(Y.shape[1]), 1.0, float(gamma),
                     float(alpha), tuple(outputs))
    return head, oof


def error_moments(err: np.ndarray) -> np.ndarray:
    """(n_out, n_out) second moments ``E[e e^T]`` of errors ``err`` (n, n_out; rows with a NaN
    left out), the bias included, made exactly symmetric."""
    e = np.asarray(err, dtype=np.float64)
    e = e[np.isfinite(e).all(axis=1)]
    if len(e) == 0:
        return np.zeros((err.shape[1], err.shape[1]))
    m = e.T @ e / len(e)
    return (m + m.T) / 2.0


def fit_poi_blend(head_err: np.ndarray, svr_err: np.ndarray) -> np.ndarray:
    """Per axis, the weight ``w`` in [0, 1] for which ``w svr + (1 - w) head`` has the least
    squared error, from the errors (n, 3) of both on held-out runs (NaN in ``svr_err`` for an
    axis without an SVR: its weight is 0).

    The blend's error is ``e_h - w (e_h - e_s)``, least at ``w = sum(e_h d) / sum(d^2)`` with
    ``d = e_h - e_s``; a weight outside [0, 1] would extrapolate past one of the two.
    """
    d = head_err - svr_err
    ok = np.isfinite(d).all(axis=0)
    d = np.where(ok, d, 0.0)
    den = (d * d).sum(axis=0)
    num = (np.where(ok, head_err, 0.0) * d).sum(axis=0)
    w = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return np.clip(w, 0.0, 1.0)


def calibrate(head: ShapeHead, oof_error: np.ndarray, oof_score: np.ndarray,
              held_out: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> dict[str, Any]:
    """Set the head's intervals (in place) from held-out errors.

    Args:
        oof_error: (n, n_out) out-of-fold errors of the training run.
        oof_score: (n,) out-of-fold guard scores of the same rows (``d_ref`` is their
            :data:`SCALE_QUANTILE` quantile).
        held_out: (errors (m, n_out) of the fitted head, guard scores (m,)) of calibration runs
            of other sessions; given, the intervals are theirs (the out-of-fold errors set
            ``d_ref`` and are reported beside them).

    Returns:
        what was used: the quantiles from each source (for the report and the model file).
    """
    # a floor for degenerate data (every held-out image on a training one)
    head.score_ref = max(float(np.quantile(oof_score, SCALE_QUANTILE)), 1e-9)
    q_oof = conformal_factor(np.abs(oof_error) / head.scale(oof_score)[:, None])
    q = q_oof
    info: dict[str, Any] = {'method': 'split conformal, 90 %', 'q90_oof': q_oof.tolist(),
                            'oof_samples': int(oof_error.shape[0])}
    if held_out:
        err = np.vstack([e for e, _ in held_out])
        sc = np.concatenate([s for _, s in held_out])
        q_cal = conformal_factor(np.abs(err) / head.scale(sc)[:, None])
        # the calibration runs are another session's lateral runs, as a test run is: their
        # errors are the ones a test run's are exchangeable with (the conformal guarantee's
        # condition), the training run's out-of-fold ones are not
        q = q_cal
        info.update({'q90_calibration': q_cal.tolist(), 'calibration_samples': int(err.shape[0]),
                     'source': 'calibration runs'})
    else:
        info['source'] = 'out-of-fold errors of the training run'
    # an output the data never vary (its errors all 0) still gets a finite, positive width
    head.q90 = np.maximum(np.asarray(q, dtype=np.float64), Q90_FLOOR)
    return info


def head_from_arrays(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any],
                     n_features: int, fail: Callable[[str], Exception],
                     with_blend: bool = True, with_cov: bool = True) -> ShapeHead:
    """The head stored in a model file (checked: shapes, finite values). ``with_blend``: the
    file holds ``shape_poi_blend`` (format version 3; before it, the weights are 0);
    ``with_cov``: it may hold ``shape_error_cov`` (format version 5)."""
    outputs = meta.get('outputs')
    if not isinstance(outputs, list) or not outputs or not all(isinstance(o, str)
                                                               for o in outputs):
        raise fail('shape head: bad outputs list')
    m = None
    got: dict[str, np.ndarray] = {}
    for key, cols in (('shape_centers', n_features), ('shape_weights', len(outputs))):
        a = arrays.get(key)
        if a is None or a.ndim != 2 or a.shape[1] != cols or (m is not None and a.shape[0] != m):
            raise fail(f'shape head: array {key!r} missing or of shape '
                       f'{None if a is None else a.shape}')
        m = a.shape[0]
        got[key] = a
    for key in ('shape_intercept', 'shape_q90'):
        a = arrays.get(key)
        if a is None or a.shape != (len(outputs),):
            raise fail(f'shape head: array {key!r} missing or of shape '
                       f'{None if a is None else a.shape}')
        got[key] = a
    got = {k: v.astype(np.float64) for k, v in got.items()}
    if not all(np.isfinite(v).all() for v in got.values()):
        raise fail('shape head: non-finite values')
    try:
        gamma, alpha = float(meta['gamma']), float(meta['alpha'])
        ref = float(meta['score_ref'])
    except (KeyError, TypeError, ValueError):
        raise fail('shape head: gamma, alpha and score_ref expected') from None
    if not all(v > 0 and math.isfinite(v) for v in (gamma, ref)) or (got['shape_q90'] <= 0).any():
        raise fail('shape head: gamma, score_ref and the interval factors must be > 0')
    blend = None
    if with_blend:
        blend = arrays.get('shape_poi_blend')
        if blend is None or blend.shape != (3,) or blend.dtype.kind != 'f':
            raise fail(f"shape head: array 'shape_poi_blend' missing or of shape "
                       f'{None if blend is None else blend.shape}')
        if not (np.isfinite(blend).all() and ((blend >= 0) & (blend <= 1)).all()):
            raise fail(f'shape head: the point-of-interest weights {blend.tolist()} must lie '
                       f'in [0, 1]')
    cov = arrays.get('shape_error_cov') if with_cov else None
    if cov is not None:
        n = len(outputs)
        if cov.shape != (n, n) or cov.dtype.kind != 'f' or not np.isfinite(cov).all():
            raise fail(f"shape head: array 'shape_error_cov' of shape {cov.shape}, expected "
                       f'finite ({n}, {n})')
        if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-9) or (
                np.linalg.eigvalsh((cov + cov.T) / 2.0).min()
                < -1e-9 * max(float(np.abs(cov).max()), 1.0)):
            raise fail("shape head: 'shape_error_cov' is not a covariance (symmetric, "
                       'positive semi-definite)')
        cov = cov.astype(np.float64)
    return ShapeHead(got['shape_centers'], got['shape_weights'], got['shape_intercept'],
                     got['shape_q90'], ref, gamma, alpha, tuple(outputs), blend, cov)


# -- the out-of-distribution guard -------------------------------------------------------------

@dataclass
class Guard:
    """Distance of standardized features from the training data; above ``threshold``: flagged.

    ``center`` and ``whiten`` map standardized rows into the whitened space of the training
    data (``(Z - center) @ whiten``), where ``reference`` lives.

    Its second check: the SVRs and the shape head are two regressions of the same features,
    and beyond the data they were fitted on they part. :meth:`disagreement` measures how far
    their points are apart, each axis in units of its spread on the calibration runs
    (``disagree_scale``); above ``disagree_threshold`` the image is flagged too. Without a
    scale (a model trained without calibration runs) the check is off.
    """

    reference: np.ndarray   # (n_ref, n_features) whitened training rows
    k: int
    threshold: float
    center: np.ndarray      # (n_features,)
    whiten: np.ndarray      # (n_features, n_features)
    disagree_scale: np.ndarray | None = None    # (3,) mm: spread of SVRs - head per axis
    disagree_threshold: float = math.inf

    def __post_init__(self) -> None:
        self.reference_sq = np.einsum('ij,ij->i', self.reference, self.reference)

    def transform(self, Z: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(Z) - self.center) @ self.whiten

    def score(self, Z: np.ndarray) -> np.ndarray:
        """(n,) mean distance to the k nearest reference rows, in the whitened space."""
        W = self.transform(Z)
        d2 = (self.reference_sq[None, :] - 2.0 * (W @ self.reference.T)
              + np.einsum('ij,ij->i', W, W)[:, None])
        np.maximum(d2, 0.0, out=d2)
        k = min(self.k, d2.shape[1])
        near = np.partition(d2, k - 1, axis=1)[:, :k]
        return np.sqrt(near).mean(axis=1)

    def disagreement(self, svr_mm: np.ndarray, head_mm: np.ndarray) -> np.ndarray:
        """(n,) distance between the SVRs' points ``svr_mm`` (n, 3; NaN for an axis without an
        SVR) and the head's (the first 3 columns of ``head_mm``), each axis over its
        ``disagree_scale``; axes without an SVR do not count. Zeros without a scale."""
        if self.disagree_scale is None:
            return np.zeros(np.atleast_2d(svr_mm).shape[0])
        return _scaled_distance(svr_mm, head_mm, self.disagree_scale)

    def flags(self, score: np.ndarray | float, disagreement: np.ndarray | float,
              threshold: float | None = None) -> np.ndarray:
        """Flagged: the score above ``threshold`` (default the learned one; NaN is flagged) or
        the disagreement above ``disagree_threshold``."""
        thr = self.threshold if threshold is None else threshold
        return ~(np.asarray(score) <= thr) | (np.asarray(disagreement) > self.disagree_threshold)

    def arrays(self) -> dict[str, np.ndarray]:
        return {'guard_reference': self.reference, 'guard_center': self.center,
                'guard_whiten': self.whiten}

    def meta(self) -> dict[str, Any]:
        out: dict[str, Any] = {'k': self.k, 'threshold': self.threshold,
                               'reference': int(self.reference.shape[0])}
        if self.disagree_scale is not None:
            out['disagree_scale'] = [float(v) for v in self.disagree_scale]
            out['disagree_threshold'] = float(self.disagree_threshold)
        return out


def _scaled_distance(svr_mm: np.ndarray, head_mm: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(n,) root of the summed squares of (SVRs' point - head's point) / ``scale`` per axis,
    NaN axes (no SVR) left out."""
    d = (np.atleast_2d(np.asarray(svr_mm, dtype=np.float64))
         - np.atleast_2d(head_mm)[:, :3]) / scale
    return np.sqrt(np.nansum(d * d, axis=1))


def whitening(Z: np.ndarray, floor: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """(center, matrix) whitening the rows Z along their principal axes; an axis's variance
    is floored at ``floor`` times the largest (directions of no variation are not blown up)."""
    center = Z.mean(axis=0)
    _u, sv, vt = np.linalg.svd(Z - center, full_matrices=False)
    var = sv ** 2 / max(Z.shape[0] - 1, 1)
    return center, vt.T / np.sqrt(var + floor * max(var[0], 1e-12))


#: the guard's threshold: this quantile of the out-of-fold scores of the training run ...
GUARD_QUANTILE = 0.999
#: ... times this margin (another session of the rig is a little further from the training
#: data than a held-out stretch of the same session)
GUARD_MARGIN = 1.25


#: the disagreement's threshold: this quantile of the calibration runs' disagreements ...
DISAGREE_QUANTILE = 0.99
#: ... times this margin (the calibration runs are a few hundred frames of other sessions; on
#: the simulator's three reproduced seeds this margin kept the test runs' false alarms of the
#: check below 1 %)
DISAGREE_MARGIN = 1.5


def fit_disagreement(svr_mm: np.ndarray, head_mm: np.ndarray, *,
                     quantile: float = DISAGREE_QUANTILE,
                     margin: float = DISAGREE_MARGIN) -> tuple[np.ndarray, float]:
    """(scale (3,), threshold) of the guard's disagreement check, from the SVRs' points and
    the head's on held-out runs (NaN columns: axes without an SVR, scale 1 there)."""
    d = np.atleast_2d(svr_mm) - np.atleast_2d(head_mm)[:, :3]
    with np.errstate(invalid='ignore'):
        scale = np.nanstd(d, axis=0) if np.isfinite(d).any() else np.ones(3)
    scale = np.where(np.isfinite(scale) & (scale > 1e-6), scale, 1.0)
    dist = _scaled_distance(svr_mm, head_mm, scale)
    return scale, max(float(np.quantile(dist, quantile) * margin), 1e-9)


def fit_guard(Z: np.ndarray, *, k: int = 5, reference: int = 3000, folds: int = 5,
              quantile: float = GUARD_QUANTILE, margin: float = GUARD_MARGIN,
              seed: int = 0) -> tuple[Guard, np.ndarray]:
    """The guard of standardized training rows Z; returns (guard, out-of-fold scores)."""
    n = Z.shape[0]
    rng = np.random.default_rng([seed, 0x6A7D])
    ref_idx = np.sort(rng.choice(n, size=min(reference, n), replace=False))
    in_ref = np.zeros(n, bool)
    in_ref[ref_idx] = True
    center, whiten = whitening(Z)
    Wz = (Z - center) @ whiten
    eye, zero = np.eye(Z.shape[1]), np.zeros(Z.shape[1])
    oof = np.empty(n)
    for b in blocks(n, folds):
        mask = in_ref.copy()
        mask[b] = False
        oof[b] = Guard(Wz[mask], k, math.inf, zero, eye).score(Wz[b])
    threshold = max(float(np.quantile(oof, quantile) * margin), 1e-9)
    return Guard(Wz[ref_idx], k, threshold, center, whiten), oof


def guard_from_arrays(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any],
                      n_features: int, fail: Callable[[str], Exception],
                      with_disagreement: bool = True) -> Guard:
    ref = arrays.get('guard_reference')
    if ref is None or ref.ndim != 2 or ref.shape[1] != n_features or ref.shape[0] == 0:
        raise fail('guard: array guard_reference missing or of the wrong shape')
    center, whiten = arrays.get('guard_center'), arrays.get('guard_whiten')
    if center is None or center.shape != (n_features,) or whiten is None \
            or whiten.shape != (n_features, n_features):
        raise fail('guard: arrays guard_center and guard_whiten missing or of the wrong shape')
    ref, center, whiten = (a.astype(np.float64) for a in (ref, center, whiten))
    if not (np.isfinite(center).all() and np.isfinite(whiten).all()):
        raise fail('guard: non-finite whitening')
    try:
        k, thr = int(meta['k']), float(meta['threshold'])
    except (KeyError, TypeError, ValueError):
        raise fail('guard: k and threshold expected') from None
    if not np.isfinite(ref).all() or k < 1 or not (thr > 0 and math.isfinite(thr)):
        raise fail(f'guard: bad values (k {k}, threshold {thr})')
    scale, dthr = None, math.inf
    if with_disagreement and 'disagree_scale' in meta:
        try:
            scale = np.asarray(meta['disagree_scale'], dtype=np.float64)
            dthr = float(meta['disagree_threshold'])
        except (KeyError, TypeError, ValueError):
            raise fail('guard: disagree_scale and disagree_threshold expected') from None
        if scale.shape != (3,) or not (np.isfinite(scale).all() and (scale > 0).all()) \
                or not (dthr > 0 and math.isfinite(dthr)):
            raise fail(f'guard: bad disagreement check (scale {scale.tolist()}, threshold {dthr})')
    return Guard(ref, k, thr, center, whiten, scale, dthr)
