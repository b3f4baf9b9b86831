"""Simulated pressure sensor and valves: the sensor reads the newest SimState of the feed.

The valves are not driven here: pressure_node publishes the duty on /valves/duty and sim_node
applies it to the plant, exactly as the LabJack would apply it to the real valves. This backend
only remembers the last duty (for status) and models the sensor.

Sensor model [A]: a low-range amplified pressure sensor read by a 16-bit ADC, e.g. a
+-1 kPa differential transducer (Honeywell ABP/TruStability class, total error band ~0.25 %FS):
white noise ``sensor_noise_pa`` (default 1 Pa rms) and quantization ``sensor_quantum_pa``
(default 0.1 Pa). Readings older than the measurement timeout (the sim stopped publishing)
read as None, like a sensor that stopped answering.

On sim time (``use_sim_time``) a reading at instant t is the mean of the states in (t - PWM
period, t], whatever the moment the node gets to run: the same run gives the same readings.

Anti-aliasing: a reading is the mean of the plant states of the last PWM period
(``pwm_period_s``), not one instantaneous state. The pressure has a sawtooth ripple at the PWM
frequency and the 100 Hz control loop samples it at a phase that drifts slowly against the
plant's PWM; instantaneous samples turn the ripple into a slowly wandering bias of a few Pa
(measured offline on the plant: ~1 mm peak to peak of elongation at the 50 mm step, instead of
0.15 mm with period means). A real sensor chain does the same with an RC filter or ADC
averaging over the period.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from inflasense_common.contract import P_ATM_PA
from inflasense_sim.feed import FedBySimState, StateFeed


class SimPressure(FedBySimState):
    """:class:`~inflasense_pressure.backends.PressureBackend` over a :class:`StateFeed`.

    Args:
        cfg: pressure_node's config (sensor_noise_pa, sensor_quantum_pa, measurement_timeout_s,
            seed, pwm_period_s).
        feed: where the node puts every /sim/state.

    A reading with ``at_ns`` (the node on sim time) is the mean of the states of the PWM period
    ending at that instant, and fresh while the newest of them is within the measurement timeout
    of it in sim time; without, the newest states are read and the wall clock decides freshness.
    """

    def __init__(self, cfg: Any, feed: StateFeed) -> None:
        self._feed = feed
        self._noise = float(getattr(cfg, 'sensor_noise_pa', 1.0))
        self._quantum = float(getattr(cfg, 'sensor_quantum_pa', 0.1))
        self._timeout = float(getattr(cfg, 'measurement_timeout_s', 0.1))
        self._rng = np.random.default_rng(int(getattr(cfg, 'seed', 0)))
        self._window_ns = int(float(getattr(cfg, 'pwm_period_s', 0.01)) * 1e9)
        self._samples: deque[tuple[int, float]] = deque(maxlen=64)
        self._seq = 0
        self._t_new = 0.0
        self.duty = (0.0, 1.0)
        self.reads = 0
        self.misses = 0
        self.behind = 0       # sim time: readings taken before the state of their instant came

    def open(self) -> None:
        self._t_new = time.monotonic()

    def ready(self, at_ns: int) -> bool:
        """Sim time: whether the plant's state of instant ``at_ns`` has come (a reading then
        waits for it: /sim/state and /clock are not ordered)."""
        newest = self._feed.newest_ns
        return newest is not None and newest >= at_ns

    def on_state(self, fn: Any) -> None:
        """Call ``fn()`` whenever new states come."""
        self._feed.add_listener(fn)

    def _take_new(self) -> None:
        """Move every state the feed got since the last reading into the sample window (the
        sensor sees the plant continuously)."""
        got = self._feed.wait_since(self._seq, 0.0)
        if got:
            self._seq = got[-1][0]
            self._samples.extend((state.t_ns, state.p_gauge_pa) for _, state in got)
            self._t_new = time.monotonic()

    def read_pressure_pa(self, at_ns: int | None = None) -> float | None:
        self._take_new()
        if at_ns is not None:
            t_at = int(at_ns)
            upto = [(t, p) for t, p in self._samples if t <= t_at]
            vals = [p for t, p in upto if t > t_at - self._window_ns] or [p for _, p in upto[-1:]]
            fresh = bool(upto) and (t_at - upto[-1][0]) * 1e-9 <= self._timeout
            if fresh and upto[-1][0] < t_at:
                self.behind += 1
        else:
            fresh = bool(self._samples) and time.monotonic() - self._t_new <= self._timeout
            if fresh:
                t_last = self._samples[-1][0]
                vals = [p for t, p in self._samples if t > t_last - self._window_ns]
        if not fresh or not vals:
            self.misses += 1
            return None
        self.reads += 1
        p = P_ATM_PA + float(np.mean(vals)) + self._noise * float(self._rng.standard_normal())
        if self._quantum > 0:
            p = round(p / self._quantum) * self._quantum
        return p

    def write_duty(self, inlet: float, outlet: float) -> None:
        self.duty = (float(inlet), float(outlet))

    def safe_state(self) -> None:
        self.duty = (0.0, 1.0)

    def close(self) -> None:
        self.safe_state()

    def status(self) -> dict[str, object]:
        return {'sensor': 'sim', 'reads': self.reads, 'misses': self.misses,
                'behind': self.behind,
                'duty_inlet': f'{self.duty[0]:.3f}', 'duty_outlet': f'{self.duty[1]:.3f}'}

    def __enter__(self) -> SimPressure:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
