"""The one plot style of rascal-reduce, shared helpers, and the atomic PNG writer."""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from rascal_reduce.core.files import atomic_write_bytes  # noqa: E402

DPI = 150
RC: Any = {
    "figure.figsize": (9.0, 5.0),
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "font.size": 9,
    "axes.titlesize": 10,
    "legend.fontsize": 8,
    "legend.frameon": False,
    "lines.linewidth": 1.0,
}
#: colours: laser, causal filter, smoother, truth, and a faint one for hangar points
COLORS = {"laser": "#1f77b4", "causal": "#d62728", "smooth": "#2ca02c", "truth": "#000000",
          "points": "#ff7f0e", "fit": "#d62728", "unity": "#7f7f7f",
          "threshold": "#d62728", "centre": "#2ca02c", "band": "#9ecae1"}
#: one colour per blade (blade k is ``BLADE_COLORS[(k - 1) % len]``)
BLADE_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
                "#17becf", "#bcbd22")
#: fault shading per sensor group
FAULT_COLORS = {"laser": "#d62728", "accel": "#4d4d4d"}
#: health status colours (health.parquet values)
HEALTH_COLORS = {"ok": "#2ca02c", "degraded": "#ff9f1c", "failed": "#d62728"}
DEG = 180.0 / np.pi
#: the x label of every time history: seconds from the first row of blades.parquet
TIME_LABEL = "time from the first row (s)"
Array = NDArray[np.float64]


def blade_color(k: int) -> str:
    return BLADE_COLORS[(k - 1) % len(BLADE_COLORS)]


@dataclass(frozen=True)
class FaultSpan:
    """One fault record of ``summary.json`` with its times in s from the first row."""

    blade: int
    sensor: str  # "laser" or "accel"
    channel: str  # d1..d3, f1..l2 or "*"
    kind: str
    start_s: float
    end_s: float


def new_figure(nrows: int = 1, ncols: int = 1, **kw) -> tuple[Figure, object]:
    """A figure in the house style (``plt.subplots`` under the style's rc)."""
    with plt.rc_context(RC):
        fig, ax = plt.subplots(nrows, ncols, **kw)
    return fig, ax


def axes_grid(nrows: int, ncols: int, **kw) -> tuple[Figure, NDArray[Any]]:
    """Like :func:`new_figure`, but always a 2-d array of axes."""
    with plt.rc_context(RC):
        fig, ax = plt.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, np.asarray(ax)


def save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a 150-dpi PNG, atomically, and close it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    with plt.rc_context(RC):
        fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(p, buf.getvalue())
    return p


def no_data(ax: Any, text: str) -> None:
    """Mark an axes that has nothing to show, in words."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes,
            color="#555555", wrap=True)


def envelope(t: Array, y: Array, bins: int = 2000
             ) -> tuple[Array, Array, Array, Array] | None:
    """Min/max/mean of ``y`` in ``bins`` equal runs of samples, for drawing a long history
    at screen resolution without losing its peaks. ``None`` when the series is short
    enough to draw as is. NaN samples are ignored; an all-NaN bin is NaN (a gap)."""
    n = y.size
    if n <= 4 * bins:
        return None
    edges = np.linspace(0, n, bins + 1).astype(np.int64)
    lo = np.full(bins, np.nan)
    hi = np.full(bins, np.nan)
    mean = np.full(bins, np.nan)
    tc = t[(edges[:-1] + edges[1:]) // 2]
    fin = np.isfinite(y)
    cnt = np.add.reduceat(fin.astype(np.int64), edges[:-1])
    ok = cnt > 0
    big = np.where(fin, y, np.inf)
    small = np.where(fin, y, -np.inf)
    lo[ok] = np.minimum.reduceat(big, edges[:-1])[ok]
    hi[ok] = np.maximum.reduceat(small, edges[:-1])[ok]
    s = np.add.reduceat(np.where(fin, y, 0.0), edges[:-1])
    mean[ok] = s[ok] / cnt[ok]
    return tc, lo, hi, mean


def draw_history(ax: Any, t: Array, y: Array, color: str, label: str | None = None,
                 bins: int = 2000) -> None:
    """A time history: the line itself when short, else its min/max band and bin mean."""
    env = envelope(t, y, bins)
    if env is None:
        ax.plot(t, y, color=color, lw=0.8, label=label)
        return
    tc, lo, hi, mean = env
    ax.fill_between(tc, lo, hi, color=color, alpha=0.3, lw=0, label=label)
    ax.plot(tc, mean, color=color, lw=0.6)


def draw_band(ax: Any, t: Array, lo: Array, hi: Array, color: str, bins: int = 2000,
              label: str | None = "±2σ", alpha: float = 0.18) -> None:
    """An uncertainty band between ``lo`` and ``hi``: drawn as it is when short, else the
    lowest ``lo`` and highest ``hi`` per screen column (:func:`envelope`), so a widening
    is never lost."""
    e_lo, e_hi = envelope(t, lo, bins), envelope(t, hi, bins)
    if e_lo is None or e_hi is None:
        ax.fill_between(t, lo, hi, color=color, alpha=alpha, lw=0, label=label)
        return
    ax.fill_between(e_lo[0], e_lo[1], e_hi[2], color=color, alpha=alpha, lw=0, label=label)


def merge_spans(spans: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Overlapping or touching ``(start, end)`` intervals merged, in time order."""
    out: list[tuple[float, float]] = []
    for a, b in sorted((float(a), float(b)) for a, b in spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def shade_spans(ax: Any, spans: Sequence[tuple[float, float]], color: str,
                span_s: float, label: str | None = None, alpha: float = 0.25) -> None:
    """Shade ``(start, end)`` intervals (merged first, so that overlapping records of
    several channels do not darken); an instant or very short one still shows, as a band
    at least 0.3 % of ``span_s`` wide."""
    w = 0.003 * span_s
    for i, (a, b) in enumerate(merge_spans(spans)):
        if b - a < w:
            c = 0.5 * (a + b)
            a, b = c - 0.5 * w, c + 0.5 * w
        ax.axvspan(a, b, color=color, alpha=alpha, lw=0, label=label if i == 0 else None)


def in_spans(t: Array, spans: Sequence[tuple[float, float]]) -> np.ndarray:
    """Boolean mask of the times ``t`` inside any ``(start, end)`` interval (inclusive)."""
    m = np.zeros(np.shape(t), dtype=bool)
    for a, b in merge_spans(spans):
        m |= (t >= a) & (t <= b)
    return m
