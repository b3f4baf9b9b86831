"""Control report metrics on synthetic signals with known answers, and the bag round trip."""
from __future__ import annotations

import math

import numpy as np
import pytest

from inflasense_analysis.control_report import control_metrics, control_report, setpoint_steps


def _second_order(t: np.ndarray, size: float, zeta: float, wn: float) -> np.ndarray:
    """Unit-step response of a 2nd-order system scaled by ``size``."""
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    return size * (1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta ** 2))


def _signals(osc_mm: float = 0.0, cam_offset_mm: float = 0.0):
    """Steps 40 -> 60 -> 50 mm (10 s each), 2nd-order responses (zeta 0.5), an oscillation of
    ``osc_mm`` peak to peak at 7 Hz on the 50 mm step; camera = truth + offset."""
    steps = [(0.0, 0.040), (10.0, 0.060), (20.0, 0.050)]
    t = np.arange(0.0, 30.0, 0.005)
    z = np.full_like(t, 0.040)
    prev = 0.040
    for k, (t0, zk) in enumerate(steps[1:], start=1):
        sel = t >= t0
        z[sel] = prev + _second_order(t[sel] - t0, zk - prev, 0.5, 4.0)
        prev = zk
        if k == 2:
            z[sel] += osc_mm / 2000 * np.sin(2 * np.pi * 7.0 * (t[sel] - t0))
    t_sp = np.repeat([s[0] for s in steps], 1) + 0.0
    t_sp = np.concatenate([np.arange(s[0], s[0] + 10, 0.5) for s in steps])  # republished
    z_sp = np.concatenate([np.full(20, s[1]) for s in steps])
    te = t[::4]
    ze = z[::4] + cam_offset_mm / 1000
    return t_sp, z_sp, t, z, te, ze


def test_steps_deduplicate_a_republished_setpoint():
    t_sp, z_sp, *_ = _signals()
    assert setpoint_steps(t_sp, z_sp, 30.0) == [(0.0, 10.0, 0.04), (10.0, 20.0, 0.06),
                                                 (20.0, 30.0, 0.05)]


def test_overshoot_and_settling_of_a_known_second_order_response():
    t_sp, z_sp, t, z, te, ze = _signals()
    m = control_metrics(t_sp, z_sp, t, z, te, ze, band_mm=1.0)
    s1 = m['steps'][1]
    expected_os = 20.0 * math.exp(-math.pi * 0.5 / math.sqrt(1 - 0.25))   # 16.3 % of 20 mm
    assert s1['step_mm'] == pytest.approx(20.0)
    assert s1['overshoot_mm'] == pytest.approx(expected_os, rel=0.02)
    assert s1['overshoot_pct'] == pytest.approx(100 * expected_os / 20.0, rel=0.02)
    # envelope 20 exp(-zeta wn t)/sqrt(1-zeta^2) = 1 mm -> t ~ 1.57 s (the last exit is earlier)
    assert 1.0 < s1['settling_time_s'] < 1.6
    s2 = m['steps'][2]
    assert s2['step_mm'] == pytest.approx(-10.0)
    assert s2['overshoot_mm'] == pytest.approx(10.0 * 0.163, rel=0.03)
    assert m['settled_rmse_mm'] < 0.01
    assert m['z_rmse_camera_vs_mocap_mm'] == pytest.approx(0.0, abs=1e-9)


def test_oscillation_camera_offset_and_pressure():
    t_sp, z_sp, t, z, te, ze = _signals(osc_mm=2.0, cam_offset_mm=1.5)
    p = 200.0 + 10 * np.sin(t)
    m = control_metrics(t_sp, z_sp, t, z, te, ze, p, band_mm=1.5)
    assert m['osc_p2p_50mm_mm'] == pytest.approx(2.0, rel=0.02)
    s2 = m['steps'][2]
    assert s2['settled_rmse_mm'] == pytest.approx(2.0 / 2 / math.sqrt(2), rel=0.03)
    assert m['steps'][1]['settled_p2p_mm'] < 0.05           # only the 50 mm step oscillates
    assert m['z_rmse_camera_vs_mocap_mm'] == pytest.approx(1.5, abs=1e-6)
    assert m['z_bias_camera_vs_mocap_mm'] == pytest.approx(1.5, abs=1e-6)
    # the controller's own error (camera vs setpoint) includes the camera's 1.5 mm offset
    assert m['steps'][1]['settled_rmse_camera_mm'] == pytest.approx(1.5, abs=0.05)
    assert m['max_pressure_gauge_pa'] == pytest.approx(210.0, abs=0.01)
    assert m['steps'][2]['settling_time_s'] < 2.0             # +-1 mm wiggle inside +-1.5 mm
    assert m['n_steps'] == 3


def test_never_settling_step_reports_nan():
    t_sp, z_sp, t, z, te, ze = _signals()
    z = z.copy()
    z[t >= 20.0] = 0.047                                       # stuck 3 mm off
    m = control_metrics(t_sp, z_sp, t, z, te, ze)
    assert math.isnan(m['steps'][2]['settling_time_s'])
    assert math.isnan(m['max_settling_time_s'])
    assert m['steps'][2]['settled_rmse_mm'] == pytest.approx(3.0, rel=1e-6)


def test_a_step_without_samples_in_its_settled_window_has_no_settled_figures():
    # ground truth and camera stop for the last 40 % of the first step (6-10 s): its settled
    # window (the last 40 % of the step) holds no sample, the step itself still has hundreds
    t_sp, z_sp, t, z, te, ze = _signals(osc_mm=2.0)
    keep = ~((t >= 6.0) & (t < 10.0))
    keep_e = ~((te >= 6.0) & (te < 10.0))
    m = control_metrics(t_sp, z_sp, t[keep], z[keep], te[keep_e], ze[keep_e])
    s0 = m['steps'][0]
    for key in ('settled_rmse_mm', 'settled_mean_error_mm', 'settled_p2p_mm',
                'settled_p2p_camera_mm', 'settled_rmse_camera_mm'):
        assert math.isnan(s0[key]), key
    assert m['n_steps'] == 3 and m['n_steps_without_settled'] == 1
    assert m['steps'][1]['overshoot_mm'] > 3.0
    # the first step's NaN does not hide the other steps' figures
    s1, s2 = m['steps'][1], m['steps'][2]
    assert m['max_settled_rmse_mm'] == pytest.approx(max(s1['settled_rmse_mm'],
                                                         s2['settled_rmse_mm']))
    assert not math.isnan(m['max_overshoot_mm'])
    assert m['osc_p2p_50mm_mm'] == pytest.approx(2.0, rel=0.02)
    assert m['settled_rmse_mm'] == pytest.approx(
        math.sqrt((s1['settled_rmse_mm'] ** 2 + s2['settled_rmse_mm'] ** 2) / 2), rel=0.01)
    m_all = control_metrics(t_sp, z_sp, t, z, te, ze)
    assert m_all['n_steps_without_settled'] == 0


def test_the_maxima_skip_a_missing_figure_wherever_it_is():
    from inflasense_analysis.control_report import _max
    assert _max([math.nan, 1.0, 0.5]) == 1.0
    assert _max([0.5, math.nan, 1.0]) == 1.0
    assert math.isnan(_max([math.nan, math.nan]))
    assert math.isnan(_max([]))


def test_report_from_a_bag_with_figure(tmp_path):
    from geometry_msgs.msg import PointStamped, PoseStamped
    from sensor_msgs.msg import FluidPressure

    from inflasense_bag.bagio import BagError, BagWriter
    from inflasense_common.contract import P_ATM_PA
    from inflasense_common.stamps import fill_stamp
    t_sp, z_sp, t, z, te, ze = _signals(osc_mm=1.0, cam_offset_mm=0.5)
    t0 = 1_800_000_000_000_000_000

    def stamp(msg, ts):
        ns = t0 + int(round(ts * 1e9))
        fill_stamp(msg.header.stamp, ns)
        return ns
    bag = tmp_path / 'ctl'
    with BagWriter(bag) as w:
        for topic, typ in (('/elongation/setpoint', 'geometry_msgs/msg/PointStamped'),
                           ('/estimate/position', 'geometry_msgs/msg/PointStamped'),
                           ('/mocap/pose', 'geometry_msgs/msg/PoseStamped'),
                           ('/pressure/measured', 'sensor_msgs/msg/FluidPressure')):
            w.add_topic(topic, typ)
        for ts, zz in zip(t_sp, z_sp, strict=True):
            m = PointStamped()
            m.point.z = float(zz)
            w.write_msg('/elongation/setpoint', stamp(m, ts), m)
        for ts, zz in zip(t, z, strict=True):
            m = PoseStamped()
            m.pose.position.z = float(zz)
            w.write_msg('/mocap/pose', stamp(m, ts), m)
        for ts, zz in zip(te, ze, strict=True):
            m = PointStamped()
            m.point.z = float(zz)
            w.write_msg('/estimate/position', stamp(m, ts), m)
            p = FluidPressure(fluid_pressure=P_ATM_PA + 150.0 + ts)
            w.write_msg('/pressure/measured', stamp(p, ts), p)
    res = control_report(bag, tmp_path / 'out')
    assert res['truth_topic'] == '/mocap/pose'
    assert res['z_rmse_camera_vs_mocap_mm'] == pytest.approx(0.5, abs=1e-3)
    assert res['osc_p2p_50mm_mm'] == pytest.approx(1.0, rel=0.03)
    assert res['max_pressure_gauge_pa'] == pytest.approx(150.0 + te[-1], abs=0.01)
    png = tmp_path / 'out' / 'control.png'
    assert res['figure'] == str(png) and png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    empty = tmp_path / 'empty'
    with BagWriter(empty) as w:
        w.add_topic('/mocap/pose', 'geometry_msgs/msg/PoseStamped')
    with pytest.raises(BagError, match='elongation/setpoint'):
        control_report(empty)
