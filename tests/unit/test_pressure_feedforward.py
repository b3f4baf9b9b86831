"""The bypass feedforward: polynomial, steady-stretch detection, fit, and identification from a
bag (written with bagio, read back by the identification command); the sim sensor backend."""
from __future__ import annotations

import numpy as np
import pytest

from inflasense_analysis.identify import feedforward_from_bag
from inflasense_bringup import cli
from inflasense_common.contract import P_ATM_PA
from inflasense_pressure.feedforward import (
    FeedforwardError,
    feedforward_duty,
    fit_feedforward,
    steady_points,
)

TRUE = (0.004, 6e-5, 1.5e-7)


def _staircase(seed: int = 0):
    """Holds at several pressures with ramps between; duty = true ff + noise while holding."""
    rng = np.random.default_rng(seed)
    t, p, d = [], [], []
    levels = [40.0, 120.0, 200.0, 80.0, 280.0, 160.0]
    now = 0.0
    prev = 0.0
    for lev in levels:
        for k in range(100):                     # 1 s ramp at 100 Hz
            t.append(now)
            p.append(prev + (lev - prev) * k / 100)
            d.append(0.5)                          # filling: far from the steady duty
            now += 0.01
        for _ in range(300):                     # 3 s hold
            t.append(now)
            p.append(lev + rng.normal(0, 0.5))
            d.append(feedforward_duty(TRUE, lev) + rng.normal(0, 0.01))
            now += 0.01
        prev = lev
    return np.array(t), np.array(p), np.array(d), levels


def test_polynomial():
    assert feedforward_duty((1.0, 2.0, 3.0), 2.0) == pytest.approx(1 + 4 + 12)
    assert feedforward_duty((0.5,), 100.0) == 0.5


def test_steady_points_and_fit_recover_the_curve():
    t, p, d, levels = _staircase()
    ps, ds = steady_points(t, p, d, min_hold_s=1.0, tol_pa=3.0)
    assert sorted(np.round(ps)) == sorted(levels)
    coeffs = fit_feedforward(ps, ds)
    for lev in (50.0, 150.0, 250.0):
        assert feedforward_duty(coeffs, lev) == pytest.approx(feedforward_duty(TRUE, lev),
                                                              abs=2e-3)


def test_fit_needs_enough_pressures():
    with pytest.raises(FeedforwardError):
        fit_feedforward(np.array([100.0, 100.0]), np.array([0.1, 0.1]))


def test_identify_from_a_bag(tmp_path, capsys):
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float32MultiArray

    from inflasense_bag.bagio import BagWriter
    from inflasense_common.stamps import fill_stamp
    t, p, d, levels = _staircase(1)
    t0 = 1_700_000_000_000_000_000
    bag = tmp_path / 'ff'
    with BagWriter(bag) as w:
        w.add_topic('/pressure/measured', 'sensor_msgs/msg/FluidPressure')
        w.add_topic('/valves/duty', 'std_msgs/msg/Float32MultiArray')
        for ti, pi, di in zip(t, p, d, strict=True):
            ns = t0 + int(ti * 1e9)
            m = FluidPressure(fluid_pressure=P_ATM_PA + pi)
            fill_stamp(m.header.stamp, ns)
            w.write_msg('/pressure/measured', ns, m)
            w.write_msg('/valves/duty', ns, Float32MultiArray(data=[max(di, 0.0), 0.0]))
    coeffs, ps, _ = feedforward_from_bag(str(bag))
    assert len(ps) == len(levels)
    assert feedforward_duty(coeffs, 200.0) == pytest.approx(feedforward_duty(TRUE, 200.0),
                                                            abs=3e-3)
    assert cli.main(['identify', 'feedforward', str(bag), '--min-duty', '0', '--offset', '0']) == 0
    assert 'ff_coeffs: [' in capsys.readouterr().out


def test_effective_opening_models_the_dead_band():
    from inflasense_pressure.feedforward import effective_opening
    eff = effective_opening(np.array([0.05, 0.1, 0.3, 1.0]), 0.1, 0.02)
    assert np.allclose(eff, [0.0, 0.08, 0.28, 1.0])


def _read_after_put(b, feed, state):
    """Put a state and read (the backend takes what the feed got at each reading)."""
    n = b.reads
    feed.put(state)
    v = b.read_pressure_pa()
    assert b.reads == n + 1
    return v


def test_sim_sensor_backend_reads_the_feed_with_noise_and_quantization():
    from types import SimpleNamespace

    from inflasense_sim.backends.pressure import SimPressure
    from inflasense_sim.feed import StateFeed
    from inflasense_sim.state import SimState
    feed = StateFeed()
    cfg = SimpleNamespace(sensor_noise_pa=1.0, sensor_quantum_pa=0.5,
                          measurement_timeout_s=5.0, seed=3, pwm_period_s=0.01)
    with SimPressure(cfg, feed=feed) as b:
        assert b.read_pressure_pa() is None          # no state yet
        vals = [_read_after_put(b, feed, SimState(t_ns=i * 20_000_000, p_gauge_pa=200.0))
                for i in range(300)]
        v = np.array(vals) - P_ATM_PA
        assert v.mean() == pytest.approx(200.0, abs=0.2)
        assert 0.7 < v.std() < 1.3
        q = np.array(vals) / 0.5
        assert np.allclose(q, np.round(q))
        b.safe_state()
        assert b.duty == (0.0, 1.0)
    stale = SimPressure(SimpleNamespace(measurement_timeout_s=0.0), feed=StateFeed())
    stale.open()
    assert stale.read_pressure_pa() is None
    stale.close()


def test_sim_sensor_averages_over_the_pwm_period():
    """States 5 ms apart with a PWM ripple (190/200 Pa): one reading = their mean, whatever
    the sampling phase; states older than the period do not count."""
    from types import SimpleNamespace

    from inflasense_sim.backends.pressure import SimPressure
    from inflasense_sim.feed import StateFeed
    from inflasense_sim.state import SimState
    feed = StateFeed()
    cfg = SimpleNamespace(sensor_noise_pa=0.0, sensor_quantum_pa=0.0,
                          measurement_timeout_s=5.0, pwm_period_s=0.01)
    with SimPressure(cfg, feed=feed) as b:
        _read_after_put(b, feed, SimState(t_ns=0, p_gauge_pa=100.0))
        reads = [_read_after_put(b, feed, SimState(t_ns=(i + 1) * 5_000_000,
                                                   p_gauge_pa=190.0 + 10.0 * (i % 2)))
                 for i in range(20)]
    assert reads[0] - P_ATM_PA == pytest.approx(145.0)     # 100 (t=0) and 190 (t=5 ms)
    assert np.allclose(np.array(reads[1:]) - P_ATM_PA, 195.0)


def test_sim_sensor_on_sim_time_reads_the_period_ending_at_its_instant():
    """On sim time a reading is for an instant: the states of the PWM period ending then,
    none after it, whatever else the feed holds; fresh by sim time, not by the wall clock."""
    import time
    from types import SimpleNamespace

    from inflasense_sim.backends.pressure import SimPressure
    from inflasense_sim.feed import StateFeed
    from inflasense_sim.state import SimState
    feed = StateFeed()
    cfg = SimpleNamespace(sensor_noise_pa=0.0, sensor_quantum_pa=0.0,
                          measurement_timeout_s=0.05, pwm_period_s=0.01)
    ms = 1_000_000
    with SimPressure(cfg, feed=feed) as b:
        feed.put_many([SimState(t_ns=i * 5 * ms, p_gauge_pa=10.0 * i) for i in range(10)])
        # (10 ms, 20 ms]: 15 and 20 ms -> 30 and 40 Pa; the states after 20 ms do not count
        assert b.read_pressure_pa(at_ns=20 * ms) - P_ATM_PA == pytest.approx(35.0)
        time.sleep(0.1)      # longer than the timeout on the wall clock: still fresh
        assert b.read_pressure_pa(at_ns=45 * ms) - P_ATM_PA == pytest.approx(85.0)
        assert b.read_pressure_pa(at_ns=45 * ms + 50 * ms) is not None   # within 50 ms
        assert b.read_pressure_pa(at_ns=45 * ms + 51 * ms) is None       # stale in sim time
        assert b.status()['behind'] == 1     # the one read before the state of its instant
