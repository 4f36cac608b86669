"""A blade's inputs on a chunk of the time base: its laser angles, their laser-derived
motion and its accelerometer readings, aligned (estimation.md §1, §3; calibration.md,
cal. 2), and its measurement blocks (est. 4, eq. 2.11).

:class:`FlightInputs` is what every later stage reads of a flight once it has been
screened: the decoded topics, the configuration and calibration, the time base, the
rotor track, the hub force, each channel's health and each blade's calibrated lasers. It
is frozen: a stage that changes what is excluded (the consistency test) makes a new one
(:meth:`FlightInputs.excluding`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import rows_finite
from rascal_reduce.estimation import laser_motion
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation.accel_errors import AccelErrorEstimate, corrected_readings
from rascal_reduce.estimation.align import MAX_GAP_PERIODS, interp_gapped, topic_window
from rascal_reduce.estimation.hub import HubForce
from rascal_reduce.estimation.measurements import CHANNELS, derotated, pseudo_measurements
from rascal_reduce.estimation.rotor import RotorState, RotorTrack
from rascal_reduce.estimation.screening import Health
from rascal_reduce.estimation.setup import Chunk
from rascal_reduce.estimation.timebase import TimeBase
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics import calibration as cal_mod
from rascal_reduce.physics.accel_model import BladeMotion
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AircraftConfig
from rascal_reduce.physics.frames import blade_azimuth

Array = NDArray[Any]
#: per blade, what the laser samples were (outputs.md ``lasers``)
LASER_COUNTS = ("laser_samples", "laser_invalid", "laser_extrapolated", "laser_outside_envelope")
AXES = ("flap", "lag")


@dataclass(frozen=True)
class BladeInputs:
    """One blade's inputs on the rows of a chunk (shape (n, …) each).

    Attributes
    ----------
    ang : ndarray, shape (n, 3)
        Laser β, ζ, θ inside the hangar grid (NaN elsewhere).
    ang_margin : ndarray, shape (n, 3)
        Laser angles extrapolated within the calibration's margin (cal. 2), NaN inside
        the grid and beyond the margin.
    ang_any : ndarray, shape (n, 3)
        Every valid sample's angles, extrapolated however far.
    excess : ndarray, shape (n,)
        How far beyond the grid, in margins (0 inside).
    counts : dict of str to int
        ``LASER_COUNTS`` of the laser samples in the chunk's core.
    psi_k : ndarray
        The blade's azimuth.
    rot : RotorState
    raw : dict of channel to ndarray, optional
        The accelerometers' raw readings (a saturated one NaN).
    prior : BladeMotion, optional
        The laser-derived motion x̂ (smoothed angles and their rates).
    """

    ang: Array
    ang_margin: Array
    ang_any: Array
    excess: Array
    counts: dict[str, int]
    psi_k: Array
    rot: RotorState
    raw: dict[str, Array] | None = None
    prior: BladeMotion | None = None

    def rows(self, sub: slice) -> BladeInputs:
        """The readings, prior motion and angles on the rows ``sub`` only."""
        assert self.raw is not None and self.prior is not None
        return replace(self, ang=self.ang[sub], ang_margin=self.ang_margin[sub],
                       raw={c: v[sub] for c, v in self.raw.items()},
                       prior=self.prior.rows(sub))


@dataclass(frozen=True)
class FlightInputs:
    """What every stage after the screening reads of one flight (see the module)."""

    flight: Flight
    cfg: AircraftConfig
    cal: Calibration
    tb: TimeBase
    track: RotorTrack
    hub: HubForce
    health: Health
    lasers: dict[int, cal_mod.LaserAngles]
    rev_hz: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rev_hz", self.track.omega_bar / (2 * np.pi))

    @property
    def t_ns(self) -> NDArray[np.int64]:
        return self.tb.t_ns

    @property
    def fs_hz(self) -> float:
        return self.tb.fs_hz

    @property
    def dt_s(self) -> float:
        return self.tb.dt_s

    def period(self, topic: str) -> float:
        """Nominal sample period of a topic, ns."""
        return self.tb.periods[topic]

    def has(self, topic: str) -> bool:
        return topic in self.flight.topics

    # ------------------------------------------------------------------ what is excluded

    def excluding(self, health: Health | None = None,
                  lasers: dict[int, cal_mod.LaserAngles] | None = None) -> FlightInputs:
        """The same inputs with new channel health or laser angles (more excluded)."""
        return replace(self, health=self.health if health is None else health,
                       lasers=self.lasers if lasers is None else lasers)

    def clean(self, topic: str, ch: str, rows: slice = slice(None)) -> Array:
        """A channel's samples with every faulted sample set NaN (excluded)."""
        x = self.flight.topics[topic].fields[ch][rows]
        h = self.health.get((topic, ch))
        return x if h is None else np.where(h.exclude[rows], np.nan, x)

    def sensors_lost(self, a: int, b: int) -> bool:
        """Whether any blade loses a laser sample, or an accelerometer channel a sample,
        between rows ``a`` and ``b`` of the time base (a fault, a gap, or no topic)."""
        t0, t1 = int(self.t_ns[a]), int(self.t_ns[min(b, self.t_ns.size) - 1])
        for k in range(1, self.cfg.n_blades + 1):
            for topic in (schemas.laser_topic(k), schemas.accel_topic(k)):
                td = self.flight.topics.get(topic)
                if td is None:
                    return True
                w = topic_window(td, t0, t1, 0.0)
                if td.t_ns[w].size < 2 or np.diff(td.t_ns[w]).max() > \
                        MAX_GAP_PERIODS * self.period(topic):
                    return True
                if topic == schemas.laser_topic(k):
                    if not np.isfinite(self.lasers[k].beta[w]).all():
                        return True
                elif any(self.health[(topic, c)].exclude[w].any() for c in CHANNELS):
                    return True
        return False

    # ------------------------------------------------------------------ on a chunk

    def shared(self, ch: Chunk, sub: slice = slice(None)
               ) -> tuple[NDArray[np.int64], RotorState, Array]:
        """Time base, rotor state and hub specific force over a chunk's extended rows
        (every row, or the rows ``sub`` of them)."""
        t = self.t_ns[ch.ext][sub]
        return t, self.track.at(t), self.hub.at(t)

    def laser_window(self, k: int, t: NDArray[np.int64]
                     ) -> tuple[NDArray[np.int64], Array, slice, float] | None:
        """Blade k's laser samples around times ``t``: their times, angles (n, 3), rows and
        nominal period (ns); ``None`` without a laser topic."""
        lt = schemas.laser_topic(k)
        if lt not in self.flight.topics:
            return None
        td = self.flight.topics[lt]
        per = self.period(lt)
        w = topic_window(td, int(t[0]), int(t[-1]), 2 * MAX_GAP_PERIODS * per)
        la = self.lasers[k]
        return td.t_ns[w], np.column_stack([la.beta[w], la.zeta[w], la.theta[w]]), w, per

    def blade_inputs(self, k: int, ch: Chunk, t: NDArray[np.int64], rot: RotorState,
                     count: bool) -> BladeInputs:
        """Laser angles of blade k on a chunk, without readings or motion (the caller
        adds them when it needs them: :meth:`with_readings`)."""
        n = t.size
        psi_k = blade_azimuth(rot.psi_rad, k, self.cfg.n_blades)
        counts = dict.fromkeys(LASER_COUNTS, 0)
        win = self.laser_window(k, t)
        if win is not None:
            laser_t, laser_ang, w, per = win
            la_all = self.lasers[k]
            gap = MAX_GAP_PERIODS * per
            ang = interp_gapped(laser_t, laser_ang, t, gap)
            # beyond the grid (cal. 2): within the margin (the grid's samples included, so
            # that a time between a sample inside and one beyond has a value), and every
            # valid sample with how far beyond it lies
            ext = la_all.extrapolated[w]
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
            if count:
                counts = self._laser_counts(ch, laser_t, la_all, w)
        else:
            ang = ang_margin = np.full((n, 3), np.nan)
            ang_any = np.full((n, 4), np.nan)
        # a sample inside the grid is not also an extrapolated one
        ang_margin[rows_finite(ang)] = np.nan
        return BladeInputs(ang, ang_margin, ang_any[:, :3], np.maximum(ang_any[:, 3], 0.0),
                           counts, psi_k, rot)

    def _laser_counts(self, ch: Chunk, laser_t: NDArray[np.int64], la: cal_mod.LaserAngles,
                      w: slice) -> dict[str, int]:
        """Each laser sample is counted by the chunk whose core holds it."""
        t0 = self.t_ns[ch.core.start]
        t1 = self.t_ns[ch.core.stop - 1] if ch.core.stop < self.t_ns.size else np.inf
        first = ch.core.start == 0
        inside = ((laser_t >= t0) | first) & ((laser_t < t1) if np.isfinite(t1) else True)
        return {"laser_samples": int(inside.sum()),
                "laser_invalid": int((la.invalid[w] & inside).sum()),
                "laser_extrapolated": int((la.in_margin(w) & inside).sum()),
                "laser_outside_envelope": int((la.outside_envelope[w] & inside).sum())}

    def with_readings(self, k: int, inp: BladeInputs, t: NDArray[np.int64],
                      ang_prior: Array | None = None) -> BladeInputs:
        """``inp`` with blade k's raw readings at ``t`` and the laser-derived motion x̂
        from ``ang_prior`` (default: its own laser angles)."""
        prior = laser_motion.motion_on_grid(inp.ang if ang_prior is None else ang_prior,
                                            self.dt_s, inp.rot, inp.psi_k, self.rev_hz)
        return replace(inp, raw=self.accelerometers(k, t), prior=prior)

    def sparse_motion(self, k: int, t: NDArray[np.int64], rot: RotorState) -> BladeMotion:
        """Laser-derived motion of blade k at sparse times ``t`` (pass A).

        The motion is computed on a uniform grid at the laser's own rate, from the
        samples at their true times (:func:`.laser_motion.motion_at`), then interpolated:
        cheaper than :meth:`with_readings` when ``t`` is much sparser than the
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
        w = topic_window(td, int(t[0]), int(t[-1]), 2 * MAX_GAP_PERIODS * per)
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

    def blocks(self, k: int, inp: BladeInputs, h: Array, pf: pf_mod.Prefilter,
               errs: dict[str, AccelErrorEstimate]) -> dict[str, Array]:
        """Measurements ``[pseudo α, pseudo α̈, laser α, extrapolated laser α]`` of both axes
        (est. 4, eq. 2.11; cal. 2), the readings corrected by ``errs`` (est. 3.3)."""
        assert inp.raw is not None and inp.prior is not None
        geo = self.cfg.accel_for(k)
        e = self.cfg.rotor.hinge_offset_m
        corrected = corrected_readings({c: inp.raw[c] for c in CHANNELS}, errs)
        # offline, the cross-axis terms from the readings in band (est. 4.1b); the causal
        # mode keeps the readings, whose prefiltered residual would lag the prior
        PQ = derotated(corrected, inp.prior, geo, e, h,
                       pf if pf.mode == "offline" else None)
        pm = pseudo_measurements(PQ, inp.prior, geo, e, pf)
        ang, ext = inp.ang, inp.ang_margin
        if pf.mode == "causal":  # keep the sensors time-aligned: the lasers pass it too
            ang, ext = pf_mod.apply(pf, ang[:, :2]), pf_mod.apply(pf, ext[:, :2])
        return {"flap": np.column_stack([pm.z_flap, ang[:, 0], ext[:, 0]]),
                "lag": np.column_stack([pm.z_lag, ang[:, 1], ext[:, 1]])}
