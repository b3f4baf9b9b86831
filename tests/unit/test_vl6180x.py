"""VL6180X driver against the emulated sensor: what the datasheet and AN4545 require."""
from __future__ import annotations

import pytest
from fakes.vl6180x_emu import EmulatedVL6180X

from inflasense_tof import vl6180x as reg
from inflasense_tof.vl6180x import (
    VL6180X,
    RangeStatusError,
    ReconnectingSensor,
    Vl6180xTimeoutError,
    WrongDeviceError,
    decode_offset,
    encode_offset,
)


def test_init_writes_mandatory_recommended_then_clears_fresh_out_of_reset():
    emu = EmulatedVL6180X()
    assert VL6180X(emu).init() is True
    written = dict(emu.writes)
    for r, v in reg.MANDATORY_SETTINGS + reg.RECOMMENDED_SETTINGS:
        assert written[r] == v, f'register 0x{r:04X}'
    # SYSTEM__FRESH_OUT_OF_RESET is written 0 and only after every setting
    assert emu.writes[-1] == (reg.SYSTEM__FRESH_OUT_OF_RESET, 0)
    assert emu.regs[reg.SYSTEM__FRESH_OUT_OF_RESET] == 0


def test_init_skips_settings_unless_fresh_out_of_reset():
    emu = EmulatedVL6180X()
    dev = VL6180X(emu)
    dev.init()
    n = len(emu.writes)
    assert dev.init() is False
    assert len(emu.writes) == n          # nothing rewritten
    emu.reset()                          # a power cycle makes it fresh again
    assert dev.init() is True


def test_wrong_model_id_is_refused():
    emu = EmulatedVL6180X(model_id=0xEE)
    with pytest.raises(WrongDeviceError) as ei:
        VL6180X(emu).init()
    assert ei.value.model_id == 0xEE
    assert '0x000' in str(ei.value) and not emu.writes


@pytest.mark.parametrize('distance', [12.0, 50.0, 99.0, 150.0])
def test_single_shot_reads_range_and_clears_interrupt(distance):
    emu = EmulatedVL6180X(distance_mm=distance, bias_mm=0.0)
    dev = VL6180X(emu)
    dev.init()
    for _ in range(3):
        assert dev.read_range_mm() == round(distance)
        # interrupt cleared after every read: 0x015 written 7, status bits 2:0 back to 0
        assert emu.writes[-1] == (reg.SYSTEM__INTERRUPT_CLEAR, 0x07)
        assert emu.regs[reg.RESULT__INTERRUPT_STATUS_GPIO] & 0x07 == 0
    assert emu.shots == 3 and emu.starts_with_pending_interrupt == 0


def test_start_written_only_when_device_ready():
    emu = EmulatedVL6180X(busy_polls=5)
    dev = VL6180X(emu)
    dev.init()
    dev.read_range_mm()
    starts = [i for i, w in enumerate(emu.writes) if w == (reg.SYSRANGE__START, 1)]
    assert len(starts) == 1


def test_unconfigured_sensor_gives_an_error_status():
    emu = EmulatedVL6180X()
    with pytest.raises(RangeStatusError) as ei:
        VL6180X(emu).read_range_mm()   # no init(): the mandatory settings are missing
    assert ei.value.status == 1


@pytest.mark.parametrize('distance,status', [(250.0, 7), (-20.0, 14)])
def test_status_codes_raise(distance, status):
    emu = EmulatedVL6180X(distance_mm=distance, bias_mm=0.0)
    dev = VL6180X(emu)
    dev.init()
    with pytest.raises(RangeStatusError) as ei:
        dev.read_range_mm()
    assert ei.value.status == status
    assert emu.writes[-1] == (reg.SYSTEM__INTERRUPT_CLEAR, 0x07)   # cleared even on error
    assert dev.measure()[1] == status


def test_interrupt_never_raised_times_out_naming_the_register_then_recovers():
    emu = EmulatedVL6180X(never_interrupt=True, bias_mm=0.0, distance_mm=40.0)
    dev = VL6180X(emu, timeout_s=0.02)
    dev.init()
    with pytest.raises(Vl6180xTimeoutError) as ei:
        dev.read_range_mm()
    assert ei.value.register == reg.RESULT__INTERRUPT_STATUS_GPIO and '0x04F' in str(ei.value)
    assert emu.writes[-1] == (reg.SYSTEM__INTERRUPT_CLEAR, 0x07)
    emu.never_interrupt = False
    assert dev.read_range_mm() == 40


def test_a_recurring_timeout_stays_in_status_through_each_reinit_until_a_shot_answers():
    """What a 1 Hz /diagnostics samples of a sensor whose interrupt never rises: the fault, at
    every moment after the first timeout, although each third timeout re-initialises it."""
    emu = EmulatedVL6180X(bias_mm=0.0, distance_mm=40.0)
    seen: list[str] = []
    sensor = ReconnectingSensor(lambda: emu, 'emulated', io_timeout_s=0.005,
                                sleep=lambda s: seen.append(sensor.status()['last_error']))
    assert sensor.connect() and sensor.read(0.05)[0] == 40
    emu.never_interrupt = True
    assert sensor.read(0.05) is None                       # the first timeout
    seen.clear()
    for _ in range(3 * ReconnectingSensor.TIMEOUTS_BEFORE_REINIT):
        assert sensor.read(0.05) is None
        seen.append(sensor.status()['last_error'])
    assert sensor.counts['connects'] >= 3                  # it was re-initialised, twice
    assert seen and all('0x04F' in e for e in seen), sorted(set(seen))
    emu.never_interrupt = False
    assert sensor.read(0.05)[0] == 40 and sensor.status()['last_error'] == ''


@pytest.mark.parametrize('mm,byte', [(0, 0x00), (7, 0x07), (-1, 0xFF), (-7, 0xF9),
                                     (127, 0x7F), (-128, 0x80)])
def test_offset_twos_complement(mm, byte):
    assert encode_offset(mm) == byte
    assert decode_offset(byte) == mm


def test_offset_out_of_range():
    with pytest.raises(ValueError):
        encode_offset(128)


def test_offset_calibration_at_50_mm_removes_the_bias():
    emu = EmulatedVL6180X(distance_mm=50.0, bias_mm=7.0, noise_mm=0.8, seed=3)
    emu.regs[reg.SYSRANGE__PART_TO_PART_RANGE_OFFSET] = encode_offset(20)   # a stale offset
    dev = VL6180X(emu)
    dev.init()
    off = dev.calibrate_offset(50.0, n=20)
    assert off == -7
    assert emu.regs[reg.SYSRANGE__PART_TO_PART_RANGE_OFFSET] == 0xF9
    assert dev.read_offset_mm() == -7
    mean = sum(dev.read_range_mm() for _ in range(40)) / 40
    assert abs(mean - 50.0) < 0.6


def test_offset_calibration_needs_ten_readings():
    with pytest.raises(ValueError):
        VL6180X(EmulatedVL6180X()).calibrate_offset(50.0, n=9)


def test_offset_calibration_command_over_a_t7(monkeypatch, capsys):
    from fakes import fake_ljm

    from inflasense_bringup import cli
    t7 = fake_ljm.FakeT7()
    emu = EmulatedVL6180X(distance_mm=50.0, bias_mm=-4.0, noise_mm=0.5, seed=2)
    t7.attach_i2c(emu, sda=8, scl=9)
    fake_ljm.install(monkeypatch, t7)
    assert cli.main(['tof', 'calibrate-offset', '--samples', '30']) == 0
    out = capsys.readouterr().out
    assert 'range_offset_mm: 4\n' in out and 'write_range_offset: true' in out
    assert emu.regs[reg.SYSRANGE__PART_TO_PART_RANGE_OFFSET] == 4
    emu.noise_mm = 0.0
    assert cli.main(['tof', 'read', '-n', '3']) == 0
    assert capsys.readouterr().out.splitlines() == ['50 mm'] * 3


def test_command_without_device_fails_in_one_line(monkeypatch, capsys):
    from fakes import fake_ljm

    from inflasense_bringup import cli
    t7 = fake_ljm.FakeT7()
    t7.unplug()
    fake_ljm.install(monkeypatch, t7)
    assert cli.main(['tof', 'read']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('inflasense tof: error: cannot open LabJack T7')
