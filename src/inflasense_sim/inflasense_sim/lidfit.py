"""The lid's pose fitted to its painted dots: how well a lid layout pins the lid's tilt.

The lid's dots are where the stencil put them (:func:`inflasense_sim.pattern.layer_pattern`),
so the lid's pose can be fitted to the dots the camera sees, as geometry rather than as
features. This module does that on the simulator's frames and measures it; it is a study of the
actuator's paint (``pattern.LID_LAYOUTS``), not a stage of the live estimator.

* :func:`detect_dots`: bright compact blobs against an eroded background (the dashes of the
  rings are longer than they are wide and are left out).
* :class:`LidFitter`: the lid's dots projected through the fisheye model from a starting pose
  (the lid's centre and tilt; in :func:`study`, the truth moved by a few mm and degrees,
  standing in for the shape head's estimate), matched to the blobs seen through every lower
  cut-out by a vote over image offsets and turns, then refined with shrinking gates by robust
  least squares over nine unknowns: the lid's centre (3) and tilt (2), its turn, the paint's
  slip in the sheet's plane (2) and the depth of the lid's cone. A fit is accepted when at
  least ``MIN_MATCHED`` dots matched.
* :func:`study`: runs the fitter on every ``every``-th frame of a lateral run of the plant with
  every nuisance on and reports the tilt's error by elongation (``inflasense lidfit``).

The fit uses the camera's model as calibrated (the renderer's projection without the camera's
play in its seat, which the estimator does not know either).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from . import pattern
from .camera_model import FisheyeRenderer, rotation

#: fewest matched dots of an accepted fit
MIN_MATCHED = 20
#: blob detection: background erosion (px), least contrast (DN and share of the background),
#: area (px) and elongation (ratio of the principal variances) of a dot
_ERODE_PX = 41
_MIN_CONTRAST_DN = 10.0
_MIN_CONTRAST_REL = 0.45
_AREA_PX = (4, 3000)
_MAX_ELONGATION = 3.0
#: the coarse match: turns tried (deg) and the offsets' histogram (half width, bin, px)
_TURNS_DEG = np.arange(-10.0, 10.01, 1.25)
_OFFSET_PX, _OFFSET_BIN_PX = 64, 2
#: gates of the refinement (px), widest first
_GATES_PX = (10.0, 7.0, 5.0, 4.0, 3.0)
#: prior spread of the unknowns around the start: centre (mm), tilt (deg), turn (deg), slip x,
#: y (mm; the weft slips most), the cone's slope
_PRIOR_SD = np.array([10.0, 10.0, 10.0, 20.0, 20.0, 6.0, 8.0, 3.0, 0.3])


def detect_dots(img: np.ndarray) -> np.ndarray:
    """Centres (N, 2) (px) of the compact bright blobs of a mono8 image, intensity-weighted."""
    f = img.astype(np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_ERODE_PX, _ERODE_PX))
    bg = cv2.blur(cv2.erode(img, kernel), (21, 21)).astype(np.float32)
    hi = f - bg
    mask = (hi > np.maximum(_MIN_CONTRAST_DN, _MIN_CONTRAST_REL * bg)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        if not _AREA_PX[0] <= st[k, cv2.CC_STAT_AREA] <= _AREA_PX[1]:
            continue
        x0, y0, w, h = st[k, 0], st[k, 1], st[k, 2], st[k, 3]
        ys, xs = np.nonzero(lab[y0:y0 + h, x0:x0 + w] == k)
        wt = np.maximum(hi[ys + y0, xs + x0], 0.0)
        if len(xs) < 3 or wt.sum() <= 0:
            continue
        ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]), aweights=wt + 1e-6))
        if ev[0] <= 0 or ev[1] / ev[0] > _MAX_ELONGATION:
            continue
        out.append(((xs * wt).sum() / wt.sum() + x0, (ys * wt).sum() / wt.sum() + y0))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class LidFit:
    """A fitted lid: centre (mm) and tilt about x, y (deg) in ``inflasense_base``, matched dots,
    RMS reprojection error of the matched dots (px), and whether it is accepted."""

    centre_mm: np.ndarray
    tilt_deg: np.ndarray
    matched: int
    residual_px: float
    accepted: bool


class LidFitter:
    """Fits the lid's pose to its dots in an image of ``renderer``'s camera.

    Args:
        renderer: the camera (its projection and pixel rays) and the lid's layout.
        n_layers: layers of the stack (the lid is the last).
    """

    def __init__(self, renderer: FisheyeRenderer, n_layers: int = 4) -> None:
        self.ren = renderer
        self.dots = pattern.layer_pattern(n_layers - 1, n_layers, renderer.pattern_seed,
                                          lid_layout=renderer.lid_layout).dots_xy_m

    def project(self, p: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of the lid's dots for the unknowns ``p`` (see :data:`_PRIOR_SD`)."""
        x, y, z, tx, ty, turn, sx, sy, sin_a = p
        c, s = np.cos(np.radians(turn)), np.sin(np.radians(turn))
        f = self.dots - np.array([sx, sy]) * 1e-3
        f = np.stack([c * f[:, 0] + s * f[:, 1], -s * f[:, 0] + c * f[:, 1]], axis=1)
        sin_a = float(np.clip(sin_a, 0.0, 0.95))
        cos_a = np.sqrt(1.0 - sin_a * sin_a)
        # the flat sheet on the cone: the slant distance from the centre is kept
        local = np.stack([f[:, 0] * cos_a, f[:, 1] * cos_a, -np.hypot(f[:, 0], f[:, 1]) * sin_a],
                         axis=1)
        R = rotation(np.radians(tx), np.radians(ty))
        return self.ren.project(np.array([x, y, z]) * 1e-3 + local @ R.T)

    def in_view(self, blobs: np.ndarray, lower: Sequence[np.ndarray],
                margin_m: float = 0.001) -> np.ndarray:
        """The blobs whose rays pass inside every lower cut-out (``lower``: each ring's centre
        (mm) and tilt (deg), as ``[x, y, z, tilt_x, tilt_y]``)."""
        if len(blobs) == 0:
            return blobs
        rays = self.ren.pixel_rays(blobs) @ self.ren.mount_rotation
        ok = np.ones(len(blobs), bool)
        for q in lower:
            n = rotation(np.radians(q[3]), np.radians(q[4]))[:, 2]
            c = np.asarray(q[:3], float) * 1e-3
            with np.errstate(divide='ignore', invalid='ignore'):
                t = (c @ n) / (rays @ n)
            hit = np.linalg.norm(rays * t[:, None] - c, axis=1)
            ok &= (t > 0) & (hit < self.ren.cutout_r - margin_m)
        return blobs[ok]

    def _coarse(self, blobs: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
        """The turn (deg) and image offset (px) on which most dot-blob offsets agree."""
        best, turn, shift = -1.0, 0.0, np.zeros(2)
        edges = _OFFSET_PX // _OFFSET_BIN_PX * 2
        for tr in _TURNS_DEG:
            q = p.copy()
            q[5] = tr
            off = (blobs[None] - self.project(q)[:, None]).reshape(-1, 2)
            off = off[np.isfinite(off).all(1) & (np.abs(off) < _OFFSET_PX).all(1)]
            hist, _, _ = np.histogram2d(off[:, 0], off[:, 1], bins=edges,
                                        range=[[-_OFFSET_PX, _OFFSET_PX]] * 2)
            hist = cv2.GaussianBlur(hist.astype(np.float32), (0, 0), 0.8)
            k = np.unravel_index(int(hist.argmax()), hist.shape)
            if hist[k] > best:
                best, turn = float(hist[k]), float(tr)
                shift = (np.array(k, float) + 0.5) * _OFFSET_BIN_PX - _OFFSET_PX
        return turn, shift

    def fit(self, img: np.ndarray, centre_mm: Sequence[float], tilt_deg: Sequence[float],
            lower: Sequence[np.ndarray], sin_a: float) -> LidFit:
        """Fit the lid in ``img`` from a starting centre (mm), tilt (deg) and cone slope, with
        the lower rings' poses (for what is in view; see :meth:`in_view`)."""
        p0 = np.r_[np.asarray(centre_mm, float), np.asarray(tilt_deg, float), 0.0, 0.0, 0.0,
                   float(sin_a)]
        none = LidFit(p0[:3], p0[3:5], 0, float('nan'), False)
        blobs = self.in_view(detect_dots(img), lower)
        if len(blobs) < 6:
            return none
        p = p0.copy()
        p[5], shift = self._coarse(blobs, p)
        idx = bj = np.zeros(0, int)
        for gate in _GATES_PX:
            d = np.linalg.norm(self.project(p)[:, None, :] + shift - blobs[None], axis=2)
            d[~np.isfinite(d)] = np.inf
            j = d.argmin(1)
            ok = d[np.arange(len(d)), j] < gate
            if ok.sum() < 5:
                return none
            idx, bj = np.flatnonzero(ok), j[ok]

            def res(q: np.ndarray, idx: np.ndarray = idx, bj: np.ndarray = bj) -> np.ndarray:
                r = (self.project(q)[idx] - blobs[bj]).ravel()
                return np.r_[np.nan_to_num(r, nan=1e3), (q - p0) / _PRIOR_SD]
            p = least_squares(res, p, loss='soft_l1', f_scale=1.5).x
            shift = np.zeros(2)
        err = self.project(p)[idx] - blobs[bj]
        rms = float(np.sqrt(np.mean(err ** 2)))
        return LidFit(p[:3], p[3:5], len(idx), rms, len(idx) >= MIN_MATCHED)


def tilt_between_deg(a: Sequence[float], b: Sequence[float]) -> float:
    """Angle (deg) between the normals of two layers tilted by ``a`` and ``b`` (deg)."""
    na = rotation(np.radians(a[0]), np.radians(a[1]))[:, 2]
    nb = rotation(np.radians(b[0]), np.radians(b[1]))[:, 2]
    return float(np.degrees(np.arccos(np.clip(na @ nb, -1.0, 1.0))))


@dataclass
class StudyResult:
    """Per fitted frame: the lid's true elongation (mm), tilt errors of the start and the fit
    (deg), the fit's centre error (mm, x y z), matched dots and acceptance."""

    lid_layout: str
    seed: int
    z_mm: list[float] = field(default_factory=list)
    start_tilt_err: list[float] = field(default_factory=list)
    tilt_err: list[float] = field(default_factory=list)
    centre_err: list[list[float]] = field(default_factory=list)
    matched: list[int] = field(default_factory=list)
    accepted: list[bool] = field(default_factory=list)

    def summary(self, bands_mm: Sequence[float] = (0.0, 30.0, 40.0)) -> list[dict]:
        """Per band of elongation (lid above ``z`` mm): frames, accepted, the accepted fits'
        tilt RMSE and median (deg) and centre RMSE per axis (mm), and the tilt RMSE of all
        frames when the start stands where a fit is not accepted."""
        z = np.asarray(self.z_mm)
        acc = np.asarray(self.accepted, bool)
        te, t0 = np.asarray(self.tilt_err), np.asarray(self.start_tilt_err)
        ce = np.asarray(self.centre_err).reshape(-1, 3)
        out = []
        for lo in bands_mm:
            m = z > lo
            a = m & acc
            fused = np.where(acc, te, t0)[m]

            def rmse(v: np.ndarray) -> float:
                return float(np.sqrt(np.mean(v ** 2))) if v.size else float('nan')
            out.append({'above_mm': lo, 'frames': int(m.sum()), 'accepted': int(a.sum()),
                        'tilt_rmse_deg': rmse(te[a]),
                        'tilt_median_deg': float(np.median(te[a])) if a.any() else float('nan'),
                        'centre_rmse_mm': [rmse(ce[a, k]) for k in range(3)],
                        'start_tilt_rmse_deg': rmse(t0[m]),
                        'with_start_tilt_rmse_deg': rmse(fused)})
        return out


def study(seed: int = 13, frames: int = 500, every: int = 10, lid_layout: str = 'dense',
          start_mm: float = 3.0, start_deg: float = 3.0, lower_mm: float = 1.0,
          lower_deg: float = 2.0,
          progress: Callable[[int], None] | None = None) -> StudyResult:
    """Fit the lid on every ``every``-th of ``frames`` frames of a lateral run (``seed``).

    The start is the truth moved by normal errors of ``start_mm`` per axis and ``start_deg``
    per tilt axis, the lower rings' poses the truth moved by ``lower_mm`` and ``lower_deg``
    (both drawn from a generator seeded by ``seed``): stand-ins for the shape head's estimate.
    ``progress`` is called with the number of frames fitted so far.
    """
    from .dataset import GenerateSpec, _simulate, _simulation
    from .plant import build_state
    from .scenarios import with_nuisance

    pattern.check_lid_layout(lid_layout)
    ren = FisheyeRenderer(seed=seed, lid_layout=lid_layout)
    fitter = LidFitter(ren)
    spec = GenerateSpec('lateral', frames=frames, seed=seed)
    sim = _simulation(spec)
    rng = np.random.default_rng([seed, 31])
    out = StudyResult(lid_layout=lid_layout, seed=seed)
    slant = pattern.OUTER_RADIUS_M
    for idx, snaps in _simulate(spec):
        if idx % every:
            continue
        _, t_ns, hs, p_g, hand_xy, hand_tilt, nu = snaps[-1]
        st = with_nuisance(build_state(sim.plant.p, hs, p_g, t_ns, hand_xy, hand_tilt), nu)
        img = ren.render(st, np.random.default_rng([seed, idx, 1]))
        poses = [np.array([q.x * 1e3, q.y * 1e3, q.z * 1e3, np.degrees(q.tilt_x),
                           np.degrees(q.tilt_y)]) for q in st.layers]
        lid = poses[-1]
        start = lid + np.r_[rng.normal(0.0, start_mm, 3), rng.normal(0.0, start_deg, 2)]
        lower = [q + np.r_[rng.normal(0.0, lower_mm, 3), rng.normal(0.0, lower_deg, 2)]
                 for q in poses[:-1]]
        sin_a = float(np.clip((start[2] - lower[-1][2]) * 1e-3 / 2 / slant, 0.0, 0.9))
        res = fitter.fit(img, start[:3], start[3:], lower, sin_a)
        out.z_mm.append(float(lid[2]))
        out.start_tilt_err.append(tilt_between_deg(start[3:], lid[3:]))
        out.tilt_err.append(tilt_between_deg(res.tilt_deg, lid[3:]))
        out.centre_err.append([float(v) for v in res.centre_mm - lid[:3]])
        out.matched.append(res.matched)
        out.accepted.append(res.accepted)
        if progress is not None:
            progress(len(out.z_mm))
    return out


__all__ = ['MIN_MATCHED', 'LidFit', 'LidFitter', 'StudyResult', 'detect_dots', 'study',
           'tilt_between_deg']
