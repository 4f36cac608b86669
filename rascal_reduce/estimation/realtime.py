"""Real-time estimation: strictly causal, without a prefilter (docs/estimation.md §13).

The seed paper's causal design filters the accelerometers with a six-pole low-pass
against elastic spillover, then runs the Kalman filter: 52 ms late, 1.6° of 1/rev flap
(issue 27). Here nothing is filtered out. The pseudo-measurements' errors are modelled
instead: each axis's pair of accelerometers reads the blade's elastic motion as well as
its rigid motion, and since both pseudo-measurements (α from the pair's intercept, α̈ from
its slope, est. 4.2) come from the same two readings, the elastic part of the α error is
a fixed multiple of the α̈ error (coherence 0.99–1.000 on the acceptance flights). Each
narrow-band error becomes a damped resonator in the state, seen by both rows in its own
ratio (est. 13.1), identified from data before the samples it is used on (est. 13.3).

Every measurement enters at the first row of the time base after its sample, with its
age: the laser row reads the state ``age`` earlier, ``α − τ α̇ + τ² α̈ / 2`` (est. 13.2),
with the age binned, so that the filter is one constant gain per (availability, age bin).
An estimate at a row uses no sample after the row's time.

Pure functions over arrays; :mod:`.chunks` calls them for the ``realtime`` mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from rascal_reduce.estimation import kalman, rotor
from rascal_reduce.estimation.inputs import FlightInputs
from rascal_reduce.estimation.noise import noise_sigma
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.accel_model import BladeMotion

Array = NDArray[Any]

#: the laser row's age is rounded to this (est. 13.2): half of it, 50 µs, moves a 1/rev
#: flap of 0.5° by at most 0.0006°; a sample at its row's time is exact
AGE_BIN_S = 1e-4
#: the lasers' and the encoder's own tracks (three states, cheap gains) round the age to
#: this: the encoder's 50 µs at Ω is 1.4 mrad of ψ, which made Ω̇ 1.4 rad/s² noisy
TRACK_BIN_S = 1e-5
#: age bins coded per availability mask (more than any laser's oldest usable sample)
BIN_CODES = 1 << 24
#: a sample older than this at a row is not used there: the sensor is lost
MAX_AGE_PERIODS = 3.0
#: resonator damping bounds of an identified error band (est. 13.3)
DAMPING_BOUNDS = (0.01, 0.3)
#: narrow bands identified per axis, above the rigid content (est. 13.3)
MAX_BANDS = 3
#: the shortest residual record whose spectrum gives the bands, s. The 3-s window's
#: 2 s of rows give one periodogram of 0.5-Hz bins: its peaks that stand far above the
#: rest (the flap pair's 3/rev, the lag pair's 4.6/rev on a1) are found, and the broad
#: band's power is a mean over many bins. With it at 2.5 s (that window's errors as
#: white noise), a1's β̇ erred by 0.0082 rad/s instead of 0.0074, a2's ζ̇ by 0.0133
#: instead of 0.0110; on the project's simulated flights β̈ by 8–20 % less, ζ̇ by up to
#: 13 % more (est. 13.3)
BANDS_MIN_S = 1.5
#: the rigid motion is at most this many revolutions per second: the bands lie above it
RIGID_PER_REV = 2.5
#: a reference row is trusted when its own 1-σ of α̈ is at most this many times the
#: window's median (est. 13.3): the offline reduction's first and last prefilter
#: margins have no pseudo-measurements, its α̈ there is the lasers' (σ 208 against
#: 0.094 rad/s² on a1's 16-s window)
REF_SIGMA_FACTOR = 3.0


@dataclass(frozen=True)
class ErrorBand:
    """One band of an axis's pseudo-measurement error (est. 13.1): a resonator at
    ``freq_hz`` with ``damping``, of RMS ``rms`` in the α̈ row (rad/s²), which the α row
    reads times ``ratio_s2`` (s²)."""

    freq_hz: float
    damping: float
    rms: float
    ratio_s2: float


@dataclass(frozen=True)
class AxisModel:
    """One axis's real-time model: the rigid model (``F0``, ``Q0``: the periodic jerk
    model of the window's density, est. 13.3c, else the plain one), the
    measurement noise ``R`` of the rows ``[pseudo α, pseudo α̈, laser α, extrapolated
    laser α]`` and the error bands."""

    F0: Array
    Q0: Array
    R: Array
    bands: tuple[ErrorBand, ...] = ()
    #: the rigid model's driving density, (rad/s³)²/Hz, and whether it is the periodic
    #: jerk model (est. 13.5c, 13.3c) or the plain one
    psd: float = float("nan")
    periodic: bool = False


def resonator(dt_s: float, freq_hz: float, damping: float, rms: float) -> tuple[Array, Array]:
    """The discrete (F, Q) of ``η̈ + 2ζω η̇ + ω² η = w`` with white ``w`` of the spectral
    density that gives η the RMS ``rms`` (``S = 4ζω³ rms²``), by Van Loan's method
    (:func:`.kalman.van_loan`; est. 13.1)."""
    w = 2 * np.pi * freq_hz
    S = 4 * damping * w**3 * rms**2
    Ac = np.array([[0.0, 1.0], [-w * w, -2 * damping * w]])
    return kalman.van_loan(Ac, np.array([[0.0, 0.0], [0.0, S]]), dt_s)


def augmented(m: AxisModel, dt_s: float) -> tuple[Array, Array, Array]:
    """The axis's state-space model (est. 13.1): state ``(α, α̇, α̈, η₁, η̇₁, …)``, the
    measurement matrix of the four rows with the laser at age 0, and ``F``, ``Q``."""
    d = 3 + 2 * len(m.bands)
    F = np.zeros((d, d))
    Q = np.zeros((d, d))
    F[:3, :3], Q[:3, :3] = m.F0, m.Q0
    H = np.zeros((4, d))
    H[[0, 2, 3], 0] = 1.0
    H[1, 2] = 1.0
    for j, b in enumerate(m.bands):
        i = 3 + 2 * j
        F[i:i + 2, i:i + 2], Q[i:i + 2, i:i + 2] = resonator(dt_s, b.freq_hz, b.damping, b.rms)
        H[0, i], H[1, i] = b.ratio_s2, 1.0
    return F, Q, H


def aged(H: Array, age_s: float | Array) -> Array:
    """The laser rows of ``H`` read ``age_s`` earlier: ``α(t − τ) = α − τ α̇ + τ²/2 α̈``
    (est. 13.2; the jerk model's own, to third order). For the periodic model (est.
    13.5c: the laser tracks', and the axis filters' since est. 13.3c) the third-order
    term ``τ³ Ω² α̇ / 6`` is left out: under 0.001° for a 5° 1/rev at a 3.8-ms age. An
    array of ages gives one ``H`` per age (…, 4, d)."""
    age = np.asarray(age_s, float)[..., None]
    Ha = np.broadcast_to(H, age.shape[:-1] + H.shape).copy()
    Ha[..., 2:, 1] = -age * H[2:, 0]
    Ha[..., 2:, 2] = 0.5 * age**2 * H[2:, 0]
    return Ha


def restart_states(z: Array, d: int) -> Array:
    """The state (n, d) a filter starts again from at each row after a break: α from the
    laser row (else the pseudo-measurement), α̈ from the pseudo-measurement, at rest
    otherwise; the step into the row is taken from it, so it is the state before."""
    x = np.zeros(z.shape[:-1] + (d,))  # (any leading axes: several filters at once)
    a = np.where(np.isfinite(z[..., 2]), z[..., 2], z[..., 0])
    x[..., 0] = np.where(np.isnan(a), 0.0, a)
    x[..., 2] = np.where(np.isnan(z[..., 1]), 0.0, z[..., 1])
    return x


def held(t_sample_ns: NDArray[np.int64], x: Array, t_rows_ns: NDArray[np.int64],
         period_ns: float) -> tuple[Array, Array]:
    """Each sample at the first row at or after its time, NaN at the other rows, and
    its age there, s (est. 13.2): what a flight computer has of the sensor at each row.
    A sample older than ``MAX_AGE_PERIODS`` periods at that row is not used."""
    out, age = held_many([t_sample_ns], [np.asarray(x, float)], t_rows_ns, [period_ns])
    return out[0], age[0]


def held_many(t_sample_ns: list[NDArray[np.int64]], x: list[Array],
              t_rows_ns: NDArray[np.int64], period_ns: list[float]) -> tuple[Array, Array]:
    """:func:`held` of several sensors on the same rows at once (K, n, …): the samples
    of all laid end to end, one search for all."""
    K, n = len(x), t_rows_ns.size
    out = np.full((K, n) + x[0].shape[1:], np.nan)
    age = np.full((K, n), np.nan)
    sizes = [t.size for t in t_sample_ns]
    if not sum(sizes):
        return out, age
    t = np.concatenate(t_sample_ns)
    j = np.repeat(np.arange(K), sizes)
    r = np.searchsorted(t_rows_ns, t, side="left")
    ok = r < n
    # several samples of one sensor before one row: the last of them (the newest)
    last = ok.copy()
    key = j * (n + 1) + r
    last[:-1] &= key[1:] != key[:-1]
    rr, jj = r[last], j[last]
    a = (t_rows_ns[rr] - t[last]) * 1e-9
    fresh = a <= MAX_AGE_PERIODS * np.asarray(period_ns, float)[jj] * 1e-9
    out[jj[fresh], rr[fresh]] = np.concatenate(x)[last][fresh]
    age[jj[fresh], rr[fresh]] = a[fresh]
    return out, age


def trusted_rows(sigma_ref: Array) -> NDArray[np.bool_]:
    """The rows where a reference is better than what it measures (est. 13.3): its own
    1-σ finite and at most ``REF_SIGMA_FACTOR`` times its median."""
    with np.errstate(invalid="ignore"):
        med = np.nanmedian(sigma_ref) if np.isfinite(sigma_ref).any() else np.nan
        return np.isfinite(sigma_ref) & (sigma_ref <= REF_SIGMA_FACTOR * med)


def trusted_reference(e1: Array, e2: Array, sigma_ref: Array) -> tuple[Array, Array]:
    """The pseudo-measurements' errors ``e1``, ``e2`` against a reference, kept where
    the reference is better than what it measures (est. 13.3): its own 1-σ of α̈,
    ``sigma_ref``, at most ``REF_SIGMA_FACTOR`` times its median, NaN elsewhere, and
    cut to the span from the first such row to the last (a window's edges, where the
    offline reduction has the lasers alone, are not zeros in Welch's segments)."""
    good = trusted_rows(sigma_ref)
    idx = np.flatnonzero(good)
    if idx.size == 0:
        return e1[:0], e2[:0]
    span = slice(int(idx[0]), int(idx[-1]) + 1)
    return (np.where(good, e1, np.nan)[span], np.where(good, e2, np.nan)[span])


def sigma_scale(err: Array, sigma: Array, sigma_ref: Array) -> float:
    """What an identification's models' 1-σ of one state is multiplied by (est. 13.3b):
    over its window, the real-time estimate's RMS error against the reference (the
    window's offline reduction), less the reference's own error variance (its 1-σ), over
    the estimate's RMS σ; at least 1 (a model is not believed more precise than it
    proved), 1 without rows to tell.

    ``sqrt(max(mean(err²) − mean(σ_ref²), 0) / mean(σ²))`` over the rows where all
    three are finite and the reference is trusted (its σ at most ``REF_SIGMA_FACTOR``
    times its median: not its edges, where the offline reduction has the lasers alone)."""
    ok = trusted_rows(sigma_ref) & np.isfinite(err) & np.isfinite(sigma) & (sigma > 0)
    if ok.sum() < 2:
        return 1.0
    excess = float(np.mean(err[ok] ** 2) - np.mean(sigma_ref[ok] ** 2))
    return max(float(np.sqrt(max(excess, 0.0) / np.mean(sigma[ok] ** 2))), 1.0)


def periodic_density(alpha_dot: Array, alpha_ddot: Array, sigma_ref: Array,
                     omega_rad_s: float, fs_hz: float, rev_hz: float) -> float:
    """The density ``q`` of the periodic jerk model (est. 13.5c) that a reference motion
    implies (est. 13.3c), (rad/s³)²/Hz; NaN with too few rows to tell.

    The model's driving noise is ``w = d/dt α̈ + Ω² α̇``: what is neither a constant nor
    the 1/rev. It is formed from the reference's own ``α̇`` and ``α̈`` (the window's
    offline reduction, on the rows where it is trusted: :func:`trusted_rows` of its 1-σ
    of α̈) and its two-sided spectral density averaged over ``PERIODIC_BAND_REV``, the
    band the reference holds (its prefilter passes 2.5/rev): the manoeuvre, the lag's
    own mode, the higher harmonics, as white noise of the same power there."""
    ad, add = trusted_reference(alpha_dot, alpha_ddot, sigma_ref)  # NaN where untrusted
    ok = np.isfinite(ad) & np.isfinite(add)
    if ok.sum() < 3:
        return float("nan")
    w = np.gradient(np.where(ok, add, 0.0), 1.0 / fs_hz) + omega_rad_s**2 * np.where(ok, ad, 0.0)
    # a difference reaching into an untrusted row is not w: those rows count as gaps too
    ok = ok & np.r_[True, ok[:-1]] & np.r_[ok[1:], True]
    if ok.sum() < PERIODIC_MIN_S * fs_hz:
        return float("nan")
    w[~ok] = 0.0
    nper = int(min(w.size, 2 ** round(np.log2(max(fs_hz * 4, 256)))))
    f, P = signal.welch(w, fs=fs_hz, nperseg=nper)  # one-sided
    lo, hi = PERIODIC_BAND_REV
    band = (f >= lo * rev_hz) & (f <= hi * rev_hz)
    if not band.any():
        return float("nan")
    return float(np.mean(P[band]) / 2 / ok.mean())


def error_bands(e1: Array, e2: Array, fs_hz: float, rev_hz: float,
                max_bands: int = MAX_BANDS) -> tuple[ErrorBand, ...]:
    """The narrow bands of an axis's pseudo-measurement errors, ``e1`` of α (rad) and
    ``e2`` of α̈ (rad/s²), against a reference motion (est. 13.3).

    Welch's spectrum of ``e2`` above ``RIGID_PER_REV``; its largest peaks, each with the
    damping of its half-power width (within ``DAMPING_BOUNDS``), its RMS from the band's
    power, and the ratio of the α error to the α̈ error there from their cross spectrum
    (its real part: the two rows see one motion). The rest of the spectrum above the
    peaks is one broad band (damping 0.3) at its power-weighted frequency."""
    ok = np.isfinite(e1) & np.isfinite(e2)
    if ok.sum() < 256:  # no spectrum to speak of
        return ()
    a, b = np.where(ok, e1, 0.0), np.where(ok, e2, 0.0)
    nper = int(min(a.size, 2 ** round(np.log2(max(fs_hz * 4, 256)))))
    f, P2 = signal.welch(b, fs=fs_hz, nperseg=nper)
    _, P12 = signal.csd(a, b, fs=fs_hz, nperseg=nper)
    df = f[1] - f[0]
    above = f > RIGID_PER_REV * rev_hz
    idx = np.flatnonzero(above)
    if idx.size < 8:
        return ()
    pk, _ = signal.find_peaks(P2[idx], prominence=P2[idx].max() * 0.05)
    pk = idx[pk[np.argsort(P2[idx][pk])[::-1][:max_bands]]]
    bands = []
    used = np.zeros(f.size, bool)
    for p in sorted(pk.tolist()):
        half = P2[p] / 2
        lo = p
        while lo > idx[0] and P2[lo - 1] > half:
            lo -= 1
        hi = p
        while hi < f.size - 1 and P2[hi + 1] > half:
            hi += 1
        width = max((hi - lo + 1) * df, df)
        damping = float(np.clip(width / (2 * f[p]), *DAMPING_BOUNDS))
        sel = np.zeros(f.size, bool)
        sel[max(lo - 1, 0):hi + 2] = True
        sel &= ~used
        used |= sel
        power = float(P2[sel].sum())
        if power <= 0:  # the band's bins all went to the bands before it
            continue
        rms = float(np.sqrt(power * df))
        ratio = float(np.real(P12[sel].sum() / power))
        bands.append(ErrorBand(float(f[p]), damping, rms, ratio))
    rest = above & ~used
    if rest.any() and P2[rest].sum() > 0:
        fc = float((f[rest] * P2[rest]).sum() / P2[rest].sum())
        bands.append(ErrorBand(fc, DAMPING_BOUNDS[1], float(np.sqrt(P2[rest].sum() * df)),
                               float(np.real(P12[rest].sum() / P2[rest].sum()))))
    return tuple(b for b in bands if np.isfinite([b.freq_hz, b.rms, b.ratio_s2]).all()
                 and b.rms > 0 and b.freq_hz < 0.45 * fs_hz)


# --------------------------------------------------------------------------- on a flight

#: the encoder's azimuth tracked with the jerk model: its spectral density, (rad/s³)²/Hz
#: (a 2 % droop over a second is Ω̈ ≈ 1 rad/s³), and the reading's noise, rad (a 14-bit
#: encoder's quantum over √12)
PSI_JERK_PSD = 0.1
PSI_SIGMA_RAD = 1.1e-4
#: the identifications (est. 13.3): the first this long after the start (as short as the
#: offline reduction takes: the accelerometers join 1 s after the first estimate), then at twice
#: the time since the start while that is shorter than ``ID_WINDOW_S``, then every
#: ``ID_EVERY_S`` over the last ``ID_WINDOW_S``, s
ID_FIRST_S, ID_WINDOW_S, ID_EVERY_S = 1.5, 60.0, 30.0
#: an identification's models apply this long after its window's end: the time a flight
#: computer needs to compute them, a quarter of the window (at least 0.5 s). Measured
#: here on 2 cores (a1): 0.41, 0.47, 0.66, 1.14 and 2.05 s for the 1.5- to 24-s windows,
#: each within its allowance; a day later, slower, the first 0.53–0.56 s (est. 13.3:
#: ``summary.json`` ``realtime`` says ``within_allowance`` per identification)
ID_COMPUTE_PER_S, ID_COMPUTE_MIN_S = 0.25, 0.5
#: the identified jerk density times this (est. 13.3): a window of hover fits a density
#: twenty times below a pull-up's (a1: 52 against 1150), and the filter must follow the
#: manoeuvre that comes after its window
Q_MARGIN = 20.0
#: and kept within these bounds, (rad/s³)²/Hz: a short window's likelihood can run to its
#: search bound (10⁹ on a1's 16-s window), with which the filter follows the
#: accelerometers' noise; below the lower bound it lags a pull-up. The lag's windows fit
#: far less (1.4–19), but a floor of its own (10 or 100) cost ζ on the project's
#: simulated flights (a 263-Hz hover 0.0028° → 0.0036–0.0042°, a 3-blade manoeuvre
#: 0.0067° → 0.0079°) for ζ̈ and ζ̇ on the acceptance flights (a1's ζ̈ 43.6 → 36.8 %,
#: a2's ζ̇ 0.0110 → 0.0100 rad/s): the angle, a target met, is kept (est. 13.3)
Q_BOUNDS = (1e3, 1e4)
#: a row's pseudo-measurements of an axis are not used where their α differs from the
#: blade's fresh laser track by more than this many of its expected errors (est. 13.5):
#: an impact burst on an accelerometer below its rail, which the range test misses
GATE_SIGMAS = 8.0
#: a reversed accelerometer (est. 13.5, faults.md): where a blade's laser track is fresh,
#: the gate's differences (each axis's pseudo-α less the track's, in their expected
#: error) as read are set against those with one channel read the other way, and the
#: CUSUM of the drop in their sum of squares (twice the log-likelihood ratio, were they
#: white) is carried from block to block. A channel is read the other way from the row
#: where its CUSUM passes this
REVERSED_EVIDENCE = 1000.0
#: and where the flipped reading has kept every row since the CUSUM left zero within the
#: gate, for at least this long, s: an impact burst, which no flip explains for long,
#: cannot turn a channel
REVERSED_HOLD_S = 0.02
#: each axis filter's rigid model is the periodic jerk model (est. 13.3c, 13.5c), its
#: density the window's reference motion's (:func:`periodic_density`) over this band,
#: per rev (below the offline prefilter's 2.5/rev, above the window's mean), from at
#: least ``PERIODIC_MIN_S`` of trusted rows (a revolution); with fewer, the plain jerk
#: model of the identified density (``Q_MARGIN``, ``Q_BOUNDS``). Short is crude but not
#: biased: over 200 seeds a density of 40 read from 256 rows at 1 kHz spread by 81 %,
#: from 2 000 by 29 %; the first windows' models apply for a second or two, with the
#: margin. With ``BANDS_MIN_S`` (1.5 s) instead, the first window's models were the jerk
#: model's, and a1's ζ̈ erred by 26.4 % against 24.9 %, a3's by 235 against 217 %
PERIODIC_BAND_REV = (0.05, 2.4)
PERIODIC_MIN_S = 0.25
#: the density measured on a window, times this (est. 13.3c): the model must follow what
#: comes after its window, and a window's density is a mean over it. On a1–a3 ζ, ζ̇ and
#: ζ̈ gained at every margin from 1 to 10 (ζ̈ most at 1: a1 16 % against 25 % at 5), β and
#: β̇ at 2 and above (at 1 a1's β 0.0057° against 0.0054°), but at 2 and 3
#: the project's simulated `faults` flight's ζ erred by 0.0095° and 0.0082° against 0.0037°
#: with the plain jerk model (its identification windows hold a hub-force dropout and a
#: blade's inconsistent lasers), and at 5 by 0.0068°
PERIODIC_MARGIN = 5.0
#: the first rows: the lasers' noise and the jerk's density from this long a start, s
#: (est. 13.3); before it, no estimate
START_S = 1.0
#: every angle's laser track predicts the 1/rev (est. 13.5c): the density of what the
#: periodic jerk model does not carry, (rad/s³)²/Hz. Flap and lag: with it (and the
#: tracks' horizon, est. 13.5d) instead of the plain jerk model of 10^5.5, a1's β̇
#: 0.0075 → 0.0068 rad/s, a2's ζ̇ 0.0109 → 0.0103 rad/s, a 263-Hz hover's β̈ 49 → 33 %
#: (docs/estimation.md §13.5d); 10⁴ within 2 % of it, 10⁵ worse, 10^5.5 the plain
#: model's numbers. θ: not fitted: on a1, a2 and a3 (the swashplate's
#: filter after it) θ erred least at 10 to 100 (a2, worst blade, 0.0090° at 10, 0.0083°
#: at 100, 0.0087° at 1000, 0.0108° at 10⁵; with the plain jerk model 0.0133° at
#: 10^5.5, 0.0139° at 10⁴ and 0.029° at 10³, where it lags the 1/rev), but at 100 a simulated
#: pull-up's collective step (6° in 0.3 s) erred by 0.0102° against 0.0075° at 1000 and
#: 0.0075° before: 1000 makes no flight worse
TRACK_PSD = 1000.0
#: the speed of the periodic model is fitted on the encoder's samples of the first
#: ``START_S`` (a slope); with fewer than this many, or a gap of a quarter turn, the
#: nominal speed is assumed (a warning)
SPEED_MIN_SAMPLES = 8


def applies_from(t_window_ns: int, t_end_ns: int) -> int:
    """When the models of the window ``[t_window_ns, t_end_ns]`` are ready, ns."""
    span = (t_end_ns - t_window_ns) * 1e-9
    return t_end_ns + int(max(ID_COMPUTE_MIN_S, ID_COMPUTE_PER_S * span) * 1e9)


@dataclass(frozen=True)
class Identification:
    """One identification (est. 13.3): from ``t_from_ns`` on (:func:`applies_from`, after
    its window's end), each blade's axis models and accelerometer errors."""

    t_from_ns: int
    axes: dict[int, dict[str, AxisModel]]
    errs: dict[int, dict[str, Any]]
    t_window_ns: int = 0  # the window's start
    t_end_ns: int = 0  # the window's end (the models apply from t_from_ns, after it)
    compute_s: float = float("nan")  # the wall time its identification took here
    warnings: tuple[str, ...] = ()  # what its window's reduction warned, each line once
    #: per blade and axis, what the models' 1-σ of ``(α, α̇, α̈)`` is multiplied by
    #: (:func:`sigma_scale`, est. 13.3b); none: 1
    sigma_scale: dict[int, dict[str, tuple[float, float, float]]] = field(
        default_factory=dict)

    def scale(self, k: int, axis: str) -> Array:
        """Blade k's ``axis`` σ scale (3,): :attr:`sigma_scale`'s, else ones."""
        return np.asarray(self.sigma_scale.get(k, {}).get(axis, (1.0, 1.0, 1.0)), float)

    @property
    def allowance_s(self) -> float:
        """The time its models' start leaves for computing them after its window's end
        (:func:`applies_from`), s."""
        return (self.t_from_ns - self.t_end_ns) * 1e-9


@dataclass(frozen=True)
class Realtime:
    """What pass B's real-time mode needs (est. 13): the first estimated row's time,
    each blade's lasers' own models per angle (``flap``, ``lag``, ``theta``:
    :func:`laser_only`, the estimate before the first identification and the prior
    motion after it), the identifications in time order, and the rotor speed the laser
    tracks predict the 1/rev with (:func:`rotor_speed`; ``speed_assumed``: the nominal, for want of
    encoder samples)."""

    t_start_ns: int
    lasers: dict[int, dict[str, AxisModel]]
    schedule: tuple[Identification, ...]
    omega_rad_s: float = float("nan")
    speed_assumed: bool = False


def laser_only(m: AxisModel) -> AxisModel:
    """The lasers' own model of an angle (:func:`laser_models`) without its
    accelerometer rows and error bands: its laser rows and its own dynamics."""
    R = np.full((4, 4), np.inf)
    R[2:, 2:] = m.R[2:, 2:]
    return AxisModel(m.F0, m.Q0, R, ())


def rotor_speed(flight: Flight, t_end_ns: int, nominal_rad_s: float) -> tuple[float, bool]:
    """The rotor's speed from the encoder's samples up to ``t_end_ns``: the slope of the
    unwrapped azimuth (least squares), rad/s, and ``False``; the nominal and ``True``
    with fewer than ``SPEED_MIN_SAMPLES`` valid samples, or a gap of a quarter turn
    (the unwrapping is not sure)."""
    td = flight.topics.get(schemas.AZIMUTH_TOPIC)
    if td is not None:
        j = int(np.searchsorted(td.t_ns, t_end_ns, side="right"))
        psi = td.fields["psi"][:j]
        if np.isfinite(psi).sum() >= SPEED_MIN_SAMPLES:
            speed = rotor.mean_speed(td.t_ns[:j], psi, rotor.unwrap_gap_s(abs(nominal_rad_s)))
            if np.isfinite(speed):
                return float(abs(speed)), False
    return float(abs(nominal_rad_s)), True


def between(flight: Flight, t0_ns: int | None, t1_ns: int) -> Flight:
    """The flight from ``t0_ns`` (``None``: its start) to ``t1_ns``: every topic's samples
    in that span (up to ``t1_ns``: the data a flight computer has at that time), with the
    blocks that start in it."""
    topics = {}
    for name, td in flight.topics.items():
        i = 0 if t0_ns is None else int(np.searchsorted(td.t_ns, t0_ns, side="left"))
        j = int(np.searchsorted(td.t_ns, t1_ns, side="right"))
        if j <= i:
            continue
        b0 = int(np.searchsorted(td.block_start, i, side="left"))
        b1 = int(np.searchsorted(td.block_start, j, side="left"))
        topics[name] = replace(td, t_ns=td.t_ns[i:j],
                               fields={f: v[i:j] for f, v in td.fields.items()},
                               block_t0_ns=td.block_t0_ns[b0:b1],
                               block_start=td.block_start[b0:b1] - i)
    return replace(flight, topics=topics)


def earlier(m: BladeMotion, theta_dot: Array, tau_s: Array) -> BladeMotion:
    """The motion ``tau_s`` before its rows, to second order in the rates it carries."""
    def back(x: Array, xd: Array, xdd: Array | None = None) -> Array:
        return x - tau_s * xd + (0.0 if xdd is None else 0.5 * tau_s**2 * xdd)

    return BladeMotion(back(m.beta, m.beta_dot, m.beta_ddot), back(m.beta_dot, m.beta_ddot),
                       m.beta_ddot, back(m.zeta, m.zeta_dot, m.zeta_ddot),
                       back(m.zeta_dot, m.zeta_ddot), m.zeta_ddot, back(m.theta, theta_dot),
                       back(m.omega, m.omega_dot), m.omega_dot,
                       back(m.psi_k, m.omega, m.omega_dot))


def laser_models(inputs: FlightInputs, t_start_ns: int, k: int, dt_s: float,
                 omega_rad_s: float) -> dict[str, AxisModel]:
    """Blade k's lasers' own models (est. 13.3): each angle's white noise from the
    samples before ``t_start_ns``, and the periodic jerk model at ``omega_rad_s`` (est.
    13.5c) of ``TRACK_PSD``: flap, lag and θ move at 1/rev, which the plain jerk model
    follows only by passing the lasers' noise, and which this one predicts through a
    gap in the lasers (est. 13.5d)."""
    periodic = kalman.periodic_jerk_model(dt_s, TRACK_PSD, omega_rad_s)
    out = {}
    lt = schemas.laser_topic(k)
    td = inputs.flight.topics.get(lt)
    for name, field_ in (("flap", "beta"), ("lag", "zeta"), ("theta", "theta")):
        var = np.nan
        if td is not None:
            j = int(np.searchsorted(td.t_ns, t_start_ns, side="right"))
            x = getattr(inputs.lasers[k], field_)[:j]
            if np.isfinite(x).sum() >= 16:
                var = noise_sigma(x, td.t_ns[:j]) ** 2
        R = np.full((4, 4), np.inf)
        R[2, 2] = R[3, 3] = var if np.isfinite(var) and var > 0 else np.inf
        out[name] = AxisModel(*periodic, R)
    return out


def pseudo_alpha_sigma(m: AxisModel) -> float:
    """The expected error of an axis's pseudo-α, rad (est. 13.5): its white noise and
    its error bands read by the α row (``ratio_s2`` times each band's RMS). A window too
    short for bands holds its errors in the white noise (:func:`with_errors`). The bands'
    own identification, where the errors are what is measured, has no gate
    (:func:`.stream.setup` with ``bands=False``)."""
    return float(np.sqrt(m.R[0, 0] + sum((b.ratio_s2 * b.rms) ** 2 for b in m.bands)))


def identified(F0: dict[str, tuple[Array, Array]], R: dict[str, Array],
               bands: dict[str, tuple[ErrorBand, ...]],
               periodic: dict[str, tuple[Array, Array, float]] | None = None
               ) -> dict[str, AxisModel]:
    """A blade's identified models: each axis's noise from the identification window's
    reduction, its error bands, and its rigid model: ``periodic[axis]`` where given (the
    periodic jerk model of the reference's density, est. 13.3c), else the window's jerk
    model at ``Q_MARGIN`` times its density within ``Q_BOUNDS``."""
    out: dict[str, AxisModel] = {}
    for a in ("flap", "lag"):
        if periodic is not None and a in periodic:
            F, Q, qp = periodic[a]
            out[a] = AxisModel(F, Q, R[a], bands.get(a, ()), qp, True)
            continue
        F, Q = F0[a]
        q = Q[2, 2] / F[1, 2]  # the model's density: Q₃₃ = q Δt
        scale = float(np.clip(q * Q_MARGIN, *Q_BOUNDS) / q) if q > 0 else 1.0
        out[a] = AxisModel(F, Q * scale, R[a], bands.get(a, ()), q * scale)
    return out


def schedule(t0_ns: int, t1_ns: int) -> list[tuple[int, int]]:
    """The identification windows ``(from, to)``, ns, of a flight from ``t0_ns`` to
    ``t1_ns`` (est. 13.3): 1.5, 3, 6, 12, 24 and 48 s from the start, growing from it,
    then every 30 s over the last 60 s. Each window's models apply once computed
    (:func:`applies_from`)."""
    out = []
    span = ID_FIRST_S
    while span < ID_WINDOW_S and t0_ns + span * 1e9 < t1_ns:
        out.append((t0_ns, t0_ns + int(span * 1e9)))
        span *= 2
    end = (out[-1][1] if out else t0_ns) + int(ID_EVERY_S * 1e9)
    while end < t1_ns:
        out.append((max(t0_ns, end - int(ID_WINDOW_S * 1e9)), end))
        end += int(ID_EVERY_S * 1e9)
    return out


def is_realtime(mode: str) -> bool:
    """Whether a reduction's mode is the real-time one."""
    return mode == "realtime"


def held_laser_noise(R: Array, sample_var_rad2: float, ext_rms_rad: float) -> Array:
    """An axis's noise ``R`` from the offline reduction (fits.py) made the real-time
    filter's (est. 13.2): offline a laser slower than the rows enters every row,
    interpolated, its sample variance ``sample_var_rad2`` times the rows per sample, and
    an extrapolated angle's error counts once per half revolution of rows; here each
    sample enters once, at the row it reaches (:func:`held`), and the filter's memory of
    the lasers is a few samples, so the laser row is the sample's variance and the
    extrapolated row that plus the extrapolation test's ``ext_rms_rad``² (infinite where
    it is not known). Where the sample variance is not known (the offline reduction
    assumed one), the laser row is ``R``'s, the assumed value."""
    out = np.array(R, float)
    if np.isfinite(sample_var_rad2) and sample_var_rad2 > 0:
        out[2, 2] = sample_var_rad2
    out[3, 3] = out[2, 2] + (ext_rms_rad**2 if np.isfinite(ext_rms_rad) else np.inf)
    return out


def with_errors(R: Array, e1: Array, e2: Array) -> Array:
    """``R`` with the pseudo-measurements' errors ``e1``, ``e2`` against a reference
    added as white noise (their covariance): for a window too short to resolve their
    bands (est. 13.3)."""
    ok = np.isfinite(e1) & np.isfinite(e2)
    if ok.sum() < 16:
        return R
    out = R.copy()
    out[:2, :2] += np.cov(np.vstack([e1[ok], e2[ok]]))
    return out
