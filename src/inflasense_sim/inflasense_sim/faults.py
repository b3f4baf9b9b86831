"""Unseen conditions: faults of the rig that no training data set contains.

An estimator trained on ``collect`` runs learns the images of a healthy rig. To test whether it
notices that an image is unlike anything it was trained on, a run can switch on one fault at
``fault_at_s`` seconds of scenario time (before that the run is the healthy one, value for value,
and with no fault it is the healthy run entirely). Each fault is deterministic for the run's seed
and draws from a random stream of its own, so the healthy streams (scenario, nuisances, sensor
noise) keep their realisations. Tags as in docs/simulator.md: [S] sourced, [D] derived,
[A] assumed (with the range considered plausible).

* ``led_failure``: one LED of the ring goes dark (a solder joint or a bond wire gives up: the
  LED stops at once), which one is drawn from the seed; the others are unchanged.
* ``smear``: the lens gets smeared (a fingerprint, or condensation from the air pumped in):
  the film scatters part of the light into a wide halo and blurs what it passes, and the LEDs
  next to the lens light the film itself, a bright veil over the whole image (veiling glare).
  It ramps in over ``smear_ramp_s`` as the film spreads.
* ``mount_shift``: the camera slips in its seat, far beyond the seat's play (the ``mount``
  nuisance): a step at the onset.
* ``overpush``: the hand pushes the grip sideways beyond the range of every hand scenario
  (``scenarios.LATERAL_MAX_M``), as far as the fabric lets it. It moves the plant (the truth
  moves with it); the others change only the camera.

The camera-side faults travel in the state: the last ``FAULT_FIELDS`` values of
``SimState.nuisance``, at the offsets below (from ``state.FAULT_AT``), so that every renderer of
a state (generate, camera_node's sim backend on /sim/state) draws the fault the same way.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from inflasense_common.errors import ConfigError

FAULTS = ('led_failure', 'smear', 'mount_shift', 'overpush')

#: values of the fault block of the nuisance vector; offsets within it:
FAULT_FIELDS = 8
#: 1 once the fault (any of them) is on, else 0
FAULT_ON = 0
#: index of the LED that went dark (0..N_LEDS - 1) and the fraction of its flux lost (0..1)
LED_DARK, LED_LOSS = 1, 2
#: strength of the lens smear (0: clean, 1: fully smeared)
SMEAR = 3
#: the camera's slip out of its seat: dx, dy (m), tilt_x, tilt_y (rad), added to the seat's
SHIFT_DX, SHIFT_DY, SHIFT_TILT_X, SHIFT_TILT_Y = 4, 5, 6, 7


class FaultError(ConfigError):
    """A fault name that does not exist, or a bad onset."""


def check_fault(fault: str, fault_at_s: float) -> None:
    """Raise :class:`FaultError` (one line) unless ``fault`` is '' or one of FAULTS and
    ``fault_at_s`` is a finite number >= 0."""
    if fault and fault not in FAULTS:
        raise FaultError(f"unknown fault {fault!r} (expected '' for none or one of: "
                         f'{", ".join(FAULTS)})')
    try:
        ok = math.isfinite(float(fault_at_s)) and float(fault_at_s) >= 0.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise FaultError(f'fault_at_s must be a finite number of seconds >= 0, '
                         f'got {fault_at_s!r}')


@dataclass(frozen=True)
class FaultParams:
    """Strengths of the faults (SI units); reasons in docs/simulator.md."""

    #: flux lost by the failed LED [A: an open LED is dark]
    led_loss: float = 1.0
    #: full strength of the smear, drawn in this range per seed [A]
    smear_min: float = 0.75
    smear_max: float = 1.0
    #: time the smear takes to spread to full strength (s) [A: a film wiped on or condensing]
    smear_ramp_s: float = 1.0
    #: the camera's slip out of its seat: offset drawn in this range (m) [A: 1.5-2 mm, the
    #: clearance of the board's loosened M2 screws in the printed pocket]
    shift_min_m: float = 0.0015
    shift_max_m: float = 0.0020
    #: tilt of the slipped camera, drawn in this range (rad) [D: one edge of the 32-38 mm board
    #: dropping by its 2 mm of clearance tilts it by 3-3.5 degrees]
    shift_tilt_min_rad: float = math.radians(2.5)
    shift_tilt_max_rad: float = math.radians(3.5)
    #: how far the overpushing hand aims, relative to ``scenarios.LATERAL_MAX_M`` [A]
    overpush_min: float = 1.4
    overpush_max: float = 1.8


class FaultProcess:
    """The fault of one run: deterministic for ``seed``.

    Args:
        seed: the run's seed (the scenario's).
        fault: '' (none) or one of FAULTS.
        fault_at_s: scenario time (s) from which the fault is on.
        n_leds: LEDs on the ring (to draw the one that fails).
        params: strengths.

    Raises:
        FaultError: an unknown fault or a bad onset.
    """

    def __init__(self, seed: int, fault: str = '', fault_at_s: float = 0.0, n_leds: int = 8,
                 params: FaultParams | None = None) -> None:
        check_fault(fault, fault_at_s)
        self.fault = fault
        self.at_s = float(fault_at_s)
        self.p = params or FaultParams()
        self._values = (0.0,) * FAULT_FIELDS        # the fault at full strength
        #: the fault's own random stream (the healthy streams keep their draws); the
        #: overpushing hand of ``scenarios.Scenario`` draws its track from it
        self.rng: np.random.Generator | None = None
        if not fault:
            return
        p = self.p
        rng = self.rng = np.random.default_rng(
            np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 200 + FAULTS.index(fault)]))
        v = [0.0] * FAULT_FIELDS
        v[FAULT_ON] = 1.0
        if fault == 'led_failure':
            v[LED_DARK] = float(rng.integers(0, n_leds))
            v[LED_LOSS] = p.led_loss
        elif fault == 'smear':
            v[SMEAR] = float(rng.uniform(p.smear_min, p.smear_max))
        elif fault == 'mount_shift':
            r = float(rng.uniform(p.shift_min_m, p.shift_max_m))
            a = float(rng.uniform(0.0, 2.0 * math.pi))
            tilt = float(rng.uniform(p.shift_tilt_min_rad, p.shift_tilt_max_rad))
            b = float(rng.uniform(0.0, 2.0 * math.pi))      # the way the camera leans
            v[SHIFT_DX], v[SHIFT_DY] = r * math.cos(a), r * math.sin(a)
            v[SHIFT_TILT_X], v[SHIFT_TILT_Y] = tilt * math.cos(b), tilt * math.sin(b)
        self._values = tuple(v)

    def drawn(self) -> dict[str, object]:
        """What the seed chose, for a data set's metadata ({} without a fault)."""
        v = self._values
        if self.fault == 'led_failure':
            return {'led_dark': int(v[LED_DARK]), 'led_loss': v[LED_LOSS]}
        if self.fault == 'smear':
            return {'smear': v[SMEAR], 'smear_ramp_s': self.p.smear_ramp_s}
        if self.fault == 'mount_shift':
            return {'shift_m': [v[SHIFT_DX], v[SHIFT_DY]],
                    'shift_tilt_rad': [v[SHIFT_TILT_X], v[SHIFT_TILT_Y]]}
        return {}

    def on(self, t_s: float) -> bool:
        """The fault is on at scenario time ``t_s``."""
        return bool(self.fault) and t_s >= self.at_s

    def values(self, t_s: float) -> tuple[float, ...]:
        """The fault block of the nuisance vector at scenario time ``t_s`` (zeros before the
        onset and without a fault)."""
        if not self.on(t_s):
            return (0.0,) * FAULT_FIELDS
        if self.fault != 'smear':
            return self._values
        s = min((t_s - self.at_s) / self.p.smear_ramp_s, 1.0) if self.p.smear_ramp_s > 0 else 1.0
        v = list(self._values)
        v[SMEAR] *= s * s * (3.0 - 2.0 * s)          # spreads smoothly
        return tuple(v)


__all__ = ['FAULTS', 'FAULT_FIELDS', 'FAULT_ON', 'LED_DARK', 'LED_LOSS', 'SHIFT_DX',
           'SHIFT_DY', 'SHIFT_TILT_X', 'SHIFT_TILT_Y', 'SMEAR', 'FaultError', 'FaultParams',
           'FaultProcess', 'check_fault']
