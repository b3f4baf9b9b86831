"""camera_node with ``backend: opencv`` playing an MJPG .avi written with cv2.VideoWriter:
every frame arrives on /camera/image_raw in order with rising capture stamps, camera_info
rides along, and the end of the file is clean (the node keeps running and says so)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import wait_until
from fakes.rig import diag

pytestmark = pytest.mark.graph
N, FPS = 90, 30.0
BITS = 7


def frame(k: int) -> np.ndarray:
    """Frame ``k`` with its index written as 7 black/white 64 px squares (JPEG-proof)."""
    img = np.full((480, 640, 3), 60, np.uint8)
    for b in range(BITS):
        if k >> b & 1:
            img[200:264, 40 + 80 * b:104 + 80 * b] = 255
    return img


def index(img: np.ndarray) -> int:
    return sum(1 << b for b in range(BITS) if img[232, 72 + 80 * b] > 160)


def write_clip(path, n: int) -> str:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), FPS, (640, 480))
    for k in range(n):
        w.write(frame(k))
    w.release()
    return str(path)


def stamp_ns(m) -> int:
    return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec


def test_looping_file_arrives_in_order_with_capture_stamps(procs, probe, tmp_path):
    pytest.importorskip('inflasense_camera.node')
    from sensor_msgs.msg import CameraInfo, Image

    from inflasense_common.images import image_to_array
    clip = write_clip(tmp_path / 'clip.avi', N)
    probe.subscribe('/camera/image_raw', Image)
    probe.subscribe('/camera/camera_info', CameraInfo)
    # looping, so that discovery time does not matter: wait for one full pass after matching
    node = procs.node('inflasense_camera.node', '-p', 'backend:=opencv',
                      '-p', f'video_device:={clip}', '-p', f'file_framerate:={FPS}',
                      '-p', 'loop:=true')

    def full_pass():
        idx = [index(image_to_array(m)) for m in probe.messages('/camera/image_raw')]
        return 0 in idx[1:] and len(idx) - idx[1:].index(0) > N + 1
    wait_until(full_pass, 60,
               lambda: f'a full pass of the clip; node said:\n{node.output[-2000:]}', poll=0.2)
    msgs = probe.messages('/camera/image_raw')
    idx = [index(image_to_array(m)) for m in msgs]
    # every frame, in order, wrapping from the last to the first
    assert all((b - a) % N == 1 for a, b in zip(idx, idx[1:], strict=False)), idx
    assert image_to_array(msgs[0]).shape == (480, 640) and msgs[0].encoding == 'mono8'
    dt = np.diff([stamp_ns(m) for m in msgs]) / 1e9
    assert np.all(dt > 0) and abs(np.median(dt) - 1 / FPS) < 0.01
    info = probe.messages('/camera/camera_info')
    assert info and info[-1].distortion_model == 'equidistant'
    lo, hi = stamp_ns(msgs[0]), stamp_ns(msgs[-1])
    inside = {stamp_ns(m) for m in info if lo <= stamp_ns(m) <= hi}
    assert inside and inside <= {stamp_ns(m) for m in msgs}          # the images' headers
    node.stop()
    assert node.ended_cleanly(), node.output[-2000:]


def test_file_end_is_clean(procs, probe, tmp_path):
    pytest.importorskip('inflasense_camera.node')
    import psutil
    from diagnostic_msgs.msg import DiagnosticArray
    clip = write_clip(tmp_path / 'short.avi', 20)
    probe.subscribe('/diagnostics', DiagnosticArray)
    node = procs.node('inflasense_camera.node', '-p', 'backend:=opencv',
                      '-p', f'video_device:={clip}', '-p', 'file_framerate:=100.0')
    wait_until(lambda: diag(probe, 'camera_node').get('ended') == 'True', 60,
               lambda: f'the end of the file in /diagnostics; node said:\n{node.output[-2000:]}')
    assert diag(probe, 'camera_node')['frames'] == '20'
    # the node stays up and idle after the end (no busy polling of the ended file)
    proc = psutil.Process(node.popen.pid)
    proc.cpu_percent(None)
    wait_until(lambda: probe.count('/diagnostics') >= 3, 10, 'more diagnostics')
    cpu = proc.cpu_percent(None)
    assert node.popen.poll() is None and cpu < 50.0, cpu
    node.stop()
    assert node.ended_cleanly(), node.output[-2000:]
