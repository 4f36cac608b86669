"""The seed paper's figure 4: laser-measured against filter-estimated flap angle."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.estimation.noise import finite_runs
from rascal_reduce.plots.style import COLORS, TIME_LABEL, draw_band, new_figure, save

DEG = 180.0 / np.pi


@dataclass(frozen=True)
class Figure4:
    """The plot's record (the products layer fills it from the reduction): the seed paper's
    figure 4 for one blade, its laser flap, causal filter and smoother (rad) at ``t_ns``,
    the causal delay (ms) and the mean rotor speed (rad/s). A causal run has no smoother
    (``smooth`` all NaN): its figure is the laser against the causal filter."""

    blade: int
    t_ns: NDArray[np.int64]
    laser: NDArray[np.float64]
    causal: NDArray[np.float64]
    smooth: NDArray[np.float64]
    delay_ms: float
    omega_rad_s: float = 27.0
    #: the estimate's 1-σ, rad: the smoother's, or a causal run's filter's
    smooth_sigma: NDArray[np.float64] | None = None
    #: what the forward filter is: the paper's causal design, or the real-time one
    #: (docs/estimation.md §13)
    filter_name: str = "causal filter"
    filter_note: str = "6-pole prefilter"

def _clock(t_ns: int) -> str:
    return _dt.datetime.fromtimestamp(t_ns * 1e-9, _dt.UTC).strftime("%H:%M:%S.%f")[:-3]


def delay_text(d_ms: float) -> str:
    """A delay for figure 4's zoom: in ms to 0.1 ms, or below 0.1 ms in µs (the real-time
    mode's is some µs, which ``-0.0 ms`` hid), without a negative zero."""
    if abs(d_ms) < 0.1:
        return f"{round(d_ms * 1e3)} µs"  # an int: no negative zero
    return f"{d_ms:.1f} ms"


def plot_figure4(fig4: Figure4, path: str | Path, revs: float = 4.0,
                 t0_ns: int | None = None) -> Path:
    """Laser flap, causal filter and smoother over a few revolutions; under them, the
    estimate less the laser with its ±2σ band (where the two systems disagree); and a
    zoom that shows the causal delay, annotated in ms.

    The top panel's time is from ``t0_ns`` (the flight's first row) when given, else from
    the first sample of ``fig4`` (labelled with its UTC clock time). The zoom is centred
    on the laser's steepest slope in the middle of the top panel; its time is in ms from
    that instant, and an arrow from the laser there to the causal filter ``delay_ms``
    later marks the delay.
    """
    t_ref = int(fig4.t_ns[0]) if t0_ns is None else int(t0_ns)
    t = (fig4.t_ns - t_ref) * 1e-9
    xlabel = TIME_LABEL if t0_ns is not None else f"time after {_clock(t_ref)} UTC (s)"
    # a causal run has no smoother: its figure is the laser against the causal filter
    offline = bool(np.isfinite(fig4.smooth).any())
    ok = np.isfinite(fig4.causal) & np.isfinite(fig4.laser)
    if offline:
        ok &= np.isfinite(fig4.smooth)
    idx = _longest_run(ok)
    fig, axes = new_figure(3, 1, figsize=(9, 10.5),
                           gridspec_kw={"height_ratios": [3, 1.6, 2.2]})
    ax: Any = axes[0]  # type: ignore[index]
    ar: Any = axes[1]  # type: ignore[index]
    az: Any = axes[2]  # type: ignore[index]
    if idx.size < 10:
        what = "laser, causal and smoothed flap" if offline else "laser and causal flap"
        for a in (ax, ar, az):
            a.text(0.5, 0.5, f"no stretch with {what} together",
                   ha="center", transform=a.transAxes)
            a.set_xlabel(xlabel)
            a.set_ylabel("flap β (deg)")
        return save(fig, path)
    dt = float(np.median(np.diff(t)))
    rev_s = 2 * np.pi / fig4.omega_rad_s
    span = int(revs * rev_s / dt)
    mid = idx[idx.size // 2]
    sl = slice(max(idx[0], mid - span // 2), min(idx[-1], mid + span // 2))
    tt = t[sl]
    if offline:
        ax.plot(tt, fig4.smooth[sl] * DEG, color=COLORS["smooth"], lw=2.5, alpha=0.8,
                label="smoother (zero phase)")
    ax.plot(tt, fig4.causal[sl] * DEG, "--", color=COLORS["causal"], lw=1.2,
            label=f"{fig4.filter_name} ({fig4.filter_note})")
    # the laser on top, thin: where the smoother lies on it, both stay visible
    ax.plot(tt, fig4.laser[sl] * DEG, color=COLORS["laser"], lw=0.9, label="laser")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("flap β (deg)")
    ax.set_title(f"Laser measured and filter estimated flap angle, blade {fig4.blade} "
                 "(Fletcher and Chen, figure 4)")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.22 * (hi - lo))  # room for the legend above the traces
    ax.legend(loc="upper center", ncol=3 if offline else 2, fontsize=8, framealpha=0.9)
    _residual(ar, tt, fig4, sl, offline)
    ar.set_xlim(ax.get_xlim())

    # zoom: around the steepest laser slope of the middle revolution
    _zoom(az, t, fig4, ok, sl, span, rev_s, dt, mid, offline)
    fig.tight_layout()
    return save(fig, path)


def _zoom(az: Any, t: Any, fig4: Figure4, ok: Any, sl: slice, span: int, rev_s: float,
          dt: float, mid: int, offline: bool) -> None:
    """The zoom panel: around the steepest laser slope of the middle revolution of the top
    panel's rows ``sl`` (``span`` rows; a revolution ``rev_s`` long, rows ``dt`` apart),
    the causal delay marked and annotated."""
    rev_n = rev_s / dt
    d = float(fig4.delay_ms)
    d_s = d * 1e-3 if np.isfinite(d) else 0.0
    a0 = sl.start + int(0.5 * (span - rev_n)) if span > rev_n else sl.start
    a0 = min(a0, max(sl.stop - int(rev_n), sl.start))
    a1 = min(sl.stop, a0 + int(rev_n))
    seg = np.where(ok, fig4.laser, np.nan)[a0:a1]
    # a short valid stretch (lasers lost around it) has no revolution to search: its middle
    slope = np.abs(np.gradient(seg)) if seg.size >= 3 else np.full(seg.size, np.nan)
    k = a0 + int(np.nanargmax(slope)) if np.isfinite(slope).any() else int(mid)
    half = max(0.3 * rev_s, 1.5 * d_s)
    centre = t[k] + 0.5 * d_s
    zs = slice(max(0, int(np.searchsorted(t, centre - half))),
               int(np.searchsorted(t, centre + half)))
    tz = (t[zs] - t[k]) * 1e3
    az.plot(tz, fig4.laser[zs] * DEG, color=COLORS["laser"], lw=4.0, alpha=0.35, label="laser")
    az.plot(tz, fig4.causal[zs] * DEG, "--", color=COLORS["causal"], label=fig4.filter_name)
    if offline:
        az.plot(tz, fig4.smooth[zs] * DEG, color=COLORS["smooth"], lw=1.2, label="smoother")
    _band(az, tz, fig4, zs, offline)
    y0 = float(fig4.laser[k] * DEG)
    az.plot([0.0], [y0], "o", color=COLORS["laser"], ms=5)
    if np.isfinite(d):
        yc = float(np.interp(t[k] + d_s, t[zs], fig4.causal[zs]) * DEG)
        az.plot([d], [yc], "o", color=COLORS["causal"], ms=5)
        for x in (0.0, d):
            az.axvline(x, color="k", lw=0.6, ls=":")
        az.annotate("", xy=(d, y0), xytext=(0.0, y0),
                    arrowprops={"arrowstyle": "<->", "color": "k", "lw": 1.2})
        rng = np.nanmax(fig4.laser[zs] * DEG) - np.nanmin(fig4.laser[zs] * DEG)
        az.text(0.5 * d, y0 + 0.04 * rng, f"delay {delay_text(d)}", ha="center",
                va="bottom", fontsize=10, fontweight="bold",
                bbox={"boxstyle": "round", "fc": "white", "ec": "none", "alpha": 0.8})
        title = (f"Zoom: the {fig4.filter_name} lags the laser by {delay_text(d)}; the "
                 "smoother does not") if offline else (
            f"Zoom: the {fig4.filter_name} lags the laser by {delay_text(d)} (a causal run: "
            "no smoother)")
    else:
        title = "Zoom: causal delay not computable on this flight"
    az.set_xlabel("time from the marked laser sample (ms)")
    az.set_ylabel("flap β (deg)")
    az.set_title(title)
    az.legend(loc="best")


def _estimate(fig4: Figure4, offline: bool) -> tuple[Any, str, str]:
    """The estimate the figure's σ belong to, its name and its colour: the smoother, or
    in a causal run the causal filter."""
    return ((fig4.smooth, "smoother", COLORS["smooth"]) if offline
            else (fig4.causal, fig4.filter_name, COLORS["causal"]))


def _residual(ar: Any, t: Any, fig4: Figure4, rows: slice, offline: bool) -> None:
    """Where the two systems disagree: the estimate (the smoother, or a causal run's
    filter) less the laser, with the estimate's ±2σ band about zero; a difference outside
    the band is more than the estimate's own uncertainty."""
    est, name, color = _estimate(fig4, offline)
    d = (est[rows] - fig4.laser[rows]) * DEG
    if fig4.smooth_sigma is not None:
        s2 = 2 * fig4.smooth_sigma[rows] * DEG
        draw_band(ar, np.asarray(t), -s2, s2, color,
                  label=f"{name} ±2σ (2σ ≈ {float(np.nanmedian(s2)):.4f}°)", alpha=0.25)
    ar.axhline(0.0, color="k", lw=0.6)
    ok = np.isfinite(d)
    rms = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("nan")
    ar.plot(t, d, color=color, lw=0.9, label=f"{name} − laser (RMS {rms:.4f}°)")
    ar.set_ylabel("difference (deg)")
    ar.set_title(f"Where the two systems disagree: {name} − laser", loc="left", fontsize=10)
    lo, hi = ar.get_ylim()
    ar.set_ylim(lo, hi + 0.35 * (hi - lo))  # room for the legend
    ar.legend(loc="upper center", ncol=2, fontsize=8, framealpha=0.9)


def _band(ax: Any, t: Any, fig4: Figure4, rows: slice, offline: bool = True) -> None:
    """The estimate's ±2σ band (docs/outputs.md, the σ columns), when recorded: about the
    smoother, or in a causal run about the causal filter (its σ are the filter's)."""
    if fig4.smooth_sigma is None:
        return
    est, name, color = _estimate(fig4, offline)
    y, s = est[rows], fig4.smooth_sigma[rows]
    two = 2 * float(np.nanmedian(s)) * DEG if np.isfinite(s).any() else float("nan")
    draw_band(ax, np.asarray(t), (y - 2 * s) * DEG, (y + 2 * s) * DEG, color,
              label=f"{name} ±2σ (2σ ≈ {two:.4f}°)", alpha=0.25)


def _longest_run(ok: np.ndarray) -> np.ndarray:
    """The indices of the longest unbroken stretch of ``ok`` (a fault or a lost laser breaks
    it: the plot shows one stretch the three histories share, not a span across a gap)."""
    runs = finite_runs(ok)
    if not runs:
        return np.zeros(0, dtype=np.intp)
    a, b = max(runs, key=lambda r: r[1] - r[0])
    return np.arange(a, b)
