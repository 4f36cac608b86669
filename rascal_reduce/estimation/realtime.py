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

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from rascal_reduce.core.arrays import rows_finite
from rascal_reduce.estimation import kalman
from rascal_reduce.estimation.accel_errors import corrected_readings
from rascal_reduce.estimation.align import topic_window
from rascal_reduce.estimation.inputs import FlightInputs
from rascal_reduce.estimation.measurements import CHANNELS, derotated, states_from_pq
from rascal_reduce.estimation.noise import noise_sigma
from rascal_reduce.estimation.rotor import RotorState
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.accel_model import BladeMotion
from rascal_reduce.physics.frames import blade_azimuth

Array = NDArray[Any]

#: the laser row's age is rounded to this (est. 13.2): half of it, 50 µs, moves a 1/rev
#: flap of 0.5° by at most 0.0006°; a sample at its row's time is exact
AGE_BIN_S = 1e-4
#: the lasers' and the encoder's own tracks (three states, cheap gains) round the age to
#: this: the encoder's 50 µs at Ω is 1.4 mrad of ψ, which made Ω̇ 1.4 rad/s² noisy
TRACK_BIN_S = 1e-5
#: a run of rows without any measurement longer than this is a break (as offline,
#: ``filtering.MAX_BLIND_SAMPLES``)
MAX_BLIND_SAMPLES = 20
#: age bins coded per availability mask (more than any laser's oldest usable sample)
_BIN_CODES = 1 << 24
#: a sample older than this at a row is not used there: the sensor is lost
MAX_AGE_PERIODS = 3.0
#: resonator damping bounds of an identified error band (est. 13.3)
DAMPING_BOUNDS = (0.01, 0.3)
#: narrow bands identified per axis, above the rigid content (est. 13.3)
MAX_BANDS = 3
#: the shortest residual record whose spectrum gives the bands, s: a band 1 Hz wide is
#: resolved with Welch's segments of 1 s
BANDS_MIN_S = 2.5
#: the rigid motion is at most this many revolutions per second: the bands lie above it
RIGID_PER_REV = 2.5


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
    """One axis's real-time model: the rigid jerk model (``F0``, ``Q0``), the
    measurement noise ``R`` of the rows ``[pseudo α, pseudo α̈, laser α, extrapolated
    laser α]`` and the error bands."""

    F0: Array
    Q0: Array
    R: Array
    bands: tuple[ErrorBand, ...] = ()


def resonator(dt_s: float, freq_hz: float, damping: float, rms: float) -> tuple[Array, Array]:
    """The discrete (F, Q) of ``η̈ + 2ζω η̇ + ω² η = w`` with white ``w`` of the spectral
    density that gives η the RMS ``rms`` (``S = 4ζω³ rms²``), by Van Loan's method
    (est. 13.1)."""
    w = 2 * np.pi * freq_hz
    S = 4 * damping * w**3 * rms**2
    Ac = np.array([[0.0, 1.0], [-w * w, -2 * damping * w]])
    M = np.zeros((4, 4))
    M[:2, :2] = -Ac
    M[:2, 2:] = np.array([[0.0, 0.0], [0.0, S]])
    M[2:, 2:] = Ac.T
    E = linalg.expm(M * dt_s)
    F = E[2:, 2:].T
    Q = F @ E[:2, 2:]
    return F, 0.5 * (Q + Q.T)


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


def aged(H: Array, age_s: float) -> Array:
    """The laser rows of ``H`` read ``age_s`` earlier: ``α(t − τ) = α − τ α̇ + τ²/2 α̈``
    (est. 13.2; the jerk model's own, to third order)."""
    Ha = H.copy()
    Ha[2:, 1] = -age_s * H[2:, 0]
    Ha[2:, 2] = 0.5 * age_s**2 * H[2:, 0]
    return Ha


@dataclass(frozen=True)
class _Mode:
    A: Array
    K: Array
    sel: NDArray[np.bool_]
    P_filt: Array


@lru_cache(maxsize=4096)
def _mode(d: int, mask: tuple[bool, ...], age_s: float, F_bytes: bytes, Q_bytes: bytes,
          H_bytes: bytes, R_bytes: bytes) -> _Mode:
    """The steady-state gain of one (availability, age bin), cached by the model's
    bytes: a flight's chunks share them."""
    F = np.frombuffer(F_bytes).reshape(d, d)
    Q = np.frombuffer(Q_bytes).reshape(d, d)
    H = aged(np.frombuffer(H_bytes).reshape(4, d), age_s)
    R = np.frombuffer(R_bytes).reshape(4, 4)
    sel = np.array(mask, bool)
    ss = kalman.steady_state(F, Q, H[sel], R[np.ix_(sel, sel)])
    return _Mode(ss.A, ss.K, sel, ss.P_filt)


def run(m: AxisModel, dt_s: float, z: Array, age_s: Array, x0: Array | None = None,
        max_blind: int = MAX_BLIND_SAMPLES, bin_s: float = AGE_BIN_S) -> tuple[Array, Array]:
    """The causal filter of one axis over the rows of ``z`` (n, 4), the laser rows'
    samples ``age_s`` (n,) old: states (n, d) and their steady-state 1-σ (n, 3) of
    ``(α, α̇, α̈)`` per row (est. 13.2). One gain per (availability, age bin); the
    recursion is :func:`.kalman.segmented_recursion` over the runs of equal gains. A
    row without any measurement is a prediction."""
    F, Q, H = augmented(m, dt_s)
    d = F.shape[0]
    n = z.shape[0]
    # a row whose noise is not known (an extrapolation error never measured) is not used
    avail = np.isfinite(z) & np.isfinite(np.diag(m.R))[None, :]
    z = np.where(avail, z, np.nan)
    laser = avail[:, 2] | avail[:, 3]
    bins = np.where(laser, np.rint(np.nan_to_num(age_s) / bin_s), -1).astype(np.int64)
    code = (avail.astype(np.int64) @ (1 << np.arange(4))) * _BIN_CODES + (bins + 1)
    uniq, inv = np.unique(code, return_inverse=True)
    key = (F.tobytes(), Q.tobytes(), H.tobytes(), np.ascontiguousarray(m.R, float).tobytes())
    modes = []
    for c in uniq.tolist():
        mask = tuple(bool((c // _BIN_CODES) >> j & 1) for j in range(4))
        modes.append(_mode(d, mask, max(c % _BIN_CODES - 1, 0) * bin_s, *key) if any(mask)
                     else None)
    u = np.zeros((n, d))
    mats = []
    for i, md in enumerate(modes):
        if md is None:
            mats.append(F)
            continue
        mats.append(md.A)
        rows = np.flatnonzero(inv == i)
        u[rows] = z[np.ix_(rows, np.flatnonzero(md.sel))] @ md.K.T
    cut = np.flatnonzero(np.diff(inv)) + 1
    starts = np.r_[0, cut].astype(np.int64)
    stops = np.r_[cut, n].astype(np.int64)
    ids = inv[starts].astype(np.int64)
    # a run without any measurement longer than max_blind is a break: NaN, and the
    # filter starts again after it from its first measurement (est. 13.2)
    blind = np.array([md is None for md in modes], bool)[ids]
    brk = blind & (stops - starts > max_blind)
    keep = np.flatnonzero(~brk)
    place = np.cumsum(~brk) - 1
    init = {int(place[j + 1]): restart(z, int(starts[j + 1]), d)
            for j in np.flatnonzero(brk).tolist() if j + 1 < ids.size}
    segs = kalman.Segments(starts[keep], stops[keep], ids[keep], init)
    x = np.full((n, d), np.nan)
    kalman.segmented_recursion(mats, segs, u, np.zeros(d) if x0 is None else x0, x)
    sig = np.full((n, 3), np.nan)
    for i, md in enumerate(modes):
        if md is not None:
            sig[inv == i] = np.sqrt(np.diag(md.P_filt)[:3])
    return x, sig


def restart(z: Array, i: int, d: int) -> Array:
    """The state a filter starts again from at row ``i`` after a break: α from the first
    laser row (else the pseudo-measurement), α̈ from the pseudo-measurement, at rest
    otherwise; the step into row ``i`` is taken from it, so it is the state before."""
    x = np.zeros(d)
    a = z[i, 2] if np.isfinite(z[i, 2]) else z[i, 0]
    x[0] = a if np.isfinite(a) else 0.0
    x[2] = z[i, 1] if np.isfinite(z[i, 1]) else 0.0
    return x


def rigid(x: Array) -> Array:
    """``(α, α̇, α̈)`` of the states (n, d)."""
    return x[:, :3]


def held(t_sample_ns: NDArray[np.int64], x: Array, t_rows_ns: NDArray[np.int64],
         period_ns: float) -> tuple[Array, Array]:
    """Each sample at the first row at or after its time, NaN at the other rows, and
    its age there, s (est. 13.2): what a flight computer has of the sensor at each row.
    A sample older than ``MAX_AGE_PERIODS`` periods at that row is not used."""
    x = np.asarray(x, float)
    out = np.full((t_rows_ns.size,) + x.shape[1:], np.nan)
    age = np.full(t_rows_ns.size, np.nan)
    if t_sample_ns.size == 0:
        return out, age
    r = np.searchsorted(t_rows_ns, t_sample_ns, side="left")
    ok = r < t_rows_ns.size
    # several samples before one row: the last of them (the newest)
    last = np.r_[r[1:] != r[:-1], True] & ok
    rr = r[last]
    a = (t_rows_ns[rr] - t_sample_ns[last]) * 1e-9
    fresh = a <= MAX_AGE_PERIODS * period_ns * 1e-9
    out[rr[fresh]] = x[last][fresh]
    age[rr[fresh]] = a[fresh]
    return out, age


def predict(x3: Array, tau_s: Array) -> Array:
    """``(α, α̇, α̈)`` carried ``tau_s`` ahead by the jerk model's mean: the estimate at a
    time after its row (an output row between two grid rows, est. 13.2)."""
    t = np.asarray(tau_s, float)
    return np.column_stack([x3[:, 0] + t * x3[:, 1] + 0.5 * t * t * x3[:, 2],
                            x3[:, 1] + t * x3[:, 2], x3[:, 2]])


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
        rms = float(np.sqrt(P2[sel].sum() * df))
        ratio = float(np.real(P12[sel].sum() / P2[sel].sum()))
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
#: the identifications (est. 13.3): the first this long after the start, then at twice
#: the time since the start while that is shorter than ``ID_WINDOW_S``, then every
#: ``ID_EVERY_S`` over the last ``ID_WINDOW_S``, s
ID_FIRST_S, ID_WINDOW_S, ID_EVERY_S = 2.0, 60.0, 30.0
#: the identified jerk density times this (est. 13.3): a window of hover fits a density
#: twenty times below a pull-up's (a1: 52 against 1150), and the filter must follow the
#: manoeuvre that comes after its window
Q_MARGIN = 20.0
#: and kept within these bounds, (rad/s³)²/Hz: a short window's likelihood can run to its
#: search bound (10⁹ on a1's 16-s window), with which the filter follows the
#: accelerometers' noise; below the lower bound it lags a pull-up
Q_BOUNDS = (1e3, 1e4)
#: the first rows: the lasers' noise and the jerk's density from this long a start, s
#: (est. 13.3); before it, no estimate
START_S = 1.0
#: the jerk model's spectral density before the identification, (rad/s³)²/Hz: the
#: acceptance flights' fitted densities lie within 10^5–10^6
START_Q = 10.0 ** 5.5


@dataclass(frozen=True)
class Identification:
    """One identification (est. 13.3): from ``t_from_ns`` (its window's end) on, each
    blade's axis models and accelerometer errors."""

    t_from_ns: int
    axes: dict[int, dict[str, AxisModel]]
    errs: dict[int, dict[str, Any]]


@dataclass(frozen=True)
class Realtime:
    """What pass B's real-time mode needs (est. 13): the first estimated row's time,
    each blade's lasers' own models per angle (``flap``, ``lag``, ``theta``:
    :func:`laser_only`, the estimate before the first identification and the prior
    motion after it), and the identifications in time order."""

    t_start_ns: int
    lasers: dict[int, dict[str, AxisModel]]
    schedule: tuple[Identification, ...]


def laser_only(m: AxisModel, dt_s: float) -> AxisModel:
    """The axis's model without its accelerometers: the laser rows, and the jerk's
    density of the motion itself, ``START_Q`` (the filter's own density is smaller: it
    leans on the accelerometers for the fast motion)."""
    R = np.full((4, 4), np.inf)
    R[2:, 2:] = m.R[2:, 2:]
    return AxisModel(*kalman.jerk_model(dt_s, START_Q), R, ())


def track(m: AxisModel, dt_s: float, t_s: NDArray[np.int64], x: Array,
          t_rows: NDArray[np.int64], period_ns: float) -> tuple[Array, Array]:
    """One quantity sampled at ``t_s`` tracked causally on the rows: the laser-only
    filter of ``m`` (the jerk model), from the first sample at rest; its states
    (n, 3) and their 1-σ."""
    v, age = held(t_s, x, t_rows, period_ns)
    z = np.full((t_rows.size, 4), np.nan)
    z[:, 2] = v
    first = np.flatnonzero(np.isfinite(v))
    x0 = np.zeros(m.F0.shape[0])
    if first.size:
        x0[0] = v[first[0]]
    xs, sig = run(laser_only(m, dt_s), dt_s, z, age, x0, bin_s=TRACK_BIN_S)
    return rigid(xs), sig


def until(flight: Flight, t_ns: int) -> Flight:
    """The flight up to ``t_ns``: every topic's samples at or before it (the data a
    flight computer has at that time)."""
    topics = {}
    for name, td in flight.topics.items():
        j = int(np.searchsorted(td.t_ns, t_ns, side="right"))
        nb = int(np.searchsorted(td.block_start, j, side="left"))
        topics[name] = replace(td, t_ns=td.t_ns[:j],
                               fields={f: v[:j] for f, v in td.fields.items()},
                               block_t0_ns=td.block_t0_ns[:nb],
                               block_start=td.block_start[:nb])
    return replace(flight, topics={n: td for n, td in topics.items() if td.t_ns.size})


def between(flight: Flight, t0_ns: int, t1_ns: int) -> Flight:
    """The flight from ``t0_ns`` to ``t1_ns``: every topic's samples in that span."""
    cut = until(flight, t1_ns)
    topics = {}
    for name, td in cut.topics.items():
        i = int(np.searchsorted(td.t_ns, t0_ns, side="left"))
        nb = int(np.searchsorted(td.block_start, i, side="left"))
        topics[name] = replace(td, t_ns=td.t_ns[i:],
                               fields={f: v[i:] for f, v in td.fields.items()},
                               block_t0_ns=td.block_t0_ns[nb:],
                               block_start=td.block_start[nb:] - i)
    return replace(cut, topics={n: td for n, td in topics.items() if td.t_ns.size})


def rotor_state(inputs: FlightInputs, t_rows: NDArray[np.int64]) -> RotorState:
    """ψ, Ω and Ω̇ on the rows from the encoder samples at or before each row: the
    encoder's unwrapped reading tracked by the jerk model (``PSI_JERK_PSD``,
    ``PSI_SIGMA_RAD``), its age at each row taken out as the lasers' (est. 13.2)."""
    td = inputs.flight.topics[schemas.AZIMUTH_TOPIC]
    per = inputs.period(schemas.AZIMUTH_TOPIC)
    w = topic_window(td, int(t_rows[0]), int(t_rows[-1]), 2 * MAX_AGE_PERIODS * per)
    psi = td.fields["psi"][w]
    ok = np.isfinite(psi)
    t_e, psi_u = td.t_ns[w][ok], np.unwrap(psi[ok])
    F0, Q0 = kalman.jerk_model(inputs.dt_s, PSI_JERK_PSD)
    R = np.full((4, 4), np.inf)
    R[2, 2] = PSI_SIGMA_RAD**2
    m = AxisModel(F0, Q0, R)
    v, age = held(t_e, psi_u, t_rows, per)
    z = np.full((t_rows.size, 4), np.nan)
    z[:, 2] = v
    x0 = np.zeros(3)
    if t_e.size >= 2:  # at rest on the first two samples' slope
        x0[:2] = psi_u[0] - (t_e[0] - t_rows[0]) * 1e-9 * inputs.track.omega_bar, \
            inputs.track.omega_bar
    xs, _ = run(m, inputs.dt_s, z, age, x0, bin_s=TRACK_BIN_S)
    return RotorState(xs[:, 0], xs[:, 1], xs[:, 2])


def held_topic(inputs: FlightInputs, topic: str, fields: tuple[str, ...],
               t_rows: NDArray[np.int64], clean: bool) -> tuple[Array, Array]:
    """A topic's fields at the rows, each sample at the first row at or after it, and
    its age (:func:`held`); ``clean``: the samples the screening excluded are NaN."""
    td = inputs.flight.topics.get(topic)
    if td is None:
        return np.full((t_rows.size, len(fields)), np.nan), np.full(t_rows.size, np.nan)
    per = inputs.period(topic)
    w = topic_window(td, int(t_rows[0]), int(t_rows[-1]), 2 * MAX_AGE_PERIODS * per)
    x = np.column_stack([inputs.clean(topic, f, w) if clean else td.fields[f][w]
                         for f in fields])
    return held(td.t_ns[w], x, t_rows, per)


def hub_force(inputs: FlightInputs, t_rows: NDArray[np.int64]) -> Array:
    """The hub's specific force at the rows: its latest sample at or before each row,
    held (the ICD's static 1 g without the topic)."""
    td = inputs.flight.topics.get(schemas.HUB_FORCE_TOPIC)
    if td is None:
        return inputs.hub.at(t_rows)
    w = topic_window(td, int(t_rows[0]), int(t_rows[-1]),
                     4 * MAX_AGE_PERIODS * inputs.period(schemas.HUB_FORCE_TOPIC))
    x = np.column_stack([td.fields[f][w] for f in ("fx", "fy", "fz")])
    ok = rows_finite(x)
    tt, x = td.t_ns[w][ok], x[ok]
    i = np.searchsorted(tt, t_rows, side="right") - 1
    out = np.where((i >= 0)[:, None], x[np.clip(i, 0, None)], np.nan)
    return np.where(np.isfinite(out), out, inputs.hub.at(t_rows))


@dataclass(frozen=True)
class BladeRealtime:
    """A blade's real-time estimates on the rows: per axis its states (n, 3) and 1-σ
    (n, 3); θ and its 1-σ; the lasers' angles at the rows they arrived (n, 3)."""

    states: dict[str, tuple[Array, Array]]
    theta: Array
    theta_sigma: Array
    ang: Array
    pseudo: dict[str, tuple[Array, Array]]
    prior: dict[str, Array]  # the lasers' own track of α, per axis


def _lasers(inputs: FlightInputs, rt: Realtime, k: int, t: NDArray[np.int64]
            ) -> tuple[Array, Array, Array, dict[str, tuple[Array, Array]]]:
    """Blade k's lasers on the rows: the angles inside the hangar grid and those within
    its margin (cal. 2) at the rows they arrived, their age, and each angle's own track
    (:func:`track`, states and 1-σ)."""
    n = t.size
    lt = schemas.laser_topic(k)
    nan3 = np.full((n, 3), np.nan)
    tracks: dict[str, tuple[Array, Array]] = dict.fromkeys(("flap", "lag", "theta"),
                                                           (nan3, nan3))
    if lt not in inputs.flight.topics:
        return nan3, nan3, np.full(n, np.nan), tracks
    td = inputs.flight.topics[lt]
    per = inputs.period(lt)
    w = topic_window(td, int(t[0]), int(t[-1]), 2 * MAX_AGE_PERIODS * per)
    la = inputs.lasers[k]
    x = np.column_stack([la.beta[w], la.zeta[w], la.theta[w]])
    # beyond the hangar grid, within the calibration's margin: extrapolated, with its
    # larger noise (cal. 2), as offline
    with np.errstate(invalid="ignore"):
        margin = (la.excess[w] > 0) & (la.excess[w] <= 1)
    xm = np.where(margin[:, None], la.extrapolated[w], np.nan)
    ang, ages = held(td.t_ns[w], x, t, per)
    ang_m, ages_m = held(td.t_ns[w], xm, t, per)
    ages = np.where(np.isfinite(ages), ages, ages_m)
    either = np.where(np.isfinite(x), x, xm)
    for j, name in enumerate(("flap", "lag", "theta")):
        tracks[name] = track(rt.lasers[k][name], inputs.dt_s, td.t_ns[w], either[:, j], t, per)
    return ang, ang_m, ages, tracks


def blade(inputs: FlightInputs, rt: Realtime, k: int, t: NDArray[np.int64], rot: RotorState,
          h: Array, bands: bool = True) -> BladeRealtime:
    """Blade k's real-time estimates on the rows ``t`` (est. 13): the lasers tracked
    alone (the estimate before the first identification, and the prior motion for the
    accelerometers' known inputs and θ's de-rotation), then each axis's filter with the
    accelerometers, each identification's models from its time on, the rigid state
    carried from one to the next. ``bands=False``: without the error bands (for their
    own identification)."""
    N = inputs.cfg.n_blades
    n = t.size
    started = t >= rt.t_start_ns
    ang, ang_m, ages, tracks = _lasers(inputs, rt, k, t)
    fl, lg = tracks["flap"][0], tracks["lag"][0]
    prior = BladeMotion(fl[:, 0], fl[:, 1], fl[:, 2], lg[:, 0], lg[:, 1], lg[:, 2],
                        tracks["theta"][0][:, 0], rot.omega_rad_s, rot.omega_dot_rad_s2,
                        blade_azimuth(rot.psi_rad, k, N))
    raw, age_a = held_topic(inputs, schemas.accel_topic(k), CHANNELS, t, clean=True)
    # the readings were taken their age before the row: the known inputs and the
    # de-rotation at their own time (the hub's horizontal force turns at Ω into the lag
    # axis: 0.5 ms of it is 0.006° of ζ, est. 13.2)
    tau = np.nan_to_num(age_a)
    at_reading = _earlier(prior, tracks["theta"][0][:, 1], tau)
    h_reading = hub_force(inputs, t - np.rint(tau * 1e9).astype(np.int64))
    geo = inputs.cfg.accel_for(k)
    raw = np.where(np.abs(raw) >= 0.98 * geo.range_m_s2, np.nan, raw)
    e = inputs.cfg.rotor.hinge_offset_m
    out = {a: (np.where(started[:, None], tracks[a][0], np.nan),
               np.where(started[:, None], tracks[a][1], np.nan)) for a in ("flap", "lag")}
    pseudo = {a: (np.full(n, np.nan), np.full(n, np.nan)) for a in ("flap", "lag")}
    x_prev: dict[str, Array] = {}
    for i, ident in enumerate(rt.schedule):
        t_next = rt.schedule[i + 1].t_from_ns if i + 1 < len(rt.schedule) else None
        a0 = int(np.searchsorted(t, ident.t_from_ns, side="left"))
        b0 = n if t_next is None else int(np.searchsorted(t, t_next, side="left"))
        if a0 >= b0:
            continue
        rows = slice(a0, b0)
        sub = replace(at_reading, **{f: getattr(at_reading, f)[rows] for f in (
            "beta", "beta_dot", "beta_ddot", "zeta", "zeta_dot", "zeta_ddot", "theta",
            "omega", "omega_dot", "psi_k")})
        # a channel the window could not fit is not used (offline takes k = 1 with a
        # warning; a flight computer does not guess a sensor's sensitivity)
        fitted = {c: bool(np.isfinite(ident.errs[k][c].scale_factor)) for c in CHANNELS}
        corrected = corrected_readings({c: raw[rows, j] if fitted[c] else np.full(b0 - a0, np.nan)
                                        for j, c in enumerate(CHANNELS)}, ident.errs[k])
        PQ = derotated(corrected, sub, geo, e, h_reading[rows], None)
        b, bdd, zz, zdd = states_from_pq(PQ, e, sub.omega**2).T
        # each reading is its age old at the row: α then was α − τ α̇ (est. 13.2)
        b, zz = b + age_a[rows] * sub.beta_dot, zz + age_a[rows] * sub.zeta_dot
        for j, (axis, za, zdda) in enumerate((("flap", b, bdd), ("lag", zz, zdd))):
            pseudo[axis][0][rows], pseudo[axis][1][rows] = za, zdda
            # the lasers' age beyond its rounding, carried by the prior's rate
            rest = (ages[rows] - np.rint(ages[rows] / AGE_BIN_S) * AGE_BIN_S) * \
                tracks[axis][0][rows, 1]
            z = np.column_stack([za, zdda, ang[rows, j] + rest, ang_m[rows, j] + rest])
            m = ident.axes[k][axis]
            m = m if bands else replace(m, bands=())
            x0 = np.zeros(3 + 2 * len(m.bands))
            x0[:3] = np.nan_to_num(x_prev.get(axis, tracks[axis][0][a0]))
            xs, sig = run(m, inputs.dt_s, z, ages[rows], x0)
            out[axis][0][rows], out[axis][1][rows] = rigid(xs), sig
            last = np.flatnonzero(np.isfinite(xs[:, 0]))
            x_prev[axis] = xs[last[-1], :3] if last.size else tracks[axis][0][b0 - 1]
    th, th_sig = tracks["theta"]
    return BladeRealtime(out, np.where(started, th[:, 0], np.nan),
                         np.where(started, th_sig[:, 0], np.nan), ang, pseudo,
                         {a: tracks[a][0][:, 0] for a in ("flap", "lag")})


def _earlier(m: BladeMotion, theta_dot: Array, tau_s: Array) -> BladeMotion:
    """The motion ``tau_s`` before its rows, to second order in the rates it carries."""
    def back(x: Array, xd: Array, xdd: Array | None = None) -> Array:
        return x - tau_s * xd + (0.0 if xdd is None else 0.5 * tau_s**2 * xdd)

    return BladeMotion(back(m.beta, m.beta_dot, m.beta_ddot), back(m.beta_dot, m.beta_ddot),
                       m.beta_ddot, back(m.zeta, m.zeta_dot, m.zeta_ddot),
                       back(m.zeta_dot, m.zeta_ddot), m.zeta_ddot, back(m.theta, theta_dot),
                       back(m.omega, m.omega_dot), m.omega_dot,
                       back(m.psi_k, m.omega, m.omega_dot))


def laser_models(inputs: FlightInputs, t_start_ns: int, k: int, dt_s: float
                 ) -> dict[str, AxisModel]:
    """Blade k's lasers' own models (est. 13.3): each angle's white noise from the
    samples before ``t_start_ns``, the jerk's density ``START_Q``."""
    F0, Q0 = kalman.jerk_model(dt_s, START_Q)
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
        out[name] = AxisModel(F0, Q0, R)
    return out


def identified(F0: dict[str, tuple[Array, Array]], R: dict[str, Array],
               bands: dict[str, tuple[ErrorBand, ...]]) -> dict[str, AxisModel]:
    """A blade's identified models: each axis's jerk model and noise from the
    identification window's reduction, and its error bands."""
    out = {}
    for a in ("flap", "lag"):
        F, Q = F0[a]
        q = Q[2, 2] / F[1, 2]  # the model's density: Q₃₃ = q Δt
        scale = float(np.clip(q * Q_MARGIN, *Q_BOUNDS) / q) if q > 0 else 1.0
        out[a] = AxisModel(F, Q * scale, R[a], bands.get(a, ()))
    return out


def schedule(t0_ns: int, t1_ns: int) -> list[tuple[int, int]]:
    """The identification windows ``(from, to)``, ns, of a flight from ``t0_ns`` to
    ``t1_ns`` (est. 13.3): 2, 4, 8, 16 and 32 s from the start, growing from it, then
    every 30 s over the last 60 s. Each window's models apply from its end."""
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
