"""Calibration plots: the seed paper's figure 3 (surface with hangar points), residuals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.physics.calibration import ANGLES, BladeCalibration, evaluate
from rascal_reduce.plots.style import COLORS, RC, save

DEG = 180.0 / np.pi
_LABEL = {"beta": "flap β", "zeta": "lag ζ", "theta": "feathering θ"}


def dominant_distances(bc: BladeCalibration, name: str) -> tuple[int, int, int]:
    """The two distances an angle depends on most (by standardised linear coefficient), and
    the third."""
    f = bc.angles[name]
    lin = np.abs(f.coefficients[1:4])
    order = np.argsort(-lin)
    return int(order[0]), int(order[1]), int(order[2])


def _draw_surface(ax: Any, bc: BladeCalibration, name: str, angles_rad: NDArray[np.float64],
                  d_m: NDArray[np.float64], legend: bool = True) -> int:
    """``name`` against its two dominant distances (the third at its median) with the
    hangar points near that slice; returns how many points were drawn."""
    i, j, k = dominant_distances(bc, name)
    a = ANGLES.index(name)
    gi = np.linspace(d_m[:, i].min(), d_m[:, i].max(), 30)
    gj = np.linspace(d_m[:, j].min(), d_m[:, j].max(), 30)
    GI, GJ = np.meshgrid(gi, gj)
    grid = np.empty((GI.size, 3))
    grid[:, i], grid[:, j], grid[:, k] = GI.ravel(), GJ.ravel(), np.median(d_m[:, k])
    surf = evaluate(bc, grid)[:, a].reshape(GI.shape)
    ax.plot_surface(GI * 1e3, GJ * 1e3, surf * DEG, cmap="viridis", alpha=0.6, linewidth=0)
    # the points near the surface's slice: third distance within ±15 % of its span
    dk = d_m[:, k]
    near = np.abs(dk - np.median(dk)) <= 0.15 * np.ptp(dk)
    ax.scatter(d_m[near, i] * 1e3, d_m[near, j] * 1e3, angles_rad[near, a] * DEG, s=5,
               color=COLORS["points"], depthshade=False,
               label=f"hangar points with d{k + 1} near its median ({near.sum()})")
    ax.set_xlabel(f"d{i + 1} (mm)")
    ax.set_ylabel(f"d{j + 1} (mm)")
    ax.set_zlabel(f"{_LABEL[name]} (deg)")
    if legend:
        ax.legend(loc="upper left")
    return int(near.sum())


def _draw_residuals(ax: Any, bc: BladeCalibration, name: str,
                    angles_rad: NDArray[np.float64], d_m: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
    """Histogram of calibration − fixture over all points (mdeg); returns the residuals."""
    a = ANGLES.index(name)
    resid = (evaluate(bc, d_m)[:, a] - angles_rad[:, a]) * DEG
    ax.hist(resid * 1e3, bins=40, color=COLORS["laser"])
    ax.set_xlabel("residual, calibration − fixture (mdeg)")
    ax.set_ylabel("points (count)")
    ax.axvline(0.0, color="k", lw=0.8)
    return resid


def plot_surface(bc: BladeCalibration, name: str, angles_rad: NDArray[np.float64],
                 d_m: NDArray[np.float64], path: str | Path) -> Path:
    """Figure-3 style: ``name`` against its two dominant distances (the third at its
    median), the hangar points over it, and a residual histogram beside it."""
    import matplotlib.pyplot as plt

    _, _, k = dominant_distances(bc, name)
    with plt.rc_context(RC):
        fig = plt.figure(figsize=(11, 4.8))
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        _draw_surface(ax, bc, name, angles_rad, d_m)
        f = bc.angles[name]
        ax.set_title(f"{_LABEL[name].capitalize()} calibration surface, blade {bc.blade} "
                     f"(order {f.order}, d{k + 1} at its median)")
        fig.subplots_adjust(wspace=0.35)
        ax2 = fig.add_subplot(1, 2, 2)
        resid = _draw_residuals(ax2, bc, name, angles_rad, d_m)
        ax2.set_title(f"Residuals: RMS {np.sqrt(np.mean(resid**2)) * 1e3:.2f} mdeg, "
                      f"CV RMS {f.cv_rms_rad * DEG * 1e3:.2f} mdeg, n = {resid.size}")
    return save(fig, path)


def plot_blade_surfaces(bc: BladeCalibration, angles_rad: NDArray[np.float64],
                        d_m: NDArray[np.float64], path: str | Path, note: str = "") -> Path:
    """One blade's three calibration surfaces (β, ζ, θ, figure-3 style) with the hangar
    points, and each angle's residual histogram below its surface. ``note`` is added to
    the title (for example which hangar run the points come from)."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    # the report shows this 15-inch figure at about 900 px: its type is set large enough
    # to read there (REPORT_FONT points, about 12 px on the page), and each 3-D axis has
    # at most four ticks
    with plt.rc_context({**RC, "font.size": REPORT_FONT, "axes.titlesize": REPORT_FONT + 2,
                         "axes.labelsize": REPORT_FONT, "xtick.labelsize": REPORT_FONT - 2,
                         "ytick.labelsize": REPORT_FONT - 2}):
        fig = plt.figure(figsize=(15, 9.5))
        gs = fig.add_gridspec(2, 3, height_ratios=[1.6, 1])
        for c, name in enumerate(ANGLES):
            ax = fig.add_subplot(gs[0, c], projection="3d")
            n_near = _draw_surface(ax, bc, name, angles_rad, d_m, legend=False)
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
                axis.set_major_locator(MaxNLocator(4))
            ax.tick_params(labelsize=REPORT_FONT - 3)
            _, _, k = dominant_distances(bc, name)
            f = bc.angles[name]
            ax.set_title(f"{_LABEL[name]}: order {f.order}\n"
                         f"d{k + 1} at median, {n_near} points near")
            ax2 = fig.add_subplot(gs[1, c])
            resid = _draw_residuals(ax2, bc, name, angles_rad, d_m)
            ax2.xaxis.set_major_locator(MaxNLocator(5))
            ax2.set_title(f"{_LABEL[name]} residuals: RMS "
                          f"{np.sqrt(np.mean(resid**2)) * 1e3:.2f} mdeg\n(fit CV "
                          f"{f.cv_rms_rad * DEG * 1e3:.2f}), n = {resid.size}")
        fig.suptitle(f"Laser calibration surfaces, blade {bc.blade}"
                     + (f" ({note})" if note else ""), fontsize=REPORT_FONT + 4)
        fig.subplots_adjust(wspace=0.3, hspace=0.45)
    return save(fig, path)


#: the type size of the report's calibration panels, points
REPORT_FONT = 14
