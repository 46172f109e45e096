"""PNG plots of a comparison study: final error against calibration error; trajectories of one case."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UvsError
from ..files import save_figure
from .study import RunResult, Study

__all__ = ["plot_final_error", "plot_trajectories"]


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UvsError("uvs compare: plots need matplotlib (pip install 'uvs-cli[plot]', "
                       "or pip install '.[plot]' in a clone of the repository)") from None
    return plt


def plot_final_error(study: Study, results: list[RunResult], png: Path) -> None:
    """Median (line) and min–max band (over starts × seeds) of the final rotation and translation
    error at each calibration-error level, one line per controller."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    levels = [e.name for e in study.calibration_errors]
    x = np.arange(len(levels))
    for key, ax, label, floor in (("final_rot_deg", axes[0], "final rotation error (°)", 1e-4),
                                  ("final_trans_mm", axes[1], "final translation error (mm)", 1e-3)):
        for spec in study.controllers:
            vals = [[max(r.row[key], floor) for r in results
                     if r.row["controller"] == spec.name and r.row["calibration"] == lv] for lv in levels]
            med = [np.median(v) for v in vals]
            line, = ax.plot(x, med, "o-", label=spec.name)
            ax.fill_between(x, [np.min(v) for v in vals], [np.max(v) for v in vals], color=line.get_color(), alpha=0.15)
        ax.axhline(study.rotation_tol_deg if key == "final_rot_deg" else study.translation_tol_mm,
                   color="grey", ls=":", lw=1, label="convergence threshold")
        ax.set_yscale("log")
        ax.set_xticks(x, levels, rotation=20, fontsize=8)
        ax.set_xlabel("calibration error of Â (focal / principal point / skew)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{study.path.name}: final pose error vs calibration error "
                 f"({len(study.seeds)} seeds × {len(study.starts)} starts, {study.features} features)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, png, 110)


def plot_trajectories(study: Study, results: list[RunResult], png: Path) -> None:
    """For the study's trajectory_case: image paths of O_1..O_4 and pose errors over time, per controller."""
    plt = _pyplot()
    ki, si, seed = study.trajectory_case
    level = study.calibration_errors[ki].name
    chosen = [r for r in results if r.row["calibration"] == level and r.row["start"] == si and r.row["seed"] == seed]
    n = len(chosen)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n, 6.4), squeeze=False)
    w, h = study.size
    for j, r in enumerate(chosen):
        ax = axes[0, j]
        for i in range(4):
            ax.plot(r.points[:, i, 0], r.points[:, i, 1], lw=1.2)
            ax.plot(*r.points[0, i], "o", ms=4, color="k")
            ax.plot(*r.points[-1, i], "x", ms=6, color="r")
        ax.add_patch(plt.Rectangle((0, 0), w, h, fill=False, ls="--", color="grey"))
        ax.set_xlim(-0.1 * w, 1.1 * w)
        ax.set_ylim(1.1 * h, -0.1 * h)
        ax.set_aspect("equal")
        ax.set_title(f"{r.row['controller']}: O1..O4 in the image", fontsize=9)
        ax2 = axes[1, j]
        ax2.semilogy(r.t, np.maximum(r.rot_deg, 1e-5), label="rotation (°)")
        ax2.semilogy(r.t, np.maximum(1e3 * r.trans_m, 1e-4), label="translation (mm)")
        ax2.set_xlabel("t (s)")
        ax2.grid(True, which="both", alpha=0.3)
        ax2.set_title(f"final {r.row['final_rot_deg']:.3g}°, {r.row['final_trans_mm']:.3g} mm", fontsize=9)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"trajectories: calibration {level}, start {si}, seed {seed} (black o start, red x end)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, png, 100)
