"""The one plot style of rascal-reduce, and the atomic PNG writer."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..outputs import atomic_write_bytes  # noqa: E402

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
          "points": "#ff7f0e"}


def new_figure(nrows: int = 1, ncols: int = 1, **kw) -> tuple[Figure, object]:
    """A figure in the house style (``plt.subplots`` under the style's rc)."""
    with plt.rc_context(RC):
        fig, ax = plt.subplots(nrows, ncols, **kw)
    return fig, ax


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
