"""pressure_node backend ``labjack``: the two PWM valves and the pressure sensor on a T7.

Valves: the T7's clock-based PWM out [T-Series datasheet 13.2 DIO extended features]: clock 0
(80 MHz core clock / DIO_EF_CLOCK0_DIVISOR, counting 0..DIO_EF_CLOCK0_ROLL_VALUE-1) sets the
PWM frequency, 80 MHz / divisor / roll; each valve line runs EF index 0 (PWM out) on clock
source 0, high from count 0 until DIOn_EF_CONFIG_A, so duty d gives CONFIG_A = round(d * roll).
The backend allows DIO0 and DIO2-DIO5 (FIO0, FIO2-FIO5) for PWM out (see :data:`PWM_DIOS`).
Clock and EF settings change only while the clock / the line's EF is disabled ("Must be
disabled during configuration." [Modbus map, DIO_EF_CLOCK0_ENABLE, DIO#_EF_ENABLE]); CONFIG_A
may change while running. Clock 0 is 32-bit and excludes CLOCK1, CLOCK2 and the counters on
CIO0/CIO1 [T7 datasheet 13.1.1 EF Clock Source].

Sensor: one analog input in volts, mapped linearly to absolute pressure:
``p_abs = lj_sensor_offset_pa + lj_sensor_gain_pa_per_v * V``. A reading at the AIN range limit
is a saturated (or disconnected) sensor and is reported as None.

Safe state (inlet closed, outlet venting) is written on connect, on :meth:`safe_state` and on
:meth:`close`. If the T7 disappears, reads and writes return None / do nothing and the backend
reconnects with backoff in a thread of its own (opening a T7 can take seconds, and the
100 Hz loop calling this backend must not wait for it); the first thing written after a
reconnect is the safe state.
"""
from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

from inflasense_common.errors import BusError, ConfigError
from inflasense_labjack.t7 import dio_number, load_ljm, open_t7

#: T7 core clock feeding the DIO-EF clocks: "Clock#Frequency = CoreFrequency /
#: DIO_EF_CLOCK#_DIVISOR ... CoreFrequency is always 80 MHz at this time" [T7 datasheet
#: 13.1.1 EF Clock Source].
CORE_CLOCK_HZ = 80e6
#: DIO_EF_CLOCK0_DIVISOR: "Divides the core clock. Valid options: 1,2,4,8,16,32,64,256."
#: [Modbus map, DIO_EF_CLOCK0_DIVISOR (44901)]
DIVISORS = (1, 2, 4, 8, 16, 32, 64, 256)
#: DIO_EF_CLOCK0_ROLL_VALUE is 32-bit: the clock counts to roll-1 and wraps to 0 (0 would mean
#: 2**32) [Modbus map, DIO_EF_CLOCK0_ROLL_VALUE (44904)]; f_PWM = CORE_CLOCK_HZ / divisor / roll.
ROLL_LIMIT = 2 ** 32
#: DIO lines this backend allows for PWM out (EF index 0): the project's conservative choice,
#: FIO0 and FIO2-FIO5. The authority is the DIO-EF reference table of T-Series datasheet 13.2
#: (https://support.labjack.com/docs/13-2-dio-extended-features-t-series-datasheet); FIO1 is
#: excluded because its PWM-out capability could not be confirmed from that table.
PWM_DIOS = frozenset({0, 2, 3, 4, 5})
#: DIOn_EF_INDEX of PWM out ("DIO_EF PWM mode is index 0") and DIOn_EF_CLOCK_SOURCE of clock 0
#: [LabJack example dio_ef_config_pwm.py; Modbus map, DIO#_EF_INDEX (44100),
#: DIO#_EF_CLOCK_SOURCE (44200, formerly DIO#_EF_OPTIONS)].
EF_INDEX_PWM_OUT = 0
EF_CLOCK_SOURCE_CLOCK0 = 0
#: Readings within this fraction of the AIN range are taken as saturated.
SATURATION_FRACTION = 0.99


def pwm_clock(frequency_hz: float) -> tuple[int, int]:
    """(divisor, roll value) of clock 0 for ``frequency_hz``: the smallest divisor whose roll
    fits clock 0's 32 bits, so the duty resolution is as fine as the clock allows."""
    if frequency_hz <= 0:
        raise ValueError(f'PWM frequency must be > 0, got {frequency_hz}')
    for div in DIVISORS:
        roll = int(round(CORE_CLOCK_HZ / div / frequency_hz))
        if roll < ROLL_LIMIT:
            if roll < 2:
                raise ValueError(f'PWM frequency {frequency_hz} Hz too high for the T7')
            return div, roll
    raise ValueError(f'PWM frequency {frequency_hz} Hz too low for the T7')


def duty_to_config_a(duty: float, roll: int) -> int:
    """DIOn_EF_CONFIG_A for a duty in 0..1 (clamped): the high time in clock counts.

    The line is high from count 0 and goes low "when the clocks count matches this value"
    [LabJack example dio_ef_config_pwm.py], so CONFIG_A = round(d * roll).
    """
    d = 0.0 if duty != duty else min(1.0, max(0.0, float(duty)))   # NaN -> closed
    return int(round(d * roll))


def volts_to_pa(volts: float, offset_pa: float, gain_pa_per_v: float) -> float:
    """Absolute pressure (Pa) of a sensor voltage through the linear map."""
    return offset_pa + gain_pa_per_v * volts


class LabJackPressure:
    """Valve PWM and pressure sensor on one T7 (fields of ``PressureConfig``; see README)."""

    def __init__(self, cfg: Any = None, *, backoff_s: tuple[float, float] = (0.25, 5.0)) -> None:
        g = lambda name, default: getattr(cfg, name, default)  # noqa: E731
        self.identifier = str(g('lj_device', 'ANY'))
        self.connection = str(g('lj_connection', 'ANY'))
        try:
            self.inlet = dio_number(g('lj_inlet_dio', 'FIO0'))
            self.outlet = dio_number(g('lj_outlet_dio', 'FIO2'))
        except ValueError as exc:
            raise ConfigError(f'lj_inlet_dio/lj_outlet_dio: {exc}') from None
        for name, dio in (('lj_inlet_dio', self.inlet), ('lj_outlet_dio', self.outlet)):
            if dio not in PWM_DIOS:
                raise ConfigError(f'parameter {name!r}: DIO{dio} is not a PWM-out line of '
                                  'this backend (use FIO0, FIO2, FIO3, FIO4 or FIO5)')
        if self.inlet == self.outlet:
            raise ConfigError('lj_inlet_dio and lj_outlet_dio must be different lines')
        ain = str(g('lj_sensor_ain', 'AIN0')).upper()
        if not (ain.startswith('AIN') and ain[3:].isdigit()):
            raise ConfigError(f"parameter 'lj_sensor_ain' must be like 'AIN0', got {ain!r}")
        self.ain = ain
        self.offset_pa = float(g('lj_sensor_offset_pa', 0.0))
        self.gain_pa_per_v = float(g('lj_sensor_gain_pa_per_v', 1.0))
        self.range_v = float(g('lj_sensor_range_v', 10.0))
        try:
            self.divisor, self.roll = pwm_clock(1.0 / float(g('pwm_period_s', 0.01)))
        except ValueError as exc:
            raise ConfigError(f"parameter 'pwm_period_s': {exc}") from None
        self._backoff = backoff_s
        self._delay = backoff_s[0]
        self._next_try = 0.0
        self._ljm: Any = None
        self._h: int | None = None
        # one LJM call at a time on this handle; re-entrant because pressure_node calls
        # safe_state() from its signal handler, which may run on the main thread while that
        # thread is inside a read holding the lock (a plain Lock deadlocks the shutdown)
        self._lock = threading.RLock()
        self._reconnect: threading.Thread | None = None
        self.duty = (0.0, 1.0)
        self.counts = {'connects': 0, 'errors': 0, 'saturated': 0, 'writes': 0}
        self.last_error = ''
        self.last_volts = float('nan')

    # --- connection ---
    def open(self) -> None:
        """Load LJM (raises LabJackError when it is not installed) and try to connect once."""
        self._ljm = load_ljm()
        with self._lock:
            self._connect()

    def _connect(self) -> bool:
        ljm = self._ljm
        try:
            h = open_t7(ljm, self.identifier, self.connection)
        except BusError as exc:
            return self._lost(str(exc))
        try:
            ch = int(self.ain[3:])
            ljm.eWriteNames(h, 2, [f'AIN{ch}_RANGE', f'AIN{ch}_NEGATIVE_CH'],
                            [self.range_v, 199])             # 199: single-ended (GND)
            ljm.eWriteName(h, 'DIO_EF_CLOCK0_ENABLE', 0)
            ljm.eWriteNames(h, 2, ['DIO_EF_CLOCK0_DIVISOR', 'DIO_EF_CLOCK0_ROLL_VALUE'],
                            [self.divisor, self.roll])
            ljm.eWriteName(h, 'DIO_EF_CLOCK0_ENABLE', 1)
            for dio, duty in ((self.inlet, 0.0), (self.outlet, 1.0)):   # safe state first
                ljm.eWriteName(h, f'DIO{dio}_EF_ENABLE', 0)
                # PWM out on clock 0, written explicitly: DIO#_EF_CLOCK_SOURCE has no listed
                # default [Modbus map (44200); LabJack example dio_ef_config_pwm.py writes it]
                ljm.eWriteNames(h, 3, [f'DIO{dio}_EF_INDEX', f'DIO{dio}_EF_CLOCK_SOURCE',
                                       f'DIO{dio}_EF_CONFIG_A'],
                                [EF_INDEX_PWM_OUT, EF_CLOCK_SOURCE_CLOCK0,
                                 duty_to_config_a(duty, self.roll)])
                ljm.eWriteName(h, f'DIO{dio}_EF_ENABLE', 1)
        except ljm.LJMError as exc:
            with contextlib.suppress(Exception):
                ljm.close(h)
            return self._lost(f'T7 configuration failed: {exc}')
        self._h = h
        self.duty = (0.0, 1.0)
        self._delay = self._backoff[0]
        self.counts['connects'] += 1
        return True

    def _lost(self, why: str) -> bool:
        if self._h is not None:
            with contextlib.suppress(Exception):
                self._ljm.close(self._h)
        self._h = None
        self.counts['errors'] += 1
        self.last_error = why
        self._next_try = time.monotonic() + self._delay
        self._delay = min(2.0 * self._delay, self._backoff[1])
        return False

    def _ready(self) -> bool:
        """Connected now; if not, a reconnect is started in the background (never waited for)."""
        if self._h is not None:
            return True
        if self._ljm is None or time.monotonic() < self._next_try:
            return False
        if self._reconnect is None or not self._reconnect.is_alive():
            self._reconnect = threading.Thread(target=self._reconnect_once,
                                               name='labjack-reconnect', daemon=True)
            self._reconnect.start()
        return False

    def _reconnect_once(self) -> None:
        with self._lock:
            if self._h is None:
                self._connect()

    @property
    def connected(self) -> bool:
        return self._h is not None

    # --- PressureBackend ---
    def read_pressure_pa(self, at_ns: int | None = None) -> float | None:
        if not self._ready():
            return None
        try:
            with self._lock:
                v = float(self._ljm.eReadName(self._h, self.ain))
        except self._ljm.LJMError as exc:
            self._lost(f'reading {self.ain} failed: {exc}')
            return None
        self.last_volts = v
        if abs(v) >= SATURATION_FRACTION * self.range_v:
            self.counts['saturated'] += 1
            self.last_error = (f'{self.ain} at {v:.3f} V, the limit of its +-{self.range_v} V '
                               'range: sensor saturated or disconnected')
            return None
        self.last_error = ''    # a good reading, not a reconnect, is what clears a fault
        return volts_to_pa(v, self.offset_pa, self.gain_pa_per_v)

    def write_duty(self, inlet: float, outlet: float) -> None:
        if not self._ready():
            return
        self._write((inlet, outlet))

    def _write(self, duty: tuple[float, float]) -> bool:
        a = [duty_to_config_a(d, self.roll) for d in duty]
        try:
            with self._lock:
                self._ljm.eWriteNames(self._h, 2, [f'DIO{self.inlet}_EF_CONFIG_A',
                                                   f'DIO{self.outlet}_EF_CONFIG_A'], a)
        except self._ljm.LJMError as exc:
            self._lost(f'writing the valve duty failed: {exc}')
            return False
        self.duty = (a[0] / self.roll, a[1] / self.roll)
        self.counts['writes'] += 1
        return True

    def safe_state(self) -> None:
        """Inlet closed, outlet open. Best effort: a T7 that is gone cannot be commanded (it
        gets the safe state first thing when it comes back)."""
        if self._h is not None:
            self._write((0.0, 1.0))

    def close(self) -> None:
        self.safe_state()
        if self._reconnect is not None:
            self._reconnect.join(5.0)
        self.safe_state()                      # a reconnect may have finished meanwhile
        with self._lock:
            if self._h is not None:
                with contextlib.suppress(Exception):
                    self._ljm.close(self._h)
            self._h = None

    def status(self) -> dict[str, object]:
        return {'device': f'T7 {self.identifier}', 'connected': self.connected,
                'inlet_line': f'DIO{self.inlet}', 'outlet_line': f'DIO{self.outlet}',
                'pwm_hz': CORE_CLOCK_HZ / self.divisor / self.roll, 'pwm_roll': self.roll,
                'duty_inlet': round(self.duty[0], 6), 'duty_outlet': round(self.duty[1], 6),
                'sensor': self.ain, 'sensor_v': self.last_volts, 'last_error': self.last_error,
                **self.counts}

    def __enter__(self) -> LabJackPressure:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
