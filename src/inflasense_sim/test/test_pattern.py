"""The painted pattern: seeded layout, 2 mm dots, dashed rings round the cut-outs."""
from __future__ import annotations

import numpy as np
import pytest

from inflasense_sim import pattern as pt


@pytest.mark.parametrize('index', [0, 1, 2, 3])
def test_dot_layout_is_fixed_spaced_and_around_the_ring(index):
    # the paper's layout (the dense lid's: tests/unit/test_lidfit.py)
    a = pt.layer_pattern(index, lid_layout='paper')
    b = pt.layer_pattern(index, lid_layout='paper')
    assert np.array_equal(a.dots_xy_m, b.dots_xy_m)          # the same actuator every run
    assert len(a.dots_xy_m) == pt.DOTS_PER_LAYER
    d = np.linalg.norm(a.dots_xy_m[:, None] - a.dots_xy_m[None], axis=2)
    d[np.diag_indices_from(d)] = np.inf
    assert d.min() >= pt.DOT_MIN_SPACING_M - 1e-12
    r = np.hypot(*a.dots_xy_m.T)
    lid = index == 3
    assert (a.cutout_radius_m == 0.0) == lid
    # no dot on the dashed ring or inside the cut-out
    assert np.all(np.abs(r - a.ring_radius_m) > pt.RING_WIDTH_M / 2 + pt.DOT_DIAMETER_M / 2)
    assert np.all(r > a.cutout_radius_m + pt.DOT_DIAMETER_M / 2)
    assert np.all(r < pt.OUTER_RADIUS_M)


def test_layers_differ_and_seed_changes_the_actuator():
    assert not np.array_equal(pt.layer_pattern(0).dots_xy_m, pt.layer_pattern(1).dots_xy_m)
    assert not np.array_equal(pt.layer_pattern(0).dots_xy_m,
                              pt.layer_pattern(0, pattern_seed=1).dots_xy_m)


def test_paint_mask_dot_size_and_dash_duty():
    mm = 0.2
    pat = pt.layer_pattern(1)
    size = int(2 * pt.OUTER_RADIUS_M * 1e3 / mm) + 2
    mask = pt.paint_mask(pat, size, mm, supersample=2)
    c = (size - 1) / 2
    # a 2 mm dot: painted area ~ pi (1 mm)^2 in a 4 mm window round its centre
    dx, dy = pat.dots_xy_m[0]
    u, v = int(round(dx * 1e3 / mm + c)), int(round(dy * 1e3 / mm + c))
    h = int(2.0 / mm)
    area_mm2 = mask[v - h:v + h + 1, u - h:u + h + 1].sum() * mm * mm
    assert area_mm2 == pytest.approx(np.pi * 1.0 ** 2, rel=0.1)
    # along the ring's centre line, the painted fraction is the dash duty
    phi = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    rr = pat.ring_radius_m * 1e3 / mm
    vals = mask[np.round(c + rr * np.sin(phi)).astype(int), np.round(c + rr * np.cos(phi))
                .astype(int)]
    assert (vals > 0.5).mean() == pytest.approx(pt.RING_DUTY, abs=0.05)
    # between the cut-out edge and the ring: bare fabric
    r_gap = (pat.cutout_radius_m + 0.0015) * 1e3 / mm
    gap = mask[np.round(c + r_gap * np.sin(phi)).astype(int),
               np.round(c + r_gap * np.cos(phi)).astype(int)]
    assert gap.max() < 0.05


def test_texture_albedos():
    tex = pt.layer_texture(0, mm_per_px=0.25)
    assert tex.dtype == np.float32 and tex.shape[0] == tex.shape[1]
    assert tex.shape[0] * 0.25 >= 2 * pt.OUTER_RADIUS_M * 1e3
    fabric = np.median(tex)
    assert fabric == pytest.approx(pt.ALBEDO_FABRIC, rel=0.15)
    assert np.percentile(tex, 99.9) == pytest.approx(pt.ALBEDO_PAINT, rel=0.2)
    assert 0.0 <= tex.min() and tex.max() <= 1.0
    assert np.array_equal(tex, pt.layer_texture(0, mm_per_px=0.25))
