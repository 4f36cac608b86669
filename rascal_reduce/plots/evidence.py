"""The scale-factor evidence: each accelerometer's reading against the laser-predicted
specific force, with the fitted line (``docs/estimation.md`` §3)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.lines as mlines
import numpy as np

from rascal_reduce.physics.sensors import ACCEL_CHANNELS as CHANNELS
from rascal_reduce.plots.style import COLORS, Array, FaultSpan, axes_grid, in_spans, no_data, save

#: a scale factor further than this from 1 is highlighted (the paper found a 30 % error)
FAR_FROM_ONE = 0.05


@dataclass(frozen=True)
class ScaleFit:
    """``reading = scale_factor · predicted + bias_m_s2`` of one accelerometer (NaN when
    not estimable)."""

    scale_factor: float
    bias_m_s2: float
    scale_factor_se: float = float("nan")
    residual_rms_m_s2: float = float("nan")


@dataclass(frozen=True)
class Evidence:
    """One accelerometer's evidence samples: time (s), laser-predicted specific force and
    recorded reading (m/s²), all of shape (n,)."""

    t_s: Array
    predicted_m_s2: Array
    reading_m_s2: Array


def far_from_one(k: float, limit: float = FAR_FROM_ONE) -> bool:
    return bool(np.isfinite(k) and abs(k - 1.0) > limit)


def plot_scale_evidence(evidence: Mapping[tuple[int, str], Evidence],
                        fits: Mapping[tuple[int, str], ScaleFit], path: str | Path,
                        blades: list[int] | None = None,
                        faults: Sequence[FaultSpan] = ()) -> Path:
    """One panel per blade (rows) and channel (columns): the recorded reading (m/s²)
    against the laser-predicted specific force (m/s²), the fitted line with its slope, and
    the slope-1 line through the same bias (what a sensor without scale error would give).
    A slope more than 5 % from 1 is titled in red.

    Samples inside one of the blade's fault intervals that concern this channel (any laser
    fault, or an accelerometer fault of this channel) are drawn orange: the fit left out
    the ones its final pass knew about, so they show what a fault does to the evidence.
    """
    ks = blades if blades is not None else sorted({k for k, _ in (*evidence, *fits)})
    nrow = max(1, len(ks))
    fig, axes = axes_grid(nrow, 4, figsize=(14, 3.0 * nrow + 0.6))
    for r, k in enumerate(ks):
        for c, ch in enumerate(CHANNELS):
            ax = axes[r, c]
            ax.set_xlabel("laser-predicted (m/s²)")
            ax.set_ylabel("reading (m/s²)")
            ev = evidence.get((k, ch))
            fit = fits.get((k, ch))
            ok = (np.isfinite(ev.predicted_m_s2) & np.isfinite(ev.reading_m_s2)
                  if ev is not None else np.zeros(0, dtype=bool))
            if ev is None or not ok.any():
                no_data(ax, f"blade {k} {ch}: no evidence\n(no usable laser)")
                ax.set_title(f"blade {k} {ch}", loc="left")
                continue
            x, y, t = ev.predicted_m_s2[ok], ev.reading_m_s2[ok], ev.t_s[ok]
            spans = [(f.start_s, f.end_s) for f in faults if f.blade == k and (
                f.sensor == "laser" or f.channel in (ch, "*"))]
            bad = in_spans(t, spans)
            xs = np.array([x.min(), x.max()])
            if fit is not None and np.isfinite(fit.scale_factor):
                b = fit.bias_m_s2 if np.isfinite(fit.bias_m_s2) else 0.0
                ax.plot(xs, xs + b, "--", color=COLORS["unity"], lw=1.0, zorder=1)
                ax.plot(xs, fit.scale_factor * xs + b, color=COLORS["fit"], lw=0.8, zorder=3)
            ax.scatter(x[~bad], y[~bad], s=3, alpha=0.5, color=COLORS["laser"], lw=0,
                       rasterized=True, zorder=2)
            if bad.any():
                ax.scatter(x[bad], y[bad], s=3, alpha=0.6, color=COLORS["points"], lw=0,
                           rasterized=True, zorder=2)
            counts = f"n = {(~bad).sum()}" + (f" + {bad.sum()} in faults" if bad.any() else "")
            if fit is not None and np.isfinite(fit.scale_factor):
                far = far_from_one(fit.scale_factor)
                ax.set_title(f"blade {k} {ch}: k = {fit.scale_factor:.4f}"
                             + (f" ({(fit.scale_factor - 1) * 100:+.1f} %)" if far else ""),
                             loc="left", color="#c00000" if far else "black",
                             fontweight="bold" if far else "normal")
                se = (f"k ± {fit.scale_factor_se:.4f}, " if np.isfinite(fit.scale_factor_se)
                      else "")
                ax.text(0.98, 0.04, f"{counts}\n{se}b = {b:+.3f} m/s²",
                        transform=ax.transAxes, ha="right", va="bottom", fontsize=7.5,
                        bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
            else:
                ax.set_title(f"blade {k} {ch}: k not estimated", loc="left")
                ax.text(0.98, 0.04, counts, transform=ax.transAxes, ha="right", va="bottom",
                        fontsize=7.5)
    handles = [
        mlines.Line2D([], [], color=COLORS["laser"], marker="o", ls="", ms=4,
                      label="evidence samples"),
        mlines.Line2D([], [], color=COLORS["points"], marker="o", ls="", ms=4,
                      label="samples inside a fault interval"),
        mlines.Line2D([], [], color=COLORS["fit"], label="fitted line, slope k (title)"),
        mlines.Line2D([], [], color=COLORS["unity"], ls="--",
                      label="slope 1 through the same bias"),
    ]
    fig.suptitle("Scale-factor evidence: accelerometer reading against the laser-predicted "
                 "specific force", fontsize=11, y=1 - 0.02 / fig.get_figheight())
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.5 / fig.get_figheight()))
    fig.legend(handles=handles, loc="upper center", ncol=4,
               bbox_to_anchor=(0.5, 1 - 0.22 / fig.get_figheight()))
    return save(fig, path)
