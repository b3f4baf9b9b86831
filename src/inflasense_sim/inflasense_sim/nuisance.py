"""What makes the real actuator's images non-repeatable: the rig's hidden state besides the plant.

The plant fixes where each layer is; it does not fix how the fabric lies on it. The camera sees
the paint, so everything that moves the paint, the camera or the light without moving the point
of interest is an error the estimator cannot learn away. Each source is a small process here,
stepped with the plant (:class:`NuisanceProcess`), its present value carried in the state
(``SimState.nuisance``) so that every renderer of the same state draws the same image. Each can
be switched off by name (``NUISANCES``); each draws from a random stream of its own, so removing
one leaves the others' realisations unchanged. Tags as in docs/simulator.md: [S] sourced,
[D] derived, [A] assumed (with the range considered plausible).

* ``folds``: the slack fabric of a bellow lies in folds whose pattern depends on the path taken
  (hysteresis of the fold pattern, not of the height). The paint of a sheet slips in its plane
  (shift, twist) and the cone's wrinkle depth changes. A unit Ornstein-Uhlenbeck process per
  sheet in the *path length* of its bellow (height change plus lateral travel): nothing changes
  while the bellow holds still, and the same pose reached along another path has other folds.
  The visible amplitude scales with the sheet's slack, ``1 - sin(alpha)`` of the cone: a taut
  sheet pins its paint, a collapsed one lies loose (so short elongations are worse, as in the
  paper below ~20 mm).
* ``twist``: the hand's grip twists the stack about its axis (a wrist does not push straight):
  an OU process in time while the hand holds the grip, relaxing when it lets go; the twist is
  shared out along the stack (the lid turns most). It turns the lid and the marker frame, so
  the lid orientation of the truth carries it; the point of interest is on the axis and stays.
* ``mount``: the camera sits in its printed seat with a little play; a firm push of the grip
  (or the hand taking hold of the actuator) can reseat it somewhere else in that play. The
  camera and its LED ring then sit shifted and tilted in ``inflasense_base`` (the flange).
* ``press``: the hand holding the grip also pushes and lifts it along the axis. The lid is a
  fabric membrane under a few hundred Pa, so its centre, where the grip (and the point of
  interest) is glued, gives way by a few mm while its rim stays: the lid's cone deepens or
  flattens under the grip. An OU process in time while the hand holds the grip, springing back
  when it lets go. The truth's lid centre and point of interest carry it (so does the ToF's
  tape on the lid centre); the camera sees it only as the lid's paint around the centre
  sinking or rising.
* ``led``: the LEDs' output (and so the fixed exposure's brightness) drifts: a warm-up over the
  first minutes (junction temperature, a few % of flux) and a slow wander, plus the session's
  own level (another day, another supply voltage).
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from inflasense_common.errors import ConfigError

NUISANCES = ('folds', 'twist', 'mount', 'led', 'press')
#: values per sheet: slip x, slip y (m), slip twist (rad), relative wrinkle depth
SHEET_FIELDS = 4
#: the rig's values after the sheets' (offsets from ``rig_at``): the camera seat dx, dy (m),
#: tilt_x, tilt_y (rad); the lid twist (rad), the LED gain - 1, the grip's push on the lid
#: centre along the axis (m)
EXTRA_FIELDS = 7
SEAT_DX, SEAT_DY, SEAT_TILT_X, SEAT_TILT_Y = 0, 1, 2, 3
LID_TWIST, LED_GAIN, LID_PRESS = 4, 5, 6


class NuisanceError(ConfigError):
    """A nuisance name that does not exist."""


def parse_nuisances(spec: str | Iterable[str] | None) -> frozenset[str]:
    """The enabled set from ``'all'``, ``'none'``, ``'folds,led'`` or ``'all,-mount'``.

    Raises:
        NuisanceError: an unknown name.
    """
    if spec is None:
        return frozenset(NUISANCES)
    items = ([s.strip() for s in spec.split(',')] if isinstance(spec, str) else
             [str(s).strip() for s in spec])
    items = [s for s in items if s]
    # a list that starts by removing ('-mount') removes from all
    out: set[str] = set(NUISANCES) if items and items[0].startswith('-') else set()
    for s in items:
        neg = s.startswith('-')
        name = s[1:] if neg else s
        if name == 'all':
            chosen = set(NUISANCES)
        elif name == 'none':
            chosen = set()
        elif name in NUISANCES:
            chosen = {name}
        else:
            raise NuisanceError(f'unknown nuisance {name!r} (expected all, none or one of: '
                                f'{", ".join(NUISANCES)})')
        if neg:
            out -= chosen
        else:
            out |= chosen
    return frozenset(out)


def describe(enabled: Iterable[str]) -> str:
    en = set(enabled)
    if en == set(NUISANCES):
        return 'all'
    return ','.join(n for n in NUISANCES if n in en) or 'none'


@dataclass(frozen=True)
class NuisanceParams:
    """Strengths of the nuisances (SI units); ranges and sources in docs/simulator.md."""

    enabled: frozenset[str] = field(default_factory=lambda: frozenset(NUISANCES))
    #: in-plane slip of the paint on a fully slack sheet, 1 sigma, the geometric mean of the
    #: two axes (m) [D: 0.5-3 mm]
    fold_shift_m: float = 0.0018
    #: woven fabric is orthotropic: the slip along the weft (inflasense_base x) over the slip
    #: along the warp (y); ``fold_shift_m`` is their geometric mean [D/A: 1-10]
    fold_weft_ratio: float = 10.0
    #: twist of the paint on a fully slack sheet, 1 sigma (rad) [A: 0.5-3 deg]
    fold_twist_rad: float = math.radians(1.5)
    #: relative change of the cone's wrinkle depth on a fully slack sheet, 1 sigma [D: 5-30 %]
    fold_depth: float = 0.25
    #: path length after which a bellow's folds have rearranged (m) [A: 2-10 mm]
    fold_memory_m: float = 0.004
    #: the grip's twist of the lid while held, 1 sigma (rad) [A: 1-5 deg]
    twist_rad: float = math.radians(2.5)
    twist_tau_s: float = 1.5          # [A] how fast the wrist's twist wanders
    twist_release_s: float = 0.3      # [A] elastic return after letting go
    #: play of the camera in its seat: reseat offset within this radius (m) [A: 0.1-0.5 mm]
    mount_play_m: float = 0.0002
    mount_tilt_rad: float = math.radians(0.3)   # [A: 0.1-0.5 deg]
    #: a grip push beyond this fraction of the lateral range can reseat the camera [A]
    mount_push_m: float = 0.020
    mount_reseat_p: float = 0.5       # [A] chance that such a push reseats it
    #: LED flux drop after warm-up (relative) and its time constant [S/A: white LEDs lose
    #: ~0.2-0.5 %/K; ~10 K of self-heating gives 2-5 %]
    led_warm_drop: float = 0.028
    led_warm_tau_s: float = 180.0
    led_session_sigma: float = 0.042  # [D] another session's level, 1 sigma (1-6 %)
    led_wander: float = 0.01          # [A] slow wander, 1 sigma
    led_wander_tau_s: float = 60.0
    #: the lid centre's give under the hand's push or lift along the axis while it holds the
    #: grip, 1 sigma (m) [A: 0.5-3 mm; a membrane of 70 mm radius at 100-500 Pa gives
    #: 20-100 N/m to a load at its centre, and a hand steadying a grip loads it by ~0.1 N]
    press_m: float = 0.0015
    press_tau_s: float = 2.0          # [A] how fast the hand's push wanders
    press_release_s: float = 0.3      # [A] the membrane's return after letting go


class NuisanceProcess:
    """The nuisance state of one run: deterministic for ``seed``; step it with the plant.

    Args:
        seed: the run's seed (the scenario's).
        n_sheets: sheets the camera sees (bellows, lid last).
        params: strengths and the enabled set.
        slant_m: slant of each sheet's cone (outer radius minus cut-out radius; lid: outer).
    """

    def __init__(self, seed: int, n_sheets: int, slant_m: Iterable[float],
                 params: NuisanceParams | None = None) -> None:
        self.p = params or NuisanceParams()
        self.n = int(n_sheets)
        self.slant = [float(v) for v in slant_m]

        def stream(name: str) -> np.random.Generator:
            return np.random.default_rng(
                np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 90 + NUISANCES.index(name)]))
        self._rng = {name: stream(name) for name in NUISANCES}
        # unit OU state per sheet: slip x, slip y, twist, wrinkle depth (plain floats: this
        # runs at 100 Hz beside the plant, and numpy's overhead on 16 numbers would dominate)
        self._u = self._rng['folds'].standard_normal(self.n * SHEET_FIELDS).tolist()
        self._last_h: list[float] | None = None
        self._last_xy: list[tuple[float, float]] = []
        self._twist = 0.0
        self._press = 0.0
        self._seat = self._draw_seat()
        self._session = self.p.led_session_sigma * float(self._rng['led'].standard_normal())
        self._wander = self.p.led_wander * float(self._rng['led'].standard_normal())
        self._pushed = False
        self._gripped = False
        self._t = 0.0
        r = math.sqrt(self.p.fold_weft_ratio)
        self._scale = (self.p.fold_shift_m * r, self.p.fold_shift_m / r, self.p.fold_twist_rad,
                       self.p.fold_depth)

    def on(self, name: str) -> bool:
        return name in self.p.enabled

    def _draw_seat(self) -> tuple[float, float, float, float]:
        r = self._rng['mount']
        rad = self.p.mount_play_m * math.sqrt(float(r.uniform()))
        ang = float(r.uniform(0.0, 2.0 * math.pi))
        tilt = r.uniform(-1.0, 1.0, 2) * self.p.mount_tilt_rad
        return (rad * math.cos(ang), rad * math.sin(ang), float(tilt[0]), float(tilt[1]))

    def step(self, t_s: float, heights: Iterable[float], layer_xy: Iterable[tuple[float, float]],
             grip: bool, grip_xy: tuple[float, float]) -> None:
        """Advance to ``t_s`` after the plant moved to bellow ``heights`` and layer centres
        ``layer_xy`` with the hand holding the grip (``grip``) at ``grip_xy``."""
        p = self.p
        dt = max(t_s - self._t, 0.0)
        self._t = t_s
        h = list(heights)
        xy = list(layer_xy)
        # folds: OU in each bellow's path length (the lid's sheet moves with the top bellow)
        if self._last_h is not None:
            noise = self._rng['folds'].standard_normal(self.n * SHEET_FIELDS).tolist()
            u = self._u
            for i in range(self.n):
                (x0, y0), (x1, y1) = self._last_xy[i], xy[i]
                ds = abs(h[i] - self._last_h[i]) + math.hypot(x1 - x0, y1 - y0)
                if ds <= 0.0:
                    continue
                a = math.exp(-ds / p.fold_memory_m)
                b = math.sqrt(1.0 - a * a)
                for j in range(i * SHEET_FIELDS, (i + 1) * SHEET_FIELDS):
                    u[j] = a * u[j] + b * noise[j]
        self._last_h, self._last_xy = h, xy
        # twist: wanders while the hand holds the grip, springs back when it lets go
        r = self._rng['twist']
        xi = float(r.standard_normal())
        if grip:
            a = math.exp(-dt / p.twist_tau_s)
            self._twist = a * self._twist + math.sqrt(1.0 - a * a) * p.twist_rad * xi
        else:
            self._twist *= math.exp(-dt / p.twist_release_s)
        # press: the same while the hand holds the grip, along the axis
        xi = float(self._rng['press'].standard_normal())
        if grip:
            a = math.exp(-dt / p.press_tau_s)
            self._press = a * self._press + math.sqrt(1.0 - a * a) * p.press_m * xi
        else:
            self._press *= math.exp(-dt / p.press_release_s)
        # mount: the hand taking hold, or a firm push, can reseat the camera
        r = self._rng['mount']
        push = grip and math.hypot(*grip_xy) > p.mount_push_m
        if (grip and not self._gripped) or (push and not self._pushed):
            if float(r.uniform()) < p.mount_reseat_p:
                self._seat = self._draw_seat()
            else:
                r.uniform(size=4)   # the same number of draws either way
        self._gripped, self._pushed = grip, push
        # led: warm-up plus an OU wander
        a = math.exp(-dt / p.led_wander_tau_s)
        self._wander = a * self._wander + math.sqrt(1.0 - a * a) * p.led_wander * float(
            self._rng['led'].standard_normal())

    def values(self, heights: Iterable[float]) -> tuple[float, ...]:
        """The nuisance vector of the present state (zeros for what is switched off)."""
        p = self.p
        out = [0.0] * size(self.n)
        if self.on('folds'):
            sc, u = self._scale, self._u
            for i, h in enumerate(heights):
                slack = 1.0 - min(max(h / 2.0 / self.slant[i], 0.0), 0.95)
                k = i * SHEET_FIELDS
                for j in range(SHEET_FIELDS):
                    out[k + j] = u[k + j] * sc[j] * slack
        k = rig_at(self.n)
        if self.on('mount'):
            out[k + SEAT_DX:k + SEAT_TILT_Y + 1] = self._seat
        if self.on('twist'):
            out[k + LID_TWIST] = self._twist
        if self.on('led'):
            warm = p.led_warm_drop * (1.0 - math.exp(-self._t / p.led_warm_tau_s))
            out[k + LED_GAIN] = (1.0 + self._session) * (1.0 - warm) * (1.0 + self._wander) - 1.0
        if self.on('press'):
            out[k + LID_PRESS] = self._press
        return tuple(out)


def rig_at(n_sheets: int) -> int:
    """Where the rig's values (``SEAT_DX`` ... ``LID_PRESS``) begin, after ``n_sheets`` sheets'."""
    return n_sheets * SHEET_FIELDS


def size(n_sheets: int) -> int:
    """Length of :meth:`NuisanceProcess.values` for ``n_sheets`` sheets (the state's nuisance
    vector carries the fault block of :mod:`inflasense_sim.faults` after it)."""
    return rig_at(n_sheets) + EXTRA_FIELDS


__all__ = ['EXTRA_FIELDS', 'LED_GAIN', 'LID_PRESS', 'LID_TWIST', 'NUISANCES', 'SEAT_DX',
           'SEAT_DY', 'SEAT_TILT_X', 'SEAT_TILT_Y', 'SHEET_FIELDS', 'NuisanceError',
           'NuisanceParams', 'NuisanceProcess', 'describe', 'parse_nuisances', 'rig_at', 'size']
