"""generate: a small bag with every topic at its rate, deterministic content, bad input."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import run_cli

from inflasense_bag.bagio import BagReader, deserialize
from inflasense_common.images import image_to_array
from inflasense_common.stamps import to_ns
from inflasense_sim.dataset import EPOCH_NS, META_FILE, GenerateError, GenerateSpec, generate
from inflasense_sim.state import SimState


class StandIn:
    """A trivial renderer: a disc whose radius follows the lid height (interface only)."""

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def camera_info(self) -> dict:
        return {'width': 64, 'height': 48, 'distortion_model': 'equidistant',
                'D': [0.0] * 4, 'K': [25.0, 0, 31.5, 0, 25.0, 23.5, 0, 0, 1],
                'P': [25.0, 0, 31.5, 0, 0, 25.0, 23.5, 0, 0, 0, 1, 0]}

    def render(self, state, rng, encoding='mono8'):
        yy, xx = np.mgrid[0:48, 0:64]
        r = 400.0 * state.layers[-1].z
        img = ((np.hypot(xx - 31.5, yy - 23.5) < r) * 200).astype(np.uint8)
        img += rng.integers(0, 10, img.shape, dtype=np.uint8)
        return img if encoding == 'mono8' else np.dstack([img] * 3)


def _read(path):
    with BagReader(path) as bag:
        return [(m.topic, m.t_ns, deserialize(m.data, m.msgtype)) for m in bag.messages()]


@pytest.mark.parametrize('workers', [0, 2])
def test_small_bag_has_every_topic_at_its_rate(tmp_path, workers):
    spec = GenerateSpec('lateral', frames=20, seed=3)
    res = generate(tmp_path / 'bag', spec, renderer_factory=StandIn, workers=workers,
                   progress=False)
    msgs = _read(tmp_path / 'bag')
    by = {}
    for topic, t, m in msgs:
        by.setdefault(topic, []).append((t, m))
    span_s = (spec.frames - 1) / spec.rate_hz            # first frame at 0, last at 1.9 s
    assert len(by['/camera/image_raw']) == len(by['/camera/camera_info']) == 20
    for topic in ('/sim/pose', '/sim/pressure', '/mocap/pose'):
        assert len(by[topic]) == round(span_s * 200) + 1, topic
    # /sim/state as sim_node sends it: the 200 Hz states two a message, every one of them once
    states = [st for _, m in by['/sim/state'] for st in SimState.batch_from_array(m.data)]
    assert [st.t_ns for st in states] == [t for t, _ in by['/sim/pose']]
    assert max(len(m.layout.dim) for _, m in by['/sim/state']) == 2
    assert len(by['/sim/state']) <= len(states) // 2 + spec.frames
    assert all(t == SimState.batch_from_array(m.data)[-1].t_ns for t, m in by['/sim/state'])
    # ToF: 50 Hz, all valid in this range (REP 117 values would be +-inf otherwise)
    assert len(by['/tof/range']) == round(span_s * 50) + 1
    assert res['counts']['/tof/range'] == len(by['/tof/range'])
    # log time order, stamps = capture times = log times, on the fixed epoch
    ts = [t for _, t, _ in msgs]
    assert ts == sorted(ts) and ts[0] == EPOCH_NS
    for topic, t, m in msgs:
        if hasattr(m, 'header'):
            assert to_ns(m.header.stamp) == t, topic
    img = by['/camera/image_raw'][5][1]
    assert (img.encoding, img.header.frame_id, img.width) == ('mono8', 'inflasense_camera', 64)
    info = by['/camera/camera_info'][5][1]
    assert info.distortion_model == 'equidistant' and info.header.stamp == img.header.stamp
    rng = by['/tof/range'][0][1]
    assert rng.radiation_type == 1 and rng.header.frame_id == 'inflasense_tof'
    assert 0.0 < rng.range < 0.2
    # mocap is the sim's truth with sub-mm error
    sim = {t: m.pose.position for t, m in by['/sim/pose']}
    err = [abs(m.pose.position.z - sim[t].z) for t, m in by['/mocap/pose']]
    assert max(err) < 1e-3
    assert all(m.header.frame_id == 'inflasense_base' for _, m in by['/mocap/pose'])
    meta = json.loads((tmp_path / 'bag' / META_FILE).read_text())
    assert meta['scenario'] == 'lateral' and meta['undisturbed_until_ns'] == EPOCH_NS + 19 * 10**9


def test_same_arguments_same_content_whatever_the_workers(tmp_path):
    spec = GenerateSpec('collect', frames=8, seed=5, storage='sqlite3')
    generate(tmp_path / 'a', spec, renderer_factory=StandIn, workers=0, progress=False)
    generate(tmp_path / 'b', spec, renderer_factory=StandIn, workers=2, progress=False)
    other = GenerateSpec('collect', frames=8, seed=6)
    generate(tmp_path / 'c', other, renderer_factory=StandIn, workers=0, progress=False)
    a, b, c = (_read(tmp_path / n) for n in 'abc')

    def content(msgs):   # CDR padding bytes are not deterministic: compare the fields
        out = []
        for topic, t, m in msgs:
            if topic == '/camera/image_raw':
                out.append((topic, t, image_to_array(m).tobytes()))
            else:
                out.append((topic, t, str(m)))
        return out
    assert content(a) == content(b)
    assert content(a) != content(c)


def test_nuisances_switch_and_are_recorded(tmp_path):
    from inflasense_sim.dataset import made_by_this_simulator
    from inflasense_sim.nuisance import LED_GAIN
    from inflasense_sim.state import N_BELLOWS, SimState
    gen = {}
    for name in ('all', 'none', 'all,-led'):
        out = tmp_path / name.replace(',', '_')
        generate(out, GenerateSpec('collect', 6, seed=4, nuisances=name),
                 renderer_factory=StandIn, workers=0, progress=False)
        meta = json.loads((out / META_FILE).read_text())
        with BagReader(out) as bag:
            gen[name] = [st.nuisance for m in bag.messages(['/sim/state'])
                         for st in SimState.batch_from_array(
                             deserialize(m.data, m.msgtype).data)]
        assert meta['nuisances'] == {'all': 'all', 'none': 'none',
                                     'all,-led': 'folds,twist,mount,press'}[name]
        assert not made_by_this_simulator(out)      # a stand-in camera: not the simulator's
    assert all(not any(v) for v in gen['none'])
    k = N_BELLOWS * 4
    led = k + LED_GAIN
    assert all(v[led] != 0.0 for v in gen['all'])                   # the LED level
    assert all(v[led] == 0.0 for v in gen['all,-led'])
    assert [v[:k] for v in gen['all,-led']] == [v[:k] for v in gen['all']]   # same folds
    real = tmp_path / 'real'
    generate(real, GenerateSpec('collect', 2, seed=4), workers=0, progress=False)
    assert made_by_this_simulator(real)
    meta_file = real / META_FILE
    meta = json.loads(meta_file.read_text())
    meta['nuisance_strengths']['fold_shift_m'] *= 2
    meta_file.write_text(json.dumps(meta))
    assert not made_by_this_simulator(real)                        # other strengths: stale


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(GenerateError, match='unknown scenario'):
        generate(tmp_path / 'x', GenerateSpec('wobble', 5), renderer_factory=StandIn)
    with pytest.raises(GenerateError, match='positive'):
        generate(tmp_path / 'x', GenerateSpec('collect', 0), renderer_factory=StandIn)
    (tmp_path / 'exists').mkdir()
    with pytest.raises(GenerateError, match='exists'):
        generate(tmp_path / 'exists', GenerateSpec('collect', 5), renderer_factory=StandIn)
    assert not (tmp_path / 'x').exists()


def test_cli_writes_a_bag_with_the_real_renderer_and_refuses_bad_input(tmp_path):
    out = tmp_path / 'gen'
    r = run_cli('generate', '-o', str(out), '--scenario', 'collect', '--frames', '20',
                '--seed', '2', '--rate', '20', '--no-progress', timeout=240)
    assert r.returncode == 0, r.stderr
    assert '20 frames' in r.stdout
    with BagReader(out) as bag:
        topics = bag.topics
    assert topics['/camera/image_raw'] == ('sensor_msgs/msg/Image', 20)
    assert topics['/mocap/pose'][1] == round(19 / 20 * 200) + 1
    with BagReader(out) as bag:
        img = next(m for m in bag.messages(['/camera/image_raw']))
    arr = image_to_array(deserialize(img.data, img.msgtype))
    assert arr.shape == (480, 640) and arr.std() > 5.0
    assert 'nuisances all' in r.stdout
    for args, text in ((['--scenario', 'wobble', '--frames', '5'], 'unknown scenario'),
                       (['--scenario', 'collect', '--frames', '5', '--nuisances', 'dust'],
                        "unknown nuisance 'dust'"),
                       (['--scenario', 'collect', '--frames', '0'], 'positive'),
                       (['--scenario', 'collect', '--frames', '-3'], 'positive'),
                       (['--scenario', 'collect', '--frames', '5'], 'exists')):
        r = run_cli('generate', '-o', str(out), *args, '--no-progress', timeout=120)
        assert r.returncode != 0
        assert text in r.stderr
        assert 'Traceback' not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_generate_benchmark(tmp_path, capsys):
    """frames/s of generate with the real renderer (prints; not a timed assertion)."""
    spec = GenerateSpec('collect', frames=60, seed=1)
    res = generate(tmp_path / 'bench', spec, workers=None, progress=False)
    with capsys.disabled():
        print(f"\ngenerate: {spec.frames} frames in {res['seconds']:.2f} s = "
              f"{res['frames_per_s']:.0f} frames/s with {res['workers']} workers")
    assert math.isfinite(res['frames_per_s'])


def test_cli_preview_writes_the_renderer_pictures(tmp_path):
    r = run_cli('generate', '-o', str(tmp_path / 'g'), '--scenario', 'lateral', '--frames', '2',
                '--preview', str(tmp_path / 'prev'), '--workers', '0', '--no-progress',
                timeout=240)
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / 'prev').glob('*.png'))
    assert len(pngs) >= 10 and all(p.stat().st_size > 1000 for p in pngs)
    assert 'preview:' in r.stdout


def test_a_generate_worker_does_not_import_scipy():
    """Each pool worker pays its imports: the sim's identity base transform needs no scipy
    (importing scipy.spatial took ~0.35 s of a ~1 s worker start)."""
    import subprocess
    import sys
    code = ('import sys\n'
            'from inflasense_sim.dataset import GenerateSpec, _init_worker, default_renderer\n'
            '_init_worker(default_renderer, GenerateSpec(scenario="lateral", frames=2, seed=1))\n'
            'print(sorted(m for m in sys.modules if m.split(".")[0] == "scipy"))\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == '[]'
    # a configured base pose still gets its transform (scipy imported then, where it is used)
    from inflasense_mocap_bridge.backends import MocapSample
    from inflasense_mocap_bridge.node import MocapConfig, base_transform
    tf = base_transform(MocapConfig(base_origin_m=[0.0, 0.0, 0.1]))
    out = tf(MocapSample((0.0, 0.0, 0.15), (0.0, 0.0, 0.0, 1.0), 0, False, 0))
    assert out.position[2] == pytest.approx(0.05)


def test_mocap_shape_one_per_mocap_pose_matching_the_sim_state(tmp_path):
    from inflasense_sim.mocap_model import true_shape
    spec = GenerateSpec('lateral', frames=12, seed=2)
    res = generate(tmp_path / 'bag', spec, renderer_factory=StandIn, workers=0, progress=False)
    msgs = _read(tmp_path / 'bag')
    poses = [(t, m) for topic, t, m in msgs if topic == '/mocap/pose']
    shapes = [(t, m) for topic, t, m in msgs if topic == '/mocap/shape']
    assert len(shapes) == len(poses) == res['counts']['/mocap/shape'] > 100
    # beside its pose: the same stamps and header, log time = stamp
    assert [t for t, _ in shapes] == [t for t, _ in poses]
    for (t, s), (_, p) in zip(shapes, poses, strict=True):
        assert s.header == p.header and to_ns(s.header.stamp) == t
    states = {st.t_ns: st for topic, _, m in msgs if topic == '/sim/state'
              for st in SimState.batch_from_array(m.data)}
    assert all(t in states for t, _ in shapes)
    err_m, err_rad = [], []
    for t, s in shapes:
        assert len(s.poses) == 4
        for pose, (tp, tq) in zip(s.poses, true_shape(states[t]), strict=True):
            p, q = pose.position, pose.orientation
            err_m.append(np.subtract((p.x, p.y, p.z), tp))
            d = abs(float(np.dot((q.x, q.y, q.z, q.w), tq)))
            err_rad.append(2.0 * math.acos(min(1.0, d)))
    err_m = np.array(err_m)
    assert np.abs(err_m).max() < 0.8e-3                     # Vicon: static bias + jitter, sub-mm
    assert 0.02e-3 < np.abs(err_m).mean() < 0.4e-3          # but measured, not the truth itself
    assert max(err_rad) < 0.003
    # base up, the lid last and highest
    assert all(s.poses[0].position.z < s.poses[-1].position.z for _, s in shapes)


def test_a_data_set_without_mocap_shape_is_stale(tmp_path):
    import shutil

    from inflasense_bag.bagio import BagWriter
    from inflasense_sim.dataset import made_by_this_simulator
    real = tmp_path / 'real'
    generate(real, GenerateSpec('collect', 2, seed=4), workers=0, progress=False)
    assert made_by_this_simulator(real)
    # the same data set as an older generate wrote it: every topic but /mocap/shape
    old = tmp_path / 'old'
    with BagReader(real) as bag, BagWriter(old) as out:
        for topic, (typ, _) in bag.topics.items():
            if topic != '/mocap/shape':
                out.add_topic(topic, typ)
        for m in bag.messages():
            if m.topic != '/mocap/shape':
                out.write(m.topic, m.t_ns, m.data)
    shutil.copy(real / META_FILE, old / META_FILE)
    assert not made_by_this_simulator(old)
    assert made_by_this_simulator(real)


def _fields(msgs):
    """Comparable content (CDR padding bytes are not deterministic): images as bytes, the rest
    as their fields."""
    return [(topic, t, image_to_array(m).tobytes() if topic == '/camera/image_raw' else str(m))
            for topic, t, m in msgs]


def test_a_fault_after_the_run_leaves_the_data_set_as_without_one(tmp_path):
    """With the real camera: no fault, and a fault whose onset is after the last frame, give
    the same messages (images included)."""
    spec = GenerateSpec('collect', frames=4, seed=8, rate_hz=2.0)
    generate(tmp_path / 'none', spec, workers=0, progress=False)
    base = _fields(_read(tmp_path / 'none'))
    for fault in ('led_failure', 'smear', 'mount_shift', 'overpush'):
        late = replace(spec, fault=fault, fault_at_s=spec.duration_s + 1.0)
        generate(tmp_path / fault, late, workers=0, progress=False)
        assert _fields(_read(tmp_path / fault)) == base, fault
        meta = json.loads((tmp_path / fault / META_FILE).read_text())
        assert meta['fault'] == fault and meta['fault_at_s'] == spec.duration_s + 1.0
        assert meta['fault_at_ns'] == EPOCH_NS + int(round((spec.duration_s + 1.0) * 1e9))
    meta = json.loads((tmp_path / 'none' / META_FILE).read_text())
    assert meta['fault'] == '' and 'fault_at_ns' not in meta


def test_a_fault_changes_the_frames_from_its_onset_on(tmp_path):
    spec = GenerateSpec('collect', frames=6, seed=8, rate_hz=2.0)
    generate(tmp_path / 'none', spec, workers=0, progress=False)
    smear = replace(spec, fault='smear', fault_at_s=1.0)
    generate(tmp_path / 'smear', smear, workers=0, progress=False)

    def frames(path):
        return [(t, image_to_array(m)) for topic, t, m in _read(path)
                if topic == '/camera/image_raw']
    for (t, a), (_, b) in zip(frames(tmp_path / 'none'), frames(tmp_path / 'smear'),
                              strict=True):
        if t - EPOCH_NS < 1.0e9:
            assert np.array_equal(a, b)
        elif t - EPOCH_NS >= 2.0e9:          # spread: hazed and flat
            assert b.mean() > a.mean() + 15.0 and b.std() < 0.8 * a.std()
    meta = json.loads((tmp_path / 'smear' / META_FILE).read_text())
    assert meta['fault'] == 'smear' and 0.75 <= meta['smear'] <= 1.0


def test_a_bad_fault_is_refused_in_one_line(tmp_path):
    for spec, text in ((GenerateSpec('collect', 5, fault='dust'), "unknown fault 'dust'"),
                       (GenerateSpec('collect', 5, fault='smear', fault_at_s=-2.0),
                        'fault_at_s must be')):
        with pytest.raises(GenerateError, match=text):
            generate(tmp_path / 'x', spec, renderer_factory=StandIn)
    assert not (tmp_path / 'x').exists()
    r = run_cli('generate', '-o', str(tmp_path / 'y'), '--scenario', 'collect', '--frames',
                '5', '--fault', 'dust', '--no-progress', timeout=120)
    assert r.returncode != 0 and "unknown fault 'dust'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and 'Traceback' not in r.stderr
    assert not (tmp_path / 'y').exists()


def test_the_dense_lid_is_the_default_and_the_papers_is_recorded_apart(tmp_path):
    from inflasense_common.images import image_to_array
    from inflasense_estimator.lidfit import LidPattern
    from inflasense_sim.dataset import LID_PATTERN_FILE, made_by_this_simulator
    from inflasense_sim.pattern import lid_pattern

    def first_image(out):
        with BagReader(out) as bag:
            m = next(bag.messages(['/camera/image_raw']))
        return image_to_array(deserialize(m.data, m.msgtype)).astype(int)
    paper, dense = tmp_path / 'paper', tmp_path / 'dense'
    generate(paper, GenerateSpec('collect', 2, seed=4, lid_layout='paper'), workers=0,
             progress=False)
    generate(dense, GenerateSpec('collect', 2, seed=4), workers=0, progress=False)
    assert json.loads((dense / META_FILE).read_text())['lid_layout'] == 'dense'
    assert json.loads((paper / META_FILE).read_text())['lid_layout'] == 'paper'
    assert (np.abs(first_image(dense) - first_image(paper)) > 20).sum() > 100
    assert made_by_this_simulator(dense) and not made_by_this_simulator(paper)
    assert made_by_this_simulator(paper, lid_layout='paper')
    # beside each bag, the lid's stencil as the renderer painted it
    for out, layout in ((paper, 'paper'), (dense, 'dense')):
        got = LidPattern.load(out / LID_PATTERN_FILE)
        assert np.abs(got.dots_xy_m - lid_pattern(layout).dots_xy_m).max() < 1e-8
    with pytest.raises(GenerateError, match='lid layout'):
        GenerateSpec('collect', 2, lid_layout='sparse').validate()
    with pytest.raises(GenerateError, match='simulated camera'):
        generate(tmp_path / 'x', GenerateSpec('collect', 2, lid_layout='paper'),
                 renderer_factory=StandIn, workers=0, progress=False)
    r = run_cli('generate', '-o', str(tmp_path / 'y'), '--scenario', 'collect', '--frames', '2',
                '--lid-layout', 'sparse', timeout=60)
    assert r.returncode == 2 and 'invalid choice' in r.stderr
