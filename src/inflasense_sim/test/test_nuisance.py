"""The rig's nuisances: switchable by name, deterministic, path-dependent folds, and what the
renderer does with each (slip, wrinkle depth, camera seat, twist, LED level)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from inflasense_sim.camera_model import FisheyeRenderer, state_for
from inflasense_sim.nuisance import (
    LED_GAIN,
    LID_PRESS,
    LID_TWIST,
    NUISANCES,
    SHEET_FIELDS,
    NuisanceError,
    NuisanceParams,
    NuisanceProcess,
    parse_nuisances,
)
from inflasense_sim.scenarios import Simulation
from inflasense_sim.state import N_BELLOWS, NUISANCE_LEN, RIG_AT, SimState

K = RIG_AT                             # index of the camera seat in the nuisance vector


def test_names_parse_and_unknown_ones_are_refused():
    assert parse_nuisances('all') == frozenset(NUISANCES)
    assert parse_nuisances('none') == frozenset()
    assert parse_nuisances('folds, led') == {'folds', 'led'}
    assert parse_nuisances('all,-mount') == set(NUISANCES) - {'mount'}
    assert parse_nuisances('-mount,-led') == set(NUISANCES) - {'mount', 'led'}
    with pytest.raises(NuisanceError, match="unknown nuisance 'dust'"):
        parse_nuisances('folds,dust')


def _run(seed: int, enabled: str, seconds: float = 30.0, scenario: str = 'collect'):
    sim = Simulation(scenario, seed, nuisances=NuisanceParams(enabled=parse_nuisances(enabled)))
    out = []
    for _ in range(int(seconds * 10)):
        sim.advance_to(sim.t_ns + 100_000_000)
        out.append(sim.state())
    return out


def test_same_seed_same_nuisances_and_removing_one_leaves_the_others():
    a = np.array([s.nuisance for s in _run(5, 'all')])
    b = np.array([s.nuisance for s in _run(5, 'all')])
    assert np.array_equal(a, b)
    c = np.array([s.nuisance for s in _run(6, 'all')])
    assert not np.allclose(a, c)
    without = np.array([s.nuisance for s in _run(5, 'all,-mount')])
    assert np.all(without[:, K:K + 4] == 0.0)                     # the seat: gone
    keep = np.r_[0:K, K + 4:NUISANCE_LEN]
    assert np.array_equal(without[:, keep], a[:, keep])           # the rest: untouched
    none = np.array([s.nuisance for s in _run(5, 'none')])
    assert np.all(none == 0.0)
    # the plant is the same whatever the nuisances: only the camera's view differs, and the
    # grip's push moves the lid's centre (and the point of interest) off the plant's
    assert [s.poi for s in _run(5, 'none')] == [s.poi for s in _run(5, 'all,-press')]


def test_folds_hold_still_and_differ_after_another_path():
    slant = [0.04] * (N_BELLOWS - 1) + [0.07]
    proc = NuisanceProcess(1, N_BELLOWS, slant, NuisanceParams(enabled=frozenset({'folds'})))
    h0 = [0.010] * N_BELLOWS
    xy = [(0.0, 0.0)] * N_BELLOWS
    proc.step(0.0, h0, xy, False, (0.0, 0.0))
    v0 = proc.values(h0)
    for k in range(1, 100):                       # one second holding still
        proc.step(0.01 * k, h0, xy, False, (0.0, 0.0))
    assert proc.values(h0) == v0
    for k in range(100, 200):                     # up 20 mm and back down, same heights
        h = [0.010 + 0.02 * math.sin(math.pi * (k - 100) / 100)] * N_BELLOWS
        proc.step(0.01 * k, h, xy, False, (0.0, 0.0))
    proc.step(2.0, h0, xy, False, (0.0, 0.0))
    v1 = proc.values(h0)
    assert v1 != v0                               # the same pose, other folds
    # a taut sheet pins its paint: the same fold state shows less slip at full height
    sl, taut = np.abs(np.array(v1[:K])), np.abs(np.array(proc.values([0.07] * N_BELLOWS)[:K]))
    assert taut.sum() < 0.6 * sl.sum()


def test_the_grip_twists_the_lid_but_not_the_point_of_interest():
    states = _run(3, 'twist', 60.0)
    tw = np.array([s.nuisance[K + LID_TWIST] for s in states])
    assert np.abs(tw).max() > math.radians(0.5)
    i = int(np.argmax(np.abs(tw)))
    plain = _run(3, 'none', 60.0)[i]
    assert states[i].poi == plain.poi
    # the lid's yaw (about its own axis) is the twist
    x, y, z, w = states[i].quat
    qx, qy, qz, qw = plain.quat
    rel_z = qw * z - qx * y + qy * x - qz * w       # z part of conj(plain) * twisted
    assert math.isclose(2 * math.asin(rel_z), tw[i], rel_tol=1e-6, abs_tol=1e-9)


def test_the_grip_pushes_the_lid_centre_and_the_point_of_interest_along_the_axis():
    states = _run(3, 'press', 60.0)
    plain = _run(3, 'none', 60.0)
    pr = np.array([s.nuisance[K + LID_PRESS] for s in states])
    assert 0.0005 < np.abs(pr).max() < 0.01
    for s, p, d in zip(states, plain, pr, strict=True):
        assert math.isclose(s.poi[2], p.poi[2] + d, abs_tol=1e-12)
        assert math.isclose(s.layers[-1].z, p.layers[-1].z + d, abs_tol=1e-12)
        assert s.poi[:2] == p.poi[:2] and s.layers[:-1] == p.layers[:-1]
    # only while the hand holds the grip: the undisturbed start of a lateral run has none
    lat = _run(4, 'press', 25.0, scenario='lateral')
    assert all(s.nuisance[K + LID_PRESS] == 0.0 for s in lat[:150])
    assert any(s.nuisance[K + LID_PRESS] != 0.0 for s in lat[200:])


@pytest.fixture(scope='module')
def clean() -> FisheyeRenderer:
    return FisheyeRenderer(noise=False, jpeg_quality=0, mount_yaw_rad=0.0)


def _nu(**kw: float) -> tuple[float, ...]:
    v = np.zeros(NUISANCE_LEN)
    names = {'dx': K, 'dy': K + 1, 'tilt_x': K + 2, 'tilt_y': K + 3, 'twist': K + LID_TWIST,
             'gain': K + LED_GAIN, 'press': K + LID_PRESS}
    for name, val in kw.items():
        if name.startswith('slip'):              # slip<i>x / slip<i>y / depth<i>
            i = int(name[4])
            v[i * SHEET_FIELDS + (0 if name[5] == 'x' else 1)] = val
        elif name.startswith('depth'):
            v[int(name[5]) * SHEET_FIELDS + 3] = val
        else:
            v[names[name]] = val
    return tuple(v)


def test_the_camera_seat_is_the_scene_shifted_the_other_way(clean):
    st = state_for(0.050, (0.004, -0.002))
    seated = clean.render(replace(st, nuisance=_nu(dx=0.0004, dy=-0.0003)))
    moved = SimState(st.t_ns, st.p_gauge_pa, tuple(
        replace(lay, x=lay.x - 0.0004, y=lay.y + 0.0003) for lay in st.layers), st.poi, st.quat)
    assert np.array_equal(seated, clean.render(moved))
    assert not np.array_equal(seated, clean.render(st))


def test_slip_wrinkles_and_led_level_change_the_image_as_they_should(clean):
    st = state_for(0.040)
    base = clean.render(st).astype(float)
    slip = clean.render(replace(st, nuisance=_nu(slip0x=0.002))).astype(float)
    assert np.abs(slip - base).mean() > 0.3
    deep = clean.render(replace(st, nuisance=_nu(depth0=0.3))).astype(float)
    assert np.abs(deep - base).mean() > 0.3
    e0 = clean.expected_electrons(st)
    e1 = clean.expected_electrons(replace(st, nuisance=_nu(gain=-0.05)))
    assert np.allclose(e1, 0.95 * e0, rtol=1e-4, atol=1e-3)
    # the twist turns the paint about the axis: a symmetric ring moves little, the dots do
    tw = clean.render(replace(st, nuisance=_nu(twist=math.radians(3)))).astype(float)
    assert np.abs(tw - base).mean() > 0.3
    # the grip's push lifts the lid's centre and keeps its rim: the same image as the lid
    # raised with its cone deepened by as much, not as the whole lid raised
    up = replace(st, layers=(*st.layers[:-1], replace(st.layers[-1], z=st.layers[-1].z + 0.002)))
    pressed = clean.render(replace(up, nuisance=_nu(press=0.002))).astype(float)
    assert np.abs(pressed - base).mean() > 0.1
    assert np.abs(pressed - base).mean() < np.abs(clean.render(up).astype(float) - base).mean()


def test_turning_the_camera_in_its_seat_turns_the_image(clean):
    st = state_for(0.060, (0.008, 0.0))
    turned = FisheyeRenderer(noise=False, jpeg_quality=0, mount_yaw_rad=math.pi / 2)
    lid = st.layers[-1]
    # a lateral x shows up along the image's columns, or along its rows once turned
    u, v = clean.project(np.array([[lid.x, lid.y, lid.z]]))[0] - [319.5, 239.5]
    tu, tv = turned.project(np.array([[lid.x, lid.y, lid.z]]))[0] - [319.5, 239.5]
    assert u > 25 and abs(v) < 1e-6
    assert abs(tu) < 1e-6 and abs(tv) > 25
    # the renderer agrees: the central window (the lid alone) moves as projected
    import cv2
    win = (slice(140, 340), slice(220, 420))
    han = cv2.createHanningWindow((200, 200), cv2.CV_64F)
    a = turned.render(state_for(0.060))[win].astype(np.float64)
    b = turned.render(st)[win].astype(np.float64)
    (du, dv), _ = cv2.phaseCorrelate(a, b, han)
    assert abs(du) < 6 and abs(dv - tv) < 6, (du, dv, tv)


def test_sim_node_refuses_an_unknown_nuisance_in_one_line():
    from inflasense_common.errors import ConfigError
    from inflasense_sim.node import SimConfig
    SimConfig(nuisances='all,-twist').validate()
    with pytest.raises(ConfigError, match="parameter 'nuisances' must be all, none or a list"):
        SimConfig(nuisances='folds,dust').validate()


def test_the_fabric_slips_along_the_base_axes_however_the_camera_is_turned():
    """A slip of the lid's paint along base x looks like the lid moved the other way along x,
    with the camera turned in its seat or not (the fabric's weft is the base's x)."""
    import cv2
    win = (slice(140, 340), slice(220, 420))
    han = cv2.createHanningWindow((200, 200), cv2.CV_64F)

    def shift(r: FisheyeRenderer, a: SimState, b: SimState) -> np.ndarray:
        (du, dv), _ = cv2.phaseCorrelate(r.render(a)[win].astype(np.float64),
                                         r.render(b)[win].astype(np.float64), han)
        return np.array([du, dv])
    st = state_for(0.060)
    moved = state_for(0.060, (-0.003, 0.0))
    slipped = replace(st, nuisance=_nu(slip3x=0.003))
    for yaw in (0.0, math.pi / 2):
        r = FisheyeRenderer(noise=False, jpeg_quality=0, mount_yaw_rad=yaw)
        by_move, by_slip = shift(r, st, moved), shift(r, st, slipped)
        assert np.linalg.norm(by_move) > 8, (yaw, by_move)
        assert np.linalg.norm(by_slip - by_move) < 3, (yaw, by_move, by_slip)
