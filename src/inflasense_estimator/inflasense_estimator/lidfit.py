"""The lid's pose fitted to its painted dots, whose layout the stencil fixes.

The shape head reads the lid's pose from pooled features; the lid's dots, taken as geometry,
pin its tilt far better where enough of them are in view (docs/estimator.md, "Pattern-feature
combinations"). This module fits them:

* :class:`FisheyeCamera`: the camera as calibrated (``sensor_msgs/CameraInfo``'s ``K`` and the
  equidistant ``D``, through ``cv2.fisheye``) and its turn from ``inflasense_base``.
* :func:`detect_dots`: compact bright blobs against an eroded background.
* :class:`LidFitter`: the lid's dots projected from a starting pose (the shape head's estimate),
  matched to the blobs seen through every lower cut-out by a vote over image offsets and turns,
  then refined with shrinking gates by robust least squares over nine unknowns: the lid's
  centre (3) and tilt (a rotation vector's x and y), its turn, the paint's slip in the sheet's
  plane (2) and the slope of the lid's cone. A fit is accepted when at least ``MIN_MATCHED``
  dots matched, and at least ``MIN_MATCHED_SHARE`` of those the fitted pose puts in view (a
  wrong match explains only some of the dots it should see).

Layers are given as the shape head gives them: centre (mm) and rotation vector (deg), in
``inflasense_base``. ``inflasense lidfit`` studies the fit (and prints what it takes an image);
estimator_node does not run it.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

#: fewest matched dots of an accepted fit, and the least share of the dots that the fitted
#: pose puts in view
MIN_MATCHED = 20
MIN_MATCHED_SHARE = 0.5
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
#: gates of the refinement (px), widest first; from the previous image's fit (tracking), fewer
_GATES_PX = (10.0, 7.0, 5.0, 4.0, 3.0)
_TRACK_GATES_PX = (5.0, 3.0)
#: prior spread of the unknowns around the start: centre (mm), tilt (deg), turn (deg), slip x,
#: y (mm; the weft slips most), the cone's slope
PRIOR_SD = np.array([10.0, 10.0, 10.0, 20.0, 20.0, 6.0, 8.0, 3.0, 0.3])


def rotvec_matrix(r_deg: Sequence[float]) -> np.ndarray:
    """3 x 3 rotation of a rotation vector (deg)."""
    R, _ = cv2.Rodrigues(np.radians(np.asarray(r_deg, dtype=np.float64)).reshape(3, 1))
    return R


def matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (deg) of a 3 x 3 rotation."""
    r, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64).reshape(3, 3))
    return np.degrees(r.ravel())


class FisheyeCamera:
    """A calibrated fisheye camera (equidistant model) and its turn from ``inflasense_base``.

    Args:
        K: 3 x 3 (or 9) camera matrix, as CameraInfo's ``k``.
        D: k1..k4, as CameraInfo's ``d`` for ``equidistant``.
        base_to_camera: rotation taking ``inflasense_base`` vectors into the camera frame (the
            camera's turn in its seat; identity when its image axes run along the base's).
    """

    def __init__(self, K: Sequence[float], D: Sequence[float],
                 base_to_camera: np.ndarray | None = None) -> None:
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.D = np.asarray(D, dtype=np.float64).reshape(4)
        self.R = (np.eye(3) if base_to_camera is None
                  else np.asarray(base_to_camera, dtype=np.float64).reshape(3, 3))

    @classmethod
    def from_camera_info(cls, info: dict, base_to_camera: np.ndarray | None = None
                         ) -> FisheyeCamera:
        """From a CameraInfo's content as a dict (``K``/``k`` and ``D``/``d``)."""
        k = info.get('K', info.get('k'))
        d = info.get('D', info.get('d'))
        model = info.get('distortion_model', 'equidistant')
        if model != 'equidistant' or k is None or d is None or len(d) != 4:
            raise ValueError(f'an equidistant camera with K and 4 D terms is needed, got '
                             f'{model!r} with {0 if d is None else len(d)} D terms')
        return cls(k, d, base_to_camera)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in ``inflasense_base`` (m); NaN behind the lens."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3) @ self.R.T
        out = np.full((len(p), 2), np.nan)
        ok = p[:, 2] > 1e-6
        if ok.any():
            uv, _ = cv2.fisheye.projectPoints(p[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                              self.K, self.D)
            out[ok] = uv.reshape(-1, 2)
        return out

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in ``inflasense_base`` of pixels (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        xy = cv2.fisheye.undistortPoints(uv, self.K, self.D).reshape(-1, 2)
        ray = np.c_[xy, np.ones(len(xy))]
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        return ray @ self.R


def detect_dots(img: np.ndarray) -> np.ndarray:
    """Centres (N, 2) (px) of the compact bright blobs of an 8-bit image (mono or BGR),
    intensity-weighted."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    f = img.astype(np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_ERODE_PX, _ERODE_PX))
    bg = cv2.blur(cv2.erode(img, kernel), (21, 21)).astype(np.float32)
    hi = f - bg
    mask = (hi > np.maximum(_MIN_CONTRAST_DN, _MIN_CONTRAST_REL * bg)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2))
    ys, xs = np.nonzero(lab)
    lb = lab[ys, xs]
    # each blob's weighted moments at once: weight sum, centroid, second moments
    w = np.maximum(hi[ys, xs], 0.0).astype(np.float64)

    def total(v: np.ndarray) -> np.ndarray:
        return np.bincount(lb, weights=v, minlength=n)
    sw = total(w)
    safe = np.maximum(sw, 1e-12)
    mx, my = total(w * xs) / safe, total(w * ys) / safe
    dx, dy = xs - mx[lb], ys - my[lb]
    cxx, cyy, cxy = total(w * dx * dx) / safe, total(w * dy * dy) / safe, total(w * dx * dy) / safe
    half_tr = (cxx + cyy) / 2.0
    disc = np.sqrt(np.maximum(half_tr ** 2 - (cxx * cyy - cxy ** 2), 0.0))
    big, small = half_tr + disc, half_tr - disc
    area = st[:, cv2.CC_STAT_AREA]
    ok = ((area >= max(_AREA_PX[0], 3)) & (area <= _AREA_PX[1]) & (sw > 0) & (small > 0)
          & (big <= _MAX_ELONGATION * small))
    ok[0] = False                                    # the background's label
    return np.stack([mx[ok], my[ok]], axis=1)


@dataclass(frozen=True)
class LidFit:
    """A fitted lid: centre (mm) and tilt as a rotation vector (deg, z = 0) in
    ``inflasense_base``, matched dots, the matched dots' RMS reprojection error (px), and
    whether it is accepted (use it only then), and all nine unknowns (:data:`PRIOR_SD`'s order)
    for the next image's start. Where no fit ran (too few blobs or matches), centre and tilt are
    the start's, ``matched`` is 0 and ``params`` None; ``tracked`` says the fit started from the
    previous image's."""

    centre_mm: np.ndarray
    rotvec_deg: np.ndarray
    matched: int
    residual_px: float
    accepted: bool
    params: np.ndarray | None = None
    tracked: bool = False


class LidFitter:
    """Fits the lid's pose to its dots.

    Args:
        camera: the calibrated camera.
        dots_xy_m: (N, 2) the lid's dot centres on the flat sheet (m), as the stencil has them.
        cutout_radius_m: radius of the lower rings' cut-outs (m).
        sheet_radius_m: the lid's sheet from its centre to its rim (m), which the cone's slant
            keeps (inextensible fabric).
    """

    def __init__(self, camera: FisheyeCamera, dots_xy_m: np.ndarray,
                 cutout_radius_m: float, sheet_radius_m: float) -> None:
        self.camera = camera
        self.dots = np.asarray(dots_xy_m, dtype=np.float64).reshape(-1, 2)
        self.cutout_r = float(cutout_radius_m)
        self.slant = float(sheet_radius_m)

    def project(self, p: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of the lid's dots for the unknowns ``p`` (see :data:`PRIOR_SD`)."""
        x, y, z, rx, ry, turn, sx, sy, sin_a = p
        c, s = np.cos(np.radians(turn)), np.sin(np.radians(turn))
        f = self.dots - np.array([sx, sy]) * 1e-3
        f = np.stack([c * f[:, 0] + s * f[:, 1], -s * f[:, 0] + c * f[:, 1]], axis=1)
        sin_a = float(np.clip(sin_a, 0.0, 0.95))
        cos_a = np.sqrt(1.0 - sin_a * sin_a)
        # the flat sheet on the cone: the slant distance from the centre is kept
        local = np.stack([f[:, 0] * cos_a, f[:, 1] * cos_a, -np.hypot(f[:, 0], f[:, 1]) * sin_a],
                         axis=1)
        R = rotvec_matrix((rx, ry, 0.0))
        return self.camera.project(np.array([x, y, z]) * 1e-3 + local @ R.T)

    def in_view(self, blobs: np.ndarray, lower: Sequence[np.ndarray],
                margin_m: float = 0.001) -> np.ndarray:
        """The blobs whose rays pass inside every lower cut-out (``lower``: each ring's centre
        (mm) and rotation vector (deg), six numbers)."""
        if len(blobs) == 0:
            return blobs
        rays = self.camera.rays(blobs)
        ok = np.ones(len(blobs), bool)
        for q in lower:
            q = np.asarray(q, dtype=np.float64)
            n = rotvec_matrix(q[3:6])[:, 2]
            c = q[:3] * 1e-3
            with np.errstate(divide='ignore', invalid='ignore'):
                t = (c @ n) / (rays @ n)
            hit = np.linalg.norm(rays * t[:, None] - c, axis=1)
            ok &= (t > 0) & (hit < self.cutout_r - margin_m)
        return blobs[ok]

    def _coarse(self, blobs: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray] | None:
        """The turn (deg) and image offset (px) on which most dot-blob offsets agree; None
        when no dot has a blob within the offsets searched."""
        best, turn, shift = 0.0, 0.0, np.zeros(2)
        bins = _OFFSET_PX // _OFFSET_BIN_PX * 2
        for tr in _TURNS_DEG:
            q = p.copy()
            q[5] = tr
            off = (blobs[None] - self.project(q)[:, None]).reshape(-1, 2)
            off = off[np.isfinite(off).all(1) & (np.abs(off) < _OFFSET_PX).all(1)]
            hist, _, _ = np.histogram2d(off[:, 0], off[:, 1], bins=bins,
                                        range=[[-_OFFSET_PX, _OFFSET_PX]] * 2)
            hist = cv2.GaussianBlur(hist.astype(np.float32), (0, 0), 0.8)
            k = np.unravel_index(int(hist.argmax()), hist.shape)
            if hist[k] > best:
                best, turn = float(hist[k]), float(tr)
                shift = (np.array(k, float) + 0.5) * _OFFSET_BIN_PX - _OFFSET_PX
        return None if best <= 0.0 else (turn, shift)

    def fit(self, img: np.ndarray, lid: Sequence[float], lower: Sequence[np.ndarray],
            previous: LidFit | None = None) -> LidFit:
        """Fit the lid in ``img`` from its starting pose ``lid`` (centre mm, rotation vector
        deg) with the lower rings' poses ``lower`` (the same six numbers each, base up): what
        is in view, and the cone's starting slope from the top ring's height.

        With the accepted fit of the previous image (``previous``), the fit starts from it and
        the vote is skipped (tracking); when that is not accepted, the whole fit runs.
        """
        lid = np.asarray(lid, dtype=np.float64)
        below = float(np.asarray(lower[-1])[2]) if len(lower) else 0.0
        # the rim sits half-way down the top bellow (its two sheets are alike)
        sin_a = float(np.clip((lid[2] - below) * 1e-3 / 2.0 / self.slant, 0.0, 0.9))
        p0 = np.r_[lid[:3], lid[3:5], 0.0, 0.0, 0.0, sin_a]
        none = LidFit(lid[:3].copy(), np.r_[lid[3:5], 0.0], 0, float('nan'), False)
        blobs = self.in_view(detect_dots(img), lower)
        if len(blobs) < 6:
            return none
        if previous is not None and previous.accepted and previous.params is not None:
            # the previous image's pose is the start; the prior stays the head's pose, with
            # the previous paint's slip and turn and the cone's slope
            prior = np.r_[p0[:5], previous.params[5:]]
            out = self._refine(img, blobs, previous.params.copy(), prior, np.zeros(2),
                               _TRACK_GATES_PX, lower)
            if out is not None and out.accepted:
                return LidFit(out.centre_mm, out.rotvec_deg, out.matched, out.residual_px,
                              True, out.params, tracked=True)
        coarse = self._coarse(blobs, p0)
        if coarse is None:
            return none
        p = p0.copy()
        p[5], shift = coarse
        out = self._refine(img, blobs, p, p0, shift, _GATES_PX, lower)
        return none if out is None else out

    def _refine(self, img: np.ndarray, blobs: np.ndarray, p: np.ndarray, p0: np.ndarray,
                shift: np.ndarray, gates: Sequence[float], lower: Sequence[np.ndarray]
                ) -> LidFit | None:
        """Match and fit with each gate in turn from ``p`` (the prior's centre ``p0``, the
        first match moved by ``shift`` px); None when a gate matches fewer than 5 dots."""
        idx = bj = np.zeros(0, int)
        for gate in gates:
            d = np.linalg.norm(self.project(p)[:, None, :] + shift - blobs[None], axis=2)
            d[~np.isfinite(d)] = np.inf
            j = d.argmin(1)
            ok = d[np.arange(len(d)), j] < gate
            if ok.sum() < 5:
                return None
            idx, bj = np.flatnonzero(ok), j[ok]

            def res(q: np.ndarray, idx: np.ndarray = idx, bj: np.ndarray = bj) -> np.ndarray:
                r = (self.project(q)[idx] - blobs[bj]).ravel()
                return np.r_[np.nan_to_num(r, nan=1e3), (q - p0) / PRIOR_SD]
            p = least_squares(res, p, loss='soft_l1', f_scale=1.5).x
            shift = np.zeros(2)
        proj = self.project(p)
        rms = float(np.sqrt(np.mean((proj[idx] - blobs[bj]) ** 2)))
        h, w = img.shape[:2]
        inside = (np.isfinite(proj).all(1) & (proj[:, 0] >= 0) & (proj[:, 0] <= w - 1)
                  & (proj[:, 1] >= 0) & (proj[:, 1] <= h - 1))
        expected = len(self.in_view(proj[inside], lower))
        ok = len(idx) >= max(MIN_MATCHED, MIN_MATCHED_SHARE * expected)
        return LidFit(p[:3].copy(), np.r_[p[3:5], 0.0], len(idx), rms, ok, p.copy())


__all__ = ['MIN_MATCHED', 'MIN_MATCHED_SHARE', 'PRIOR_SD', 'FisheyeCamera', 'LidFit',
           'LidFitter', 'detect_dots', 'matrix_rotvec', 'rotvec_matrix']
