"""The reduction: a decoded flight in, blade states and the tip-path plane out.

:func:`reduce_flight` runs the stages in their real order (docs/architecture.md draws
it, loops included). Each stage is a module with pure functions over frozen data; this
one only calls them and issues what they noted. Results arrive chunk by chunk at a
*sink*, which may collect them (the default) or write them out (``products/folder.py``).

==  ==============================================  =====================  ===========
 1  checks, time base, chunk plan                  ``setup``, ``timebase``  est. §1, §8
 0  sensor faults, laser calibration; 2 rotor       ``screening``          faults.md, §2
 3  hub specific force                              ``hub``                est. 4.3a
 4  prefilters                                      ``prefilter``          est. §3
 5  pass A: scale-factor evidence, noise floors     ``evidence``           est. 3.3, 6.1
 6  fits, consistency → exclusion → refit (loop 1)  ``fits``               est. 3.1, 10
 7  track offsets for lost angles (loop 2)          ``rebuild``            est. 4.5
 8  process noise by running the filter (loop 3)    ``filtering``          est. 6.2
 9  pass B: filter, smoother, rebuilt θ, TPP        ``chunks``             est. §5, §7
==  ==============================================  =====================  ===========

**Chunks** (estimation.md §8). Pass A gathers the evidence from 60-s chunks, pass B runs
the filter forwards over each 20-s chunk from its first margin row, and the smoother
backwards from its end. The transients die out within the margins, so the chunks are
independent: they run in worker processes (``core/processes.py``), the results match a
whole-flight pass, and memory is bounded by the chunk, not by the flight.
"""

from __future__ import annotations

import functools
import logging
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.errors import (
    AssumptionWarning,
    ExtrapolationWarning,
    RascalWarning,
    SensorFaultWarning,
)
from rascal_reduce.core.processes import Progress, resolve_workers
from rascal_reduce.core.spill import Spill, release_mapped
from rascal_reduce.estimation import consistency as cons
from rascal_reduce.estimation import kalman, laser_motion, stream
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation import realtime as rt_mod
from rascal_reduce.estimation.accel_errors import AccelErrorEstimate
from rascal_reduce.estimation.align import delay_ms
from rascal_reduce.estimation.chunks import (
    HEALTH_DEGRADED,
    HEALTH_FAILED,
    HEALTH_NAMES,
    HEALTH_OK,
    LASER_COLUMNS,
    OUT_COLUMNS,
    ChunkOut,
    ChunkResult,
    PassB,
    pass_b,
    pass_b_chunks,
)
from rascal_reduce.estimation.evidence import pass_a
from rascal_reduce.estimation.faults import intervals
from rascal_reduce.estimation.filtering import (
    AXES,
    H_BLOCK,
    fit_process_noise,
    steady_state_sigma,
)
from rascal_reduce.estimation.fits import (
    BladeFits,
    check_corrections,
    exclude_inconsistent,
    fault_order,
    fit_blades,
)
from rascal_reduce.estimation.hub import hub_force_at, hub_gaps, hub_stage
from rascal_reduce.estimation.inputs import LASER_COUNTS, FlightInputs
from rascal_reduce.estimation.measurements import CHANNELS
from rascal_reduce.estimation.notes import Note, issue
from rascal_reduce.estimation.rebuild import (
    SOURCES,
    SRC_EXTRAP,
    SRC_LASER,
    TrackOffsets,
    track_offsets,
)
from rascal_reduce.estimation.screening import screen
from rascal_reduce.estimation.setup import check_configuration, check_flight, chunk_plan
from rascal_reduce.estimation.timebase import time_base
from rascal_reduce.estimation.uncertainty import (
    SIGMA_COLUMNS,
    SigmaBudget,
    blade_budget,
    estimator_variance,
    systematic_covariance,
)
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AircraftConfig

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
log = logging.getLogger(__name__)

#: the offline prefilter's default corner, per rev, and order
OFFLINE_CUTOFF_PER_REV, OFFLINE_ORDER = 2.5, 16

__all__ = ["HEALTH_DEGRADED", "HEALTH_FAILED", "HEALTH_NAMES", "HEALTH_OK", "H_BLOCK",
           "LASER_COLUMNS", "LASER_COUNTS", "OFFLINE_CUTOFF_PER_REV", "OUT_COLUMNS",
           "SIGMA_COLUMNS", "SOURCES", "ChunkResult", "Figure4Traces", "NoiseFit", "Progress",
           "ReduceOptions", "Reduction", "hub_force_at", "hub_gaps", "reduce_flight"]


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
    workers: int = 0  # processes for the chunks (core/processes.py); 0 = one per CPU


@dataclass(frozen=True)
class Figure4Traces:
    """Data of the seed paper's figure 4 for one blade: laser flap, causal filter, smoother,
    the causal delay and the mean rotor speed."""

    blade: int
    t_ns: NDArray[np.int64]
    laser: Array
    causal: Array
    smooth: Array
    delay_ms: float
    omega_rad_s: float
    smooth_sigma: Array | None = None  # the smoothed flap's 1-σ (est. 12), rad
    filter_name: str = "causal filter"  # the forward filter drawn: the paper's, or est. 13's
    filter_note: str = "6-pole prefilter"


@dataclass(frozen=True)
class NoiseFit:
    """The noise levels the filter used (estimation.md §6).

    Attributes
    ----------
    process_jerk_psd : dict of axis to float
        q, (rad/s³)²/Hz, by maximum innovation likelihood over ``q_window_s``.
    likelihood_evaluations : dict of axis to int
        0: no window had measurements, q assumed.
    accel_var, laser_var : dict of blade to dict
        White-noise variances of the corrected readings, (m/s²)², and of the laser
        angles, rad².
    R : dict of blade to dict of axis to ndarray (4, 4)
    pseudo_source : dict of blade to dict of axis to str
        Where the pseudo-measurement block of R came from (est. 6.1b, 4.3).
    """

    process_jerk_psd: dict[str, float]
    likelihood_evaluations: dict[str, int]
    q_window_s: float
    accel_var: dict[int, dict[str, float]]
    laser_var: dict[int, dict[str, float]]
    R: dict[int, dict[str, Array]]
    pseudo_source: dict[int, dict[str, str]] = field(default_factory=dict)


@dataclass(frozen=True)
class Reduction:
    """The result of :func:`reduce_flight`, apart from the chunked time histories.

    Attributes
    ----------
    n_samples, t_start_ns, t_end_ns : int
        The output rows.
    accel_errors : dict of blade to dict of channel to AccelErrorEstimate
    sigma : dict of blade to dict of str to float
        Steady-state smoothed 1-σ with every measurement present (rad, rad/s, rad/s²).
    laser_counts : dict of blade to dict of str to int
    noise : NoiseFit
    faults : list of dict
        ICD section-6 fault records.
    figure4 : Figure4Traces or None
    causal_delay_ms : float
        Median over blades of the causal filter's delay against the lasers.
    prefilters : (Prefilter, Prefilter)
        The offline and the causal prefilter.
    margins_s : dict of str to float or None
        Pass A's and pass B's chunk margins, and the one next to lost sensors (``None``
        when no chunk edge had a lost sensor).
    periods_ns : dict of topic to float
        Each topic's nominal sample period.
    chunks : list of ChunkResult
        Present when the default (collecting) sink was used.
    """

    n_samples: int
    t_start_ns: int
    t_end_ns: int
    accel_errors: dict[int, dict[str, AccelErrorEstimate]]
    sigma: dict[int, dict[str, float]]
    laser_counts: dict[int, dict[str, int]]
    noise: NoiseFit
    faults: list[dict[str, Any]]
    figure4: Figure4Traces | None
    causal_delay_ms: float
    options: ReduceOptions
    prefilters: tuple[pf_mod.Prefilter, pf_mod.Prefilter]
    margins_s: dict[str, float | None]
    periods_ns: dict[str, float]
    hub_force: bool
    warnings: list[str] = field(default_factory=list)
    chunks: list[ChunkResult] = field(default_factory=list)
    health_s: dict[int, dict[str, dict[str, float]]] = field(default_factory=dict)
    #: per blade and channel, a sample of the scale-factor evidence: (t_ns, prefiltered
    #: reading, laser-predicted specific force)
    evidence: dict[int, dict[str, tuple[NDArray[np.int64], Array, Array]]] = field(
        default_factory=dict)
    #: per blade and channel, the windowed chi-square test of the two systems (est. 10)
    consistency: dict[int, dict[str, cons.WindowedTest]] = field(default_factory=dict)
    #: the real-time mode's identifications (``summary.json`` ``realtime``, est. 13.3)
    realtime: dict[str, Any] | None = None

    @property
    def duration_s(self) -> float:
        return (self.t_end_ns - self.t_start_ns) * 1e-9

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


def prefilters(opts: ReduceOptions, fs_hz: float, rev_hz: float
               ) -> tuple[pf_mod.Prefilter, pf_mod.Prefilter]:
    """The offline and the causal prefilter (est. §3): the options' order and corner
    apply to the mode's own; the other keeps its default."""
    def pick(mode: str, value: Any, default: Any) -> Any:
        return value if (value and opts.mode == mode) else default

    pf_off = pf_mod.design("offline", fs_hz, pick("offline", opts.prefilter_order, OFFLINE_ORDER),
                           pick("offline", opts.prefilter_cutoff_hz,
                                OFFLINE_CUTOFF_PER_REV * rev_hz))
    pf_causal = pf_mod.design("causal", fs_hz,
                              pick("causal", opts.prefilter_order, pf_mod.PAPER_ORDER),
                              pick("causal", opts.prefilter_cutoff_hz, pf_mod.PAPER_CUTOFF_HZ))
    return pf_off, pf_causal


def reduce_flight(flight: Flight, cfg: AircraftConfig, cal: Calibration,
                  opts: ReduceOptions = ReduceOptions(),
                  sink: Callable[[ChunkResult], None] | None = None,
                  spill: Spill | None = None, progress: Progress | None = None) -> Reduction:
    """Reduce one flight: the stages of the module, in order.

    Parameters
    ----------
    sink : callable, optional
        Receives each :class:`ChunkResult` in time order. By default the chunks are
        collected into ``Reduction.chunks``.
    spill : Spill, optional
        Where the whole-flight arrays the stages derive (the calibrated laser angles, the
        fault masks) are kept, memory-mapped (core/spill.py); default: in RAM. The
        results do not depend on it.
    progress : callable, optional
        ``progress(stage, flight_s, duration_s)``: how far the reduction has got, in
        flight seconds of the stage weights of :data:`STAGE_WEIGHTS` (the CLI's bar).

    Raises
    ------
    InputError
        ``/rotor/azimuth`` missing; more blades in the flight than in the configuration;
        no accelerometer topic at all; a bad option.
    CalibrationError
        The calibration lacks one of the configuration's blades.
    """
    warned: list[str] = []
    # 1. checks, time base, chunk plan
    check_configuration(cfg, cal, opts.figure_blade, opts.mode)
    accel_topics, faults, notes = check_flight(flight, cfg)
    issue(notes, warned)
    tb = time_base(flight, accel_topics, spill)
    t0_ns, t1_ns = int(tb.rows[0]), int(tb.rows[-1])
    for f in faults:  # the missing topics span the flight
        f["start_ns"], f["end_ns"] = t0_ns, t1_ns
    workers = resolve_workers(opts.workers)
    report = _reporter(progress, (t1_ns - t0_ns) * 1e-9)
    report("screening", 0.0)
    # 0, 2. sensor faults and laser calibration, the rotor track
    tic = time.perf_counter()
    sc = screen(flight, cfg, cal, tb.periods, int(tb.t_ns[0]), workers, spill)
    rev_hz = sc.track.omega_bar / (2 * np.pi)
    # 4. prefilters; 3. the hub force
    pf_off, pf_causal = prefilters(opts, tb.fs_hz, rev_hz)
    hub, hub_faults, notes = hub_stage(flight, tb.t_ns, tb.fs_hz, tb.periods, cfg.n_blades)
    issue(notes + sc.track_notes, warned)
    inputs = FlightInputs(flight, cfg, cal, tb, sc.track, hub, sc.health, sc.lasers)
    plan = chunk_plan(tb.t_ns.size, tb.fs_hz, pf_off.settle_samples, opts.chunk_s,
                      opts.margin_s, opts.q_window_s)
    faults += hub_faults + sc.fault_records()
    faults.sort(key=fault_order)
    log.debug("fault detection %.2f s", time.perf_counter() - tic)
    report("screening", 1.0)
    # 5. pass A; 6. the fits, and loop 1: consistency → exclusion → refit
    tic = time.perf_counter()
    ev = pass_a(inputs, plan.pass_a, plan.noise, pf_off, workers, spill)
    tac = time.perf_counter()
    report("pass A", 1.0)
    fits, notes = fit_blades(inputs, ev, plan.noise, plan.q_window_s, pf_off, workers)
    issue(notes, warned)
    laser_var = ev.laser_var
    del ev
    inputs, faults, notes = exclude_inconsistent(inputs, fits.found, faults, spill)
    issue(notes, warned)
    inputs, faults, notes = check_corrections(inputs, fits.errs, faults)
    issue(notes, warned)
    # 7. loop 2's constants: the track offsets, after the exclusions (those lasers are
    # lost too)
    offsets = track_offsets(inputs)
    # 8. loop 3: the process noise, by running the filter over the likelihood windows
    q, q_evals = fit_process_noise(fits.windows, tb.dt_s, workers)
    issue(_q_notes(q, q_evals), warned)
    toc = time.perf_counter()
    models = {a: kalman.jerk_model(tb.dt_s, 10.0 ** q[a]) for a in AXES}
    # 9. pass B
    collected: list[ChunkResult] = []
    chunks_b, long_margin = pass_b_chunks(inputs, plan.pass_b, plan.margin_b, fits.R, models)
    report("fits", 1.0)  # (the chunk edges' sensor checks read every topic's times)
    sigma = _sigma(inputs, fits, models, laser_var, offsets)
    job = _pass_b_job(flight, cal, inputs, fits, models, offsets, sigma, opts,
                      (pf_off, pf_causal))
    if job.realtime_doc is not None:
        issue(_realtime_notes(job.realtime_doc), warned)
    fig4, delays, counts, health_s = _collect(
        pass_b(job, chunks_b, plan.mid, workers), opts, cfg.n_blades, tb.dt_s,
        sc.track.omega_bar, sink if sink is not None else collected.append,
        lambda t_ns: report("pass B", (t_ns - t0_ns) / max(t1_ns - t0_ns, 1)))
    log.debug("pass A %.2f s, fits %.2f s, pass B %.2f s (%d workers)", tac - tic,
              toc - tac, time.perf_counter() - toc, workers)
    dt = tb.dt_s
    issue(_envelope_notes(counts), warned)
    return Reduction(
        tb.rows.size, t0_ns, t1_ns, fits.errs, sigma, counts,
        NoiseFit({a: 10.0 ** q[a] for a in q}, q_evals, plan.q_window_s, fits.noise_var,
                 laser_var, fits.R, fits.pseudo_source),
        faults, fig4, float(np.nanmedian(delays)) if np.isfinite(delays).any() else float("nan"),
        opts, (pf_off, pf_causal),
        {"margin_s": plan.margin * dt, "margin_s_pass_b": plan.margin_b * dt,
         "margin_s_next_to_lost_sensors": None if long_margin is None
         else max(plan.margin_b, long_margin) * dt},
        tb.periods, hub.topic is not None, warned, collected, health_s, fits.evidence,
        fits.consistency, job.realtime_doc)


def _collect(results: Iterator[ChunkOut], opts: ReduceOptions, N: int, dt_s: float,
             omega_bar: float, sink: Callable[[ChunkResult], None],
             reached: Callable[[int], None]
             ) -> tuple[Figure4Traces | None, Array, dict[int, dict[str, int]],
                        dict[int, dict[str, dict[str, float]]]]:
    """Pass B's chunk results, in time order, into the sink (and the time each reached,
    to ``reached``); their laser counts and health seconds summed; the figure-4 traces
    and each blade's causal delay."""
    counts = {k: dict.fromkeys(LASER_COUNTS, 0) for k in range(1, N + 1)}
    health_s = {k: {s: dict.fromkeys(HEALTH_NAMES, 0.0) for s in ("laser", "accel")}
                | {"theta_source": dict.fromkeys(SOURCES, 0.0)} for k in range(1, N + 1)}
    fig4: Figure4Traces | None = None
    delays = np.full(N, np.nan)
    for res in results:
        for k in range(1, N + 1):
            for key in counts[k]:
                counts[k][key] += res.counts[k][key]
            for system, secs in res.health_s[k].items():
                for i, name in enumerate(SOURCES if system == "theta_source" else HEALTH_NAMES):
                    health_s[k][system][name] += float(secs[i])
        if res.figure is not None:
            for k, (laser_beta, causal_beta, smooth_beta) in res.figure.blades.items():
                d = delay_ms(laser_beta, causal_beta, dt_s)
                delays[k - 1] = d
                if k == opts.figure_blade or (fig4 is None and k == N):
                    fig4 = Figure4Traces(k, res.figure.t_ns, laser_beta, causal_beta,
                                         smooth_beta if smooth_beta is not None
                                         else np.full(laser_beta.size, np.nan), d, omega_bar,
                                         res.figure.sigma.get(k), *_filter_names(opts.mode))
        sink(res.result)
        reached(int(res.result.t_ns[-1]) if res.result.t_ns.size else 0)
    return fig4, delays, counts, health_s


#: the stages' shares of a reduction's time: the progress bar's position, in flight
#: seconds (``run -v -v`` on ``make bench``'s 10-minute flight, 2 workers: fault detection
#: 1.16 s, pass A 1.40 s, fits 0.58 s, pass B 3.11 s)
STAGE_WEIGHTS = {"screening": 0.19, "pass A": 0.22, "fits": 0.09, "pass B": 0.5}

def _reporter(progress: Progress | None, duration_s: float) -> Callable[[str, float], None]:
    """``report(stage, fraction)``, at the end of every stage and chunk: the resident pages
    of the spilled arrays the stage read are given back (core/spill.py), and ``progress``
    gets how far the reduction is, as flight seconds of the stages weighted by
    :data:`STAGE_WEIGHTS` (``fraction``: of the stage done)."""
    stages = list(STAGE_WEIGHTS)

    def report(stage: str, fraction: float) -> None:
        release_mapped()
        if progress is not None:
            done = sum(STAGE_WEIGHTS[s] for s in stages[:stages.index(stage)])
            frac = done + STAGE_WEIGHTS[stage] * min(1.0, max(0.0, fraction))
            progress(stage, duration_s * frac, duration_s)

    return report


def _sigma(inputs: FlightInputs, fits: BladeFits, models: dict[str, tuple[Array, Array]],
           laser_var: dict[int, dict[str, float]], offsets: TrackOffsets
           ) -> dict[int, dict[str, float]]:
    """Every blade's steady-state 1-σ (:func:`.filtering.steady_state_sigma`), and θ's: the
    lasers' own, through its 3.5/rev smoothing; where the lasers are lost, the scatter of
    the other blades' multi-blade fit about this blade (estimation.md §4.5)."""
    sigma = {}
    for k in range(1, inputs.cfg.n_blades + 1):
        sig = steady_state_sigma(fits.R[k], models)
        v = laser_var.get(k, {}).get("theta", np.nan)
        lt = schemas.laser_topic(k)
        if inputs.has(lt) and np.isfinite(v):
            sig["theta_rad"] = float(np.sqrt(v * laser_motion.smoothing_gain(
                1e9 / inputs.period(lt), laser_motion.THETA_SMOOTH_PER_REV * inputs.rev_hz)))
        if (k, 2) in offsets.sigma:
            sig["theta_rad_rebuilt"] = offsets.sigma[(k, 2)]
        sigma[k] = sig
    return sigma


def _budgets(inputs: FlightInputs, fits: BladeFits, sigma: dict[int, dict[str, float]],
             models: dict[str, tuple[Array, Array]], pf: pf_mod.Prefilter
             ) -> dict[int, SigmaBudget]:
    """Every blade's errors beyond the white-noise model (estimation.md §12); offline
    (``pf`` the zero-phase prefilter), the actual estimator's rate and acceleration
    variances with every sensor in (est. 12.7)."""
    e = inputs.cfg.rotor.hinge_offset_m
    out = {}
    for k in range(1, inputs.cfg.n_blades + 1):
        th, w2 = fits.operating[k]
        sys_cov = systematic_covariance(inputs.cfg.accel_for(k), e, th, w2, fits.errs[k])
        b = blade_budget(inputs.cal.blades.get(k), sigma[k].get("theta_rad", np.nan),
                         sys_cov, fits.errs[k])
        in_band = {}
        for axis in AXES:
            f, S = fits.motion.get(k, {}).get(axis, (np.zeros(0), np.zeros(0)))
            R = fits.R[k][axis]
            if pf.mode == "offline" and f.size and np.isfinite(R[:3, :3]).all():
                in_band[axis] = estimator_variance(*models[axis], R, inputs.dt_s, pf.sos, f, S)
        out[k] = replace(b, in_band=in_band or None)
    return out


def _q_notes(q: dict[str, float], q_evals: dict[str, int]) -> list[Note]:
    """What the process-noise fit assumed: each axis without measurements to fit on."""
    return [Note(AssumptionWarning, f"no {ax} measurements in the likelihood window: the "
                 f"{ax} process noise could not be fitted, 10^{q[ax]:g} (rad/s³)²/Hz assumed")
            for ax in AXES if q_evals[ax] == 0]


def _envelope_notes(counts: dict[int, dict[str, int]]) -> list[Note]:
    """What the lasers beyond the hangar grid cost (calibration.md, cal. 2)."""
    notes = []
    for k, c in counts.items():
        if c["laser_extrapolated"]:
            notes.append(Note(ExtrapolationWarning,
                              f"blade {k}: {c['laser_extrapolated']} laser samples beyond the "
                              "hangar grid were extrapolated within the calibration's margin "
                              "(flagged degraded, their error the extrapolation test's; "
                              "calibration.md, cal. 2)"))
        if c["laser_outside_envelope"]:
            notes.append(Note(ExtrapolationWarning,
                              f"blade {k}: {c['laser_outside_envelope']} laser samples beyond "
                              "the calibration's extrapolation margin: flap and lag from the "
                              "accelerometers there, feathering from the best other source "
                              "(estimation.md §4.5)"))
    return notes


def identify_realtime(flight: Flight, cfg: AircraftConfig, cal: Calibration,
                      inputs: FlightInputs, opts: ReduceOptions) -> rt_mod.Realtime:
    """The real-time mode's models (est. 13.3), each from data before its use. For each
    window of :func:`.realtime.schedule`, the flight up to the window's end, from its
    start, is reduced offline: the accelerometers' errors, the noise and the jerk
    densities; the real-time pseudo-measurements over the window, against that
    reduction's states, give each axis's error bands. The models apply from the
    window's end. Before the first, the lasers alone, their noise from the first
    ``START_S``; before that, no estimate."""
    tb = inputs.tb
    t0, t1 = int(tb.t_ns[0]), int(tb.t_ns[-1])
    t_start = t0 + int(rt_mod.START_S * 1e9)
    omega, assumed = rt_mod.rotor_speed(flight, t_start, cfg.rotor.nominal_speed_rad_s)
    lasers = {k: rt_mod.laser_models(inputs, t_start, k, tb.dt_s, omega)
              for k in range(1, cfg.n_blades + 1)}
    done: list[rt_mod.Identification] = []
    su: stream.Setup | None = None
    # revolutions at the tracks' speed (the encoder's up to START_S): causal, and the
    # models' own Ω (the flight's mean speed, inputs.rev_hz, is not known yet here)
    rev_hz = omega / (2 * np.pi)

    def held(k: int, R_k: dict[str, Array], laser_var: dict[str, float]
             ) -> dict[str, Array]:  # each sample once
        return {axis: rt_mod.held_laser_noise(
            R_k[axis], laser_var.get(name, np.nan),
            cal.blades[k].angles[name].extrapolation_rms_rad)
            for axis, name in (("flap", "beta"), ("lag", "zeta"))}

    for a, b in rt_mod.schedule(t0, t1):
        if rt_mod.applies_from(a, b) > t1:  # ready only after the flight
            break
        tic = time.perf_counter()
        log.info("real-time mode: identifying on %.1f to %.1f s", (a - t0) * 1e-9,
                 (b - t0) * 1e-9)
        window = rt_mod.between(flight, None if a == t0 else a, b)
        r, said = _window_reduction(window, cfg, cal, opts)
        models = {ax: kalman.jerk_model(tb.dt_s, r.noise.process_jerk_psd[ax]) for ax in AXES}
        rows = tb.t_ns[(tb.t_ns >= max(a, t_start)) & (tb.t_ns <= b)]
        ref = _on_rows(r, rows)
        q = _periodic_densities(ref, omega, tb.fs_hz, rev_hz, cfg.n_blades)
        periodic = {ax: (*kalman.periodic_jerk_model(tb.dt_s, v, omega), v)
                    for ax, v in q.items() if np.isfinite(v)}
        axes = {k: rt_mod.identified(models, held(k, r.noise.R[k], r.noise.laser_var[k]), {},
                                     periodic)
                for k in range(1, cfg.n_blades + 1)}
        plain = rt_mod.Identification(b, axes, r.accel_errors)
        short = (rows[-1] - rows[0]) * 1e-9 < rt_mod.BANDS_MIN_S  # too short for bands
        first = replace(plain, t_from_ns=int(rows[0]))
        # the lasers' tracks and the rotor as the last window's (their gains solved once)
        su = stream.setup(cfg, cal, tb.dt_s, tb.periods,
                          rt_mod.Realtime(t_start, lasers, (first,), omega, assumed),
                          bands=False, base=su)
        # the stream from START_S before the rows (the flight's start at the earliest):
        # the lasers' tracks settled when the rows begin, as in the flight's own pass
        lead = tb.t_ns[(tb.t_ns >= max(a - int(rt_mod.START_S * 1e9), t0)) & (tb.t_ns <= b)]
        pseudo = stream.whole_flight(su, flight, lead).pseudo
        for k in range(1, cfg.n_blades + 1):
            bands = {}
            R_k = dict(r.noise.R[k])
            for axis, name in (("flap", "beta"), ("lag", "zeta")):
                za, zdd = (p[-rows.size:] for p in pseudo[k][axis])
                # against the reference where it is better than the pseudo-measurements
                e1, e2 = rt_mod.trusted_reference(za - ref(f"{name}_{k}"),
                                                  zdd - ref(f"{name}_ddot_{k}"),
                                                  ref(f"{name}_ddot_sigma_{k}"))
                bands[axis] = () if short else rt_mod.error_bands(e1, e2, tb.fs_hz, rev_hz)
                if short:  # the errors as white noise: the accelerometers, trusted less
                    R_k[axis] = rt_mod.with_errors(R_k[axis], e1, e2)
            axes[k] = rt_mod.identified(models, held(k, R_k, r.noise.laser_var[k]), bands,
                                        periodic)
        ident = rt_mod.Identification(int(rows[0]), axes, r.accel_errors)
        scales = _sigma_scales(stream.setup(cfg, cal, tb.dt_s, tb.periods, rt_mod.Realtime(
            t_start, lasers, (ident,), omega, assumed), base=su), flight, lead, rows.size, ref)
        done.append(rt_mod.Identification(rt_mod.applies_from(a, b), axes, r.accel_errors, a,
                                          b, time.perf_counter() - tic, said, scales))
        late = done[-1].compute_s - done[-1].allowance_s
        if late > 0:  # the replay applies them earlier than this computer had them
            log.info("real-time identification on %.1f to %.1f s took %.3f s here, %.3f s "
                     "beyond its allowance", (a - t0) * 1e-9, (b - t0) * 1e-9,
                     done[-1].compute_s, late)
    return rt_mod.Realtime(t_start, lasers, tuple(done), omega, assumed)


def _on_rows(r: Reduction, rows: NDArray[np.int64]) -> Callable[[str], Array]:
    """The window's offline reduction ``r`` as the identification reads it: a column on
    its ``rows`` (linear interpolation), each column once."""
    t_ref = r.column("t_ns")

    @functools.cache
    def column(name: str) -> Array:
        return np.interp(rows, t_ref, r.column(name))

    return column


def _periodic_densities(ref: Callable[[str], Array], omega_rad_s: float, fs_hz: float,
                        rev_hz: float, n_blades: int) -> dict[str, float]:
    """Each axis's density of the periodic jerk model (est. 13.3c): the mean over the
    blades of what the window's offline reduction implies on the identification's rows
    (``ref``, :func:`_on_rows`; :func:`.realtime.periodic_density`; the blades fly one
    rotor's azimuths), times ``PERIODIC_MARGIN``; NaN where no blade's rows tell."""
    out = {}
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        q = [rt_mod.periodic_density(ref(f"{name}_dot_{k}"), ref(f"{name}_ddot_{k}"),
                                     ref(f"{name}_ddot_sigma_{k}"), omega_rad_s, fs_hz, rev_hz)
             for k in range(1, n_blades + 1)]
        told = [v for v in q if np.isfinite(v)]
        out[axis] = rt_mod.PERIODIC_MARGIN * float(np.mean(told)) if told else float("nan")
    return out


def _sigma_scales(trial: stream.Setup, flight: Flight, lead: NDArray[np.int64], n_rows: int,
                  ref: Callable[[str], Array]
                  ) -> dict[int, dict[str, tuple[float, float, float]]]:
    """Each blade's and axis's σ scales of an identification (est. 13.3b): ``trial``,
    its models from the window's first row, streamed over the window (from ``lead``'s
    first row, as the bands' run), its states' errors and 1-σ on the last ``n_rows``
    against the window's offline reduction there (``ref``, :func:`_on_rows`;
    :func:`.realtime.sigma_scale`)."""
    est = stream.whole_flight(trial, flight, lead)
    out: dict[int, dict[str, tuple[float, float, float]]] = {}
    for k in est.states:
        out[k] = {}
        for axis, name in (("flap", "beta"), ("lag", "zeta")):
            x, sig = (v[-n_rows:] for v in est.states[k][axis])
            out[k][axis] = tuple(rt_mod.sigma_scale(  # type: ignore[assignment]
                x[:, j] - ref(f"{name}{suffix}_{k}"), sig[:, j],
                ref(f"{name}{suffix}_sigma_{k}"))
                for j, suffix in enumerate(("", "_dot", "_ddot")))
    return out


def _window_reduction(window: Flight, cfg: AircraftConfig, cal: Calibration,
                      opts: ReduceOptions) -> tuple[Reduction, tuple[str, ...]]:
    """An identification window reduced offline (est. 13.3), and what it warned
    (its :attr:`Reduction.warnings`, each line once): the window's own findings (its
    counts, its fits), kept for ``summary.json`` ``realtime`` ``identifications`` and
    not issued as the flight's (the flight's reduction issues its own). Other warnings
    pass through."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RascalWarning)
        r = reduce_flight(window, cfg, cal, ReduceOptions(workers=opts.workers,
                                                          chunk_s=opts.chunk_s))
    said = tuple(dict.fromkeys(r.warnings))
    for line in said:
        log.info("real-time identification window: %s", line)
    return r, said


def realtime_doc(models: rt_mod.Realtime, t0_ns: int) -> dict[str, Any]:
    """``summary.json`` ``realtime`` (docs/outputs.md): the first estimate's time and each
    identification's window, the time its models apply from, the time that allows for
    computing them and the wall time it took here (and whether within it), s from the
    first row, with each blade's error bands."""
    s = lambda t: round((t - t0_ns) * 1e-9, 6)  # noqa: E731
    return {
        "prefilter": "none: the elastic errors modelled (estimation.md §13.1)",
        "first_estimate_s": s(models.t_start_ns),
        "theta_track_omega_rad_s": round(models.omega_rad_s, 6),
        "theta_track_omega_assumed": models.speed_assumed,
        "identifications": [
            {"window_s": [s(ident.t_window_ns), s(ident.t_end_ns)],
             "applies_from_s": s(ident.t_from_ns),
             "allowance_s": round(ident.allowance_s, 6),
             "compute_s": round(ident.compute_s, 3),
             "within_allowance": bool(round(ident.compute_s, 3)
                                      <= round(ident.allowance_s, 6)),
             "warnings": list(ident.warnings),
             "sigma_scale": {str(k): {axis: [round(v, 4) for v in sc] for axis, sc in d.items()}
                             for k, d in ident.sigma_scale.items()},
             "rigid_model": {str(k): {axis: {"model": "periodic" if m.periodic else "jerk",
                                             "psd": float(f"{m.psd:.4g}")}
                                      for axis, m in axes.items()}
                             for k, axes in ident.axes.items()},
             "bands": {str(k): {axis: [{"freq_hz": round(b.freq_hz, 3),
                                        "damping": round(b.damping, 4), "rms_rad_s2": b.rms,
                                        "ratio_s2": b.ratio_s2} for b in m.bands]
                                for axis, m in axes.items()}
                       for k, axes in ident.axes.items()}}
            for ident in models.schedule],
    }


def reversed_spans(est: stream.Estimates, t0_ns: int, dt_s: float) -> list[dict[str, Any]]:
    """``summary.json`` ``realtime`` ``reversed`` (docs/outputs.md): each span over which
    the real-time estimator read an accelerometer channel the other way
    (:func:`.stream._oriented`, est. 13.5): blade, channel, the first and last rows', s
    from the first row. ``dt_s``: the rows' step (a span is a run of whole rows)."""
    s = lambda t: round((t - t0_ns) * 1e-9, 6)  # noqa: E731
    return [{"blade": k, "channel": c, "from_s": s(a), "to_s": s(b)}
            for k, bits in est.reversed.items() for j, c in enumerate(CHANNELS)
            for a, b in intervals(est.t_ns, (bits >> j) & 1 == 1, 1.5 * dt_s * 1e9)]


def lost_spans(est: stream.Estimates, t0_ns: int, t_start_ns: int, dt_s: float
               ) -> list[dict[str, Any]]:
    """``summary.json`` ``realtime`` ``lost`` (docs/outputs.md): each span, from the first
    estimate on, over which the real-time estimator had not a blade's lasers (its track
    not fresh: lost, invalid, stuck, est. 13.5) or not all four of its accelerometer
    channels (``channels``: the fewest it had), s from the first row. What it decided at
    each row, from the samples up to the row."""
    s = lambda t: round((t - t0_ns) * 1e-9, 6)  # noqa: E731
    live = est.t_ns >= t_start_ns
    gap = 1.5 * dt_s * 1e9
    out = []
    for k in est.source:
        gone = live & ~np.isin(est.source[k], (SRC_LASER, SRC_EXTRAP))
        out += [{"blade": k, "sensor": "laser", "from_s": s(a), "to_s": s(b)}
                for a, b in intervals(est.t_ns, gone, gap)]
        spans = intervals(est.t_ns, live & (est.channels[k] < len(CHANNELS)), gap)
        out += [{"blade": k, "sensor": "accel", "from_s": s(a), "to_s": s(b),
                 "channels": int(est.channels[k][i0:i1].min())}
                for (a, b), (i0, i1) in zip(spans, cons.rows_in(est.t_ns, spans), strict=True)]
    return out


def _reversed_notes(spans: list[dict[str, Any]]) -> list[Note]:
    return [Note(SensorFaultWarning,
                 f"blade {s['blade']}: accelerometer {s['channel']} read reversed by the "
                 f"real-time estimator from {s['from_s']:.3f} s to {s['to_s']:.3f} s "
                 "(its laser comparison, estimation.md §13.5)") for s in spans]


def _realtime_notes(doc: dict[str, Any]) -> list[Note]:
    """What the real-time mode found and assumed (``summary.json`` ``realtime``): the
    channels it read reversed, and the nominal rotor speed of the laser tracks, for want
    of the encoder's samples in the first ``START_S`` (est. 13.5c)."""
    notes = _reversed_notes(doc["reversed"])
    if not doc["theta_track_omega_assumed"]:
        return notes
    return notes + [Note(AssumptionWarning,
                 f"too few /rotor/azimuth samples in the first {rt_mod.START_S:g} s (or "
                 "a gap of a quarter turn between them): the "
                 "real-time laser tracks predict the 1/rev at the nominal speed "
                 f"{doc['theta_track_omega_rad_s']:g} rad/s (estimation.md §13.5)")]


def _filter_names(mode: str) -> tuple[str, str]:
    """Figure 4's name for the forward filter of a mode, and its note."""
    return (("real-time filter", "no prefilter, est. 13") if rt_mod.is_realtime(mode)
            else ("causal filter", "6-pole prefilter"))


def _pass_b_job(flight: Flight, cal: Calibration, inputs: FlightInputs, fits: Any,
                models: dict[str, tuple[Array, Array]], offsets: TrackOffsets,
                sigma: dict[int, dict[str, float]], opts: ReduceOptions,
                pfs: tuple[pf_mod.Prefilter, pf_mod.Prefilter]) -> PassB:
    """What every pass-B chunk needs: the fits, the mode's prefilter, the σ budgets and,
    in the real-time mode, its identified models (:func:`identify_realtime`)."""
    pf_off, pf_causal = pfs
    pf_mode = pf_off if opts.mode == "offline" else pf_causal
    rt = doc = None
    if rt_mod.is_realtime(opts.mode):  # the whole flight through the stream (est. 13.4)
        rt_models = identify_realtime(flight, inputs.cfg, cal, inputs, opts)
        su = stream.setup(inputs.cfg, cal, inputs.dt_s, inputs.tb.periods, rt_models)
        rt = stream.whole_flight(su, flight, inputs.t_ns)
        t0 = int(inputs.t_ns[0])
        doc = realtime_doc(rt_models, t0) | {
            "reversed": reversed_spans(rt, t0, inputs.dt_s),
            "lost": lost_spans(rt, t0, rt_models.t_start_ns, inputs.dt_s)}
    return PassB(inputs, fits.errs, fits.R, models, offsets, pf_mode, pf_causal,
                 {k: all(np.isfinite(fits.errs[k][c].scale_factor) for c in CHANNELS)
                  for k in fits.errs}, opts.baseline,
                 _budgets(inputs, fits, sigma, models, pf_mode), rt, doc)
