"""FisheyeRenderer: geometry seen in the images, lighting regimes, determinism, intrinsics."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from inflasense_sim import camera_model as cm
from inflasense_sim.camera_model import FisheyeRenderer, state_for


@pytest.fixture(scope='module')
def clean() -> FisheyeRenderer:
    """Noise-free, uncompressed: the expected image; the camera unturned in its seat (u along
    +x), which the geometry checks below are written for."""
    return FisheyeRenderer(noise=False, jpeg_quality=0, mount_yaw_rad=0.0)


@pytest.fixture(scope='module')
def noisy() -> FisheyeRenderer:
    return FisheyeRenderer(seed=3, mount_yaw_rad=0.0)


def ring_radii(img: np.ndarray, cx: float = 319.5, cy: float = 239.5) -> list[float]:
    """Radii (px) of the bright rings, from the radial profile over the horizontal sectors
    (the frame is wider than tall; averaging over angle bridges the dash gaps)."""
    polar = cv2.warpPolar(img.astype(np.float32), (360, 360), (cx, cy), 360,
                          cv2.WARP_POLAR_LINEAR)              # rows: angle, cols: radius
    rows = np.r_[0:25, 155:205, 335:360]
    prof = polar[rows, :318].mean(axis=0)
    prof = np.convolve(prof, np.ones(3) / 3, mode='same')
    # local contrast: the periphery is dimmer (LED falloff, vignetting) than the centre
    base = np.array([np.median(prof[max(r - 15, 0):r + 16]) for r in range(prof.size)])
    lift = prof - base
    peaks = [r for r in range(2, 315)
             if lift[r] > 8 and prof[r] >= prof[r - 1] and prof[r] > prof[r + 1]]
    # merge peaks of one ring (dash edges): keep one per 6 px
    merged: list[float] = []
    for r in peaks:
        if not merged or r - merged[-1] > 6:
            merged.append(float(r))
    return merged


def test_rings_shrink_as_the_actuator_elongates(clean):
    outer, inner = [], []
    for e in (0.030, 0.040, 0.055, 0.070, 0.090):
        radii = ring_radii(clean.render(state_for(e)))
        assert len(radii) >= 2, f'{e}: rings {radii}'
        inner.append(radii[0])
        outer.append(radii[-1])
    assert np.all(np.diff(inner) < 0), inner
    assert np.all(np.diff(outer) < 0), outer
    # they follow the projection of the painted lid ring (r = 20 mm on the lid)
    st = state_for(0.055)
    lid = st.layers[-1]
    expect = float(np.hypot(*(clean.project(np.array([[cm.pattern.LID_RING_RADIUS_M, 0.0,
                                                        lid.z]]))[0] - [319.5, 239.5])))
    radii = ring_radii(clean.render(st))
    assert min(abs(r - expect) for r in radii) < 4.0, (expect, radii)


def _centre_shift(a: np.ndarray, b: np.ndarray, half: int = 100) -> np.ndarray:
    """Image motion (du, dv) of the content of the central window from ``a`` to ``b``."""
    win = (slice(240 - half, 240 + half), slice(320 - half, 320 + half))
    han = cv2.createHanningWindow((2 * half, 2 * half), cv2.CV_64F)
    (du, dv), _ = cv2.phaseCorrelate(a[win].astype(np.float64), b[win].astype(np.float64), han)
    return np.array([du, dv])


def test_innermost_ring_moves_with_the_lateral_shift(clean):
    # at 60 mm the central 200 x 200 px show only the lid (its dashed ring and dots)
    st0 = state_for(0.060)
    a = clean.render(st0)
    for shift in ((0.008, 0.0), (0.0, -0.008)):
        st = state_for(0.060, shift)
        lid = st.layers[-1]
        # geometry: the lid centre moves in the image as the projection says (u along +x,
        # v along +y): 8 mm at 55 mm is ~8 deg, ~36 px
        expect = clean.project(np.array([[lid.x, lid.y, lid.z]]))[0] - [319.5, 239.5]
        got = _centre_shift(a, clean.render(st))
        assert np.abs(got - expect).max() < 6, (shift, got, expect)
        assert np.linalg.norm(got) > 25


def test_painted_ring_lands_where_camera_info_projects_it(clean):
    """Render vs intrinsics: the dashed ring of sheet 0, projected with cv2.fisheye and the
    published K, D, falls on paint; 2.5 mm further in it falls on black fabric."""
    st = state_for(0.050)
    img = clean.render(st)
    info = clean.camera_info()
    K = np.array(info['K']).reshape(3, 3)
    D = np.array(info['D']).reshape(4, 1)
    geom = clean._layer_geoms(st)[0]

    def on_sheet(ell_m: float) -> np.ndarray:   # points at slant distance ell from the seam
        phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        rho = geom.rc + ell_m * geom.cos_a
        z = geom.c[2] - ell_m * geom.sin_a
        return np.stack([rho * np.cos(phi), rho * np.sin(phi), np.full_like(phi, z)], axis=1)

    def painted_fraction(ell_m: float) -> float:
        pts = on_sheet(ell_m)
        uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        uv = uv.reshape(-1, 2)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < 639) & (uv[:, 1] >= 0) & (uv[:, 1] < 479)
        u, v = np.round(uv[ok]).astype(int).T
        return float((img[v, u] > 60).mean())     # paint ~100 DN here, fabric ~30

    ring = painted_fraction(cm.pattern.RING_OFFSET_M)
    assert 0.35 < ring < 0.8, ring                   # dashes cover RING_DUTY of the circle
    assert painted_fraction(cm.pattern.RING_OFFSET_M - 0.0025) < 0.05


def test_camera_info_matches_cv2_fisheye_projection(clean):
    info = clean.camera_info()
    assert info['distortion_model'] == 'equidistant' and len(info['D']) == 4
    assert (info['width'], info['height']) == (640, 480)
    K = np.array(info['K']).reshape(3, 3)
    D = np.array(info['D']).reshape(4, 1)
    rng = np.random.default_rng(1)
    theta = rng.uniform(0, np.deg2rad(85), 200)
    phi = rng.uniform(0, 2 * np.pi, 200)
    d = rng.uniform(0.01, 0.2, 200)
    pts = np.stack([d * np.sin(theta) * np.cos(phi), d * np.sin(theta) * np.sin(phi),
                    d * np.cos(theta)], axis=1)
    ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    # pts are in the camera frame; project() takes inflasense_base points
    base = pts @ clean.mount_rotation
    assert np.abs(clean.project(base) - ref.reshape(-1, 2)).max() < 1e-6
    # and the rays the renderer casts for pixels project back onto those pixels
    uv = np.stack([rng.uniform(0, 639, 300), rng.uniform(0, 479, 300)], axis=1)
    rays = clean.pixel_rays(uv)
    keep = rays[:, 2] > np.cos(np.deg2rad(88))
    back, _ = cv2.fisheye.projectPoints(rays[keep].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                        K, D)
    assert np.abs(back.reshape(-1, 2) - uv[keep]).max() < 0.02


def test_pattern_visible_above_20mm_and_lighting_drastically_different_below(clean):
    yy, xx = np.mgrid[0:480, 0:640]
    inside = np.hypot(xx - 319.5, yy - 239.5) < 300

    def stats(e: float) -> tuple[float, float, float]:
        px = clean.render(state_for(e)).astype(np.float64)[inside]
        med = float(np.median(px))
        return med, float(np.percentile(px, 99)) - med, float((px >= 254).mean())

    high = [stats(e) for e in (0.030, 0.045, 0.060, 0.080)]
    low = [stats(e) for e in (0.011, 0.014)]
    for k, (_med, contrast, sat) in enumerate(high):
        assert contrast > 60, high          # white rings and dots stand out of black fabric
        # and nothing saturates but, at 30 mm, the dense lid's dots nearest the LEDs (a few
        # hundred pixels)
        assert sat == 0.0 if k else sat < 0.005, high
    med_high = max(h[0] for h in high[1:])     # the working range, 45 mm and up
    for med, _contrast, sat in low:
        assert med > 1.5 * med_high, (low, high)   # the fabric itself glows near the LEDs
        assert sat > 0.002, low                    # the nearest paint is over-exposed


def test_determinism_and_noise(noisy):
    st = state_for(0.045, (0.003, -0.002))
    a = noisy.render(st, np.random.default_rng([5, 1]))
    b = noisy.render(st, np.random.default_rng([5, 1]))
    c = noisy.render(st, np.random.default_rng([5, 2]))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    diff = np.abs(a.astype(int) - c.astype(int))
    assert 0.3 < diff.mean() < 8, diff.mean()      # noise, not another scene
    # a renderer's own frame sequence is the same for the same seed
    r1, r2 = FisheyeRenderer(seed=9), FisheyeRenderer(seed=9)
    assert all(np.array_equal(r1.render(st), r2.render(st)) for _ in range(2))


def test_shot_noise_grows_with_signal():
    r = FisheyeRenderer(seed=1, jpeg_quality=0)
    st = state_for(0.05)
    frames = np.stack([r.render(st).astype(np.float64) for _ in range(12)])
    mean, std = frames.mean(axis=0), frames.std(axis=0)
    dark = (mean > 20) & (mean < 40)
    bright = (mean > 120) & (mean < 200)
    assert dark.sum() > 1000 and bright.sum() > 200
    # in electrons shot noise grows as sqrt(signal); after gamma 1/2.2 the DN std of bright
    # paint is still larger than that of dark fabric... but less than proportionally
    assert std[bright].mean() > std[dark].mean()
    assert std[bright].mean() / std[dark].mean() < mean[bright].mean() / mean[dark].mean()


def test_encodings_and_sizes(noisy):
    st = state_for(0.04)
    m = noisy.render(st, encoding='mono8')
    b = noisy.render(st, encoding='bgr8')
    assert m.shape == (480, 640) and m.dtype == np.uint8
    assert b.shape == (480, 640, 3) and b.dtype == np.uint8
    assert abs(float(cv2.cvtColor(b, cv2.COLOR_BGR2GRAY).mean()) - float(m.mean())) < 3
    with pytest.raises(ValueError):
        noisy.render(st, encoding='rgb16')
    small = FisheyeRenderer(320, 240, noise=False)
    assert small.render(st).shape == (240, 320)
    assert small.camera_info()['K'][0] == pytest.approx(125.0)
    with pytest.raises(ValueError):
        FisheyeRenderer(321, 240)


def test_mjpeg_block_artefacts():
    st = state_for(0.05)
    raw = FisheyeRenderer(noise=False, jpeg_quality=0).render(st).astype(np.float64)
    jpg = FisheyeRenderer(noise=False, jpeg_quality=50).render(st).astype(np.float64)
    err = np.abs(jpg - raw)
    assert 0.2 < err.mean() < 5
    # the error jumps at 8x8 block borders: compare column differences across vs inside blocks
    dcol = np.abs(np.diff(jpg - raw, axis=1)).mean(axis=0)
    assert dcol[7::8].mean() > 1.1 * np.delete(dcol, np.s_[7::8]).mean()


def test_state_for_geometry():
    st = state_for(0.06, (0.01, -0.004), (0.02, 0.0))
    zs = [lay.z for lay in st.layers]
    assert np.all(np.diff(zs) > 0)
    assert st.elongation_m == pytest.approx(0.06, abs=2e-4)
    assert st.layers[-1].x == pytest.approx(0.01) and st.layers[0].x == pytest.approx(0.0025)
    assert st.layers[-1].tilt_x == pytest.approx(0.02)


def test_render_benchmark_reports_figures(capsys):
    res = cm.render_benchmark(n=3)
    assert set(res) == {'ms_mean', 'ms_p50', 'ms_p95', 'ms_min', 'fps', 'cpu_ms_mean',
                        'cpu_ms_p50'}
    assert res['ms_mean'] > 0 and res['fps'] > 0
    assert 'ms' in capsys.readouterr().out


def test_led_irradiance_falls_with_distance_and_rims_cast_shadows(clean):
    n = cm._LIGHTMAP_N
    c = (n - 1) / 2

    def lid_centre(e: float) -> float:
        lms = clean._light_maps(clean._layer_geoms(state_for(e)))
        i0, i1 = int(np.floor(c)), int(np.ceil(c))
        return float(lms[-1][i0:i1 + 1, i0:i1 + 1].mean())

    def ring_led(z: float) -> float:     # 8 LEDs on the ring, cos(theta) cos(incidence) / d^2
        d2 = z * z + cm.LED_RING_RADIUS_M ** 2
        return cm.N_LEDS * (z * z / d2) / d2

    z1, z2 = 0.040 - cm.POI_ABOVE_LID_M, 0.080 - cm.POI_ABOVE_LID_M
    ratio = lid_centre(0.040) / lid_centre(0.080)
    assert ratio == pytest.approx(ring_led(z1) / ring_led(z2), rel=0.15)
    assert ratio > 3.0                                        # ~1/d^2
    # sheet 1 far outside the cut-outs: every LED ray crosses ring 0's plane on the fabric
    lms = clean._light_maps(clean._layer_geoms(state_for(0.050)))
    g = np.linspace(-clean.outer_r, clean.outer_r, n)
    j_far = int(np.argmin(np.abs(g - 0.062)))
    j_near = int(np.argmin(np.abs(g - 0.034)))
    row = int(np.argmin(np.abs(g)))
    shadowed, lit = lms[1][row, j_far], lms[1][row, j_near]
    assert shadowed < 0.2 * lit, (shadowed, lit)   # only the inter-reflected light is left
    assert shadowed > 0.0
