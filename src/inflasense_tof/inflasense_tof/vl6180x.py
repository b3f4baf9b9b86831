"""VL6180X time-of-flight ranging sensor: register map and single-shot driver (no ROS).

The driver talks to anything with ``read(register, length) -> bytes`` and
``write(register, data)`` over the sensor's 16-bit register addresses (sent big-endian on the
wire by the transport, see :mod:`inflasense_labjack.t7`). It follows the VL6180X datasheet
(DocID026171) and application note AN4545 [S]: MODEL_ID check, the mandatory
private settings only after a fresh reset, the recommended settings, single-shot ranging with
the interrupt status polled and cleared after every read, and the part-to-part offset
calibration at 50 mm.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from inflasense_common.errors import BusError, InflasenseError
from inflasense_labjack.t7 import LabJackI2cBus, load_ljm, open_t7

from .backends import RangeReading
from .transports import SmbusI2cBus

I2C_ADDRESS = 0x29  # 7-bit default address [S]
MODEL_ID = 0xB4     # IDENTIFICATION__MODEL_ID reads this [S]

# Register map (datasheet section 6) used here.
IDENTIFICATION__MODEL_ID = 0x000
SYSTEM__MODE_GPIO1 = 0x011
SYSTEM__INTERRUPT_CONFIG_GPIO = 0x014
SYSTEM__INTERRUPT_CLEAR = 0x015
SYSTEM__FRESH_OUT_OF_RESET = 0x016
SYSRANGE__START = 0x018
SYSRANGE__INTERMEASUREMENT_PERIOD = 0x01B
SYSRANGE__MAX_CONVERGENCE_TIME = 0x01C
SYSRANGE__PART_TO_PART_RANGE_OFFSET = 0x024
SYSRANGE__VHV_RECALIBRATE = 0x02E
SYSRANGE__VHV_REPEAT_RATE = 0x031
SYSALS__INTERMEASUREMENT_PERIOD = 0x03E
SYSALS__ANALOGUE_GAIN = 0x03F
SYSALS__INTEGRATION_PERIOD = 0x040
RESULT__RANGE_STATUS = 0x04D
RESULT__INTERRUPT_STATUS_GPIO = 0x04F
RESULT__RANGE_VAL = 0x062
READOUT__AVERAGING_SAMPLE_PERIOD = 0x10A

#: AN4545 mandatory private settings, written once after every fresh reset [S].
MANDATORY_SETTINGS: tuple[tuple[int, int], ...] = (
    (0x0207, 0x01), (0x0208, 0x01), (0x0096, 0x00), (0x0097, 0xFD), (0x00E3, 0x00),
    (0x00E4, 0x04), (0x00E5, 0x02), (0x00E6, 0x01), (0x00E7, 0x03), (0x00F5, 0x02),
    (0x00D9, 0x05), (0x00DB, 0xCE), (0x00DC, 0x03), (0x00DD, 0xF8), (0x009F, 0x00),
    (0x00A3, 0x3C), (0x00B7, 0x00), (0x00BB, 0x3C), (0x00B2, 0x09), (0x00CA, 0x09),
    (0x0198, 0x01), (0x01B0, 0x17), (0x01AD, 0x00), (0x00FF, 0x05), (0x0100, 0x05),
    (0x0199, 0x05), (0x01A6, 0x1B), (0x01AC, 0x3E), (0x01A7, 0x1F), (0x0030, 0x00),
)
#: AN4545 recommended public settings [S].
RECOMMENDED_SETTINGS: tuple[tuple[int, int], ...] = (
    (SYSTEM__MODE_GPIO1, 0x10),                # GPIO1 = interrupt output, active low
    (READOUT__AVERAGING_SAMPLE_PERIOD, 0x30),  # 48 x 64.5 us averaging (noise vs time)
    (SYSALS__ANALOGUE_GAIN, 0x46),             # ALS gain 1.0
    (SYSRANGE__VHV_REPEAT_RATE, 0xFF),         # temperature recalibration every 255 ranges
    (SYSALS__INTEGRATION_PERIOD, 0x63),        # ALS 100 ms
    (SYSRANGE__VHV_RECALIBRATE, 0x01),         # one VHV calibration now
)
#: AN4545 optional settings [S]: continuous-mode periods and 'new sample ready' interrupts.
OPTIONAL_SETTINGS: tuple[tuple[int, int], ...] = (
    (SYSRANGE__INTERMEASUREMENT_PERIOD, 0x09),
    (SYSALS__INTERMEASUREMENT_PERIOD, 0x31),
    (SYSTEM__INTERRUPT_CONFIG_GPIO, 0x24),
)

#: Range status codes (bits 7:4 of RESULT__RANGE_STATUS) [S].
RANGE_STATUS = {
    0: 'no error', 1: 'VCSEL continuity test', 2: 'VCSEL watchdog test',
    3: 'VCSEL watchdog', 4: 'PLL1 lock', 5: 'PLL2 lock', 6: 'early convergence estimate',
    7: 'max convergence (no target)', 8: 'no target ignore', 9: 'not used', 10: 'not used',
    11: 'max signal to noise ratio', 12: 'raw ranging algo underflow',
    13: 'raw ranging algo overflow', 14: 'ranging algo underflow', 15: 'ranging algo overflow',
}
#: Status codes meaning the target is nearer than measurable (REP 117: -inf).
UNDERFLOW_STATUS = frozenset({12, 14})
#: Status codes meaning no target within range (REP 117: +inf).
NO_TARGET_STATUS = frozenset({6, 7, 8, 11, 13, 15})

#: RESULT__INTERRUPT_STATUS_GPIO bits 2:0 read 4 when a new range sample is ready [S].
_NEW_SAMPLE_READY = 4
#: SYSTEM__INTERRUPT_CLEAR: clear range, ALS and error interrupts [S].
_CLEAR_ALL = 0x07


class Bus(Protocol):
    """Register access to one VL6180X (16-bit register addresses)."""

    def read(self, register: int, length: int) -> bytes: ...

    def write(self, register: int, data: bytes) -> None: ...


class Vl6180xError(InflasenseError):
    """Root error of the VL6180X driver and its transports."""


class WrongDeviceError(Vl6180xError):
    """IDENTIFICATION__MODEL_ID did not read 0xB4."""

    def __init__(self, model_id: int) -> None:
        super().__init__(f'VL6180X IDENTIFICATION__MODEL_ID (0x000) reads 0x{model_id:02X}, '
                         f'expected 0x{MODEL_ID:02X}: wrong device at this address?')
        self.model_id = model_id


class Vl6180xTimeoutError(Vl6180xError):
    """A register never reached the expected value within the timeout."""

    def __init__(self, register: int, name: str, expected: str, timeout_s: float) -> None:
        super().__init__(f'VL6180X {name} (0x{register:03X}) did not {expected} within '
                         f'{timeout_s * 1e3:.0f} ms')
        self.register = register


class RangeStatusError(Vl6180xError):
    """The range status (bits 7:4 of 0x04D) was not 0; ``status`` holds the code."""

    def __init__(self, status: int, raw_mm: int) -> None:
        super().__init__(f'VL6180X range status {status} '
                         f'({RANGE_STATUS.get(status, "unknown")}), raw value {raw_mm} mm')
        self.status = status
        self.raw_mm = raw_mm


def encode_offset(offset_mm: int) -> int:
    """SYSRANGE__PART_TO_PART_RANGE_OFFSET byte (two's complement, -128..127 mm)."""
    if not -128 <= offset_mm <= 127:
        raise ValueError(f'range offset {offset_mm} mm outside -128..127')
    return offset_mm & 0xFF


def decode_offset(value: int) -> int:
    """Signed mm from the offset register byte."""
    return value - 256 if value & 0x80 else value


class VL6180X:
    """Single-shot VL6180X driver over a register ``bus``.

    Args:
        bus: register access (see :class:`Bus`).
        timeout_s: limit for each wait (device ready, new sample ready).
        poll_s: pause between polls of a status register.
        clock, sleep: injectable for tests.
    """

    def __init__(self, bus: Bus, *, timeout_s: float = 0.1, poll_s: float = 0.0005,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.bus = bus
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self._clock = clock
        self._sleep = sleep

    def read_u8(self, register: int) -> int:
        return self.bus.read(register, 1)[0]

    def write_u8(self, register: int, value: int) -> None:
        self.bus.write(register, bytes([value & 0xFF]))

    def init(self) -> bool:
        """Check the model, load the settings if the sensor is fresh out of reset.

        Returns:
            True if the settings were written (the sensor had been reset), False if it was
            already configured (settings survive until the next reset, so none is rewritten).

        Raises:
            WrongDeviceError: MODEL_ID is not 0xB4.
        """
        model = self.read_u8(IDENTIFICATION__MODEL_ID)
        if model != MODEL_ID:
            raise WrongDeviceError(model)
        if not self.read_u8(SYSTEM__FRESH_OUT_OF_RESET) & 0x01:
            return False
        for reg, val in MANDATORY_SETTINGS + RECOMMENDED_SETTINGS + OPTIONAL_SETTINGS:
            self.write_u8(reg, val)
        self.write_u8(SYSTEM__FRESH_OUT_OF_RESET, 0x00)
        return True

    def _wait(self, register: int, name: str, expected: str,
              pred: Callable[[int], bool]) -> int:
        deadline = self._clock() + self.timeout_s
        while True:
            v = self.read_u8(register)
            if pred(v):
                return v
            if self._clock() > deadline:
                raise Vl6180xTimeoutError(register, name, expected, self.timeout_s)
            self._sleep(self.poll_s)

    def measure(self) -> tuple[int, int]:
        """One single-shot range measurement.

        Returns:
            ``(range_mm, status)``: the raw RESULT__RANGE_VAL and the range status code.

        Raises:
            Vl6180xTimeoutError: the device never got ready or never raised its interrupt
                (the interrupt is cleared all the same, so the next shot starts clean).
        """
        self._wait(RESULT__RANGE_STATUS, 'RESULT__RANGE_STATUS', 'report device ready (bit 0)',
                   lambda v: bool(v & 0x01))
        self.write_u8(SYSRANGE__START, 0x01)
        try:
            self._wait(RESULT__INTERRUPT_STATUS_GPIO, 'RESULT__INTERRUPT_STATUS_GPIO',
                       'signal a new range sample ((v & 7) == 4)',
                       lambda v: (v & 0x07) == _NEW_SAMPLE_READY)
        except Vl6180xTimeoutError:
            self.write_u8(SYSTEM__INTERRUPT_CLEAR, _CLEAR_ALL)
            raise
        range_mm = self.read_u8(RESULT__RANGE_VAL)
        status = self.read_u8(RESULT__RANGE_STATUS) >> 4
        self.write_u8(SYSTEM__INTERRUPT_CLEAR, _CLEAR_ALL)
        return range_mm, status

    def read_range_mm(self) -> int:
        """Range (mm) of one single shot.

        Raises:
            RangeStatusError: the range status is not 0 (attribute ``status``).
            Vl6180xTimeoutError: see :meth:`measure`.
        """
        range_mm, status = self.measure()
        if status != 0:
            raise RangeStatusError(status, range_mm)
        return range_mm

    def write_max_convergence_ms(self, ms: int) -> None:
        """SYSRANGE__MAX_CONVERGENCE_TIME (0x01C): 1..63 ms; shorter is faster and noisier."""
        if not 1 <= ms <= 63:
            raise ValueError(f'max convergence time {ms} ms outside 1..63')
        self.write_u8(SYSRANGE__MAX_CONVERGENCE_TIME, ms)

    def read_offset_mm(self) -> int:
        return decode_offset(self.read_u8(SYSRANGE__PART_TO_PART_RANGE_OFFSET))

    def write_offset_mm(self, offset_mm: int) -> None:
        self.write_u8(SYSRANGE__PART_TO_PART_RANGE_OFFSET, encode_offset(offset_mm))

    def calibrate_offset(self, target_mm: float = 50.0, n: int = 10,
                         max_failures: int = 10) -> int:
        """AN4545 offset calibration: a target at ``target_mm``, ``n`` >= 10 readings.

        The offset register is zeroed first, so the readings are uncorrected; the new offset
        ``round(target - mean)`` is written to SYSRANGE__PART_TO_PART_RANGE_OFFSET (0x024).

        Returns:
            The offset written (mm).

        Raises:
            ValueError: fewer than 10 readings asked for.
            Vl6180xError: more than ``max_failures`` readings failed.
        """
        if n < 10:
            raise ValueError(f'offset calibration needs >= 10 readings, got {n}')
        self.write_offset_mm(0)
        values: list[int] = []
        failures = 0
        while len(values) < n:
            try:
                values.append(self.read_range_mm())
            except RangeStatusError as exc:
                failures += 1
                if failures > max_failures:
                    raise Vl6180xError(f'offset calibration: {failures} readings failed; is '
                                       f'the target at {target_mm} mm in front of the sensor?'
                                       ) from exc
        offset = int(round(target_mm - sum(values) / len(values)))
        self.write_offset_mm(offset)
        return offset


class ReconnectingSensor:
    """A VL6180X that survives unplugging: the shared logic of the LabJack and i2c-dev backends.

    ``open_bus()`` builds a fresh transport (raising :class:`BusError` while the device is
    absent); the sensor is (re)initialised on every connect, so a power-cycled VL6180X gets its
    settings again (it reads fresh-out-of-reset). While disconnected, :meth:`read` returns None
    and retries with exponential backoff; ``status()`` says what went wrong. The last error
    stays in ``status()`` until the sensor answers a shot again: a reconnect alone does not clear
    it, so a fault that recurs after every re-initialisation (an interrupt that never rises)
    reads as that fault at any moment, not only between a timeout and the next reconnect.

    Args:
        open_bus: builds the transport.
        device: a name for status and messages.
        io_timeout_s: limit of each register wait of one shot.
        offset_mm: written to the offset register after each connect, unless None.
        max_convergence_ms: written to SYSRANGE__MAX_CONVERGENCE_TIME after each connect,
            unless None.
        backoff_s: (first, max) retry delay while disconnected.
    """

    #: consecutive shots without an interrupt before the sensor is re-initialised
    TIMEOUTS_BEFORE_REINIT = 3

    def __init__(self, open_bus: Callable[[], Bus], device: str, *, io_timeout_s: float = 0.1,
                 offset_mm: int | None = None, max_convergence_ms: int | None = None,
                 backoff_s: tuple[float, float] = (0.25, 5.0),
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self._open_bus = open_bus
        self.device = device
        self._io_timeout_s = io_timeout_s
        self._offset_mm = offset_mm
        self._max_convergence_ms = max_convergence_ms
        self._backoff = backoff_s
        self._delay = backoff_s[0]
        self._clock = clock
        self._sleep = sleep
        self._bus: Bus | None = None
        self._dev: VL6180X | None = None
        self._next_try = 0.0
        self._timeouts_in_row = 0
        self.counts = {'readings': 0, 'status_errors': 0, 'timeouts': 0, 'bus_errors': 0,
                       'connects': 0, 'inits_after_reset': 0}
        self.last_error = ''
        self.last_status = -1

    @property
    def connected(self) -> bool:
        return self._dev is not None

    def connect(self) -> bool:
        """Try once to open and initialise the sensor; False (and a retry later) if it fails."""
        try:
            bus = self._open_bus()
        except BusError as exc:
            return self._failed(exc)
        dev = VL6180X(bus, timeout_s=self._io_timeout_s, clock=self._clock, sleep=self._sleep)
        try:
            if dev.init():
                self.counts['inits_after_reset'] += 1
            if self._offset_mm is not None:
                dev.write_offset_mm(self._offset_mm)
            if self._max_convergence_ms is not None:
                dev.write_max_convergence_ms(self._max_convergence_ms)
        except Vl6180xError as exc:
            self._close_bus(bus)
            return self._failed(exc)
        self._bus, self._dev = bus, dev
        self._delay = self._backoff[0]
        self._timeouts_in_row = 0
        self.counts['connects'] += 1
        return True

    def _failed(self, exc: Exception) -> bool:
        self.last_error = str(exc)
        self._next_try = self._clock() + self._delay
        self._delay = min(self._delay * 2.0, self._backoff[1])
        return False

    @staticmethod
    def _close_bus(bus: object) -> None:
        close = getattr(bus, 'close', None)
        if close is not None:
            close()

    def disconnect(self) -> None:
        if self._bus is not None:
            self._close_bus(self._bus)
        self._bus = self._dev = None

    def read(self, timeout_s: float) -> tuple[int | None, int, int] | None:
        """One shot: ``(range_mm or None, status, stamp_ns)``, or None (nothing this time).

        Never raises for device faults: they are counted and kept in ``last_error``.
        """
        if self._dev is None:
            wait = self._next_try - self._clock()
            if wait > 0:
                self._sleep(min(wait, timeout_s))
                return None
            if not self.connect():
                return None
        assert self._dev is not None
        t0 = time.time_ns()
        try:
            range_mm, status = self._dev.measure()
        except Vl6180xTimeoutError as exc:
            self.counts['timeouts'] += 1
            self.last_error = str(exc)
            self._timeouts_in_row += 1
            if self._timeouts_in_row >= self.TIMEOUTS_BEFORE_REINIT:
                self.disconnect()      # re-initialise from scratch on the next read
            return None
        except BusError as exc:
            self.counts['bus_errors'] += 1
            self.disconnect()
            self._failed(exc)
            return None
        stamp = (t0 + time.time_ns()) // 2
        self._timeouts_in_row = 0
        self.last_error = ''
        self.last_status = status
        if status != 0:
            self.counts['status_errors'] += 1
            return None, status, stamp
        self.counts['readings'] += 1
        return range_mm, status, stamp

    def status(self) -> dict[str, object]:
        return {'device': self.device, 'connected': self.connected,
                'last_error': self.last_error, 'last_status': self.last_status,
                'last_status_text': RANGE_STATUS.get(self.last_status, ''), **self.counts}


class SensorBackend:
    """The TofBackend methods over a :class:`ReconnectingSensor` in ``self._sensor``."""

    _sensor: ReconnectingSensor

    def open(self) -> None:
        """Try to connect once; a missing device is retried by :meth:`read`, not raised."""
        self._sensor.connect()

    def read(self, timeout_s: float) -> RangeReading | None:
        r = self._sensor.read(timeout_s)
        return None if r is None else RangeReading(*r)

    def close(self) -> None:
        self._sensor.disconnect()

    def status(self) -> dict[str, object]:
        return self._sensor.status()

    def __enter__(self) -> SensorBackend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_bus(backend: str = 'labjack', *, address: int = I2C_ADDRESS, i2c_bus: int | str = 1,
             lj_device: str = 'ANY', lj_connection: str = 'ANY', lj_sda_dio: int = 8,
             lj_scl_dio: int = 9) -> Bus:
    """A transport to one VL6180X: ``labjack`` (a T7's I2C master) or ``i2cdev`` (Linux).

    Raises:
        BusError: the device cannot be opened; LabJackError: LJM is not installed.
    """
    if backend == 'i2cdev':
        return SmbusI2cBus(i2c_bus, address)
    ljm = load_ljm()
    handle = open_t7(ljm, lj_device, lj_connection)
    return LabJackI2cBus(ljm, handle, lj_sda_dio, lj_scl_dio, address=address)
