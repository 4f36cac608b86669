"""Per blade: the accelerometers' scale factors and biases (est. 3.1), the two systems
tested against each other and what they find excluded, then refitted (est. 10), the noise
of the corrected readings, and the measurement noise R (est. 4.3, 4.3a, 6.1).

This is the pipeline's first loop (docs/architecture.md): the consistency test needs the
first fit's residuals, and the second fit leaves out what it found. What it found then
leaves the flight's inputs too (:func:`exclude_inconsistent`): a laser interval loses the
blade's laser angles, an accelerometer interval that channel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.errors import AssumptionWarning, SensorFaultWarning
from rascal_reduce.core.processes import fork_map
from rascal_reduce.core.spill import Appender, Spill, release_mapped, windows
from rascal_reduce.estimation import consistency as cons
from rascal_reduce.estimation import faults as faults_mod
from rascal_reduce.estimation import noise
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation.accel_errors import (
    PLAUSIBLE_ABS_SCALE,
    AccelErrorEstimate,
    corrected_readings,
    correction,
    fit_scale_and_bias,
)
from rascal_reduce.estimation.evidence import Evidence
from rascal_reduce.estimation.inputs import AXES, FlightInputs
from rascal_reduce.estimation.measurements import (
    CHANNELS,
    derotated,
    hub_noise,
    pseudo_noise,
    states_from_pq,
)
from rascal_reduce.estimation.notes import Note
from rascal_reduce.estimation.rotor import RotorState
from rascal_reduce.estimation.setup import Chunk
from rascal_reduce.flightlog import schemas

Array = NDArray[Any]
#: the time over which an extrapolated laser angle's error is one error, not many (its
#: correlation time), in rotor revolutions: it follows the blade's position in the
#: calibration's space, which changes at 1/rev (cal. 2, est. 5.1)
EXTRAP_CORRELATION_REVS = 0.5
#: rows of scale-factor evidence kept per sensor for the report (evenly spaced)
EVIDENCE_SAMPLES = 4000
#: what is assumed, with a warning, where a noise level or θ cannot be measured
#: (est. 6.1): the simulator's accelerometer noise, a laser angle's 1e-4 rad, 0.2 rad
ASSUMED_ACCEL_VAR_M2_S4 = 0.05**2
ASSUMED_LASER_VAR_RAD2 = (1e-4) ** 2
ASSUMED_THETA_RAD = 0.2
#: the flown motion's spectrum is counted up to this multiple of the prefilter's corner
#: (est. 12.7): above it the two systems' records share content that is not the rigid
#: motion (measured: counted to 500 Hz, σ of β̈ became 10–50 times its error on the
#: acceptance flights, median |e|/σ 0.02–0.10)
MOTION_TOP_OF_CUTOFF = 2.0
#: where a blade's pseudo-measurement R came from (est. 6.1b; est. 4.3, 4.3a)
PSEUDO_IN_BAND, PSEUDO_FROM_SENSORS = "in_band", "sensor_floors"
#: an in-band reading above this many times the floors' R is not taken (est. 6.1b):
#: measured 0.06–1.54 times on the acceptance flights and two simulated ones
IN_BAND_MAX_OVER_FLOORS = 2.0
Window = tuple[Array, Array]  # a blade's measurements over the likelihood window, and R


@dataclass(frozen=True)
class BladeFits:
    """Every blade's fits.

    Attributes
    ----------
    errs : dict of blade to dict of channel to AccelErrorEstimate
    noise_var : dict of blade to dict of channel to float
        White-noise variance of each corrected reading, (m/s²)².
    R : dict of blade to dict of axis to ndarray (4, 4)
        Measurement noise of H_BLOCK's rows.
    windows : dict of axis to list of Window
        Measurements over the likelihood window, for the process-noise fit (est. 6.2).
    consistency : dict of blade to dict of channel to WindowedTest
    evidence : dict of blade to dict of channel to (t_ns, y, f)
        At most ``EVIDENCE_SAMPLES`` rows of the evidence, for the report.
    found : list of FaultInterval
        The consistency test's intervals (excluded from the second fit).
    operating : dict of blade to (float, float)
        The median θ (rad) and Ω² (rad²/s²) at which R was made (est. 4.3).
    pseudo_source : dict of blade to dict of axis to str
        Where the pseudo-measurements' R came from: ``PSEUDO_IN_BAND`` (read in band
        against the lasers, est. 6.1b) or ``PSEUDO_FROM_SENSORS`` (est. 4.3, 4.3a).
    motion : dict of blade to dict of axis to (f_hz, psd)
        The flown motion's spectrum from the laser angles over the noise window
        (``noise.motion_spectrum``, est. 12.7); empty arrays without lasers.
    """

    errs: dict[int, dict[str, AccelErrorEstimate]]
    noise_var: dict[int, dict[str, float]]
    R: dict[int, dict[str, Array]]
    windows: dict[str, list[Window]]
    consistency: dict[int, dict[str, cons.WindowedTest]]
    evidence: dict[int, dict[str, tuple[NDArray[np.int64], Array, Array]]]
    found: list[faults_mod.FaultInterval]
    operating: dict[int, tuple[float, float]]
    pseudo_source: dict[int, dict[str, str]]
    motion: dict[int, dict[str, tuple[Array, Array]]]


@dataclass(frozen=True)
class FitJob:
    """What each blade's fit task needs (plain data for a worker)."""

    inputs: FlightInputs
    ev: Evidence
    pf_off: pf_mod.Prefilter
    rot: RotorState  # over the noise chunk
    h: Array  # the hub force over the noise chunk
    win: slice  # the likelihood window within the noise chunk
    starts: NDArray[np.int64]  # the consistency windows' starts
    per_window: float  # evidence rows per consistency window


def fit_blades(inputs: FlightInputs, ev: Evidence, noise_chunk: Chunk, window_s: float,
               pf_off: pf_mod.Prefilter, workers: int) -> tuple[BladeFits, list[Note]]:
    """Per blade, in parallel: its fits (the module) and its measurements over the
    likelihood window (the middle ``window_s`` of the noise chunk)."""
    N = inputs.cfg.n_blades
    ch = noise_chunk
    _, rot, h = inputs.shared(ch)
    w = min(ch.core.stop - ch.core.start, int(window_s * inputs.fs_hz))
    a0 = ch.lo + (ch.core.stop - ch.core.start - w) // 2
    # the consistency windows stay clear of the flight's ends, where the evidence carries
    # the prefilter's edge transient
    edge_ns = int(2 * pf_off.settle_samples * inputs.dt_s * 1e9)
    starts = cons.window_starts(int(inputs.t_ns[0]) + edge_ns, int(inputs.t_ns[-1]) - edge_ns)
    per_window = cons.WINDOW_S / float(np.median(np.diff(ev.t_ns)) * 1e-9) if \
        ev.t_ns.size > 1 else 1.0
    job = FitJob(inputs, ev, pf_off, rot, h, slice(a0, a0 + w), starts, per_window)
    results = dict(zip(range(1, N + 1), fork_map(partial(fit_blade, job), N, workers),
                       strict=True))
    notes = [n for k, r in results.items() for n in _assumed_notes(inputs, k, r.assumed)]
    windows: dict[str, list[Window]] = {
        a: [(r.window[a], r.R[a]) for r in results.values() if np.isfinite(r.window[a]).any()]
        for a in AXES}
    return BladeFits({k: r.errs for k, r in results.items()},
                     {k: r.noise_var for k, r in results.items()},
                     {k: r.R for k, r in results.items()}, windows,
                     {k: r.tests for k, r in results.items()},
                     {k: _evidence_sample(ev, k) for k in results},
                     [f for r in results.values() for f in r.found],
                     {k: r.operating for k, r in results.items()},
                     {k: r.pseudo_source for k, r in results.items()},
                     {k: r.motion for k, r in results.items()}), notes


def _assumed_notes(inputs: FlightInputs, k: int, assumed: list[str]) -> list[Note]:
    what = {"theta": f"its median feathering angle ({ASSUMED_THETA_RAD} rad)",
            "beta": f"its laser flap noise (({ASSUMED_LASER_VAR_RAD2 ** 0.5:g} rad)²)",
            "zeta": f"its laser lag noise (({ASSUMED_LASER_VAR_RAD2 ** 0.5:g} rad)²)"}
    out = []
    for a in assumed:
        if not inputs.has(schemas.laser_topic(k)) and a in ("beta", "zeta"):
            continue  # no laser: its rows never occur
        out.append(Note(AssumptionWarning,
                        f"blade {k}: {what[a]} could not be measured and is assumed" if a in what
                        else f"blade {k}: accelerometer {a}'s noise floor could not be "
                             f"measured: ({ASSUMED_ACCEL_VAR_M2_S4 ** 0.5:g} m/s²)² assumed"))
    return out


def _evidence_sample(ev: Evidence, k: int) -> dict[str, tuple[NDArray[np.int64], Array, Array]]:
    out = {}
    for c in CHANNELS:
        y, f = ev.y[k][c], ev.f[k][c]
        rows = np.flatnonzero(np.isfinite(y) & np.isfinite(f))
        rows = rows[np.linspace(0, rows.size - 1, min(rows.size, EVIDENCE_SAMPLES)
                                ).astype(int)] if rows.size else rows
        out[c] = (ev.t_ns[rows], y[rows], f[rows])
        release_mapped()  # the channel's evidence pages (spilled)
    return out


@dataclass(frozen=True)
class BladeFit:
    """One blade's fits (a worker's result): its accelerometer errors, their noise, R, its
    measurements over the likelihood window per axis, what the consistency test found,
    the test, and what was assumed."""

    errs: dict[str, AccelErrorEstimate]
    noise_var: dict[str, float]
    R: dict[str, Array]
    window: dict[str, Array]
    found: list[faults_mod.FaultInterval]
    tests: dict[str, cons.WindowedTest]
    assumed: list[str]
    operating: tuple[float, float]  # the median θ, rad, and Ω², rad²/s², of R
    pseudo_source: dict[str, str]  # per axis, PSEUDO_IN_BAND or PSEUDO_FROM_SENSORS
    motion: dict[str, tuple[Array, Array]]  # per axis, the flown motion's spectrum


def fit_blade(job: FitJob, i: int) -> BladeFit:
    """Blade ``i + 1``'s :class:`BladeFit`."""
    k = i + 1
    inputs, ev = job.inputs, job.ev
    errs, found, tests = scale_factors(job, k)
    assumed: list[str] = []  # what the parent reports as assumed
    nv = reading_noise(job, k, errs, assumed)
    inp = ev.noise_inputs[k]
    z = inputs.blocks(k, inp, job.h, job.pf_off, errs)
    assert inp.prior is not None
    if np.isfinite(inp.prior.theta).any():
        th = float(np.nanmedian(inp.prior.theta))
    else:
        th = ASSUMED_THETA_RAD
        assumed.append("theta")
    w2 = float(np.nanmedian(job.rot.omega_rad_s)) ** 2
    R, source = measurement_noise(inputs, k, th, w2, nv, ev.laser_var.get(k, {}), assumed,
                                  pseudo_in_band(job, k, z, w2))
    return BladeFit(errs, nv, R, {a: z[a][job.win] for a in AXES}, found, tests, assumed,
                    (th, w2), source, flown_motion(job, k, raw_states(job, k, errs)))


def raw_states(job: FitJob, k: int, errs: dict[str, AccelErrorEstimate]) -> Array | None:
    """Blade k's pseudo-measurements ``(β, β̈, ζ, ζ̈)`` over the noise window before the
    prefilter (est. 4.1–4.2 without step 4): the accelerometers' own view of the motion
    at every frequency, elastic modes included."""
    inputs = job.inputs
    inp = job.ev.noise_inputs[k]
    if inp.raw is None or inp.prior is None:
        return None
    a = corrected_readings({c: inp.raw[c] for c in CHANNELS}, errs)
    e = inputs.cfg.rotor.hinge_offset_m
    PQ = derotated(a, inp.prior, inputs.cfg.accel_for(k), e, job.h)
    return states_from_pq(PQ, e, inp.prior.omega ** 2)


def _laser_rate_hz(inputs: FlightInputs, k: int) -> float:
    lt = schemas.laser_topic(k)
    return 1e9 / inputs.period(lt) if inputs.has(lt) else float("nan")


def flown_motion(job: FitJob, k: int, raw: Array | None) -> dict[str, tuple[Array, Array]]:
    """Blade k's flown flap and lag spectra over the noise window, from its laser angles
    inside the hangar grid and its accelerometers' raw pseudo-measurements
    (``noise.motion_spectrum``, est. 12.7); empty arrays without either."""
    inp = job.ev.noise_inputs[k]
    lv = job.ev.laser_var.get(k, {})
    rate = _laser_rate_hz(job.inputs, k)
    out = {}
    for j, (axis, name) in enumerate(zip(AXES, ("beta", "zeta"), strict=True)):
        v = lv.get(name, np.nan)
        if raw is None or not (np.isfinite(v) and rate > 0):
            out[axis] = (np.zeros(0), np.zeros(0))
            continue
        out[axis] = noise.motion_spectrum(
            inp.ang[:, j], raw[:, 2 * j], job.inputs.fs_hz, job.inputs.rev_hz,
            2 * v / rate, MOTION_TOP_OF_CUTOFF * job.pf_off.cutoff_hz)
    return out


def pseudo_in_band(job: FitJob, k: int, z: dict[str, Array], omega2: float
                   ) -> dict[str, Array | None]:
    """Blade k's pseudo-measurement noise per axis, read in band against its laser motion
    over the noise window (est. 6.1b; ``noise.pseudo_noise_in_band``), on the rows where
    its lasers are inside the hangar grid (elsewhere the prior is not the lasers');
    ``None`` where it cannot be read."""
    inputs = job.inputs
    inp = job.ev.noise_inputs[k]
    assert inp.prior is not None
    rate = _laser_rate_hz(inputs, k)
    lasers_in = np.isfinite(inp.ang[:, 0])
    out: dict[str, Array | None] = {}
    for axis, name in zip(AXES, ("beta", "zeta"), strict=True):
        e = z[axis][:, :2] - np.column_stack([getattr(inp.prior, name),
                                              getattr(inp.prior, f"{name}_ddot")])
        e[~lasers_in] = np.nan
        out[axis] = noise.pseudo_noise_in_band(
            e, omega2, inputs.fs_hz, inputs.rev_hz, job.pf_off.cutoff_hz,
            job.ev.laser_var.get(k, {}).get(name, np.nan), rate)
    return out


def scale_factors(job: FitJob, k: int) -> tuple[dict[str, AccelErrorEstimate],
                                                list[faults_mod.FaultInterval],
                                                dict[str, cons.WindowedTest]]:
    """The scale factors and biases of blade k (est. 3.1); the two systems against each
    other, sensor by sensor (est. 10); and what that finds left out of a second fit."""
    ev = job.ev

    def fit(c: str, drop: NDArray[np.bool_] | None = None) -> AccelErrorEstimate:
        y, f = ev.y[k][c], ev.f[k][c]
        use = np.isfinite(y) & np.isfinite(f)
        return fit_scale_and_bias(y, f, use if drop is None else use & ~drop, decimate=1)

    errs = {c: fit(c) for c in CHANNELS}
    tests = {c: cons.windowed_test(
        ev.t_ns, ev.y[k][c] - (errs[c].scale_factor * ev.f[k][c] + errs[c].bias_m_s2),
        errs[c].residual_rms_m_s2, job.starts, job.per_window) for c in CHANNELS
        if np.isfinite(errs[c].scale_factor)}
    found = cons.attribute(k, tests)
    if found:
        laser = [(f.start_ns, f.end_ns) for f in found if f.sensor == "laser"]
        for c in CHANNELS:
            spans = laser + [(f.start_ns, f.end_ns) for f in found if f.channel == c]
            if spans and c in tests:
                errs[c] = fit(c, cons.in_intervals(ev.t_ns, spans))
    return errs, found, tests


def reading_noise(job: FitJob, k: int, errs: dict[str, AccelErrorEstimate],
                  assumed: list[str]) -> dict[str, float]:
    """The white-noise variance of each corrected reading of blade k (est. 6.1)."""
    nv = {}
    for c in CHANNELS:
        v = job.ev.raw_var.get(k, {}).get(c, np.nan)
        # the in-band noise cannot exceed the in-band residual against the lasers (which
        # holds the laser side's errors too): its white equivalent bounds the floor where
        # vibration hides the white floor (est. 6.1)
        r = errs[c].residual_rms_m_s2
        v_band = r * r * job.inputs.fs_hz / (2.0 * job.pf_off.cutoff_hz)
        if np.isfinite(v_band) and v_band > 0:
            v = min(v, v_band) if np.isfinite(v) else v_band
        if not (np.isfinite(v) and v > 0):
            v = ASSUMED_ACCEL_VAR_M2_S4
            assumed.append(c)
        # the corrected reading (y − b)/k has the raw noise divided by k² (an excluded
        # channel's is never used)
        kk = correction(errs[c]).scale_factor
        nv[c] = v / kk**2 if np.isfinite(kk) else v
    return nv


def plausible_in_band(measured: Array, propagated: Array) -> bool:
    """Whether an in-band reading of the pseudo-measurements' noise (est. 6.1b) may stand
    for the propagated one: neither variance above ``IN_BAND_MAX_OVER_FLOORS`` times the
    sensors' floors allow. The floors already bound the in-band noise (est. 6.1); a
    reading far above them holds something that is not noise (a transient in the
    window: a step is broadband, so no median over bins rejects it)."""
    return bool(np.all(np.diag(measured) <= IN_BAND_MAX_OVER_FLOORS * np.diag(propagated)))


def measurement_noise(inputs: FlightInputs, k: int, theta_rad: float, omega2: float,
                      noise_var: dict[str, float], laser_var: dict[str, float],
                      assumed: list[str], measured: dict[str, Array | None] | None = None
                      ) -> tuple[dict[str, Array], dict[str, str]]:
    """R of H_BLOCK's rows per axis (est. 4.3, 4.3a, 6.1; cal. 2), at the noise window's
    median θ and Ω², and per axis where its pseudo-measurement block came from: the
    in-band reading ``measured`` where it stands (est. 6.1b, ``PSEUDO_IN_BAND``), else
    propagated from the sensors' floors and the hub force's noise (est. 4.3, 4.3a,
    ``PSEUDO_FROM_SENSORS``)."""
    e = inputs.cfg.rotor.hinge_offset_m
    pseudo = dict(zip(AXES, pseudo_noise(inputs.cfg.accel_for(k), e, theta_rad, omega2,
                                         noise_var), strict=True))
    source = {}
    for axis, Rh in zip(AXES, hub_noise(e, omega2, inputs.hub.var), strict=True):
        pseudo[axis] = pseudo[axis] + Rh
        m = (measured or {}).get(axis)
        source[axis] = PSEUDO_FROM_SENSORS
        if m is not None and plausible_in_band(m, pseudo[axis]):
            pseudo[axis], source[axis] = m, PSEUDO_IN_BAND
    R = {}
    bc = inputs.cal.blades[k]
    lt = schemas.laser_topic(k)
    # an extrapolated angle's error is one error over its correlation time: as that
    # many independent samples, each has that many times its variance (cal. 2)
    n_corr = EXTRAP_CORRELATION_REVS * inputs.fs_hz / inputs.rev_hz
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        Rb = np.zeros((4, 4))
        Rb[:2, :2] = pseudo[axis]
        lv = laser_var.get(name, np.nan)
        # a laser slower than the time base enters it at every row, interpolated: its
        # information per second is its own rate's, so each row carries the variance
        # times the ratio of the rates (est. 6.1)
        lv *= max(1.0, inputs.fs_hz * inputs.period(lt) * 1e-9) if inputs.has(lt) else 1.0
        if not (np.isfinite(lv) and lv > 0):
            lv = ASSUMED_LASER_VAR_RAD2
            assumed.append(name)
        Rb[2, 2] = lv
        ext = bc.angles[name].extrapolation_rms_rad
        Rb[3, 3] = Rb[2, 2] + (ext**2 * n_corr if np.isfinite(ext) else np.inf)
        R[axis] = Rb
    return R, source


# --------------------------------------------------------------------------- the loop's end


def exclude_inconsistent(inputs: FlightInputs, found: list[faults_mod.FaultInterval],
                         faults: list[dict[str, Any]], spill: Spill | None = None
                         ) -> tuple[FlightInputs, list[dict[str, Any]], list[Note]]:
    """What the consistency test found, excluded from pass B and reported: a laser
    interval loses the blade's laser angles (θ is rebuilt from the other blades), an
    accelerometer interval that channel. A spike of the same sensor inside the interval
    is its onset or its end (a step looks like a spike to the per-channel detector):
    it is reported as part of the inconsistency, not on its own.

    Returns the new inputs, the new fault records (sorted) and the notes. The laser
    angles without the intervals are written window by window, to ``spill`` when given:
    one copy per blade, whatever the number of intervals."""
    faults = list(faults)
    health, lasers = dict(inputs.health), dict(inputs.lasers)
    notes = []
    spans: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for f in found:
        def onset(g: dict[str, Any], f: faults_mod.FaultInterval = f) -> bool:
            return (g["kind"] == "spike" and g["blade"] == f.blade and g["sensor"] == f.sensor
                    and f.channel in ("*", g["channel"])
                    and f.start_ns <= g["start_ns"] and g["end_ns"] <= f.end_ns)

        faults = [g for g in faults if not onset(g)]
        faults.append(f.to_dict())
        notes.append(Note(SensorFaultWarning,
                          f"blade {f.blade}: {f.sensor} "
                          f"{'lasers' if f.channel == '*' else f.channel} inconsistent with the "
                          f"other system from {f.start_ns} to {f.end_ns} ns; excluded"))
        key = (schemas.laser_topic(f.blade), "*") if f.sensor == "laser" else \
            (schemas.accel_topic(f.blade), f.channel)
        spans.setdefault(key, []).append((f.start_ns, f.end_ns))
    for (topic, channel), sp in spans.items():
        k = schemas.blade_of_topic(topic)
        assert k is not None
        t = inputs.flight.topics[topic].t_ns
        if channel == "*":
            rows = cons.rows_in(t, sp)
            lasers[k] = replace(lasers[k], **{a: _blanked(getattr(lasers[k], a), rows, spill)
                                              for a in _LASER_ARRAYS})
        else:
            h = health[(topic, channel)]
            health[(topic, channel)] = replace(h, exclude=h.exclude | cons.in_intervals(t, sp))
    faults.sort(key=fault_order)
    return inputs.excluding(health, lasers), faults, notes


#: the laser angles' float arrays (LaserAngles), blanked where excluded
_LASER_ARRAYS = ("beta", "zeta", "theta", "excess", "extrapolated")


def _blanked(a: Array, rows: list[tuple[int, int]], spill: Spill | None,
             window: int = 1 << 16) -> Array:
    """``a`` (along axis 0) with NaN in ``rows``, copied window by window (into ``spill``
    when given)."""
    out = Appender(spill)
    for w0, w1, _, _ in windows(a.shape[0], window):
        part = np.array(a[w0:w1])
        for i0, i1 in rows:
            if i0 < w1 and i1 > w0:
                part[max(i0, w0) - w0:min(i1, w1) - w0] = np.nan
        out.append(part)
    return out.done()


def check_corrections(inputs: FlightInputs, errs: dict[int, dict[str, AccelErrorEstimate]],
                      faults: list[dict[str, Any]]
                      ) -> tuple[FlightInputs, list[dict[str, Any]], list[Note]]:
    """Every accelerometer's correction (accel_errors.correction): a reversed sensor is a
    fault corrected by its negative k, an implausible one a fault excluded from pass B,
    one without evidence an assumption; each with a note."""
    t0, t1 = int(inputs.t_ns[0]), int(inputs.t_ns[-1])
    faults = list(faults)
    health = dict(inputs.health)
    notes = []
    for k in sorted(errs):
        at = schemas.accel_topic(k)
        if not inputs.has(at):
            continue
        for c in CHANNELS:
            e = errs[k][c]
            corr = correction(e)
            if corr.status == "reversed":
                faults.append({"blade": k, "sensor": "accel", "channel": c,
                               "start_ns": t0, "end_ns": t1, "kind": "reversed"})
                notes.append(Note(SensorFaultWarning,
                                  f"blade {k}: accelerometer {c} reads reversed (scale factor "
                                  f"{e.scale_factor:.3f}): wired or mounted backwards; "
                                  "corrected by its own negative scale factor"))
            elif corr.status == "implausible":
                faults.append({"blade": k, "sensor": "accel", "channel": c,
                               "start_ns": t0, "end_ns": t1,
                               "kind": "implausible_scale_factor"})
                h = health[(at, c)]
                health[(at, c)] = replace(h, exclude=np.ones_like(h.exclude))
                lo, hi = PLAUSIBLE_ABS_SCALE
                notes.append(Note(SensorFaultWarning,
                                  f"blade {k}: accelerometer {c} has a scale factor of "
                                  f"{e.scale_factor:.3g}, outside the plausible {lo:g} ≤ |k| ≤ "
                                  f"{hi:g} (a wrong sensor, range or amplifier, not a "
                                  "calibration error): the channel is excluded"))
            elif corr.status == "not_fitted":
                notes.append(Note(AssumptionWarning,
                                  f"blade {k}: accelerometer {c}'s scale factor could not be "
                                  "fitted (no laser evidence): its readings are used "
                                  "uncorrected, k = 1 and b = 0 assumed"))
    faults.sort(key=fault_order)
    return inputs.excluding(health), faults, notes


def fault_order(f: dict[str, Any]) -> tuple[Any, ...]:
    """The order of ``summary.json`` ``faults``: start, blade, sensor, channel."""
    return (f["start_ns"], f["blade"], f["sensor"], f["channel"])
