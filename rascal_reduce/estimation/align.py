"""Time base and alignment (``docs/estimation.md`` §1).

The estimator runs on one uniform time base at the accelerometer rate. Every sensor,
the accelerometers included, is aligned at its own timestamps (``t0_ns + dt_ns``, ICD
section 3) by local cubic interpolation, and **never across a gap**: a target time whose
two bracketing source samples are further apart than ``max_gap_ns`` (a few nominal
periods) gets NaN. Invalid (NaN) source samples are dropped first, so that they form
gaps.

The cubic is the Lagrange polynomial through the four samples around each target, at
their true times (est. 1.1). It is exact for a cubic whatever the spacing, so sampling
scatter costs nothing, and its error on a sinusoid of ω is about ``(ωh)⁴/40`` of its
amplitude on average: 6e-5 at 1/rev and 1e-3 at 2/rev for a 100-Hz sensor, against
``(ωh)²/8`` = 1 % and 4 % for linear interpolation. Where a target coincides with a
sample, it returns that sample exactly.

On a uniform grid, :func:`derivative` is the five-point central difference (est. 3.2),
whose error on a sinusoid is ``(ωh)⁴/30``. :func:`delay_ms` is the delay of one signal
behind another on a common time base (§9).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from rascal_reduce.core.arrays import ScopedMemo, rows_finite, windowed_median
from rascal_reduce.core.errors import InputError
from rascal_reduce.core.spill import Appender, Spill, windows

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
IntArray = NDArray[np.int64]

#: a gap longer than this many nominal periods is never interpolated across
MAX_GAP_PERIODS = 3.0
#: samples per window of the whole-record clock functions below
PERIOD_WINDOW = 1 << 16


def nominal_period_ns(t_ns: IntArray) -> float:
    """A sensor's sample period, ns: the mean of the intervals within half a median
    interval of the median. Dropouts (long intervals) and duplicates are left out, and
    the mean of scattered intervals telescopes to the clock's true period, where their
    median would carry the scatter's sampling noise (4e-4 of a period for 25 000 samples
    at ±6 % scatter).

    Window by window (``PERIOD_WINDOW`` samples; the median exact,
    :func:`~rascal_reduce.core.arrays.windowed_median`, and the mean of integers exact), so
    that a long record costs a window's temporaries: the same number as at once."""
    n = t_ns.size

    def part(a: int, b: int) -> IntArray:  # the positive intervals ending at a … b − 1
        d = np.diff(t_ns[max(a - 1, 0):b])
        return d[d > 0]

    med = windowed_median(part, n, PERIOD_WINDOW)
    if not np.isfinite(med):
        raise InputError("a sensor has fewer than two distinct sample times")
    total, count = 0, 0
    for a, b, _, _ in windows(n, PERIOD_WINDOW):
        d = part(a, b)
        near = d[(d > 0.5 * med) & (d < 1.5 * med)]
        total, count = total + int(near.sum()), count + near.size
    return float(total) / count if count else med


def uniform_time_base(t_ns_list: list[IntArray], t_lo_ns: int | None = None,
                      t_hi_ns: int | None = None,
                      periods_ns: list[float] | None = None,
                      spill: Spill | None = None) -> IntArray:
    """A uniform grid at the median period of the given clocks, spanning their union
    (clipped to ``[t_lo_ns, t_hi_ns]`` when given). ``periods_ns``: the clocks'
    :func:`nominal_period_ns`, if known already. Made window by window, into ``spill``
    when given."""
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
    out = Appender(spill)
    for a, b, _, _ in windows(n, PERIOD_WINDOW):
        out.append(t0 + np.round(np.arange(a, b) * dt).astype(np.int64))
    return out.done(np.int64)


def lagrange_weights(tc: Array, t0: Array, t1: Array, t2: Array, t3: Array
                     ) -> tuple[Array, Array, Array, Array]:
    """Lagrange weights of the nodes ``t0 … t3`` at ``tc`` (est. 1.1): ``w_j = Π_{k≠j}
    (tc − t_k)/(t_j − t_k)``, each shape (n,)."""
    d0, d1, d2, d3 = tc - t0, tc - t1, tc - t2, tc - t3
    a01, a02, a03, a12, a13, a23 = t0 - t1, t0 - t2, t0 - t3, t1 - t2, t1 - t3, t2 - t3
    return (d1 * d2 * d3 / (a01 * a02 * a03), -(d0 * d2 * d3) / (a01 * a12 * a13),
            d0 * d1 * d3 / (a02 * a12 * a23), -(d0 * d1 * d2) / (a03 * a13 * a23))


def _cubic(v: Array, s: NDArray[np.intp], w: tuple[Array, Array, Array, Array]) -> Array:
    """The cubic through samples ``s … s+3`` of every column of ``v``, weights ``w``."""
    out = np.empty((s.size, v.shape[1]))
    nodes = (s, s + 1, s + 2, s + 3)
    for j in range(v.shape[1]):
        col = np.ascontiguousarray(v[:, j])
        # w0 x0 + w1 x1 + w2 x2 + w3 x3, summed in that order, in place
        acc = np.take(col, nodes[0])
        acc *= w[0]
        for node, wk in zip(nodes[1:], w[1:], strict=True):
            term = np.take(col, node)
            term *= wk
            acc += term
        out[:, j] = acc
    return out


@dataclass(frozen=True)
class _Stencil:
    """What :func:`interp_gapped` computes from the times alone (the source's, its valid
    rows', the targets' and the gap): shared by every column and every call with the same
    times. ``copy``: the targets are the valid samples ``copy`` themselves; otherwise
    cubic rows ``rows`` (``None``: all) of samples ``s … s+3`` with weights ``w``, the
    other rows linear in ``te`` over ``ts``, and ``bad`` the NaN rows."""

    copy: slice | None
    s: NDArray[np.intp] | None = None
    w: tuple[Array, Array, Array, Array] | None = None
    rows: NDArray[np.intp] | None = None
    te: Array | None = None
    ts: Array | None = None
    bad: NDArray[np.bool_] | None = None

    def apply(self, v: Array, ok: NDArray[np.bool_], n_dst: int) -> Array:
        """The interpolated columns of ``v`` (valid rows ``ok``), shape (n_dst, c)."""
        if self.copy is not None:
            return v[self.copy].copy()
        if self.bad is None:  # fewer than two valid samples
            return np.full((n_dst, v.shape[1]), np.nan)
        if not ok.all():
            v = v[ok]
        assert self.te is not None and self.ts is not None
        if self.rows is None:
            assert self.s is not None and self.w is not None
            out = _cubic(v, self.s, self.w)
        else:
            out = np.empty((n_dst, v.shape[1]))
            for j in range(v.shape[1]):
                out[:, j] = np.interp(self.te, self.ts, v[:, j])
            if self.rows.size:
                assert self.s is not None and self.w is not None
                out[self.rows] = _cubic(v, self.s, self.w)
        out[self.bad] = np.nan
        return out


def _stencil(t_src_ns: IntArray, ok: NDArray[np.bool_], t_dst_ns: IntArray,
             max_gap_ns: float) -> _Stencil:
    """:func:`interp_gapped`'s stencil (see there)."""
    # targets on a run of valid samples themselves (a uniform recorder on the grid): the
    # samples, as the cubic would give them
    if t_dst_ns.size and t_src_ns.size >= t_dst_ns.size:
        i0 = int(np.searchsorted(t_src_ns, t_dst_ns[0]))
        i1 = i0 + t_dst_ns.size
        if i1 <= t_src_ns.size and t_src_ns[i1 - 1] == t_dst_ns[-1] and ok[i0:i1].all() \
                and np.array_equal(t_src_ns[i0:i1], t_dst_ns):
            return _Stencil(slice(i0, i1))
    t = t_src_ns[ok]
    if t.size < 2:
        return _Stencil(None)
    # float seconds relative to the first sample keep ns resolution (ns since the epoch
    # do not fit a float64 exactly)
    t0 = int(t[0])
    ts = (t - t0).astype(float)
    td = (t_dst_ns - t0).astype(float)
    m = ts.size
    gap_after = np.diff(ts) > max_gap_ns  # a gap between samples i and i + 1
    gaps = np.flatnonzero(gap_after)
    # the run of samples of each source sample: its first and last index
    run = np.r_[0, np.cumsum(gap_after)]
    starts = np.r_[0, gaps + 1]
    stops = np.r_[gaps, m - 1]
    i = np.clip(np.searchsorted(ts, td, side="right") - 1, 0, m - 2)  # ts[i] <= t < ts[i+1]
    # beyond an end, at most half an interval of extrapolation, then held
    h_lo, h_hi = ts[1] - ts[0], ts[-1] - ts[-2]
    te = np.clip(td, ts[0] - 0.5 * h_lo, ts[-1] + 0.5 * h_hi)
    r = run[i]
    lo, hi = starts[r], stops[r]
    s = np.clip(i - 1, lo, hi - 3)
    cubic = hi - lo >= 3
    rows = None if cubic.all() else np.flatnonzero(cubic)
    if rows is not None:
        s = s[rows]
    w = lagrange_weights(te if rows is None else te[rows], ts[s], ts[s + 1], ts[s + 2],
                         ts[s + 3]) if s.size else None
    bad = td < -max_gap_ns / 2
    if gaps.size > 32:  # many gaps: one vectorised pass over the bracketing spans
        k = np.clip(np.searchsorted(ts, td, side="right"), 1, ts.size - 1)
        bad |= (ts[k] - ts[k - 1]) > max_gap_ns
    else:
        for g in gaps:  # each is a dropout, not a sample
            bad |= (td > ts[g]) & (td < ts[g + 1])
    bad |= td > ts[-1] + max_gap_ns / 2
    if not ok[0]:  # invalid samples before the first valid one: a gap, not an end
        bad |= td < 0.0
    if not ok[-1]:
        bad |= td > ts[-1]
    return _Stencil(None, s, w, rows, te, ts, bad)


#: the stencils of the last few distinct times, inside ``shared_stencils()`` (a chunk's
#: work: every blade of a chunk, and each of a blade's quantities, is aligned at the same
#: times when the sensors share a clock, and the stencil is most of the cost)
_STENCILS = ScopedMemo(8)
shared_stencils = _STENCILS.scope
F = TypeVar("F", bound=Callable[..., Any])


def sharing_stencils(fn: F) -> F:
    """``fn`` run inside :func:`shared_stencils` (a chunk's task)."""
    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with shared_stencils():
            return fn(*args, **kwargs)
    return cast(F, run)


def interp_gapped(t_src_ns: IntArray, values: Array, t_dst_ns: IntArray,
                  max_gap_ns: float) -> Array:
    """Local cubic interpolation of ``values`` (shape (m,) or (m, c)) onto ``t_dst_ns``,
    at the samples' true times (est. 1.1).

    A row of ``values`` with any NaN is dropped first (a multi-column sample is valid
    only as a whole). The four samples of a target never straddle a gap: next to one, or
    to an end, the stencil shifts into the target's own run of samples, and a run of
    fewer than four samples is interpolated linearly. A target whose bracketing samples
    are more than ``max_gap_ns`` apart, or which lies beyond the ends by more than half of
    that, is NaN; up to that, beyond an end, the cubic is extrapolated by at most half a
    sample interval and then held. Beyond an end that is an invalid row, nothing is
    extrapolated: a window that begins or ends inside a stretch of invalid samples gives
    the same targets as the whole record would.

    The stencil (the rows and weights, which depend on the times alone) is shared by the
    columns, and remembered across the calls inside :func:`shared_stencils`.
    """
    v = np.asarray(values, float)
    one_d = v.ndim == 1
    if one_d:
        v = v[:, None]
    ok = rows_finite(v)
    t_src_ns, t_dst_ns, gap = np.asarray(t_src_ns), np.asarray(t_dst_ns), float(max_gap_ns)
    st = _STENCILS.get((t_src_ns, ok, t_dst_ns, gap),
                       lambda: _stencil(t_src_ns, ok, t_dst_ns, gap))
    out = st.apply(v, ok, t_dst_ns.size)
    return out[:, 0] if one_d else out


def derivative(x: Array, h_s: float) -> Array:
    """d/dt along axis 0 of samples ``h_s`` apart (est. 3.2): the five-point central
    difference inside, ``np.gradient``'s second-order one-sided differences at the two
    samples of each end. NaN spreads two samples."""
    x = np.asarray(x, float)
    n = x.shape[0]
    if n < 5:
        return np.gradient(x, h_s, axis=0)
    out = np.empty_like(x)
    # d[i] = (x[i−2] − 8x[i−1] + 8x[i+1] − x[i+2]) / 12h                       (est. 3.2)
    out[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * h_s)
    g = np.gradient(np.concatenate([x[:3], x[-3:]]), h_s, axis=0)
    out[:2], out[-2:] = g[:2], g[-2:]
    return out


def delay_ms(ref: Array, est: Array, dt_s: float, max_lag_s: float = 0.12) -> float:
    """Delay of ``est`` behind ``ref`` from the cross-correlation peak, with a parabolic
    sub-sample refinement (estimation.md §9). Positive: ``est`` lags.

    Both are taken less their mean over the samples valid in both, and zero elsewhere;
    the correlation ``c(k) = Σ_i ref_i est_{i+k}`` (``scipy.signal.correlate`` by FFT,
    ``correlation_lags``) is searched over ``|k| ≤ max_lag_s / dt_s``, and the parabola
    through its peak and the two lags either side places the peak between samples. NaN
    with fewer than 1000 samples valid in both.
    """
    ref, est = np.asarray(ref, float), np.asarray(est, float)
    ok = np.isfinite(ref) & np.isfinite(est)
    if ok.sum() < 1000:
        return float("nan")
    a = np.where(ok, ref - np.mean(ref[ok]), 0.0)
    b = np.where(ok, est - np.mean(est[ok]), 0.0)
    L = int(max_lag_s / dt_s)
    c_all = signal.correlate(b, a, mode="full", method="fft")
    lags_all = signal.correlation_lags(b.size, a.size, mode="full")
    near = np.abs(lags_all) <= L
    c, lags = c_all[near], lags_all[near]
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.size - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den != 0 else 0.0
    return float((lags[i] + frac) * dt_s * 1e3)


def topic_window(td: Any, t_lo: int, t_hi: int, pad_ns: float) -> slice:
    """Rows of a topic (anything with a sorted ``t_ns``) within ``[t_lo − pad, t_hi + pad]``."""
    # integer keys: a float key would make searchsorted convert the whole column
    keys = np.array([t_lo - math.floor(pad_ns), t_hi + math.ceil(pad_ns)], np.int64)
    i0, i1 = np.searchsorted(td.t_ns, keys, side="left")
    return slice(int(i0), int(i1) + 1)
