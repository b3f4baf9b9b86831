"""Hand scenarios: what a person does to the actuator, deterministic for a seed.

- ``collect``: the paper's training-data collection (~20 min for 9000 frames at 10 Hz): the
  actuator is inflated by hand with a pressure regulator over its whole range while the grip is
  moved laterally in x and y, alone and combined with the elongation sweeps.
- ``lateral``: the paper's ToF experiment: for the first ``UNDISTURBED_S`` = 19 s the elongation
  varies and nobody touches the grip; then the grip is moved laterally while it keeps varying.
  The first sweep goes down to the bottom of the range, so every test run has short elongations
  (where the paper's lighting changes).
- ``control``: nobody; the valves come from the pressure controller (``/valves/duty``).

Any of them can carry a fault from a given time on (:mod:`inflasense_sim.faults`): the
``overpush`` fault is a hand here (it pushes the grip beyond ``LATERAL_MAX_M``); the others
only reach the camera, through the state's nuisance vector.

The person is modelled as a slow human-in-the-loop: they aim at an elongation, set the regulator
to what they believe holds it (the plant's static map) and correct by eye with an integral
action [A], so manual inflation drifts, overshoots and settles like a person's would. Targets
move along minimum-jerk segments between random waypoints (how people move their hands [A]).
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from inflasense_common.errors import ConfigError

from . import pattern
from .camera_model import N_LEDS
from .faults import FaultParams, FaultProcess
from .nuisance import LID_PRESS, LID_TWIST, NuisanceParams, NuisanceProcess
from .plant import HandInput, Plant, PlantParams, build_state
from .state import N_BELLOWS, RIG_AT, SimState

SCENARIOS = ('collect', 'lateral', 'control')
UNDISTURBED_S = 19.0          # [S] the paper's ToF trajectory is undisturbed up to 19 s

Z_MIN_M = 0.015               # [A] elongation targets of the person (the plant spans ~10..107 mm)
Z_MAX_M = 0.095
#: Largest lateral push of the grip (m) [D]. The paper gives no amplitude. Its ToF result does
#: constrain it: the calibrated ToF error under lateral motion is about offset x tan(lid tilt)
#: (the beam meets the tilted lid off its centre), and with the tilt the bellows' folds allow,
#: 1.37 -> 6.19 mm calls for pushes up to ~35 mm, a quarter of the 140 mm diameter. The same
#: hand moves the grip in `collect`, so the camera is trained over the range it is tested on.
LATERAL_MAX_M = 0.035
TILT_MAX_RAD = math.radians(3.0)  # [A] a wrist does not hold the grip perfectly level
HUMAN_GAIN_PA_PER_M_S = 3000.0    # [A] 10 mm off -> the regulator turned by 30 Pa/s
HUMAN_BELIEF_ERR = 0.05           # [A] the person's feel of the regulator is off by up to 5 %
REGULATOR_MAX_PA = 700.0          # [A] the regulator's dial range used
#: The overpushing hand (fault ``overpush``) stops where a bellow's fabric runs out: the
#: distance between its two seams, sqrt(h^2 + offset^2), at most this fraction of its full
#: extension [A: the fabric is inextensible; short of taut, the folds still give]
OVERPUSH_REACH = 0.95


class ScenarioError(ConfigError):
    """An unknown scenario name."""


def _min_jerk(s: float) -> float:
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class Track:
    """A piecewise minimum-jerk track through waypoints ``(t_s, value)`` (value: a tuple)."""

    def __init__(self, points: list[tuple[float, tuple[float, ...]]]) -> None:
        self.t = [p[0] for p in points]
        self.v = [p[1] for p in points]

    def __call__(self, t_s: float) -> tuple[float, ...]:
        i = bisect.bisect_right(self.t, t_s)
        if i <= 0:
            return self.v[0]
        if i >= len(self.t):
            return self.v[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        s = _min_jerk((t_s - t0) / (t1 - t0))
        a, b = self.v[i - 1], self.v[i]
        return tuple(x + (y - x) * s for x, y in zip(a, b, strict=True))


def _elongation_track(rng: np.random.Generator, t0: float, t1: float, z0: float,
                      seg: tuple[float, float], hold_p: float = 0.3,
                      low_first: np.random.Generator | None = None) -> list:
    """Waypoints of the elongation target: sweeps between random heights, sometimes holds.
    ``low_first``: the first sweep goes down to the bottom of the range (a test run that covers
    the short elongations, where the lighting changes), drawn from this generator of its own,
    so that the waypoints after it are those of the track without it."""
    pts = [(t0, (z0,))]
    t, z = t0, z0
    if low_first is not None:
        t += float(low_first.uniform(*seg))
        z = Z_MIN_M + float(low_first.uniform(0.0, 0.004))
        pts.append((t, (z,)))
    while t < t1:
        dur = float(rng.uniform(*seg))
        if rng.random() < 0.25:
            # a long sweep across most of the range, as when exploring the whole space
            z = Z_MAX_M if z < 0.5 * (Z_MIN_M + Z_MAX_M) else Z_MIN_M
            z += float(rng.uniform(-0.008, 0.008))
            dur *= 1.6
        else:
            z = float(rng.uniform(Z_MIN_M, Z_MAX_M))
        t += dur
        pts.append((t, (z,)))
        if rng.random() < hold_p:
            t += float(rng.uniform(0.5, 3.0))
            pts.append((t, (z,)))
    return pts


def _overpush_track(rng: np.random.Generator, t0: float, t1: float,
                    start: tuple[float, ...], reach: tuple[float, float]) -> list:
    """Waypoints of the overpushing hand (x, y, tilt_x, tilt_y) from ``start`` at ``t0``: pushes
    out to ``reach`` (the least and the largest radius, m), held on to without a pause."""
    pts = [(t0, tuple(start))]
    t = t0
    while t < t1:
        r = float(rng.uniform(*reach))
        a = float(rng.uniform(0.0, 2.0 * math.pi))
        tilt = tuple(float(v) for v in rng.uniform(-TILT_MAX_RAD, TILT_MAX_RAD, 2))
        t += float(rng.uniform(1.0, 3.0))
        pts.append((t, (r * math.cos(a), r * math.sin(a), *tilt)))
        if rng.random() < 0.5:
            t += float(rng.uniform(0.5, 2.0))
            pts.append((t, pts[-1][1]))
    return pts


def _lateral_track(rng: np.random.Generator, t0: float, t1: float,
                   episodes: bool) -> tuple[list, list]:
    """Waypoints of the grip: (x, y, tilt_x, tilt_y) and grip on/off segments (t_on, t_off)."""
    pts = [(t0, (0.0, 0.0, 0.0, 0.0))]
    grips = []
    t = t0
    while t < t1:
        if episodes and rng.random() < 0.35:
            t += float(rng.uniform(3.0, 12.0))     # hands off for a while
            pts.append((t, (0.0, 0.0, 0.0, 0.0)))
            continue
        start = t
        n = int(rng.integers(3, 9))
        for _ in range(n):
            r = LATERAL_MAX_M * math.sqrt(float(rng.uniform(0.05, 1.0)))
            a = float(rng.uniform(0.0, 2.0 * math.pi))
            if rng.random() < 0.3:                  # pure x or pure y pushes as in the paper
                a = float(rng.integers(0, 4)) * math.pi / 2.0
            tilt = tuple(float(v) for v in rng.uniform(-TILT_MAX_RAD, TILT_MAX_RAD, 2))
            t += float(rng.uniform(0.8, 3.0))
            pts.append((t, (r * math.cos(a), r * math.sin(a), *tilt)))
            if rng.random() < 0.3:
                t += float(rng.uniform(0.3, 2.0))
                pts.append((t, pts[-1][1]))
        t += float(rng.uniform(0.8, 2.0))           # back to the rest position, then let go
        pts.append((t, (0.0, 0.0, 0.0, 0.0)))
        grips.append((start, t))
    return pts, grips


@dataclass
class _Human:
    """The person at the regulator: static belief plus an integral correction by eye."""

    static_pa: Callable[[float], float]
    belief: float
    integral_pa: float = 0.0
    last_t: float | None = None

    def regulator(self, t_s: float, z_target: float, z_seen: float) -> float:
        dt = 0.0 if self.last_t is None else max(t_s - self.last_t, 0.0)
        self.last_t = t_s
        self.integral_pa += HUMAN_GAIN_PA_PER_M_S * (z_target - z_seen) * dt
        self.integral_pa = min(max(self.integral_pa, -200.0), 200.0)
        p = self.static_pa(z_target) * self.belief + self.integral_pa
        return min(max(p, 0.0), REGULATOR_MAX_PA)


class Scenario:
    """A hand scenario: ``hand(t_s, z_poi_m)`` gives the HandInput at time ``t_s``.

    Call it with non-decreasing times (the human's integral state advances with them).

    Args:
        name: one of SCENARIOS.
        seed: the same seed gives the same motion.
        static_pressure_pa: the plant's static map z_poi -> gauge Pa (the person's feel of it).
        duration_s: span the random tracks are drawn for (after it, the targets hold).
        fault: the run's fault; with ``overpush`` the hand takes the grip at its onset and
            pushes it out to 1.4-1.8 x ``LATERAL_MAX_M`` (``FaultParams.overpush_*``).
    """

    def __init__(self, name: str, seed: int, static_pressure_pa: Callable[[float], float],
                 duration_s: float = 3600.0, fault: FaultProcess | None = None) -> None:
        if name not in SCENARIOS:
            raise ScenarioError(f'unknown scenario {name!r} (expected one of: '
                                f'{", ".join(SCENARIOS)})')
        self.name = name
        self.seed = int(seed)
        self.uses_valves = name == 'control'
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, SCENARIOS.index(name)]))
        self._human = _Human(static_pressure_pa,
                             1.0 + float(rng.uniform(-HUMAN_BELIEF_ERR, HUMAN_BELIEF_ERR)))
        self._grips: list[tuple[float, float]] = []
        self._z: Track | None = None
        self._lat: Track | None = None
        if name == 'collect':
            self._z = Track(_elongation_track(rng, 0.0, duration_s, 0.03, (2.0, 8.0)))
            pts, self._grips = _lateral_track(rng, 1.0, duration_s, episodes=True)
            self._lat = Track(pts)
        elif name == 'lateral':
            self._z = Track(_elongation_track(rng, 0.0, duration_s, 0.04, (2.5, 6.0),
                                              hold_p=0.15, low_first=np.random.default_rng(
                                                  [self.seed, SCENARIOS.index(name), 1])))
            pts, self._grips = _lateral_track(rng, UNDISTURBED_S, duration_s, episodes=False)
            self._lat = Track(pts)
        self._grip_starts = [g[0] for g in self._grips]
        # the overpushing hand: from the fault's onset, drawn from the fault's own stream
        self.fault = fault
        self._over: Track | None = None
        self._over_reach = (0.0, 0.0)
        self.overpush_at_s: float | None = None
        if fault is not None and fault.fault == 'overpush' and fault.rng is not None:
            t0 = fault.at_s
            start = (self._lat(t0) if self._lat is not None and self.disturbed(t0)
                     else (0.0, 0.0, 0.0, 0.0))
            fp = fault.p
            self._over_reach = (fp.overpush_min * LATERAL_MAX_M, fp.overpush_max * LATERAL_MAX_M)
            self._over = Track(_overpush_track(fault.rng, t0, max(duration_s, t0 + 1.0),
                                               start, self._over_reach))
            self.overpush_at_s = t0

    def overpushed(self, t_s: float) -> bool:
        """The overpushing hand holds the grip at ``t_s`` (fault ``overpush``)."""
        return self.overpush_at_s is not None and t_s >= self.overpush_at_s

    def disturbed(self, t_s: float) -> bool:
        """The hand holds the grip at ``t_s``."""
        if self.overpushed(t_s):
            return True
        i = bisect.bisect_right(self._grip_starts, t_s) - 1
        return i >= 0 and t_s <= self._grips[i][1]

    def z_target(self, t_s: float) -> float | None:
        return None if self._z is None else self._z(t_s)[0]

    def hand(self, t_s: float, z_poi_m: float) -> HandInput:
        """What the person does at ``t_s`` seeing the poi at height ``z_poi_m``."""
        reg = None
        if self._z is not None:
            reg = self._human.regulator(t_s, self._z(t_s)[0], z_poi_m)
        if self._over is not None and self.overpushed(t_s):
            x, y, tx, ty = self._over(t_s)
            return HandInput(grip=True, target_xy_m=(x, y), target_tilt_rad=(tx, ty),
                             regulator_gauge_pa=reg)
        if self._z is None:
            return HandInput()
        if self._lat is None or not self.disturbed(t_s):
            return HandInput(regulator_gauge_pa=reg)
        x, y, tx, ty = self._lat(t_s)
        return HandInput(grip=True, target_xy_m=(x, y), target_tilt_rad=(tx, ty),
                         regulator_gauge_pa=reg)

    def metadata(self) -> dict[str, object]:
        """What a data set records about its scenario (e.g. the undisturbed span)."""
        meta: dict[str, object] = {'scenario': self.name, 'seed': self.seed}
        if self.name == 'lateral':
            meta['undisturbed_until_s'] = UNDISTURBED_S
        if self.fault is not None and self.fault.fault:
            meta['fault'] = self.fault.fault
            meta['fault_at_s'] = self.fault.at_s
            meta.update(self.fault.drawn())
        if self.overpush_at_s is not None:
            meta['overpush_reach_m'] = list(self._over_reach)
            if self.name == 'lateral':          # the hand comes early
                meta['undisturbed_until_s'] = min(UNDISTURBED_S, self.overpush_at_s)
        return meta




class Simulation:
    """The plant driven by a scenario: what sim_node and ``generate`` both run.

    The person acts every ``human_period_s`` (100 Hz); the plant steps at its own ``dt_s``.
    In the ``control`` scenario the valve duties come from :meth:`set_duty`; in the others the
    valves stay shut (the rig is inflated by hand through the regulator) and duties are ignored.
    The rig's nuisances (:mod:`inflasense_sim.nuisance`) step on the person's period too.
    ``fault`` ('' none, or one of :data:`inflasense_sim.faults.FAULTS`) is on from
    ``fault_at_s`` seconds of sim time.

    Raises:
        ScenarioError: an unknown scenario. FaultError: an unknown fault or a bad onset.
    """

    def __init__(self, scenario: str, seed: int = 0, params: PlantParams | None = None,
                 human_period_s: float = 0.01,
                 nuisances: NuisanceParams | None = None, fault: str = '',
                 fault_at_s: float = 0.0, fault_params: FaultParams | None = None) -> None:
        self.plant = Plant(params)
        self.fault = FaultProcess(seed, fault, fault_at_s, N_LEDS, fault_params)
        self.scenario = Scenario(scenario, seed, self.plant.static_pressure_pa,
                                 fault=self.fault)
        z0 = self.scenario.z_target(0.0)
        if z0 is not None:
            self.plant.reset(h_m=z0 - self.plant.p.marker_offset_m)
        slant = [pattern.OUTER_RADIUS_M - pattern.CUTOUT_RADIUS_M] * (N_BELLOWS - 1)
        self.nuisance = NuisanceProcess(seed, N_BELLOWS, slant + [pattern.OUTER_RADIUS_M],
                                        nuisances)
        self._human_every = max(1, int(round(human_period_s / self.plant.p.dt_s)))
        self._next_human = 0

    @property
    def t_s(self) -> float:
        return self.plant.t_s

    @property
    def t_ns(self) -> int:
        return self.plant.t_ns

    def set_duty(self, inlet: float, outlet: float) -> bool:
        """Apply valve duties; returns False (ignored) unless the scenario uses the valves."""
        if not self.scenario.uses_valves:
            return False
        self.plant.set_duty(inlet, outlet)
        return True

    def step(self, n: int) -> None:
        """Advance ``n`` plant steps, letting the person act on their own period."""
        pl = self.plant
        done = 0
        while done < n:
            if pl._k >= self._next_human:
                if pl._k:
                    self._step_nuisance()
                z = pl.h + pl.p.marker_offset_m
                hand = self.scenario.hand(pl.t_s, z)
                if self.scenario.overpushed(pl.t_s):
                    hand = self._within_reach(hand)
                pl.set_hand(hand)
                self._next_human = pl._k + self._human_every
            chunk = min(n - done, self._next_human - pl._k)
            pl.step(chunk)
            done += chunk

    def advance_to(self, t_ns: int) -> None:
        """Step until the plant time reaches ``t_ns`` (never backwards)."""
        n = int(math.floor((t_ns - self.t_ns) / (self.plant.p.dt_s * 1e9) + 1e-9))
        if n > 0:
            self.step(n)

    def _within_reach(self, hand: HandInput) -> HandInput:
        """The overpushing hand held back where the fabric runs out (``OVERPUSH_REACH``): the
        plant's lateral chain is linear in shear, the fabric that carries it is not."""
        pl = self.plant
        hs = pl.bellow_heights()
        st = build_state(pl.p, hs, pl.p_gauge_pa, 0, hand.target_xy_m, hand.target_tilt_rad)
        worst = 0.0
        x0 = y0 = 0.0
        for h, lay, b in zip(hs, st.layers, pl.p.bellows, strict=True):
            room = math.sqrt(max((OVERPUSH_REACH * b.h_max_m) ** 2 - h * h, 0.0))
            off = math.hypot(lay.x - x0, lay.y - y0)
            worst = max(worst, off / room if room > 0 else math.inf)
            x0, y0 = lay.x, lay.y
        if worst <= 1.0:
            return hand
        # the bellows' offsets grow about in proportion to the pull: scale it back
        k = 1.0 / worst
        x, y = hand.target_xy_m
        return replace(hand, target_xy_m=(x * k, y * k))

    def _step_nuisance(self) -> None:
        # the layers' lateral travel from the hand's: the lid follows the grip's target (back to
        # the axis when let go), each layer a share by its place in the stack (solving the
        # lateral chain for it at 100 Hz would cost more than the plant)
        hand = self.plant.hand
        gx, gy = hand.target_xy_m if hand.grip else (0.0, 0.0)
        n = N_BELLOWS
        xy = [(gx * (i + 1) / n, gy * (i + 1) / n) for i in range(n)]
        self.nuisance.step(self.plant.t_s, self.plant.bellow_heights(), xy, hand.grip,
                           hand.target_xy_m)

    def state(self, t_ns: int | None = None) -> SimState:
        """The true state now, nuisances included (the grip's twist turns the lid)."""
        return with_nuisance(self.plant.state(t_ns), self.nuisance_values())

    def nuisance_values(self) -> tuple[float, ...]:
        """The nuisance vector of the present instant, the fault block last."""
        return (self.nuisance.values(self.plant.bellow_heights())
                + self.fault.values(self.plant.t_s))


def with_nuisance(st: SimState, nu: tuple[float, ...]) -> SimState:
    """``st`` (a plant state) with the nuisance vector ``nu``: the grip's twist turns the lid
    about its own axis (the marker frame with it; the point of interest is on the axis); the
    grip's push moves the lid's centre and the point of interest along the axis."""
    twist, press = nu[RIG_AT + LID_TWIST], nu[RIG_AT + LID_PRESS]
    quat, poi, layers = st.quat, st.poi, st.layers
    if twist:
        h = 0.5 * twist
        quat = _quat_mul(quat, (0.0, 0.0, math.sin(h), math.cos(h)))
    if press:
        poi = (poi[0], poi[1], poi[2] + press)
        layers = (*layers[:-1], replace(layers[-1], z=layers[-1].z + press))
    return replace(st, quat=quat, poi=poi, layers=layers, nuisance=tuple(nu))


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


__all__ = ['SCENARIOS', 'UNDISTURBED_S', 'Scenario', 'ScenarioError', 'Simulation', 'Track',
           'with_nuisance']
