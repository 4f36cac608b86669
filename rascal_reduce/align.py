"""Time base and alignment (``docs/estimation.md`` §1).

The estimator runs on one uniform time base at the accelerometer rate. Every other
sensor is aligned at its own timestamps by linear interpolation, and **never across a
gap**: a target time whose two bracketing source samples are further apart than
``max_gap_ns`` (a few nominal periods) gets NaN. Invalid (NaN) source samples are
dropped first, so that they form gaps.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .arrays import rows_finite
from .errors import InputError

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
IntArray = NDArray[np.int64]

#: a gap longer than this many nominal periods is never interpolated across
MAX_GAP_PERIODS = 3.0


def nominal_period_ns(t_ns: IntArray) -> float:
    """Median sample interval, ns (robust to dropouts and jitter)."""
    d = np.diff(t_ns)
    d = d[d > 0]
    if d.size == 0:
        raise InputError("a sensor has fewer than two distinct sample times")
    return float(np.median(d))


def uniform_time_base(t_ns_list: list[IntArray], t_lo_ns: int | None = None,
                      t_hi_ns: int | None = None,
                      periods_ns: list[float] | None = None) -> IntArray:
    """A uniform grid at the median period of the given clocks, spanning their union
    (clipped to ``[t_lo_ns, t_hi_ns]`` when given). ``periods_ns``: the clocks'
    :func:`nominal_period_ns`, if known already."""
    if periods_ns is None:
        periods_ns = [nominal_period_ns(t) for t in t_ns_list]
    dt = float(np.median(periods_ns))
    t0 = min(int(t[0]) for t in t_ns_list)
    t1 = max(int(t[-1]) for t in t_ns_list)
    if t_lo_ns is not None:
        t0 = max(t0, t_lo_ns)
    if t_hi_ns is not None:
        t1 = min(t1, t_hi_ns)
    n = int(np.floor((t1 - t0) / dt)) + 1
    return t0 + np.round(np.arange(n) * dt).astype(np.int64)


def interp_gapped(t_src_ns: IntArray, values: Array, t_dst_ns: IntArray,
                  max_gap_ns: float) -> Array:
    """Linear interpolation of ``values`` (shape (m,) or (m, c)) onto ``t_dst_ns``.

    A row of ``values`` with any NaN is dropped first (a multi-column sample is valid
    only as a whole). A target whose bracketing samples are more than ``max_gap_ns``
    apart, or which lies beyond the ends by more than half of that, is NaN. Beyond an end
    that is an invalid row, nothing is extrapolated: a window that begins or ends inside
    a stretch of invalid samples gives the same targets as the whole record would.
    """
    v = np.asarray(values, float)
    one_d = v.ndim == 1
    if one_d:
        v = v[:, None]
    ok = rows_finite(v)
    t = t_src_ns[ok]
    out = np.full((t_dst_ns.size, v.shape[1]), np.nan)
    if t.size < 2:
        return out[:, 0] if one_d else out
    # float seconds relative to the first sample keep ns resolution (ns since the epoch
    # do not fit a float64 exactly)
    t0 = int(t[0])
    ts = (t - t0).astype(float)
    td = (t_dst_ns - t0).astype(float)
    for j in range(v.shape[1]):
        out[:, j] = np.interp(td, ts, v[ok, j] if not ok.all() else v[:, j])
    gaps = np.flatnonzero(np.diff(ts) > max_gap_ns)
    bad = td < -max_gap_ns / 2
    if gaps.size > 32:  # many gaps: one vectorised pass over the bracketing spans
        i = np.clip(np.searchsorted(ts, td, side="right"), 1, ts.size - 1)
        bad |= (ts[i] - ts[i - 1]) > max_gap_ns
    else:
        for g in gaps:  # each is a dropout, not a sample
            bad |= (td > ts[g]) & (td < ts[g + 1])
    bad |= td > ts[-1] + max_gap_ns / 2
    if not ok[0]:  # invalid samples before the first valid one: a gap, not an end
        bad |= td < 0.0
    if not ok[-1]:
        bad |= td > ts[-1]
    out[bad] = np.nan
    return out[:, 0] if one_d else out
