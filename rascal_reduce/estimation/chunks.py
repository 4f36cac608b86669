"""Pass B: every blade's filter and smoother on every chunk, their health, and the
tip-path plane (estimation.md §5, §7, §8).

Each chunk's filter starts from its first margin row; its initial error has died out
(below 1e-15) by the core, so the chunks are independent and need no state from one
another: they run in worker processes, each given the plain data of :class:`PassB`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import rows_finite
from rascal_reduce.core.processes import fork_map
from rascal_reduce.core.spill import release_mapped
from rascal_reduce.estimation import consistency as cons
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation import stream
from rascal_reduce.estimation.accel_errors import AccelErrorEstimate
from rascal_reduce.estimation.align import MAX_GAP_PERIODS, interp_gapped, sharing_stencils
from rascal_reduce.estimation.filtering import (
    Models,
    estimate,
    estimate_with_sigma,
    settling_rows,
)
from rascal_reduce.estimation.inputs import LASER_COUNTS, BladeInputs, FlightInputs
from rascal_reduce.estimation.measurements import CHANNELS
from rascal_reduce.estimation.rebuild import (
    SOURCES,
    SRC_EXTRAP,
    SRC_LASER,
    TrackOffsets,
    prior_angles,
    rebuilder,
)
from rascal_reduce.estimation.rotor import RotorState
from rascal_reduce.estimation.setup import Chunk
from rascal_reduce.estimation.uncertainty import SIGMA_COLUMNS, SigmaBudget, blade_sigma
from rascal_reduce.physics import mbc
from rascal_reduce.physics.accel_model import BladeMotion
from rascal_reduce.physics.frames import blade_azimuth

Array = NDArray[Any]
OUT_COLUMNS = ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot")
#: the laser-measured flap and lag inside the hangar grid (the calibration equations
#: alone, no filter): the seed paper's figure 4 sets them against the estimates
LASER_COLUMNS = ("laser_beta", "laser_zeta")
#: health codes of ``health.parquet`` (outputs.md)
HEALTH_OK, HEALTH_DEGRADED, HEALTH_FAILED = 0, 1, 2
HEALTH_NAMES = ("ok", "degraded", "failed")
#: the stretch of the middle chunk on which the causal filter runs too (figure 4 and the
#: causal delay), s: about 26 rotor revolutions
FIGURE_S = 6.0
#: grid rows beyond a chunk's core that the output rows' interpolation may read
OUT_PAD = 4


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
        Per blade, ``OUT_COLUMNS`` (best estimates), their 1-σ ``SIGMA_COLUMNS``, the
        laser angles ``LASER_COLUMNS``, ``laser_status`` and
        ``accel_status`` (int8 health codes), ``theta_source`` and, with ``baseline``,
        ``laser_only_beta`` … (shape (m,) each).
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
class FigureTraces:
    """Over the middle of the middle chunk (``FIGURE_S``), per blade: the laser, causal
    and smoothed flap (figure 4, the causal delay); the smoothed one ``None`` in the
    causal mode."""

    t_ns: NDArray[np.int64]
    blades: dict[int, tuple[Array, Array, Array | None]]
    sigma: dict[int, Array]  # the smoothed (or, causal, the filtered) flap's 1-σ


@dataclass(frozen=True)
class ChunkOut:
    """What one pass-B chunk task returns to the parent."""

    result: ChunkResult
    counts: dict[int, dict[str, int]]
    health_s: dict[int, dict[str, Array]]  # blade -> system -> seconds per status code
    figure: FigureTraces | None


@dataclass(frozen=True)
class PassB:
    """What every pass-B chunk needs: the inputs and the fits (plain data)."""

    inputs: FlightInputs
    errs: dict[int, dict[str, AccelErrorEstimate]]
    R: dict[int, dict[str, Array]]
    models: Models
    track: TrackOffsets
    pf: pf_mod.Prefilter  # the mode's prefilter
    pf_causal: pf_mod.Prefilter
    calibrated: dict[int, bool]  # every channel of the blade has a finite scale factor
    baseline: bool
    budgets: dict[int, SigmaBudget]  # the errors beyond the white-noise model (est. 12)
    realtime: stream.Estimates | None = None  # the real-time mode's, on the grid (est. 13)
    realtime_doc: dict[str, Any] | None = None  # its identifications, for summary.json


def pass_b_chunks(inputs: FlightInputs, chunks: list[Chunk], margin: int,
                  R: dict[int, dict[str, Array]], models: Models
                  ) -> tuple[list[Chunk], int | None]:
    """Pass B's chunks: the same cores with ``margin`` rows each side, and a margin of
    :func:`.filtering.settling_rows` at an edge where a sensor is lost within the normal
    margin: the filter there settles at the rate of the remaining measurements, more
    slowly than with every sensor (estimation.md §8). Returns them and the long margin
    (``None`` when no edge needed it: it is computed only then)."""
    n = inputs.t_ns.size
    out, lost = [], []
    for c in chunks:
        lo, hi = max(0, c.core.start - margin), min(n, c.core.stop + margin)
        out.append(Chunk(c.core, slice(lo, hi)))
        lost.append((lo > 0 and inputs.sensors_lost(lo, c.core.start),
                     hi < n and inputs.sensors_lost(c.core.stop, hi)))
        release_mapped()  # the edges' pages of every topic's times
    if not any(a or b for a, b in lost):
        return out, None
    long_margin = settling_rows(R, models, inputs.fs_hz)
    for i, (c, (lost_lo, lost_hi)) in enumerate(zip(out, lost, strict=True)):
        lo, hi = c.ext.start, c.ext.stop
        if lost_lo:
            lo = max(0, min(lo, c.core.start - long_margin))
        if lost_hi:
            hi = min(n, max(hi, c.core.stop + long_margin))
        out[i] = Chunk(c.core, slice(lo, hi))
    return out, long_margin


def pass_b(job: PassB, chunks: list[Chunk], mid: int, workers: int) -> Iterator[ChunkOut]:
    """The chunks' results, in time order, as the workers finish them."""
    return fork_map(partial(chunk_b, job, chunks, mid), len(chunks), workers)


@sharing_stencils
def chunk_b(job: PassB, chunks: list[Chunk], mid: int, i: int) -> ChunkOut:
    """Pass B on chunk ``i``: every blade's filter and smoother, and the tip-path plane."""
    inputs, ch = job.inputs, chunks[i]
    N = inputs.cfg.n_blades
    t, rot, h = inputs.shared(ch)
    if job.realtime is not None:  # what a flight computer has at each row (est. 13.2)
        r = realtime_rows(job.realtime, t)
        rot = RotorState(*(np.ascontiguousarray(job.realtime.rotor[r, j]) for j in range(3)))
    m = ch.core.stop - ch.core.start
    lo = ch.lo
    # the output rows of this chunk (the accelerometers' own clock, est. 1.2)
    t_out = inputs.tb.output_rows(ch)
    same = t_out.size == m and np.array_equal(t_out, t[lo:lo + m])
    # every blade's laser angles first (a blade's lost angles are rebuilt from the
    # others'); its readings and prior motion only while that blade is reduced
    base = {k: inputs.blade_inputs(k, ch, t, rot, count=True) for k in range(1, N + 1)}
    rb = rebuilder(inputs.cal, N, job.track, base)
    blades: dict[int, dict[str, Array]] = {}
    padded: dict[int, dict[str, Array]] = {}
    health_s: dict[int, dict[str, Array]] = {}
    traces: dict[int, tuple[Array, Array, Array | None]] = {}
    laser_ok: dict[int, NDArray[np.bool_]] = {}
    for k in range(1, N + 1):
        a_prior, theta_source, prior_sigma = prior_angles(rb, k)
        inp = inputs.with_readings(k, base[k], t, a_prior)
        blades[k], padded[k], laser_ok[k] = blade_b(job, ch, k, inp, h, t,
                                                    (theta_source, prior_sigma), same)
        health_s[k] = {system: np.bincount(blades[k][f"{system}_status"], minlength=len(
            HEALTH_NAMES)) * inputs.dt_s for system in ("laser", "accel")}
        health_s[k]["theta_source"] = np.bincount(blades[k]["theta_source"], minlength=len(
            SOURCES)) * inputs.dt_s
        if i == mid:
            traces[k] = figure_traces(job, ch, k, inp, h, blades[k]["beta"])
        del inp  # this blade's readings and prior motion are done with
    omega = rot.omega_rad_s[lo:lo + m]
    if same:
        psi = rot.psi_rad[lo:lo + m]
    else:  # onto the output rows (est. 1.2)
        for k in range(1, N + 1):
            laser_ok[k] = to_output_rows(blades[k], padded[k], t, lo, m, t_out,
                                         inputs.dt_s, laser_ok[k])
        rot_out = inputs.track.at(t_out)
        psi, omega = rot_out.psi_rad, rot_out.omega_rad_s
    tpp = tip_path_plane(blades, psi, omega, N, job.calibrated, laser_ok)
    fw = figure_rows(m, inputs.dt_s)
    figure = FigureTraces(t[lo:lo + m][fw], traces,
                          {k: blades[k]["beta_sigma"][fw] for k in traces}) if i == mid else None
    return ChunkOut(ChunkResult(ch.core.start, t_out, psi, omega, blades, tpp),
                    {k: base[k].counts for k in range(1, N + 1)}, health_s, figure)


def blade_b(job: PassB, ch: Chunk, k: int, inp: BladeInputs, h: Array, t: NDArray[np.int64],
            prior: tuple[Array, Array], same: bool
            ) -> tuple[dict[str, Array], dict[str, Array], NDArray[np.bool_]]:
    """Blade k on a chunk: its estimates over the core (``OUT_COLUMNS``, their 1-σ
    ``SIGMA_COLUMNS``, health codes, θ's source), the estimates and σ over the core and
    ``OUT_PAD`` rows each side where the output rows are not the grid (for their
    interpolation), and where its lasers were valid. ``prior``: θ's source and the prior
    angles' 1-σ (:func:`.rebuild.prior_angles`)."""
    theta_source, prior_sigma = prior
    inputs = job.inputs
    causal = job.pf.mode == "causal"
    lo, m = ch.lo, ch.core.stop - ch.core.start
    pad = padded_core(lo, m, t.size)
    if job.realtime is not None:
        rtr = realtime_rows(job.realtime, t)
        est, z = realtime_states(job.realtime, k, rtr)
    else:
        z = inputs.blocks(k, inp, h, job.pf, job.errs[k])
        blank_record_ends(z, ch, inputs.t_ns.size, job.pf)
        est = axis_states(job, k, z, not causal)
    grid = rows_finite(inp.ang)
    if job.realtime is None and not causal and not grid.all():
        # outside the grid the prior motion is not the lasers': refined once from the
        # estimates themselves (est. 4.6)
        assert inp.prior is not None
        inp = replace(inp, prior=refined_prior(inp.prior, grid, est))
        z0, z = z, inputs.blocks(k, inp, h, job.pf, job.errs[k])
        blank_record_ends(z, ch, inputs.t_ns.size, job.pf)
        est = axis_states(job, k, z, True, known=(z0, est))
    out: dict[str, Array] = {}
    padded: dict[str, Array] = {}
    model_sigma: dict[str, Array] = {}
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        F, Q = job.models[axis]
        xp, model_sigma[axis] = est[axis][0][pad], est[axis][1][pad]
        x = xp[lo - pad.start:lo - pad.start + m]
        # contiguous copies of the core: the chunk's state arrays are freed at once
        out[name], out[f"{name}_dot"], out[f"{name}_ddot"] = (
            np.ascontiguousarray(x[:, j]) for j in range(3))
        if not same:
            padded[name] = xp
        if job.baseline:  # the laser-only smoother, for the accuracy tables
            zl = z[axis].copy()
            zl[:, :2] = np.nan
            xl = estimate(F, Q, job.R[k][axis], zl, inputs.dt_s, True)
            for j, suffix in enumerate(("", "_dot", "_ddot")):
                out[f"laser_only_{name}{suffix}"] = xl[lo:lo + m, j]
                if not same:
                    padded[f"laser_only_{name}{suffix}"] = xl[pad, j]
    assert inp.prior is not None and inp.raw is not None
    theta = inp.prior.theta
    theta = pf_mod.apply(job.pf_causal, theta) if causal else theta
    theta_noise = None  # θ's own noise at each row where not the smoother's (est. 13.6)
    if job.realtime is not None:
        theta, theta_noise = (v[rtr] for v in job.realtime.theta[k])
    out["theta"] = theta[lo:lo + m]
    for j, col in enumerate(LASER_COLUMNS):
        out[col] = np.ascontiguousarray(inp.ang[lo:lo + m, j])
        if not same:
            padded[col] = inp.ang[pad, j]
    if not same:
        padded["theta"] = theta[pad, None]
    # health (outputs.md): 0 ok, 1 degraded, 2 failed, per system and sample; the
    # lasers are degraded where extrapolated within the margin (cal. 2)
    las_ok = rows_finite(inp.ang[lo:lo + m])
    las_ext = rows_finite(inp.ang_margin[lo:lo + m])
    if job.realtime is not None:  # what the real-time estimator had (est. 13.5)
        src = job.realtime.source[k][rtr]
        las_ok, las_ext = src[lo:lo + m] == SRC_LASER, src[lo:lo + m] == SRC_EXTRAP
        theta_source = src
    out["laser_status"] = np.where(las_ok, HEALTH_OK, np.where(
        las_ext, HEALTH_DEGRADED, HEALTH_FAILED)).astype(np.int8)
    out["theta_source"] = np.ascontiguousarray(theta_source[lo:lo + m])
    core = slice(lo - pad.start, lo - pad.start + m)
    out.update(blade_sigma(job.budgets[k], {a: s[core] for a, s in model_sigma.items()}, out,
                           las_ok, las_ext & ~las_ok, prior_sigma[lo:lo + m],
                           inp.rot.omega_rad_s[lo:lo + m],
                           {a: rows_finite(z[a][lo:lo + m, :3]) for a in ("flap", "lag")},
                           None if theta_noise is None else theta_noise[lo:lo + m]))
    n_acc = sum(np.isfinite(inp.raw[c][lo:lo + m]).astype(np.int8) for c in CHANNELS) \
        if job.realtime is None else job.realtime.channels[k][rtr][lo:lo + m]
    hub_assumed = cons.in_intervals(t[lo:lo + m], inputs.hub.gaps)
    out["accel_status"] = np.where((n_acc == len(CHANNELS)) & ~hub_assumed, HEALTH_OK, np.where(
        n_acc == 0, HEALTH_FAILED, HEALTH_DEGRADED)).astype(np.int8)
    return out, padded, np.isfinite(inp.ang[lo:lo + m, 0])


def realtime_states(est: stream.Estimates, k: int, rows: slice
                    ) -> tuple[dict[str, tuple[Array, Array]], dict[str, Array]]:
    """Blade k's real-time states and 1-σ per axis on ``rows``, and the measurement
    columns the outputs' availability reads (α, α̈ and the laser's α)."""
    states = {a: (est.states[k][a][0][rows], est.states[k][a][1][rows]) for a in ("flap", "lag")}
    z = {a: np.column_stack([states[a][0][:, :1], states[a][0][:, 2:3],
                             est.ang[k][rows, j:j + 1]])
         for j, a in enumerate(("flap", "lag"))}
    return states, z


def realtime_rows(est: stream.Estimates, t: NDArray[np.int64]) -> slice:
    """The rows of the real-time estimates (on the whole grid) that are a chunk's ``t``."""
    i = int(np.searchsorted(est.t_ns, t[0]))
    return slice(i, i + t.size)


def axis_states(job: PassB, k: int, z: dict[str, Array], smooth: bool,
                known: tuple[dict[str, Array], dict[str, tuple[Array, Array]]] | None = None
                ) -> dict[str, tuple[Array, Array]]:
    """Blade k's states (n, 3) and their white-noise 1-σ (n, 3) per axis, from its
    measurement blocks ``z`` (:func:`.filtering.estimate_with_sigma`). ``known``: blocks
    already estimated and their result; an axis whose measurements are available on the
    same rows keeps its σ, which depends on nothing else (est. 12.0)."""
    out = {}
    for axis in ("flap", "lag"):
        F, Q = job.models[axis]
        R, dt = job.R[k][axis], job.inputs.dt_s
        if known is not None and np.array_equal(np.isfinite(known[0][axis]),
                                                np.isfinite(z[axis])):
            out[axis] = (estimate(F, Q, R, z[axis], dt, smooth), known[1][axis][1])
        else:
            out[axis] = estimate_with_sigma(F, Q, R, z[axis], dt, smooth)
    return out


def refined_prior(prior: BladeMotion, grid: NDArray[np.bool_],
                  est: dict[str, tuple[Array, Array]]) -> BladeMotion:
    """The prior motion x̂ with the estimated β, β̇, β̈, ζ, ζ̇, ζ̈ where the lasers are not
    inside the hangar grid (est. 4.6). There x̂ was rebuilt from the other blades or
    extrapolated, and its error enters the known input (est. 4.0) through the products
    with the motion, chiefly the Coriolis terms ``2Ω(r−e)ββ̇`` and ``−2Ω(r−e)βζ̇``
    (physics.md eqs. 2.8–2.9); the estimates, from the blade's own accelerometers, are an
    order of magnitude closer. θ stays its source's."""
    repl = {}
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        x = est[axis][0]
        for j, suffix in enumerate(("", "_dot", "_ddot")):
            use = ~grid & np.isfinite(x[:, j])
            repl[name + suffix] = np.where(use, x[:, j], getattr(prior, name + suffix))
    return replace(prior, **repl)


def figure_traces(job: PassB, ch: Chunk, k: int, inp: BladeInputs, h: Array, beta: Array
                  ) -> tuple[Array, Array, Array | None]:
    """Blade k's laser, causal and smoothed flap over the figure rows: the causal filter
    runs on the middle of this chunk, from the chunk's margin before it, which the filter
    needs to settle (the chunk's own lead-in of ``lo`` rows)."""
    lo, m = ch.lo, ch.core.stop - ch.core.start
    fw = figure_rows(m, job.inputs.dt_s)
    laser_beta = inp.ang[lo:lo + m, 0]
    if job.pf.mode == "causal" or job.realtime is not None:
        return laser_beta[fw], beta[fw], None
    sub = slice(fw.start, lo + fw.stop)  # rows of the extended chunk
    zc = job.inputs.blocks(k, inp.rows(sub), h[sub], job.pf_causal, job.errs[k])["flap"]
    F, Q = job.models["flap"]
    xc = estimate(F, Q, job.R[k]["flap"], zc, job.inputs.dt_s, False)[lo:lo + fw.stop - fw.start]
    return laser_beta[fw], xc[:, 0], beta[fw]


def to_output_rows(b: dict[str, Array], padded: dict[str, Array], t: NDArray[np.int64],
                   lo: int, m: int, t_out: NDArray[np.int64], dt_s: float,
                   laser_ok: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """A blade's columns moved from the grid onto the output rows (est. 1.2), in place:
    the states interpolated, the codes from the nearest grid row. Returns ``laser_ok`` on
    the output rows."""
    t_pad = t[padded_core(lo, m, t.size)]
    for name in ("beta", "zeta", "theta"):
        cols = (name,) if name == "theta" else (name, f"{name}_dot", f"{name}_ddot")
        vals = interp_gapped(t_pad, padded[name], t_out, MAX_GAP_PERIODS * dt_s * 1e9) \
            if padded[name].size else None
        for j, col in enumerate(cols):
            b[col] = np.full(t_out.size, np.nan) if vals is None else \
                np.ascontiguousarray(vals[:, j])
    near = np.clip(np.searchsorted(t[lo:lo + m], t_out, side="left"), 0, m - 1)
    # the codes, and the σ (a step where a sensor is lost must not ring), from the
    # nearest grid row
    for col in ("laser_status", "accel_status", "theta_source", *SIGMA_COLUMNS):
        b[col] = b[col][near]
    # the laser angles (and the laser-only smoother's states) linear between the grid
    # rows, over the padded core like the states: an output row past the core's last grid
    # row lies between it and the next chunk's first, not on it; in seconds from the
    # padded core's start (ns since the epoch lose 256 ns to a float)
    t0 = int(t_pad[0])
    x_out, x_pad = (t_out - t0) * 1e-9, (t_pad - t0) * 1e-9
    for col in [c for c in b if c.startswith(("laser_only_", *LASER_COLUMNS))]:
        b[col] = np.interp(x_out, x_pad, padded[col])
    return laser_ok[near]


def tip_path_plane(blades: dict[int, dict[str, Array]], psi: Array, omega: Array, N: int,
                   calibrated: dict[int, bool], laser_ok: dict[int, NDArray[np.bool_]]
                   ) -> dict[str, Array]:
    """The multi-blade coordinates of a chunk (estimation.md §7). A blade on its
    accelerometers alone enters them only if they were calibrated against its lasers;
    without a scale factor, its flap carries an unknown error of up to tens of percent."""
    psi_k = np.column_stack([blade_azimuth(psi, k, N) for k in range(1, N + 1)])

    def stack(col: str) -> Array:
        return np.column_stack([blades[k][col] for k in range(1, N + 1)])

    used = np.column_stack([np.isfinite(blades[k]["beta"]) & (calibrated[k] | laser_ok[k])
                            for k in range(1, N + 1)])
    trig = (np.cos(psi_k), np.sin(psi_k))
    tpp = mbc.tpp_from_blades(stack("beta"), stack("zeta"), stack("beta_dot"),
                              stack("zeta_dot"), psi_k, omega, used=used, trig=trig)
    sigma = {c: stack(f"{c}_sigma") for c in ("beta", "zeta", "beta_dot", "zeta_dot")}
    tpp.update(mbc.tpp_sigma(sigma, tpp, psi_k, omega, used, trig))
    return tpp


def padded_core(lo: int, m: int, n: int) -> slice:
    """A chunk's core rows (``m`` from ``lo``) with ``OUT_PAD`` rows each side, within its
    ``n`` extended rows: what the output rows' interpolation reads."""
    return slice(max(lo - OUT_PAD, 0), min(lo + m + OUT_PAD, n))


def figure_rows(m: int, dt_s: float) -> slice:
    """The rows of figure 4 within a core of ``m`` rows: its middle ``FIGURE_S`` (all of
    it if shorter)."""
    w = min(m, int(FIGURE_S / dt_s))
    return slice((m - w) // 2, (m - w) // 2 + w)


def blank_record_ends(z: dict[str, Array], ch: Chunk, n: int, pf: pf_mod.Prefilter) -> None:
    """The pseudo-measurements within the prefilter's settling length of the flight's first
    and last rows are missing, as next to a gap (est. 3): the zero-phase filter's output
    there leans on its padding, not on data. (The causal filter has only the start.)
    In place, on the blocks just made."""
    s = pf.settle_samples
    for zz in z.values():
        if ch.ext.start == 0:
            zz[:s, :2] = np.nan
        if ch.ext.stop == n and pf.mode == "offline":
            zz[zz.shape[0] - s:, :2] = np.nan


__all__ = ["LASER_COLUMNS", "LASER_COUNTS", "ChunkOut", "ChunkResult", "FigureTraces", "PassB"]
