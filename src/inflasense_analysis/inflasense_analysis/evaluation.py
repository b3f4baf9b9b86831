"""Figures of an evaluation: camera estimates and ToF ranges against the bag's ground truth.

Pure functions over arrays (stamps in int ns, positions in m) plus the bag reading they need;
the replay through the real nodes is in :mod:`inflasense_analysis.replay`.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_bag.bagio import BagReader, require_topics
from inflasense_bag.series import read_series
from inflasense_estimator.dataset import (
    TRUTH_TOPIC,
    interpolate_truth,
    read_truth,
)
from inflasense_estimator.shape import quat_to_rotvec_deg, tilt_error_deg

TOF_TOPIC = '/tof/range'
ESTIMATE_TOPIC = '/estimate/position'
SETPOINT_TOPIC = '/elongation/setpoint'
#: The paper's ToF experiment: no lateral motion for the first 19 s of a `lateral` run.
LATERAL_UNDISTURBED_S = 19.0


def bag_custom_data(path: str | Path) -> dict[str, str]:
    """The ``custom_data`` of a bag's metadata.yaml (empty if none or unreadable)."""
    import yaml
    meta = Path(path) / 'metadata.yaml'
    try:
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
    except (OSError, AttributeError, yaml.YAMLError):
        return {}
    custom = info.get('custom_data') or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


GENERATOR_META = 'generate.json'


def generator_metadata(path: str | Path) -> dict[str, str]:
    """What ``inflasense generate`` wrote beside the bag (empty for a recording)."""
    try:
        meta = json.loads((Path(path) / GENERATOR_META).read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in meta.items()} if isinstance(meta, dict) else {}


#: custom_data keys that may hold the undisturbed span (s) and the scenario name.
SPAN_KEYS = ('inflasense.undisturbed_s', 'inflasense.undisturbed_until_s', 'undisturbed_until_s',
             'undisturbed_s')
SCENARIO_KEYS = ('inflasense.scenario', 'scenario')


def undisturbed_span_s(path: str | Path) -> float | None:
    """Seconds from the bag start without lateral disturbance, if the bag says (else None).

    Reads the span from the metadata's ``custom_data`` (``inflasense.undisturbed_s``) or from
    the ``generate.json`` that ``inflasense generate`` writes beside it (the scenario's
    ``undisturbed_until_s``), or takes 19 s for a bag whose scenario is ``lateral``.
    """
    custom = {**generator_metadata(path), **bag_custom_data(path)}
    for key in SPAN_KEYS:
        if key in custom:
            try:
                return float(custom[key])
            except ValueError:
                return None
    if any(custom.get(k) == 'lateral' for k in SCENARIO_KEYS):
        return LATERAL_UNDISTURBED_S
    return None


def bag_topics(path: str | Path) -> tuple[dict[str, tuple[str, int]], int]:
    """(topic -> (type, count), start ns) of a bag."""
    with BagReader(path) as bag:
        return bag.topics, bag.start_ns


def _point_or_range(msg: Any) -> float | tuple[float, float, float]:
    if hasattr(msg, 'range'):
        return float(msg.range)
    return (msg.point.x, msg.point.y, msg.point.z)


def read_stamped(path: str | Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps (int64 ns) and values of a topic of PointStamped (m) or Range (m).

    Returns:
        (stamps (n,), values (n, 3) for points or (n,) for ranges), sorted by stamp.
    """
    s = read_series(path, {topic: _point_or_range}).get(topic)
    if s is None:
        return np.zeros(0, np.int64), np.zeros(0)
    return s.t_ns, s.values


#: below this true elongation the paper's lighting changes and its estimate gets worse (mm)
LOW_ELONGATION_MM = 20.0
#: bins of the error-vs-elongation figures (mm)
ELONGATION_BINS_MM = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 110.0)


def rmse(err: np.ndarray) -> float:
    """Root mean square over the finite entries (NaN if none)."""
    err = np.asarray(err, dtype=np.float64)
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err ** 2))) if err.size else float('nan')


@dataclass
class CameraEval:
    """Camera estimates matched to ground truth by stamp (mm)."""

    stamps_ns: np.ndarray             # every image stamp of the bag
    estimate_mm: np.ndarray           # (n, 3), NaN where no estimate arrived
    truth_mm: np.ndarray              # (n, 3), NaN where no ground truth
    latency_ms: np.ndarray            # per received estimate (may be empty)
    duration_s: float = float('nan')  # wall time of the replay

    @property
    def frames(self) -> int:
        return int(self.stamps_ns.size)

    @property
    def estimated(self) -> int:
        return int(np.isfinite(self.estimate_mm).any(axis=1).sum())

    @property
    def with_truth(self) -> np.ndarray:
        return np.isfinite(self.truth_mm).all(axis=1)

    def errors_mm(self) -> np.ndarray:
        return self.estimate_mm - self.truth_mm

    def by_elongation(self, edges_mm: Sequence[float] = ELONGATION_BINS_MM
                      ) -> dict[str, Any]:
        """RMSE per axis below and from 20 mm of true elongation (the paper's lighting limit)
        and per elongation bin: ``{'below_20mm': {...}, 'from_20mm': {...}, 'bins': [...]}``
        (``None`` where no frame falls)."""
        err = self.errors_mm()
        both = np.isfinite(err).all(axis=1)
        z = self.truth_mm[:, 2]

        def part(sel: np.ndarray) -> dict[str, Any]:
            sel = sel & both
            n = int(sel.sum())
            return {'frames': n,
                    **{a: rmse(err[sel, i]) if n else None for i, a in enumerate('xyz')}}
        with np.errstate(invalid='ignore'):
            low = z < LOW_ELONGATION_MM
            bins = [{'from_mm': float(a), 'to_mm': float(b), **part((z >= a) & (z < b))}
                    for a, b in zip(edges_mm[:-1], edges_mm[1:], strict=True)]
        return {'below_20mm': part(low), 'from_20mm': part(~low & np.isfinite(z)),
                'bins': bins}

    def summary(self, t0_ns: int, split_s: float | None = None) -> dict[str, Any]:
        err = self.errors_mm()
        both = np.isfinite(err).all(axis=1)
        norm = np.linalg.norm(err[both], axis=1)
        lat = self.latency_ms
        out: dict[str, Any] = {
            'frames': self.frames, 'estimated': self.estimated,
            'missing': self.frames - self.estimated,
            'no_ground_truth': int((~self.with_truth).sum()),
            'rmse_mm': {a: rmse(err[both, i]) for i, a in enumerate('xyz')},
            'max_error_mm': {**{a: float(np.max(np.abs(err[both, i]))) if both.any()
                                else float('nan') for i, a in enumerate('xyz')},
                             'norm': float(norm.max()) if norm.size else float('nan')},
            'latency_ms': {'p50': _pct(lat, 50), 'p99': _pct(lat, 99), 'max': _pct(lat, 100),
                           'n': int(lat.size)},
        }
        if np.isfinite(self.duration_s) and self.duration_s > 0:
            out['rate_hz'] = self.estimated / self.duration_s
        out['by_elongation'] = self.by_elongation()
        if split_s is not None:
            before = (self.stamps_ns - t0_ns) <= split_s * 1e9
            out['z_rmse_mm_undisturbed'] = rmse(err[both & before, 2])
            out['z_rmse_mm_disturbed'] = rmse(err[both & ~before, 2])
        return out


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if np.asarray(values).size else float('nan')


def camera_eval(path: str | Path, stamps_ns: np.ndarray, estimates: dict[int, np.ndarray],
                latency_ms: np.ndarray, duration_s: float = float('nan')) -> CameraEval:
    """Match estimates (image stamp ns -> position m) to the bag's ground truth at the stamps."""
    t_truth, p_truth = read_truth(path)
    truth_m, _ok = interpolate_truth(t_truth, p_truth, stamps_ns)
    est = np.full((stamps_ns.size, 3), np.nan)
    for k, t in enumerate(stamps_ns.tolist()):
        if t in estimates:
            est[k] = estimates[t]
    return CameraEval(stamps_ns, est * 1000.0, truth_m * 1000.0,
                      np.asarray(latency_ms, dtype=np.float64), duration_s)


@dataclass
class TofEval:
    """Calibrated ToF z against ground truth at the ToF stamps (mm)."""

    stamps_ns: np.ndarray
    z_mm: np.ndarray
    truth_mm: np.ndarray
    summary: dict[str, Any] = field(default_factory=dict)


def tof_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(stamps ns, raw range m, ground-truth z m, bag start ns) of the ToF samples with truth."""
    topics, start = bag_topics(path)
    require_topics(path, topics, [TOF_TOPIC, TRUTH_TOPIC])
    t, r = read_stamped(path, TOF_TOPIC)
    t_truth, p_truth = read_truth(path)
    pos, ok = interpolate_truth(t_truth, p_truth, t)
    return t[ok], r[ok], pos[ok, 2], start


def tof_eval(path: str | Path, calibration: Any, split_s: float | None) -> TofEval:
    """ToF z RMSE over the bag, and before/after ``split_s`` (s from the bag start)."""
    t, r, z, start = tof_pairs(path)
    zc = calibration.apply(r) * 1000.0
    err = zc - z * 1000.0
    s: dict[str, Any] = {'samples': int(t.size), 'invalid': int((~np.isfinite(zc)).sum()),
                         'z_rmse_mm': rmse(err)}
    if split_s is not None:
        before = (t - start) <= split_s * 1e9
        s['z_rmse_mm_undisturbed'] = rmse(err[before])
        s['z_rmse_mm_disturbed'] = rmse(err[~before])
    return TofEval(t, zc, z * 1000.0, s)


def format_table(result: dict[str, Any]) -> str:
    """The evaluation as a printed table."""
    cam = result.get('camera')
    lines = [f'bag: {result["bag"]}']
    if cam:
        r, mx, lat = cam['rmse_mm'], cam['max_error_mm'], cam['latency_ms']
        lines += [
            f'frames {cam["frames"]}, estimated {cam["estimated"]}, missing {cam["missing"]}, '
            f'without ground truth {cam["no_ground_truth"]}',
            f'{"":24}{"x":>9}{"y":>9}{"z":>9}',
            f'{"camera RMSE (mm)":24}{r["x"]:9.3f}{r["y"]:9.3f}{r["z"]:9.3f}',
            f'{"camera max |err| (mm)":24}{mx["x"]:9.3f}{mx["y"]:9.3f}{mx["z"]:9.3f}'
            f'   (max norm {mx["norm"]:.3f})',
            f'latency image -> estimate: p50 {lat["p50"]:.2f} ms, p99 {lat["p99"]:.2f} ms '
            f'({lat["n"]} estimates)' if lat['n'] else
            'latency image -> estimate: not measured (a recording holds no receipt times; '
            'a replay with --model measures it)',
        ]
        if 'rate_hz' in cam:
            lines.append(f'estimates per second during the replay: {cam["rate_hz"]:.1f}')
        if cam['missing']:
            lines.append(f'WARNING: {cam["missing"]} of {cam["frames"]} frames got no estimate')
    split = result.get('undisturbed_s')
    tof = result.get('tof')
    if split is not None and (cam or tof):
        lines.append(f'z RMSE (mm), undisturbed (first {split:g} s) / laterally disturbed:')
        if cam:
            lines.append(f'  camera {cam["z_rmse_mm_undisturbed"]:8.3f} / '
                         f'{cam["z_rmse_mm_disturbed"]:8.3f}')
        if tof:
            lines.append(f'  ToF    {tof["z_rmse_mm_undisturbed"]:8.3f} / '
                         f'{tof["z_rmse_mm_disturbed"]:8.3f}')
    elif tof:
        lines.append(f'ToF z RMSE {tof["z_rmse_mm"]:.3f} mm ({tof["samples"]} samples)')
    shape, pose, unc, ood = (result.get(k) for k in ('shape', 'pose', 'uncertainty', 'ood'))
    if shape:
        lines.append('shape: layer centre RMSE (mm) ' + ' / '.join(
            f'{v:.2f}' for v in shape['rmse_mm']) + ', tilt RMSE (deg) ' + ' / '.join(
            f'{v:.2f}' for v in shape['tilt_rmse_deg']) + ' (base up, the lid last)')
    if pose:
        r = pose['rmse_mm']
        lines.append(f'pose: RMSE x {r["x"]:.3f} y {r["y"]:.3f} z {r["z"]:.3f} mm, lid tilt '
                     f'{pose["tilt_rmse_deg"]:.2f} deg')
    if unc:
        c = unc['coverage_90']
        lines.append(f'90 % intervals hold the truth: x {c["x"]:.1%} y {c["y"]:.1%} '
                     f'z {c["z"]:.1%}')
    if ood:
        parts = [f'guard flagged {ood["flagged"]} of {ood["frames"]} frames']
        if ood['false_alarm_rate'] is not None:
            parts.append(f'false alarms {ood["false_alarm_rate"]:.2%} of '
                         f'{ood["ordinary_frames"]} ordinary frames')
        if ood['detection_rate'] is not None:
            parts.append(f'detected {ood["detection_rate"]:.1%} of {ood["faulted_frames"]} '
                         f'frames under fault {ood["fault"]}')
        lines.append(', '.join(parts))
    ctrl = result.get('control')
    if ctrl:
        lines.append('control: ' + ', '.join(
            f'{k} {v:.3f}' for k, v in ctrl.items() if isinstance(v, float)))
    return '\n'.join(lines)


def json_safe(v: Any) -> Any:
    """``v`` (dicts, lists, tuples, numbers, numpy scalars) with NaN and infinities as None and
    numpy scalars as Python numbers: what strict JSON can hold."""
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_json(path: str | Path, result: dict[str, Any]) -> None:
    """Write the result (NaN as null, so the file is strict JSON)."""
    Path(path).write_text(json.dumps(json_safe(result), indent=2) + '\n')


def flatten_for_json(result: dict[str, Any]) -> dict[str, Any]:
    """The --json layout: the camera figures at the top level, the rest beside them."""
    out = {k: v for k, v in result.items() if k != 'camera'}
    out.update(result.get('camera') or {})
    return out


# -- the shape, the pose, the intervals and the guard ------------------------------------------

#: generate.json keys of a simulator fault (the unseen condition) and its onset (s)
FAULT_KEY, FAULT_AT_KEY = 'fault', 'fault_at_s'
#: the fault that moves the plant beyond the training range (its faulted frames are those out
#: of the range, not all after the onset)
RANGE_FAULT = 'overpush'
#: central interval whose coverage is reported, and its half-width in sigmas
COVERAGE_LEVEL, Z90 = 0.90, 1.6448536269514722


def _rows(extra: dict[int, np.ndarray], stamps_ns: np.ndarray, width: int) -> np.ndarray:
    out = np.full((stamps_ns.size, width), np.nan)
    for k, t in enumerate(stamps_ns.tolist()):
        row = extra.get(t)
        if row is not None and row.size == width:
            out[k] = row
    return out


@dataclass
class ShapeEval:
    """The shape head's and the guard's outputs matched to ground truth at the image stamps.

    Arrays per image stamp, NaN where missing: ``shape_est``/``shape_true`` (n, L, 6: centre mm,
    rotation vector deg), ``pose_est`` (n, 3 mm), ``pose_std`` (n, 3 mm), ``pose_rv`` (n, 3
    deg), ``poi_true`` (n, 3 mm), ``lid_true_rv`` (n, 3 deg), ``quality`` (n, 3: score,
    threshold, flagged), ``faulted`` (n,) bool.
    """

    stamps_ns: np.ndarray
    shape_est: np.ndarray
    shape_true: np.ndarray
    pose_est: np.ndarray
    pose_std: np.ndarray
    pose_rv: np.ndarray
    poi_true: np.ndarray
    lid_true_rv: np.ndarray
    quality: np.ndarray
    faulted: np.ndarray
    fault: str = ''
    fault_at_s: float | None = None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        n_layers = self.shape_est.shape[1]
        have_shape = (np.isfinite(self.shape_est).all(axis=(1, 2))
                      & np.isfinite(self.shape_true).all(axis=(1, 2)))
        if have_shape.any():
            d = self.shape_est[have_shape] - self.shape_true[have_shape]
            out['shape'] = {
                'frames': int(have_shape.sum()),
                'rmse_mm': [float(np.sqrt(np.mean(np.sum(d[:, i, :3] ** 2, axis=1))))
                            for i in range(n_layers)],
                'rmse_axis_mm': [{a: rmse(d[:, i, j]) for j, a in enumerate('xyz')}
                                 for i in range(n_layers)],
                'tilt_rmse_deg': [rmse(tilt_error_deg(self.shape_est[have_shape, i, 3:],
                                                 self.shape_true[have_shape, i, 3:]))
                                  for i in range(n_layers)]}
        have_pose = np.isfinite(self.pose_est).all(axis=1) & np.isfinite(self.poi_true).all(1)
        if have_pose.any():
            err = self.pose_est[have_pose] - self.poi_true[have_pose]
            std = self.pose_std[have_pose]
            tilt = tilt_error_deg(self.pose_rv[have_pose], self.lid_true_rv[have_pose])
            out['pose'] = {'frames': int(have_pose.sum()),
                           'rmse_mm': {a: rmse(err[:, i]) for i, a in enumerate('xyz')},
                           'tilt_rmse_deg': rmse(tilt)}
            inside = np.abs(err) <= Z90 * std
            out['uncertainty'] = {
                'level': COVERAGE_LEVEL,
                'coverage_90': {a: float(inside[:, i].mean()) for i, a in enumerate('xyz')},
                'mean_std_mm': {a: float(std[:, i].mean()) for i, a in enumerate('xyz')},
                'frames': int(have_pose.sum())}
        have_q = np.isfinite(self.quality[:, 2])
        if have_q.any():
            flagged = self.quality[:, 2] == 1.0
            ordinary = have_q & ~self.faulted
            bad = have_q & self.faulted
            out['ood'] = {
                'frames': int(have_q.sum()), 'flagged': int(flagged[have_q].sum()),
                'threshold': float(np.nanmedian(self.quality[have_q, 1])),
                'score_p50': float(np.nanmedian(self.quality[have_q, 0])),
                'fault': self.fault or None, 'fault_at_s': self.fault_at_s,
                'ordinary_frames': int(ordinary.sum()), 'faulted_frames': int(bad.sum()),
                'false_alarm_rate': float(flagged[ordinary].mean()) if ordinary.any() else None,
                'detection_rate': float(flagged[bad].mean()) if bad.any() else None}
        return out


def fault_of(path: str | Path) -> tuple[str, float | None]:
    """(fault name or '', onset s) of a generated data set (from its generate.json)."""
    meta = generator_metadata(path)
    name = meta.get(FAULT_KEY, '') or ''
    try:
        at = float(meta[FAULT_AT_KEY]) if name else None
    except (KeyError, ValueError):
        at = None
    return ('' if name in ('None', 'none') else name), at


def shape_eval(path: str | Path, stamps_ns: np.ndarray, extra: dict[str, dict[int, np.ndarray]],
               train_range_mm: dict[str, Sequence[float]] | None = None) -> ShapeEval | None:
    """Match the replay's /estimate/pose, /estimate/shape and /estimate/quality to the bag's
    /mocap/shape and /mocap/pose at the image stamps (None if the estimator published none).

    Faulted frames: after the onset of the bag's simulator fault; for ``overpush``, those whose
    true point of interest is outside ``train_range_mm`` (the model's training range of x, y).
    """
    from inflasense_estimator.dataset import read_shape
    if not extra:
        return None
    n = stamps_ns.size
    truth = read_shape(path)
    n_layers = 0
    if 'shape' in extra and extra['shape']:
        n_layers = next(iter(extra['shape'].values())).size // 7
    elif truth is not None:
        n_layers = truth[1].shape[1] // 6
    shape_true = np.full((n, n_layers, 6), np.nan)
    if truth is not None and n_layers and truth[1].shape[1] == 6 * n_layers:
        vals, _ok = interpolate_truth(truth[0], truth[1], stamps_ns)
        shape_true = vals.reshape(n, n_layers, 6)
    shape_est = np.full((n, n_layers, 6), np.nan)
    if n_layers and 'shape' in extra:
        raw = _rows(extra['shape'], stamps_ns, 7 * n_layers).reshape(n, n_layers, 7)
        shape_est[:, :, :3] = raw[:, :, :3] * 1000.0
        rv = quat_to_rotvec_deg(raw[:, :, 3:].reshape(-1, 4))
        shape_est[:, :, 3:] = rv.reshape(n, n_layers, 3)
    pose = _rows(extra.get('pose', {}), stamps_ns, 13)
    t_truth, p_truth = read_truth(path)
    poi_true = interpolate_truth(t_truth, p_truth, stamps_ns)[0] * 1000.0
    if n_layers and np.isfinite(shape_true[:, -1, 3:]).any():
        lid_true_rv = shape_true[:, -1, 3:].copy()       # the lid of /mocap/shape
    else:   # the marker frame's orientation, as rotation vectors before interpolating them
        q = read_series(path, {TRUTH_TOPIC: lambda m: (
            m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
            m.pose.orientation.w)})[TRUTH_TOPIC]
        lid_true_rv = interpolate_truth(q.t_ns, quat_to_rotvec_deg(q.values), stamps_ns)[0]
    quality = _rows(extra.get('quality', {}), stamps_ns, 3)
    fault, at = fault_of(path)
    faulted = np.zeros(n, bool)
    if fault and at is not None:
        try:     # the onset's stamp as generate wrote it, else from the bag's start
            onset = int(generator_metadata(path)['fault_at_ns'])
        except (KeyError, ValueError):
            onset = bag_topics(path)[1] + int(round(at * 1e9))
        faulted = stamps_ns >= onset
        if fault == RANGE_FAULT and train_range_mm:
            out = np.zeros(n, bool)
            for i, a in enumerate('xy'):
                lo, hi = train_range_mm.get(a, (-np.inf, np.inf))
                with np.errstate(invalid='ignore'):
                    out |= (poi_true[:, i] < lo) | (poi_true[:, i] > hi)
            faulted &= out
    return ShapeEval(stamps_ns, shape_est, shape_true, pose[:, :3] * 1000.0,
                     np.sqrt(np.clip(pose[:, 7:10], 0.0, None)) * 1000.0,
                     quat_to_rotvec_deg(pose[:, 3:7]), poi_true, lid_true_rv, quality, faulted,
                     fault, at)
