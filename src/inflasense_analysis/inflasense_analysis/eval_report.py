"""PNG plots of an evaluation (matplotlib, Agg backend): the paper's Fig. 6 (x, y, z estimated
against ground truth over time), the error distribution and the ToF comparison (Fig. 5)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def write_report(out_dir: str | Path, camera: Any = None, tof: Any = None, t0_ns: int = 0,
                 split_s: float | None = None) -> list[Path]:
    """Write the plots of a :class:`CameraEval` and/or :class:`TofEval`; returns the files."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    if camera is not None and camera.frames:
        t = (camera.stamps_ns - t0_ns) / 1e9
        fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        for i, (ax, name) in enumerate(zip(axes, 'xyz', strict=True)):
            ax.plot(t, camera.truth_mm[:, i], 'k-', lw=1.2, label='motion capture')
            ax.plot(t, camera.estimate_mm[:, i], '.', ms=2.5, color='tab:blue',
                    label='camera estimate')
            if split_s is not None:
                ax.axvline(split_s, color='grey', ls='--', lw=0.8)
            ax.set_ylabel(f'{name} (mm)')
        axes[0].legend(loc='upper right', fontsize=8)
        axes[-1].set_xlabel('time (s)')
        fig.suptitle('Camera estimate vs ground truth (cf. the paper, Fig. 6)')
        fig.tight_layout()
        files.append(out / 'estimate_vs_truth.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)

        err = camera.errors_mm()
        fig, axes = plt.subplots(1, 3, figsize=(10, 3.2), sharey=True)
        for i, (ax, name) in enumerate(zip(axes, 'xyz', strict=True)):
            e = err[:, i][np.isfinite(err[:, i])]
            if e.size:
                ax.hist(e, bins=40, color='tab:blue', alpha=0.8)
                ax.set_title(f'{name}: RMSE {np.sqrt(np.mean(e ** 2)):.2f} mm', fontsize=9)
            ax.set_xlabel(f'{name} error (mm)')
        axes[0].set_ylabel('frames')
        fig.tight_layout()
        files.append(out / 'error_distribution.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)

        by = camera.by_elongation()
        mids = [0.5 * (b['from_mm'] + b['to_mm']) for b in by['bins'] if b['frames']]
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for name, colour in zip('xyz', ('tab:blue', 'tab:orange', 'tab:green'), strict=True):
            ax.plot(mids, [b[name] for b in by['bins'] if b['frames']], 'o-', color=colour,
                    label=f'{name}')
        ax.axvline(20.0, color='grey', ls='--', lw=0.8, label='20 mm')
        for b in by['bins']:
            if b['frames']:
                ax.annotate(str(b['frames']), (0.5 * (b['from_mm'] + b['to_mm']), 0),
                            xycoords=('data', 'axes fraction'), xytext=(0, 3),
                            textcoords='offset points', ha='center', fontsize=7, color='grey')
        ax.set_xlabel('true elongation z (mm); frames per bin at the bottom')
        ax.set_ylabel('RMSE (mm)')
        ax.set_title('Camera error against elongation', fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / 'error_vs_elongation.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    if tof is not None and tof.stamps_ns.size:
        t = (tof.stamps_ns - t0_ns) / 1e9
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(t, tof.truth_mm, 'k-', lw=1.2, label='motion capture z')
        ax.plot(t, tof.z_mm, '-', lw=0.8, color='tab:orange', label='ToF z (calibrated)')
        if camera is not None and camera.frames:
            ax.plot((camera.stamps_ns - t0_ns) / 1e9, camera.estimate_mm[:, 2], '.', ms=2.5,
                    color='tab:blue', label='camera z')
        if split_s is not None:
            ax.axvline(split_s, color='grey', ls='--', lw=0.8, label='lateral motion starts')
        ax.set_xlabel('time (s)')
        ax.set_ylabel('z (mm)')
        ax.legend(fontsize=8)
        ax.set_title('ToF vs camera under lateral disturbance (cf. the paper, Fig. 5)')
        fig.tight_layout()
        files.append(out / 'tof_vs_camera.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def write_shape_report(out_dir: str | Path, se: Any, t0_ns: int = 0, moments: int = 4
                       ) -> list[Path]:
    """Plots of a :class:`~inflasense_analysis.evaluation.ShapeEval`: the stack estimated over
    true at a few moments (the most bent ones, spread over the run), the calibration of the
    intervals, and the guard's score over time."""
    from scipy.stats import norm
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    ok = (np.isfinite(se.shape_est).all(axis=(1, 2)) & np.isfinite(se.shape_true).all(axis=(1, 2)))
    if ok.any():
        idx = np.nonzero(ok)[0]
        lateral = np.hypot(se.shape_true[idx, -1, 0], se.shape_true[idx, -1, 1])
        chunks = [c for c in np.array_split(np.arange(idx.size), moments) if c.size]
        picks = [idx[c[np.argmax(lateral[c])]] for c in chunks]
        fig, axes = plt.subplots(1, len(picks), figsize=(3.1 * len(picks), 4.2), sharey=True)
        axes = np.atleast_1d(axes)
        for ax, k in zip(axes, picks, strict=True):
            for arr, style, label in ((se.shape_true[k], '-o', 'motion capture'),
                                      (se.shape_est[k], '--s', 'camera estimate')):
                x = np.concatenate([[0.0], arr[:, 0]])
                z = np.concatenate([[0.0], arr[:, 2]])
                ax.plot(x, z, style, ms=4, lw=1.2, label=label,
                        color='k' if label == 'motion capture' else 'tab:blue')
                # each layer as a short bar across its tilt (rotation about y tilts it in x-z)
                for c, rv in zip(arr[:, :3], arr[:, 3:], strict=True):
                    a = np.radians(rv[1])
                    dx, dz = 12.0 * np.cos(a), -12.0 * np.sin(a)
                    ax.plot([c[0] - dx, c[0] + dx], [c[2] - dz, c[2] + dz],
                            color='k' if label == 'motion capture' else 'tab:blue', lw=2,
                            alpha=0.6)
            ax.set_title(f't = {(se.stamps_ns[k] - t0_ns) / 1e9:.1f} s', fontsize=9)
            ax.set_xlabel('x (mm)')
            ax.set_aspect('equal', adjustable='datalim')
        axes[0].set_ylabel('z (mm)')
        axes[0].legend(fontsize=7, loc='lower left')
        fig.suptitle('The stack seen from the side (x-z): every layer, estimated over true')
        fig.tight_layout()
        files.append(out / 'shape_vs_truth.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    have = np.isfinite(se.pose_est).all(axis=1) & np.isfinite(se.poi_true).all(axis=1)
    if have.any():
        err = np.abs(se.pose_est[have] - se.poi_true[have])
        std = se.pose_std[have]
        levels = np.linspace(0.05, 0.99, 40)
        fig, ax = plt.subplots(figsize=(4.6, 4.4))
        for i, (name, colour) in enumerate(zip('xyz', ('tab:blue', 'tab:orange', 'tab:green'),
                                               strict=True)):
            cover = [float(np.mean(err[:, i] <= norm.ppf(0.5 + lv / 2) * std[:, i]))
                     for lv in levels]
            ax.plot(levels * 100, np.asarray(cover) * 100, '-', color=colour, label=name)
        ax.plot([0, 100], [0, 100], 'k:', lw=0.8, label='calibrated')
        ax.axvline(90, color='grey', ls='--', lw=0.8)
        ax.axhspan(85, 95, color='grey', alpha=0.15)
        ax.set_xlabel('stated interval (%)')
        ax.set_ylabel('true values inside (%)')
        ax.set_title('Calibration of the intervals', fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / 'interval_calibration.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    have_q = np.isfinite(se.quality[:, 0])
    if have_q.any():
        t = (se.stamps_ns - t0_ns) / 1e9
        fig, ax = plt.subplots(figsize=(9, 3.2))
        ax.plot(t[have_q], se.quality[have_q, 0], '.', ms=2.5, color='tab:blue',
                label='quality score')
        ax.plot(t[have_q], se.quality[have_q, 1], 'r-', lw=1, label='threshold')
        if se.faulted.any():
            ax.fill_between(t, 0, 1, where=se.faulted, transform=ax.get_xaxis_transform(),
                            color='tab:red', alpha=0.1, label=f'fault: {se.fault}')
        ax.set_xlabel('time (s)')
        ax.set_ylabel('distance to training data')
        ax.set_yscale('log')
        ax.legend(fontsize=8)
        ax.set_title('Out-of-distribution guard', fontsize=10)
        fig.tight_layout()
        files.append(out / 'quality_score.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files
