"""tof_node: VL6180X single shots published as sensor_msgs/Range on /tof/range.

The backend (``sim``, ``labjack``, ``i2cdev``) is read in a thread of the node's own, so no
callback ever waits on the sensor. Readings follow REP 117: a valid result is the raw range in
metres; an underflow is -inf; an overflow, no convergence or too low a signal is +inf (no target
within range); other status codes (system errors) are not published but counted, with every
status, in /diagnostics. With ``backend: sim`` the node subscribes /sim/state and feeds it to
the sim backend.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sensor_msgs.msg import Range

from inflasense_common.backend import create_backend
from inflasense_common.contract import FRAME_TOF, qos
from inflasense_common.diagnostics import ERROR, OK, WARN, Diagnostics
from inflasense_common.driver import DriverReadLoop
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import LockstepReporter
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import fill_stamp

from .backends import BACKENDS, RangeReading

UNDERFLOW = (12, 14)                 # [S] VL6180X range status codes
NO_TARGET = (7, 11, 13, 15)          # max convergence, SNR, raw/range overflow
INFRARED = 1                         # sensor_msgs/Range.INFRARED


@dataclass(frozen=True)
class TofConfig:
    """Parameters of tof_node."""

    backend: str = field(default='sim', metadata={'description': 'sim | labjack | i2cdev'})
    rate_hz: float = field(default=50.0, metadata={
        'description': 'single shots requested per second (10-50 Hz)'})
    frame_id: str = field(default=FRAME_TOF, metadata={'description': 'frame of the Range'})
    field_of_view_rad: float = field(default=0.44, metadata={
        'description': 'emitter cone, full angle (rad) [S: VL6180X ~25 deg]'})
    min_range_m: float = field(default=0.0, metadata={'description': 'Range.min_range (m)'})
    max_range_m: float = field(default=0.2, metadata={
        'description': 'Range.max_range (m) [S: overflow ~200 mm]'})
    max_convergence_ms: float = field(default=49.0, metadata={
        'description': 'SYSRANGE__MAX_CONVERGENCE_TIME (ms)'})
    seed: int = field(default=0, metadata={'description': 'sim backend: noise seed'})
    lj_device: str = field(default='ANY', metadata={
        'description': 'labjack: LJM identifier (serial, IP or ANY)'})
    lj_connection: str = field(default='ANY', metadata={
        'description': 'labjack: ANY | USB | ETHERNET'})
    lj_sda_dio: int = field(default=8, metadata={'description': 'labjack: SDA DIO (8 = EIO0)'})
    lj_scl_dio: int = field(default=9, metadata={'description': 'labjack: SCL DIO (9 = EIO1)'})
    lj_i2c_throttle: int = field(default=65516, metadata={
        'description': 'labjack: I2C_SPEED_THROTTLE 0..65535 (65516 ~ 100 kHz, 0 ~ 450 kHz)'})
    i2c_bus: int = field(default=1, metadata={'description': 'i2cdev: bus number (/dev/i2c-N)'})
    i2c_address: int = field(default=0x29, metadata={'description': 'VL6180X I2C address'})
    range_offset_mm: int = field(default=0, metadata={
        'description': 'part-to-part offset written to 0x024 if write_range_offset'})
    write_range_offset: bool = field(default=False, metadata={
        'description': 'write range_offset_mm to the sensor at start'})
    io_timeout_s: float = field(default=0.1, metadata={
        'description': 'limit of one interrupt poll (s)'})

    def validate(self) -> None:
        BACKENDS.check(self.backend)
        check(0.0 < self.rate_hz <= 100.0, 'rate_hz', 'in (0, 100]', self.rate_hz)
        check(0.0 < self.field_of_view_rad < math.pi, 'field_of_view_rad', 'in (0, pi)',
              self.field_of_view_rad)
        check(0.0 <= self.min_range_m < self.max_range_m, 'max_range_m', '> min_range_m >= 0',
              self.max_range_m)
        check(1.0 <= self.max_convergence_ms <= 63.0, 'max_convergence_ms', 'in [1, 63]',
              self.max_convergence_ms)


def range_value(reading: RangeReading) -> float | None:
    """The Range.range of a reading (m, REP 117 infinities), or None if not to be published."""
    if reading.status == 0 and reading.range_mm is not None:
        return reading.range_mm / 1000.0
    if reading.status in UNDERFLOW:
        return -math.inf
    if reading.status in NO_TARGET:
        return math.inf
    return None


def range_msg(reading: RangeReading, cfg: TofConfig) -> Any:
    """sensor_msgs/Range of a reading (None for a status that is not a range at all)."""
    value = range_value(reading)
    if value is None:
        return None
    msg = Range(radiation_type=INFRARED, field_of_view=float(cfg.field_of_view_rad),
                min_range=float(cfg.min_range_m), max_range=float(cfg.max_range_m),
                range=float(value))
    fill_stamp(msg.header.stamp, reading.stamp_ns)
    msg.header.frame_id = cfg.frame_id
    return msg


class TofNode(GraphNode):
    """Reads the backend in its own thread and publishes /tof/range."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tof_node', **kwargs)
        self.cfg = declare_config(self, TofConfig)
        self.backend = create_backend(self, BACKENDS, self.cfg, on_bad_state=self._bad_state)
        # lockstep: the plant may run this far ahead of the last state measured
        self.lockstep = LockstepReporter(self, state_lead_s=0.1,
                                         sim_state=self.cfg.backend == 'sim')
        pub = self.create_publisher(Range, '/tof/range', qos('/tof/range'))
        self._status_counts: dict[int, int] = {}
        self._reader = DriverReadLoop(self, self.backend, pub, self._to_msg, name='tof_read',
                                      period_s=1.0 / self.cfg.rate_hz,
                                      lockstep=self.lockstep)
        self.backend.open()
        self._diag = Diagnostics(self, self._diagnostics, hardware_id=self.cfg.backend)
        self.lockstep.join()
        self._reader.start()

    def _bad_state(self, reason: str) -> None:
        self._reader.report(reason)

    def _to_msg(self, reading: RangeReading) -> Any | None:
        self._status_counts[reading.status] = self._status_counts.get(reading.status, 0) + 1
        return range_msg(reading, self.cfg)

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        rate, values = self._reader.values(
            status_counts=dict(sorted(self._status_counts.items())))
        if rate <= 0.0:
            # ERROR while the sensor or the reading thread reports a fault (values carry both)
            return ERROR if values.get('last_error') else WARN, 'no readings', values
        valid = self._status_counts.get(0, 0)
        total = sum(self._status_counts.values())
        if total and valid < total:
            return WARN, f'{total - valid} of {total} readings out of range', values
        return OK, 'ok', values

    def close(self) -> None:
        self._reader.stop()


def main(args: list[str] | None = None) -> int:
    return run_node(TofNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
