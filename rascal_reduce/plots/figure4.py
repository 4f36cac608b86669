"""The seed paper's figure 4: laser-measured against filter-estimated flap angle."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..reduce import Figure4
from .style import COLORS, new_figure, save

DEG = 180.0 / np.pi


def plot_figure4(fig4: Figure4, path: str | Path, revs: float = 4.0) -> Path:
    """Laser flap, causal filter and smoother over a few revolutions, with a zoom that
    shows the causal delay, annotated in ms."""
    t = (fig4.t_ns - fig4.t_ns[0]) * 1e-9
    ok = np.isfinite(fig4.causal) & np.isfinite(fig4.laser) & np.isfinite(fig4.smooth)
    idx = np.flatnonzero(ok)
    fig, axes = new_figure(2, 1, figsize=(9, 7.5), gridspec_kw={"height_ratios": [3, 2]})
    ax: Any = axes[0]  # type: ignore[index]
    az: Any = axes[1]  # type: ignore[index]
    if idx.size < 10:
        ax.text(0.5, 0.5, "no stretch with laser, causal and smoothed flap together",
                ha="center", transform=ax.transAxes)
        return save(fig, path)
    dt = float(np.median(np.diff(t)))
    span = int(revs * 2 * np.pi / fig4.omega_rad_s / dt)
    mid = idx[idx.size // 2]
    sl = slice(max(idx[0], mid - span // 2), min(idx[-1], mid + span // 2))
    tt = t[sl]
    ax.plot(tt, fig4.laser[sl] * DEG, color=COLORS["laser"], lw=4.0, alpha=0.35,
            label="laser transducer")
    ax.plot(tt, fig4.causal[sl] * DEG, "--", color=COLORS["causal"],
            label="causal filter (paper's 6-pole prefilter)")
    ax.plot(tt, fig4.smooth[sl] * DEG, color=COLORS["smooth"], lw=1.2,
            label="smoother (offline, zero phase)")
    ax.set_xlabel("time from the start of the record (s)")
    ax.set_ylabel("flap β (deg)")
    ax.set_title(f"Laser measured and filter estimated flap angle, blade {fig4.blade} "
                 "(seed paper, figure 4)")
    ax.legend(loc="upper center", ncol=3, bbox_to_anchor=(0.5, -0.12))
    # zoom: half a revolution around the steepest laser slope, delay marked
    zs = slice(sl.start + span // 3, sl.start + span // 3 + int(np.pi / fig4.omega_rad_s / dt))
    tz = t[zs]
    az.plot(tz, fig4.laser[zs] * DEG, color=COLORS["laser"], lw=4.0, alpha=0.35, label="laser")
    az.plot(tz, fig4.causal[zs] * DEG, "--", color=COLORS["causal"], label="causal filter")
    az.plot(tz, fig4.smooth[zs] * DEG, color=COLORS["smooth"], lw=1.2, label="smoother")
    d = fig4.delay_ms
    if np.isfinite(d):
        k = int(np.argmax(np.abs(np.gradient(fig4.laser[zs]))))
        y0 = fig4.laser[zs][k] * DEG
        az.annotate("", xy=(tz[k] + d * 1e-3, y0), xytext=(tz[k], y0),
                    arrowprops={"arrowstyle": "<->", "color": "k"})
        az.text(tz[k] + 0.5 * d * 1e-3, y0, f"  causal delay {d:.1f} ms", va="bottom",
                ha="left")
    az.set_xlabel("time from the start of the record (s)")
    az.set_ylabel("flap β (deg)")
    az.set_title("Zoom: the causal filter lags the laser; the smoother does not")
    az.legend(loc="best")
    fig.tight_layout()
    return save(fig, path)
