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
