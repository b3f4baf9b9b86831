"""Control figures of a closed-loop recording, and a plot like the paper's Fig. 7.

:func:`control_metrics` works on plain arrays (testable offline); :func:`control_report` reads a
bag through ``inflasense_bag.bagio`` and calls it. Ground truth is /mocap/pose (else
/sim/pose); the controlled estimate is /estimate/position. All figures in mm, s, Pa.

Definitions (per step of the setpoint; a step lasts until the next one):
- overshoot: the largest excursion of the truth beyond the new setpoint in the direction of
  the step (mm, and % of the step size);
- settling time: from the step to the last instant the truth is outside +-``band_mm``
  (NaN if it is outside at the end of the step);
- settled part: the last ``settled_frac`` of the step; there the tracking RMSE (truth vs
  setpoint), the mean error and the oscillation amplitude (peak to peak of the truth).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_bag.bagio import MissingTopicError
from inflasense_bag.series import read_series
from inflasense_common.contract import P_ATM_PA


def _rmse(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if len(a) else math.nan


def _mean(a: np.ndarray) -> float:
    return float(np.mean(a)) if len(a) else math.nan


def _ptp(a: np.ndarray) -> float:
    return float(np.ptp(a)) if len(a) else math.nan


def _max(values: Iterable[float]) -> float:
    """The largest of ``values`` that is a number; NaN if none is (a step whose window holds
    no sample has no figure, and does not hide the others': ``n_steps_without_settled``
    counts such steps)."""
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan


def setpoint_steps(t_sp: np.ndarray, z_sp: np.ndarray, t_end: float,
                   tol_m: float = 1e-6) -> list[tuple[float, float, float]]:
    """Distinct steps [(start s, end s, z m)] of a (republished) setpoint stream."""
    steps: list[tuple[float, float, float]] = []
    for t, z in zip(t_sp, z_sp, strict=True):
        if not steps or abs(z - steps[-1][2]) > tol_m:
            if steps:
                steps[-1] = (steps[-1][0], float(t), steps[-1][2])
            steps.append((float(t), t_end, float(z)))
    return [s for s in steps if s[1] > s[0]]


def control_metrics(t_sp: Sequence[float], z_sp: Sequence[float],
                    t_truth: Sequence[float], z_truth: Sequence[float],
                    t_est: Sequence[float] = (), z_est: Sequence[float] = (),
                    p_gauge_pa: Sequence[float] = (), *, band_mm: float = 1.0,
                    settled_frac: float = 0.4, osc_z_mm: float = 50.0) -> dict[str, Any]:
    """The control figures from plain arrays (times s, z m, pressures gauge Pa).

    Returns:
        A dict: ``z_rmse_camera_vs_mocap_mm``, ``settled_rmse_mm`` (all settled parts pooled),
        ``settled_rmse_camera_mm`` (the camera estimate against the setpoint: the controller's
        own error, without the estimator's), ``max_settled_rmse_mm``, ``max_overshoot_mm``,
        ``max_settling_time_s``,
        ``osc_p2p_50mm_mm`` (the step nearest ``osc_z_mm``, within 5 mm; max over such steps),
        ``max_pressure_gauge_pa``, ``n_steps`` and ``steps`` (a list of per-step dicts).
        A step whose settled window holds no ground-truth sample has NaN settled figures; the
        maxima leave it out, and ``n_steps_without_settled`` counts such steps.
    """
    ts, zs = np.asarray(t_sp, float), np.asarray(z_sp, float)
    tt, zt = np.asarray(t_truth, float), np.asarray(z_truth, float)
    te, ze = np.asarray(t_est, float), np.asarray(z_est, float)
    order = np.argsort(tt)
    tt, zt = tt[order], zt[order]
    out: dict[str, Any] = {}
    if len(te) and len(tt) > 1:
        inside = (te >= tt[0]) & (te <= tt[-1])
        zt_at_e = np.interp(te[inside], tt, zt)
        out['z_rmse_camera_vs_mocap_mm'] = _rmse(ze[inside] - zt_at_e) * 1000
        out['z_bias_camera_vs_mocap_mm'] = _mean(ze[inside] - zt_at_e) * 1000
    else:
        out['z_rmse_camera_vs_mocap_mm'] = math.nan
        out['z_bias_camera_vs_mocap_mm'] = math.nan
    t_end = float(tt[-1]) if len(tt) else 0.0
    # a republished setpoint stream that stops marks the end of the run (the shutdown that
    # follows, valves vented, is not part of the last step)
    if len(ts) >= 3 and np.all(np.abs(zs[-3:] - zs[-1]) < 1e-9):
        period = float(np.median(np.diff(ts[-3:])))
        t_end = min(t_end, float(ts[-1]) + period)
    steps = setpoint_steps(ts, zs, t_end)
    rows: list[dict[str, Any]] = []
    settled_err: list[np.ndarray] = []
    settled_cam: list[np.ndarray] = []
    prev_z = None
    for t0, t1, z in steps:
        sel = (tt >= t0) & (tt < t1)
        if sel.sum() < 5:
            continue
        tk, zk = tt[sel] - t0, zt[sel]
        z_from = float(zk[0]) if prev_z is None else prev_z
        size = z - z_from
        prev_z = z
        err = zk - z
        direction = 1.0 if size >= 0 else -1.0
        overshoot = max(float(np.max(direction * err)), 0.0) * 1000
        outside = np.abs(err) * 1000 > band_mm
        if outside[-1]:
            settle = math.nan
        elif outside.any():
            settle = float(tk[np.nonzero(outside)[0][-1] + 1])
        else:
            settle = 0.0
        sk = tk >= (1.0 - settled_frac) * (t1 - t0)
        settled_err.append(err[sk])
        row = {'t_start_s': t0, 'duration_s': t1 - t0, 'z_mm': z * 1000,
               'step_mm': size * 1000, 'overshoot_mm': overshoot,
               'overshoot_pct': 100 * overshoot / abs(size * 1000) if size else math.nan,
               'settling_time_s': settle, 'settled_rmse_mm': _rmse(err[sk]) * 1000,
               'settled_mean_error_mm': _mean(err[sk]) * 1000,
               'settled_p2p_mm': _ptp(zk[sk]) * 1000}
        if len(te):
            se = (te >= t0 + (1.0 - settled_frac) * (t1 - t0)) & (te < t1)
            row['settled_p2p_camera_mm'] = _ptp(ze[se]) * 1000
            # the controller's own error: its feedback (camera) against the setpoint
            row['settled_rmse_camera_mm'] = _rmse(ze[se] - z) * 1000
            settled_cam.append(ze[se] - z)
        rows.append(row)
    out['steps'] = rows
    out['n_steps'] = len(rows)
    out['n_steps_without_settled'] = sum(math.isnan(r['settled_rmse_mm']) for r in rows)
    pooled = np.concatenate(settled_err) if settled_err else np.zeros(0)
    out['settled_rmse_mm'] = _rmse(pooled) * 1000
    out['settled_rmse_camera_mm'] = (_rmse(np.concatenate(settled_cam)) * 1000
                                     if settled_cam else math.nan)
    out['max_settled_rmse_mm'] = _max(r['settled_rmse_mm'] for r in rows)
    out['max_overshoot_mm'] = _max(r['overshoot_mm'] for r in rows)
    settles = [r['settling_time_s'] for r in rows]
    out['max_settling_time_s'] = (math.nan if any(math.isnan(s) for s in settles)
                                  else max(settles, default=math.nan))
    near = [r for r in rows if abs(r['z_mm'] - osc_z_mm) <= 5.0]
    out['osc_p2p_50mm_mm'] = _max(r['settled_p2p_mm'] for r in near)
    p = np.asarray(p_gauge_pa, float)
    out['max_pressure_gauge_pa'] = float(np.max(p)) if len(p) else math.nan
    return out


def _read_bag(bag_path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(t s, z m or gauge Pa) of every topic the control figures use ((empty, empty) if absent)."""
    want = {'/elongation/setpoint': lambda m: m.point.z,
            '/estimate/position': lambda m: m.point.z,
            '/mocap/pose': lambda m: m.pose.position.z,
            '/sim/pose': lambda m: m.pose.position.z,
            '/pressure/measured': lambda m: m.fluid_pressure - P_ATM_PA,
            '/pressure/setpoint': lambda m: m.fluid_pressure - P_ATM_PA,
            '/sim/pressure': lambda m: m.fluid_pressure - P_ATM_PA}
    got = read_series(bag_path, want, sort=False)
    empty = (np.zeros(0), np.zeros(0))
    return {k: (got[k].t_s, got[k].values) if k in got else empty for k in want}


def control_report(bag_path: str | Path, out_dir: str | Path | None = None,
                   **kwargs: Any) -> dict[str, Any]:
    """The control figures of a closed-loop bag; with ``out_dir`` also ``control.png``.

    Args:
        bag_path: a recording with /elongation/setpoint, /mocap/pose (or /sim/pose) and
            ideally /estimate/position and /pressure/measured.
        out_dir: where to write the figure (created); None: no figure.
        **kwargs: passed to :func:`control_metrics` (``band_mm``, ``settled_frac``).

    Returns:
        The dict of :func:`control_metrics`, plus ``truth_topic``, ``figure`` (path or None).

    Raises:
        BagError: the bag has no setpoints or no ground truth.
    """
    d = _read_bag(bag_path)
    if not len(d['/elongation/setpoint'][0]):
        raise MissingTopicError(f'{bag_path}: no /elongation/setpoint messages '
                                '(not a control run)')
    truth = '/mocap/pose' if len(d['/mocap/pose'][0]) else '/sim/pose'
    if not len(d[truth][0]):
        raise MissingTopicError(f'{bag_path}: no /mocap/pose or /sim/pose for ground truth')
    t0 = float(d['/elongation/setpoint'][0][0])
    sh = {k: (t - t0, v) for k, (t, v) in d.items()}
    pressure = sh['/pressure/measured'] if len(sh['/pressure/measured'][0]) \
        else sh['/sim/pressure']
    res = control_metrics(*sh['/elongation/setpoint'], *sh[truth], *sh['/estimate/position'],
                          pressure[1], **kwargs)
    res['truth_topic'] = truth
    if len(sh['/sim/pressure'][0]):
        res['max_sim_pressure_gauge_pa'] = float(np.max(sh['/sim/pressure'][1]))
    res['figure'] = None
    if out_dir is not None:
        res['figure'] = str(plot_control(sh, truth, Path(out_dir) / 'control.png'))
    return res


def plot_control(series: dict[str, tuple[np.ndarray, np.ndarray]], truth: str,
                 path: Path) -> Path:
    """Setpoint, camera estimate and ground truth over time (mm), pressure below (Pa)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(10, 6), sharex=True,
                                  gridspec_kw={'height_ratios': [3, 1]})
    t, z = series['/elongation/setpoint']
    t_end = max(float(series[truth][0][-1]), float(t[-1]))
    ax.step(np.append(t, t_end), np.append(z, z[-1]) * 1000, where='post', color='k',
            lw=1.2, label='setpoint')
    te, ze = series['/estimate/position']
    if len(te):
        ax.plot(te, ze * 1000, color='tab:orange', lw=0.8, label='camera estimate')
    ax.plot(series[truth][0], series[truth][1] * 1000, color='tab:blue', lw=0.8,
            label='mocap' if truth == '/mocap/pose' else 'sim truth')
    ax.set_ylabel('z (mm)')
    ax.legend(loc='best')
    ax.grid(alpha=0.3)
    for topic, label in (('/pressure/setpoint', 'setpoint'), ('/pressure/measured', 'measured')):
        tp, p = series[topic]
        if len(tp):
            axp.plot(tp, p, lw=0.8, label=label)
    axp.set_ylabel('p gauge (Pa)')
    axp.set_xlabel('t (s)')
    axp.legend(loc='best')
    axp.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
