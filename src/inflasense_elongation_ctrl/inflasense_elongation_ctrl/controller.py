"""The 50 Hz elongation loop: PI with anti-windup on z, static feedforward, feedback filter.

Pure library (no ROS). The output is a *gauge* pressure setpoint (Pa); the node adds
``P_ATM_PA`` for the topic. What makes it better than a bare PI on the camera's z:

- the feedforward maps the elongation setpoint through the plant's identified static
  elongation-pressure curve (piecewise linear through ``ff_z_m`` / ``ff_p_pa``), so a step
  lands close to its final pressure at once and the integrator only removes the hysteresis
  and model error (small ki suffices, hence no integrator-driven oscillation);
- a first-order low-pass on the feedback (cut-off ``filter_hz``) takes the camera estimate's
  frame-to-frame noise out of the proportional path, where it would otherwise be amplified
  onto the pressure setpoint and, through the PWM grid, into the elongation;
- the integrator does not integrate errors beyond ``i_zone_m`` until they have lasted
  ``stuck_s`` with the elongation not moving toward the setpoint by itself (slower than
  ``approach_rate_m_s``): down-steps are slow (the bypass
  and the outlet at ~100 Pa gauge pass little air) and integrating their error for seconds
  winds the integrator into an overshoot and a limit cycle: this, more than the PWM, is what
  made the plain cascade oscillate (see tests/unit/test_elongation_closed_loop.py);
- a dead band on the *integrator input* (``i_deadband_m``, off by default) can stop the
  integrator hunting on sensor noise once settled.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inflasense_pressure.controller import Slope

#: the vent command (gauge Pa): pressure_node vents on a zero setpoint (inlet closed, outlet open)
VENT_PA = 0.0


@dataclass(frozen=True)
class ElongationParams:
    """Gains (Pa per m), feedforward curve, limits (gauge Pa), timing (s)."""

    kp_pa_per_m: float = 1500.0
    ki_pa_per_m_s: float = 3000.0
    ff_z_m: tuple[float, ...] = (0.0, 0.1)
    ff_p_pa: tuple[float, ...] = (0.0, 400.0)
    p_min_pa: float = 0.0
    p_max_pa: float = 350.0
    filter_hz: float = 8.0
    i_deadband_m: float = 0.0
    i_zone_m: float = math.inf
    approach_rate_m_s: float = 0.0005
    stuck_s: float = 2.0
    feedback_timeout_s: float = 0.25
    stale_action: str = 'vent'
    vent_after_s: float = 1.0
    ref_tau_s: float = 0.0
    z_min_m: float = 0.0
    z_max_m: float = math.inf


def static_feedforward(z_ff: Sequence[float], p_ff: Sequence[float], z_m: float) -> float:
    """Gauge pressure (Pa) of the static curve at elongation ``z_m`` (linear interpolation,
    linear extrapolation from the end segments)."""
    z = np.asarray(z_ff, dtype=float)
    p = np.asarray(p_ff, dtype=float)
    if len(z) == 1:
        return float(p[0])
    if z_m <= z[0]:
        return float(p[0] + (p[1] - p[0]) / (z[1] - z[0]) * (z_m - z[0]))
    if z_m >= z[-1]:
        return float(p[-1] + (p[-1] - p[-2]) / (z[-1] - z[-2]) * (z_m - z[-1]))
    return float(np.interp(z_m, z, p))


def fit_static_curve(z_m: np.ndarray, p_pa: np.ndarray, n_knots: int = 8,
                     z_range: tuple[float, float] | None = None
                     ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Knots of the static elongation-pressure curve from steady (z, p) samples.

    Bins the samples into ``n_knots`` equal z bins and takes the median pressure of each
    (robust to the hysteresis branches: it lands between them); the result is made monotone.

    Returns:
        (ff_z_m, ff_p_pa) for :class:`ElongationParams`.
    """
    z = np.asarray(z_m, dtype=float)
    p = np.asarray(p_pa, dtype=float)
    lo, hi = z_range if z_range is not None else (float(z.min()), float(z.max()))
    edges = np.linspace(lo, hi, n_knots + 1)
    zk: list[float] = []
    pk: list[float] = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (z >= a) & (z <= b)
        if sel.sum() >= 3:
            zk.append(float(np.median(z[sel])))
            pk.append(float(np.median(p[sel])))
    pk_arr = np.maximum.accumulate(np.asarray(pk))
    return tuple(zk), tuple(float(v) for v in pk_arr)


class ElongationController:
    """PI on z with anti-windup, feedforward and a filtered feedback; staleness handling."""

    def __init__(self, params: ElongationParams) -> None:
        self.p = params
        self.z_setpoint: float | None = None
        self.z_filtered: float | None = None
        self.z_raw: float | None = None
        self._t_feedback: float | None = None
        self._t_last: float | None = None
        self.integral_pa = 0.0
        self.last_output_pa: float | None = None
        #: the setpoint that ``last_output_pa`` was computed for (None: a vent, or no output
        #: yet; always None while ``last_output_pa`` is)
        self._output_for: float | None = None
        self.stale = False
        self._slope = Slope(1.0)
        self._outside_s = 0.0
        self.z_ref: float | None = None

    def set_setpoint(self, z_m: float) -> bool:
        """New elongation setpoint (m); NaN/inf or outside [z_min_m, z_max_m] refused (False)."""
        if not math.isfinite(z_m) or not self.p.z_min_m <= z_m <= self.p.z_max_m:
            return False
        self.z_setpoint = z_m
        return True

    def feedback(self, t: float, z_m: float) -> bool:
        """A feedback sample (m) at ``t`` (s); non-finite samples are ignored (False)."""
        if not math.isfinite(z_m):
            return False
        if self.z_filtered is None or self._t_feedback is None or self.p.filter_hz <= 0:
            self.z_filtered = z_m
        else:
            dt = max(t - self._t_feedback, 0.0)
            a = 1.0 - math.exp(-2.0 * math.pi * self.p.filter_hz * dt)
            self.z_filtered += a * (z_m - self.z_filtered)
        self.z_raw = z_m
        self._t_feedback = t
        self._slope.add(t, self.z_filtered)
        return True

    def update(self, t: float) -> float | None:
        """Gauge pressure setpoint (Pa) for now, or None when there is nothing to command yet
        (no elongation setpoint)."""
        dt = 0.0 if self._t_last is None else max(t - self._t_last, 0.0)
        self._t_last = t
        if self.z_setpoint is None:
            return None
        age = math.inf if self._t_feedback is None else t - self._t_feedback
        self.stale = age > self.p.feedback_timeout_s
        if self.stale:
            # a short gap (a camera frame or two lost on a loaded machine) holds the last
            # pressure, integrator frozen; 'vent' vents once the gap outlasts vent_after_s
            holding = self.p.stale_action == 'hold' or (
                age <= self.p.feedback_timeout_s + self.p.vent_after_s)
            if holding and self.last_output_pa is not None:
                # open loop on the best guess: the feedforward plus the learned trim (the
                # proportional part acted on an error that is no longer known)
                ff = static_feedforward(self.p.ff_z_m, self.p.ff_p_pa, self.z_setpoint)
                self.last_output_pa = min(max(ff + self.integral_pa, self.p.p_min_pa),
                                          self.p.p_max_pa)
                self._output_for = self.z_setpoint
                return self.last_output_pa
            self.integral_pa = 0.0
            self.last_output_pa = self._output_for = None
            return VENT_PA
        assert self.z_filtered is not None
        ff = static_feedforward(self.p.ff_z_m, self.p.ff_p_pa, self.z_setpoint)
        # 2-DOF: the feedforward makes the step at once; the PI works on the error against a
        # reference model (the setpoint through a first-order lag of the plant's own pace), so
        # a lagging feedback during the step is not mistaken for an error to push against
        if self.z_ref is None or self.p.ref_tau_s <= 0:
            self.z_ref = self.z_setpoint
        else:
            self.z_ref += (1.0 - math.exp(-dt / self.p.ref_tau_s)) * (self.z_setpoint - self.z_ref)
        err = self.z_ref - self.z_filtered
        e_p = err
        u_unsat = ff + self.p.kp_pa_per_m * e_p + self.integral_pa
        sat_hi = u_unsat >= self.p.p_max_pa and err > 0
        sat_lo = u_unsat <= self.p.p_min_pa and err < 0
        e_i = 0.0 if abs(err) <= self.p.i_deadband_m else err - math.copysign(
            self.p.i_deadband_m, err)
        # outside the zone: a transient (not integrated) unless it has lasted stuck_s without
        # the elongation moving toward the setpoint by itself (then it is an offset to remove)
        approaching = math.copysign(1.0, err) * self._slope.rate() > self.p.approach_rate_m_s
        if abs(err) <= self.p.i_zone_m:
            self._outside_s = 0.0
        else:   # a moment of approach takes back only as much as it lasted
            self._outside_s = max(self._outside_s + (-dt if approaching else dt), 0.0)
        transient = abs(err) > self.p.i_zone_m and self._outside_s < self.p.stuck_s
        if not (sat_hi or sat_lo):
            step = self.p.ki_pa_per_m_s * e_i * dt
            if not transient:
                self.integral_pa += step
            elif step * self.integral_pa < 0:   # a transient may unwind toward zero only
                self.integral_pa = max(self.integral_pa + step, 0.0) if self.integral_pa > 0 \
                    else min(self.integral_pa + step, 0.0)
        # anti-windup clamp: ff + integral alone stays within the limits
        self.integral_pa = min(max(self.integral_pa, self.p.p_min_pa - ff), self.p.p_max_pa - ff)
        u = min(max(ff + self.p.kp_pa_per_m * e_p + self.integral_pa, self.p.p_min_pa),
                self.p.p_max_pa)
        self.last_output_pa = u
        self._output_for = self.z_setpoint
        return u

    def hold(self, t: float) -> float | None:
        """The step at ``t`` while the feedback is not trusted: the last pressure setpoint of a
        trusted step, integrator and reference frozen. Before any (a start on untrusted
        frames, or after a vent), or when the setpoint has changed since it, it is open loop on
        the best guess, as a stale feedback's hold is: the feedforward of the setpoint plus the
        learned trim.

        Returns None when there is nothing to command yet (no elongation setpoint)."""
        self._t_last = t
        if self.z_setpoint is None:
            return None
        if self._output_for != self.z_setpoint:     # none yet, a vent, or a new setpoint
            ff = static_feedforward(self.p.ff_z_m, self.p.ff_p_pa, self.z_setpoint)
            return min(max(ff + self.integral_pa, self.p.p_min_pa), self.p.p_max_pa)
        return self.last_output_pa

    def vent(self, t: float) -> float | None:
        """The step at ``t`` after a hold that lasted too long: the vent command. The
        integrator keeps its value (the trim it learned), so the loop resumes without a
        jump of it; None when there is nothing to command yet."""
        self._t_last = t
        if self.z_setpoint is None:
            return None
        self.last_output_pa, self._output_for = VENT_PA, None
        return VENT_PA

    def restart(self) -> None:
        """Resume from a vent: the reference model starts again from the measured elongation
        (the PI sees no step of error), the integrator's zone timer from zero."""
        self.z_ref = self.z_filtered
        self._outside_s = 0.0
