"""Per-channel sensor validity: fault masks and fault intervals (``docs/faults.md``).

Every detector is a pure, vectorised function of one channel's samples. Each returns a
boolean mask over the samples, or, for gaps in time, intervals. Every threshold comes
from the channel's own noise estimate (:func:`noise_sigma`), never from a constant in
physical units.

* ``invalid`` (:func:`invalid`): NaN or infinite, outside the valid window (a lost
  reflection), or, for a sensor with a range, beyond ``ABSURD_RANGE_FACTOR`` times it
  (:func:`absurd`: an accelerometer clips at its range, it cannot report more);
* ``saturated`` (:func:`saturated`): ``|x| ≥ range``, less 1e-9 relative for rounding;
* ``stuck`` (:func:`stuck`): the range of x over a sliding window below
  ``STUCK_FLOOR_FRACTION`` of the channel's own floor (its noise σ, or its quantum): the
  reading does not change at all, whatever the blade does;
* ``spike`` (:func:`spikes`): the residual of a sample from the cubic through its
  neighbours, at their true times (:func:`cubic_residual`), above ``SPIKE_SIGMAS`` σ;
* ``dropout`` (:func:`dropouts`): a sample interval above ``DROPOUT_FACTOR`` periods;
* ``timing`` (:func:`timing`): non-increasing timestamps, in recorded order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from rascal_reduce.core.spill import Appender, Spill, windows
from rascal_reduce.estimation.noise import (
    CubicResidual,
    cubic_residual,
    floor_sigma,
    mad_sigma,
    shared_residual_stencils,
)
from rascal_reduce.estimation.noise import (
    noise_sigma as noise_sigma,  # the floor, for the detectors' callers
)

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
Mask = NDArray[np.bool_]

#: a window whose range stays below this fraction of the channel's floor (noise σ or
#: quantum) is stuck. White noise alone spans about 5 σ over the window, and the chance
#: that it spans less than 0.5 σ is below 1e-60: a healthy channel is never stuck, however
#: still the blade, and σ may be overestimated up to 10 times without a false alarm
STUCK_FLOOR_FRACTION = 0.5
#: sliding window of the stuck test, s
STUCK_WINDOW_S = 0.25
#: a residual from the local cubic beyond this many robust σ is a spike
SPIKE_SIGMAS = 12.0
#: a sample interval beyond this many nominal periods is a dropout
DROPOUT_FACTOR = 1.5
#: flagged samples closer than this are one fault interval, s
MERGE_GAP_S = 0.05
#: a reading beyond this many times the sensor's range is not a measurement (a clipped
#: sensor reports its range, never more): invalid, not saturated
ABSURD_RANGE_FACTOR = 2.0


@dataclass(frozen=True)
class FaultInterval:
    """One fault, in the ICD section-6 ``faults`` form."""

    blade: int
    sensor: str  # "laser" | "accel"
    channel: str
    start_ns: int
    end_ns: int
    kind: str

    def to_dict(self) -> dict[str, Any]:
        return {"blade": self.blade, "sensor": self.sensor, "channel": self.channel,
                "start_ns": int(self.start_ns), "end_ns": int(self.end_ns), "kind": self.kind}


def every_blade_dropout(channel: str, spans: list[tuple[int, int]], n_blades: int
                        ) -> list[dict[str, Any]]:
    """The records of a loss that takes every blade's accelerometer model with it (the
    hub force, the azimuth): per span ``(start_ns, end_ns)``, one ``accel`` ``dropout``
    of ``channel`` per blade (docs/icd-extensions.md)."""
    return [FaultInterval(k, "accel", channel, a, b, "dropout").to_dict()
            for a, b in spans for k in range(1, n_blades + 1)]


def quantum(x: Array) -> float:
    """The channel's resolution: the smallest step between successive distinct valid
    readings (NaN with fewer than two distinct values)."""
    x = np.asarray(x, float)
    d = np.abs(np.diff(x[np.isfinite(x)]))
    d = d[d > 0]
    return float(d.min()) if d.size else float("nan")


def floor(sigma: float, q: float) -> float:
    """A channel's floor, the smallest change it can show: its white-noise σ, or, for a
    sensor whose noise is below its resolution, the RMS quantisation error ``q/√12``."""
    vals = [v for v in (sigma, q / np.sqrt(12.0)) if np.isfinite(v) and v > 0]
    return max(vals) if vals else 0.0


def invalid(x: Array, lo: float | None = None, hi: float | None = None) -> Mask:
    """NaN, infinite, or outside ``[lo, hi]``."""
    x = np.asarray(x, float)
    bad = ~np.isfinite(x)
    if lo is not None:
        bad |= x < lo
    if hi is not None:
        bad |= x > hi
    return bad


def absurd(x: Array, range_abs: float) -> Mask:
    """Beyond ``ABSURD_RANGE_FACTOR · range_abs`` (or not finite): not a measurement."""
    return ~(np.abs(np.asarray(x, float)) <= ABSURD_RANGE_FACTOR * range_abs)


def saturated(x: Array, range_abs: float) -> Mask:
    """At or beyond the sensor's range."""
    return np.abs(np.asarray(x, float)) >= range_abs * (1.0 - 1e-9)


def _sliding_range(x: Array, w: int) -> Array:
    """max − min over the window of ``w`` samples centred on each sample (NaN-safe)."""
    big = np.where(np.isfinite(x), x, np.nan)
    hi = ndimage.maximum_filter1d(np.nan_to_num(big, nan=-np.inf), w, mode="nearest")
    lo = ndimage.minimum_filter1d(np.nan_to_num(big, nan=np.inf), w, mode="nearest")
    return hi - lo


def stuck(x: Array, fs_hz: float, floor_: float, window_s: float = STUCK_WINDOW_S) -> Mask:
    """Samples inside a window whose range stays below ``STUCK_FLOOR_FRACTION`` of the
    channel's floor (:func:`floor`).

    A healthy channel's window spans at least its noise, about 5 σ, however still the
    blade: a laser with 20 µm of noise is not stuck because the blade is still. A stuck
    channel's window spans nothing. With a floor of 0 (a channel that never changes at
    all), every window of identical readings is stuck.
    """
    x = np.asarray(x, float)
    w = max(int(round(window_s * fs_hz)), 5)
    out = np.zeros(x.size, dtype=bool)
    if x.size < w or not np.isfinite(floor_) or floor_ < 0:
        return out
    bound = STUCK_FLOOR_FRACTION * floor_
    # Screening, exact: a flat window (range below the bound) holds a whole block of
    # ``L`` aligned samples with 2L − 1 ≤ w, whose range is no larger. Only the windows
    # near such a block, and near the record's ends (where a window holds fewer
    # samples), need the sliding test.
    L = (w + 1) // 2
    n_blk = x.size // L
    blk = np.where(np.isfinite(x[:n_blk * L]), x[:n_blk * L], np.nan).reshape(n_blk, L)
    with np.errstate(invalid="ignore"):
        rng = np.fmax.reduce(blk, axis=1) - np.fmin.reduce(blk, axis=1)
    # an all-invalid block has a NaN range: a candidate, as the full test would see it
    cand = np.flatnonzero(~(rng > bound))
    need = np.zeros(x.size + 1, dtype=np.int64)
    for a, b in ((0, 3 * w), (x.size - 3 * w, x.size)):
        need[max(a, 0)] += 1
        need[min(b, x.size)] -= 1
    np.add.at(need, np.maximum(cand * L - 2 * w, 0), 1)
    np.add.at(need, np.minimum((cand + 1) * L + 2 * w, x.size), -1)
    # runs of samples whose window or spread can touch a candidate; each is tested on its
    # own with 2w samples of context each side, exactly as in the whole record (a sample's
    # result depends on the samples within 2w of it)
    on = np.cumsum(need[:-1]) > 0
    edges = np.flatnonzero(np.diff(np.r_[False, on, False].astype(np.int8)))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        lo, hi = max(a - 2 * w, 0), min(b + 2 * w, x.size)
        out[a:b] = _stuck_exact(x[lo:hi], w, bound)[a - lo:b - lo]
    return out


def _stuck_exact(x: Array, w: int, bound: float) -> Mask:
    """:func:`stuck` on the whole of ``x``, without screening: windows whose range is at
    most ``bound``."""
    # only windows that are mostly valid samples can tell stuck from healthy
    finite = ndimage.uniform_filter1d(np.isfinite(x).astype(float), w, mode="nearest")
    flat = (_sliding_range(x, w) <= bound) & (finite >= 0.8)
    # every sample of a flat window is stuck: spread each flat centre over its window
    return ndimage.maximum_filter1d(flat.astype(np.uint8), w, mode="nearest").astype(bool) \
        & np.isfinite(x)


def spikes(x: Array, t_ns: NDArray[np.int64] | None = None,
           breaks: NDArray[np.int64] | None = None,
           residual: CubicResidual | None = None) -> Mask:
    """Isolated outliers: the residual of a sample from the cubic through its two
    neighbours each side (:func:`cubic_residual`, at the true times), beyond
    ``SPIKE_SIGMAS`` robust σ of that residual, at its local peak.

    The cubic follows the blade's 1/rev and 2/rev motion, so the residual is the noise
    plus any spike. Only samples with four valid neighbours each side within their run are
    judged (``CubicResidual.inner``): at the start or end of a record, or next to a gap or
    a NaN, a one-sided fit cannot tell a spike from a step across the gap or a recorder's
    start-up transient, and such an edge sample also spreads into its neighbours'
    residuals, up to two samples in.

    ``breaks`` are sample indices i with a gap in time between samples i and i+1 (a
    dropout). ``residual`` may pass :func:`~.noise.cubic_residual` of the same samples.
    """
    x = np.asarray(x, float)
    out = np.zeros(x.size, dtype=bool)
    if np.isfinite(x).sum() < 16:
        return out
    if t_ns is None:
        t_ns = np.arange(x.size, dtype=np.int64)
    c = cubic_residual(t_ns, x, breaks) if residual is None else residual
    q = c.normalised
    ok = np.isfinite(q)
    qs = q[ok][::4]  # the robust scale from a quarter of the residuals: plenty, and cheaper
    if qs.size < 4:
        return out
    s = mad_sigma(qs)
    if s <= 0:
        return out
    out[_peaks(q, c.inner, s)] = True
    return out


def _peaks(q: Array, inner: Mask, s: float) -> NDArray[np.intp]:
    """The judged samples (``inner``) whose normalised residual ``q`` is beyond
    ``SPIKE_SIGMAS`` · ``s`` and the peak of the 9 samples around it: a spike's residual
    spreads to its neighbours (2/3 of it on a uniform grid), so only the peak is kept
    (tested only where the bound is exceeded)."""
    aq = np.where(np.isfinite(q), np.abs(q), 0.0)
    big = np.flatnonzero(inner & (aq > SPIKE_SIGMAS * s))
    near9 = np.clip(big[:, None] + np.arange(-4, 5)[None, :], 0, aq.size - 1)
    return big[aq[big] >= aq[near9].max(axis=1, initial=0.0)]


def dropouts(t_ns: NDArray[np.int64], period_ns: float) -> list[tuple[int, int]]:
    """Gaps in the sample times: ``(last sample before, first sample after)``, ns."""
    if t_ns.size < 2:
        return []
    idx = _gaps(np.diff(t_ns), period_ns)
    return [(int(t_ns[i]), int(t_ns[i + 1])) for i in idx]


def _gaps(d: NDArray[np.int64], period_ns: float) -> NDArray[np.intp]:
    """The sample intervals ``d`` that are dropouts."""
    return np.flatnonzero(d > DROPOUT_FACTOR * period_ns)


def timing(t_ns: NDArray[np.int64]) -> Mask:
    """Samples whose time does not increase on the previous one (duplicates, or a clock
    that ran backwards), in recorded order."""
    bad = np.zeros(t_ns.size, dtype=bool)
    if t_ns.size > 1:
        bad[1:] = np.diff(t_ns) <= 0
    return bad


def intervals(t_ns: NDArray[np.int64], mask: Mask, merge_gap_ns: float) -> list[tuple[int, int]]:
    """Runs of flagged samples as ``(start_ns, end_ns)``, merging runs closer than
    ``merge_gap_ns``."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    t = t_ns[idx]
    breaks = np.flatnonzero(np.diff(t) > merge_gap_ns)
    starts = np.r_[0, breaks + 1]
    stops = np.r_[breaks, idx.size - 1]
    return [(int(t[a]), int(t[b])) for a, b in zip(starts, stops, strict=True)]


@dataclass(frozen=True)
class ChannelHealth:
    """One channel's fault masks (over its own samples) and intervals.

    Attributes
    ----------
    exclude : ndarray of bool
        Samples that must not enter the estimator (any fault but a dropout, which has
        no sample).
    faults : list of FaultInterval
    sigma : float
        The channel's noise σ (same unit as the channel).
    """

    exclude: Mask
    faults: list[FaultInterval]
    sigma: float


#: samples per window of :func:`topic_health`: its float temporaries are a window's
HEALTH_WINDOW = 1 << 16


def channel_health(blade: int, sensor: str, channel: str, t_ns: NDArray[np.int64], x: Array,
                   period_ns: float, *, lo: float | None = None, hi: float | None = None,
                   range_abs: float | None = None, spill: Spill | None = None
                   ) -> ChannelHealth:
    """Run every detector on one channel and collect its fault intervals
    (:func:`topic_health` of that channel alone)."""
    return topic_health(blade, sensor, t_ns, {channel: x}, period_ns, lo=lo, hi=hi,
                        range_abs=range_abs, spill=spill)[channel]


def topic_health(blade: int, sensor: str, t_ns: NDArray[np.int64], xs: dict[str, Array],
                 period_ns: float, *, lo: float | None = None, hi: float | None = None,
                 range_abs: float | None = None, spill: Spill | None = None
                 ) -> dict[str, ChannelHealth]:
    """Run every detector on each channel of one topic (its samples ``xs[channel]`` at
    the topic's times ``t_ns``) and collect its fault intervals.

    A sample carries at most one kind. The precedence is invalid, then saturated, then
    stuck, then spike: a saturated burst is not also a string of spikes. With
    ``range_abs``, a reading beyond twice the range (:func:`absurd`) is invalid; one at
    the range (up to twice it) is saturated.

    It works window by window (``HEALTH_WINDOW`` samples, each read with the context its
    decisions look at: the stuck test's two windows, the saturated burst's shoulder, the
    spike's neighbours), so that a long record's float temporaries are a window's; the
    masks (booleans) are whole. The channel-wide numbers (the noise floor and the spike
    scale: medians over the whole record, and the quantum) are gathered in a first pass,
    and the one per-sample float the later passes need again (the residual) is kept in
    ``spill`` when given. The result is the whole record's, bit for bit: every decision
    looks no farther than the context (faults.md; tests/test_streaming.py).

    The first pass runs over the channels window by window together, so that they share
    the residuals' stencils, which depend on the times alone (noise.py); each channel's
    result is what it would be alone.
    """
    n = t_ns.size
    breaks, tm = _clock(t_ns, period_ns)
    chans = {c: _Channel(t_ns, x, breaks, lo, hi, range_abs, spill) for c, x in xs.items()}
    for a, b, a0, b0 in _windows(n, 8):  # pass 1, the channels in lockstep
        with shared_residual_stencils():
            for ch in chans.values():
                ch.first_pass(a, b, a0, b0)
    return {c: ch.finish(blade, sensor, c, period_ns, tm) for c, ch in chans.items()}


class _Channel:
    """One channel's state through :func:`topic_health`'s passes. Pass 1 holds no
    whole-record array in RAM (its invalid and saturated tests are elementwise, made per
    window; what it gathers goes to ``spill``), so that a topic's channels in lockstep
    cost a window each; the later passes run one channel at a time."""

    def __init__(self, t_ns: NDArray[np.int64], x: Array, breaks: NDArray[np.intp],
                 lo: float | None, hi: float | None, range_abs: float | None,
                 spill: Spill | None) -> None:
        self.t_ns, self.x, self.breaks, self.spill = t_ns, x, breaks, spill
        self.lo, self.hi, self.range_abs = lo, hi, range_abs
        self.inv: Mask | None = None  # whole, once pass 1 is done (:meth:`finish`)
        self.sat: Mask | None = None
        # pass 1's gatherings: the residuals kept for the spikes, the floor's sample of
        # them (every third two-sided one of the record), the inner flags, the quantum's
        # steps
        self.q_keep, self.floor_keep, self.inner_keep = (Appender(spill) for _ in range(3))
        self.steps: list[float] = []
        self.n_two, self.last = 0, np.empty(0)

    def masks(self, a0: int, b0: int) -> tuple[Mask, Mask]:
        """Invalid and saturated, samples ``a0 … b0 − 1``."""
        if self.inv is not None and self.sat is not None:
            return self.inv[a0:b0], self.sat[a0:b0]
        xa = np.asarray(self.x[a0:b0], float)
        inv = invalid(xa, self.lo, self.hi)
        sat = np.zeros(xa.size, bool)
        if self.range_abs is not None:
            inv |= absurd(xa, self.range_abs)
            sat = saturated(xa, self.range_abs) & ~inv
        return inv, sat

    def clean(self, a0: int, b0: int, also: Mask | None = None) -> Array:
        inv, sat = self.masks(a0, b0)
        bad = inv | sat if also is None else inv | sat | also[a0:b0]
        return np.where(bad, np.nan, np.asarray(self.x[a0:b0], float))

    def residual(self, a: int, b: int, a0: int, b0: int, also: Mask | None = None,
                 xc: Array | None = None) -> tuple[Array, Mask, Mask]:
        """The window's residuals (of ``xc``, its samples ``a0 … b0 − 1`` cleaned, if
        made already)."""
        br = self.breaks
        sub = br[(br >= a0) & (br < b0)] - a0
        c = cubic_residual(self.t_ns[a0:b0], self.clean(a0, b0, also) if xc is None else xc,
                           sub)
        return c.normalised[a - a0:b - a0], c.two_sided[a - a0:b - a0], c.inner[a - a0:b - a0]

    def first_pass(self, a: int, b: int, a0: int, b0: int) -> None:
        """Pass 1 on one window: the residuals, the floor's sample, the quantum."""
        xc = self.clean(a0, b0)
        q, two, inner = self.residual(a, b, a0, b0, xc=xc)
        self.inner_keep.append(inner)
        qt = q[two]
        self.floor_keep.append(qt[(-self.n_two) % 3::3])
        self.n_two += qt.size
        v = xc[a - a0:b - a0]
        v = np.r_[self.last, v[np.isfinite(v)]]
        d = np.abs(np.diff(v))
        self.steps.append(d[d > 0].min(initial=np.inf))
        self.last = v[-1:] if v.size else self.last
        self.q_keep.append(q)

    def finish(self, blade: int, sensor: str, channel: str, period_ns: float, tm: Mask
               ) -> ChannelHealth:
        """The later passes (stuck, spikes) and the fault intervals."""
        t_ns, n = self.t_ns, self.x.size
        inv, sat = np.zeros(n, bool), np.zeros(n, bool)
        for a, b, _, _ in _windows(n, 0):
            inv[a:b], sat[a:b] = self.masks(a, b)
        self.inv, self.sat = inv, sat
        fs = 1e9 / period_ns
        merge = max(MERGE_GAP_S * 1e9, 3 * period_ns)
        w = max(int(round(STUCK_WINDOW_S * fs)), 5)
        shoulder = int(fs * 0.5) + 1
        ctx = 4 * w + shoulder + 16
        sigma = floor_sigma(np.asarray(self.floor_keep.done()))
        q_min = float(min(self.steps, default=np.inf))
        stk = np.zeros(n, bool)
        for a, b, a0, b0 in _windows(n, ctx):
            stk[a:b] = stuck(self.clean(a0, b0), fs, floor(
                sigma, q_min if np.isfinite(q_min) else float("nan")))[a - a0:b - a0]
        stk &= ~inv & ~sat
        spk = _spikes_windowed(n, self.residual, self.q_keep.done(),
                               self.inner_keep.done(np.bool_), stk, inv, sat, self.spill)
        # a spike next to a saturated span is the burst's shoulder: saturated too
        if sat.any() and spk.any():
            near = ndimage.maximum_filter1d(sat.astype(np.uint8), shoulder) > 0
            sat |= spk & near
            spk &= ~near
        faults: list[FaultInterval] = []
        for kind, m in (("invalid", inv), ("saturated", sat), ("stuck", stk), ("spike", spk)):
            for a, b in intervals(t_ns, m, merge):
                faults.append(FaultInterval(blade, sensor, channel, a, b, kind))
        for i in self.breaks.tolist():  # dropouts(t_ns, period_ns), from the same intervals
            faults.append(FaultInterval(blade, sensor, channel, int(t_ns[i]),
                                        int(t_ns[i + 1]), "dropout"))
        for a, b in intervals(t_ns, tm, merge):
            faults.append(FaultInterval(blade, sensor, channel, a, b, "timing"))
        faults.sort(key=lambda f: (f.start_ns, f.kind))
        exclude = inv | sat
        for m in (stk, spk, tm):
            exclude |= m
        return ChannelHealth(exclude, faults, sigma)


def _windows(n: int, ctx: int) -> Iterator[tuple[int, int, int, int]]:
    """:func:`~rascal_reduce.core.spill.windows` of ``HEALTH_WINDOW`` samples (read at
    module level, so that a test may shrink it)."""
    return windows(n, HEALTH_WINDOW, ctx)


def _clock(t_ns: NDArray[np.int64], period_ns: float) -> tuple[NDArray[np.intp], Mask]:
    """The dropouts (``i`` with a gap between samples i and i + 1: :func:`dropouts`) and
    the timing mask (:func:`timing`), window by window."""
    n = t_ns.size
    tm = np.zeros(n, bool)
    parts = [np.empty(0, np.intp)]
    for a, b, _, _ in _windows(n, 0):
        tw = t_ns[max(a - 1, 0):b]  # with the sample before the window's first
        tm[a:b] = timing(tw)[min(a, 1):]
        parts.append(_gaps(np.diff(tw), period_ns) + max(a - 1, 0))
    return np.concatenate(parts), tm


def _spikes_windowed(n: int, residual: Callable[..., tuple[Array, Mask, Mask]], q_all: Array,
                     inner: Mask, stk: Mask, inv: Mask, sat: Mask, spill: Spill | None
                     ) -> Mask:
    """:func:`spikes` of the unstuck readings, window by window: the residuals of pass 1
    (those of the unstuck readings if any sample is stuck), the robust scale from every
    fourth finite residual of the record, then each window's local peaks."""
    out = np.zeros(n, bool)
    if stk.any():  # the residuals of the unstuck readings: recomputed
        inner = np.zeros(n, bool)
        keep = Appender(spill)
        for a, b, a0, b0 in _windows(n, 8):
            q, _, inner[a:b] = residual(a, b, a0, b0, stk)
            keep.append(q)
        q_all = keep.done()
    n_ok, n_fin, sample = 0, 0, Appender(spill)
    for a, b, _, _ in _windows(n, 0):
        q = np.asarray(q_all[a:b])
        ok = np.isfinite(q)
        n_fin += int((~(inv[a:b] | sat[a:b] | stk[a:b])).sum())
        qo = q[ok]
        sample.append(qo[(-n_ok) % 4::4])
        n_ok += qo.size
    qs = np.asarray(sample.done())
    if n_fin < 16 or qs.size < 4:
        return out
    s = mad_sigma(qs)
    if s <= 0:
        return out
    for a, b, a0, b0 in _windows(n, 4):
        peak = _peaks(np.asarray(q_all[a0:b0]), inner[a0:b0], s)
        out[a0 + peak[(peak >= a - a0) & (peak < b - a0)]] = True
    for m in (inv, sat, stk):  # out & ~inv & ~sat & ~stk, one temporary at a time
        out &= ~m
    return out
