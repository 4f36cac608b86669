"""Lost laser angles from the best other source (estimation.md §4.5).

This is the pipeline's second loop (docs/architecture.md): the other blades' laser
angles, through the multi-blade coordinates (mbc.py, estimation.md §7), give a blade
whose lasers are lost its β, ζ and θ back, and so its de-rotation, prior motion and
output θ. One number per blade and angle, its track offset from the others' fit, is
measured over the whole flight (:func:`track_offsets`) so that every chunk rebuilds the
same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import rows_finite
from rascal_reduce.core.spill import release_mapped, windows
from rascal_reduce.estimation.align import MAX_GAP_PERIODS, interp_gapped
from rascal_reduce.estimation.inputs import BladeInputs, FlightInputs
from rascal_reduce.flightlog import schemas
from rascal_reduce.physics import mbc
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.frames import blade_azimuth

Array = NDArray[Any]
#: where a blade's prior angles (and its output θ) come from, per sample (est. 4.5)
SOURCES = ("laser", "extrapolated", "rebuilt", "extrapolated_far", "none")
SRC_LASER, SRC_EXTRAP, SRC_REBUILT, SRC_FAR, SRC_NONE = range(len(SOURCES))
NAMES = ("beta", "zeta", "theta")


@dataclass(frozen=True)
class TrackOffsets:
    """Per (blade, angle index), the blade's mean offset from the other blades' fit and
    the 1-σ of a rebuilt angle: only for the blades whose lasers are lost somewhere."""

    offsets: dict[tuple[int, int], float]
    sigma: dict[tuple[int, int], float]


def track_offsets(inputs: FlightInputs, max_rows: int = 4_000) -> TrackOffsets:
    """Each blade's track offset from the other blades' multi-blade fit (estimation.md
    §4.5): the mean of (its angle − the fit) where it and at least three others are inside
    the grid, over the whole flight, on at most ``max_rows`` evenly spaced rows of the time
    base (the mean of 4000 has an error of about 2e-6 rad, against a scatter of 1e-4); and
    the standard deviation about it, the 1-σ of a rebuilt angle. One number each per
    blade and angle (β, ζ, θ), the same whatever the chunking; only for the blades whose
    lasers are lost somewhere, and none with fewer than 4 blades.

    A blade without a laser topic has no offset of its own: 0, with a 1-σ that adds the
    spread of the other blades' offsets to their scatter (and a warning says so)."""
    N = inputs.cfg.n_blades
    if N < 4:
        return TrackOffsets({}, {})
    have = [k for k in range(1, N + 1) if k in inputs.lasers]
    needs = [k for k in range(1, N + 1) if _lost_somewhere(inputs, k)]
    if not needs or len(have) < 3:
        return TrackOffsets({}, {})
    t = inputs.t_ns[::max(1, inputs.t_ns.size // max_rows)].copy()
    psi = np.concatenate([inputs.track.at(t[a:a + _BATCH]).psi_rad
                          for a in range(0, t.size, _BATCH)])
    release_mapped()
    psi_k = np.column_stack([blade_azimuth(psi, k, N) for k in range(1, N + 1)])
    cols = [_sparse_angles(inputs, k, t) for k in range(1, N + 1)]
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
        if k in inputs.lasers:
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
    return TrackOffsets({key: v for key, v in offsets.items() if key[0] in needs},
                        {key: v for key, v in sigma.items() if key[0] in needs})


def _sparse_angles(inputs: FlightInputs, k: int, t: NDArray[np.int64]) -> Array:
    """Blade k's laser angles aligned at the sparse times ``t`` (est. 1.1), from the
    samples around each time only: ``_NEAR`` each side, the stencil's four and the runs
    and gaps it looks at, so that the alignment is the whole record's without reading
    it (the record may be hours of spilled samples)."""
    lt_name = schemas.laser_topic(k)
    if lt_name not in inputs.flight.topics or k not in inputs.lasers:
        return np.full((t.size, 3), np.nan)
    lt = inputs.flight.topics[lt_name].t_ns
    la = inputs.lasers[k]
    out = []
    for a in range(0, t.size, _BATCH):  # a batch at a time, its pages given back
        tb = t[a:a + _BATCH]
        i = np.searchsorted(lt, tb)
        idx = np.unique(np.clip(i[:, None] + np.arange(-_NEAR, _NEAR)[None, :], 0,
                                lt.size - 1))
        ang = np.column_stack([la.beta[idx], la.zeta[idx], la.theta[idx]])
        out.append(interp_gapped(np.asarray(lt[idx]), ang, tb,
                                 MAX_GAP_PERIODS * inputs.period(lt_name)))
        release_mapped()
    return np.concatenate(out) if out else np.full((0, 3), np.nan)


#: samples each side of a sparse time that :func:`_sparse_angles` reads, and the sparse
#: times of one batch
_NEAR, _BATCH = 8, 256


def _lost_somewhere(inputs: FlightInputs, k: int, window: int = 1 << 16) -> bool:
    """Whether blade k's laser angles are missing anywhere: an invalid or excluded
    sample, a gap, or a record that stops short of the time base (window by window)."""
    if k not in inputs.lasers:
        return True
    lt = inputs.flight.topics[schemas.laser_topic(k)].t_ns
    gap = MAX_GAP_PERIODS * inputs.period(schemas.laser_topic(k))
    t = inputs.t_ns
    # beyond its ends by more than half a gap, the alignment gives no angle
    if lt[0] > t[0] + gap / 2 or lt[-1] < t[-1] - gap / 2:
        return True
    beta = inputs.lasers[k].beta
    return any(not np.isfinite(beta[a:b]).all() or (np.diff(lt[max(a - 1, 0):b]) > gap).any()
               for a, b, _, _ in windows(lt.size, window))


@dataclass(frozen=True)
class Rebuilder:
    """Every blade's prior angles on one chunk, with lost laser angles from the best other
    source (see :meth:`angles`)."""

    cal: Calibration
    n_blades: int
    track: TrackOffsets
    inputs: dict[int, BladeInputs]
    grid: NDArray[np.bool_]  # (n, N): inside the hangar grid
    own: Array  # (n, N, 3): each blade's own best angles, inside the grid or the margin
    var: Array  # (n, N, 3): their variances
    psi_k: Array  # (n, N)


def rebuilder(cal: Calibration, n_blades: int, track: TrackOffsets,
              inputs: dict[int, BladeInputs]) -> Rebuilder:
    """The :class:`Rebuilder` of a chunk's blade inputs."""
    N = n_blades
    grid = np.column_stack([rows_finite(inputs[k].ang) for k in range(1, N + 1)])  # (n, N)
    # each blade's own best angles, for the others' fit: inside the grid, else within the
    # margin; and their variances
    own = np.stack([np.where(np.isfinite(inputs[k].ang), inputs[k].ang, inputs[k].ang_margin)
                    for k in range(1, N + 1)], axis=1)
    var = np.full(own.shape, np.nan)
    for j, k in enumerate(range(1, N + 1)):
        bc = cal.blades.get(k)
        if bc is None:
            continue
        for i, name in enumerate(NAMES):
            sig = bc.sigma_rad(name, np.where(grid[:, j], 0.0, inputs[k].excess))
            var[:, j, i] = np.where(np.isfinite(own[:, j, i]), sig * sig, np.nan)
    psi_k = np.column_stack([inputs[k].psi_k for k in range(1, N + 1)])
    return Rebuilder(cal, N, track, inputs, grid, own, var, psi_k)


def prior_angles(rb: Rebuilder, k: int) -> tuple[Array, Array, Array]:
    """Blade k's prior angles (β, ζ, θ) (n, 3), θ's source per sample (``SOURCES``) and
    the 1-σ (n, 3) of each angle's source outside the grid (NaN inside it, where the
    blade's own laser angles are used).

    Inside the hangar grid the blade's own laser angles are used. Elsewhere, per sample
    and angle, the candidate with the smallest 1-σ error:

    * the laser angles extrapolated within the calibration's margin (cal. 2), with the
      extrapolation test's error;
    * the other blades' multi-blade fit, where at least three of them are inside the
      grid, plus the blade's own track offset from that fit (:func:`track_offsets`), with
      the scatter about it;
    * beyond the margin, the extrapolated calibration, with its growing error
      (:meth:`.BladeCalibration.sigma_rad`).

    The angles feed the prior and the de-rotation, and θ is the output's. The laser
    measurement rows stay as :meth:`.FlightInputs.blocks` makes them, so beyond the
    margin a blade's flap and lag come from its accelerometers alone.
    """
    inp = rb.inputs[k]
    n = inp.ang.shape[0]
    source = np.where(rb.grid[:, k - 1], SRC_LASER, SRC_NONE).astype(np.int8)
    rows = ~rb.grid[:, k - 1]
    sigma = np.full((n, 3), np.nan)
    if not rows.any():
        return inp.ang, source, sigma
    a_prior = inp.ang.copy()
    bc = rb.cal.blades.get(k)
    r = np.flatnonzero(rows)
    for i, name in enumerate(NAMES):
        best = np.full(n, np.inf)
        val = np.full(n, np.nan)
        src = np.full(n, SRC_NONE, np.int8)
        cands = []
        if bc is not None:
            sig = bc.sigma_rad(name, inp.excess)
            margin = np.isfinite(inp.ang_margin[:, i])
            far = ~margin & np.isfinite(inp.ang_any[:, i])
            cands += [(margin, inp.ang_margin[:, i], sig, SRC_EXTRAP),
                      (far, inp.ang_any[:, i], sig, SRC_FAR)]
        if rb.n_blades >= 4 and (k, i) in rb.track.sigma:
            reb = np.full(n, np.nan)
            v = rb.var[r, :, i]
            reb[r] = mbc.rebuild_blade(rb.own[r, :, i], rb.psi_k[r], k,
                                       rb.track.offsets[(k, i)], weights=1.0 / v)
            # the scatter about the fit, and the worst error among the others used
            others = np.delete(v, k - 1, axis=1)
            worst = np.full(n, np.nan)
            worst[r] = np.nanmax(np.where(np.isfinite(others), others, -np.inf), axis=1)
            sig_r = np.sqrt(rb.track.sigma[(k, i)] ** 2 + np.maximum(worst, 0.0))
            cands.append((np.isfinite(reb), reb, sig_r, SRC_REBUILT))
        for ok, v_, sig_, code in cands:
            # the smallest σ wins; a source of unknown σ only where there is no other
            better = rows & ok & np.isfinite(v_) & ((sig_ < best) | (src == SRC_NONE))
            best[better], val[better], src[better] = sig_[better], v_[better], code
        a_prior[rows, i] = val[rows]
        sigma[rows, i] = np.where(np.isfinite(val[rows]), best[rows], np.nan)
        if i == 2:
            source[rows] = src[rows]
    return a_prior, source, sigma
