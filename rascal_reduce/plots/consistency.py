"""Innovation statistics: each accelerometer's windowed normalised innovation squared
against its chi-square bounds (``docs/estimation.md`` §10)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.lines as mlines
import matplotlib.patches as mpatches
import numpy as np
from matplotlib.ticker import LogLocator, NullLocator
from scipy import stats

from rascal_reduce.physics.sensors import ACCEL_CHANNELS as CHANNELS
from rascal_reduce.plots.style import (
    COLORS,
    FAULT_COLORS,
    TIME_LABEL,
    Array,
    FaultSpan,
    axes_grid,
    no_data,
    save,
)

#: the two-sided probability of the χ² band drawn around the centre
BAND = 0.99


@dataclass(frozen=True)
class ChiSquareStats:
    """``summary.json`` ``consistency[k][c]``: the typical window mean, the effective
    degrees of freedom, the alarm threshold, and the number of windows flagged."""

    centre: float
    nu_eff: float
    threshold: float
    windows_flagged: int = 0


def chi2_band(s: ChiSquareStats, prob: float = BAND) -> tuple[float, float]:
    """The central ``prob`` interval of a window mean that is ``centre · χ²_ν / ν``."""
    if not (np.isfinite(s.centre) and np.isfinite(s.nu_eff) and s.nu_eff > 0):
        return float("nan"), float("nan")
    lo, hi = stats.chi2.ppf([(1 - prob) / 2, (1 + prob) / 2], s.nu_eff)
    return float(s.centre * lo / s.nu_eff), float(s.centre * hi / s.nu_eff)


def plot_consistency(t_s: Array, mean_q: Mapping[tuple[int, str], Array],
                     summary: Mapping[tuple[int, str], ChiSquareStats], path: str | Path,
                     faults: Sequence[FaultSpan] = (), window_s: float = 0.5) -> Path:
    """One panel per blade (rows) and accelerometer (columns): the window mean of
    (residual/σ)² (log scale) at each window's centre, its centre value, the 99 % χ²_ν band
    and the alarm threshold. Windows above the threshold are red; the sensor's
    ``inconsistent`` fault intervals are shaded (laser ones on all four panels). NaN
    windows (too few valid samples) are gaps.

    ``t_s`` is each window's start (s); ``mean_q[(k, c)]`` is on those rows.
    """
    ks = sorted({k for k, _ in (*mean_q, *summary)})
    nrow = max(1, len(ks))
    fig, axes = axes_grid(nrow, 4, figsize=(14, 2.3 * nrow + 1.0), sharex=True, sharey=True)
    tc = t_s + 0.5 * window_s
    pos = [q[np.isfinite(q) & (q > 0)] for q in mean_q.values()]
    allq = np.concatenate(pos) if pos else np.empty(0)
    thr = [s.threshold for s in summary.values() if np.isfinite(s.threshold)]
    ymin = max(float(np.min(allq)) * 0.5, 1e-3) if allq.size else 0.1
    ymax = max(float(np.max(allq)) if allq.size else 1.0, max(thr, default=1.0)) * 2.0
    for r, k in enumerate(ks):
        for c, ch in enumerate(CHANNELS):
            ax = axes[r, c]
            ax.set_yscale("log")
            ax.set_ylim(ymin, ymax)
            ax.yaxis.set_major_locator(LogLocator(base=10.0, numticks=8))
            ax.yaxis.set_minor_locator(NullLocator())
            q = np.asarray(mean_q.get((k, ch), np.full(t_s.size, np.nan)), dtype=float)
            q = np.where(q > 0, q, np.nan)
            s = summary.get((k, ch))
            for f in faults:
                if f.blade == k and f.kind == "inconsistent" and (
                        f.sensor == "laser" or f.channel in (ch, "*")):
                    ax.axvspan(f.start_s, f.end_s, color=FAULT_COLORS[f.sensor], alpha=0.15,
                               lw=0)
            fin = np.isfinite(q)
            if not fin.any():
                no_data(ax, "no tested window")
            else:
                ax.plot(tc, q, lw=0.7, color=COLORS["laser"])
            title = f"blade {k} {ch}"
            if s is not None:
                lo, hi = chi2_band(s)
                if np.isfinite(lo):
                    ax.axhspan(lo, hi, color=COLORS["band"], alpha=0.35, lw=0)
                if np.isfinite(s.centre):
                    ax.axhline(s.centre, color=COLORS["centre"], ls=":", lw=1.0)
                if np.isfinite(s.threshold):
                    ax.axhline(s.threshold, color=COLORS["threshold"], ls="--", lw=1.0)
                    over = fin & (q > s.threshold)
                    if over.any():
                        ax.plot(tc[over], q[over], ".", ms=3, color=COLORS["threshold"])
                title += (f": ν = {s.nu_eff:.1f}, threshold {s.threshold:.1f}, "
                          f"{s.windows_flagged} flagged")
            ax.set_title(title, loc="left", fontsize=8.5,
                         color="#c00000" if s is not None and s.windows_flagged else "black")
            if c == 0:
                ax.set_ylabel("mean (r/σ)² (–)")
            if r == nrow - 1:
                ax.set_xlabel(TIME_LABEL)
    handles = [
        mlines.Line2D([], [], color=COLORS["laser"], lw=0.8, label="window mean of (r/σ)²"),
        mpatches.Patch(color=COLORS["band"], alpha=0.35,
                       label=f"{BAND:.0%} band of centre · χ²_ν / ν"),
        mlines.Line2D([], [], color=COLORS["centre"], ls=":", label="centre (typical window)"),
        mlines.Line2D([], [], color=COLORS["threshold"], ls="--", label="alarm threshold"),
        mlines.Line2D([], [], color=COLORS["threshold"], marker=".", ls="",
                      label="flagged window"),
        mpatches.Patch(color=FAULT_COLORS["laser"], alpha=0.15,
                       label="found inconsistent (laser)"),
        mpatches.Patch(color=FAULT_COLORS["accel"], alpha=0.15,
                       label="found inconsistent (accelerometer)"),
    ]
    fig.suptitle("Innovation statistics: windowed normalised innovation squared of each "
                 f"accelerometer against the lasers ({window_s:g}-s windows)", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=4, bbox_to_anchor=(0.5, 0.0))
    return save(fig, path)
