"""Pressure-loop backends: the pressure sensor and the two PWM valves.

Every backend implements :class:`PressureBackend`; none takes a Node or logs through ROS.
"""
from __future__ import annotations

from typing import Protocol

from inflasense_common.backend import BackendRegistry

#: backend name -> 'module:Class' (imported only when chosen); ``sim`` and other plugins
#: register under the entry-point group ``inflasense.backends.pressure``
BACKENDS = BackendRegistry('pressure', {
    'labjack': 'inflasense_pressure.backends.labjack:LabJackPressure',
})


class PressureBackend(Protocol):
    def open(self) -> None: ...

    def read_pressure_pa(self, at_ns: int | None = None) -> float | None:
        """Absolute pressure (Pa) now, or None if the sensor cannot be read.

        ``at_ns``: on sim time, the sim instant of the reading (a simulated sensor measures the
        plant then; a real sensor measures now and ignores it)."""

    def write_duty(self, inlet: float, outlet: float) -> None:
        """Set the PWM duty (0..1) of the inlet and the outlet valve."""

    def safe_state(self) -> None:
        """Inlet closed, outlet open (vent). Must work even when called twice or after errors."""

    def close(self) -> None:
        """Leave the valves in the safe state and release the device."""

    def status(self) -> dict[str, object]: ...
