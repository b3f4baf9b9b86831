"""The ``vicon`` mocap backend: worker process, clients, units, occlusion, latency, faults."""
from __future__ import annotations

import math
import time
from types import SimpleNamespace

import pytest
from fakes.fake_vicon import RING_SUBJECTS, ring_bodies, worker_env, write_scenario

from inflasense_common.errors import ConfigError
from inflasense_mocap_bridge.backends.vicon import ViconMocap

BODY_MM = [120.0, -40.0, 310.0, 0.0, 0.0, 0.38268343, 0.92387953]   # 45 deg about z


def first(backend, pred=lambda s: True, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = backend.read(0.1)
        if s is not None and pred(s):
            return s
    pytest.fail(f'no matching sample in {timeout} s; status {backend.status()}')


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / 'vicon.json'
    write_scenario(path, up=True, rate_hz=200, bodies={'inflasense': BODY_MM}, latency_s=0.0072)
    return path


def make(scenario, **cfg):
    b = ViconMocap(SimpleNamespace(**cfg), env=worker_env(scenario))
    b.open()
    return b


def test_stamp_is_receive_time_minus_latency():
    b = ViconMocap(SimpleNamespace(vicon_latency_s=0.005))
    msg = {'t': 2_000_000_000, 'n': 7, 'bodies': {'inflasense': [0.1, 0.2, 0.3, 0, 0, 0, 1]}}
    b._on_frame({**msg, 'latency_s': 0.0065})            # the SDK's GetLatencyTotal wins
    b._on_frame(msg)                                      # none: the configured latency
    s1, s2 = b.read(0), b.read(0)
    assert s1.stamp_ns == 2_000_000_000 - 6_500_000 and s1.frame_number == 7
    assert s2.stamp_ns == 2_000_000_000 - 5_000_000
    b2 = ViconMocap(SimpleNamespace(latency_compensation=False))
    b2._on_frame({**msg, 'latency_s': 0.0065})
    assert b2.read(0).stamp_ns == 2_000_000_000


def test_occluded_frame_keeps_last_pose_flagged():
    b = ViconMocap(SimpleNamespace())
    b._on_frame({'t': 1, 'bodies': {}})
    s0 = b.read(0)
    assert s0.occluded and all(math.isnan(v) for v in s0.position)
    b._on_frame({'t': 2, 'bodies': {'inflasense': [0.1, 0.2, 0.3, 0, 0, 0, 1]}})
    b._on_frame({'t': 3, 'bodies': {'other': [0, 0, 0, 0, 0, 0, 1]}})
    s1, s2 = b.read(0), b.read(0)
    assert not s1.occluded and s2.occluded and s2.position == (0.1, 0.2, 0.3)
    assert b.status()['occluded'] == 2
    assert "'inflasense' not in the frame" in b.status()['last_error']
    assert 'the stream has other' in b.status()['last_error']


def test_motioncapture_client_pose_in_metres(scenario):
    b = make(scenario, vicon_latency_s=0.004)
    try:
        s = first(b)
        assert s.position == pytest.approx((0.12, -0.04, 0.31))
        assert s.orientation == pytest.approx(tuple(BODY_MM[3:]))
        assert not s.occluded
        assert abs(s.stamp_ns - time.time_ns()) < 2e9
        st = b.status()
        assert st['connected'] and st['latency_ms'] == 4.0 and st['client'] == 'motioncapture'
    finally:
        b.close()


def test_pyvicon_client_mm_to_m_segment_by_name_and_sdk_latency(scenario):
    b = make(scenario, vicon_client='pyvicon_datastream', segment='tip')
    try:
        s = first(b)
        assert s.position == pytest.approx((0.12, -0.04, 0.32))      # tip: 10 mm higher
        assert s.orientation == pytest.approx(tuple(BODY_MM[3:]))
        assert s.frame_number > 1000
        assert b.status()['latency_ms'] == pytest.approx(7.2)
    finally:
        b.close()


def test_occluded_subject_flagged_then_back(scenario):
    b = make(scenario)
    try:
        first(b)
        write_scenario(scenario, up=True, bodies={'inflasense': BODY_MM},
                       occluded=['inflasense'])
        s = first(b, lambda s: s.occluded)
        assert s.position == pytest.approx((0.12, -0.04, 0.31))        # the last pose seen
        write_scenario(scenario, up=True, bodies={'inflasense': BODY_MM})
        first(b, lambda s: not s.occluded)
        assert b.status()['occluded'] >= 1
    finally:
        b.close()


def test_vicon_missing_at_start_then_up(scenario):
    write_scenario(scenario, up=False, bodies={'inflasense': BODY_MM})
    b = make(scenario)
    try:
        assert b.read(0.5) is None and not b.status()['connected']
        write_scenario(scenario, up=True, bodies={'inflasense': BODY_MM})
        first(b)
        assert b.status()['connected']
    finally:
        b.close()


def test_stalled_stream_restarts_the_client_and_recovers(scenario):
    b = make(scenario, vicon_restart_s=0.6)
    try:
        first(b)
        write_scenario(scenario, up=True, stall=True, bodies={'inflasense': BODY_MM})
        deadline = time.monotonic() + 10
        while b.status()['worker_starts'] < 2 and time.monotonic() < deadline:
            b.read(0.1)
        st = b.status()
        assert st['worker_starts'] >= 2 and 'no frame from Vicon' in st['last_error']
        assert not st['connected']
        write_scenario(scenario, up=True, bodies={'inflasense': BODY_MM})
        first(b)
        assert b.status()['connected']
    finally:
        b.close()


def test_client_not_installed_is_reported(tmp_path):
    b = ViconMocap(SimpleNamespace(vicon_client='pyvicon_datastream'))
    b.open()
    try:
        deadline = time.monotonic() + 10
        while 'not installed' not in b.status()['last_error'] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "vicon_client 'pyvicon_datastream' is not installed" in b.status()['last_error']
    finally:
        b.close()


def test_unknown_client():
    with pytest.raises(ConfigError, match='vicon_client'):
        ViconMocap(SimpleNamespace(vicon_client='optitrack'))


def test_worker_pipe_latency_figures(scenario, capsys):
    """Benchmark: delay the worker process adds (client receive -> read() here), printed."""
    import numpy as np
    b = make(scenario, latency_compensation=False)
    try:
        first(b)
        delays = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            s = b.read(0.1)
            if s is not None:
                delays.append((time.time_ns() - s.stamp_ns) / 1e6)
        rate = b.status()['frames'] / 1.0
    finally:
        b.close()
    d = np.array(delays[20:])          # skip the backlog of the start
    with capsys.disabled():
        print(f'\nvicon worker pipe at 200 Hz: {len(d)} frames, delay p50 '
              f'{np.percentile(d, 50):.2f} ms, p99 {np.percentile(d, 99):.2f} ms')
    assert len(d) > 100 and rate > 0 and np.percentile(d, 50) < 50.0


def test_worker_dies_with_its_parent(scenario, tmp_path):
    """A killed mocap_node must not leave its DataStream worker behind (it may be stuck in the
    SDK's connect loop, where no Python code runs)."""
    import os
    import signal
    import subprocess
    import sys

    import psutil
    write_scenario(scenario, up=False)          # the worker blocks in connect
    code = ('import sys, time\nfrom types import SimpleNamespace\n'
            'from inflasense_mocap_bridge.backends.vicon import ViconMocap\n'
            'b = ViconMocap(SimpleNamespace())\nb.open()\ntime.sleep(0.5)\n'
            'print(b.status()["worker_pid"], flush=True)\ntime.sleep(60)\n')
    parent = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True,
                              env=worker_env(scenario))
    try:
        pid = int(parent.stdout.readline())
        assert psutil.pid_exists(pid)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            if not psutil.pid_exists(pid) or psutil.Process(pid).status() == 'zombie':
                break
            time.sleep(0.05)
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == 'zombie'
    finally:
        if parent.poll() is None:
            parent.kill()


# --- the fabric layers (shape_subjects) ---
def _layers_m(bodies, names=RING_SUBJECTS):
    return [(tuple(v / 1000.0 for v in bodies[n][:3]), tuple(bodies[n][3:7])) for n in names]


def test_shape_subjects_read_from_the_same_frame_nan_for_an_occluded_layer():
    rings = ring_bodies()
    frame = {'t': 5_000_000_000, 'n': 3, 'latency_s': 0.0,
             'bodies': {'inflasense': [0.1, 0.2, 0.3, 0, 0, 0, 1],
                        **{n: [v / 1000.0 for v in b[:3]] + b[3:] for n, b in rings.items()}}}
    b = ViconMocap(SimpleNamespace(shape_subjects=list(RING_SUBJECTS)))
    b._on_frame(frame)
    s = b.read(0)
    assert not s.occluded and len(s.shape) == 4
    for (p, q), (tp, tq) in zip(s.shape, _layers_m(rings), strict=True):
        assert p == pytest.approx(tp) and q == pytest.approx(tq)
    assert [p[2] for p, _ in s.shape] == sorted(p[2] for p, _ in s.shape)   # base up
    # ring2 occluded: its pose NaN, the array keeps its length and order
    holed = {k: v for k, v in frame['bodies'].items() if k != 'ring2'}
    b._on_frame({**frame, 'bodies': holed})
    s = b.read(0)
    assert not s.occluded and len(s.shape) == 4
    assert all(math.isnan(v) for v in (*s.shape[1][0], *s.shape[1][1]))
    assert s.shape[2][0] == pytest.approx(_layers_m(rings)[2][0])
    assert b.status()['layers_occluded'] == 1 and b.status()['occluded'] == 0
    # pyvicon's 'subject/segment' keys name the root segment too
    keyed = {f'{k}/{k}': v for k, v in frame['bodies'].items()}
    b._on_frame({**frame, 'bodies': keyed})
    assert b.read(0).shape[3][0] == pytest.approx(_layers_m(rings)[3][0])
    # without shape_subjects: no shape
    plain = ViconMocap(SimpleNamespace())
    plain._on_frame(frame)
    assert plain.read(0).shape is None


@pytest.mark.parametrize('client', ['motioncapture', 'pyvicon_datastream'])
def test_clients_read_several_subjects_in_metres(scenario, client):
    rings = ring_bodies()
    write_scenario(scenario, up=True, rate_hz=200, bodies={'inflasense': BODY_MM, **rings},
                   latency_s=0.0072)
    b = make(scenario, vicon_client=client, shape_subjects=list(RING_SUBJECTS))
    try:
        s = first(b)
        assert s.position == pytest.approx((0.12, -0.04, 0.31))
        assert len(s.shape) == 4
        for (p, q), (tp, tq) in zip(s.shape, _layers_m(rings), strict=True):
            assert p == pytest.approx(tp, abs=1e-9) and q == pytest.approx(tq, abs=1e-9)
        write_scenario(scenario, up=True, rate_hz=200, bodies={'inflasense': BODY_MM, **rings},
                       occluded=['ring3'])
        s = first(b, lambda s: math.isnan(s.shape[2][0][0]))
        assert not s.occluded and all(math.isfinite(v) for v in s.shape[3][0])
        assert b.status()['layers_occluded'] >= 1
    finally:
        b.close()


def test_shape_subjects_parameter_is_checked():
    from inflasense_mocap_bridge.node import MocapConfig
    MocapConfig(backend='vicon', shape_subjects=RING_SUBJECTS).validate()
    for bad in (('ring1', 'ring1'), ('ring1', ''), ('ring1', ' ')):
        with pytest.raises(ConfigError, match="'shape_subjects' must be distinct, non-empty"):
            MocapConfig(backend='vicon', shape_subjects=bad).validate()
