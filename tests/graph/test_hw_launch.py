"""`inflasense launch hardware` with config/hardware.yaml, every device emulated: the camera
plays a video file, the T7 (VL6180X, valves, pressure sensor) and the Vicon are scripted."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import wait_until
from fakes.rig import child_env, write_json

pytestmark = pytest.mark.graph


def test_launch_hardware_profile_over_emulated_devices(procs, probe, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import FluidPressure, Image, Range
    clip = tmp_path / 'clip.avi'
    w = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*'MJPG'), 30.0, (640, 480))
    rng = np.random.default_rng(0)
    for _ in range(30):
        w.write(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
    w.release()
    t7, vicon = tmp_path / 't7.json', tmp_path / 'vicon.json'
    write_json(t7, plugged=True, distance_mm=62, ain={'0': 0.1})
    write_json(vicon, up=True, rate_hz=200, bodies={'inflasense': [0, 0, 50.0, 0, 0, 0, 1]})
    env = child_env(INFLASENSE_FAKE_T7=str(t7), INFLASENSE_FAKE_VICON=str(vicon))
    for topic, cls in (('/camera/image_raw', Image), ('/features', Image),
                       ('/tof/range', Range), ('/mocap/pose', PoseStamped),
                       ('/pressure/measured', FluidPressure)):
        probe.subscribe(topic, cls)
    launch = procs.cli('launch', 'hardware', '--skip', 'estimator_node',
                       '--skip', 'elongation_ctrl_node',
                       '-p', f'camera_node.video_device:={clip}', '-p', 'camera_node.loop:=true',
                       env=env)
    topics = ['/camera/image_raw', '/features', '/tof/range', '/mocap/pose',
              '/pressure/measured']
    wait_until(lambda: all(probe.count(t) >= 5 for t in topics), 120,
               lambda: f'every hardware topic; counts {[probe.count(t) for t in topics]}; '
               f'launch said:\n{launch.output[-3000:]}', poll=0.2)
    assert probe.messages('/tof/range')[-1].range == pytest.approx(0.062)
    assert probe.messages('/mocap/pose')[-1].pose.position.z == pytest.approx(0.05)
    assert probe.messages('/pressure/measured')[-1].fluid_pressure == pytest.approx(101375.0)
    assert launch.popen.poll() is None
    assert launch.stop(30) == 0, launch.output[-3000:]
