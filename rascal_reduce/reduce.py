"""The reduction pipeline: a decoded flight in, blade states and the tip-path plane out.

Pure: arrays and frozen dataclasses in, named results out. Results arrive chunk by chunk
at a *sink*, which may collect them (the default) or write them out (``products.py``). The
stages and the documents that derive them:

1. time base and alignment        ``align.py``          estimation.md §1
2. rotor ψ, Ω, Ω̇                  ``rotor.py``          estimation.md §2
3. lasers → β, ζ, θ               ``calibration.py``    calibration.md
4. prefilter                      ``prefilter.py``      estimation.md §3
5. accelerometer errors           ``accel_errors.py``   estimation.md §3
6. pseudo-measurements (eq. 2.11) ``measurements.py``   estimation.md §4
7. filter and smoother            ``kalman.py``         estimation.md §5
8. noise from the data            ``noise.py``          estimation.md §6
9. multi-blade coordinates        ``mbc.py``            estimation.md §7

**Chunks** (estimation.md §8). The flight is processed in time chunks, each with margins
either side. Pass A gathers the scale-factor evidence from every 60-s chunk (4 prefilter
settling lengths each side, about 3 s). Pass B runs the filter forwards over each whole
20-s chunk (2 s each side) from its first measurements, and the smoother backwards from
the chunk's end. The prefilter transients, the filter's initial error and the smoother's
start-up die out within the margins. The chunks are therefore
independent: they run in parallel processes (``workers.py``, estimation.md §8.1), the
results match a whole-flight pass, and memory is bounded by the chunk, not by the flight.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import calibration as cal_mod
from . import consistency as cons
from . import faults as faults_mod
from . import kalman, laser_motion, mbc, noise
from . import prefilter as pf_mod
from .accel_errors import (
    PLAUSIBLE_ABS_SCALE,
    AccelErrorEstimate,
    correction,
    fit_scale_and_bias,
)
from .accel_model import G_M_S2, BladeMotion
from .align import MAX_GAP_PERIODS, interp_gapped, nominal_period_ns, uniform_time_base
from .arrays import rows_finite
from .calibration import Calibration
from .config import AircraftConfig
from .errors import (
    AssumptionWarning,
    CalibrationError,
    ExtrapolationWarning,
    InputError,
    RascalWarning,
    SensorFaultWarning,
)
from .flightlog import schemas
from .flightlog.reader import Flight, TopicData
from .frames import blade_azimuth
from .measurements import (
    CHANNELS,
    derotated,
    hub_noise,
    predicted_readings,
    pseudo_measurements,
    pseudo_noise,
)
from .rotor import RotorState, RotorTrack, rotor_track
from .workers import fork_map, resolve_workers

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
log = logging.getLogger(__name__)

#: the offline prefilter's default corner, per rev, and order
OFFLINE_CUTOFF_PER_REV, OFFLINE_ORDER = 2.5, 16
#: measurement rows of a block: (pseudo α, pseudo α̈, laser α inside the hangar grid,
#: laser α extrapolated within the margin, with its larger R; est. 5.1, cal. 2)
H_BLOCK = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
#: the masks of H_BLOCK's rows: every sensor, the accelerometers alone, the lasers alone,
#: the accelerometers with extrapolated lasers
ROWS_ALL, ROWS_ACCEL, ROWS_LASER, ROWS_EXTRAP = ((True, True, True, False),
                                                 (True, True, False, False),
                                                 (False, False, True, False),
                                                 (True, True, False, True))
#: the time over which an extrapolated laser angle's error is one error, not many (its
#: correlation time), in rotor revolutions: it follows the blade's position in the
#: calibration's space, which changes at 1/rev (cal. 2, est. 5.1)
EXTRAP_CORRELATION_REVS = 0.5
#: the shortest likelihood window of the process-noise fit, s (est. 6.2)
Q_WINDOW_MIN_S = 10.0
#: log10 bounds of the jerk spectral density search, (rad/s³)²/Hz
Q_LOG10_BOUNDS = (0.0, 9.0)
AXES = ("flap", "lag")
#: per blade, what the laser samples were (outputs.md ``lasers``)
LASER_COUNTS = ("laser_samples", "laser_invalid", "laser_extrapolated", "laser_outside_envelope")
#: health codes of ``health.parquet`` (outputs.md)
HEALTH_OK, HEALTH_DEGRADED, HEALTH_FAILED = 0, 1, 2
HEALTH_NAMES = ("ok", "degraded", "failed")
#: blades whose innovations enter the process-noise likelihood (the best-measured ones)
ML_BLADES = 2
#: a run longer than this with no measurement at all is reported NaN, not extrapolated
MAX_BLIND_SAMPLES = 20
OUT_COLUMNS = ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot")
#: rows of scale-factor evidence kept per sensor for the report (evenly spaced)
EVIDENCE_SAMPLES = 4000
#: the stretch of the middle chunk on which the causal filter runs too (figure 4 and the
#: causal delay), s: about 26 rotor revolutions
FIGURE_S = 6.0
#: a chunk's margin, in prefilter settling times (the samples for its impulse response
#: to decay to 1e-4; est. 8): pass A's (its evidence sets every sample's scale factor),
#: and pass B's
MARGIN_SETTLES = 2
MARGIN_SETTLES_B = 2
#: what is assumed, with a warning, where a noise level or θ cannot be measured
#: (est. 6.1): the simulator's accelerometer noise, a laser angle's 1e-4 rad, 0.2 rad
ASSUMED_ACCEL_VAR_M2_S4 = 0.05**2
ASSUMED_LASER_VAR_RAD2 = (1e-4) ** 2
ASSUMED_THETA_RAD = 0.2
#: pass A's chunks, in pass B's chunk lengths
PASS_A_CHUNKS = 3
#: order of pass A's anti-alias filter before decimating the readings (Butterworth, zero
#: phase, at 0.4 of the decimated rate): flat to 2e-5 at 2.5/rev, and 6e-4 of the power
#: that folds onto the band
AA_ORDER = 4


@dataclass(frozen=True)
class ReduceOptions:
    """Options of a reduction (``rascal-reduce run``)."""

    mode: str = "offline"
    prefilter_order: int | None = None
    prefilter_cutoff_hz: float | None = None
    q_window_s: float | None = None  # default: 10 % of the flight, 10 to 30 s
    figure_blade: int = 1
    chunk_s: float = 20.0
    margin_s: float = 2.0
    baseline: bool = False  # also run the laser-only smoother (for accuracy tables)
    workers: int = 0  # processes for the chunks (workers.py); 0 = one per CPU


@dataclass(frozen=True)
class ChunkResult:
    """Estimates over one chunk's core rows of the time base.

    Attributes
    ----------
    start : int
        Index of the first row in the whole time base.
    t_ns : ndarray of int64, shape (m,)
    psi_rad, omega_rad_s : ndarray, shape (m,)
        Azimuth of blade 1 (unwrapped) and rotor speed.
    blades : dict of int to dict of str to ndarray
        Per blade, ``OUT_COLUMNS`` (best estimates), ``laser_status`` and
        ``accel_status`` (int8 health codes) and, with ``baseline``, ``laser_only_beta`` …
        (shape (m,) each).
    tpp : dict of str to ndarray
        ``mbc.tpp_from_blades`` columns.
    """

    start: int
    t_ns: NDArray[np.int64]
    psi_rad: Array
    omega_rad_s: Array
    blades: dict[int, dict[str, Array]]
    tpp: dict[str, Array]


@dataclass(frozen=True)
class Figure4:
    """Data of the seed paper's figure 4 for one blade: laser flap, causal filter, smoother."""

    blade: int
    t_ns: NDArray[np.int64]
    laser: Array
    causal: Array
    smooth: Array
    delay_ms: float
    omega_rad_s: float = 27.0


@dataclass(frozen=True)
class Reduction:
    """The result of :func:`reduce_flight`, apart from the chunked time histories.

    Attributes
    ----------
    n_samples, t_start_ns, t_end_ns : int
        The time base.
    accel_errors : dict of blade to dict of channel to AccelErrorEstimate
    sigma : dict of blade to dict of str to float
        Steady-state smoothed 1-σ with every measurement present (rad, rad/s, rad/s²).
    laser_counts : dict of blade to dict of str to int
    noise, prefilter, input_facts : dict
        For ``summary.json``.
    faults : list of dict
        ICD section-6 fault records.
    figure4 : Figure4 or None
    causal_delay_ms : float
        Median over blades of the causal filter's delay against the lasers.
    chunks : list of ChunkResult
        Present when the default (collecting) sink was used.
    """

    n_samples: int
    t_start_ns: int
    t_end_ns: int
    accel_errors: dict[int, dict[str, AccelErrorEstimate]]
    sigma: dict[int, dict[str, float]]
    laser_counts: dict[int, dict[str, int]]
    noise: dict[str, Any]
    faults: list[dict[str, Any]]
    input_facts: dict[str, Any]
    figure4: Figure4 | None
    causal_delay_ms: float
    prefilter: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    chunks: list[ChunkResult] = field(default_factory=list)
    health_s: dict[int, dict[str, dict[str, float]]] = field(default_factory=dict)
    #: per blade and channel, a sample of the scale-factor evidence: (t_ns, prefiltered
    #: reading, laser-predicted specific force), at most ``EVIDENCE_SAMPLES`` rows
    evidence: dict[int, dict[str, tuple[NDArray[np.int64], Array, Array]]] = field(
        default_factory=dict)
    #: per blade and channel, the windowed chi-square test of the two systems (est. 10)
    consistency: dict[int, dict[str, cons.WindowedTest]] = field(default_factory=dict)

    def column(self, name: str) -> Array:
        """A whole-flight column from the collected chunks: ``t_ns``, ``psi_rad``,
        ``omega_rad_s``, ``beta_2`` (blade columns as ``{name}_{k}``) or a tpp column."""
        parts = []
        for c in self.chunks:
            if name in ("t_ns", "psi_rad", "omega_rad_s"):
                parts.append(getattr(c, name))
            elif name in c.tpp:
                parts.append(c.tpp[name])
            else:
                base, k = name.rsplit("_", 1)
                parts.append(c.blades[int(k)][base])
        return np.concatenate(parts) if parts else np.empty(0)


# --------------------------------------------------------------------------- helpers


def _initial_state(z: Array, dt_s: float) -> Array:
    """x_{−1} from the first valid measurements: α from the laser (else pseudo), α̈ from the
    pseudo-measurement, α̇ from a line through the first 20 ms of α."""
    n = min(z.shape[0], max(int(0.02 / dt_s), 3))
    a = z[:n, 2] if np.isfinite(z[:n, 2]).sum() >= 3 else z[:n, 0]
    ok = np.isfinite(a)
    x0 = np.zeros(3)
    if ok.sum() >= 2:
        tt = np.arange(n)[ok] * dt_s
        slope, icpt = np.polyfit(tt, a[ok], 1)
        x0[:2] = icpt - slope * dt_s, slope
    acc = z[:n, 1]
    if np.isfinite(acc).any():
        x0[2] = float(np.nanmean(acc))
    return x0


def delay_ms(ref: Array, est: Array, dt_s: float, max_lag_s: float = 0.12) -> float:
    """Delay of ``est`` behind ``ref`` from the cross-correlation peak, with a parabolic
    sub-sample refinement (estimation.md §9). Positive: ``est`` lags."""
    ok = np.isfinite(ref) & np.isfinite(est)
    if ok.sum() < 1000:
        return float("nan")
    a = np.where(ok, ref - np.nanmean(ref[ok]), 0.0)
    b = np.where(ok, est - np.nanmean(est[ok]), 0.0)
    L = int(max_lag_s / dt_s)
    n = a.size
    lags = np.arange(-L, L + 1)
    c = np.array([np.dot(a[max(0, -int(k)):n - max(0, int(k))],
                         b[max(0, int(k)):n - max(0, -int(k))]) for k in lags])
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.size - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den != 0 else 0.0
    return float((lags[i] + frac) * dt_s * 1e3)


def hub_force_at(hub: TopicData | None, t: NDArray[np.int64], period_ns: float) -> Array:
    """The hub specific force in S axes at times ``t``, shape (n, 3) (faults.md, hub force).

    Aligned like every sensor (est. 1.1). Across a gap longer than the alignment bridges,
    it is assumed to change linearly between the samples either side, and held beyond
    the record's ends: those spans are :func:`hub_gaps`, reported as faults. Without the
    topic, or without any valid sample, the ICD's stationary vertical shaft
    ``(0, 0, 9.80665)`` m/s².
    """
    if hub is None:
        return np.tile([0.0, 0.0, G_M_S2], (t.size, 1))
    gap = MAX_GAP_PERIODS * period_ns
    w = _window(hub, int(t[0]), int(t[-1]), 2 * gap)
    src = np.column_stack([hub.fields[f][w] for f in ("fx", "fy", "fz")])
    h = interp_gapped(hub.t_ns[w], src, t, gap)
    bad = ~rows_finite(h)
    if bad.any():  # across a gap: the valid samples either side, of the whole record
        allv = np.column_stack([hub.fields[f] for f in ("fx", "fy", "fz")])
        ok_all = rows_finite(allv)
        if not ok_all.any():
            h[bad] = (0.0, 0.0, G_M_S2)
            return h
        tv = hub.t_ns[ok_all]
        tq = (t[bad] - tv[0]).astype(float)
        tvs = (tv - tv[0]).astype(float)
        for j in range(3):
            h[bad, j] = np.interp(tq, tvs, allv[ok_all, j])
    return h


def _hub_noise_var(ctx: _Context, hub: TopicData, period_ns: float
                   ) -> tuple[float, float, float]:
    """The hub force's white-noise variance per axis (est. 4.3a, 6.1), from its own record
    at its own times, per row of the time base: a slower topic's is multiplied by the
    ratio of the rates (its information per second is its own rate's). One that cannot be
    measured is assumed zero, with a warning."""
    ratio = max(1.0, ctx.fs_hz * period_ns * 1e-9)
    out = []
    for f in ("fx", "fy", "fz"):
        v = noise.noise_sigma(hub.fields[f], hub.t_ns) ** 2
        if not np.isfinite(v):
            _warn(ctx.warnings, AssumptionWarning,
                  f"{schemas.HUB_FORCE_TOPIC}: the noise floor of {f} could not be measured: "
                  "it is assumed noiseless in the accelerometers' measurement noise")
            v = 0.0
        out.append(v * ratio)
    return out[0], out[1], out[2]


def hub_gaps(hub: TopicData, t_lo_ns: int, t_hi_ns: int, period_ns: float
             ) -> list[tuple[int, int]]:
    """Spans of the time base ``[t_lo_ns, t_hi_ns]`` that :func:`hub_force_at` bridges by
    assumption: between valid samples more than the alignment's gap apart, and beyond
    the first and last valid samples by more than half of it."""
    gap = MAX_GAP_PERIODS * period_ns
    ok = rows_finite(np.column_stack([hub.fields[f] for f in ("fx", "fy", "fz")]))
    tv = hub.t_ns[ok]
    if tv.size == 0:
        return [(t_lo_ns, t_hi_ns)]
    spans = []
    if tv[0] - t_lo_ns > gap / 2:
        spans.append((t_lo_ns, int(tv[0])))
    d = np.diff(tv)
    for i in np.flatnonzero(d > gap):
        spans.append((int(tv[i]), int(tv[i + 1])))
    if t_hi_ns - tv[-1] > gap / 2:
        spans.append((int(tv[-1]), t_hi_ns))
    return [(max(a, t_lo_ns), min(b, t_hi_ns)) for a, b in spans if b > t_lo_ns and a < t_hi_ns]


def _warn(out: list[str], cls: type[RascalWarning], msg: str) -> None:
    """Issue ``msg`` as a ``cls`` warning and record it, with its class, for
    ``summary.json`` ``warnings`` (faults.md, "No silent fallbacks"). The parent process
    only: a worker returns what it found."""
    out.append(f"{cls.__name__}: {msg}")
    warnings.warn(msg, cls, stacklevel=3)


def blades_in_flight(flight: Flight) -> list[int]:
    """Blade numbers that have an accel or laser topic in the flight."""
    ks = {schemas.blade_of_topic(t) for t in flight.topics}
    return sorted(k for k in ks if k is not None)


def _window(td: TopicData, t_lo: int, t_hi: int, pad_ns: float) -> slice:
    """Rows of a topic within ``[t_lo − pad, t_hi + pad]``."""
    # integer keys: a float key would make searchsorted convert the whole column
    keys = np.array([t_lo - math.floor(pad_ns), t_hi + math.ceil(pad_ns)], np.int64)
    i0, i1 = np.searchsorted(td.t_ns, keys, side="left")
    return slice(int(i0), int(i1) + 1)


@dataclass(frozen=True)
class _Chunk:
    core: slice  # rows of the time base whose estimates this chunk delivers
    ext: slice  # rows it computes, margins included

    @property
    def lo(self) -> int:
        """Index of the core's first row within the extended rows."""
        return self.core.start - self.ext.start


#: how far the filter's initial error and the smoother's terminal error must decay
SETTLE_TOLERANCE = 1e-12
#: the margin next to lost sensors is at most this long, s
MAX_MARGIN_S = 30.0


def _settling_rows(ctx: _Context) -> int:
    """Rows for the slowest closed-loop mode of any measurement set to decay by
    ``SETTLE_TOLERANCE`` (estimation.md §8): the margin a chunk edge needs where sensors
    are lost. The filter (I − KH)F and the smoother C share their spectral radius."""
    rho = 0.0
    for k in ctx.R:
        for axis in AXES:
            F, Q = ctx.models[axis]
            for mask in (ROWS_ALL, ROWS_ACCEL, ROWS_LASER, ROWS_EXTRAP):
                sel = np.array(mask)
                if not np.isfinite(ctx.R[k][axis][np.ix_(sel, sel)]).all():
                    continue  # rows that never occur (no extrapolation error known)
                ss = kalman.gains(F, Q, H_BLOCK, ctx.R[k][axis], mask)
                rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(ss.A)))))
    if not 0.0 < rho < 1.0:
        return int(MAX_MARGIN_S * ctx.fs_hz)
    return min(int(np.ceil(np.log(SETTLE_TOLERANCE) / np.log(rho))), int(MAX_MARGIN_S * ctx.fs_hz))


def _pass_b_chunks(ctx: _Context, chunks: list[_Chunk], margin: int
                   ) -> tuple[list[_Chunk], int | None]:
    """Pass B's chunks: the same cores with ``margin`` rows each side, and a margin of
    :func:`_settling_rows` at an edge where a sensor is lost within the normal margin:
    the filter there settles at the rate of the remaining measurements, more slowly than
    with every sensor (estimation.md §8). Returns them and the long margin (``None``
    when no edge needed it: it is computed only then)."""
    n = ctx.t_ns.size
    out, lost = [], []
    for c in chunks:
        lo, hi = max(0, c.core.start - margin), min(n, c.core.stop + margin)
        out.append(_Chunk(c.core, slice(lo, hi)))
        lost.append((lo > 0 and ctx.sensors_lost(lo, c.core.start),
                     hi < n and ctx.sensors_lost(c.core.stop, hi)))
    if not any(a or b for a, b in lost):
        return out, None
    long_margin = _settling_rows(ctx)
    for i, (c, (lost_lo, lost_hi)) in enumerate(zip(out, lost, strict=True)):
        lo, hi = c.ext.start, c.ext.stop
        if lost_lo:
            lo = max(0, min(lo, c.core.start - long_margin))
        if lost_hi:
            hi = min(n, max(hi, c.core.stop + long_margin))
        out[i] = _Chunk(c.core, slice(lo, hi))
    return out, long_margin


def _chunks(n: int, length: int, margin: int) -> list[_Chunk]:
    starts = list(range(0, n, length))
    if len(starts) > 1 and n - starts[-1] < length // 4:  # no tiny last chunk
        starts.pop()
    out = []
    for i, a in enumerate(starts):
        b = starts[i + 1] if i + 1 < len(starts) else n
        out.append(_Chunk(slice(a, b), slice(max(0, a - margin), min(n, b + margin))))
    return out


def _check_topic(flight: Flight, cfg: AircraftConfig, cal: Calibration, period_ns: float,
                 topic: str, channels: tuple[str, ...]
                 ) -> tuple[dict[tuple[str, str], faults_mod.ChannelHealth],
                            dict[int, cal_mod.LaserAngles]]:
    """The fault detectors on ``channels`` of a blade topic (faults.py) and, for a
    laser topic (all three distances), the calibration applied to its whole record
    without the faulted samples (cal. 1). Returns them, for :attr:`_Context.health` and
    :attr:`_Context.lasers`."""
    k = schemas.blade_of_topic(topic)
    assert k is not None
    td = flight.topics[topic]
    laser = topic.endswith("/laser")
    health = {}
    for ch in channels:
        kw: dict[str, Any] = ({"lo": cfg.lasers.laser_min_m, "hi": cfg.lasers.laser_max_m}
                              if laser else {"range_abs": cfg.accel_for(k).range_m_s2})
        health[(topic, ch)] = faults_mod.channel_health(
            k, "laser" if laser else "accel", ch, td.t_ns, td.fields[ch], period_ns, **kw)
    if not laser:
        return health, {}
    # a faulted distance invalidates the sample: the angles need all three
    d = np.column_stack([np.where(health[(topic, f)].exclude, np.nan, td.fields[f])
                         for f in ("d1", "d2", "d3")])
    return health, {k: cal_mod.apply_calibration(
        cal.blades[k], d, cfg.lasers.laser_min_m, cfg.lasers.laser_max_m)}


# --------------------------------------------------------------------------- the context


@dataclass
class _Context:
    """What every chunk of one reduction needs (mutable only while setting up)."""

    flight: Flight
    cfg: AircraftConfig
    cal: Calibration
    opts: ReduceOptions
    t_ns: NDArray[np.int64]
    dt_s: float
    fs_hz: float
    rev_hz: float
    track: RotorTrack
    pf_off: pf_mod.Prefilter
    pf_causal: pf_mod.Prefilter
    hub: TopicData | None
    faults: list[dict[str, Any]]
    warnings: list[str]
    errs: dict[int, dict[str, AccelErrorEstimate]] = field(default_factory=dict)
    noise_var: dict[int, dict[str, float]] = field(default_factory=dict)
    laser_var: dict[int, dict[str, float]] = field(default_factory=dict)
    R: dict[int, dict[str, Array]] = field(default_factory=dict)
    models: dict[str, tuple[Array, Array]] = field(default_factory=dict)
    periods: dict[str, float] = field(default_factory=dict)
    lasers: dict[int, Any] = field(default_factory=dict)
    health: dict[tuple[str, str], faults_mod.ChannelHealth] = field(default_factory=dict)
    offsets: dict[tuple[int, int], float] = field(default_factory=dict)
    rebuild_sigma: dict[tuple[int, int], float] = field(default_factory=dict)
    evidence: dict[int, dict[str, tuple[NDArray[np.int64], Array, Array]]] = field(
        default_factory=dict)
    consistency: dict[int, dict[str, cons.WindowedTest]] = field(default_factory=dict)
    health_s: dict[int, dict[str, dict[str, float]]] = field(default_factory=dict)
    #: spans without a hub specific force, bridged by assumption (faults.md)
    hub_gaps: list[tuple[int, int]] = field(default_factory=list)
    #: the hub force's white-noise variances per row of the time base (est. 4.3a)
    hub_var: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the output rows where they are not the grid (est. 1.2)
    t_out: NDArray[np.int64] | None = None

    def sensors_lost(self, a: int, b: int) -> bool:
        """Whether any blade loses a laser sample, or an accelerometer channel a sample,
        between rows ``a`` and ``b`` of the time base (a fault, a gap, or no topic)."""
        t0, t1 = int(self.t_ns[a]), int(self.t_ns[min(b, self.t_ns.size) - 1])
        for k in range(1, self.cfg.n_blades + 1):
            for topic in (schemas.laser_topic(k), schemas.accel_topic(k)):
                td = self.flight.topics.get(topic)
                if td is None:
                    return True
                w = _window(td, t0, t1, 0.0)
                if td.t_ns[w].size < 2 or np.diff(td.t_ns[w]).max() > \
                        MAX_GAP_PERIODS * self.period(topic):
                    return True
                if topic == schemas.laser_topic(k):
                    if not np.isfinite(self.lasers[k].beta[w]).all():
                        return True
                elif any(self.health[(topic, c)].exclude[w].any() for c in CHANNELS):
                    return True
        return False

    def clean(self, topic: str, ch: str, rows: slice = slice(None)) -> Array:
        """A channel's samples with every faulted sample set NaN (excluded)."""
        x = self.flight.topics[topic].fields[ch][rows]
        h = self.health.get((topic, ch))
        return x if h is None else np.where(h.exclude[rows], np.nan, x)

    def period(self, topic: str) -> float:
        """Nominal sample period of a topic, ns (computed once)."""
        if topic not in self.periods:
            self.periods[topic] = nominal_period_ns(self.flight.topics[topic].t_ns)
        return self.periods[topic]

    def laser_angles(self, k: int) -> cal_mod.LaserAngles:
        """Blade k's calibrated laser record (from :func:`_check_topic`)."""
        return self.lasers[k]

    def shared(self, ch: _Chunk, sub: slice = slice(None)
               ) -> tuple[NDArray[np.int64], RotorState, Array]:
        """Time base, rotor state and hub specific force over a chunk's extended rows
        (every row, or the rows ``sub`` of them)."""
        t = self.t_ns[ch.ext][sub]
        rot = self.track.at(t)
        return t, rot, hub_force_at(self.hub, t, self.period(schemas.HUB_FORCE_TOPIC)
                                    if self.hub is not None else 0.0)

    def blade_inputs(self, k: int, ch: _Chunk, t: NDArray[np.int64], rot: RotorState,
                     count: bool, prior: bool = True, raw: bool = True) -> dict[str, Any]:
        """Laser angles, laser-derived motion and raw accelerometers of blade k on a chunk
        (without ``prior``, no motion; without ``raw``, no readings: the caller adds them
        when it needs them, :meth:`accelerometers` and :meth:`with_prior`)."""
        n = t.size
        psi_k = blade_azimuth(rot.psi_rad, k, self.cfg.n_blades)
        counts = dict.fromkeys(LASER_COUNTS, 0)
        win = self.laser_window(k, t)
        if win is not None:
            laser_t, laser_ang, w, per = win
            la_all = self.laser_angles(k)
            gap = MAX_GAP_PERIODS * per
            ang = interp_gapped(laser_t, laser_ang, t, gap)
            # beyond the grid (cal. 2): within the margin (the grid's samples included, so
            # that a time between a sample inside and one beyond has a value), and every
            # valid sample with how far beyond it lies
            ext = la_all.extrapolated[w]
            in_margin = la_all.in_margin[w]
            excess = la_all.excess[w]
            if not (excess > 0).any():  # all inside the grid (or invalid): nothing beyond
                ang_margin = np.full((n, 3), np.nan)
                ang_any = np.column_stack([ang, np.where(rows_finite(ang), 0.0, np.nan)])
            else:
                with np.errstate(invalid="ignore"):
                    usable = excess <= 1
                ang_margin = interp_gapped(laser_t, np.where(usable[:, None], ext, np.nan), t,
                                           gap)
                ang_any = interp_gapped(laser_t, np.column_stack([ext, excess]), t, gap)
            if count:  # each laser sample is counted by the chunk whose core holds it
                t0 = self.t_ns[ch.core.start]
                t1 = self.t_ns[ch.core.stop - 1] if ch.core.stop < self.t_ns.size else np.inf
                first = ch.core.start == 0
                inside = ((laser_t >= t0) | first) & ((laser_t < t1) if np.isfinite(t1)
                                                      else True)
                counts = {"laser_samples": int(inside.sum()),
                          "laser_invalid": int((la_all.invalid[w] & inside).sum()),
                          "laser_extrapolated": int((in_margin & inside).sum()),
                          "laser_outside_envelope": int((la_all.outside_envelope[w]
                                                         & inside).sum())}
        else:
            ang = ang_margin = np.full((n, 3), np.nan)
            ang_any = np.full((n, 4), np.nan)
        # a sample inside the grid is not also an extrapolated one
        ang_margin[rows_finite(ang)] = np.nan
        inp = {"ang": ang, "ang_margin": ang_margin, "ang_any": ang_any[:, :3],
               "excess": np.maximum(ang_any[:, 3], 0.0), "counts": counts, "psi_k": psi_k,
               "rot": rot}
        if raw:
            inp["raw"] = self.accelerometers(k, t)
        if prior:
            self.with_prior(inp, ang)
        return inp

    def laser_window(self, k: int, t: NDArray[np.int64]
                     ) -> tuple[NDArray[np.int64], Array, slice, float] | None:
        """Blade k's laser samples around times ``t``: their times, angles (n, 3), rows and
        nominal period (ns); ``None`` without a laser topic."""
        lt = schemas.laser_topic(k)
        if lt not in self.flight.topics:
            return None
        td = self.flight.topics[lt]
        per = self.period(lt)
        w = _window(td, int(t[0]), int(t[-1]), 2 * MAX_GAP_PERIODS * per)
        la = self.laser_angles(k)
        return td.t_ns[w], np.column_stack([la.beta[w], la.zeta[w], la.theta[w]]), w, per

    def with_prior(self, inp: dict[str, Any], ang_prior: Array) -> None:
        """The laser-derived motion x̂ (smoothed angles and their rates) from ``ang_prior``."""
        inp["prior"] = laser_motion.motion_on_grid(ang_prior, self.dt_s, inp["rot"],
                                                   inp["psi_k"], self.rev_hz)

    def sparse_motion(self, k: int, t: NDArray[np.int64], rot: RotorState) -> BladeMotion:
        """Laser-derived motion of blade k at sparse times ``t`` (pass A).

        The motion is computed on a uniform grid at the laser's own rate, from the
        samples at their true times (:func:`.laser_motion.motion_at`), then interpolated:
        cheaper than :meth:`blade_inputs` when ``t`` is much sparser than the
        accelerometer rate.
        """
        psi_k = blade_azimuth(rot.psi_rad, k, self.cfg.n_blades)
        win = self.laser_window(k, t)
        if win is None:
            tl, ang, per = np.empty(0, np.int64), np.empty((0, 3)), 1.0
        else:
            tl, ang, _, per = win
        return laser_motion.motion_at(tl, ang, per, MAX_GAP_PERIODS * per, t, rot, psi_k,
                                      self.rev_hz)

    def accelerometers(self, k: int, t: NDArray[np.int64]) -> dict[str, Array]:
        """Blade k's raw readings at times ``t`` (§1); a saturated reading is NaN."""
        at = schemas.accel_topic(k)
        if at not in self.flight.topics:
            return {c: np.full(t.size, np.nan) for c in CHANNELS}
        td = self.flight.topics[at]
        per = self.period(at)
        w = _window(td, int(t[0]), int(t[-1]), 2 * MAX_GAP_PERIODS * per)
        src = np.column_stack([self.clean(at, c, w) for c in CHANNELS])
        gap = MAX_GAP_PERIODS * per
        if np.isnan(src).any():  # the channels fail independently: align each on its own
            vals = np.column_stack([interp_gapped(td.t_ns[w], src[:, j], t, gap)
                                    for j in range(src.shape[1])])
        else:
            vals = interp_gapped(td.t_ns[w], src, t, gap)
        lim = 0.98 * self.cfg.accel_for(k).range_m_s2
        return {c: np.where(np.abs(vals[:, j]) >= lim, np.nan, vals[:, j])
                for j, c in enumerate(CHANNELS)}

    def blocks(self, k: int, inp: dict[str, Any], h: Array, pf: pf_mod.Prefilter
               ) -> dict[str, Array]:
        """Measurements ``[pseudo α, pseudo α̈, laser α, extrapolated laser α]`` of both axes
        (est. 4, eq. 2.11; cal. 2)."""
        geo = self.cfg.accel_for(k)
        e = self.cfg.rotor.hinge_offset_m
        corr = {c: correction(self.errs[k][c]) for c in CHANNELS}
        # (reading − b)/k, est. 3.3; NaN for an excluded channel
        corrected = {c: (inp["raw"][c] - corr[c].bias_m_s2) / corr[c].scale_factor
                     for c in CHANNELS}
        PQ = derotated(corrected, inp["prior"], geo, e, h)
        pm = pseudo_measurements(PQ, inp["prior"], geo, e, pf)
        ang, ext = inp["ang"], inp["ang_margin"]
        if pf.mode == "causal":  # keep the sensors time-aligned: the lasers pass it too
            ang, ext = pf_mod.apply(pf, ang[:, :2]), pf_mod.apply(pf, ext[:, :2])
        return {"flap": np.column_stack([pm.z_flap, ang[:, 0], ext[:, 0]]),
                "lag": np.column_stack([pm.z_lag, ang[:, 1], ext[:, 1]])}


# --------------------------------------------------------------------------- pipeline


def reduce_flight(flight: Flight, cfg: AircraftConfig, cal: Calibration,
                  opts: ReduceOptions = ReduceOptions(),
                  sink: Callable[[ChunkResult], None] | None = None) -> Reduction:
    """Reduce one flight (the stages above).

    Parameters
    ----------
    sink : callable, optional
        Receives each :class:`ChunkResult` in time order. By default the chunks are
        collected into ``Reduction.chunks``.

    Raises
    ------
    InputError
        ``/rotor/azimuth`` missing; more blades in the flight than in the configuration;
        no accelerometer topic at all.
    CalibrationError
        The calibration lacks one of the configuration's blades.
    """
    N = cfg.n_blades
    faults: list[dict[str, Any]] = []
    warnings_out: list[str] = []
    if schemas.AZIMUTH_TOPIC not in flight.topics:
        raise InputError(f"{flight.path}: topic {schemas.AZIMUTH_TOPIC} is missing; the "
                         "reduction needs the rotor azimuth")
    present = blades_in_flight(flight)
    if present and max(present) > N:
        raise InputError(f"{flight.path}: the flight has {max(present)} blades but the "
                         f"configuration {cfg.source} has {N}")
    missing_cal = [k for k in range(1, N + 1) if k not in cal.blades]
    if missing_cal:
        raise CalibrationError(f"{cal.source}: calibration has no blade {missing_cal[0]}, but "
                               f"the aircraft configuration has {N} blades")
    accel_topics = [schemas.accel_topic(k) for k in range(1, N + 1)
                    if schemas.accel_topic(k) in flight.topics]
    if not accel_topics:
        raise InputError(f"{flight.path}: no /blade/k/accel topic; nothing to reduce")
    if opts.mode not in pf_mod.MODES:
        raise InputError(f"--mode must be offline or causal, got {opts.mode!r}")
    if not 1 <= opts.figure_blade <= N:
        raise InputError(f"--blade {opts.figure_blade} is not a blade of this rotor (1..{N})")
    for k in range(1, N + 1):
        for topic, sensor in ((schemas.laser_topic(k), "laser"), (schemas.accel_topic(k), "accel")):
            if topic not in flight.topics:
                msg = f"blade {k}: topic {topic} is missing; its {sensor} measurements are absent"
                if sensor == "laser" and N >= 4:
                    msg += ("; its angles are rebuilt from the other blades' multi-blade fit, "
                            "with an assumed track offset of 0 (estimation.md §4.5)")
                _warn(warnings_out, AssumptionWarning if sensor == "laser" else SensorFaultWarning,
                      msg)
                faults.append({"blade": k, "sensor": sensor, "channel": "*",
                               "start_ns": 0, "end_ns": 0, "kind": "missing_topic"})

    # 1–2. time base and rotor ----------------------------------------------------------
    az = flight.topics[schemas.AZIMUTH_TOPIC]
    # once: each is a median over the whole record
    periods = {topic: nominal_period_ns(td.t_ns) for topic, td in flight.topics.items()}
    t_ns = uniform_time_base([flight.topics[t].t_ns for t in accel_topics],
                             int(az.t_ns[0]), int(az.t_ns[-1]),
                             [periods[t] for t in accel_topics])
    n = t_ns.size
    dt_s = float(np.median(np.diff(t_ns))) * 1e-9
    # the output rows: the accelerometers' own clock (est. 1.2)
    t_out = output_time_base(flight, accel_topics, t_ns, dt_s * 1e9)
    t_rows = t_ns if t_out is None else t_out
    for f in faults:
        f["start_ns"], f["end_ns"] = int(t_rows[0]), int(t_rows[-1])
    fs_hz = 1.0 / dt_s
    az_gap_s = 10 * MAX_GAP_PERIODS * periods[schemas.AZIMUTH_TOPIC] * 1e-9
    workers = resolve_workers(opts.workers)
    # 0. sensor faults per channel, excluded from everything that follows; the lasers'
    # calibration (which needs its channels' faults) in the same task; and (2.) the
    # rotor track. Tasks, the longest first: the rotor track, each laser topic whole
    # (its three channels, then its calibration), each accelerometer channel
    t_faults = time.perf_counter()
    tasks: list[tuple[str, tuple[str, ...]]] = [
        (t, ("d1", "d2", "d3")) for t in sorted(flight.topics)
        if schemas.blade_of_topic(t) is not None and t.endswith("/laser")]
    tasks += [(t, (c,)) for t in sorted(flight.topics) if schemas.blade_of_topic(t) is not None
              and not t.endswith("/laser") for c in CHANNELS]

    def stage0(i: int) -> Any:
        if i == 0:
            return rotor_track(az.t_ns, az.fields["psi"], int(t_ns[0]),
                               max_gap_s=max(0.05, az_gap_s))
        topic, channels = tasks[i - 1]
        return _check_topic(flight, cfg, cal, periods[topic], topic, channels)

    health: dict[tuple[str, str], faults_mod.ChannelHealth] = {}
    lasers: dict[int, cal_mod.LaserAngles] = {}
    results = fork_map(stage0, len(tasks) + 1, workers)
    track: RotorTrack = next(results)
    for h_i, l_i in results:
        health.update(h_i)
        lasers.update(l_i)
    rev_hz = track.omega_bar / (2 * np.pi)

    # 4. prefilters ------------------------------------------------------------------------
    def pick(mode: str, value, default):
        return value if (value and opts.mode == mode) else default

    pf_off = pf_mod.design("offline", fs_hz, pick("offline", opts.prefilter_order, OFFLINE_ORDER),
                           pick("offline", opts.prefilter_cutoff_hz,
                                OFFLINE_CUTOFF_PER_REV * rev_hz))
    pf_causal = pf_mod.design("causal", fs_hz,
                              pick("causal", opts.prefilter_order, pf_mod.PAPER_ORDER),
                              pick("causal", opts.prefilter_cutoff_hz, pf_mod.PAPER_CUTOFF_HZ))
    hub = flight.topics.get(schemas.HUB_FORCE_TOPIC)
    ctx = _Context(flight, cfg, cal, opts, t_ns, dt_s, fs_hz, rev_hz, track, pf_off, pf_causal,
                   hub, faults, warnings_out)
    if hub is None:
        _warn(warnings_out, AssumptionWarning,
              f"{flight.path}: no {schemas.HUB_FORCE_TOPIC} topic: a stationary, vertical shaft "
              "(hub specific force (0, 0, 9.80665) m/s², ICD section 2) is assumed throughout")
    else:
        ctx.hub_gaps = hub_gaps(hub, int(t_ns[0]), int(t_ns[-1]), periods[schemas.HUB_FORCE_TOPIC])
        for a, b in ctx.hub_gaps:
            for k in range(1, N + 1):
                faults.append({"blade": k, "sensor": "accel", "channel": "hub_force",
                               "start_ns": a, "end_ns": b, "kind": "dropout"})
        if ctx.hub_gaps:
            lost_s = sum(b - a for a, b in ctx.hub_gaps) * 1e-9
            _warn(warnings_out, AssumptionWarning,
                  f"{schemas.HUB_FORCE_TOPIC}: {len(ctx.hub_gaps)} gap(s), {lost_s:.3g} s in all, "
                  "longer than the alignment bridges: the hub specific force is assumed to "
                  "change linearly across each (held beyond the record's ends); every blade's "
                  "accelerometers are degraded there (faults.md)")
        ctx.hub_var = _hub_noise_var(ctx, hub, periods[schemas.HUB_FORCE_TOPIC])
    ctx.health.update(health)
    ctx.lasers.update(lasers)
    ctx.periods.update(periods)  # before the workers inherit the context
    ctx.t_out = t_out
    margin = max(int(opts.margin_s * fs_hz), MARGIN_SETTLES * pf_off.settle_samples)
    margin_b = max(int(opts.margin_s * fs_hz), MARGIN_SETTLES_B * pf_off.settle_samples)
    chunks = _chunks(n, max(int(opts.chunk_s * fs_hz), 4 * margin), margin)
    mid = next(i for i, c in enumerate(chunks) if c.core.start <= n // 2 < c.core.stop)
    duration_s = n * dt_s
    # at least 10 s: on shorter windows the likelihood's q scatters (a 20-s flight's 3 s
    # gave twice the flap q of its 10 s, and 0.0032 rad/s of β̇ against 0.0026)
    q_win = opts.q_window_s or float(np.clip(0.1 * duration_s, Q_WINDOW_MIN_S, 30.0))
    # the noise window: 10 % of the flight, 6 to 60 s, so its cost grows with the flight.
    # It needs no margins: the likelihood window sits in its middle, at least two
    # prefilter settling lengths from either end
    edge_s = 2 * pf_off.settle_samples / fs_hz
    nw = min(n, int(max(q_win + 2 * edge_s, float(np.clip(0.1 * duration_s, 6.0, 60.0)))
                    * fs_hz))
    a0 = (n - nw) // 2
    noise_chunk = _Chunk(slice(a0, a0 + nw), slice(a0, a0 + nw))
    log.debug("fault detection %.2f s", time.perf_counter() - t_faults)
    for h in ctx.health.values():
        faults.extend(f.to_dict() for f in h.faults)
    faults.sort(key=lambda f: (f["start_ns"], f["blade"], f["sensor"], f["channel"]))
    tic = time.perf_counter()
    # pass A holds its chunks at about 100 Hz: longer ones cost no memory, and fewer
    # margins less time
    chunks_a = _chunks(n, PASS_A_CHUNKS * max(int(opts.chunk_s * fs_hz), 4 * margin), margin)
    evidence = _pass_a(ctx, chunks_a, noise_chunk, workers)
    tac = time.perf_counter()
    windows = _fit_blades(ctx, evidence, noise_chunk, q_win, workers)
    del evidence
    _check_corrections(ctx)
    # after the consistency test: the lasers it excludes are lost too
    ctx.offsets, ctx.rebuild_sigma = _track_offsets(ctx)
    q, q_evals = _fit_process_noise(ctx, windows)
    for ax in AXES:
        if q_evals[ax] == 0:
            _warn(warnings_out, AssumptionWarning,
                  f"no {ax} measurements in the likelihood window: the {ax} process noise "
                  f"could not be fitted, 10^{q[ax]:g} (rad/s³)²/Hz assumed")
    del windows
    toc = time.perf_counter()
    ctx.models = {a: kalman.jerk_model(dt_s, 10.0 ** q[a]) for a in AXES}
    collected: list[ChunkResult] = []
    out = sink if sink is not None else collected.append
    chunks_b, long_margin = _pass_b_chunks(ctx, chunks, margin_b)
    fig4, delays, counts = _pass_b(ctx, chunks_b, mid, workers, out)
    log.debug("pass A %.2f s, fits %.2f s, pass B %.2f s (%d workers)", tac - tic,
              toc - tac, time.perf_counter() - toc, workers)
    sigma = {}
    for k in range(1, N + 1):
        sig = {}
        for axis, name in (("flap", "beta"), ("lag", "zeta")):
            F, Q = ctx.models[axis]
            # with every measurement, and with the accelerometers alone (lasers lost): the
            # degradation of a blade whose lasers fail (estimation.md §4.5)
            for suffix, mask in (("", ROWS_ALL), ("_accel_only", ROWS_ACCEL)):
                ss = kalman.gains(F, Q, H_BLOCK, ctx.R[k][axis], mask)
                s = np.sqrt(np.diag(ss.P_smooth))
                sig.update({f"{name}_rad{suffix}": float(s[0]),
                            f"{name}_dot_rad_s{suffix}": float(s[1]),
                            f"{name}_ddot_rad_s2{suffix}": float(s[2])})
        # θ: the lasers' own, through its 3.5/rev smoothing; where the lasers are lost, the
        # scatter of the other blades' multi-blade fit about this blade (estimation.md §4.5)
        v = ctx.laser_var.get(k, {}).get("theta", np.nan)
        if schemas.laser_topic(k) in flight.topics and np.isfinite(v):
            sig["theta_rad"] = float(np.sqrt(v * laser_motion.smoothing_gain(
                1e9 / ctx.period(schemas.laser_topic(k)),
                laser_motion.THETA_SMOOTH_PER_REV * ctx.rev_hz)))
        if (k, 2) in ctx.rebuild_sigma:
            sig["theta_rad_rebuilt"] = ctx.rebuild_sigma[(k, 2)]
        sigma[k] = sig
    for k, c in counts.items():
        if c["laser_extrapolated"]:
            msg = (f"blade {k}: {c['laser_extrapolated']} laser samples beyond the hangar grid "
                   "were extrapolated within the calibration's margin (flagged degraded, their "
                   "error the extrapolation test's; calibration.md, cal. 2)")
            _warn(warnings_out, ExtrapolationWarning, msg)
        if c["laser_outside_envelope"]:
            msg = (f"blade {k}: {c['laser_outside_envelope']} laser samples beyond the "
                   "calibration's extrapolation margin: flap and lag from the accelerometers "
                   "there, feathering from the best other source (estimation.md §4.5)")
            _warn(warnings_out, ExtrapolationWarning, msg)
    noise_doc = {
        "method": "measurement noise: white floor of each signal's PSD above the rotor "
                  "harmonics (estimation.md §6.1); process noise: jerk spectral density by "
                  "maximum innovation likelihood of the steady-state filter over a "
                  f"{q_win:g} s window (§6.2)",
        "process_jerk_psd": {a: 10.0 ** q[a] for a in q},
        "likelihood_evaluations": q_evals,
        "accel_var_m2_s4": {str(k): v for k, v in ctx.noise_var.items()},
        "laser_var_rad2": {str(k): v for k, v in ctx.laser_var.items()},
        "R": {str(k): {a: r.tolist() for a, r in ctx.R[k].items()} for k in ctx.R},
    }
    prefilter_doc = {
        "mode": opts.mode,
        "offline": {"order": pf_off.order, "cutoff_hz": pf_off.cutoff_hz, "zero_phase": True},
        "causal": {"order": pf_causal.order, "cutoff_hz": pf_causal.cutoff_hz,
                   "group_delay_ms": pf_causal.group_delay_s * 1e3},
        "hub_force": schemas.HUB_FORCE_TOPIC if hub is not None
        else "ICD default (0, 0, 9.80665)",
        "chunk_s": opts.chunk_s, "margin_s": margin * dt_s, "margin_s_pass_b": margin_b * dt_s,
        # null: no chunk edge had a lost sensor
        "margin_s_next_to_lost_sensors": None if long_margin is None
        else max(margin_b, long_margin) * dt_s,
    }
    return Reduction(t_rows.size, int(t_rows[0]), int(t_rows[-1]), ctx.errs, sigma, counts,
                     noise_doc,
                     faults, _input_facts(flight, t_rows, periods), fig4,
                     float(np.nanmedian(delays)) if np.isfinite(delays).any() else float("nan"),
                     prefilter_doc, warnings_out, collected, ctx.health_s, ctx.evidence,
                     ctx.consistency)


def _input_facts(flight: Flight, t_ns: NDArray[np.int64], periods: dict[str, float]
                 ) -> dict[str, Any]:
    rates = {topic: 1e9 / periods[topic] for topic, td in flight.topics.items()
             if td.n_samples > 1}
    return {
        "file": str(flight.path),
        "file_bytes": flight.file_bytes,
        "metadata": dict(flight.metadata),
        "start_ns": int(t_ns[0]),
        "end_ns": int(t_ns[-1]),
        "duration_s": float((t_ns[-1] - t_ns[0]) * 1e-9),
        "rates_hz": rates,
        "truncated": bool(flight.truncated),
        "recovered_until_ns": flight.recovered_until_ns,
        "lost_spans_ns": [list(s) for s in flight.lost_spans_ns],
        "ignored_topics": list(flight.ignored_topics),
        "problems": list(flight.problems),
    }


# --------------------------------------------------------------------------- pass A


def _pass_a(ctx: _Context, chunks: list[_Chunk], noise_chunk: _Chunk, workers: int
            ) -> _Evidence:
    """Scale factors and biases (est. 3.3) from every chunk; noise levels (est. 6.1) from
    the inputs of a window at the middle of the flight, the same whatever the chunking.

    Tasks: one per chunk (its scale-factor evidence) and one per blade (its inputs on the
    noise window and their noise floors).
    """
    N = ctx.cfg.n_blades
    e = ctx.cfg.rotor.hinge_offset_m
    # The comparison runs at about 100 Hz: every D-th sample of the readings and of the
    # laser-derived motion. The readings hold vibration well above 50 Hz (higher modes,
    # hub vibration), so they are first low-passed at full rate (zero phase, flat to 1e-7
    # in the prefilter's band) and only then decimated; the laser-derived motion is
    # smoothed at 30 Hz and is sampled directly. Both sides then get the same prefilter,
    # designed for the lower rate (est. 3.3).
    D = max(1, int(ctx.fs_hz // 100))
    pf_a = pf_mod.design("offline", ctx.fs_hz / D, ctx.pf_off.order, ctx.pf_off.cutoff_hz)
    aa = pf_mod.design("offline", ctx.fs_hz, AA_ORDER, 0.4 * ctx.fs_hz / D) if D > 1 else None

    def evidence(ch: _Chunk) -> tuple[NDArray[np.int64],
                                      dict[int, dict[str, tuple[Array, Array]]]]:
        sub = slice((-ch.ext.start) % D, None, D)  # rows on the global grid of every D-th
        t, rot, h = ctx.shared(ch, sub)
        t_full = ctx.t_ns[ch.ext]
        hub_assumed = cons.in_intervals(t, ctx.hub_gaps)
        rows = np.arange(ch.ext.start, ch.ext.stop)[sub]
        keep = (rows >= ch.core.start) & (rows < ch.core.stop)
        out = {}
        for k in range(1, N + 1):
            prior = ctx.sparse_motion(k, t, rot)
            raw = ctx.accelerometers(k, t_full)
            if aa is not None:
                raw = {c: pf_mod.apply(aa, v)[sub] for c, v in raw.items()}
            pred = predicted_readings(prior, ctx.cfg.accel_for(k), e, h)
            if hub_assumed.any():  # no evidence where the hub force is assumed (faults.md)
                pred = {c: np.where(hub_assumed, np.nan, v) for c, v in pred.items()}
            out[k] = {c: (pf_mod.apply(pf_a, raw[c])[keep],
                          pf_mod.apply(pf_a, pred[c])[keep]) for c in CHANNELS}
        return t[keep], out

    def levels(k: int) -> tuple[dict[str, Any], dict[str, float], dict[str, float]]:
        t_n, rot_n, _ = ctx.shared(noise_chunk)
        inp = ctx.blade_inputs(k, noise_chunk, t_n, rot_n, count=False)
        # below 0.3 fs: scattered samples aligned onto the time base lose some of their
        # white noise to the interpolation near the Nyquist rate (est. 1.1, 6.1)
        raw_var = {c: noise.white_noise_variance(inp["raw"][c], ctx.fs_hz, 7 * ctx.rev_hz,
                                                 0.3 * ctx.fs_hz) for c in CHANNELS}
        # the lasers' floors from their own record at their own times, the whole of it
        # (at most 2^17 samples), so that lasers lost over the noise window still get
        # theirs
        lv = {}
        if k in ctx.lasers:
            lt = ctx.flight.topics[schemas.laser_topic(k)].t_ns
            for name in ("beta", "zeta", "theta"):
                lv[name] = noise.noise_sigma(getattr(ctx.lasers[k], name), lt) ** 2
        return inp, raw_var, lv

    def task(i: int) -> Any:
        if i < len(chunks):
            return evidence(chunks[i])
        return levels(i - len(chunks) + 1)

    ys: dict[int, dict[str, list[Array]]] = {k: {c: [] for c in CHANNELS} for k in range(1, N + 1)}
    fs: dict[int, dict[str, list[Array]]] = {k: {c: [] for c in CHANNELS} for k in range(1, N + 1)}
    raw_var: dict[int, dict[str, float]] = {}
    noise_inputs: dict[int, dict[str, Any]] = {}
    times: list[NDArray[np.int64]] = []
    for i, res in enumerate(fork_map(task, len(chunks) + N, workers)):
        if i < len(chunks):
            times.append(res[0])
            for k, per in res[1].items():
                for c, (y, f) in per.items():
                    ys[k][c].append(y)
                    fs[k][c].append(f)
        else:
            k = i - len(chunks) + 1
            noise_inputs[k], raw_var[k], ctx.laser_var[k] = res
    return _Evidence(np.concatenate(times),
                     {k: {c: np.concatenate(ys[k][c]) for c in CHANNELS} for k in ys},
                     {k: {c: np.concatenate(fs[k][c]) for c in CHANNELS} for k in fs},
                     raw_var, noise_inputs)


@dataclass(frozen=True)
class _Evidence:
    """Pass A's findings, per blade: readings ``y`` and laser-predicted specific forces
    ``f`` per channel at times ``t_ns`` (about 100 Hz, faults excluded), the readings'
    white-noise variances, and the inputs over the noise window."""

    t_ns: NDArray[np.int64]
    y: dict[int, dict[str, Array]]
    f: dict[int, dict[str, Array]]
    raw_var: dict[int, dict[str, float]]
    noise_inputs: dict[int, dict[str, Any]]


def _fit_blades(ctx: _Context, ev: _Evidence, noise_chunk: _Chunk, window_s: float,
                workers: int) -> dict[str, list[tuple[Array, Array]]]:
    """Per blade, in parallel: the scale factors and biases of its accelerometers (est.
    3.1), their noise after correction, its measurement noise R (est. 4.3, from the
    noise floors and the noise window's median θ and Ω) and its measurements over the
    likelihood window (the middle ``window_s`` of the noise chunk).

    Sets ``ctx.errs``, ``ctx.noise_var`` and ``ctx.R``; returns the windows and R per axis.
    """
    N = ctx.cfg.n_blades
    e = ctx.cfg.rotor.hinge_offset_m
    ch = noise_chunk
    _, rot, h = ctx.shared(ch)
    w = min(ch.core.stop - ch.core.start, int(window_s * ctx.fs_hz))
    a0 = ch.lo + (ch.core.stop - ch.core.start - w) // 2
    win = slice(a0, a0 + w)

    # the consistency windows stay clear of the flight's ends, where the evidence carries
    # the prefilter's edge transient
    edge_ns = int(2 * ctx.pf_off.settle_samples * ctx.dt_s * 1e9)
    starts = cons.window_starts(int(ctx.t_ns[0]) + edge_ns, int(ctx.t_ns[-1]) - edge_ns)
    per_window = cons.WINDOW_S / float(np.median(np.diff(ev.t_ns)) * 1e-9) if \
        ev.t_ns.size > 1 else 1.0

    def one(i: int) -> tuple[dict[str, AccelErrorEstimate], dict[str, float],
                             dict[str, Array], dict[str, Array], list[faults_mod.FaultInterval],
                             dict[str, cons.WindowedTest], list[str]]:
        k = i + 1
        errs, nv = {}, {}

        def fit(c: str, drop: NDArray[np.bool_] | None = None) -> AccelErrorEstimate:
            y, f = ev.y[k][c], ev.f[k][c]
            use = np.isfinite(y) & np.isfinite(f)
            return fit_scale_and_bias(y, f, use if drop is None else use & ~drop, decimate=1)

        for c in CHANNELS:
            errs[c] = fit(c)
        # the two systems against each other, sensor by sensor (est. 10); what they find
        # is left out of a second fit
        tests = {c: cons.windowed_test(
            ev.t_ns, ev.y[k][c] - (errs[c].scale_factor * ev.f[k][c] + errs[c].bias_m_s2),
            errs[c].residual_rms_m_s2, starts, per_window) for c in CHANNELS
            if np.isfinite(errs[c].scale_factor)}
        found = cons.attribute(k, tests)
        if found:
            laser = [(f.start_ns, f.end_ns) for f in found if f.sensor == "laser"]
            for c in CHANNELS:
                spans = laser + [(f.start_ns, f.end_ns) for f in found if f.channel == c]
                if spans and c in tests:
                    errs[c] = fit(c, cons.in_intervals(ev.t_ns, spans))
        assumed: list[str] = []  # what the parent reports as assumed (_check_corrections)
        for c in CHANNELS:
            v = ev.raw_var.get(k, {}).get(c, np.nan)
            # the in-band noise cannot exceed the in-band residual against the lasers (which
            # holds the laser side's errors too): its white equivalent bounds the floor where
            # vibration hides the white floor (est. 6.1)
            r = errs[c].residual_rms_m_s2
            v_band = r * r * ctx.fs_hz / (2.0 * ctx.pf_off.cutoff_hz)
            if np.isfinite(v_band) and v_band > 0:
                v = min(v, v_band) if np.isfinite(v) else v_band
            if not (np.isfinite(v) and v > 0):
                v = ASSUMED_ACCEL_VAR_M2_S4
                assumed.append(c)
            # the corrected reading (y − b)/k has the raw noise divided by k² (an excluded
            # channel's is never used)
            kk = correction(errs[c]).scale_factor
            nv[c] = v / kk**2 if np.isfinite(kk) else v
        ctx.errs[k], ctx.noise_var[k] = errs, nv  # this process's copy: blocks() reads them
        inp = ev.noise_inputs[k]
        z = ctx.blocks(k, inp, h, ctx.pf_off)
        if np.isfinite(inp["prior"].theta).any():
            th = float(np.nanmedian(inp["prior"].theta))
        else:
            th = ASSUMED_THETA_RAD
            assumed.append("theta")
        w2 = float(np.nanmedian(rot.omega_rad_s)) ** 2
        pseudo = dict(zip(AXES, pseudo_noise(ctx.cfg.accel_for(k), e, th, w2, nv),
                          strict=True))
        for axis, Rh in zip(AXES, hub_noise(e, w2, ctx.hub_var), strict=True):
            pseudo[axis] = pseudo[axis] + Rh
        R = {}
        bc = ctx.cal.blades[k]
        # an extrapolated angle's error is one error over its correlation time: as that
        # many independent samples, each has that many times its variance (cal. 2)
        n_corr = EXTRAP_CORRELATION_REVS * ctx.fs_hz / ctx.rev_hz
        for axis, name in (("flap", "beta"), ("lag", "zeta")):
            Rb = np.zeros((4, 4))
            Rb[:2, :2] = pseudo[axis]
            lv = ctx.laser_var.get(k, {}).get(name, np.nan)
            # a laser slower than the time base enters it at every row, interpolated: its
            # information per second is its own rate's, so each row carries the variance
            # times the ratio of the rates (est. 6.1)
            lv *= max(1.0, ctx.fs_hz * ctx.period(schemas.laser_topic(k)) * 1e-9) \
                if schemas.laser_topic(k) in ctx.flight.topics else 1.0
            if not (np.isfinite(lv) and lv > 0):
                lv = ASSUMED_LASER_VAR_RAD2
                assumed.append(name)
            Rb[2, 2] = lv
            ext = bc.angles[name].extrapolation_rms_rad
            Rb[3, 3] = Rb[2, 2] + (ext**2 * n_corr if np.isfinite(ext) else np.inf)
            R[axis] = Rb
        return errs, nv, R, {a: z[a][win] for a in AXES}, found, tests, assumed

    windows: dict[str, list[tuple[Array, Array]]] = {a: [] for a in AXES}
    inconsistent: list[faults_mod.FaultInterval] = []
    for k, (errs, nv, R, zw, found, tests, assumed) in zip(
            range(1, N + 1), fork_map(one, N, workers), strict=True):
        ctx.errs[k], ctx.noise_var[k], ctx.R[k] = errs, nv, R
        what = {"theta": f"its median feathering angle ({ASSUMED_THETA_RAD} rad)",
                "beta": f"its laser flap noise (({ASSUMED_LASER_VAR_RAD2 ** 0.5:g} rad)²)",
                "zeta": f"its laser lag noise (({ASSUMED_LASER_VAR_RAD2 ** 0.5:g} rad)²)"}
        for a in assumed:
            if schemas.laser_topic(k) not in ctx.flight.topics and a in ("beta", "zeta"):
                continue  # no laser: its rows never occur
            _warn(ctx.warnings, AssumptionWarning,
                  f"blade {k}: {what[a]} could not be measured and is assumed" if a in what
                  else f"blade {k}: accelerometer {a}'s noise floor could not be measured: "
                       f"({ASSUMED_ACCEL_VAR_M2_S4 ** 0.5:g} m/s²)² assumed")
        ctx.consistency[k] = tests
        ctx.evidence[k] = {}
        for c in CHANNELS:
            y, f = ev.y[k][c], ev.f[k][c]
            rows = np.flatnonzero(np.isfinite(y) & np.isfinite(f))
            rows = rows[np.linspace(0, rows.size - 1, min(rows.size, EVIDENCE_SAMPLES)
                                    ).astype(int)] if rows.size else rows
            ctx.evidence[k][c] = (ev.t_ns[rows], y[rows], f[rows])
        inconsistent += found
        for a in AXES:
            if np.isfinite(zw[a]).any():
                windows[a].append((zw[a], R[a]))
    _exclude_inconsistent(ctx, inconsistent)
    return windows


def _check_corrections(ctx: _Context) -> None:
    """Every accelerometer's correction (accel_errors.correction): a reversed sensor is a
    fault corrected by its negative k, an implausible one a fault excluded from pass B, one
    without evidence an assumption; each with a warning. And the noise floors that could
    not be measured."""
    t0, t1 = int(ctx.t_ns[0]), int(ctx.t_ns[-1])
    for k in sorted(ctx.errs):
        at = schemas.accel_topic(k)
        if at not in ctx.flight.topics:
            continue
        for c in CHANNELS:
            e = ctx.errs[k][c]
            corr = correction(e)
            if corr.status == "reversed":
                ctx.faults.append({"blade": k, "sensor": "accel", "channel": c,
                                   "start_ns": t0, "end_ns": t1, "kind": "reversed"})
                _warn(ctx.warnings, SensorFaultWarning,
                      f"blade {k}: accelerometer {c} reads reversed (scale factor "
                      f"{e.scale_factor:.3f}): wired or mounted backwards; corrected by its "
                      "own negative scale factor")
            elif corr.status == "implausible":
                ctx.faults.append({"blade": k, "sensor": "accel", "channel": c,
                                   "start_ns": t0, "end_ns": t1,
                                   "kind": "implausible_scale_factor"})
                h = ctx.health[(at, c)]
                ctx.health[(at, c)] = replace(h, exclude=np.ones_like(h.exclude))
                lo, hi = PLAUSIBLE_ABS_SCALE
                _warn(ctx.warnings, SensorFaultWarning,
                      f"blade {k}: accelerometer {c} has a scale factor of {e.scale_factor:.3g}, "
                      f"outside the plausible {lo:g} ≤ |k| ≤ {hi:g} (a wrong sensor, range or "
                      "amplifier, not a calibration error): the channel is excluded")
            elif corr.status == "not_fitted":
                _warn(ctx.warnings, AssumptionWarning,
                      f"blade {k}: accelerometer {c}'s scale factor could not be fitted (no "
                      "laser evidence): its readings are used uncorrected, k = 1 and b = 0 "
                      "assumed")
    ctx.faults.sort(key=lambda f: (f["start_ns"], f["blade"], f["sensor"], f["channel"]))


def _exclude_inconsistent(ctx: _Context, found: list[faults_mod.FaultInterval]) -> None:
    """Exclude what the consistency test found from pass B, and report it: a laser
    interval loses the blade's laser angles (θ is rebuilt from the other blades), an
    accelerometer interval that channel. A spike of the same sensor inside the interval
    is its onset or its end (a step looks like a spike to the per-channel detector):
    it is reported as part of the inconsistency, not on its own."""
    for f in found:
        def onset(g: dict[str, Any], f: faults_mod.FaultInterval = f) -> bool:
            return (g["kind"] == "spike" and g["blade"] == f.blade and g["sensor"] == f.sensor
                    and f.channel in ("*", g["channel"])
                    and f.start_ns <= g["start_ns"] and g["end_ns"] <= f.end_ns)

        ctx.faults[:] = [g for g in ctx.faults if not onset(g)]
        ctx.faults.append(f.to_dict())
        _warn(ctx.warnings, SensorFaultWarning,
              f"blade {f.blade}: {f.sensor} {'lasers' if f.channel == '*' else f.channel} "
              f"inconsistent with the other system from {f.start_ns} to {f.end_ns} ns; "
              "excluded")
        if f.sensor == "laser":
            lt = schemas.laser_topic(f.blade)
            la = ctx.lasers[f.blade]
            m = cons.in_intervals(ctx.flight.topics[lt].t_ns, [(f.start_ns, f.end_ns)])
            ctx.lasers[f.blade] = replace(
                la, **{a: np.where(m, np.nan, getattr(la, a)) for a in ("beta", "zeta", "theta")},
                excess=np.where(m, np.nan, la.excess),
                extrapolated=np.where(m[:, None], np.nan, la.extrapolated))
        else:
            at = schemas.accel_topic(f.blade)
            h = ctx.health[(at, f.channel)]
            m = cons.in_intervals(ctx.flight.topics[at].t_ns, [(f.start_ns, f.end_ns)])
            ctx.health[(at, f.channel)] = replace(h, exclude=h.exclude | m)
    ctx.faults.sort(key=lambda f: (f["start_ns"], f["blade"], f["sensor"], f["channel"]))


# --------------------------------------------------------------------------- noise fit


def _fit_process_noise(ctx: _Context, blocks: dict[str, list[tuple[Array, Array]]]
                       ) -> tuple[dict[str, float], dict[str, int]]:
    """log10 q per axis by maximum innovation likelihood over the blades' windows of
    :func:`_fit_blades` (est. 6.2). In this process: about 0.1 s, less than forking
    workers for it would save."""
    # two blades suffice for one spectral density per axis: those with the most data
    for a in AXES:
        blocks[a].sort(key=lambda b: -int(np.isfinite(b[0]).all(axis=1).sum()))
        del blocks[a][ML_BLADES:]

    def fit(axis: str) -> tuple[float, int]:
        bl = blocks[axis]
        if not bl:
            return 5.0, 0

        def loglik(log10q: float) -> float:
            F, Q = kalman.jerk_model(ctx.dt_s, 10.0**log10q)
            total = 0.0
            for zz, R in bl:
                fr = kalman.run_filter(F, Q, H_BLOCK, R, zz, _initial_state(zz, ctx.dt_s))
                total += kalman.log_likelihood(fr, F, Q, H_BLOCK, R, skip=200)
            return total

        return noise.maximise_likelihood(loglik, *Q_LOG10_BOUNDS, xatol=0.1)

    res = dict(zip(AXES, map(fit, AXES), strict=True))
    return {a: r[0] for a, r in res.items()}, {a: r[1] for a, r in res.items()}


# --------------------------------------------------------------------------- pass B


def _track_offsets(ctx: _Context, max_rows: int = 4_000
                   ) -> tuple[dict[tuple[int, int], float], dict[tuple[int, int], float]]:
    """Each blade's track offset from the other blades' multi-blade fit (estimation.md
    §4.5): the mean of (its angle − the fit) where it and at least three others are inside
    the grid, over the whole flight, on at most ``max_rows`` evenly spaced rows of the time
    base (the mean of 4000 has an error of about 2e-6 rad, against a scatter of 1e-4); and
    the standard deviation about it, the 1-σ of a rebuilt angle. One number each per
    blade and angle (β, ζ, θ), the same whatever the chunking; only for the blades whose
    lasers are lost somewhere, and none with fewer than 4 blades.

    A blade without a laser topic has no offset of its own: 0, with a 1-σ that adds the
    spread of the other blades' offsets to their scatter (and a warning says so)."""
    N = ctx.cfg.n_blades
    if N < 4:
        return {}, {}
    have = [k for k in range(1, N + 1) if k in ctx.lasers]

    def lost_somewhere(k: int) -> bool:
        if k not in ctx.lasers:
            return True
        lt = ctx.flight.topics[schemas.laser_topic(k)].t_ns
        gap = MAX_GAP_PERIODS * ctx.period(schemas.laser_topic(k))
        # beyond its ends by more than half a gap, the alignment gives no angle
        return bool(not np.isfinite(ctx.lasers[k].beta).all() or lt[0] > ctx.t_ns[0] + gap / 2
                    or lt[-1] < ctx.t_ns[-1] - gap / 2 or (np.diff(lt) > gap).any())

    needs = [k for k in range(1, N + 1) if lost_somewhere(k)]
    if not needs or len(have) < 3:
        return {}, {}
    t = ctx.t_ns[::max(1, ctx.t_ns.size // max_rows)]
    psi = ctx.track.at(t).psi_rad
    psi_k = np.column_stack([blade_azimuth(psi, k, N) for k in range(1, N + 1)])
    cols = []
    for k in range(1, N + 1):
        win = ctx.laser_window(k, t)
        cols.append(np.full((t.size, 3), np.nan) if win is None else
                    interp_gapped(win[0], win[1], t, MAX_GAP_PERIODS * win[3]))
    ang = np.stack(cols, axis=1)  # (n, N, 3)
    offsets, sigma = {}, {}
    # the blades with lasers, each against the others' fit
    for k in have:
        for i in range(3):
            d = ang[:, k - 1, i] - mbc.rebuild_blade(ang[:, :, i], psi_k, k)
            d = d[np.isfinite(d)]
            if d.size > 100:
                offsets[(k, i)] = float(np.mean(d))
                sigma[(k, i)] = float(np.std(d))
    for k in needs:
        if k in ctx.lasers:
            continue
        for i in range(3):
            measured = [j for j in have if (j, i) in offsets]
            offsets[(k, i)] = 0.0
            if len(measured) >= 2:
                spread = float(np.std([offsets[(j, i)] for j in measured]))
                scatter = float(np.sqrt(np.mean([sigma[(j, i)] ** 2 for j in measured])))
                sigma[(k, i)] = float(np.hypot(scatter, spread))
            else:  # not measurable (three blades with lasers fit no fourth): unknown
                sigma[(k, i)] = np.inf
    return ({key: v for key, v in offsets.items() if key[0] in needs},
            {key: v for key, v in sigma.items() if key[0] in needs})


def _figure_rows(m: int, dt_s: float) -> slice:
    """The rows of figure 4 within a core of ``m`` rows: its middle ``FIGURE_S`` (all of
    it if shorter)."""
    w = min(m, int(FIGURE_S / dt_s))
    return slice((m - w) // 2, (m - w) // 2 + w)


def _rows_of(inp: dict[str, Any], rows: slice) -> dict[str, Any]:
    """A blade's readings, prior motion and angles (of :meth:`_Context.blade_inputs`)
    on ``rows`` only."""
    prior = inp["prior"]
    return {"raw": {c: v[rows] for c, v in inp["raw"].items()},
            "prior": replace(prior, **{f.name: getattr(prior, f.name)[rows]
                                       for f in fields(prior)}),
            "ang": inp["ang"][rows], "ang_margin": inp["ang_margin"][rows]}


#: where a blade's prior angles (and its output θ) come from, per sample (est. 4.5)
SOURCES = ("laser", "extrapolated", "rebuilt", "extrapolated_far", "none")
SRC_LASER, SRC_EXTRAP, SRC_REBUILT, SRC_FAR, SRC_NONE = range(len(SOURCES))


def _lost_angle_rebuilder(ctx: _Context, inputs: dict[int, dict[str, Any]]
                          ) -> Callable[[int], tuple[Array, Array]]:
    """Each blade's prior angles (β, ζ, θ), with lost laser angles from the best other
    source (estimation.md §4.5).

    Inside the hangar grid the blade's own laser angles are used. Elsewhere, per sample
    and angle, the candidate with the smallest 1-σ error:

    * the laser angles extrapolated within the calibration's margin (cal. 2), with the
      extrapolation test's error;
    * the other blades' multi-blade fit, where at least three of them are inside the
      grid, plus the blade's own track offset from that fit (:func:`_track_offsets`), with
      the scatter about it;
    * beyond the margin, the extrapolated calibration, with its growing error
      (:meth:`.BladeCalibration.sigma_rad`).

    The angles feed the prior and the de-rotation, and θ is the output's. The laser
    measurement rows stay as :meth:`_Context.blocks` makes them, so beyond the margin a
    blade's flap and lag come from its accelerometers alone. Returns a function of the
    blade number, giving its angles (n, 3) and θ's source per sample (``SOURCES`` codes),
    so that one blade's rebuilt angles exist at a time.
    """
    N = ctx.cfg.n_blades
    names = ("beta", "zeta", "theta")
    grid = np.column_stack([rows_finite(inputs[k]["ang"]) for k in range(1, N + 1)])  # (n, N)
    # each blade's own best angles, for the others' fit: inside the grid, else within the
    # margin; and their variances
    own = np.stack([np.where(np.isfinite(inputs[k]["ang"]), inputs[k]["ang"],
                             inputs[k]["ang_margin"]) for k in range(1, N + 1)], axis=1)
    var = np.full(own.shape, np.nan)
    for j, k in enumerate(range(1, N + 1)):
        bc = ctx.cal.blades.get(k)
        if bc is None:
            continue
        for i, name in enumerate(names):
            sig = bc.sigma_rad(name, np.where(grid[:, j], 0.0, inputs[k]["excess"]))
            var[:, j, i] = np.where(np.isfinite(own[:, j, i]), sig * sig, np.nan)
    psi_k = np.column_stack([inputs[k]["psi_k"] for k in range(1, N + 1)])

    def prior_angles(k: int) -> tuple[Array, Array]:
        inp = inputs[k]
        n = inp["ang"].shape[0]
        source = np.where(grid[:, k - 1], SRC_LASER, SRC_NONE).astype(np.int8)
        rows = ~grid[:, k - 1]
        if not rows.any():
            return inp["ang"], source
        a_prior = inp["ang"].copy()
        bc = ctx.cal.blades.get(k)
        r = np.flatnonzero(rows)
        for i, name in enumerate(names):
            best = np.full(n, np.inf)
            val = np.full(n, np.nan)
            src = np.full(n, SRC_NONE, np.int8)
            cands = []
            if bc is not None:
                sig = bc.sigma_rad(name, inp["excess"])
                margin = np.isfinite(inp["ang_margin"][:, i])
                far = ~margin & np.isfinite(inp["ang_any"][:, i])
                cands += [(margin, inp["ang_margin"][:, i], sig, SRC_EXTRAP),
                          (far, inp["ang_any"][:, i], sig, SRC_FAR)]
            if N >= 4 and (k, i) in ctx.rebuild_sigma:
                reb = np.full(n, np.nan)
                v = var[r, :, i]
                reb[r] = mbc.rebuild_blade(own[r, :, i], psi_k[r], k, ctx.offsets[(k, i)],
                                           weights=1.0 / v)
                # the scatter about the fit, and the worst error among the others used
                others = np.delete(v, k - 1, axis=1)
                worst = np.full(n, np.nan)
                worst[r] = np.nanmax(np.where(np.isfinite(others), others, -np.inf), axis=1)
                sig_r = np.sqrt(ctx.rebuild_sigma[(k, i)] ** 2 + np.maximum(worst, 0.0))
                cands.append((np.isfinite(reb), reb, sig_r, SRC_REBUILT))
            for ok, v_, sig_, code in cands:
                # the smallest σ wins; a source of unknown σ only where there is no other
                better = rows & ok & np.isfinite(v_) & ((sig_ < best) | (src == SRC_NONE))
                best[better], val[better], src[better] = sig_[better], v_[better], code
            a_prior[rows, i] = val[rows]
            if i == 2:
                source[rows] = src[rows]
        return a_prior, source

    return prior_angles


@dataclass(frozen=True)
class _ChunkOut:
    """What one pass-B chunk task returns to the parent."""

    result: ChunkResult
    counts: dict[int, dict[str, int]]
    health_s: dict[int, dict[str, Array]]  # blade -> system -> seconds per status code
    #: over the middle of the middle chunk (FIGURE_S): the laser, causal and smoothed flap
    #: per blade (figure 4, the delay)
    figure: dict[int, tuple[Array, Array, Array | None]] | None


def _pass_b(ctx: _Context, chunks: list[_Chunk], mid: int, workers: int,
            sink: Callable[[ChunkResult], None]
            ) -> tuple[Figure4 | None, Array, dict[int, dict[str, int]]]:
    """The filter and the smoother on every chunk, chunks in parallel (estimation.md §8).

    Each chunk's filter starts from its first margin row; its initial error has died out
    (below 1e-15) by the core, so the chunks are independent and need no state from
    one another.
    """
    N = ctx.cfg.n_blades
    opts = ctx.opts
    counts = {k: dict.fromkeys(LASER_COUNTS, 0) for k in range(1, N + 1)}
    fig4: Figure4 | None = None
    delays = np.full(N, np.nan)
    calibrated = {k: all(np.isfinite(ctx.errs[k][c].scale_factor) for c in CHANNELS)
                  for k in range(1, N + 1)}
    ctx.health_s = {k: {s: dict.fromkeys(HEALTH_NAMES, 0.0) for s in ("laser", "accel")}
                    | {"theta_source": dict.fromkeys(SOURCES, 0.0)} for k in range(1, N + 1)}
    for res in fork_map(lambda ci: _chunk_b(ctx, chunks[ci], ci == mid, calibrated),
                        len(chunks), workers):
        r = res.result
        m = r.t_ns.size
        for k in range(1, N + 1):
            for key in counts[k]:
                counts[k][key] += res.counts[k][key]
            for system, secs in res.health_s[k].items():
                for i, name in enumerate(SOURCES if system == "theta_source" else HEALTH_NAMES):
                    ctx.health_s[k][system][name] += float(secs[i])
        if res.figure is not None:
            for k, (laser_beta, causal_beta, smooth_beta) in res.figure.items():
                d = delay_ms(laser_beta, causal_beta, ctx.dt_s)
                delays[k - 1] = d
                if k == opts.figure_blade or (fig4 is None and k == N):
                    fig4 = Figure4(k, r.t_ns[_figure_rows(m, ctx.dt_s)], laser_beta,
                                   causal_beta,
                                   smooth_beta if smooth_beta is not None
                                   else np.full(laser_beta.size, np.nan), d,
                                   ctx.track.omega_bar)
        sink(r)
    return fig4, delays, counts


#: grid rows beyond a chunk's core that the output rows' interpolation may read
OUT_PAD = 4
#: an accelerometer clock within this fraction of a period of the grid is the grid: its
#: jitter (1 µs at 1 kHz) moves a 1/rev angle by 1e-6 rad (est. 1.2)
OUT_CLOCK_TOLERANCE = 0.01


def _output_rows(ctx: _Context, ch: _Chunk) -> NDArray[np.int64]:
    """The output times within a chunk's core (est. 1.2): those of ``ctx.t_out`` from the
    core's first grid time up to the next core's (the last core: to the end)."""
    if ctx.t_out is None:
        return ctx.t_ns[ch.core]
    a = int(ctx.t_ns[ch.core.start])
    last = ch.core.stop >= ctx.t_ns.size
    i0 = int(np.searchsorted(ctx.t_out, a, side="left")) if ch.core.start > 0 else 0
    i1 = ctx.t_out.size if last else int(np.searchsorted(ctx.t_out, int(ctx.t_ns[ch.core.stop]),
                                                          side="left"))
    return ctx.t_out[i0:i1]


def output_time_base(flight: Flight, accel_topics: list[str], t_ns: NDArray[np.int64],
                     period_ns: float) -> NDArray[np.int64] | None:
    """The output rows (est. 1.2): the sample times of the accelerometer topic with the
    most samples, within the estimator's grid ``t_ns``, with the grid's own times filling
    that clock's dropouts; ``None`` where that clock is the grid itself.

    The outputs then sit on the recorder's own accelerometer clock, where its other data
    (and a simulator's truth) sit too: nothing resamples them again.
    """
    ref = max(accel_topics, key=lambda tp: (flight.topics[tp].t_ns.size, -accel_topics.index(tp)))
    tr = flight.topics[ref].t_ns
    tr = tr[(tr >= t_ns[0]) & (tr <= t_ns[-1])]
    if tr.size == t_ns.size and np.all(np.abs(tr - t_ns) <= OUT_CLOCK_TOLERANCE * period_ns):
        return None  # the grid is the clock, to its jitter
    tr = _sorted_unique(tr)  # time order, duplicates once
    gaps = np.flatnonzero(np.diff(tr) > faults_mod.DROPOUT_FACTOR * period_ns)
    fill = [t_ns[(t_ns > tr[g]) & (t_ns < tr[g + 1])] for g in gaps]
    ends = [t_ns[t_ns < tr[0] - period_ns / 2], t_ns[t_ns > tr[-1] + period_ns / 2]] \
        if tr.size else [t_ns]
    return _sorted_unique(np.concatenate([tr, *fill, *ends]).astype(np.int64))


def _sorted_unique(t: NDArray[np.int64]) -> NDArray[np.int64]:
    """``np.unique`` of nearly sorted times, by a sort and a difference (numpy's hashed
    unique of int64 is several times slower)."""
    t = np.sort(t)
    return t[np.r_[True, np.diff(t) > 0]] if t.size else t


def _blank_record_ends(z: dict[str, Array], ch: _Chunk, n: int, pf: pf_mod.Prefilter) -> None:
    """The pseudo-measurements within the prefilter's settling length of the flight's first
    and last rows are missing, as next to a gap (est. 3): the zero-phase filter's output
    there leans on its padding, not on data. (The causal filter has only the start.)"""
    m = pf.settle_samples
    for zz in z.values():
        if ch.ext.start == 0:
            zz[:m, :2] = np.nan
        if ch.ext.stop == n and pf.mode == "offline":
            zz[zz.shape[0] - m:, :2] = np.nan


def _chunk_b(ctx: _Context, ch: _Chunk, is_mid: bool, calibrated: dict[int, bool]
             ) -> _ChunkOut:
    """Pass B on one chunk: every blade's filter and smoother, and the tip-path plane."""
    N = ctx.cfg.n_blades
    opts = ctx.opts
    causal_mode = opts.mode == "causal"
    t, rot, h = ctx.shared(ch)
    m = ch.core.stop - ch.core.start
    lo = ch.lo
    # the output rows of this chunk (the accelerometers' own clock, est. 1.2) and the grid
    # rows around the core that their interpolation reads
    t_out = _output_rows(ctx, ch)
    same = t_out.size == m and np.array_equal(t_out, t[lo:lo + m])
    pad = slice(max(lo - OUT_PAD, 0), min(lo + m + OUT_PAD, t.size))
    padded: dict[tuple[int, str], Array] = {}

    def run(k: int, axis: str, z: Array, smooth: bool, keep: slice | None = None) -> Array:
        """Filter ``z`` from its first row; smooth if asked; the estimate over the core
        (or the rows ``keep``)."""
        F, Q = ctx.models[axis]
        R = ctx.R[k][axis]
        # too long without any measurement is a break: not estimable, and no bridge
        fr = kalman.run_filter(F, Q, H_BLOCK, R, z, _initial_state(z, ctx.dt_s),
                               max_blind=MAX_BLIND_SAMPLES,
                               reinit=lambda zr: _initial_state(zr, ctx.dt_s))
        x = kalman.rts_smooth(F, Q, H_BLOCK, R, fr).x if smooth else fr.x
        return x[lo:lo + m] if keep is None else x[keep]

    # every blade's laser angles first (a blade's lost angles are rebuilt from the
    # others'); its readings and prior motion only while that blade is reduced
    inputs = {k: ctx.blade_inputs(k, ch, t, rot, count=True, prior=False, raw=False)
              for k in range(1, N + 1)}
    prior_angles = _lost_angle_rebuilder(ctx, inputs)
    blades: dict[int, dict[str, Array]] = {}
    health_s: dict[int, dict[str, Array]] = {}
    figure: dict[int, tuple[Array, Array, Array | None]] | None = {} if is_mid else None
    fw = _figure_rows(m, ctx.dt_s)
    laser_ok: dict[int, NDArray[np.bool_]] = {}
    for k in range(1, N + 1):
        inp = inputs[k]
        inp["raw"] = ctx.accelerometers(k, t)
        a_prior, theta_source = prior_angles(k)
        ctx.with_prior(inp, a_prior)
        out: dict[str, Array] = {}
        pf = ctx.pf_causal if causal_mode else ctx.pf_off
        z = ctx.blocks(k, inp, h, pf)
        _blank_record_ends(z, ch, ctx.t_ns.size, pf)
        for axis, name in (("flap", "beta"), ("lag", "zeta")):
            xp = run(k, axis, z[axis], smooth=not causal_mode, keep=pad)
            x = xp[lo - pad.start:lo - pad.start + m]
            # contiguous copies of the core: the chunk's state arrays are freed at once
            out[name], out[f"{name}_dot"], out[f"{name}_ddot"] = (
                np.ascontiguousarray(x[:, j]) for j in range(3))
            if not same:
                padded[(k, name)] = xp
            if opts.baseline:
                zl = z[axis].copy()
                zl[:, :2] = np.nan
                xl = run(k, axis, zl, True)
                out[f"laser_only_{name}"] = xl[:, 0]
                out[f"laser_only_{name}_dot"] = xl[:, 1]
                out[f"laser_only_{name}_ddot"] = xl[:, 2]
        theta = inp["prior"].theta
        theta = pf_mod.apply(ctx.pf_causal, theta) if causal_mode else theta
        out["theta"] = theta[lo:lo + m]
        if not same:
            padded[(k, "theta")] = theta[pad, None]
        laser_beta = inp["ang"][lo:lo + m, 0]
        laser_ok[k] = np.isfinite(laser_beta)
        # health (outputs.md): 0 ok, 1 degraded, 2 failed, per system and sample; the
        # lasers are degraded where extrapolated within the margin (cal. 2)
        las_ok = rows_finite(inp["ang"][lo:lo + m])
        las_ext = rows_finite(inp["ang_margin"][lo:lo + m])
        out["laser_status"] = np.where(las_ok, HEALTH_OK, np.where(
            las_ext, HEALTH_DEGRADED, HEALTH_FAILED)).astype(np.int8)
        out["theta_source"] = np.ascontiguousarray(theta_source[lo:lo + m])
        n_acc = sum(np.isfinite(inp["raw"][c][lo:lo + m]).astype(np.int8) for c in CHANNELS)
        hub_assumed = cons.in_intervals(t[lo:lo + m], ctx.hub_gaps)
        out["accel_status"] = np.where((n_acc == len(CHANNELS)) & ~hub_assumed, HEALTH_OK,
                                       np.where(n_acc == 0, HEALTH_FAILED,
                                                HEALTH_DEGRADED)).astype(np.int8)
        health_s[k] = {system: np.bincount(out[f"{system}_status"], minlength=len(
            HEALTH_NAMES)) * ctx.dt_s for system in ("laser", "accel")}
        health_s[k]["theta_source"] = np.bincount(out["theta_source"], minlength=len(
            SOURCES)) * ctx.dt_s
        if figure is not None:
            # the causal filter on the middle of this chunk, for figure 4 and the delay:
            # from the chunk's margin before it, which the filter needs to settle
            # (the chunk's own lead-in of ``lo`` rows)
            if causal_mode:
                figure[k] = (laser_beta[fw], out["beta"][fw], None)
            else:
                sub = slice(fw.start, lo + fw.stop)  # rows of the extended chunk
                zc = ctx.blocks(k, _rows_of(inp, sub), h[sub], ctx.pf_causal)["flap"]
                xc = run(k, "flap", zc, False, slice(lo, lo + fw.stop - fw.start))
                figure[k] = (laser_beta[fw], xc[:, 0], out["beta"][fw])
        blades[k] = out
        del inp["raw"], inp["prior"], z  # this blade's inputs are done with
    omega = rot.omega_rad_s[lo:lo + m]
    if not same:  # onto the output rows (est. 1.2)
        t_pad = t[pad]
        for k in range(1, N + 1):
            b = blades[k]
            for name in ("beta", "zeta", "theta"):
                cols = (name,) if name == "theta" else (name, f"{name}_dot", f"{name}_ddot")
                vals = interp_gapped(t_pad, padded[(k, name)], t_out, MAX_GAP_PERIODS * ctx.dt_s
                                     * 1e9) if padded[(k, name)].size else None
                for j, col in enumerate(cols):
                    b[col] = np.full(t_out.size, np.nan) if vals is None else \
                        np.ascontiguousarray(vals[:, j])
            near = np.clip(np.searchsorted(t[lo:lo + m], t_out, side="left"), 0, m - 1)
            for col in ("laser_status", "accel_status", "theta_source"):
                b[col] = b[col][near]
            laser_ok[k] = laser_ok[k][near]
            for col in [c for c in b if c.startswith("laser_only_")]:
                b[col] = np.interp(t_out.astype(float), t[lo:lo + m].astype(float), b[col])
        rot_out = ctx.track.at(t_out)
        psi, omega = rot_out.psi_rad, rot_out.omega_rad_s
    else:
        psi = rot.psi_rad[lo:lo + m]
    psi_k = np.column_stack([blade_azimuth(psi, k, N) for k in range(1, N + 1)])

    def stack(col: str) -> Array:
        return np.column_stack([blades[k][col] for k in range(1, N + 1)])

    # The tip-path plane's blades (estimation.md §7): a blade on its accelerometers
    # alone enters it only if they were calibrated against its lasers; without a
    # scale factor, its flap carries an unknown error of up to tens of percent.
    used = np.column_stack([
        np.isfinite(blades[k]["beta"]) & (calibrated[k] | laser_ok[k])
        for k in range(1, N + 1)])
    tpp = mbc.tpp_from_blades(stack("beta"), stack("zeta"), stack("beta_dot"),
                              stack("zeta_dot"), psi_k, omega, used=used)
    return _ChunkOut(ChunkResult(ch.core.start, t_out, psi, omega, blades, tpp),
                     {k: inputs[k]["counts"] for k in range(1, N + 1)}, health_s, figure)
