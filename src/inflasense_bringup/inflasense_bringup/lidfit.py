"""Studies of the lid's dot fit (:mod:`inflasense_estimator.lidfit`): ``inflasense lidfit``.

* :func:`study_sim`: renders a lateral run of the simulator (every nuisance on) with the lid
  painted as ``lid_layout`` says, and fits every ``every``-th frame from a start a few mm and
  degrees off the truth (a stand-in for the shape head's estimate, so the fit is judged alone).
* :func:`study_bag`: fits every ``every``-th image of a bag that the simulator generated, from
  the shape head's own estimate of a model, and compares the head's lid tilt, the fit's, and
  the two together (the fit where it is accepted, the head elsewhere) with /mocap/shape.

Both report per band of the lid's height (:meth:`StudyResult.summary`).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from inflasense_common.errors import ConfigError
from inflasense_estimator.lidfit import FisheyeCamera, LidFitter, matrix_rotvec
from inflasense_estimator.shape import tilt_error_deg


@dataclass
class StudyResult:
    """Per fitted frame: the lid's true height (mm), the tilt errors of the start and of the fit
    (deg), the fit's centre error (mm, x y z), matched dots and acceptance."""

    source: str
    lid_layout: str
    z_mm: list[float] = field(default_factory=list)
    start_tilt_err: list[float] = field(default_factory=list)
    tilt_err: list[float] = field(default_factory=list)
    centre_err: list[list[float]] = field(default_factory=list)
    start_centre_err: list[list[float]] = field(default_factory=list)
    matched: list[int] = field(default_factory=list)
    accepted: list[bool] = field(default_factory=list)
    fit_s: list[float] = field(default_factory=list)
    tracked: list[bool] = field(default_factory=list)

    def add(self, z_mm: float, truth: np.ndarray, start: np.ndarray, fit, fit_s: float) -> None:
        """One frame: the lid's truth and start (centre mm, rotation vector deg), its fit and
        the fit's wall time (s, detection included)."""
        self.fit_s.append(float(fit_s))
        self.tracked.append(bool(fit.tracked))
        self.z_mm.append(float(z_mm))
        self.start_tilt_err.append(float(tilt_error_deg(start[3:6], truth[3:6])[0]))
        self.tilt_err.append(float(tilt_error_deg(fit.rotvec_deg, truth[3:6])[0]))
        self.centre_err.append([float(v) for v in fit.centre_mm - truth[:3]])
        self.start_centre_err.append([float(v) for v in start[:3] - truth[:3]])
        self.matched.append(int(fit.matched))
        self.accepted.append(bool(fit.accepted))

    def summary(self, bands_mm: Sequence[float] = (0.0, 30.0, 40.0)) -> list[dict]:
        """Per band of the lid's height (above ``z`` mm): frames, accepted fits, their tilt RMSE
        and median (deg) and centre RMSE per axis (mm), the start's tilt RMSE and 3-D centre
        RMSE, and the tilt and 3-D centre RMSE of all frames with the accepted fits and the
        start elsewhere."""
        z = np.asarray(self.z_mm)
        acc = np.asarray(self.accepted, bool)
        te, t0 = np.asarray(self.tilt_err), np.asarray(self.start_tilt_err)
        ce = np.asarray(self.centre_err).reshape(-1, 3)
        c0 = np.asarray(self.start_centre_err).reshape(-1, 3)
        c_fused = np.where(acc[:, None], ce, c0)

        def rmse(v: np.ndarray) -> float:
            return float(np.sqrt(np.mean(v ** 2))) if v.size else float('nan')
        out = []
        for lo in bands_mm:
            m = z > lo
            a = m & acc
            out.append({'above_mm': float(lo), 'frames': int(m.sum()), 'accepted': int(a.sum()),
                        'tracked': int((m & np.asarray(self.tracked, bool)).sum()),
                        'tilt_rmse_deg': rmse(te[a]),
                        'tilt_median_deg': float(np.median(te[a])) if a.any() else float('nan'),
                        'centre_rmse_mm': [rmse(ce[a, k]) for k in range(3)],
                        'start_tilt_rmse_deg': rmse(t0[m]),
                        'with_start_tilt_rmse_deg': rmse(np.where(acc, te, t0)[m]),
                        'start_centre_rmse_3d_mm': rmse(np.linalg.norm(c0[m], axis=1)),
                        'with_start_centre_rmse_3d_mm': rmse(np.linalg.norm(c_fused[m], axis=1))})
        return out


def fitter_for(camera: FisheyeCamera, lid_layout: str, pattern_seed: int | None = None
               ) -> LidFitter:
    """The fitter for the simulated actuator's lid painted as ``lid_layout``, seen by
    ``camera``."""
    from inflasense_sim import pattern
    seed = pattern.PATTERN_SEED if pattern_seed is None else pattern_seed
    return pattern.lid_pattern(lid_layout, seed).fitter(camera)


def sim_fitter(renderer) -> LidFitter:
    """The fitter for a simulated camera: its calibration, its turn in the seat, and the lid's
    layout it paints."""
    cam = FisheyeCamera.from_camera_info(renderer.camera_info(), renderer.mount_rotation)
    return fitter_for(cam, renderer.lid_layout, renderer.pattern_seed)


def _rotvec_deg(tilt_x: float, tilt_y: float) -> np.ndarray:
    from inflasense_sim.camera_model import rotation
    return matrix_rotvec(rotation(tilt_x, tilt_y))


def study_sim(seed: int = 13, frames: int = 500, every: int = 10, lid_layout: str = 'dense',
              start_mm: float = 3.0, start_deg: float = 3.0, lower_mm: float = 1.0,
              lower_deg: float = 2.0, track: bool = False,
              progress: Callable[[int], None] | None = None) -> StudyResult:
    """Fit the lid on every ``every``-th of ``frames`` frames of a lateral run (``seed``).

    The start is the truth moved by normal errors of ``start_mm`` per axis and ``start_deg``
    per tilt axis, the lower rings' poses the truth moved by ``lower_mm`` and ``lower_deg``
    (drawn from a generator seeded by ``seed``). With ``track`` each fit starts from the
    previous frame's where that was accepted (:meth:`LidFitter.fit`). ``progress`` gets the
    frames fitted so far.
    """
    from inflasense_sim.camera_model import FisheyeRenderer
    from inflasense_sim.dataset import GenerateSpec, simulate_states

    ren = FisheyeRenderer(seed=seed, lid_layout=lid_layout)
    fitter = sim_fitter(ren)
    rng = np.random.default_rng([seed, 31])
    out = StudyResult(source=f'lateral run, seed {seed}', lid_layout=lid_layout)
    fit = None
    for idx, st in simulate_states(GenerateSpec('lateral', frames=frames, seed=seed), every):
        img = ren.render(st, np.random.default_rng([seed, idx, 1]))
        poses = [np.r_[q.x * 1e3, q.y * 1e3, q.z * 1e3, _rotvec_deg(q.tilt_x, q.tilt_y)]
                 for q in st.layers]
        noise = [np.r_[rng.normal(0.0, s_mm, 3), rng.normal(0.0, s_deg, 2), 0.0]
                 for s_mm, s_deg in ([(start_mm, start_deg)]
                                     + [(lower_mm, lower_deg)] * (len(poses) - 1))]
        start = poses[-1] + noise[0]
        lower = [q + e for q, e in zip(poses[:-1], noise[1:], strict=True)]
        t0 = time.perf_counter()
        fit = fitter.fit(img, start, lower, fit if track else None)
        out.add(poses[-1][2], poses[-1], start, fit, time.perf_counter() - t0)
        if progress is not None:
            progress(len(out.z_mm))
    return out


def study_bag(bag: str | Path, model_path: str | Path, every: int = 1, track: bool = False,
              progress: Callable[[int], None] | None = None) -> StudyResult:
    """Fit the lid on every ``every``-th image of a simulated bag from the shape head's estimate
    of the model at ``model_path``; the truth is the bag's /mocap/shape. ``track`` as in
    :func:`study_sim`.

    Raises:
        ConfigError: a bag the simulator did not generate (its camera's turn and the lid's
            layout come from its ``generate.json``), or a model without a shape head.
    """
    from inflasense_bag.bagio import BagReader, deserialize
    from inflasense_common.images import image_to_array
    from inflasense_common.stamps import to_ns
    from inflasense_estimator.dataset import interpolate_truth, read_shape
    from inflasense_estimator.model import PositionModel
    from inflasense_estimator.shape import layer_slice
    from inflasense_features.features import extract_features
    from inflasense_sim.camera_model import mount_rotation
    from inflasense_sim.dataset import META_FILE

    meta_file = Path(bag) / META_FILE
    if not meta_file.is_file():
        raise ConfigError(f'{bag}: no {META_FILE}: the lid fit needs a bag that inflasense '
                          'generate wrote (its camera and lid layout)')
    try:
        meta = json.loads(meta_file.read_text())
    except ValueError as exc:
        raise ConfigError(f'{meta_file}: not JSON ({exc})') from None
    if not isinstance(meta, dict):
        raise ConfigError(f'{meta_file}: not a JSON object')
    yaw = meta.get('camera_mount_yaw_rad')
    if yaw is None:
        raise ConfigError(f"{bag}: its {META_FILE} does not say how the camera is turned in "
                          'its seat')
    layout = meta.get('lid_layout', 'paper')
    model = PositionModel.load(model_path)
    if model.shape is None:
        raise ConfigError(f'{model_path}: the model has no shape head (train it on bags with '
                          '/mocap/shape)')
    shape = read_shape(bag)
    if shape is None:
        raise ConfigError(f'{bag}: no /mocap/shape to compare with')
    n = model.shape.n_layers
    out = StudyResult(source=f'{bag} with {model_path}', lid_layout=layout)
    with BagReader(bag) as reader:
        info = next(reader.messages(['/camera/camera_info']), None)
        if info is None:
            raise ConfigError(f'{bag}: no /camera/camera_info (the camera\'s calibration)')
        info = deserialize(info.data, info.msgtype)
        try:
            cam = FisheyeCamera.from_camera_info(info, mount_rotation(float(yaw)))
        except ValueError as exc:
            raise ConfigError(f'{bag}: /camera/camera_info: {exc}') from None
        fitter = fitter_for(cam, layout)
        fit = None
        for k, m in enumerate(reader.messages(['/camera/image_raw'])):
            if k % every:
                continue
            msg = deserialize(m.data, m.msgtype)
            t = np.array([to_ns(msg.header.stamp)], dtype=np.int64)
            truth, ok = interpolate_truth(shape[0], shape[1], t)
            if not ok[0]:
                continue
            img = image_to_array(msg)
            vec = extract_features(img, model.S).astype(np.float32).astype(np.float64)
            y = model.estimate(model.standardize(vec[None])).shape[0]
            est = [y[layer_slice(i)] for i in range(n)]
            true_lid = truth[0][6 * (n - 1):6 * n]     # /mocap/shape: 6 numbers a layer
            t0 = time.perf_counter()
            fit = fitter.fit(img, est[-1], est[:-1], fit if track else None)
            out.add(true_lid[2], true_lid, est[-1], fit, time.perf_counter() - t0)
            if progress is not None:
                progress(len(out.z_mm))
    if not out.z_mm:
        raise ConfigError(f'{bag}: no image with /mocap/shape at its stamp')
    return out


__all__ = ['StudyResult', 'fitter_for', 'sim_fitter', 'study_bag', 'study_sim']
