"""The ``opencv`` camera backend: a real MJPG file through OpenCV, and a V4L2 stand-in."""
from __future__ import annotations

import time
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from fakes.fake_v4l2 import FakeCamera, FakeVideoCapture

from inflasense_camera.backends.opencv import OpenCvCamera, OpenCvCameraError, parse_source
from inflasense_common.errors import ConfigError

N, FPS = 12, 50.0


def level(k: int) -> int:
    return 20 + 15 * k


def write_video(path, n=N, fps=FPS, size=(640, 480)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), fps, size)
    assert w.isOpened()
    for k in range(n):
        w.write(np.full((size[1], size[0], 3), level(k) % 256, np.uint8))
    w.release()
    return path


def index_of(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 20) / 15))


def drain(cam, limit_s=10.0):
    frames, deadline = [], time.monotonic() + limit_s
    while time.monotonic() < deadline:
        f = cam.read(0.2)
        if f is not None:
            frames.append(f)
        elif cam.ended:
            break
    return frames


@pytest.fixture
def video(tmp_path):
    return write_video(tmp_path / 'clip.avi')


def test_parse_source():
    assert parse_source('0') == (0, 'v4l2')
    assert parse_source('/dev/video2') == ('/dev/video2', 'v4l2')
    assert parse_source('rtsp://cam/x')[1] == 'url'
    assert parse_source('clip.avi') == ('clip.avi', 'file')


def test_file_frames_in_order_paced_then_ends(video):
    with OpenCvCamera(SimpleNamespace(video_device=str(video))) as cam:
        frames = drain(cam)
        t0 = time.monotonic()
        assert cam.ended and cam.read(0.2) is None
        assert time.monotonic() - t0 >= 0.19          # waits out the timeout: no busy loop
        st = cam.status()
    assert [index_of(f.image) for f in frames] == list(range(N))
    assert all(f.image.shape == (480, 640) and f.image.dtype == np.uint8 for f in frames)
    dt = np.diff([f.stamp_ns for f in frames]) / 1e9
    assert np.all(dt > 0) and abs(np.median(dt) - 1 / FPS) < 0.008   # paced at the file's rate
    assert abs(frames[0].stamp_ns - time.time_ns()) < 30e9
    assert st['ended'] and st['frames'] == N and st['drops'] == 0


def test_file_never_drops_for_a_slow_reader(video):
    with OpenCvCamera(SimpleNamespace(video_device=str(video), file_framerate=500.0)) as cam:
        got = []
        while (f := cam.read(0.5)) is not None:
            got.append(index_of(f.image))
            time.sleep(0.01)
        assert cam.ended
    assert got == list(range(N))


def test_bgr8_on_request(video):
    cfg = SimpleNamespace(video_device=str(video), encoding='bgr8', file_framerate=500.0)
    with OpenCvCamera(cfg) as cam:
        f = cam.read(2.0)
    assert f.image.shape == (480, 640, 3)


def test_loop(video):
    cfg = SimpleNamespace(video_device=str(video), loop=True, file_framerate=500.0)
    with OpenCvCamera(cfg) as cam:
        idx = [index_of(cam.read(2.0).image) for _ in range(2 * N + 3)]
        assert not cam.ended and cam.status()['loops'] >= 2
    assert idx[:N] == list(range(N)) and idx[N:2 * N] == list(range(N))


def test_missing_file_raises():
    with pytest.raises(OpenCvCameraError, match='does not exist'):
        OpenCvCamera(SimpleNamespace(video_device='/nonexistent/clip.avi')).open()


def test_bad_encoding_and_format():
    with pytest.raises(ConfigError, match='encoding'):
        OpenCvCamera(SimpleNamespace(encoding='rgb16'))
    with pytest.raises(ConfigError, match='pixel_format'):
        OpenCvCamera(SimpleNamespace(pixel_format='h264'))


def test_mono8_from_raw_mjpeg_decodes_luminance_only(v4l2):
    with OpenCvCamera(SimpleNamespace(video_device='0', framerate=60.0)) as cam:
        f = cam.read(2.0)
        st = cam.status()
    assert st['raw_mjpeg'] is True and (cv2.CAP_PROP_CONVERT_RGB, 0) in v4l2.sets
    assert f.image.shape == (480, 640) and f.image.dtype == np.uint8
    # the fake's red channel is 100 + the frame count k: luminance 0.299 (100 + k)
    k = float(f.image.mean()) / 0.299 - 100
    assert -4 <= k <= v4l2.frames + 4 and float(f.image.std()) < 2.0
    assert st['decode_failures'] == 0


def test_bgr8_keeps_opencv_colour_decoding(v4l2):
    with OpenCvCamera(SimpleNamespace(video_device='0', encoding='bgr8')) as cam:
        f = cam.read(2.0)
        assert cam.status()['raw_mjpeg'] is False
    assert f.image.shape == (480, 640, 3)


def test_yuyv_asks_for_yuyv(v4l2):
    with OpenCvCamera(SimpleNamespace(video_device='0', pixel_format='yuyv')) as cam:
        assert cam.read(2.0) is not None
        assert cam.status()['fourcc'] == 'YUYV'


@pytest.fixture
def v4l2(monkeypatch):
    cam = FakeCamera(max_fps=60.0)
    monkeypatch.setattr(FakeVideoCapture, 'camera', cam)
    monkeypatch.setattr(cv2, 'VideoCapture', FakeVideoCapture)
    return cam


def test_device_negotiation_reads_back_what_was_accepted(v4l2):
    cfg = SimpleNamespace(video_device='/dev/video0', framerate=100.0, exposure=50.0, gain=3.0)
    with OpenCvCamera(cfg) as cam:
        f = cam.read(2.0)
        st = cam.status()
    assert (cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*'MJPG')) in v4l2.sets
    assert st['fourcc'] == 'MJPG' and st['width'] == 640 and st['height'] == 480
    assert st['fps'] == 60.0                               # the device's limit, not 100
    assert st['exposure_set'] is True and st['gain_set'] is True
    assert (cv2.CAP_PROP_AUTO_EXPOSURE, 1) in v4l2.sets    # manual exposure first
    assert f.image.shape == (480, 640)
    # stamp = driver buffer time (monotonic, 2 ms before dequeue) mapped to wall time
    assert abs(f.stamp_ns - time.time_ns()) < 0.5e9


def test_device_missing_at_start_then_plugged(v4l2):
    v4l2.plugged = False
    cfg = SimpleNamespace(video_device='/dev/video0')
    with OpenCvCamera(cfg, backoff_s=(0.02, 0.05)) as cam:
        assert cam.read(0.1) is None
        st = cam.status()
        assert not st['connected'] and "cannot open '/dev/video0'" in st['last_error']
        v4l2.plugged = True
        assert cam.read(3.0) is not None and cam.status()['connected']


def test_unplugged_while_running_recovers(v4l2):
    cfg = SimpleNamespace(video_device='/dev/video0')
    with OpenCvCamera(cfg, backoff_s=(0.02, 0.05)) as cam:
        assert cam.read(2.0) is not None
        v4l2.plugged = False
        deadline = time.monotonic() + 3
        while cam.status()['connected'] and time.monotonic() < deadline:
            cam.read(0.05)
        st = cam.status()
        assert not st['connected'] and st['read_failures'] >= 1 and st['last_error']
        v4l2.plugged = True
        deadline = time.monotonic() + 3
        f = None
        while f is None and time.monotonic() < deadline:
            f = cam.read(0.1)
        assert f is not None and cam.status()['opens'] == 2 and cam.status()['last_error'] == ''


def test_device_overwrites_oldest_and_counts_drops(v4l2):
    v4l2.max_fps = 200.0
    with OpenCvCamera(SimpleNamespace(video_device='0', framerate=200.0, queue_size=1)) as cam:
        time.sleep(0.3)                                    # nobody reads for a while
        f = cam.read(1.0)
        st = cam.status()
    assert st['drops'] > 0 and f is not None
    assert st['frames'] - st['drops'] <= 2                 # only the freshest was kept


def test_handover_delay_figures(tmp_path, capsys):
    """Benchmark: capture stamp -> read() return, and the mono8 conversion, printed."""
    from inflasense_camera.backends.opencv import to_encoding
    clip = write_video(tmp_path / 'long.avi', n=150, fps=100.0)
    delays = []
    with OpenCvCamera(SimpleNamespace(video_device=str(clip))) as cam:
        while (f := cam.read(0.5)) is not None:
            delays.append((time.time_ns() - f.stamp_ns) / 1e6)
    img = np.zeros((480, 640, 3), np.uint8)
    t0 = time.perf_counter()
    for _ in range(200):
        to_encoding(img, 'mono8')
    conv_ms = (time.perf_counter() - t0) / 200 * 1e3
    d = np.array(delays)
    with capsys.disabled():
        print(f'\nopencv file at 100 fps: {len(d)} frames, stamp->read p50 '
              f'{np.percentile(d, 50):.2f} ms, p99 {np.percentile(d, 99):.2f} ms; '
              f'bgr8->mono8 640x480 {conv_ms:.3f} ms')
    assert len(d) == 150


def test_a_stream_that_stalls_after_every_reopen_keeps_its_fault_in_status(v4l2):
    """What a 1 Hz /diagnostics samples: the fault at every moment, although each reopen
    succeeds; the next frame clears it."""
    cfg = SimpleNamespace(video_device='/dev/video0')
    with OpenCvCamera(cfg, backoff_s=(0.01, 0.01)) as cam:
        assert cam.read(2.0) is not None and cam.status()['last_error'] == ''
        v4l2.streaming = False
        deadline = time.monotonic() + 3
        while not cam.status()['read_failures'] and time.monotonic() < deadline:
            time.sleep(0.005)
        seen = set()
        while cam.status()['opens'] < 4 and time.monotonic() < deadline:
            seen.add(cam.status()['last_error'])
            time.sleep(0.002)
        assert cam.status()['opens'] >= 4                  # reopened, and stalled again
        assert seen == {"'/dev/video0': no frame (device lost?), reopening"}
        v4l2.streaming = True
        assert cam.read(2.0) is not None
        deadline = time.monotonic() + 2
        while cam.status()['last_error'] and time.monotonic() < deadline:
            cam.read(0.05)
        assert cam.status()['last_error'] == ''
