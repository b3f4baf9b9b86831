"""Unseen conditions: each fault is off until its onset, deterministic, does what it says (an LED
dark, a smeared lens, a slipped camera, a push beyond the training range), and without a fault
the run is the healthy one value for value."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace

import cv2
import numpy as np
import pytest

from inflasense_common.errors import ConfigError
from inflasense_sim.camera_model import ELP_F_PX_640, N_LEDS, FisheyeRenderer, state_for
from inflasense_sim.faults import (
    FAULT_FIELDS,
    FAULT_ON,
    FAULTS,
    LED_DARK,
    LED_LOSS,
    SHIFT_DX,
    SHIFT_TILT_X,
    SHIFT_TILT_Y,
    SMEAR,
    FaultError,
    FaultParams,
    FaultProcess,
)
from inflasense_sim.nuisance import NuisanceParams
from inflasense_sim.plant import _fold_limits
from inflasense_sim.scenarios import LATERAL_MAX_M, Simulation
from inflasense_sim.state import FAULT_AT, NUISANCE_LEN, RIG_AT, STATE_LEN, SimState


def _states(fault: str = '', at_s: float = 0.0, seconds: float = 8.0, scenario: str = 'collect',
            seed: int = 5) -> list[SimState]:
    """States at 10 Hz of a run."""
    sim = Simulation(scenario, seed, fault=fault, fault_at_s=at_s)
    if scenario == 'control':
        sim.set_duty(0.25, 0.0)
    out = []
    for _ in range(int(round(seconds * 10))):
        sim.advance_to(sim.t_ns + 100_000_000)
        out.append(sim.state())
    return out


def _with_fault(st: SimState, **values: float) -> SimState:
    nu = list(st.nuisance)
    nu[FAULT_AT + FAULT_ON] = 1.0
    for name, v in values.items():
        nu[FAULT_AT + {'LED_DARK': LED_DARK, 'LED_LOSS': LED_LOSS, 'SMEAR': SMEAR,
                       'SHIFT_DX': SHIFT_DX, 'SHIFT_TILT_X': SHIFT_TILT_X,
                       'SHIFT_TILT_Y': SHIFT_TILT_Y}[name]] = v
    return replace(st, nuisance=tuple(nu))


@pytest.fixture(scope='module')
def clean() -> FisheyeRenderer:
    return FisheyeRenderer(noise=False, jpeg_quality=0, mount_yaw_rad=0.0)


@pytest.fixture(scope='module')
def camera() -> FisheyeRenderer:
    return FisheyeRenderer(seed=3)


def test_the_fault_block_sits_after_the_rig_in_the_state_vector():
    assert FAULT_AT == RIG_AT + 7 and NUISANCE_LEN == FAULT_AT + FAULT_FIELDS
    st = _with_fault(state_for(0.05), SMEAR=0.5)
    a = st.to_array()
    assert a.shape == (STATE_LEN,)
    back = SimState.from_array(a)
    assert back.nuisance == st.nuisance and back.nuisance[FAULT_AT + SMEAR] == 0.5


def test_without_a_fault_the_run_is_the_healthy_one_bit_for_bit(camera):
    """No fault, and a fault whose onset comes after the run, give the same states (the
    nuisances', the scenario's and the plant's random streams untouched) and the same images
    (sensor noise and JPEG included)."""
    healthy = _states('', 0.0, 6.0)
    ref = np.array([s.to_array() for s in healthy])
    assert not ref[:, 2 + 20 + 7 + FAULT_AT:].any()           # the fault block: zeros
    for fault in FAULTS:
        late = _states(fault, 600.0, 6.0)
        assert np.array_equal(np.array([s.to_array() for s in late]), ref), fault
        if fault in ('led_failure', 'smear'):
            for h, f in list(zip(healthy, late, strict=True))[::25]:
                assert np.array_equal(camera.render(h, np.random.default_rng([3, h.t_ns])),
                                      camera.render(f, np.random.default_rng([3, f.t_ns])))


@pytest.mark.parametrize('fault', ['led_failure', 'smear', 'mount_shift'])
def test_a_camera_fault_changes_the_image_only_after_its_onset(fault, camera):
    at = 2.0
    healthy, faulted = _states('', 0.0, 4.0), _states(fault, at, 4.0)
    for h, f in zip(healthy, faulted, strict=True):
        # the camera-side faults leave the plant and the nuisances as they were
        assert h.layers == f.layers and h.poi == f.poi
        assert h.nuisance[:FAULT_AT] == f.nuisance[:FAULT_AT]
        on = h.t_ns * 1e-9 >= at
        assert (f.nuisance[FAULT_AT + FAULT_ON] == 1.0) == on
    for i in (18, 35):          # 1.9 s: healthy; 3.6 s: on (the smear fully spread)
        h, f = healthy[i], faulted[i]
        a = camera.render(h, np.random.default_rng([3, h.t_ns]))
        b = camera.render(f, np.random.default_rng([3, f.t_ns]))
        if i == 18:
            assert np.array_equal(a, b)
        else:
            assert np.abs(a.astype(float) - b.astype(float)).mean() > 1.0


def test_faults_are_deterministic_for_the_seed_and_refuse_bad_names():
    assert FaultProcess(4, 'mount_shift', 1.0).drawn() == FaultProcess(4, 'mount_shift',
                                                                        1.0).drawn()
    leds = {FaultProcess(s, 'led_failure').drawn()['led_dark'] for s in range(40)}
    assert leds == set(range(N_LEDS))           # which LED fails: drawn from the seed
    assert FaultProcess(0, '').values(10.0) == (0.0,) * FAULT_FIELDS
    with pytest.raises(FaultError, match="unknown fault 'dust'"):
        Simulation('collect', 0, fault='dust')
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(FaultError, match='fault_at_s'):
            FaultProcess(0, 'smear', bad)


def _sector_drop(healthy: np.ndarray, faulted: np.ndarray, cx: float, cy: float
                 ) -> np.ndarray:
    """The relative brightness lost in each of N_LEDS sectors around the image centre (the
    sector of LED k centred on its direction: the image's u along base x, v along y)."""
    yy, xx = np.mgrid[0:healthy.shape[0], 0:healthy.shape[1]]
    ang = np.arctan2(yy - cy, xx - cx)
    inside = np.hypot(yy - cy, xx - cx) < 0.9 * min(cx, cy)
    sector = np.round(ang / (2 * math.pi / N_LEDS)).astype(int) % N_LEDS
    out = []
    for k in range(N_LEDS):
        m = inside & (sector == k)
        out.append(1.0 - faulted[m].mean() / healthy[m].mean())
    return np.array(out)


def test_a_failed_led_darkens_its_own_sector_most(clean):
    st = state_for(0.030, (0.002, 0.0))
    base = clean.render(st).astype(float)
    for k in (1, 6):
        dark = clean.render(_with_fault(st, LED_DARK=k, LED_LOSS=1.0)).astype(float)
        drop = _sector_drop(base, dark, clean.cx, clean.cy)
        assert int(np.argmax(drop)) == k, drop
        opposite = drop[(k + N_LEDS // 2) % N_LEDS]
        assert drop[k] > 0.06 and drop[k] > 2.0 * opposite, drop
        assert np.all(drop > -0.01)               # nothing gets brighter


def _sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(img.astype(np.float32), cv2.CV_32F).var())


def test_a_smeared_lens_hazes_and_blurs_far_beyond_noise_and_led_drift(camera):
    st = state_for(0.050, (0.004, -0.002))
    rng = [3, 7]
    base = camera.render(st, np.random.default_rng(rng)).astype(float)
    smeared = camera.render(_with_fault(st, SMEAR=0.75),
                            np.random.default_rng(rng)).astype(float)
    # the LED level's drift (several sigma of the session's) is what the model has seen
    nu = list(st.nuisance)
    nu[RIG_AT + 5] = -0.12
    drift = camera.render(replace(st, nuisance=tuple(nu)),
                          np.random.default_rng(rng)).astype(float)
    inside = base > 0
    contrast = [im[inside].std() / im[inside].mean() for im in (base, drift, smeared)]
    assert contrast[2] < 0.5 * contrast[0]
    assert abs(contrast[1] - contrast[0]) < 0.1 * contrast[0]
    assert smeared[inside].mean() > base[inside].mean() + 20.0       # the bright veil
    assert _sharpness(smeared) < 0.5 * _sharpness(base)
    # it spreads over a second
    proc = FaultProcess(2, 'smear', 5.0)
    full = proc.values(9.0)[SMEAR]
    assert FaultParams().smear_min <= full <= FaultParams().smear_max
    assert proc.values(4.99)[SMEAR] == 0.0
    assert proc.values(5.5)[SMEAR] == pytest.approx(0.5 * full)
    assert proc.values(6.0)[SMEAR] == pytest.approx(full)


def _shift_px(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    win = (slice(140, 340), slice(220, 420))      # the middle of the image: the lid
    (du, dv), _ = cv2.phaseCorrelate(a[win].astype(np.float32), b[win].astype(np.float32))
    return du, dv


def test_a_slipped_camera_moves_the_image_by_the_expected_pixels(clean):
    st = state_for(0.050)
    base = clean.render(st)
    lid_z = st.layers[-1].z
    f = ELP_F_PX_640
    # offset: the lid seen from 1.75 mm aside
    du, dv = _shift_px(base, clean.render(_with_fault(st, SHIFT_DX=0.00175)))
    expect = f * math.atan(0.00175 / lid_z)
    assert du == pytest.approx(-expect, rel=0.25) and abs(dv) < 1.0
    # tilt: 3 degrees about y swings the view by f x tilt near the axis
    du, dv = _shift_px(base, clean.render(_with_fault(st, SHIFT_TILT_Y=math.radians(3.0))))
    assert abs(du) == pytest.approx(f * math.radians(3.0), rel=0.25) and abs(dv) < 1.0
    # what the seed draws: far beyond the seat's play
    play = NuisanceParams()
    for seed in range(10):
        d = FaultProcess(seed, 'mount_shift').drawn()
        assert 0.0015 <= math.hypot(*d['shift_m']) <= 0.0020
        assert math.radians(2.5) <= math.hypot(*d['shift_tilt_rad']) <= math.radians(3.5)
        assert math.hypot(*d['shift_m']) > 5 * play.mount_play_m


@pytest.mark.parametrize('scenario', ['collect', 'control'])
def test_overpush_pushes_the_lid_beyond_the_training_range_within_the_fabric(scenario):
    at = 4.0
    sim = Simulation(scenario, 7, fault='overpush', fault_at_s=at)
    healthy = _states('', 0.0, 20.0, scenario, seed=7)
    if scenario == 'control':
        sim.set_duty(0.25, 0.0)
    lateral, reach = [], []
    p = sim.plant.p
    for h in healthy:
        sim.advance_to(h.t_ns)
        st = sim.state()
        if h.t_ns * 1e-9 < at:
            assert st == h                            # the healthy run up to the onset
            continue
        if h.t_ns * 1e-9 == at:
            continue                                  # the hand acts from the next step
        hand = sim.plant.hand
        assert hand.grip
        lateral.append(math.hypot(*st.poi[:2]))
        # the plant stays physical: each bellow within its fold limits and its fabric's reach
        hs = sim.plant.bellow_heights()
        lim = _fold_limits(p, hs)
        x0 = y0 = tx0 = ty0 = 0.0
        for lay, hb, b, lk in zip(st.layers, hs, p.bellows, lim, strict=True):
            assert math.hypot(lay.tilt_x - tx0, lay.tilt_y - ty0) <= lk + p.fold_tol_rad
            reach.append(math.hypot(hb, math.hypot(lay.x - x0, lay.y - y0)) / b.h_max_m)
            x0, y0, tx0, ty0 = lay.x, lay.y, lay.tilt_x, lay.tilt_y
    assert max(lateral) > LATERAL_MAX_M                # beyond every training push
    assert max(math.hypot(*h.poi[:2]) for h in healthy) < LATERAL_MAX_M
    assert max(reach) <= 1.0
    meta = sim.scenario.metadata()
    assert meta['fault'] == 'overpush' and meta['fault_at_s'] == at
    lo, hi = meta['overpush_reach_m']
    assert lo == pytest.approx(1.4 * LATERAL_MAX_M) and hi == pytest.approx(1.8 * LATERAL_MAX_M)


def test_sim_node_refuses_a_bad_fault_in_one_line():
    from inflasense_sim.node import SimConfig
    SimConfig(fault='smear', fault_at_s=3.0).validate()
    with pytest.raises(ConfigError, match="parameter 'fault' must be '' or one of led_failure"):
        SimConfig(fault='dust').validate()
    with pytest.raises(ConfigError, match="parameter 'fault_at_s' must be a finite number"):
        SimConfig(fault='smear', fault_at_s=-1.0).validate()
    # a domain of its own and localhost discovery: the node is up for a moment before it stops
    env = {**os.environ, 'PYTHONUNBUFFERED': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))}
    r = subprocess.run([sys.executable, '-m', 'inflasense_sim.node', '--ros-args', '-p',
                        'fault:=dust'], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode != 0
    errors = [ln for ln in (r.stdout + r.stderr).splitlines() if 'error' in ln.lower()]
    assert len(errors) == 1 and "parameter 'fault'" in errors[0], r.stderr
    assert 'Traceback' not in r.stderr


@pytest.mark.parametrize('fault', ['led_failure', 'smear', 'mount_shift'])
def test_camera_node_draws_the_fault_from_sim_state_as_generate_does(fault, tmp_path):
    """The camera's sim backend, fed the /sim/state of a generated data set, renders the frames
    of that data set: the fault travels in the state."""
    import dataclasses
    import time

    from inflasense_bag.bagio import BagReader, deserialize
    from inflasense_camera.config import CameraConfig
    from inflasense_common.images import image_to_array
    from inflasense_sim.backends.camera import SimCamera
    from inflasense_sim.dataset import GenerateSpec, generate
    from inflasense_sim.feed import StateFeed
    spec = GenerateSpec('collect', 2, seed=6, rate_hz=2.0, fault=fault, fault_at_s=0.4)
    generate(tmp_path / 'bag', spec, workers=0, progress=False)
    states, frames = {}, []
    with BagReader(tmp_path / 'bag') as bag:
        for m in bag.messages(['/sim/state', '/camera/image_raw']):
            msg = deserialize(m.data, m.msgtype)
            if m.topic == '/sim/state':
                states.update((st.t_ns, st) for st in SimState.batch_from_array(msg.data))
            else:
                frames.append((m.t_ns, image_to_array(msg)))
    t_ns, img = frames[-1]                   # 0.5 s: the fault is on
    assert states[t_ns].nuisance[FAULT_AT + FAULT_ON] == 1.0
    cfg = dataclasses.replace(CameraConfig(), seed=spec.seed, framerate=50.0)
    feed = StateFeed()
    with SimCamera(cfg, feed=feed) as cam:
        feed.put(states[t_ns])
        deadline = time.monotonic() + 10.0
        frame = None
        while frame is None and time.monotonic() < deadline:
            frame = cam.read(0.1)
    assert frame is not None and frame.stamp_ns == t_ns
    assert np.array_equal(frame.image, img)
    healthy = states[t_ns]
    healthy = replace(healthy, nuisance=healthy.nuisance[:FAULT_AT] + (0.0,) * FAULT_FIELDS)
    assert not np.array_equal(FisheyeRenderer(seed=spec.seed).render(
        healthy, np.random.default_rng([spec.seed, t_ns])), img)
