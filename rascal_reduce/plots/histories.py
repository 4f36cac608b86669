"""β, ζ, θ time histories of every blade, with the fault intervals shaded."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.patches as mpatches
import numpy as np

from rascal_reduce.plots.style import (
    DEG,
    FAULT_COLORS,
    TIME_LABEL,
    Array,
    FaultSpan,
    axes_grid,
    blade_color,
    draw_band,
    draw_history,
    no_data,
    save,
    shade_spans,
)

#: the three angles, their labels, and which sensor groups' faults touch them
ANGLES = (("beta", "flap β (deg)"), ("zeta", "lag ζ (deg)"), ("theta", "feathering θ (deg)"))
_SENSORS = {"beta": ("laser", "accel"), "zeta": ("laser", "accel"), "theta": ("laser",)}
_SENSOR_NAME = {"laser": "laser fault", "accel": "accelerometer fault"}


def plot_blade_histories(t_s: Array, blades: Mapping[int, Mapping[str, Array]],
                         faults: Sequence[FaultSpan], path: str | Path,
                         sigma: Mapping[int, Mapping[str, Array]] | None = None) -> Path:
    """One row per blade, one column per angle (β, ζ, θ in degrees) against time in s.

    ``sigma[k][name]``, when given, is the angle's 1-σ (rad): its ±2σ band is shaded
    about the history.

    ``blades[k][name]`` is blade k's angle in rad on the rows ``t_s``. Each blade's fault
    intervals are shaded (laser faults on all three angles, accelerometer faults on β and
    ζ, which the accelerometers feed). A long history is drawn as its min/max band per
    screen column with the band's mean, so that peaks are not lost.
    """
    ks = sorted(blades)
    fig, axes = axes_grid(max(1, len(ks)), 3, figsize=(14, 1.9 * max(1, len(ks)) + 0.8),
                          sharex=True)
    span = float(t_s[-1] - t_s[0]) if t_s.size > 1 else 1.0
    for r, k in enumerate(ks):
        mine = [f for f in faults if f.blade == k]
        for c, (name, label) in enumerate(ANGLES):
            ax = axes[r, c]
            y = np.asarray(blades[k].get(name, np.full(t_s.size, np.nan)), dtype=float)
            if np.isfinite(y).any():
                s = (sigma or {}).get(k, {}).get(name)
                if s is not None:
                    draw_band(ax, t_s, (y - 2 * s) * DEG, (y + 2 * s) * DEG, "k")
                draw_history(ax, t_s, y * DEG, blade_color(k))
            else:
                no_data(ax, f"blade {k}: no {name} estimate (NaN throughout)")
            for sensor in _SENSORS[name]:
                spans = [(f.start_s, f.end_s) for f in mine if f.sensor == sensor]
                shade_spans(ax, spans, FAULT_COLORS[sensor], span,
                            label=_SENSOR_NAME[sensor])
            ax.set_ylabel(label)
            ax.set_title(f"blade {k}: {label.split(' (')[0]}", loc="left")
            if r == len(ks) - 1:
                ax.set_xlabel(TIME_LABEL)
    if not ks:
        no_data(axes[0, 0], "no blades")
    # one legend for the fault shading, if any
    handles = []
    for sensor in ("laser", "accel"):
        if any(f.sensor == sensor for f in faults):
            handles.append(mpatches.Patch(color=FAULT_COLORS[sensor], alpha=0.25,
                                          label=_SENSOR_NAME[sensor]))
    fig.suptitle("Blade angle histories" + (" (shaded: fault intervals)" if handles else ""),
                 fontsize=11)
    if handles:
        fig.legend(handles=handles, loc="upper right", ncol=len(handles))
    fig.tight_layout()
    return save(fig, path)
