"""camera_node with the sim backend, fed by an in-test /sim/state publisher."""
from __future__ import annotations

import time

import numpy as np
from conftest import wait_until
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from inflasense_common.contract import qos
from inflasense_common.stamps import to_ns
from inflasense_sim.camera_model import state_for
from inflasense_sim.state import STATE_LABEL, SimState


def test_camera_node_sim_publishes_images_and_camera_info(procs, probe):
    pub = probe.node.create_publisher(Float64MultiArray, '/sim/state', qos('/sim/state'))
    sent: set[int] = set()

    def tick() -> None:
        t = time.time_ns()
        e = 0.05 + 0.02 * np.sin(t * 1e-9)
        st = state_for(e, (0.004, 0.0), t_ns=t)
        arr = st.to_array()
        sent.add(SimState.from_array(arr).t_ns)     # the stamp as the receiver decodes it
        msg = Float64MultiArray(data=arr.tolist())
        msg.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=arr.size, stride=arr.size)]
        pub.publish(msg)

    probe.node.create_timer(0.01, tick)
    probe.subscribe('/camera/image_raw', Image, qos('/camera/image_raw'))
    probe.subscribe('/camera/camera_info', CameraInfo, qos('/camera/camera_info'))
    probe.subscribe('/diagnostics', DiagnosticArray, qos('/diagnostics'))
    # 320x240 at 20 Hz: a few ms of rendering a frame, so the pace holds on a loaded machine
    node = procs.node('inflasense_camera.node', '-p', 'backend:=sim', '-p', 'framerate:=20.0',
                      '-p', 'image_width:=320', '-p', 'image_height:=240')

    wait_until(lambda: probe.count('/camera/image_raw') >= 10, 60,
               lambda: f'20 images; node output:\n{node.output[-1500:]}')
    t0 = time.monotonic()
    n0 = probe.count('/camera/image_raw')
    wait_until(lambda: time.monotonic() - t0 > 3.0, 10, '3 s of images')
    rate = (probe.count('/camera/image_raw') - n0) / (time.monotonic() - t0)
    assert 14.0 < rate < 23.0, rate          # 20 Hz asked; slack for a loaded machine

    images = probe.messages('/camera/image_raw')
    infos = probe.messages('/camera/camera_info')
    img = images[-1]
    assert (img.width, img.height, img.encoding, img.step) == (320, 240, 'mono8', 320)
    assert img.header.frame_id == 'inflasense_camera'
    pix = np.frombuffer(img.data, np.uint8)
    assert pix.size == 320 * 240 and 10 < pix.mean() < 200
    stamps = [to_ns(m.header.stamp) for m in images]
    assert all(s in sent for s in stamps)                 # capture time = the state's time
    assert np.all(np.diff(stamps) > 0)
    # every image has its CameraInfo with the same header
    info_by_stamp = {to_ns(m.header.stamp): m for m in infos}
    matched = [info_by_stamp.get(s) for s in stamps[:-2]]
    assert sum(m is not None for m in matched) >= 0.95 * len(matched)
    info = next(m for m in matched if m is not None)
    assert info.header.frame_id == 'inflasense_camera'
    assert info.distortion_model == 'equidistant' and len(info.d) == 4
    assert (info.width, info.height) == (320, 240)
    assert abs(info.k[0] - 125.0) < 1e-9 and abs(info.k[2] - 159.5) < 1e-9
    # diagnostics report the rate
    wait_until(lambda: any(st.name.endswith('camera_node') and
                           any(kv.key == 'rate_hz' for kv in st.values)
                           for d in probe.messages('/diagnostics') for st in d.status),
               10, 'camera_node diagnostics')


def test_camera_node_rejects_bad_parameters(procs):
    node = procs.node('inflasense_camera.node', '-p', 'backend:=usb')
    wait_until(lambda: node.popen.poll() is not None, 30, 'camera_node to exit')
    assert node.popen.returncode == 2
    assert "unknown" in node.output or 'backend' in node.output


def test_camera_node_bgr8(procs, probe):
    pub = probe.node.create_publisher(Float64MultiArray, '/sim/state', qos('/sim/state'))

    def tick() -> None:
        arr = state_for(0.04, t_ns=time.time_ns()).to_array()
        pub.publish(Float64MultiArray(data=arr.tolist()))

    probe.node.create_timer(0.02, tick)
    probe.subscribe('/camera/image_raw', Image, qos('/camera/image_raw'))
    node = procs.node('inflasense_camera.node', '-p', 'backend:=sim', '-p', 'framerate:=10.0',
                      '-p', 'image_width:=320', '-p', 'image_height:=240',
                      '-p', 'encoding:=bgr8', '-p', 'pixel_format:=yuyv')
    wait_until(lambda: probe.count('/camera/image_raw') >= 3, 60,
               lambda: f'3 bgr8 images; node output:\n{node.output[-1500:]}')
    img = probe.messages('/camera/image_raw')[-1]
    assert (img.encoding, img.width, img.height, img.step) == ('bgr8', 320, 240, 960)
    px = np.frombuffer(img.data, np.uint8).reshape(240, 320, 3)
    # a grey scene under cool-white LEDs: blue a little above red, all channels alike
    b, g, r = (float(px[..., c].mean()) for c in range(3))
    assert r < g < b < 1.2 * r + 5
