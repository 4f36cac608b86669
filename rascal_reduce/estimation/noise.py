"""Noise levels from the data (``docs/estimation.md`` §6).

* **Measurement noise.** The white-noise floor of each signal (est. 6.1):

  - of an accelerometer, from its power spectral density above the rotor harmonics and
    the elastic modes and below any anti-alias roll-off: the quietest octave's median
    level (:func:`white_noise_variance`). Vibration (higher modes, hub vibration) fills
    some octaves and lines stand in others; white noise is in all of them. For a
    one-sided PSD level ``S`` (unit²/Hz) at sample rate ``fs``, the per-sample variance
    of white noise is ``σ² = S · fs / 2``;
  - of a laser angle, from each sample's residual from the cubic through its neighbours
    at their true times (:func:`noise_sigma`): the recorder's timing scatter, which a
    spectrum of the samples as if uniform would count as noise, costs it nothing.
* **Process noise** (the jerk spectral density q of each axis). Maximise the innovation
  log-likelihood of the steady-state filter over log q (est. 6.2). This is a bounded
  scalar search. Each evaluation is one vectorised filter pass over a window of the
  flight.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, signal

from rascal_reduce.core.arrays import ScopedMemo
from rascal_reduce.core.spill import windows
from rascal_reduce.estimation.align import lagrange_weights

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
Mask = NDArray[np.bool_]


def white_noise_variance(x: Array, fs_hz: float, f_lo_hz: float, f_hi_hz: float) -> float:
    """σ² of the white floor of ``x`` between ``f_lo_hz`` and ``f_hi_hz`` (est. 6.1).

    NaNs are dropped. The longest finite run is used, so that no gap enters the
    spectrum. The band is cut into octaves; in each, the median of the Welch PSD
    (:func:`welch_psd`, segments of :data:`FLOOR_SEGMENT`) is robust to lines, and the
    quietest octave's median is the floor (a broadband hump of vibration raises some
    octaves, never all). The median of a Welch estimate with K segments is
    ``(1 − 2/(9·2K))³`` of its mean, which is corrected.
    """
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.sum() < 256:
        return float("nan")
    a, b = max(finite_runs(ok), key=lambda r: r[1] - r[0])  # the longest finite run
    seg = x[a:b][: 1 << 17]  # 2^17 samples give a stable floor
    nper = segment_length(seg.size, **FLOOR_SEGMENT)
    if seg.size < nper:
        return float("nan")
    f, P = welch_psd(seg, fs_hz, nper)
    hi = min(f_hi_hz, 0.5 * fs_hz)
    levels = []
    lo = f_lo_hz
    while lo < hi:
        band = (f >= lo) & (f < min(2 * lo, hi))
        if band.sum() >= 3:
            levels.append(float(np.median(P[band])))
        lo *= 2
    if not levels:
        return float("nan")
    k = welch_segments(seg.size, nper)
    # σ² = S fs / 2                                                           (est. 6.1)
    return float(min(levels) / median_over_mean(k) * fs_hz / 2.0)


def median_over_mean(k: int) -> float:
    """The median of a K-segment Welch estimate of a noise level over its mean,
    ``(1 − 2/(18K))³`` (Wilson–Hilferty, χ² of 2K degrees of freedom)."""
    return (1 - 2 / (18 * k)) ** 3


# --------------------------------------------------------------------------- Welch
#: The project's one Welch convention, for the noise floors (est. 6.1) and the report's
#: spectra (``plots/spectra.py``) alike: scipy's periodic ("DFT-even") Hann window,
#: half-overlapping segments, each less its mean, a one-sided density (unit²/Hz), the
#: mean over segments. White noise of σ at rate fs reads ``2σ²/fs`` whatever the segment.
WELCH_WINDOW = "hann"
WELCH_OVERLAP = 0.5
WELCH_DETREND = "constant"
#: the segment of the noise floor (:func:`segment_length`): 4096 samples, fewer for a
#: record shorter than 8 of them, never below 256
FLOOR_SEGMENT: dict[str, Any] = {"want": 4096, "min_segments": 8, "shortest": 256}


def welch_options(nperseg: int) -> dict[str, Any]:
    """The keyword arguments of ``scipy.signal.welch`` for the project's convention."""
    return {"window": WELCH_WINDOW, "nperseg": int(nperseg),
            "noverlap": int(nperseg * WELCH_OVERLAP), "detrend": WELCH_DETREND,
            "scaling": "density", "return_onesided": True, "average": "mean"}


def segment_length(n: int, want: float, *, min_segments: int, shortest: int) -> int:
    """A Welch segment length, the one rule of the project's spectra: the power of two at
    or above ``want`` samples, halved while ``min_segments`` such segments end to end
    would not fit in ``n`` samples, but not below ``shortest``."""
    L = int(2 ** np.ceil(np.log2(max(float(want), 1.0))))
    while L > shortest and min_segments * L > n:
        L //= 2
    return L


def welch_segments(n: int, nperseg: int) -> int:
    """The number of segments :func:`welch_psd` averages over ``n`` samples."""
    step = nperseg - int(nperseg * WELCH_OVERLAP)
    return (n - nperseg) // step + 1 if n >= nperseg else 0


def welch_psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array]:
    """One-sided PSD (unit²/Hz) of a finite record: ``scipy.signal.welch`` with the
    project's convention (:func:`welch_options`).

    The library, not a copy: per call the old hand-written Welch was 2–4.8× faster (scipy
    adds about 2 ms of fixed cost; ``bench/bench_copies.py``), but a reduction makes 16
    calls, 45 ms of 2.5 s on acceptance flight a1 (measured, one worker), so a copy would
    save at most about 1.4 % and is not kept."""
    f, P = signal.welch(x, fs_hz, **welch_options(nperseg))
    return f, P


def finite_runs(ok: Mask) -> list[tuple[int, int]]:
    """The runs of True in ``ok`` as ``(start, stop)`` index pairs."""
    edges = np.diff(np.r_[0, ok.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True))


def welch_psd_gapped(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array, int]:
    """:func:`welch_psd` of a record with gaps (NaN): no segment holds a NaN.

    Each finite run of at least ``nperseg`` samples is a record of its own, its segments
    laid from its start; the result is the mean over all their segments (each run's
    Welch mean weighted by its segment count). Without a NaN, it is :func:`welch_psd`.

    Returns
    -------
    f_hz, pxx, n_segments
        ``pxx`` is all-NaN when no run holds a segment.
    """
    x = np.asarray(x, float)
    f: Array = np.fft.rfftfreq(int(nperseg), 1.0 / fs_hz)
    acc = np.zeros(f.size)
    n = 0
    for a, b in finite_runs(np.isfinite(x)):
        k = welch_segments(b - a, nperseg)
        if k:
            acc += k * welch_psd(x[a:b], fs_hz, nperseg)[1]
            n += k
    if n == 0:
        return f, np.full(f.size, np.nan), 0
    return f, acc / n, n


def maximise_likelihood(loglik: Callable[[float], float], lo_log10: float, hi_log10: float,
                        xatol: float = 0.05) -> tuple[float, int]:
    """Maximise ``loglik(log10 q)`` over ``[lo, hi]`` (est. 6.2); returns (log10 q, evals)."""
    res = optimize.minimize_scalar(lambda v: -loglik(v), bounds=(lo_log10, hi_log10),
                                   method="bounded", options={"xatol": xatol})
    return float(res.x), int(res.nfev)


#: neighbour offsets of :func:`cubic_residual`'s stencils, by the number of valid
#: neighbours on the left (``min(left, 2)``, right ≥ 2) and, mirrored, on the right
_STENCILS = {"both": (-2, -1, 1, 2), "left1": (-1, 1, 2, 3), "left0": (1, 2, 3, 4),
             "right1": (-3, -2, -1, 1), "right0": (-4, -3, -2, -1)}


@dataclass(frozen=True)
class CubicResidual:
    """Each sample's residual from the cubic through four neighbours at their true times.

    Attributes
    ----------
    r : ndarray, shape (n,)
        ``x_i − Σ w_j x_j`` with the Lagrange weights ``w_j`` of the neighbours at ``t_i``;
        NaN where not computed (invalid samples, runs of fewer than 5).
    gain : ndarray, shape (n,)
        ``sqrt(1 + Σ w_j²)``: white noise of σ gives ``r`` a standard deviation of
        ``gain · σ`` (1.39 for two neighbours each side on a uniform grid).
    two_sided : ndarray of bool, shape (n,)
        Whether the stencil has two neighbours each side (not at an end or a gap).
    inner : ndarray of bool, shape (n,)
        Whether the sample and every neighbour of its stencil are two-sided: at least
        four valid samples each side within its run.
    """

    r: Array
    gain: Array
    two_sided: Mask
    inner: Mask

    @property
    def normalised(self) -> Array:
        """``r / gain``: white noise of σ gives σ."""
        return self.r / self.gain


def _apply(vc: Array, w: tuple[Array, ...], nb: tuple[Array, ...]) -> tuple[Array, Array]:
    """Residual ``vc − Σ w_j v_j`` (zero where every neighbour holds ``vc``: a held
    reading, not the weights' rounding) and gain ``sqrt(1 + Σ w_j²)``."""
    res = vc - (w[0] * nb[0] + w[1] * nb[1] + w[2] * nb[2] + w[3] * nb[3])
    held = (nb[0] == vc) & (nb[1] == vc) & (nb[2] == vc) & (nb[3] == vc)
    res[held] = 0.0
    return res, np.sqrt(1.0 + w[0] ** 2 + w[1] ** 2 + w[2] ** 2 + w[3] ** 2)


#: samples per block of :func:`cubic_residual` (its temporaries stay small), and the
#: context each block reads beyond its ends: the decisions need at most 4 samples each side
RESIDUAL_BLOCK, _CONTEXT = 1 << 16, 4


def cubic_residual(t_ns: NDArray[np.int64], x: Array,
                   breaks: NDArray[np.int64] | None = None) -> CubicResidual:
    """The residual of each sample from the cubic through its neighbours (faults.md).

    The neighbours are two each side, within the sample's run of valid samples (a NaN or a
    break, between samples i and i + 1, ends a run); at a run's ends the stencil takes the
    nearest four on one side. The weights are those of the Lagrange cubic at the samples'
    true times, so the residual of a locally cubic signal is zero whatever the sampling
    scatter: timing jitter does not pass for noise. A smooth signal's share on a uniform
    grid is ``h⁴ x⁗/6``, i.e. ``(ωh)⁴/6`` of a sinusoid's amplitude: 1e-6 at 1/rev for a
    500-Hz laser.

    It works in blocks of ``RESIDUAL_BLOCK`` samples, each with ``_CONTEXT`` samples of
    context either side: every decision looks at most four samples away, so the result
    is the whole record's, and the temporaries are a block's.
    """
    x = np.asarray(x, float)
    if x.size > RESIDUAL_BLOCK + 2 * _CONTEXT:
        parts = []
        br = np.asarray(breaks if breaks is not None else [], np.int64)
        for a, b, a0, b0 in windows(x.size, RESIDUAL_BLOCK, _CONTEXT):
            sub = br[(br >= a0) & (br < b0)] - a0
            c = _cubic_residual_block(t_ns[a0:b0], x[a0:b0], sub)
            sl = slice(a - a0, b - a0)
            parts.append((c.r[sl], c.gain[sl], c.two_sided[sl], c.inner[sl]))
        return CubicResidual(*(np.concatenate([p[i] for p in parts]) for i in range(4)))
    return _cubic_residual_block(t_ns, x, breaks)


@dataclass(frozen=True)
class _ResidualStencil:
    """What :func:`_cubic_residual_block` computes from the times and the valid samples'
    positions alone: shared by the channels of a topic (faults.topic_health)."""

    pos: NDArray[np.intp]  # the valid samples
    w: tuple[Array, ...]  # weights of the two-each-side stencils, samples 2 … m − 3
    edge: NDArray[np.intp]  # the samples with their own stencils, their neighbours, weights
    nb: NDArray[np.int64]
    w_edge: tuple[Array, ...]
    long_run: Mask
    two: Mask
    inner: Mask


def _residual_stencil(t_ns: NDArray[np.int64], ok: Mask, breaks: NDArray[np.int64]
                      ) -> _ResidualStencil | None:
    pos = np.flatnonzero(ok)
    if pos.size < 5:
        return None
    ts = (t_ns[pos] - int(t_ns[pos[0]])).astype(float)
    m = pos.size
    # a NaN between two valid samples, or a time that does not increase (a timing fault)
    cut = (np.diff(pos) > 1) | (np.diff(t_ns[pos]) <= 0)
    if breaks.size:
        cut |= np.isin(pos[:-1], breaks)
    run = np.r_[0, np.cumsum(cut)]
    starts = np.r_[0, np.flatnonzero(cut) + 1]
    stops = np.r_[np.flatnonzero(cut), m - 1]
    idx = np.arange(m)
    left = idx - starts[run]
    right = stops[run] - idx
    long_run = left + right >= 4
    # most samples: two neighbours each side, read as slices (a stencil across a cut,
    # duplicate times, is redone below)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = lagrange_weights(ts[2:-2], ts[:-4], ts[1:-3], ts[3:-1], ts[4:])
    # the rest (a run's ends, next to a NaN or a break): their own stencils, gathered
    edge = np.flatnonzero(long_run & ((left < 2) | (right < 2)))
    offs = np.empty((edge.size, 4), dtype=np.int64)
    offs[:] = _STENCILS["both"]
    le, ri = left[edge], right[edge]
    for name, sel in (("left1", le == 1), ("left0", le == 0), ("right1", ri == 1),
                      ("right0", ri == 0)):
        offs[sel] = _STENCILS[name]
    nb = np.clip(edge[:, None] + offs, 0, m - 1)
    w_edge = lagrange_weights(ts[edge], *(ts[nb[:, j]] for j in range(4)))
    return _ResidualStencil(pos, w, edge, nb, w_edge, long_run,
                            long_run & (left >= 2) & (right >= 2), (left >= 4) & (right >= 4))


#: the residual stencils of the last few blocks, inside ``shared_residual_stencils()``:
#: a topic's channels share their times, and most of their valid samples
#: (faults.topic_health runs them in lockstep, a scope per window)
_RESIDUAL_STENCILS = ScopedMemo(4)
shared_residual_stencils = _RESIDUAL_STENCILS.scope


def _cubic_residual_block(t_ns: NDArray[np.int64], x: Array,
                          breaks: NDArray[np.int64] | None = None) -> CubicResidual:
    """:func:`cubic_residual` on one block (the whole of ``x``). Its stencil, which
    depends on the times and the valid samples alone, is shared by the blocks that have
    the same inside :func:`shared_residual_stencils`."""
    x = np.asarray(x, float)
    n = x.size
    r = np.full(n, np.nan)
    gain = np.full(n, np.nan)
    two = np.zeros(n, dtype=bool)
    inner = np.zeros(n, dtype=bool)
    ok = np.isfinite(x)
    br = np.empty(0, np.int64) if breaks is None else np.asarray(breaks, np.int64)
    st = _RESIDUAL_STENCILS.get((t_ns, ok, br), lambda: _residual_stencil(t_ns, ok, br))
    if st is None:
        return CubicResidual(r, gain, two, inner)
    v = x[st.pos]
    m = v.size
    res = np.full(m, np.nan)
    g = np.full(m, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        res[2:-2], g[2:-2] = _apply(v[2:-2], st.w, (v[:-4], v[1:-3], v[3:-1], v[4:]))
    if st.edge.size:
        res[st.edge], g[st.edge] = _apply(v[st.edge], st.w_edge,
                                          tuple(v[st.nb[:, j]] for j in range(4)))
    res[~st.long_run] = np.nan
    r[st.pos], gain[st.pos] = res, g
    two[st.pos] = st.two
    inner[st.pos] = st.inner
    return CubicResidual(r, gain, two, inner)


def noise_sigma(x: Array, t_ns: NDArray[np.int64] | None = None) -> float:
    """Robust white-noise σ of a smooth, oversampled signal, from :func:`cubic_residual`
    at the samples' true times (uniform times when ``t_ns`` is not given).

    The median absolute deviation makes it robust to spikes and steps. Exact zeros (a
    stuck stretch: the cubic through a constant is that constant) are left out, so that a
    long stuck stretch cannot lower the floor.
    """
    x = np.asarray(x, float)
    if t_ns is None:
        t_ns = np.arange(x.size, dtype=np.int64)
    return residual_sigma(cubic_residual(t_ns, x))


def residual_sigma(c: CubicResidual) -> float:
    """:func:`noise_sigma` of a :func:`cubic_residual` already made."""
    # every third: nearly independent, 3× cheaper
    return floor_sigma(c.normalised[c.two_sided][::3])


def floor_sigma(q: Array) -> float:
    """:func:`residual_sigma` of its sample ``q`` of two-sided normalised residuals: the
    MAD σ without the non-finite ones and the exact zeros; NaN with fewer than 16."""
    q = q[np.isfinite(q) & (q != 0.0)]
    return mad_sigma(q) if q.size >= 16 else float("nan")


def mad_sigma(q: Array) -> float:
    """The normal σ from the median absolute deviation, ``1.4826 · median|q − median q|``
    (the deviations made in one array, and their median taken in place: a sample of a
    long record's residuals costs one copy of it, not three)."""
    dev = np.subtract(q, np.median(q))
    np.abs(dev, out=dev)
    return 1.4826 * float(np.median(dev, overwrite_input=True))




# --------------------------------------------------------------------------- pseudo-measurements
#: the band where a pseudo-measurement's noise is read against the laser motion (est. 6.1b):
#: from this share of a revolution ...
PSEUDO_BAND_LO_PER_REV = 0.1
#: ... to this many revolutions, below the prefilter's transition ...
PSEUDO_BAND_HI_PER_REV = 1.5
#: ... and at most this share of the prefilter's corner
PSEUDO_BAND_HI_OF_CUTOFF = 0.8
#: a bin counts where the laser motion's own α̈ error is at most this share of the
#: difference's spectrum (the laser's error rises as ω⁴)
PSEUDO_LASER_SHARE = 0.5
#: fewest bins, and the frequency resolution wanted, per revolution
PSEUDO_MIN_BINS, PSEUDO_BINS_PER_REV = 3, 8


def pseudo_noise_in_band(e: Array, omega2: float, fs_hz: float, rev_hz: float,
                         cutoff_hz: float, laser_var: float, laser_rate_hz: float
                         ) -> Array | None:
    """The white-equivalent noise covariance (2 × 2) of one axis's prefiltered
    pseudo-measurements ``(α, α̈)``, read in band from their differences ``e`` (n, 2) with
    the laser-derived motion (est. 6.1b); ``None`` where it cannot be read.

    The laser motion is the better system at low frequency: its angle's noise is flat at
    ``N_L = 2σ²_L/f_L`` (one-sided) and its α̈ error, ``ω⁴ N_L``, small below about 1/rev.
    Per frequency the difference's spectra are the pseudo-measurements' plus the laser's:

        S₀₀ = P₀₀ − N_L,   S₁₁ = P₁₁ − ω⁴ N_L,   S_uu = P_uu − (ω² − Ω²)² N_L

    with ``u = e₁ + Ω² e₀`` (the span's slope, ``α̈ + Ω²α``, whose noise is the pair's
    difference alone). Each is read as its median over the bins of the band (robust to the
    lines that model errors leave at the rotor's harmonics; the median of a K-segment
    Welch estimate, ``(1 − 2/(18K))³`` of its mean, is corrected; the bins within a
    Hann main lobe of a harmonic are left out; segments of ``PSEUDO_BINS_PER_REV``
    bins per revolution, at least 4 of them, over every finite run that holds one), and
    the cross term follows by polarisation, ``S₀₁ = (S_uu − S₁₁ − Ω⁴ S₀₀)/(2Ω²)``, its
    correlation held below 0.999. A one-sided level ``S`` at rate ``fs`` is the per-sample variance
    ``S · fs/2`` of white noise with the same density in band: the filter's white-noise
    model matched where the prefiltered measurement carries information.
    """
    if not (np.isfinite(laser_var) and laser_var > 0 and laser_rate_hz > 0):
        return None
    rows_ok = np.asarray(np.isfinite(e).all(axis=1), dtype=bool)
    e = np.where(rows_ok[:, None], e, np.nan)
    L = segment_length(int(np.isfinite(e[:, 0]).sum()), PSEUDO_BINS_PER_REV * fs_hz / rev_hz,
                       min_segments=4, shortest=64)
    f, P00, K = welch_psd_gapped(e[:, 0], fs_hz, L)
    _, P11, _ = welch_psd_gapped(e[:, 1], fs_hz, L)
    _, Puu, _ = welch_psd_gapped(e[:, 1] + omega2 * e[:, 0], fs_hz, L)
    if K < 2:
        return None
    w2 = (2 * np.pi * f) ** 2
    NL = 2.0 * laser_var / laser_rate_hz
    r = f / rev_hz
    # away from the rotor's harmonics, where model errors stand as lines (a Hann
    # window's main lobe is two bins each side)
    off_lines = (np.round(r) < 1) | (np.abs(r - np.round(r)) >= 2 * (f[1] - f[0]) / rev_hz)
    band = ((f >= PSEUDO_BAND_LO_PER_REV * rev_hz)
            & (f <= min(PSEUDO_BAND_HI_PER_REV * rev_hz, PSEUDO_BAND_HI_OF_CUTOFF * cutoff_hz))
            & (w2 * w2 * NL <= PSEUDO_LASER_SHARE * P11) & off_lines)
    if int(band.sum()) < PSEUDO_MIN_BINS:
        return None
    scale = fs_hz / 2.0 / median_over_mean(K)
    r00, r11, ruu = (float(np.median(S[band])) * scale for S in
                     (P00 - NL, P11 - w2 * w2 * NL, Puu - (w2 - omega2) ** 2 * NL))
    if not (r00 > 0 and r11 > 0):
        return None
    lim = 0.999 * np.sqrt(r00 * r11)
    r01 = float(np.clip((ruu - r11 - omega2 * omega2 * r00) / (2 * omega2), -lim, lim))
    return np.array([[r00, r01], [r01, r11]])


#: the significance of the coherence test that keeps a bin of the flown motion (est. 12.7)
MOTION_SIGNIFICANCE = 0.01
#: the motion spectrum's resolution: segments of this many revolutions, at least this many
MOTION_SEGMENT_REVS, MOTION_MIN_SEGMENTS = 16, 4


def motion_spectrum(laser: Array, accel: Array, fs_hz: float, rev_hz: float,
                    laser_noise_psd: float, top_hz: float) -> tuple[Array, Array]:
    """The one-sided spectrum of a blade angle's flown (rigid) motion, from the two
    systems' records of it over the same rows (est. 12.7): the lasers' angle and the
    accelerometers' raw (not prefiltered) pseudo-measurement of it.

    Each system adds what the other does not see: the accelerometers the elastic modes
    and vibration, the lasers their noise and the calibration surface's errors. The rigid
    motion is what they share: per bin the smallest of the cross-spectrum's magnitude
    ``|P_pL|``, the lasers' spectrum less their noise ``P_LL − N_L`` and the
    accelerometers' ``P_pp`` (two unrelated lines locked to the azimuth are coherent, and
    their cross-spectrum is the geometric mean of their powers: neither record can hold
    less motion than it shows), kept where the coherence ``|P_pL|²/(P_pp P_LL)`` passes the
    test of no coherence at ``MOTION_SIGNIFICANCE`` (``1 − α^{1/(K−1)}`` for K segments),
    and zero elsewhere and above ``top_hz``. Welch over the longest run where both are
    finite, segments of ``MOTION_SEGMENT_REVS`` revolutions (a line at 2/rev must not leak
    into the prefilter's transition band), at least ``MOTION_MIN_SEGMENTS`` of them.
    Empty without such a run."""
    ok = np.isfinite(laser) & np.isfinite(accel)
    runs = finite_runs(ok)
    if not runs:
        return np.zeros(0), np.zeros(0)
    a, b = max(runs, key=lambda r: r[1] - r[0])
    L = segment_length(b - a, MOTION_SEGMENT_REVS * fs_hz / rev_hz,
                       min_segments=MOTION_MIN_SEGMENTS, shortest=64)
    K = welch_segments(b - a, L)
    if K < MOTION_MIN_SEGMENTS:
        return np.zeros(0), np.zeros(0)
    f, Pll = welch_psd(laser[a:b], fs_hz, L)
    _, Ppp = welch_psd(accel[a:b], fs_hz, L)
    _, Ppl = signal.csd(accel[a:b], laser[a:b], fs_hz, **welch_options(L))
    mag = np.abs(Ppl)
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = mag**2 / (Ppp * Pll)
    crit = 1.0 - MOTION_SIGNIFICANCE ** (1.0 / (K - 1))
    S = np.minimum(mag, np.minimum(np.maximum(Pll - laser_noise_psd, 0.0), Ppp))
    return f, np.where((coh > crit) & (f <= top_hz), S, 0.0)
