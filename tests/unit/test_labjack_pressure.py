"""The ``labjack`` pressure backend against the emulated T7's PWM and AIN registers."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest
from fakes import fake_ljm

from inflasense_common.errors import ConfigError
from inflasense_pressure.backends.labjack import (
    LabJackPressure,
    duty_to_config_a,
    pwm_clock,
    volts_to_pa,
)

CFG = dict(lj_device='ANY', lj_inlet_dio='FIO0', lj_outlet_dio='FIO2', lj_sensor_ain='AIN1',
           lj_sensor_offset_pa=100325.0, lj_sensor_gain_pa_per_v=200.0,
           lj_sensor_range_v=10.0, pwm_period_s=0.01)


@pytest.fixture
def t7(monkeypatch):
    dev = fake_ljm.FakeT7()
    fake_ljm.install(monkeypatch, dev)
    return dev


def reconnected(b, timeout=5.0):
    """Poll the backend as the 100 Hz loop does until its background reconnect is done."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        p = b.read_pressure_pa()
        if p is not None:
            return p
        time.sleep(0.005)
    raise AssertionError(f'no reconnect: {b.status()}')


def make(**over):
    b = LabJackPressure(SimpleNamespace(**{**CFG, **over}), backoff_s=(0.0, 0.0))
    b.open()
    return b


@pytest.mark.parametrize('hz', [25.0, 100.0, 200.0])
def test_pwm_clock_frequency(hz):
    div, roll = pwm_clock(hz)
    assert abs(80e6 / div / roll - hz) / hz < 1e-6 and roll < 2 ** 32


def test_duty_to_config_a():
    assert duty_to_config_a(0.25, 800000) == 200000
    assert duty_to_config_a(1.7, 1000) == 1000 and duty_to_config_a(-0.2, 1000) == 0
    assert duty_to_config_a(float('nan'), 1000) == 0


def test_volts_to_pa():
    assert volts_to_pa(2.5, 100325.0, 200.0) == 100825.0


def test_open_configures_clock_and_pwm_in_safe_state(t7):
    make()
    assert t7.regs['DIO_EF_CLOCK0_ENABLE'] == 1
    assert t7.pwm_frequency_hz() == pytest.approx(100.0)
    for dio in (0, 2):
        assert t7.regs[f'DIO{dio}_EF_INDEX'] == 0 and t7.regs[f'DIO{dio}_EF_ENABLE'] == 1
    assert t7.pwm_duty(0) == 0.0 and t7.pwm_duty(2) == 1.0     # inlet closed, outlet vents
    assert t7.regs['AIN1_RANGE'] == 10.0 and t7.regs['AIN1_NEGATIVE_CH'] == 199


def test_open_selects_clock_source_0_before_enabling_each_line(t7):
    make()
    names = [n for n, _ in t7.history]
    for dio in (0, 2):
        assert t7.regs[f'DIO{dio}_EF_CLOCK_SOURCE'] == 0
        src = names.index(f'DIO{dio}_EF_CLOCK_SOURCE')
        assert names.index(f'DIO{dio}_EF_INDEX') < src < names.index(f'DIO{dio}_EF_CONFIG_A')
        assert src < len(names) - 1 - names[::-1].index(f'DIO{dio}_EF_ENABLE')
        assert t7.history[names.index(f'DIO{dio}_EF_ENABLE')] == (f'DIO{dio}_EF_ENABLE', 0)


def test_emulated_t7_runs_pwm_on_clock_source_0_only(t7):
    ljm = fake_ljm.make_ljm(t7)
    h = ljm.openS()
    ljm.eWriteNames(h, 2, ['DIO_EF_CLOCK0_ROLL_VALUE', 'DIO_EF_CLOCK0_ENABLE'], [800000, 1])
    ljm.eWriteNames(h, 3, ['DIO0_EF_INDEX', 'DIO0_EF_CLOCK_SOURCE', 'DIO0_EF_CONFIG_A'],
                    [0, 1, 400000])
    with pytest.raises(fake_ljm.LJMError, match='only DIO_EF_CLOCK0'):
        ljm.eWriteName(h, 'DIO0_EF_ENABLE', 1)
    ljm.eWriteName(h, 'DIO0_EF_CLOCK_SOURCE', 0)
    ljm.eWriteName(h, 'DIO0_EF_ENABLE', 1)
    assert t7.pwm_duty(0) == pytest.approx(0.5)
    with pytest.raises(fake_ljm.LJMError, match='disable the EF first'):
        ljm.eWriteName(h, 'DIO0_EF_CLOCK_SOURCE', 0)


def test_duty_reaches_config_a(t7):
    b = make()
    b.write_duty(0.3, 0.05)
    roll = t7.regs['DIO_EF_CLOCK0_ROLL_VALUE']
    assert t7.regs['DIO0_EF_CONFIG_A'] == round(0.3 * roll)
    assert t7.pwm_duty(0) == pytest.approx(0.3) and t7.pwm_duty(2) == pytest.approx(0.05)
    b.write_duty(2.0, -1.0)                                       # clamped
    assert t7.pwm_duty(0) == 1.0 and t7.pwm_duty(2) == 0.0


def test_pressure_from_volts_and_saturation(t7):
    b = make()
    t7.ain_volts[1] = 1.0
    assert b.read_pressure_pa() == pytest.approx(100525.0)
    t7.ain_volts[1] = 14.0                                        # beyond the +-10 V range
    assert b.read_pressure_pa() is None
    assert 'saturated' in b.status()['last_error'] and b.status()['saturated'] == 1
    t7.ain_volts[1] = 1.0                                         # back in range: fault cleared
    assert b.read_pressure_pa() == pytest.approx(100525.0) and b.status()['last_error'] == ''


def test_safe_state_and_close(t7):
    b = make()
    b.write_duty(0.8, 0.0)
    b.safe_state()
    assert t7.pwm_duty(0) == 0.0 and t7.pwm_duty(2) == 1.0
    b.write_duty(0.8, 0.0)
    b.close()
    assert t7.pwm_duty(0) == 0.0 and t7.pwm_duty(2) == 1.0
    assert not t7.handles
    b.close()                                                     # idempotent
    b.safe_state()


def test_t7_lost_and_back_starts_in_safe_state(t7):
    b = make()
    b.write_duty(0.6, 0.0)
    t7.unplug()
    assert b.read_pressure_pa() is None
    assert not b.status()['connected'] and 'LJM' in b.status()['last_error']
    b.write_duty(0.6, 0.0)           # nothing to write to; no exception
    b.safe_state()
    t7.plug()                        # power-cycled: outputs are inputs again
    assert t7.pwm_duty(0) == 0.0
    t7.ain_volts[1] = 0.5
    deadline = time.monotonic() + 5.0
    while not b.status()['connected'] and time.monotonic() < deadline:
        b.write_duty(0.0, 1.0)       # starts the background reconnect, reads nothing
        time.sleep(0.005)
    assert b.status()['connected'] and 'LJM' in b.status()['last_error']  # not cleared by it
    assert reconnected(b) == pytest.approx(100425.0)
    assert b.status()['last_error'] == ''                         # a reading does
    assert t7.pwm_duty(0) == 0.0 and t7.pwm_duty(2) == 1.0       # safe state first
    assert b.status()['connects'] == 2
    b.write_duty(0.4, 0.1)
    assert t7.pwm_duty(0) == pytest.approx(0.4)


def test_reconnect_never_blocks_the_loop(t7, monkeypatch):
    b = make()
    t7.unplug()
    assert b.read_pressure_pa() is None
    real_open = b._ljm.openS

    def slow_open(*a):
        time.sleep(0.5)            # a T7 search over USB/Ethernet can take this long
        return real_open(*a)
    monkeypatch.setattr(b._ljm, 'openS', slow_open)
    t7.plug()
    t0 = time.monotonic()
    for _ in range(20):
        b.read_pressure_pa()
        b.write_duty(0.5, 0.0)
    assert time.monotonic() - t0 < 0.2
    assert reconnected(b) is not None


def test_t7_missing_at_start(t7):
    t7.unplug()
    b = make()
    assert not b.connected and b.read_pressure_pa() is None
    t7.plug()
    t7.ain_volts[1] = 0.0
    assert reconnected(b) == pytest.approx(100325.0)


def test_clock_order_respected_on_reconnect(t7):
    # the emulated T7 refuses clock changes while the clock runs: a reconnect to a T7 that
    # kept running (an Ethernet drop, not a power cycle) must disable it first
    b = make()
    b._lost('simulated drop')
    t7.ain_volts[1] = 0.0
    assert reconnected(b) is not None and b.connected


@pytest.mark.parametrize('over', [dict(lj_inlet_dio='FIO1'), dict(lj_outlet_dio='EIO0'),
                                  dict(lj_outlet_dio='FIO0'), dict(lj_sensor_ain='FIO3'),
                                  dict(pwm_period_s=1e-9)])
def test_bad_config(t7, over):
    with pytest.raises(ConfigError):
        LabJackPressure(SimpleNamespace(**{**CFG, **over}))


def test_safe_state_from_a_signal_handler_inside_a_read(t7):
    # pressure_node's SIGINT handler calls safe_state() on the main thread; it may interrupt
    # that thread while it holds the backend's lock in the middle of a read
    b = make()
    b.write_duty(0.7, 0.0)
    with b._lock:                   # as if interrupted inside read_pressure_pa
        b.safe_state()
    assert t7.pwm_duty(0) == 0.0 and t7.pwm_duty(2) == 1.0
