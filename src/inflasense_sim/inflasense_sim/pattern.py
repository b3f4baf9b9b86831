"""The painted pattern on the fabric layers the camera sees, as albedo textures.

Paper (Hardware section, Fig. "Pattern"): black TPU-coated poplin; white textile spray paint
applied through a laser-cut stencil in four light coats; white dashed rings around the circular
cut-out of each bellow, so the bellows are easy to tell apart, and 2 mm white dots scattered
around the rings, so their displacement can be observed [S]. Everything else here is [A].

A texture is the *flat* sheet as it lay under the stencil, seen from the camera side: a square
image centred on the sheet's axis, ``mm_per_px`` per texel, x along the layer's local x. When the
bellow inflates the sheet becomes a cone; the renderer maps a point on the cone back to the flat
sheet (inextensible fabric keeps the slant distance from the seam), so the paint stays where the
stencil put it. The layout is seeded by layer index and ``pattern_seed`` only: the same actuator
in every run.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Collapsed bellow radius (m) [S: 140 mm diameter].
OUTER_RADIUS_M = 0.070
#: Cut-out radius of the three rings (m) [A: identical laser-cut rings; 30 mm keeps three
#: cut-outs nested in view from 10 to 100 mm elongation, as in the paper's Fig. 1 right].
CUTOUT_RADIUS_M = 0.030
#: Albedo of the black poplin [A: black cotton-blend fabric reflects 3-5 %].
ALBEDO_FABRIC = 0.04
#: Albedo of the white spray paint on fabric [A: white textile paint, four thin coats].
ALBEDO_PAINT = 0.75
#: Low-frequency relative variation of the paint albedo (1 sigma) [A: thin sprayed coats].
PAINT_NONUNIFORMITY = 0.06
#: Fine relative variation of the fabric albedo (weave, 1 sigma) [A].
FABRIC_NONUNIFORMITY = 0.10
#: Dot diameter (m) [S].
DOT_DIAMETER_M = 0.002
#: Dashed ring: distance of its centre line from the cut-out edge, width (m), dash count and the
#: painted fraction of each period [A].
RING_OFFSET_M = 0.004
RING_WIDTH_M = 0.0015
RING_DASHES = 24
RING_DUTY = 0.55
#: Dashed ring radius on the closed lid, which has no cut-out (m) [A].
LID_RING_RADIUS_M = 0.020
#: Dots: closest spacing between dot centres (m) and number per layer [A].
DOT_MIN_SPACING_M = 0.005
DOTS_PER_LAYER = 36
#: Edge softness of sprayed paint under a stencil (m, Gaussian sigma) [A].
PAINT_EDGE_SIGMA_M = 0.00015
#: Default seed of the pattern layout: one fixed actuator.
PATTERN_SEED = 2019
#: How the lid is painted: ``paper`` as the rings (``DOTS_PER_LAYER`` dots over the disc out to
#: 1.5 cut-out radii), or ``dense``: ``DENSE_LID_DOTS`` dots of the same size, at least
#: ``DENSE_LID_SPACING_M`` apart, inside ``DENSE_LID_RADIUS_M``, the disc that the three
#: cut-outs keep in view [A: a stencil with more holes; docs/estimator.md, "Pattern-feature
#: combinations", measures what it does for the lid's tilt].
LID_LAYOUTS = ('paper', 'dense')
#: the simulated actuator's lid: densely painted, so that its dots pin its pose (the paper's
#: layout stays available)
DEFAULT_LID_LAYOUT = 'dense'
DENSE_LID_DOTS = 90
DENSE_LID_SPACING_M = 0.0042
DENSE_LID_RADIUS_M = 0.030


@dataclass(frozen=True)
class LayerPattern:
    """Where the paint is on one layer (all in metres, in the flat sheet's frame)."""

    cutout_radius_m: float           # 0 for the closed lid
    ring_radius_m: float
    ring_phase_rad: float
    dots_xy_m: np.ndarray            # (N, 2) dot centres


def check_lid_layout(lid_layout: str) -> str:
    """``lid_layout`` if it is one of ``LID_LAYOUTS``.

    Raises:
        ValueError: another name.
    """
    if lid_layout not in LID_LAYOUTS:
        raise ValueError(f'unknown lid layout {lid_layout!r} '
                         f'(expected one of: {", ".join(LID_LAYOUTS)})')
    return lid_layout


def layer_pattern(index: int, n_layers: int = 4, pattern_seed: int = PATTERN_SEED,
                  cutout_radius_m: float = CUTOUT_RADIUS_M,
                  outer_radius_m: float = OUTER_RADIUS_M,
                  lid_layout: str = DEFAULT_LID_LAYOUT) -> LayerPattern:
    """The fixed random layout of layer ``index`` (the last layer is the closed lid).

    Dots are thrown uniformly over the annulus from just outside the dashed ring out to where
    the camera can still see the sheet through the cut-out below (on the lid: over the disc),
    and kept if no closer than ``DOT_MIN_SPACING_M`` to one already placed, until
    ``DOTS_PER_LAYER`` are placed. A ``dense`` lid (``LID_LAYOUTS``) has ``DENSE_LID_DOTS`` of
    them, ``DENSE_LID_SPACING_M`` apart, inside ``DENSE_LID_RADIUS_M``; the rings are the same
    in both layouts.
    """
    check_lid_layout(lid_layout)
    rng = np.random.default_rng([pattern_seed, index])
    lid = index == n_layers - 1
    dense = lid and lid_layout == 'dense'
    rc = 0.0 if lid else cutout_radius_m
    ring_r = LID_RING_RADIUS_M if lid else rc + RING_OFFSET_M
    r_min = 0.003 if lid else ring_r + RING_WIDTH_M / 2 + DOT_DIAMETER_M
    # where the camera can see the sheet: ring sheets out to ~2 r_c, the lid inside ~1.5 r_c
    r_max = min(outer_radius_m - 0.005, (1.5 if lid else 2.0) * cutout_radius_m + 0.003)
    count, spacing = DOTS_PER_LAYER, DOT_MIN_SPACING_M
    if dense:
        r_max, count, spacing = DENSE_LID_RADIUS_M, DENSE_LID_DOTS, DENSE_LID_SPACING_M
    dots: list[tuple[float, float]] = []
    for _ in range(20000 if not dense else 100000):
        if len(dots) >= count:
            break
        # area-uniform radius in the annulus
        r = np.sqrt(rng.uniform(r_min ** 2, r_max ** 2))
        phi = rng.uniform(0.0, 2 * np.pi)
        if lid and abs(r - ring_r) < RING_WIDTH_M / 2 + DOT_DIAMETER_M:
            continue
        p = (r * np.cos(phi), r * np.sin(phi))
        if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 >= spacing ** 2 for q in dots):
            dots.append(p)
    return LayerPattern(cutout_radius_m=rc, ring_radius_m=ring_r,
                        ring_phase_rad=float(rng.uniform(0, 2 * np.pi)),
                        dots_xy_m=np.asarray(dots, dtype=np.float64).reshape(-1, 2))


def lid_pattern(lid_layout: str = DEFAULT_LID_LAYOUT, pattern_seed: int = PATTERN_SEED):
    """The lid's stencil as :class:`inflasense_estimator.lidfit.LidPattern`: its dots on the
    flat sheet, the cut-outs' radius and the sheet's (what the lid's dot fit needs)."""
    from inflasense_estimator.lidfit import LidPattern
    pat = layer_pattern(3, 4, pattern_seed, lid_layout=lid_layout)
    return LidPattern(pat.dots_xy_m, CUTOUT_RADIUS_M, OUTER_RADIUS_M, DOT_DIAMETER_M,
                      description=f'the simulated lid, {lid_layout} layout, pattern seed '
                                  f'{pattern_seed}')


def paint_mask(pat: LayerPattern, size_px: int, mm_per_px: float,
               supersample: int = 3) -> np.ndarray:
    """Painted fraction of each texel (float32 in 0..1), anti-aliased by supersampling.

    Args:
        pat: the layer's layout.
        size_px: texture side (texels); the sheet's axis is at the centre.
        mm_per_px: texel size (mm).
        supersample: sub-samples per texel side.
    """
    n = size_px * supersample
    m_per_sub = mm_per_px * 1e-3 / supersample
    c = (n - 1) / 2.0
    ax = (np.arange(n, dtype=np.float32) - c) * m_per_sub
    x, y = np.meshgrid(ax, ax)
    # the dashed ring: angles only where the ring's band is (a few % of the sheet)
    iy, ix = np.nonzero(np.abs(np.hypot(x, y) - pat.ring_radius_m) <= RING_WIDTH_M / 2)
    phi = np.arctan2(y[iy, ix], x[iy, ix]) - pat.ring_phase_rad
    dash = np.mod(phi * (RING_DASHES / (2 * np.pi)), 1.0) < RING_DUTY
    mask = np.zeros((n, n), np.float32)
    mask[iy[dash], ix[dash]] = 1.0
    # dots: sub-sample coverage from the exact distance (the supersampling does the rest)
    rad = DOT_DIAMETER_M / 2 / m_per_sub
    h = int(np.ceil(rad)) + 2
    for dx, dy in pat.dots_xy_m:
        cx, cy = dx / m_per_sub + c, dy / m_per_sub + c
        x0, y0 = int(np.floor(cx)) - h, int(np.floor(cy)) - h
        x1, y1 = min(x0 + 2 * h + 2, n), min(y0 + 2 * h + 2, n)
        x0, y0 = max(x0, 0), max(y0, 0)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        cover = np.clip(rad - np.hypot(xx - cx, yy - cy) + 0.5, 0.0, 1.0)
        np.maximum(mask[y0:y1, x0:x1], cover, out=mask[y0:y1, x0:x1])
    small = cv2.resize(mask, (size_px, size_px),
                       interpolation=cv2.INTER_AREA)
    sigma = PAINT_EDGE_SIGMA_M * 1e3 / mm_per_px
    if sigma > 0.3:
        small = cv2.GaussianBlur(small, (0, 0), sigma)
    return np.clip(small, 0.0, 1.0)


def layer_texture(index: int, n_layers: int = 4, mm_per_px: float = 0.2,
                  pattern_seed: int = PATTERN_SEED,
                  cutout_radius_m: float = CUTOUT_RADIUS_M,
                  outer_radius_m: float = OUTER_RADIUS_M,
                  lid_layout: str = DEFAULT_LID_LAYOUT) -> np.ndarray:
    """Albedo texture (float32, square, side covering the sheet's 2 x outer radius).

    Paint albedo varies smoothly (sprayed coats), the fabric finely (weave); both fixed per
    layer by the seed.
    """
    pat = layer_pattern(index, n_layers, pattern_seed, cutout_radius_m, outer_radius_m,
                        lid_layout)
    size = int(np.ceil(2 * outer_radius_m * 1e3 / mm_per_px)) + 2
    paint = paint_mask(pat, size, mm_per_px, supersample=2)
    rng = np.random.default_rng([pattern_seed, index, 1])
    low = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0),
                           5.0 / mm_per_px)   # ~5 mm blotches of paint thickness
    low *= PAINT_NONUNIFORMITY / max(float(low.std()), 1e-9)
    fine = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), 1.0)
    fine *= FABRIC_NONUNIFORMITY / max(float(fine.std()), 1e-9)
    fabric = ALBEDO_FABRIC * (1.0 + fine)
    white = ALBEDO_PAINT * (1.0 + low)
    return np.clip(fabric + paint * (white - fabric), 0.0, 1.0).astype(np.float32)


def pattern_textures(n_layers: int = 4, mm_per_px: float = 0.2,
                     pattern_seed: int = PATTERN_SEED,
                     cutout_radius_m: float = CUTOUT_RADIUS_M,
                     outer_radius_m: float = OUTER_RADIUS_M,
                     lid_layout: str = DEFAULT_LID_LAYOUT) -> list[np.ndarray]:
    """The albedo textures of all layers, bottom to top (the last is the closed lid)."""
    return [layer_texture(i, n_layers, mm_per_px, pattern_seed, cutout_radius_m, outer_radius_m,
                          lid_layout)
            for i in range(n_layers)]
