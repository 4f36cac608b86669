"""Pass A: each accelerometer's reading against the specific force its blade's laser
motion predicts, over the whole flight (est. 3.3), and the noise floors of the readings
and the lasers (est. 6.1).

The comparison runs at about 100 Hz: every D-th sample of the readings and of the
laser-derived motion. The readings hold vibration well above 50 Hz (higher modes, hub
vibration), so they are first low-passed at full rate (zero phase, flat to 1e-7 in the
prefilter's band) and only then decimated; the laser-derived motion is smoothed at 30 Hz
and is sampled directly. Both sides then get the same prefilter, designed for the lower
rate (est. 3.3).

Tasks, in worker processes: one per chunk (its evidence) and one per blade (its inputs
on the noise window and their noise floors). Each gets plain data (:class:`PassA`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.processes import fork_map
from rascal_reduce.core.spill import Appender, Spill
from rascal_reduce.estimation import consistency as cons
from rascal_reduce.estimation import noise
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation.align import sharing_stencils
from rascal_reduce.estimation.inputs import BladeInputs, FlightInputs
from rascal_reduce.estimation.measurements import CHANNELS, predicted_readings
from rascal_reduce.estimation.setup import Chunk
from rascal_reduce.flightlog import schemas

Array = NDArray[Any]
#: order of pass A's anti-alias filter before decimating the readings (Butterworth, zero
#: phase, at 0.4 of the decimated rate): flat to 2e-5 at 2.5/rev, and 6e-4 of the power
#: that folds onto the band
AA_ORDER = 4


@dataclass(frozen=True)
class Evidence:
    """Pass A's findings, per blade: readings ``y`` and laser-predicted specific forces
    ``f`` per channel at times ``t_ns`` (about 100 Hz, faults excluded), the readings'
    white-noise variances, the lasers' noise variances, and the inputs over the noise
    window."""

    t_ns: NDArray[np.int64]
    y: dict[int, dict[str, Array]]
    f: dict[int, dict[str, Array]]
    raw_var: dict[int, dict[str, float]]
    laser_var: dict[int, dict[str, float]]
    noise_inputs: dict[int, BladeInputs]


@dataclass(frozen=True)
class PassA:
    """What a pass-A task needs: the inputs, the decimation and its two filters."""

    inputs: FlightInputs
    chunks: list[Chunk]
    noise_chunk: Chunk
    D: int
    pf_a: pf_mod.Prefilter
    aa: pf_mod.Prefilter | None


def pass_a(inputs: FlightInputs, chunks: list[Chunk], noise_chunk: Chunk,
           pf_off: pf_mod.Prefilter, workers: int, spill: Spill | None = None) -> Evidence:
    """Scale-factor evidence (est. 3.3) from every chunk; noise levels (est. 6.1) from the
    inputs of a window at the middle of the flight, the same whatever the chunking. The
    evidence (about 100 Hz, the whole flight) goes to ``spill`` when given."""
    N = inputs.cfg.n_blades
    D = max(1, int(inputs.fs_hz // 100))
    pf_a = pf_mod.design("offline", inputs.fs_hz / D, pf_off.order, pf_off.cutoff_hz)
    aa = pf_mod.design("offline", inputs.fs_hz, AA_ORDER, 0.4 * inputs.fs_hz / D) \
        if D > 1 else None
    job = PassA(inputs, chunks, noise_chunk, D, pf_a, aa)
    ys = {k: {c: Appender(spill) for c in CHANNELS} for k in range(1, N + 1)}
    fs = {k: {c: Appender(spill) for c in CHANNELS} for k in range(1, N + 1)}
    raw_var: dict[int, dict[str, float]] = {}
    laser_var: dict[int, dict[str, float]] = {}
    noise_inputs: dict[int, BladeInputs] = {}
    times = Appender(spill)
    for i, res in enumerate(fork_map(partial(_task, job), len(chunks) + N, workers)):
        if i < len(chunks):
            times.append(res[0])
            for k, per in res[1].items():
                for c, (y, f) in per.items():
                    ys[k][c].append(y)
                    fs[k][c].append(f)
        else:
            k = i - len(chunks) + 1
            noise_inputs[k], raw_var[k], laser_var[k] = res
    return Evidence(times.done(np.int64),
                    {k: {c: ys[k][c].done() for c in CHANNELS} for k in ys},
                    {k: {c: fs[k][c].done() for c in CHANNELS} for k in fs},
                    raw_var, laser_var, noise_inputs)


def _task(job: PassA, i: int) -> Any:
    if i < len(job.chunks):
        return chunk_evidence(job, job.chunks[i])
    return noise_levels(job.inputs, job.noise_chunk, i - len(job.chunks) + 1)


@sharing_stencils
def chunk_evidence(job: PassA, ch: Chunk) -> tuple[NDArray[np.int64],
                                                   dict[int, dict[str, tuple[Array, Array]]]]:
    """One chunk's evidence: per blade and channel, the prefiltered reading and the
    prefiltered laser prediction over its core, every D-th row of the time base."""
    inputs, D = job.inputs, job.D
    e = inputs.cfg.rotor.hinge_offset_m
    sub = slice((-ch.ext.start) % D, None, D)  # rows on the global grid of every D-th
    t, rot, h = inputs.shared(ch, sub)
    t_full = inputs.t_ns[ch.ext]
    hub_assumed = cons.in_intervals(t, inputs.hub.gaps)
    rows = np.arange(ch.ext.start, ch.ext.stop)[sub]
    keep = (rows >= ch.core.start) & (rows < ch.core.stop)
    out = {}
    for k in range(1, inputs.cfg.n_blades + 1):
        prior = inputs.sparse_motion(k, t, rot)
        raw = inputs.accelerometers(k, t_full)
        if job.aa is not None:
            raw = {c: pf_mod.apply(job.aa, v)[sub] for c, v in raw.items()}
        pred = predicted_readings(prior, inputs.cfg.accel_for(k), e, h)
        if hub_assumed.any():  # no evidence where the hub force is assumed (faults.md)
            pred = {c: np.where(hub_assumed, np.nan, v) for c, v in pred.items()}
        out[k] = {c: (pf_mod.apply(job.pf_a, raw[c])[keep],
                      pf_mod.apply(job.pf_a, pred[c])[keep]) for c in CHANNELS}
    return t[keep], out


@sharing_stencils
def noise_levels(inputs: FlightInputs, noise_chunk: Chunk, k: int
                 ) -> tuple[BladeInputs, dict[str, float], dict[str, float]]:
    """Blade k's inputs over the noise window, its readings' white-noise variances and
    its lasers' (est. 6.1)."""
    t_n, rot_n, _ = inputs.shared(noise_chunk)
    inp = inputs.with_readings(k, inputs.blade_inputs(k, noise_chunk, t_n, rot_n, count=False),
                               t_n)
    assert inp.raw is not None
    # below 0.3 fs: scattered samples aligned onto the time base lose some of their
    # white noise to the interpolation near the Nyquist rate (est. 1.1, 6.1)
    raw_var = {c: noise.white_noise_variance(inp.raw[c], inputs.fs_hz, 7 * inputs.rev_hz,
                                             0.3 * inputs.fs_hz) for c in CHANNELS}
    # the lasers' floors from their own record at their own times, the whole of it
    # (at most 2^17 samples), so that lasers lost over the noise window still get theirs
    lv = {}
    if k in inputs.lasers:
        lt = inputs.flight.topics[schemas.laser_topic(k)].t_ns
        with noise.shared_residual_stencils():  # the three angles' valid samples agree
            for name in ("beta", "zeta", "theta"):
                lv[name] = noise.noise_sigma(getattr(inputs.lasers[k], name), lt) ** 2
    return inp, raw_var, lv
