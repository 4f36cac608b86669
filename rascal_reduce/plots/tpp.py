"""The tip-path plane: multi-blade coordinates over time and the 1c–1s trace."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.collections import LineCollection

from rascal_reduce.plots.style import (
    DEG,
    TIME_LABEL,
    Array,
    axes_grid,
    draw_history,
    no_data,
    save,
    shade_spans,
)

_NAMES = {"beta": ("β", "flap"), "zeta": ("ζ", "lag")}
_PARTS = {"beta": (("0", "coning"), ("1c", "longitudinal flap"), ("1s", "lateral flap")),
          "zeta": (("0", "collective lag"), ("1c", "longitudinal lag"),
                   ("1s", "lateral lag"))}
_TITLE = {"beta": "Tip-path plane: flap multi-blade coordinates",
          "zeta": "Lag multi-blade coordinates"}


def _bin_mean(y: Array, n_out: int) -> Array:
    """Means of ``y`` over ``n_out`` equal runs (NaN-aware); ``y`` itself when short."""
    if y.size <= n_out:
        return y
    edges = np.linspace(0, y.size, n_out + 1).astype(np.int64)
    fin = np.isfinite(y)
    cnt = np.add.reduceat(fin.astype(np.int64), edges[:-1])
    s = np.add.reduceat(np.where(fin, y, 0.0), edges[:-1])
    out = np.full(n_out, np.nan)
    out[cnt > 0] = s[cnt > 0] / cnt[cnt > 0]
    return out


def _runs(mask: np.ndarray, t: Array) -> list[tuple[float, float]]:
    """``(start, end)`` times of the runs where ``mask`` is true."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[i]), float(t[j])) for i, j in zip(a, b, strict=True)]


def plot_tpp(t_s: Array, coeffs: Mapping[str, Array], path: str | Path, *, axis: str = "beta",
             blades_used: np.ndarray | None = None, n_blades: int = 4,
             rev_s: float | None = None) -> Path:
    """Coning ``{axis}_0``, ``{axis}_1c`` and ``{axis}_1s`` (deg) against time, and the
    ``1c``–``1s`` trace coloured by time.

    ``coeffs`` maps ``"{axis}_0"``, ``"{axis}_1c"``, ``"{axis}_1s"`` to rad on ``t_s``.
    With ``blades_used`` (the tpp bitmask), the rows fitted from fewer than ``n_blades``
    blades are shaded, and rows with no fit at all are gaps. With ``rev_s`` (one
    revolution, s), the trace is drawn as one-revolution means, which remove the N/rev
    content of the coefficients; otherwise as at most 3000 bin means.
    """
    sym, word = _NAMES[axis]
    fig, axes = axes_grid(3, 2, figsize=(13, 7.5),
                          gridspec_kw={"width_ratios": [2.2, 1]})
    gs = axes[0, 1].get_gridspec()
    for a in axes[:, 1]:
        a.remove()
    tr: Any = fig.add_subplot(gs[:, 1])
    span = float(t_s[-1] - t_s[0]) if t_s.size > 1 else 1.0
    partial: list[tuple[float, float]] = []
    if blades_used is not None:
        full = (1 << n_blades) - 1
        bu = np.asarray(blades_used).astype(np.int64)
        partial = _runs((bu != full) & (bu != 0), t_s)
    for r, (part, what) in enumerate(_PARTS[axis]):
        ax = axes[r, 0]
        y = np.asarray(coeffs.get(f"{axis}_{part}", np.full(t_s.size, np.nan)), dtype=float)
        if np.isfinite(y).any():
            draw_history(ax, t_s, y * DEG, "#1f77b4")
        else:
            no_data(ax, f"no {axis}_{part} (fewer than three usable blades)")
        shade_spans(ax, partial, "#ff9f1c", span,
                    label=f"fit from fewer than {n_blades} blades" if r == 0 else None)
        ax.set_ylabel(f"{sym}_{part} (deg)")
        ax.set_title(f"{what} {sym}_{part}", loc="left")
        if r == 2:
            ax.set_xlabel(TIME_LABEL)
        else:
            ax.tick_params(labelbottom=False)
    if partial:
        axes[0, 0].legend(loc="lower right", bbox_to_anchor=(1.0, 1.0))
    x = np.asarray(coeffs.get(f"{axis}_1c", np.full(t_s.size, np.nan)), dtype=float) * DEG
    y = np.asarray(coeffs.get(f"{axis}_1s", np.full(t_s.size, np.nan)), dtype=float) * DEG
    n_out = 3000
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    if rev_s is not None and np.isfinite(rev_s) and rev_s > 0 and t_s.size * dt > 4 * rev_s:
        n_out = max(2, int(t_s.size * dt / rev_s))
        how = "one-revolution means"
    else:
        how = f"{n_out}-bin means"
    xb, yb, tb = _bin_mean(x, n_out), _bin_mean(y, n_out), _bin_mean(t_s, n_out)
    fin = np.isfinite(xb) & np.isfinite(yb)
    if fin.sum() >= 2:
        pts = np.column_stack([xb, yb])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        good = fin[:-1] & fin[1:]
        lc = LineCollection(list(segs[good]), cmap="viridis", lw=1.0)
        lc.set_array(tb[:-1][good])
        tr.add_collection(lc)
        tr.plot(xb[fin][0], yb[fin][0], "o", color="k", ms=5, label="start")
        tr.plot(xb[fin][-1], yb[fin][-1], "s", color="k", ms=5, label="end")
        tr.autoscale_view()
        tr.set_aspect("equal", adjustable="datalim")
        cb = fig.colorbar(lc, ax=tr, shrink=0.8, pad=0.02)
        cb.set_label(TIME_LABEL)
        tr.legend(loc="best")
    else:
        no_data(tr, f"no {axis}_1c / {axis}_1s")
    tr.axhline(0.0, color="k", lw=0.5)
    tr.axvline(0.0, color="k", lw=0.5)
    tr.set_xlabel(f"{sym}_1c (deg)")
    tr.set_ylabel(f"{sym}_1s (deg)")
    tr.set_title(f"{word} {sym}_1c–{sym}_1s trace" + (f" ({how})" if x.size > n_out else ""),
                 loc="left")
    fig.suptitle(_TITLE[axis], fontsize=11)
    fig.tight_layout()
    return save(fig, path)
