"""Bad messages on every input topic of the running graph (features_node, estimator_node,
elongation_ctrl_node, pressure_node, sim_node): each node names the problem in a (throttled) log
line, none crashes, no traceback, and each still serves good messages afterwards.

The per-node tests check a few bad inputs of their own node; this one throws a wider set at the
whole graph at once (empty messages, lying sizes and steps, foreign encodings, features of
another S, NaN and infinities everywhere, huge and negative commands).
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from conftest import ROOT, wait_until
from helpers.pipeline_bags import position_m, render

from inflasense_common.contract import P_ATM_PA
from inflasense_estimator.model import fit_model
from inflasense_features import extract_features

pytestmark = pytest.mark.graph

H, W = 120, 160
PARAMS = str(ROOT / 'src' / 'inflasense_bringup' / 'config' / 'sim.yaml')
START_S = 60


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    pos = position_m(np.arange(120) / 10.0, seed=3)
    X = np.array([extract_features(render(p, H, W), 3) for p in pos])
    return fit_model(X, pos * 1000.0, 3).save(tmp_path_factory.mktemp('model') / 'm.npz')


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _bad_images():
    from sensor_msgs.msg import Image

    def img(h, w, enc, step, data):
        m = Image(height=h, width=w, encoding=enc, step=step)
        m.data = bytes(data)
        return m
    good = render(position_m(np.array([0.3]), seed=1)[0], H, W)
    return [
        Image(),                                                 # empty
        img(H, W, 'mono8', W, good.tobytes()[:10]),              # data too short
        img(H, W, 'mono8', W - 1, good.tobytes()),               # step < row
        img(H, W, 'bgr8', W, good.tobytes()),                    # bgr8 with a mono step
        img(H, W, 'rgb16', 2 * W, np.zeros(2 * W * H, np.uint8)),  # foreign encoding
        img(H, W, 'nonsense', W, good.tobytes()),                # unknown encoding
        img(2, 2, 'mono8', 2, b'\0' * 4),                        # smaller than the S grid
        img(100000, 100000, 'mono8', 100000, b''),               # claims 10 GB, has nothing
    ]


def _bad_features():
    from sensor_msgs.msg import Image

    from inflasense_common.images import array_to_image
    out = [Image(),
           array_to_image(np.zeros((12, 2), np.float32), '32FC1'),          # S = 2
           array_to_image(np.zeros((17, 3), np.float32), '32FC1'),          # not 6 S x S
           array_to_image(np.full((18, 3), np.nan, np.float32), '32FC1'),   # NaN
           array_to_image(np.full((18, 3), np.inf, np.float32), '32FC1'),   # inf
           array_to_image(np.zeros((18, 3), np.uint8), 'mono8')]            # encoding
    short = array_to_image(np.zeros((18, 3), np.float32), '32FC1')
    short.data = bytes(short.data)[:7]
    out.append(short)
    return out


BAD_Z = [math.nan, math.inf, -math.inf]
BAD_PRESSURE = [math.nan, math.inf, -math.inf, -2.0 * P_ATM_PA, 0.0]
BAD_DUTY = [[], [0.5], [math.nan, math.nan], [math.inf, -math.inf], [math.nan, 0.0]]


def test_every_input_topic_survives_bad_messages(procs, probe, model_file):
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import FluidPressure, Image
    from std_msgs.msg import Float32MultiArray

    from inflasense_common.contract import qos
    from inflasense_common.images import array_to_image
    from inflasense_common.stamps import fill_stamp

    for topic, cls in (('/features', Image), ('/estimate/position', PointStamped),
                       ('/pressure/setpoint', FluidPressure),
                       ('/valves/duty', Float32MultiArray), ('/sim/pressure', FluidPressure)):
        probe.subscribe(topic, cls, qos=100)
    nodes = {
        'sim_node': procs.node('inflasense_sim.node', '--params-file', PARAMS,
                               name='sim_node'),
        'pressure_node': procs.node('inflasense_pressure.node', '-r',
                                    '__node:=pressure_node', '--params-file', PARAMS,
                                    name='pressure_node'),
        'features_node': procs.node('inflasense_features.node', '-p', 'S:=3', '-p',
                                    f'width:={W}', '-p', f'height:={H}', name='features_node'),
        'estimator_node': procs.node('inflasense_estimator.node', '-p',
                                     f'model_path:={model_file}', name='estimator_node'),
        'elongation_ctrl_node': procs.node(
            'inflasense_elongation_ctrl.node', '-r', '__node:=elongation_ctrl_node',
            '--params-file', PARAMS, name='elongation_ctrl_node'),
    }
    pubs = {t: probe.node.create_publisher(c, t, qos(t)) for t, c in (
        ('/camera/image_raw', Image), ('/features', Image),
        ('/estimate/position', PointStamped), ('/elongation/setpoint', PointStamped),
        ('/pressure/setpoint', FluidPressure), ('/valves/duty', Float32MultiArray))}
    wait_until(lambda: probe.count('/valves/duty') > 20 and probe.count('/sim/pressure') > 20,
               START_S, 'sim_node and pressure_node to run')
    wait_until(lambda: all(p.get_subscription_count() for p in pubs.values()), START_S,
               'every node to subscribe')
    wait_until(lambda: all('ready' in n.output or 'loop at' in n.output or 'scenario' in
                           n.output for n in nodes.values()), START_S, 'every node up')

    def image(arr, t_ns):
        m = array_to_image(arr, 'mono8', Image())
        fill_stamp(m.header.stamp, t_ns)
        return m

    good = render(position_m(np.array([0.5]), seed=2)[0], H, W)

    def chain_answers(t_ns):
        """Publish a good image until its features and estimate (same stamp) come back."""
        def done():
            if any(_stamp_ns(m) == t_ns for m in probe.messages('/estimate/position')):
                return True
            pubs['/camera/image_raw'].publish(image(good, t_ns))
            return False
        wait_until(done, 30, lambda: f'the estimate of the image stamped {t_ns}; features_node:\n'
                   + nodes['features_node'].output[-1500:] + '\nestimator_node:\n'
                   + nodes['estimator_node'].output[-1500:], poll=0.3)
        assert any(_stamp_ns(m) == t_ns for m in probe.messages('/features'))

    chain_answers(1_000_000_000)

    # -- the bad messages, three rounds of each ---------------------------------------------
    for _ in range(3):
        for m in _bad_images():
            pubs['/camera/image_raw'].publish(m)
        for m in _bad_features():
            pubs['/features'].publish(m)
        for z in BAD_Z:
            pubs['/elongation/setpoint'].publish(PointStamped())
            p = PointStamped()
            p.point.z = z
            pubs['/elongation/setpoint'].publish(p)
            pubs['/estimate/position'].publish(p)
        for v in BAD_PRESSURE:
            pubs['/pressure/setpoint'].publish(FluidPressure(fluid_pressure=v))
        for d in BAD_DUTY:
            pubs['/valves/duty'].publish(Float32MultiArray(data=d))
        time.sleep(0.1)

    expected = {
        'features_node': '/camera/image_raw: skipped an image',
        'estimator_node': '/features: skipped a message',
        'elongation_ctrl_node': '/elongation/setpoint refused',
        'pressure_node': '/pressure/setpoint refused',
        'sim_node': '/valves/duty ignored',
    }
    for name, text in expected.items():
        nodes[name].wait_for_output(text, 20)

    # -- and the good ones still work -------------------------------------------------------
    chain_answers(2_000_000_000)
    n_sp = probe.count('/pressure/setpoint')
    stop = threading.Event()

    def feed():   # the camera feedback and a setpoint, as the estimator and the user give them
        while not stop.is_set():
            p = PointStamped()
            p.point.z = 0.05
            pubs['/estimate/position'].publish(p)
            pubs['/elongation/setpoint'].publish(p)
            time.sleep(0.02)
    t = threading.Thread(target=feed, daemon=True)
    t.start()
    try:
        wait_until(lambda: probe.count('/pressure/setpoint') > n_sp + 20, 20,
                   'the elongation loop to command pressure again')
    finally:
        stop.set()
        t.join(2)
    sp = [m.fluid_pressure - P_ATM_PA for m in probe.messages('/pressure/setpoint')[n_sp:]]
    assert all(math.isfinite(v) and -1.0 <= v <= 350.0 + 1e-6 for v in sp), sp[:10]
    n_d, n_p = probe.count('/valves/duty'), probe.count('/sim/pressure')
    wait_until(lambda: probe.count('/valves/duty') > n_d + 50
               and probe.count('/sim/pressure') > n_p + 50, 20, 'duties and the plant to go on')
    for m in probe.messages('/valves/duty')[n_d:]:
        assert len(m.data) == 2 and all(0.0 <= v <= 1.0 for v in m.data), list(m.data)
    assert all(math.isfinite(m.fluid_pressure) for m in probe.messages('/sim/pressure'))
    for name, p in nodes.items():
        assert p.popen.poll() is None, f'{name} died:\n{p.output[-2000:]}'
        assert 'Traceback' not in p.output, f'{name}:\n{p.output[-3000:]}'
