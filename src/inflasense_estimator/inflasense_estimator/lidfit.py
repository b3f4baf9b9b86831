"""The lid's pose fitted to its painted dots, whose layout the stencil fixes.

The shape head reads the lid's pose from pooled features; the lid's dots, taken as geometry,
pin its tilt far better where enough of them are in view (docs/estimator.md, "Pattern-feature
combinations"). This module fits them:

* :class:`FisheyeCamera`: the camera as calibrated (``sensor_msgs/CameraInfo``'s ``K`` and the
  equidistant ``D``, through ``cv2.fisheye``) and its turn from ``inflasense_base``.
* :func:`detect_dots`: compact bright blobs against the background's morphological opening.
* :class:`LidFitter`: the lid's dots projected from a starting pose (the shape head's estimate),
  matched to the blobs seen through every lower cut-out by a vote over the paint's slip and
  turn on the flat sheet (the blobs taken back through the starting pose's cone: near the lens,
  a slip moves each dot's image by another amount), then refined with shrinking gates by
  robust least squares over nine unknowns: the lid's centre (3) and tilt (a rotation vector's
  x and y), its turn, the paint's slip in the sheet's plane (2) and the slope of the lid's
  cone. A fit is accepted when at least ``MIN_MATCHED`` dots matched, and at least
  ``MIN_MATCHED_SHARE`` of those the fitted pose puts in view (a wrong match explains only some
  of the dots it should see).

Layers are given as the shape head gives them: centre (mm) and rotation vector (deg), in
``inflasense_base``. :class:`LidPattern` is the stencil's file (``lid_pattern.yaml``, which
``inflasense generate`` writes beside every bag); given one, estimator_node fits the lid once
every period of image time (:class:`FitSchedule`, :mod:`inflasense_estimator.node`).
``inflasense lidfit`` studies the fit and prints what it takes an image.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from inflasense_common.errors import ConfigError

#: fewest matched dots of an accepted fit, and the least share of the dots that the fitted
#: pose puts in view
MIN_MATCHED = 20
MIN_MATCHED_SHARE = 0.5
#: blob detection: the background's opening (px: a dot is narrower, the dark fabric around the
#: lid wider), least contrast (DN and share of the background), area (px) and elongation (ratio
#: of the principal variances) of a dot facing the lens
_ERODE_PX = 41
_MIN_CONTRAST_DN = 10.0
_MIN_CONTRAST_REL = 0.45
_AREA_PX = (4, 3000)
_MAX_ELONGATION = 3.0
#: a crop's margin around its region (px): the opening's reach (an erosion, then a dilation),
#: the blur's, and a dot's
_CROP_PAD_PX = 2 * (_ERODE_PX // 2) + 10 + 16
#: dots seen obliquely (a lid near the lens) are ellipses: the elongation allowed is this
#: margin over the pose's 90th percentile, at most the second value
_ELONGATION_MARGIN = 1.5
_MAX_ELONGATION_OBLIQUE = 12.0
#: the coarse match: the blobs taken around the start's projection (px), the turns tried
#: (deg), and the paint's slips on the flat sheet (the histogram's half width and bin, mm)
_SEARCH_PX = 74.0
_TURNS_DEG = np.arange(-10.0, 10.01, 1.25)
_SLIP_MM, _SLIP_BIN_MM = 16.0, 0.5
#: the vote's scales of the sheet (the start's height off by up to 12 %), tried in this order
#: until the best is backed by this share of the blobs
_VOTE_SCALES = (1.0, 0.94, 1.06, 0.88, 1.12)
_VOTE_ENOUGH = 0.3
#: gates of the refinement (px), widest first; from the previous image's fit (tracking), fewer
_GATES_PX = (10.0, 7.0, 5.0, 4.0, 3.0)
_TRACK_GATES_PX = (5.0, 3.0)
#: evaluations of one gate's least squares: a good match converges well within them, a wrong
#: one (that will not be accepted) stops there
_MAX_NFEV = 20
#: prior spread of the unknowns around the start: centre (mm), tilt (deg), turn (deg), slip x,
#: y (mm; the weft slips most), the cone's slope
PRIOR_SD = np.array([10.0, 10.0, 10.0, 20.0, 20.0, 6.0, 8.0, 3.0, 0.3])
#: relative step of the fit's forward differences (scipy's '2-point' default)
_FD_STEP = float(np.sqrt(np.finfo(np.float64).eps))


def rotvec_matrix(r_deg: Sequence[float]) -> np.ndarray:
    """3 x 3 rotation of a rotation vector (deg)."""
    R, _ = cv2.Rodrigues(np.radians(np.asarray(r_deg, dtype=np.float64)).reshape(3, 1))
    return R


def matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (deg) of a 3 x 3 rotation."""
    r, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64).reshape(3, 3))
    return np.degrees(r.ravel())


def _tilt_matrices(rx_deg: np.ndarray, ry_deg: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations of the rotation vectors (rx, ry, 0) (deg), Rodrigues' formula."""
    r = np.radians(np.stack([rx_deg, ry_deg, np.zeros_like(rx_deg)], axis=-1))
    th = np.linalg.norm(r, axis=-1)
    k = r / np.where(th > 1e-12, th, 1.0)[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 2], Kx[:, 1, 2] = k[:, 1], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * Kx + (1.0 - c) * (Kx @ Kx)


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
    def from_camera_info(cls, info: Any, base_to_camera: np.ndarray | None = None
                         ) -> FisheyeCamera:
        """From a ``sensor_msgs/CameraInfo`` message, or its content as a dict (``K``/``k``
        and ``D``/``d``)."""
        if not isinstance(info, Mapping):
            info = {'k': list(info.k), 'd': list(info.d),
                    'distortion_model': info.distortion_model}
        k = info.get('K', info.get('k'))
        d = info.get('D', info.get('d'))
        model = info.get('distortion_model', 'equidistant')
        if model != 'equidistant' or k is None or d is None or len(d) != 4:
            raise ValueError(f'an equidistant camera with K and 4 D terms is needed, got '
                             f'{model!r} with {0 if d is None else len(d)} D terms')
        return cls(k, d, base_to_camera)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of points (..., 3) in ``inflasense_base`` (m); NaN behind the lens.

        The equidistant model as ``cv2.fisheye.projectPoints`` has it, in numpy, so that many
        point sets (a fit's Jacobian) are projected in one call."""
        p = np.asarray(points_m, dtype=np.float64) @ self.R.T
        z = p[..., 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        a, b = p[..., 0] / zs, p[..., 1] / zs
        r = np.hypot(a, b)
        th = np.arctan(r)
        th2 = th * th
        k1, k2, k3, k4 = self.D
        thd = th * (1.0 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        scale = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        xd, yd = a * scale, b * scale
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        out = np.stack([u, v], axis=-1)
        out[~front] = np.nan
        return out

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in ``inflasense_base`` of pixels (N, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        xy = cv2.fisheye.undistortPoints(uv, self.K, self.D).reshape(-1, 2)
        ray = np.c_[xy, np.ones(len(xy))]
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        return ray @ self.R


def detect_dots(img: np.ndarray, roi: Sequence[float] | None = None,
                max_elongation: float = _MAX_ELONGATION) -> np.ndarray:
    """Centres (N, 2) (px) of the compact bright blobs of an 8-bit image (mono or BGR),
    intensity-weighted; with ``roi`` (u0, v0, u1, v1 px), only those inside it, found in a
    crop around it wide enough that they are the same as in the whole image.
    ``max_elongation``: the largest ratio of a blob's principal variances (a dot seen
    obliquely is an ellipse)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if roi is None:
        return _detect(img, max_elongation)
    h, w = img.shape
    u0, v0, u1, v1 = (float(v) for v in roi)
    if not (u1 > u0 and v1 > v0 and u1 > 0 and v1 > 0 and u0 < w and v0 < h):
        return np.zeros((0, 2))
    x0, y0 = max(int(u0) - _CROP_PAD_PX, 0), max(int(v0) - _CROP_PAD_PX, 0)
    x1, y1 = min(int(u1) + 1 + _CROP_PAD_PX, w), min(int(v1) + 1 + _CROP_PAD_PX, h)
    c = _detect(img[y0:y1, x0:x1], max_elongation) + np.array([x0, y0], dtype=np.float64)
    keep = (c[:, 0] >= u0) & (c[:, 0] <= u1) & (c[:, 1] >= v0) & (c[:, 1] <= v1)
    return c[keep]


def _detect(img: np.ndarray, max_elongation: float) -> np.ndarray:
    f = img.astype(np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_ERODE_PX, _ERODE_PX))
    bg = cv2.blur(cv2.morphologyEx(img, cv2.MORPH_OPEN, kernel), (21, 21)).astype(np.float32)
    hi = f - bg
    mask = (hi > np.maximum(_MIN_CONTRAST_DN, _MIN_CONTRAST_REL * bg)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = st[:, cv2.CC_STAT_AREA]
    sized = (area >= max(_AREA_PX[0], 3)) & (area <= _AREA_PX[1])
    sized[0] = False                                 # the background's label
    if not sized.any():
        return np.zeros((0, 2))
    # the moments of the blobs of a dot's size only (a glare's large blob costs nothing)
    ys, xs = np.nonzero(sized[lab])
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
    ok = sized & (sw > 0) & (small > 0) & (big <= max_elongation * small)
    return np.stack([mx[ok], my[ok]], axis=1)


#: the first line's format name of a lid pattern file
LID_PATTERN_FORMAT = 'inflasense_lid_pattern_v1'


def require_shape_head(model: Any, model_path: Any, what: str) -> None:
    """Raise :class:`ConfigError` (one line, beginning with ``what``: the parameter or option
    that asks for the fit) unless ``model`` has a shape head, which the lid fit starts from."""
    if model.shape is None:
        raise ConfigError(f'{what}: the lid fit starts from the shape head, and {model_path} '
                          'has none')


@dataclass(frozen=True)
class LidPattern:
    """The lid's painted dots as the stencil lays them on the flat sheet (m, the lid's frame:
    x, y along the base's when the lid is level and unturned), with the radius of the lower
    rings' cut-outs and the sheet's from the lid's centre to its rim (m)."""

    dots_xy_m: np.ndarray
    cutout_radius_m: float
    sheet_radius_m: float
    dot_diameter_m: float
    description: str = ''

    def fitter(self, camera: FisheyeCamera) -> LidFitter:
        """The fitter of this lid seen by ``camera``."""
        return LidFitter(camera, self.dots_xy_m, self.cutout_radius_m, self.sheet_radius_m)

    def save(self, path: str | Path) -> None:
        """Write it as YAML (plain lists, metres)."""
        import yaml
        doc = {'format': LID_PATTERN_FORMAT, 'description': self.description,
               'cutout_radius_m': float(self.cutout_radius_m),
               'sheet_radius_m': float(self.sheet_radius_m),
               'dot_diameter_m': float(self.dot_diameter_m),
               'dots_xy_m': [[round(float(x), 9), round(float(y), 9)]
                             for x, y in np.asarray(self.dots_xy_m).reshape(-1, 2)]}
        head = "# the lid's painted dots (inflasense_estimator.lidfit.LidPattern)\n"
        Path(path).write_text(head + yaml.safe_dump(doc, sort_keys=False,
                                                    default_flow_style=None))

    @classmethod
    def load(cls, path: str | Path) -> LidPattern:
        """Read a file :meth:`save` wrote (or one measured on the rig, in the same form).

        Raises:
            ConfigError: a missing or unreadable file, another format, or bad values (one line
                naming the file and what is wrong).
        """
        import yaml
        try:
            doc = yaml.safe_load(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f'{path}: cannot read the lid pattern ({exc.strerror})') from None
        except yaml.YAMLError as exc:
            raise ConfigError(f'{path}: not YAML ({str(exc).splitlines()[0]})') from None
        if not isinstance(doc, dict) or doc.get('format') != LID_PATTERN_FORMAT:
            raise ConfigError(f'{path}: not a lid pattern file (format {LID_PATTERN_FORMAT!r} '
                              'expected)')
        try:
            dots = np.asarray(doc['dots_xy_m'], dtype=np.float64)
            radii = [float(doc[k]) for k in ('cutout_radius_m', 'sheet_radius_m',
                                             'dot_diameter_m')]
        except KeyError as exc:
            raise ConfigError(f'{path}: no {exc.args[0]}') from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'{path}: a value is not a number ({exc})') from None
        if dots.ndim != 2 or dots.shape[1] != 2 or len(dots) < MIN_MATCHED:
            raise ConfigError(f'{path}: dots_xy_m must be a list of at least {MIN_MATCHED} '
                              f'[x, y] pairs, got shape {dots.shape}')
        if not (np.isfinite(dots).all() and all(math.isfinite(r) and r > 0 for r in radii)):
            raise ConfigError(f'{path}: the dots and radii must be finite, the radii > 0')
        return cls(dots, *radii, description=str(doc.get('description', '')))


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

    def elongation_for(self, p: np.ndarray) -> float:
        """The largest elongation (ratio of principal variances) to take a blob for a dot at
        the unknowns ``p``: dots seen obliquely are ellipses; ``_ELONGATION_MARGIN`` times the
        90th percentile of those the pose puts in the image, within ``_MAX_ELONGATION`` (a lid
        facing the lens) and ``_MAX_ELONGATION_OBLIQUE``."""
        n = len(self.dots)
        # each dot's image ellipse: its centre's and two edge points' projections (0.5 mm)
        q = np.vstack([self.dots, self.dots + [5e-4, 0.0], self.dots + [0.0, 5e-4]])
        px = LidFitter(self.camera, q, self.cutout_r, self.slant).project(p)
        J = np.stack([px[n:2 * n] - px[:n], px[2 * n:] - px[:n]], axis=-1)      # (n, 2, 2)
        J = J[np.isfinite(J).all(axis=(1, 2))]
        if len(J) == 0:
            return _MAX_ELONGATION
        sv = np.linalg.svd(J, compute_uv=False)
        ratio = (sv[:, 0] / np.maximum(sv[:, 1], 1e-12)) ** 2
        return float(np.clip(_ELONGATION_MARGIN * np.percentile(ratio, 90), _MAX_ELONGATION,
                             _MAX_ELONGATION_OBLIQUE))

    def project(self, p: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """Pixels (N, 2) of the lid's dots (those of ``idx``, or all) for the unknowns ``p``
        (see :data:`PRIOR_SD`); for a stack of unknowns (M, 9), (M, N, 2)."""
        p = np.asarray(p, dtype=np.float64)
        P = p.reshape(-1, 9)
        x, y, z, rx, ry, turn, sx, sy, sin_a = (P[:, k, None] for k in range(9))
        dots = self.dots if idx is None else self.dots[idx]
        c, s = np.cos(np.radians(turn)), np.sin(np.radians(turn))
        fx, fy = dots[None, :, 0] - sx * 1e-3, dots[None, :, 1] - sy * 1e-3
        fx, fy = c * fx + s * fy, -s * fx + c * fy
        sin_a = np.clip(sin_a, 0.0, 0.95)
        cos_a = np.sqrt(1.0 - sin_a * sin_a)
        # the flat sheet on the cone: the slant distance from the centre is kept
        local = np.stack([fx * cos_a, fy * cos_a, -np.hypot(fx, fy) * sin_a], axis=-1)
        R = _tilt_matrices(P[:, 3], P[:, 4])
        world = (np.einsum('mnj,mij->mni', local, R)
                 + np.stack([x, y, z], axis=-1) * 1e-3)
        out = self.camera.project(world)
        return out[0] if p.ndim == 1 else out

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

    def _blobs(self, img: np.ndarray, p: np.ndarray, margin_px: float,
               lower: Sequence[np.ndarray]) -> np.ndarray:
        """The blobs in view within ``margin_px`` of the dots' projection for ``p`` (the
        unknowns) grown to a box."""
        proj = self.project(p)
        proj = proj[np.isfinite(proj).all(1)]
        if len(proj) == 0:
            return np.zeros((0, 2))
        lo, hi = proj.min(0) - margin_px, proj.max(0) + margin_px
        return self.in_view(detect_dots(img, (lo[0], lo[1], hi[0], hi[1]), self.elongation_for(p)),
                            lower)

    def on_sheet(self, blobs: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The blobs (N, 2 px) taken back onto the flat sheet (mm, the stencil's frame, before
        turn and slip) through the lid's cone at the unknowns ``p``; NaN rows for rays that
        miss it. The inverse of :meth:`project` for zero turn and slip."""
        rays = self.camera.rays(blobs)
        R = _tilt_matrices(p[3:4], p[4:5])[0]
        o = R.T @ (-np.asarray(p[:3], dtype=np.float64) * 1e-3)     # the lens, lid frame
        lx, ly, lz = (rays @ R).T
        sin_a = float(np.clip(p[8], 0.0, 0.95))
        cos_a = math.sqrt(1.0 - sin_a * sin_a)
        s2 = (sin_a / cos_a) ** 2
        # the cone z = -tan(a) * hypot(x, y) (z <= 0): the nearest crossing in front of the lens
        A = lz * lz - s2 * (lx * lx + ly * ly)
        B = 2.0 * (o[2] * lz - s2 * (o[0] * lx + o[1] * ly))
        C = o[2] ** 2 - s2 * (o[0] ** 2 + o[1] ** 2)
        with np.errstate(divide='ignore', invalid='ignore'):
            root = np.sqrt(np.maximum(B * B - 4.0 * A * C, 0.0))    # 0 on a flat lid
            ts = np.stack([(-B - root) / (2.0 * A), (-B + root) / (2.0 * A)])
        zs = o[2] + ts * lz
        ts[~(np.isfinite(ts) & (ts > 0) & (zs <= 1e-9))] = np.inf
        t = ts.min(axis=0)
        hx, hy = o[0] + t * lx, o[1] + t * ly
        out = np.stack([hx, hy], axis=1) / cos_a * 1e3       # slant distance kept: flat sheet
        out[~np.isfinite(t)] = np.nan
        return out

    def _coarse(self, blobs: np.ndarray, p: np.ndarray
                ) -> tuple[float, np.ndarray, float] | None:
        """The turn (deg), paint slip (mm) and scale on which most dot-blob offsets agree on
        the flat sheet (the blobs taken back through the start's cone); None when no dot has a
        blob within the slips searched.

        A start too near or too far takes the blobs back onto a sheet scaled by the ratio of
        the heights (about the lens's axis, which differs from scaling about the lid's centre
        by a slip). The scales of ``_VOTE_SCALES`` are tried in turn until the best vote is
        backed by ``_VOTE_ENOUGH`` of the blobs."""
        q = self.on_sheet(blobs, p)
        q = q[np.isfinite(q).all(1)]
        if len(q) == 0:
            return None
        best: tuple[int, float, np.ndarray, float] | None = None
        for scale in _VOTE_SCALES:
            turn, slip, support = self._vote(q * scale)
            if best is None or support > best[0]:
                best = (support, turn, slip, scale)
            if best[0] >= _VOTE_ENOUGH * len(q):
                break
        return None if best[0] == 0 else best[1:]

    def _vote(self, q: np.ndarray) -> tuple[float, np.ndarray, int]:
        """(turn deg, slip mm, support): the histogram's peak over turns and slips of the
        offsets from the sheet points ``q`` (mm) to the stencil's dots, and how many offsets
        lie within a bin of it."""
        dots = self.dots * 1e3
        best, turn, slip, near = -1.0, 0.0, np.zeros(2), np.zeros((0, 2))
        bins = int(round(2 * _SLIP_MM / _SLIP_BIN_MM))
        for tr in _TURNS_DEG:
            c, s = math.cos(math.radians(tr)), math.sin(math.radians(tr))
            qt = q @ np.array([[c, s], [-s, c]])       # each row turned by tr
            off = (dots[:, None] - qt[None]).reshape(-1, 2)
            off = off[(np.abs(off) < _SLIP_MM).all(1)]
            k2 = np.minimum(((off + _SLIP_MM) // _SLIP_BIN_MM).astype(np.intp), bins - 1)
            hist = np.bincount(k2[:, 0] * bins + k2[:, 1], minlength=bins * bins)
            hist = cv2.GaussianBlur(hist.reshape(bins, bins).astype(np.float32), (0, 0), 0.8)
            k = np.unravel_index(int(hist.argmax()), hist.shape)
            if hist[k] > best:
                best, turn, near = float(hist[k]), float(tr), off
                slip = (np.array(k, float) + 0.5) * _SLIP_BIN_MM - _SLIP_MM
        support = int((np.abs(near - slip) <= _SLIP_BIN_MM).all(1).sum()) if best > 0 else 0
        return turn, slip, support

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
        if previous is not None and previous.accepted and previous.params is not None:
            # the previous image's pose is the start; the prior stays the head's pose, with
            # the previous paint's slip and turn and the cone's slope
            blobs = self._blobs(img, previous.params, _TRACK_GATES_PX[0] + 2.0, lower)
            prior = np.r_[p0[:5], previous.params[5:]]
            out = (None if len(blobs) < 6 else
                   self._refine(img, blobs, previous.params.copy(), prior, _TRACK_GATES_PX,
                                lower))
            if out is not None and out.accepted:
                return LidFit(out.centre_mm, out.rotvec_deg, out.matched, out.residual_px,
                              True, out.params, tracked=True)
        # the vote may move the projection by up to its offsets, the first gate beyond that
        blobs = self._blobs(img, p0, _SEARCH_PX, lower)
        if len(blobs) < 6:
            return none
        coarse = self._coarse(blobs, p0)
        if coarse is None:
            return none
        p = p0.copy()
        p[5], p[6:8], scale = coarse
        p[2] *= scale
        out = self._refine(img, blobs, p, p0, _GATES_PX, lower)
        return none if out is None else out

    def _refine(self, img: np.ndarray, blobs: np.ndarray, p: np.ndarray, p0: np.ndarray,
                gates: Sequence[float], lower: Sequence[np.ndarray]) -> LidFit | None:
        """Match and fit with each gate in turn from ``p`` (the prior's centre ``p0``); None
        when a gate matches fewer than 5 dots."""
        idx = bj = np.zeros(0, int)
        for gate in gates:
            d = np.linalg.norm(self.project(p)[:, None, :] - blobs[None], axis=2)
            d[~np.isfinite(d)] = np.inf
            j = d.argmin(1)
            ok = d[np.arange(len(d)), j] < gate
            if ok.sum() < 5:
                return None
            idx, bj = np.flatnonzero(ok), j[ok]
            target = blobs[bj]

            def res(q: np.ndarray, idx: np.ndarray = idx, target: np.ndarray = target
                    ) -> np.ndarray:
                r = (self.project(q, idx) - target).ravel()
                return np.r_[np.nan_to_num(r, nan=1e3), (q - p0) / PRIOR_SD]

            def jac(q: np.ndarray, idx: np.ndarray = idx, target: np.ndarray = target
                    ) -> np.ndarray:
                # forward differences (scipy's '2-point' steps), all nine in one projection
                h = _FD_STEP * np.maximum(1.0, np.abs(q))
                stack = np.vstack([q, q + np.diag(h)])
                px = np.nan_to_num(self.project(stack, idx) - target, nan=1e3).reshape(10, -1)
                J = ((px[1:] - px[0]) / h[:, None]).T
                return np.vstack([J, np.diag(1.0 / PRIOR_SD)])
            p = least_squares(res, p, jac=jac, loss='soft_l1', f_scale=1.5,
                              max_nfev=_MAX_NFEV).x
        proj = self.project(p)
        rms = float(np.sqrt(np.mean((proj[idx] - blobs[bj]) ** 2)))
        h, w = img.shape[:2]
        inside = (np.isfinite(proj).all(1) & (proj[:, 0] >= 0) & (proj[:, 0] <= w - 1)
                  & (proj[:, 1] >= 0) & (proj[:, 1] <= h - 1))
        expected = len(self.in_view(proj[inside], lower))
        ok = len(idx) >= max(MIN_MATCHED, MIN_MATCHED_SHARE * expected)
        return LidFit(p[:3].copy(), np.r_[p[3:5], 0.0], len(idx), rms, ok, p.copy())


class FitSchedule:
    """When to fit the lid, by the images' stamps, and how long a fit's correction lasts.

    A fit is due once ``period_s`` of stamp time has passed since the last one. Between fits,
    the last accepted fit's correction of the head (its innovation) is carried to the images up
    to ``hold_s`` after it. Every decision is on the stamps, so a run on sim time is
    deterministic.
    """

    def __init__(self, period_s: float, hold_s: float) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.hold_ns = int(round(hold_s * 1e9))
        self._next_ns: int | None = None
        self._accepted_ns: int | None = None
        self.correction: np.ndarray | None = None

    def due(self, stamp_ns: int) -> bool:
        """Whether the image stamped ``stamp_ns`` is to be fitted (a stamp before the last fit's,
        a clock that started again, starts the schedule again)."""
        if self._next_ns is not None and stamp_ns < self._next_ns - self.period_ns:
            self._next_ns = self._accepted_ns = None
            self.correction = None
        return self._next_ns is None or stamp_ns >= self._next_ns

    def done(self, stamp_ns: int, correction: np.ndarray | None) -> None:
        """The fit of the image ``stamp_ns`` ran: ``correction`` is the accepted fit's
        measurement minus the head's estimate of it (None: not accepted)."""
        if correction is not None:
            self._accepted_ns = stamp_ns
            self.correction = np.asarray(correction, dtype=np.float64)
        self._next_ns = stamp_ns + self.period_ns

    def carried(self, stamp_ns: int) -> np.ndarray | None:
        """The last accepted fit's correction, for an image not fitted, while it holds."""
        if self._accepted_ns is None or not 0 <= stamp_ns - self._accepted_ns <= self.hold_ns:
            return None
        return self.correction


__all__ = ['LID_PATTERN_FORMAT', 'MIN_MATCHED', 'MIN_MATCHED_SHARE', 'PRIOR_SD', 'FisheyeCamera',
           'FitSchedule', 'LidFit', 'LidFitter', 'LidPattern', 'detect_dots', 'matrix_rotvec',
           'require_shape_head', 'rotvec_matrix']
