"""The health timeline: each blade's laser and accelerometer systems, ok / degraded /
failed, over the flight."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.patches as mpatches
import numpy as np

from rascal_reduce.plots.style import HEALTH_COLORS, TIME_LABEL, Array, axes_grid, no_data, save

STATUSES = ("ok", "degraded", "failed")


def status_runs(codes: np.ndarray) -> list[tuple[int, int, int]]:
    """``(first row, last row, code)`` of each run of equal codes."""
    c = np.asarray(codes)
    if c.size == 0:
        return []
    cut = np.flatnonzero(c[1:] != c[:-1]) + 1
    a = np.concatenate([[0], cut])
    b = np.concatenate([cut - 1, [c.size - 1]])
    return [(int(i), int(j), int(c[i])) for i, j in zip(a, b, strict=True)]


def plot_health(t_s: Array, systems: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """One bar per system (e.g. ``"blade 1 laser"``), coloured by status along time.

    ``systems[label]`` holds a status code per row of ``t_s``: 0 ok, 1 degraded, 2 failed
    (the index into :data:`STATUSES`); any other value is drawn grey (unknown).
    """
    labels = list(systems)
    fig, axes = axes_grid(1, 1, figsize=(13, 0.45 * max(2, len(labels)) + 1.6))
    ax = axes[0, 0]
    if not labels or t_s.size == 0:
        no_data(ax, "no health data")
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.0
    for row, label in enumerate(labels):
        y = len(labels) - 1 - row
        codes = np.asarray(systems[label])
        by_code: dict[int, list[tuple[float, float]]] = {}
        for i, j, code in status_runs(codes):
            by_code.setdefault(code, []).append((float(t_s[i]), float(t_s[j] - t_s[i] + dt)))
        for code, bars in by_code.items():
            color = HEALTH_COLORS[STATUSES[code]] if 0 <= code < 3 else "#bbbbbb"
            ax.broken_barh(bars, (y - 0.38, 0.76), facecolors=color, lw=0)
    ax.set_yticks(range(len(labels)), list(reversed(labels)))
    ax.set_ylim(-0.6, max(1, len(labels)) - 0.4)
    if t_s.size:
        ax.set_xlim(float(t_s[0]), float(t_s[-1] + dt))
    ax.grid(axis="y", visible=False)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("system (blade, sensor group)")
    handles = [mpatches.Patch(color=HEALTH_COLORS[s], label=s) for s in STATUSES]
    ax.legend(handles=handles, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=3)
    ax.set_title("Sensor health: ok / degraded / failed per blade and system", loc="left")
    fig.tight_layout()
    return save(fig, path)
