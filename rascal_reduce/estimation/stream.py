"""The real-time estimator as a flight computer runs it: blocks of samples in, the
estimates of the rows they complete out (docs/estimation.md §13.4).

:func:`step` is a pure function of the carried :class:`State`, one block's samples and
the block's rows; every filter's state, every sensor's newest sample and the azimuth's
count of turns are carried from block to block, so that a flight cut into blocks of any
length gives the estimates of the whole flight reduced as one block (to the rounding of
the recursion: angles 1e-12 rad, accelerations 1e-9 rad/s²; ``tests/test_stream.py``).
``run --mode realtime`` is this function over the whole flight in long blocks
(:func:`whole_flight`); :class:`Stream` wraps it for a caller that keeps no state of its
own.

Nothing here reads a sample after the row it estimates, nor any statistic of the whole
flight: the nominal sample periods and the grid are the recorder's configuration, the
models (:class:`Setup`) come from the recorded past (:func:`.reduce.identify_realtime`).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from rascal_reduce.core.arrays import rows_all
from rascal_reduce.estimation import kalman
from rascal_reduce.estimation import realtime as rt
from rascal_reduce.estimation.accel_errors import correction
from rascal_reduce.estimation.filtering import MAX_BLIND_SAMPLES
from rascal_reduce.estimation.hub import FIELDS as HUB_FIELDS
from rascal_reduce.estimation.measurements import (
    CHANNELS,
    derotated,
    flip_effects,
    states_from_pq,
)
from rascal_reduce.estimation.rebuild import SRC_EXTRAP, SRC_LASER, SRC_NONE, SRC_REBUILT
from rascal_reduce.estimation.screening import LASER_DISTANCES
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics import calibration as cal_mod
from rascal_reduce.physics import mbc
from rascal_reduce.physics.accel_model import G_M_S2, BladeMotion
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AccelerometerConfig, AircraftConfig
from rascal_reduce.physics.frames import blade_azimuth

log = logging.getLogger(__name__)

Array = NDArray[Any]

#: a block of at most this many rows takes the stacked affine scan, a longer one goes in
#: chunks of this many rows (:func:`_chunked`): the two agree to 1e-12 (tests/test_stream.py)
SCAN_ROWS = 64
#: ``run --mode realtime`` steps through the flight in blocks of this many rows (65 s at
#: 1 kHz): the working arrays of a block, not of the flight (est. 13.4)
WHOLE_BLOCK_ROWS = 1 << 16
#: the hub force's newest samples carried to the next block: a reading's age reaches back
#: at most ``MAX_AGE_PERIODS`` accelerometer periods, a few hub samples
HUB_CARRY = 8
#: a laser whose three distances, or an accelerometer channel, repeat the sample
#: before's exactly this many times running is stuck from there: a frozen recorder
#: value. On the acceptance flights (float recordings) no healthy sample repeats its
#: predecessor even once: 158 040 laser and 1 196 156 accelerometer samples. The
#: latency: that many samples (8 ms at 500 Hz, 8 ms at 1 kHz). The minimum run: a
#: quantised channel's is longer (below)
STUCK_REPEATS_LASER = 4
STUCK_REPEATS_ACCEL = 8
#: the run that a quantised channel, whose noise is near one count, reaches by chance:
#: a run of n exact repeats is stuck only if a healthy channel with the repeat share p
#: of its last 10 000 samples or so reaches it with a chance of at most this per
#: sample, pⁿ ≤ ``STUCK_FALSE_ALARM`` (one in 17 hours of 16 channels at 1 kHz), and at
#: least the minimum above; a float recording (p = 0) keeps the minimum (faults.md)
STUCK_FALSE_ALARM = 1e-9
#: the window: the ``REPEAT_BUCKETS`` whole buckets of ``REPEAT_BUCKET`` samples before a
#: sample's own, and its own to the sample (10 240 to 11 264 samples), counted by the
#: samples' own numbers, so that any cutting into blocks gives the same window
REPEAT_BUCKET = 1024
REPEAT_BUCKETS = 10
#: before this many samples are counted, the share is taken as at least one half (a
#: run of 30): a quantised channel must not be lost in its first second
REPEAT_PRIOR_SAMPLES = 200
#: θ's multi-blade coordinates (13.5b) are tracked by the jerk model of this spectral
#: density, (rad/s³)²/Hz: the swashplate's motion, far slower than a blade's θ, which
#: turns it at 1/rev. Not fitted: in a trial on a1's and a3's laser tracks the blades' θ
#: erred least at 10 to 100 and 15–25 % more at 1000; a2's least at 1 to 10
#: (docs/estimation.md §13.5)
THETA_MBC_PSD = 100.0
#: a coordinate's measurement noise, as a share of the lasers' θ sample noise variance
#: (the mean over the blades of the lasers' own models)
THETA_MBC_NOISE_SHARE = 1.0
#: the time constant of a blade's θ offset from the others' swashplate, s (est. 13.5)
THETA_OFFSET_S = 1.0
#: a blade's laser track is its prior motion while its newest sample is at most this
#: many laser periods old; beyond, the other blades' (est. 13.5)
FRESH_PERIODS = 2.0
#: a blade's laser tracks predict on without a sample for this share of a revolution at
#: the nominal speed, and ``MAX_BLIND_SAMPLES`` rows at least (a 263-Hz grid's quarter
#: revolution is 15 rows), before they break (est. 13.5d); every other filter breaks
#: after ``MAX_BLIND_SAMPLES`` rows. The tracks' prediction is the prior motion of the known
#: inputs and of θ's swashplate where no blade ahead had its lasers (a pull-up takes every
#: blade's beyond the calibration at one azimuth, for 60–80 ms on the project's simulated
#: pull-up); their σ says nothing beyond ``MAX_BLIND_SAMPLES`` rows (NaN)
TRACK_HORIZON_REV = 0.25
#: the rotor filter's ψ is read from a new whole-turn reference every this long, ns
PSI_EPOCH_NS = 100_000_000
#: the ICD's hub force without the topic: the stationary vertical shaft, m/s² (S axes)
HUB_STATIC = (0.0, 0.0, G_M_S2)
AXES = ("flap", "lag")
ANGLES = ("flap", "lag", "theta")

# --------------------------------------------------------------------------- one filter


#: a row's phase: the rows since the previous row with a laser (or the one sensor of the
#: rotor's and the swashplate's filters), 1 … PHASES − 1; ``PHASES`` is "that many or
#: more", where the rows between have reached their own steady state (est. 13.2b)
PHASES = MAX_BLIND_SAMPLES + 1
#: the phase's place in a gain code, above the availability mask's and the age bin's
PHASE_CODE = 16 * rt.BIN_CODES


@dataclass(frozen=True)
class Carry:
    """One filter's state after a block: ``x`` after its last row, the rows since its
    last measurement, whether it has an estimate (before its first measurement and
    after a break it has none), and the rows since its last laser row (its phase)."""

    x: Array
    blind: int = 0
    live: bool = False
    since: int = PHASES


def _gain(P: Array, H: Array, R: Array) -> tuple[Array, Array, Array]:
    """One measurement update of the a-priori ``P`` (…, d, d) by ``H`` (…, m, d) and
    ``R`` (…, m, m), batched: the gain ``K = P Hᵀ (H P Hᵀ + R)⁻¹``, ``I − K H`` and the
    a-posteriori P in Joseph form (est. 5.3–5.4)."""
    HP = H @ P
    K = np.linalg.solve(HP @ np.swapaxes(H, -1, -2) + R, HP).swapaxes(-1, -2)
    IKH = np.eye(P.shape[-1]) - K @ H
    return K, IKH, IKH @ P @ IKH.swapaxes(-1, -2) + K @ R @ K.swapaxes(-1, -2)


def _update(P: Array, H: Array, R: Array) -> Array:
    """The a-posteriori covariances of one measurement update (:func:`_gain`); ``P``
    itself without a measurement row."""
    return P if H.shape[-2] == 0 else _gain(P, H, R)[2]


def _mask(bits: int) -> NDArray[np.bool_]:
    return np.array([bool(bits >> j & 1) for j in range(4)])


def periodic_chains(F: Array, Q: Array, H: Array, R: Array, laser: int, between: int,
                    period_rows: int, ages_s: Array) -> Array:
    """The a-priori covariance (b, PHASES + 1, d, d) of a row at each phase, for a laser
    read at each of the ages ``ages_s`` (b,) (est. 13.2b).

    The nominal pattern: a laser row (mask ``laser | between``, the sample that age old)
    every ``period_rows`` rows, the rows between measured by ``between`` (the axis
    filters' pseudo-measurements; nothing for the lasers' tracks). Its periodic steady
    state, the time-varying filter's own limit on that pattern, is the DARE of the cycle
    lifted to one step (:func:`lifted_cycle`). Phase j's a-priori P is the laser row's
    a-posteriori P taken j rows on through the rows between; the last phase is the rows
    between's own steady state (no laser for ``PHASES`` rows or more), or, with nothing
    between, the chain's last. With a laser at every row, phase 1 is the every-row
    steady state."""
    sL, sB = _mask(laser | between), _mask(between)
    RL, HB, RB = R[np.ix_(sL, sL)], H[sB], R[np.ix_(sB, sB)]
    d, p = F.shape[0], period_rows
    post = np.empty((len(ages_s), d, d))
    for i, a in enumerate(ages_s):
        HL = rt.aged(H, float(a))[sL]
        P = lifted_cycle(F, Q, HB, RB, HL, RL, p)  # a priori at the row after a laser row
        for _ in range(p - 1):  # through the rows between to the laser row
            P = F @ _update(P, HB, RB) @ F.T + Q
        post[i] = _update(P, HL, RL)
    chain = np.full((len(ages_s), PHASES + 1, d, d), np.nan)  # (no phase 0)
    for j in range(1, PHASES):
        chain[:, j] = F @ post @ F.T + Q
        post = _update(chain[:, j], HB, RB)
    chain[:, PHASES] = (kalman.filter_steady_state(F, Q, HB, RB)[1] if sB.any()
                        else F @ post @ F.T + Q)
    return chain


def lifted_cycle(F: Array, Q: Array, HB: Array, RB: Array, HL: Array, RL: Array,
                 p: int) -> Array:
    """The periodic steady state's a-priori P at the first row of the cycle: ``p − 1``
    rows measured by ``HB``, then the laser row ``HL`` (est. 13.2b). The cycle is one step
    of the lifted system: its state x₁ at the cycle's first row, x₁' = Fᵖ x₁ + w', its
    measurements y_i = H_i F^{i−1} x₁ + v_i' with v_i' = H_i Σ_{l=2}^{i} F^{i−l} w_l + v_i
    (the process noise of the rows before, correlated with w' = Σ_{l=2}^{p+1}
    F^{p+1−l} w_l): one DARE with the cross covariance, whose a-priori P is the limit of
    the time-varying filter on the pattern. With p = 1 it is the every-row DARE."""
    d = F.shape[0]
    Hs = [HB] * (p - 1) + [HL]
    Rs = [RB] * (p - 1) + [RL]
    Fk = [np.linalg.matrix_power(F, k) for k in range(p + 1)]
    C = np.vstack([h @ Fk[i] for i, h in enumerate(Hs)])
    at = np.r_[0, np.cumsum([h.shape[0] for h in Hs])]
    m = int(at[-1])
    Rl, S = np.zeros((m, m)), np.zeros((d, m))
    Ql = np.zeros((d, d))
    for j in range(2, p + 2):
        Ql += Fk[p + 1 - j] @ Q @ Fk[p + 1 - j].T
    for i in range(1, p + 1):  # rows 1 … p of the cycle
        ri = slice(at[i - 1], at[i])
        Rl[ri, ri] += Rs[i - 1]
        for j in range(1, p + 1):
            rj = slice(at[j - 1], at[j])
            # cov(v_i', v_j') = H_i Σ_{l=2}^{min(i,j)} F^{i−l} Q F^{j−l}ᵀ H_jᵀ
            for l in range(2, min(i, j) + 1):
                Rl[ri, rj] += Hs[i - 1] @ Fk[i - l] @ Q @ Fk[j - l].T @ Hs[j - 1].T
        # cov(w', v_i') = Σ_{l=2}^{i} F^{p+1−l} Q F^{i−l}ᵀ H_iᵀ
        for l in range(2, i + 1):
            S[:, ri] += Fk[p + 1 - l] @ Q @ Fk[i - l].T @ Hs[i - 1].T
    P = linalg.solve_discrete_are(Fk[p].T, C.T, Ql, 0.5 * (Rl + Rl.T), s=S)
    return 0.5 * (P + P.T)


def modes(F: Array, H: Array, R: Array, P: Array, codes: NDArray[np.int64],
          bin_s: float) -> tuple[Array, Array, Array]:
    """The gains of gain codes (phase, availability mask, age bin), all at once, from
    each code's a-priori ``P`` (c, d, d) (:func:`periodic_chains`): ``A`` (c, d, d) =
    (I − K H) F, ``K`` (c, d, 4) = P Hᵀ (H P Hᵀ + R)⁻¹ and the 1-σ of ``(α, α̇, α̈)``
    (c, 3). A row not available is a zero row of H and a unit, uncorrelated row of R,
    which gives it a zero column of K."""
    codes = np.asarray(codes, np.int64)
    mask = (codes % PHASE_CODE) // rt.BIN_CODES
    age = np.maximum(codes % rt.BIN_CODES - 1, 0) * bin_s
    sel = ((mask[:, None] >> np.arange(4)) & 1).astype(bool)  # (c, 4)
    Hc = rt.aged(H, age)  # the laser rows read their age earlier
    Hc[~sel] = 0.0
    both = sel[:, :, None] & sel[:, None, :]
    Rc = np.where(both, np.where(np.isfinite(R), R, 0.0), 0.0) + np.eye(4) * (~sel)[:, :, None]
    K, IKH, Pf = _gain(P, Hc, Rc)
    sigma = np.sqrt(np.diagonal(Pf, axis1=1, axis2=2)[:, :3])
    return IKH @ F, K, sigma


class Gains:
    """A filter's gains by code (phase, availability mask, age bin; est. 13.2b), as
    they are first met, laid out for gathering per row: ``A`` (M, d, d), ``K`` (M, d, 4)
    with a zero column for each row not available, and the 1-σ of ``(α, α̇, α̈)``
    (M, 3). A cache: the gains are a function of the model, its nominal pattern
    (:func:`periodic_chains`, solved once per age bin when first wanted) and the code."""

    def __init__(self, F: Array, Q: Array, H: Array, R: Array, bin_s: float,
                 laser: int = 0b0100, between: int = 0, period_rows: int = 1) -> None:
        self.F, self.Q, self.H, self.R, self.bin_s = F, Q, H, R, bin_s
        self.laser, self.between, self.period_rows = laser, between, period_rows
        d = F.shape[0]
        self.index: dict[int, int] = {}
        #: by (age bin, the rows between's mask): the a-priori P by phase
        self._chains: dict[tuple[int, int], Array] = {}
        self._parts: tuple[list[Array], list[Array], list[Array]] = (
            [np.zeros((0, d, d))], [np.zeros((0, d, 4))], [np.zeros((0, 3))])
        self._stacked: tuple[Array, Array, Array] | None = None

    def _arrays(self) -> tuple[Array, Array, Array]:
        if self._stacked is None:  # stacked again only after gains were added
            self._stacked = tuple(np.concatenate(p) for p in self._parts)  # type: ignore[assignment]
        assert self._stacked is not None
        return self._stacked

    @property
    def A(self) -> Array:
        return self._arrays()[0]

    @property
    def K(self) -> Array:
        return self._arrays()[1]

    @property
    def sigma3(self) -> Array:
        return self._arrays()[2]

    def warm(self, codes: list[int]) -> None:
        """The gains of ``codes`` computed ahead of their rows (:meth:`Stream.prepare`),
        those not yet known, in one pass (:func:`modes`)."""
        new = sorted({c for c in codes if c not in self.index})
        if not new:
            return
        codes_ = np.array(new, np.int64)
        mask = (codes_ % PHASE_CODE) // rt.BIN_CODES
        # a laser row's chain at its own age, a row without one at the nominal age (0);
        # a row with the pseudo-measurements the pattern with them between the lasers,
        # one without (the accelerometers lost) the pattern without them
        b = np.where(mask & 0b1100 > 0, np.maximum(codes_ % rt.BIN_CODES - 1, 0), 0)
        w = np.where((mask & self.between) == self.between, self.between, 0)
        keys = list(zip(b.tolist(), w.tolist(), strict=True))
        for between in sorted({v for _, v in keys}):
            need = sorted({i for i, v in keys if v == between}
                          - {i for i, v in self._chains if v == between})
            if need:
                got = periodic_chains(self.F, self.Q, self.H, self.R, self.laser, between,
                                      self.period_rows, np.array(need) * self.bin_s)
                self._chains.update({(i, between): c for i, c in zip(need, got, strict=True)})
        P = np.stack([self._chains[key][j] for key, j in
                      zip(keys, (codes_ // PHASE_CODE).tolist(), strict=True)])
        A, K, sig = modes(self.F, self.H, self.R, P, codes_, self.bin_s)
        first = sum(len(p) for p in self._parts[0])
        self.index.update({c: first + i for i, c in enumerate(new)})
        for part, x in zip(self._parts, (A, K, sig), strict=True):
            part.append(x)
        self._stacked = None


@dataclass(frozen=True)
class Compiled:
    """One axis model ready to run (est. 13.2): the age bin, which rows have a finite
    noise, its :class:`Gains` (which hold its F, Q, H and R) and the rows it predicts
    without a measurement before it breaks (``max_blind``; est. 13.5d)."""

    bin_s: float
    usable: NDArray[np.bool_]
    gains: Gains = field(compare=False)
    max_blind: int = MAX_BLIND_SAMPLES

    @cached_property
    def d(self) -> int:
        return int(self.gains.F.shape[0])


def compiled(m: rt.AxisModel, dt_s: float, bin_s: float = rt.AGE_BIN_S,
             period_s: float | None = None, pseudo: bool = False,
             max_blind: int = MAX_BLIND_SAMPLES) -> Compiled:
    """An axis model's matrices (:func:`.realtime.augmented`) and an empty gain cache.
    Its nominal pattern (est. 13.2b): the laser row (the in-grid laser, else the
    extrapolated one) every ``period_s`` (the sensor's nominal period; None: every row),
    the rows between measured by the pseudo-measurements (``pseudo``: the axis
    filters) or by nothing. ``max_blind``: the rows it predicts without a measurement
    before it breaks."""
    F, Q, H = rt.augmented(m, dt_s)
    R = np.ascontiguousarray(m.R, float)
    usable = np.isfinite(np.diag(R))
    bits = int(usable @ (1 << np.arange(4)))
    laser = 0b0100 if usable[2] else 0b1000
    between = bits & 0b0011 if pseudo else 0
    rows = 1 if period_s is None else max(int(round(period_s / dt_s)), 1)
    return Compiled(bin_s, usable, Gains(F, Q, H, R, bin_s, laser, between, rows),
                    max(int(max_blind), MAX_BLIND_SAMPLES))


_CODE_BITS = (1 << np.arange(4)) * rt.BIN_CODES


def _prepend(first: Any, x: Array) -> Array:
    """``first`` (of ``x``'s type) then ``x``: the values one place before (``np.r_``'s
    result, without its index machinery, which costs more than the block's work)."""
    return np.concatenate((np.asarray(first, x.dtype).reshape(1), x))


def _places(mask: NDArray[np.bool_], axis: int) -> NDArray[np.intp]:
    """Each place's index along ``axis``, shaped to broadcast against ``mask``."""
    shape = [1] * mask.ndim
    shape[axis] = mask.shape[axis]
    return np.arange(mask.shape[axis]).reshape(shape)


def _last(mask: NDArray[np.bool_], axis: int = -1) -> NDArray[np.intp]:
    """Along ``axis``, the index of the last True at or before each place (−1: none yet):
    the newest sample a row has, to gather it."""
    return np.maximum.accumulate(np.where(mask, _places(mask, axis), -1), axis=axis)


def _since(mask: NDArray[np.bool_], carried: Array | int, axis: int = -1) -> Array:
    """Along ``axis``, the places since the last True at or before each (0 at a True),
    counting on from ``carried`` (the count at the place before the first, broadcast)
    where there is none yet."""
    idx = _places(mask, axis)
    last = _last(mask, axis)
    return np.where(last >= 0, idx - last, idx + 1 + np.asarray(carried))


def advance(cm: Compiled, z: Array, age_s: Array, c: Carry, x_restart: Array,
            shift: Array | None = None) -> tuple[Array, Array, Carry]:
    """One filter over a block's rows (est. 13.2): ``z`` (n, 4) the rows' measurements,
    ``age_s`` the laser rows' ages, ``c`` the state carried in, ``x_restart`` (n, d) the
    state each row would start again from, ``shift`` (n, d) what the state before a row
    is moved by (a new reference, :func:`_rotor`). Returns the states (n, d), NaN where
    there is no estimate, the 1-σ of ``(α, α̇, α̈)`` (n, 3), and the carry out.

    A row without a measurement is a prediction; after ``cm.max_blind`` of them
    (``MAX_BLIND_SAMPLES``, longer for the lasers' tracks) the filter has no estimate (a
    break), and it starts again at its next measurement from ``x_restart``; beyond
    ``MAX_BLIND_SAMPLES`` a prediction has no σ (NaN). That rule looks only backwards:
    the block's length cannot change it."""
    xs, sig, out = advance_stack([cm], z[None], age_s[None], [c], x_restart[None],
                                 None if shift is None else shift[None])
    return xs[0], sig[0], out[0]


def advance_stack(cms: list[Compiled], z: Array, age_s: Array, cs: list[Carry],
                  x_restart: Array, shift: Array | None = None
                  ) -> tuple[Array, Array, list[Carry]]:
    """:func:`advance` for several filters at once (every blade's lasers, every blade's
    axes): ``z`` (f, n, 4), ``age_s`` (f, n), ``x_restart`` (f, n, D) with D the largest
    filter's size; states (f, n, D), each filter's beyond its own size zero. One pass of
    numpy for all of them: the per-block cost of a flight computer is the number of
    passes, not of filters."""
    f, n = z.shape[0], z.shape[1]
    D = max(cm.d for cm in cms)
    if n == 0:
        return np.zeros((f, 0, D)), np.zeros((f, 0, 3)), list(cs)
    tables = _stacked(cms, D)
    avail: NDArray[np.bool_] = ~np.isnan(z) & tables.usable[:, None, :]
    meas = np.asarray(avail.any(axis=2), bool)
    laser = avail[:, :, 2] | avail[:, :, 3]
    bins = np.where(laser, np.rint(np.where(laser, age_s, 0.0) / tables.bin_s), -1.0)
    # the phase: one more than the rows since a laser row at the row before, carried
    # across the block's start; and the rows since the last measurement, carried too
    # (more than the row's own index: none in the block yet); the two in one pass
    since0 = np.array([c.since for c in cs])[:, None]
    since, blind = _since(np.stack([laser, meas]),
                          np.stack([since0, np.array([c.blind for c in cs])[:, None]]))
    since = np.minimum(since, PHASES)
    phase = np.minimum(np.concatenate([since0, since[:, :-1]], axis=1) + 1, PHASES)
    code = phase * PHASE_CODE + avail @ _CODE_BITS + (bins.astype(np.int64) + 1)
    dead0 = ~np.array([c.live for c in cs])[:, None]
    broken = ~meas & ((blind > tables.max_blind) | ((blind > np.arange(n)) & dead0))
    restart = meas & np.concatenate([dead0, broken[:, :-1]], axis=1)
    x0 = np.zeros((f, D))
    for i, cm in enumerate(cms):
        if cs[i].live:
            x0[i, :cm.d] = cs[i].x
    zz = np.where(avail, z, 0.0)
    s0 = None if shift is None else np.where(restart[:, :, None], 0.0, shift)
    At, Kt, St, offset, rows_in = _rows_in(cms, D, code, tables)  # each row's entry
    if n <= SCAN_ROWS:  # every row's matrices gathered: a few dozen rows
        A, K = At[rows_in], Kt[rows_in]
        u = np.einsum("fnij,fnj->fni", K, zz)
        if s0 is not None:  # x_{k−1} − s enters the row: A (x − s) + u
            u -= np.einsum("fnij,fnj->fni", A, s0)
        xs = _scan(A, u, x0, restart, x_restart)
    else:  # a long block: per filter (the working arrays a filter's), chunked
        xs = np.zeros((f, n, D))
        for i, cm in enumerate(cms):
            d = cm.d
            ui = np.einsum("nij,nj->ni", Kt[rows_in[i], :d], zz[i])
            if s0 is not None:
                ui -= np.einsum("nij,nj->ni", At[rows_in[i], :d, :d], s0[i, :, :d])
            xs[i, :, :d] = _chunked(cm.gains.A, rows_in[i] - offset[i], ui, x0[i, :d],
                                    restart[i],
                                    x_restart[i, :, :d])
    sig = St[rows_in]
    xs[broken] = np.nan
    sig[broken | (~meas & (blind > MAX_BLIND_SAMPLES))] = np.nan
    out = []
    for i, cm in enumerate(cms):
        live = not bool(broken[i, -1])
        out.append(Carry(xs[i, -1, :cm.d].copy() if live else np.zeros(cm.d),
                         int(blind[i, -1]), live, int(since[i, -1])))
    return xs, sig, out


def _scan(A: Array, u: Array, x0: Array, restart: NDArray[np.bool_], x_restart: Array
          ) -> Array:
    """``x_k = A_k x_{k−1} + u_k`` from ``x0`` over a short block (filters × rows), a
    restart row taking its own start state: a Hillis–Steele scan of the affine maps,
    O(n log n) small products and no loop per row. Row 0's map is constant (its A is
    zero once ``x0`` is in ``u``), so after the step of s the first 2s rows' are: only
    the rows beyond are composed, and the last step composes none."""
    A = A.copy()
    if restart.any():
        u[restart] += (A[restart] @ x_restart[restart][:, :, None])[..., 0]
        A[restart] = 0.0
    u[:, 0] += (A[:, 0] @ x0[..., None])[..., 0]  # (nothing where row 0 starts again)
    A[:, 0] = 0.0
    s = 1
    n = u.shape[1]
    while s < n:
        u_new = u.copy()
        u_new[:, s:] += (A[:, s:] @ u[:, :-s, :, None])[..., 0]
        if 2 * s < n:  # (rows s … 2s − 1 compose with constant maps: zero)
            A[:, 2 * s:] = A[:, 2 * s:] @ A[:, s:-s]
            A[:, s:2 * s] = 0.0
        u = u_new
        s *= 2
    return u


#: the stacked gain tables of the filter lists met last (:func:`_stacked`), by their
#: caches, the least recently used dropped beyond ``STACKS_KEPT`` (a flight's lasers'
#: tracks, its rotor, θ's coordinates and its current identification's axes)
_STACKS: OrderedDict[tuple[int, ...], tuple[tuple[int, ...], Stacked, list[Gains]]] = \
    OrderedDict()
STACKS_KEPT = 8
#: a filter's place in a lookup key (:class:`Stacked`), above every gain code
_FILTER_KEY = np.int64(1) << 40


@dataclass(frozen=True)
class Stacked:
    """The gain tables of a list of filters laid end to end, each padded with zeros to
    ``D`` states: ``A`` (M, D, D), ``K`` (M, D, 4), the 1-σ ``S`` (M, 3), each filter's
    first entry (``offset``), and the lookup from a (filter, code) key (the filter's
    place times ``_FILTER_KEY`` plus the code) to its entry: ``keys`` sorted, ``entry``
    alike."""

    A: Array
    K: Array
    S: Array
    offset: NDArray[np.intp]
    keys: NDArray[np.int64]
    entry: NDArray[np.intp]
    usable: NDArray[np.bool_]  # (f, 4): each filter's measurement rows with a noise
    bin_s: Array  # (f, 1): each filter's age bin
    max_blind: NDArray[np.int64]  # (f, 1): each filter's rows without a measurement


def _stacked(cms: list[Compiled], D: int) -> Stacked:
    """The filters' :class:`Stacked` tables, so that one gather takes every filter's
    rows (:func:`advance_stack`). Built again only when one of the caches has grown (its
    size is its version); keyed by the caches and each filter's ``max_blind``."""
    gs = [cm.gains for cm in cms]
    key = tuple(id(g) for g in gs) + tuple(cm.max_blind for cm in cms)
    version = tuple(len(g.index) for g in gs)
    hit = _STACKS.get(key)
    if hit is not None and hit[0] == version:
        _STACKS.move_to_end(key)
        return hit[1]
    sizes = [g.A.shape[0] for g in gs]
    M = sum(sizes)
    A, K, S = np.zeros((M, D, D)), np.zeros((M, D, 4)), np.zeros((M, 3))
    at = 0
    for g, m in zip(gs, sizes, strict=True):
        d = g.F.shape[0]
        A[at:at + m, :d, :d], K[at:at + m, :d], S[at:at + m] = g.A, g.K, g.sigma3
        at += m
    offset = np.r_[0, np.cumsum(sizes)[:-1]].astype(np.intp)
    keys = np.concatenate([np.zeros(0, np.int64)] + [
        i * _FILTER_KEY + np.fromiter(g.index, np.int64, len(g.index))
        for i, g in enumerate(gs)])
    entry = np.concatenate([np.zeros(0, np.intp)] + [
        offset[i] + np.fromiter(g.index.values(), np.intp, len(g.index))
        for i, g in enumerate(gs)])
    order = np.argsort(keys)
    out = Stacked(A, K, S, offset, keys[order], entry[order],
                  np.array([cm.usable for cm in cms]), np.array([[cm.bin_s] for cm in cms]),
                  np.array([[cm.max_blind] for cm in cms], np.int64))
    _STACKS[key] = (version, out, gs)  # the caches kept: their ids unique
    _STACKS.move_to_end(key)
    while len(_STACKS) > STACKS_KEPT:
        _STACKS.popitem(last=False)
    return out


def _rows_in(cms: list[Compiled], D: int, code: NDArray[np.int64], st: Stacked
             ) -> tuple[Array, Array, Array, NDArray[np.intp], NDArray[np.intp]]:
    """The stacked tables (``st``, :func:`_stacked`'s) and each filter's entry in them at
    each row (f, n): one sorted lookup of every (filter, code) for all the filters. A code a
    filter has not met is computed first (:meth:`Gains.warm`; :meth:`Stream.prepare`
    warms every code a block could need)."""
    f = code.shape[0]
    want = np.arange(f, dtype=np.int64)[:, None] * _FILTER_KEY + code
    at = np.searchsorted(st.keys, want)
    found = st.keys[np.minimum(at, st.keys.size - 1)] == want if st.keys.size else \
        np.zeros(want.shape, bool)
    if not found.all():
        for i in np.flatnonzero(~found.all(axis=1)).tolist():
            cms[i].gains.warm(np.unique(code[i][~found[i]]).tolist())
        st = _stacked(cms, D)
        at = np.searchsorted(st.keys, want)
    return st.A, st.K, st.S, st.offset, st.entry[at]


def _chunked(mats: Array, inv: NDArray[np.intp], u: Array, x0: Array,
             restart: NDArray[np.bool_], x_restart: Array) -> Array:
    """``x_k = A_k x_{k−1} + u_k`` from ``x0`` over a long block, ``A_k = mats[inv[k]]``,
    a restart row taking its own start state (est. 13.4). The rows in chunks of
    ``SCAN_ROWS``, all chunks at once: each chunk's map from its start (its matrices'
    product and its zero-start response, one step of the chunks' position at a time),
    the chunks' start states by a scan of those maps (:func:`_scan`), then the rows
    again from them. Row by row as the stream's own steps are, so a long block agrees
    with short ones to rounding (a modal form loses digits with the gains' non-normal
    matrices: 1e-8 rad/s² on a 2.5-minute flight)."""
    n, d = u.shape
    C = SCAN_ROWS
    m = -(-n // C)
    zero = mats.shape[0]  # the index of a zero matrix: a restart row, a pad row
    A = np.concatenate([mats, np.zeros((1, d, d))])
    idx = np.full(m * C, zero, np.intp)
    idx[:n] = np.where(restart, zero, inv)
    U = np.zeros((m * C, d))
    U[:n] = u
    if restart.any():  # the state before the row is its restart state
        r = np.flatnonzero(restart)
        U[r] += (mats[inv[r]] @ x_restart[r][:, :, None])[..., 0]
    idx, U = idx.reshape(m, C), U.reshape(m, C, d)
    phi = np.broadcast_to(np.eye(d), (m, d, d)).copy()
    w = np.zeros((m, d))
    for j in range(C):  # each chunk's map: x_end = phi x_start + w
        Aj = A[idx[:, j]]
        phi = Aj @ phi
        w = (Aj @ w[:, :, None])[..., 0] + U[:, j]
    ends = _scan(phi[None], w[None], x0[None], np.zeros((1, m), bool), np.zeros((1, m, d)))[0]
    x = np.vstack([x0[None], ends[:-1]])
    out = np.empty((m, C, d))
    for j in range(C):
        x = (A[idx[:, j]] @ x[:, :, None])[..., 0] + U[:, j]
        out[:, j] = x
    return out.reshape(m * C, d)[:n]


def at_rest(v: Array, d: int, rate: Array | float = 0.0) -> Array:
    """Start states (n, d): α from ``v``, its rate ``rate``, the rest zero."""
    x = np.zeros((v.size, d))
    x[:, 0] = np.where(np.isnan(v), 0.0, v)
    x[:, 1] = rate
    return x


# --------------------------------------------------------------------------- the setup


@dataclass(frozen=True)
class Setup:
    """What the stream knows before the flight: the aircraft, the lasers' calibration,
    the grid's step, every topic's nominal sample period (ns; the recorder's
    configuration), the first estimated row's time, the lasers' own models per blade and
    angle and the identifications in time order (:class:`.realtime.Realtime`), compiled.
    ``bands=False``: the axis filters without their error bands (for the bands' own
    identification)."""

    cfg: AircraftConfig
    cal: Calibration
    dt_s: float
    periods: dict[str, float]
    t_start_ns: int
    tracks: dict[int, dict[str, Compiled]]
    ident_t_ns: NDArray[np.int64]
    idents: tuple[rt.Identification, ...]
    axes: tuple[dict[int, dict[str, Compiled]], ...]
    rotor: Compiled
    swash: Compiled | None = None  # the swashplate's multi-blade coordinates of θ (13.5)
    #: per identification, blade and axis: the pseudo-α's expected error, rad (NaN: no
    #: gate, the identification's own set-up without bands; est. 13.5)
    gate_sigma: tuple[dict[int, dict[str, float]], ...] = ()

    @cached_property
    def laser_tables(self) -> LaserTables:
        """The lasers' calibration laid out for one pass over every blade."""
        return laser_tables(self.cal)

    def sigma_scales(self, i: int, ks: list[int]) -> Array:
        """Identification i's σ scales (:attr:`.realtime.Identification.sigma_scale`)
        of the blades ``ks``' axis filters, (2 K, 1, 3) in the order (blade, axis)."""
        cache = self.__dict__.setdefault("_sigma_scales", {})
        got = cache.get((i, tuple(ks)))
        if got is None:
            got = cache[(i, tuple(ks))] = np.stack(
                [self.idents[i].scale(k, a) for k in ks for a in AXES])[:, None, :]
        return got

    def corrections(self, i: int, ks: tuple[int, ...]) -> tuple[Array, Array]:
        """Identification i's accelerometer corrections of the blades ``ks`` (K, 4):
        ``(bias, scale)`` as :func:`.accel_errors.correction` gives them (est. 3.3), NaN
        for a channel the window could not fit (a flight computer does not guess a
        sensor's sensitivity: it is not used). Worked out once per identification."""
        cache = self.__dict__.setdefault("_corrections", {})
        got = cache.get((i, ks))
        if got is None:
            errs = self.idents[i].errs
            corr = [[correction(errs[k][c]) for c in CHANNELS] for k in ks]
            fitted = np.array([[np.isfinite(errs[k][c].scale_factor) for c in CHANNELS]
                               for k in ks])
            got = cache[(i, ks)] = (
                np.where(fitted, [[c.bias_m_s2 for c in row] for row in corr], np.nan),
                np.where(fitted, [[c.scale_factor for c in row] for row in corr], np.nan))
        return got


def setup(cfg: AircraftConfig, cal: Calibration, dt_s: float, periods: dict[str, float],
          models: rt.Realtime, bands: bool = True, base: Setup | None = None) -> Setup:
    """The :class:`Setup` of a flight's real-time models. ``base``: a set-up of the same
    flight and lasers' models, whose rotor, laser tracks and θ coordinates (and the gains
    they have solved) are taken as they are; only the identifications are compiled."""
    def period_s(topic: str) -> float | None:  # the sensor's nominal period
        p = periods.get(topic)
        return None if p is None or not np.isfinite(p) or p <= 0 else float(p) * 1e-9

    axes = tuple({k: {a: compiled(m if bands else replace(m, bands=()), dt_s,
                                  period_s=period_s(schemas.laser_topic(k)), pseudo=True)
                      for a, m in ms.items()} for k, ms in ident.axes.items()}
                 for ident in models.schedule)
    schedule = (np.array([i.t_from_ns for i in models.schedule], np.int64), models.schedule,
                axes)
    gate = tuple({k: {a: rt.pseudo_alpha_sigma(m) if bands else float("nan")
                      for a, m in ms.items()} for k, ms in ident.axes.items()}
                 for ident in models.schedule)
    if base is not None:
        return replace(base, t_start_ns=models.t_start_ns, ident_t_ns=schedule[0],
                       idents=schedule[1], axes=schedule[2], gate_sigma=gate)
    F0, Q0 = kalman.jerk_model(dt_s, rt.PSI_JERK_PSD)
    R = np.full((4, 4), np.inf)
    R[2, 2] = rt.PSI_SIGMA_RAD**2
    rotor = compiled(rt.AxisModel(F0, Q0, R), dt_s, rt.TRACK_BIN_S,
                     period_s(schemas.AZIMUTH_TOPIC))
    horizon = int(round(TRACK_HORIZON_REV * 2 * np.pi
                        / (abs(cfg.rotor.nominal_speed_rad_s) * dt_s)))
    tracks = {k: {a: compiled(rt.laser_only(m), dt_s, rt.TRACK_BIN_S,
                              period_s(schemas.laser_topic(k)), max_blind=horizon)
                  for a, m in ms.items()} for k, ms in models.lasers.items()}
    var = [m["theta"].R[2, 2] for m in models.lasers.values()
           if np.isfinite(m["theta"].R[2, 2])]
    swash = None
    if var:  # its coordinates tracked as the lasers' θ is, its density the swashplate's
        F1, Q1 = kalman.jerk_model(dt_s, THETA_MBC_PSD)
        R1 = np.full((4, 4), np.inf)
        R1[2, 2] = float(np.mean(var)) * THETA_MBC_NOISE_SHARE
        swash = compiled(rt.AxisModel(F1, Q1, R1), dt_s, rt.TRACK_BIN_S)
    return Setup(cfg, cal, dt_s, dict(periods), models.t_start_ns, tracks, *schedule, rotor,
                 swash, gate)


# --------------------------------------------------------------------------- the state


@dataclass(frozen=True)
class Orientation:
    """A blade's accelerometers as the reversal test (:func:`_oriented`) carries them:
    the sign each channel's corrected reading is read with (+1, or −1 where it was found
    reversed), each channel's evidence for reading it the other way (the CUSUM of
    :func:`_oriented`) and the sign of the scale factor of the identification they were
    read with (NaN: not fitted)."""

    flip: Array
    evidence: Array
    k_sign: Array


NO_ORIENTATION = Orientation(np.ones(4), np.zeros((3, 4)), np.full(4, np.nan))


@dataclass(frozen=True)
class BladeCarry:
    """One blade's carried filters: its lasers' tracks per angle and its axis filters,
    with the identification they run."""

    tracks: dict[str, Carry]
    axes: dict[str, Carry]
    ident: int = -1
    laser_rep: Repeats | None = None  # the last distances' repeats (:func:`stuck`)
    accel_rep: Repeats | None = None  # the last readings' repeats
    laser_kind: int = -1  # the last laser sample's source (rebuild.SOURCES), −1: none yet
    accel_last: tuple[int, NDArray[np.bool_]] | None = None  # newest reading: time, valid
    orient: Orientation = NO_ORIENTATION  # the reversal test's (:func:`_oriented`)


@dataclass(frozen=True)
class State:
    """What the stream carries from block to block: each topic's samples after the last
    row, the encoder's last reading and turns, the rotor's filter, the hub
    force's newest samples and each blade's filters."""

    pending: dict[str, tuple[NDArray[np.int64], dict[str, Array]]]
    psi_last: tuple[float, int, int, int, int] | None  # :func:`_rotor`'s
    psi_ref: float  # the rotor filter's reference, turns
    rotor: Carry
    hub: tuple[NDArray[np.int64], Array]
    blades: dict[int, BladeCarry]
    #: each blade's tracks over the last rows (:func:`_ahead`): (rows, 9) of
    #: ``(α, α̇, α̈)`` for flap, lag and θ
    history: dict[int, Array] = field(default_factory=dict)
    #: each blade's θ less the others' swashplate, its exponential mean (:func:`_theta_prior`)
    theta_offset: dict[int, float] = field(default_factory=dict)
    #: the filters of θ's multi-blade coordinates (:func:`_theta_swash`)
    swash: tuple[Carry, ...] = ()


def start(su: Setup) -> State:
    """The state before the first block."""
    nb = su.cfg.n_blades
    return State({}, None, 0.0, Carry(np.zeros(3)), (np.zeros(0, np.int64), np.zeros((0, 3))),
                 {k: BladeCarry({a: Carry(np.zeros(3)) for a in ANGLES},
                                {a: Carry(np.zeros(3)) for a in AXES})
                  for k in range(1, nb + 1)})


@dataclass(frozen=True)
class Estimates:
    """A block's estimates on its rows ``t_ns``: the rotor's ψ, Ω, Ω̇; per blade and
    axis the states ``(α, α̇, α̈)`` (n, 3) and their 1-σ, θ and its 1-σ, and the lasers'
    angles at the rows they arrived (n, 3; for the outputs' laser columns)."""

    t_ns: NDArray[np.int64]
    rotor: Array
    states: dict[int, dict[str, tuple[Array, Array]]]
    theta: dict[int, tuple[Array, Array]]
    ang: dict[int, Array]
    pseudo: dict[int, dict[str, tuple[Array, Array]]]  # the axis rows' (α, α̈), est. 4.2
    #: per blade and row, where its prior motion and θ came from (``rebuild.SOURCES``:
    #: its lasers inside the grid, extrapolated, the other blades', none)
    source: dict[int, NDArray[np.int8]] = field(default_factory=dict)
    #: per blade and row, how many accelerometer channels the estimator had
    channels: dict[int, NDArray[np.int8]] = field(default_factory=dict)
    #: per blade and row, the channels read reversed (:func:`_oriented`): bit j for
    #: ``CHANNELS[j]``
    reversed: dict[int, NDArray[np.int8]] = field(default_factory=dict)


Samples = dict[str, tuple[NDArray[np.int64], dict[str, Array]]]

# --------------------------------------------------------------------------- one block


def step(su: Setup, st: State, samples: Samples, rows: NDArray[np.int64]
         ) -> tuple[State, Estimates]:
    """One block (est. 13.4): the samples received since the last block, and the rows
    (grid times, increasing, after the last block's) whose estimates are wanted. A
    sample after the last row waits for the next block."""
    rows = np.asarray(rows, np.int64)
    got, pending = _split(st.pending, samples, int(rows[-1]) if rows.size else None)
    if rows.size == 0:
        return replace(st, pending=pending), _empty(su)
    (psi_last, psi_ref), *rotor_in = _rotor(su, st, got.get(schemas.AZIMUTH_TOPIC), rows)
    hub = _hub_carry(st.hub, got.get(schemas.HUB_FORCE_TOPIC))
    blades = sorted(st.blades)
    las = _laser_rows(su, st, got, rows)
    rotor, rot, tracks, track_carry = _filters(su, st, tuple(rotor_in), las)  # type: ignore[arg-type]
    fresh = _fresh(su, st, las)
    prior, history = _ahead(su, st, tracks, fresh, rot)
    offsets = _theta_prior(su, st, {k: np.column_stack([tracks[k][a][0] for a in ANGLES])
                                    for k in tracks}, fresh, prior, rot)
    swash = _theta_swash(su, st, prior, rot)
    acc = _accels(su, st, got, rows)
    states, pseudo, axes, ident, orient, flipped = _axes(su, st, rows, rot, hub, las,
                                                         tracks, prior, acc, fresh)
    started = rows >= su.t_start_ns
    # θ: through the swashplate (13.5b), from the lasers' tracks or, for a blade without
    # them, the other blades' fit; σ the track's (NaN where its lasers are lost)
    theta = {k: (np.where(started, prior[k][:, 6], np.nan),
                 np.where(started, tracks[k]["theta"][1][:, 0], np.nan)) for k in blades}
    src, kinds = _sources(las, fresh, prior, st)
    carry = {k: BladeCarry(track_carry[k], axes[k], ident, las[k].rep, acc[k][2], kinds[k],
                           acc[k][4], orient[k]) for k in blades}
    new = State(pending, psi_last, psi_ref, rotor, _hub_tail(hub), carry,
                history, offsets, swash)
    return new, Estimates(rows, rot, states, theta, {k: las[k].ang for k in blades}, pseudo,
                          src, {k: acc[k][3] for k in blades}, flipped)


def _empty(su: Setup) -> Estimates:
    e = np.zeros((0, 3))
    return Estimates(np.zeros(0, np.int64), e,
                     {k: {a: (e, e) for a in AXES} for k in range(1, su.cfg.n_blades + 1)},
                     {k: (e[:, 0], e[:, 0]) for k in range(1, su.cfg.n_blades + 1)},
                     {k: e for k in range(1, su.cfg.n_blades + 1)},
                     {k: {a: (e[:, 0], e[:, 0]) for a in AXES}
                      for k in range(1, su.cfg.n_blades + 1)},
                     {k: np.zeros(0, np.int8) for k in range(1, su.cfg.n_blades + 1)},
                     {k: np.zeros(0, np.int8) for k in range(1, su.cfg.n_blades + 1)},
                     {k: np.zeros(0, np.int8) for k in range(1, su.cfg.n_blades + 1)})


def _split(pending: Samples, samples: Samples, t_end: int | None
           ) -> tuple[Samples, Samples]:
    """Each topic's waiting and new samples: those up to ``t_end`` (used now) and after
    it (waiting for the next block)."""
    got: Samples = {}
    wait: Samples = {}
    for name in set(pending) | set(samples):
        new = samples.get(name)
        if name not in pending and new is not None and (t_end is None
                                                        or new[0][-1] <= t_end):
            got[name] = new  # the usual: nothing waiting, and every sample used now
            continue
        parts = [p for p in (pending.get(name), new) if p is not None]
        t = np.concatenate([p[0] for p in parts]) if len(parts) > 1 else parts[0][0]
        f = {c: np.concatenate([p[1][c] for p in parts]) if len(parts) > 1 else parts[0][1][c]
             for c in parts[-1][1]}
        j = t.size if t_end is None else int(np.searchsorted(t, t_end, side="right"))
        if j:
            got[name] = (t[:j], {c: v[:j] for c, v in f.items()})
        if j < t.size:
            wait[name] = (t[j:], {c: v[j:] for c, v in f.items()})
    return got, wait


def _rotor(su: Setup, st: State, enc: tuple[NDArray[np.int64], dict[str, Array]] | None,
           rows: NDArray[np.int64]) -> tuple[Any, Array, Array, Array, Array]:
    """The rotor filter's inputs on the rows (its measurement rows, their age, its
    restart states and the shift of its reference) and what is carried: the encoder's
    reading unwrapped by whole turns carried from the last block, held at the first row
    after it with its age, for the jerk model of ψ, Ω and Ω̇ (est. 13.2; :func:`_filters`
    runs it). A restart takes the rate from the previous reading, else the nominal speed.

    The filter's ψ is kept small: each ``PSI_EPOCH_NS`` of samples it is read from the
    turns of its epoch's first sample, and the state moves by the whole turns at the row
    that sample reaches. So its rounding does not grow with the flight (at 16 000 rad
    one ulp is 4·10⁻¹² rad, and Ω̇ is its second difference), and a flight cut into any
    blocks gives the same numbers."""
    n = rows.size
    z = np.full((n, 4), np.nan)
    age = np.full(n, np.nan)
    rv = np.full(n, np.nan)
    ref_rows = np.full(n, np.nan)
    last = st.psi_last  # reading, turns, time, epoch, its reference turns
    nominal = su.cfg.rotor.nominal_speed_rad_s
    per = su.periods[schemas.AZIMUTH_TOPIC]
    if enc is not None:
        ok = np.isfinite(enc[1]["psi"])
        t_e, p = enc[0][ok], enc[1]["psi"][ok]
        if p.size:
            p_prev = _prepend(p[0] if last is None else last[0], p[:-1])
            jumps = np.rint((p - p_prev) / (2 * np.pi)).astype(np.int64)
            turns = (0 if last is None else last[1]) - np.cumsum(jumps)
            epoch = (t_e - su.t_start_ns) // PSI_EPOCH_NS
            new_epoch = _prepend(last is None or epoch[0] != last[3], epoch[1:] != epoch[:-1])
            ref = _last(new_epoch)
            ref_turns = np.where(ref >= 0, turns[np.maximum(ref, 0)],
                                 0 if last is None else last[4])
            rel = p + 2 * np.pi * (turns - ref_turns)  # small integers: exact
            t_prev = _prepend(t_e[0] if last is None else last[2], t_e[:-1])
            step_rad = (p - p_prev) + 2 * np.pi * (turns - _prepend(turns[0] if last is None
                                                                    else last[1], turns[:-1]))
            dt = (t_e - t_prev) * 1e-9
            gap = 0.25 * 2 * np.pi / nominal  # a quarter turn: the count is still sure
            rate = np.where((dt > 0) & (dt < gap), step_rad / np.where(dt > 0, dt, 1), nominal)
            h3, age = rt.held(t_e, np.column_stack([rel, rate, ref_turns]), rows, per)
            z[:, 2], rv, ref_rows = h3.T
            last = (float(p[-1]), int(turns[-1]), int(t_e[-1]), int(epoch[-1]),
                    int(ref_turns[-1]))
    # each row's reference: its sample's, else the last one's
    r_prev = float(st.psi_ref)
    idx = _last(np.isfinite(ref_rows))
    ref_now = np.where(idx >= 0, ref_rows[np.maximum(idx, 0)], r_prev)
    shift = np.zeros((n, 3))
    shift[:, 0] = 2 * np.pi * (ref_now - _prepend(r_prev, ref_now[:-1]))
    xr = at_rest(z[:, 2], 3, np.where(np.isfinite(rv), rv, nominal))
    return (last, float(ref_now[-1])), z, age, xr, shift


def _hub_carry(hub: tuple[NDArray[np.int64], Array],
               new: tuple[NDArray[np.int64], dict[str, Array]] | None
               ) -> tuple[NDArray[np.int64], Array]:
    if new is None:
        return hub
    x = np.column_stack([new[1][f] for f in HUB_FIELDS])
    ok = np.isfinite(x).all(axis=1)
    return np.concatenate((hub[0], new[0][ok])), np.vstack([hub[1], x[ok]])


def _hub_tail(hub: tuple[NDArray[np.int64], Array]) -> tuple[NDArray[np.int64], Array]:
    return hub[0][-HUB_CARRY:], hub[1][-HUB_CARRY:]


def hub_at(hub: tuple[NDArray[np.int64], Array], t: NDArray[np.int64]) -> Array:
    """The hub's specific force at times ``t``: its newest sample at or before each,
    held (the ICD's static 1 g before any sample)."""
    i = np.searchsorted(hub[0], t, side="right") - 1
    if hub[0].size == 0:
        return np.tile(HUB_STATIC, (t.size, 1))
    return np.where((i >= 0)[:, None], hub[1][np.clip(i, 0, None)], np.asarray(HUB_STATIC))


def repeats(x: Array, prev: Array | None, count: Array | None) -> tuple[Array, Array]:
    """How many samples in a row each column of ``x`` (m, c) has read the very value of
    the sample before, carried from the last block (``prev``, ``count``): a frozen
    recorder channel repeats its last value exactly; a live one, with its noise, almost
    never twice."""
    c = x.shape[1]
    before = np.vstack([np.full((1, c), np.nan) if prev is None else prev[None], x[:-1]])
    changed = x != before
    if changed.all():  # the usual block of a live channel: no repeat at all
        return np.zeros(x.shape), x[-1]
    runs = _since(changed, np.zeros(c) if count is None else count, axis=0)
    return runs.astype(float), x[-1]


@dataclass(frozen=True)
class Repeats:
    """What :func:`stuck` carries per column: the last sample and its run of repeats;
    the samples seen; the healthy repeats and the counted samples since the first, in
    all (``total``, (2, c)) and at the start of each of the last ``REPEAT_BUCKETS`` + 1
    buckets of ``REPEAT_BUCKET`` samples begun (``starts``, (B + 1, 2, c))."""

    last: Array
    runs: Array
    seen: int
    total: NDArray[np.int64]
    starts: NDArray[np.int64]

    @property
    def first_bucket(self) -> int:
        """The bucket whose start is ``starts[0]``: the last one begun is the last seen
        sample's (−1 before any), and ``starts`` ends with it."""
        last = (self.seen - 1) // REPEAT_BUCKET if self.seen else -1
        return last - self.starts.shape[0] + 1


def stuck_runs(share: Array, minimum: int) -> Array:
    """The run of exact repeats that is stuck for a channel with the repeat share ``p``:
    the least n with pⁿ ≤ ``STUCK_FALSE_ALARM``, at least ``minimum``; never (a huge run)
    for a channel that always repeats."""
    p = np.asarray(share, float)
    with np.errstate(divide="ignore"):
        runs = np.ceil(np.log(STUCK_FALSE_ALARM) / np.log(np.clip(p, 1e-300, 1.0)))
    return np.where(p >= 1.0, 1e18, np.maximum(runs, minimum))


def stuck(x: Array, carry: Repeats | None, minimum: int
          ) -> tuple[NDArray[np.bool_], Repeats]:
    """Which samples of ``x`` (m, c), or of all its columns together (``c`` = 1 after
    the caller's ``min``), are stuck: their run of exact repeats (:func:`repeats`) at
    least :func:`stuck_runs` of the repeat share over the 10 240 to 11 264 samples
    before each (``REPEAT_BUCKETS``; a sample in a run of twice the minimum or more is
    not counted: a stuck run is not a healthy repeat). Integer counts in buckets numbered
    from the first sample, so that any cutting into blocks gives the same flags. Returns
    the flags and the carry."""
    runs, last = repeats(x, None if carry is None else carry.last,
                         None if carry is None else carry.runs)
    return _stuck_of(runs, last, carry, minimum)


def _stuck_of(runs: Array, last: Array, carry: Repeats | None, minimum: int
              ) -> tuple[NDArray[np.bool_], Repeats]:
    m, c = runs.shape
    B, W = REPEAT_BUCKETS, REPEAT_BUCKET
    if carry is None:  # before the first sample: buckets −B … −1, empty
        carry = Repeats(last, runs[-1], 0, np.zeros((2, c), np.int64),
                        np.zeros((B, 2, c), np.int64))
    seen, total0, starts0, first = carry.seen, carry.total, carry.starts, carry.first_bucket
    a0 = seen % W
    top = runs.max()
    if top < minimum and a0 != 0 and a0 + m <= W:
        # the usual block: no run long enough to be stuck (the least stuck run is the
        # minimum), and no bucket begun in it; the same counts as below (every sample
        # counted, as its run is below twice the minimum)
        same = (runs >= 1).sum(axis=0) if top > 0 else np.zeros(c, np.int64)
        return np.zeros((m, c), bool), Repeats(last, runs[-1], seen + m,
                                               total0 + np.stack([same, np.full(c, m)]),
                                               starts0)
    counted = runs < 2 * minimum
    both = np.stack([(runs >= 1) & counted, counted], axis=1).astype(np.int64)  # (m, 2, c)
    # each sample's counts from the first sample to just before it
    before = total0 + np.concatenate([np.zeros((1, 2, c), np.int64),
                                      np.cumsum(both, axis=0)[:-1]])
    a = seen + np.arange(m)  # the samples' own numbers since the first
    table = np.concatenate([starts0, before[a % W == 0]])  # the buckets begun in the block
    # the window: the B whole buckets before the sample's own and its own to the sample
    k = before - table[a // W - B - first]
    k_same, k_cnt = k[:, 0], k[:, 1]
    share = k_same / np.maximum(k_cnt, 1)
    share = np.where(k_cnt < REPEAT_PRIOR_SAMPLES, np.maximum(share, 0.5), share)
    # a float recording never repeats: the minimum, as before any count
    share = np.where(k_same == 0, 0.0, share)
    flags = runs >= stuck_runs(share, minimum)
    return flags, Repeats(last, runs[-1], seen + m, total0 + both.sum(axis=0),
                          table[-(B + 1):])


@dataclass(frozen=True)
class LaserRows:
    """One blade's lasers on a block's rows: the angles inside the hangar grid and those
    within its margin (cal. 2) at the rows they arrived, their age, the two together,
    and what :func:`stuck` carries."""

    ang: Array
    ang_m: Array
    ages: Array
    either: Array
    rep: Repeats | None


@dataclass(frozen=True)
class LaserTables:
    """Every calibrated blade's laser equations (cal. 1–2) laid out for one pass over
    all their samples (:func:`_calibrated`): by blade (``blades``, in this order), the
    standardisation, the coefficients of one exponent list (zero where a blade's own
    order is lower), each angle's range and margin, the distance envelope, and whether
    its extrapolation error is known (else nothing is extrapolated)."""

    blades: tuple[int, ...]
    exps: NDArray[np.int64]
    mean_m: Array  # (K, 3)
    scale_m: Array  # (K, 3)
    C: Array  # (K, M, 3)
    angle_min_rad: Array  # (K, 3)
    angle_max_rad: Array
    margin_rad: Array
    d_lo_m: Array
    d_hi_m: Array
    extrapolates: NDArray[np.bool_]  # (K,)


def laser_tables(cal: Calibration) -> LaserTables:
    """:class:`LaserTables` of a calibration (as :func:`.calibration.apply_calibration`
    reads it)."""
    ks = tuple(sorted(cal.blades))
    bcs = [cal.blades[k] for k in ks]
    exps = cal_mod.exponents(max([f.order for bc in bcs for f in bc.angles.values()],
                                 default=0))
    C = np.zeros((len(ks), exps.shape[0], 3))
    for j, bc in enumerate(bcs):
        for i, name in enumerate(cal_mod.ANGLES):
            f = bc.angles[name]
            C[j, :f.exponents.shape[0], i] = f.coefficients

    def per(get: Any) -> Array:
        return np.array([[get(bc.angles[a]) for a in cal_mod.ANGLES] for bc in bcs], float)

    def dist(get: Any) -> Array:
        return np.array([np.broadcast_to(get(bc), 3) for bc in bcs], float).reshape(-1, 3)

    return LaserTables(ks, exps, dist(lambda b: b.mean_m), dist(lambda b: b.scale_m), C,
                       per(lambda f: f.angle_min_rad), per(lambda f: f.angle_max_rad),
                       per(lambda f: max(f.margin_rad, 1e-12)),
                       dist(lambda b: b.d_min_m - b.d_margin_m),
                       dist(lambda b: b.d_max_m + b.d_margin_m),
                       np.array([all(np.isfinite(f.extrapolation_rms_rad)
                                     for f in bc.angles.values()) for bc in bcs], bool))


def _calibrated(tab: LaserTables, d_m: Array, j: NDArray[np.intp], laser_min_m: float,
                laser_max_m: float) -> tuple[Array, Array]:
    """The angles of distances ``d_m`` (N, 3), sample i of the blade ``tab.blades[j[i]]``,
    in one pass for all blades, as :func:`.calibration.apply_calibration` gives them
    (cal. 1–2): inside the hangar grid (NaN elsewhere), and beyond it within the
    extrapolation margin (NaN elsewhere)."""
    invalid = ~rows_all(np.isfinite(d_m) & (d_m >= laser_min_m) & (d_m <= laser_max_m))
    mean = tab.mean_m[j]
    z = (np.where(invalid[:, None], mean, d_m) - mean) / tab.scale_m[j]
    mono = cal_mod.monomials(np.ascontiguousarray(z.T), tab.exps)
    ang = np.empty(d_m.shape)
    for b in np.unique(j).tolist():  # (a product per blade: its own coefficients)
        at = j == b
        ang[at] = (tab.C[b].T @ mono[:, at]).T
    beyond = np.maximum(tab.angle_min_rad[j] - ang, ang - tab.angle_max_rad[j])
    excess = np.maximum(np.where(beyond > 0, beyond / tab.margin_rad[j], 0.0), 0.0).max(axis=1)
    excess[~rows_all((d_m >= tab.d_lo_m[j]) & (d_m <= tab.d_hi_m[j]))] = np.inf
    excess[(excess > 0) & ~tab.extrapolates[j]] = np.inf  # no known extrapolation error
    excess[invalid] = np.nan
    ang[invalid] = np.nan
    with np.errstate(invalid="ignore"):
        grid = np.where((excess == 0)[:, None], ang, np.nan)
        margin = np.where(((excess > 0) & (excess <= 1))[:, None], ang, np.nan)
    return grid, margin


def _laser_rows(su: Setup, st: State, got: Samples, rows: NDArray[np.int64]
                ) -> dict[int, LaserRows]:
    """Every blade's lasers on the rows (:class:`LaserRows`), calibrated in one pass. A
    sample whose three distances have repeated the sample before's :func:`stuck_runs`
    times running (at least ``STUCK_REPEATS_LASER``) is stuck, and lost from there
    (faults.md, causal)."""
    n = rows.size
    tab = su.laser_tables
    out: dict[int, LaserRows] = {}
    parts, reps = [], {}
    for k in sorted(st.blades):
        data = got.get(schemas.laser_topic(k))
        bc = st.blades[k]
        if data is None or k not in su.cal.blades:
            nan3 = np.full((n, 3), np.nan)
            out[k] = LaserRows(nan3, nan3, np.full(n, np.nan), nan3, bc.laser_rep)
            continue
        d = np.column_stack([data[1][f] for f in LASER_DISTANCES])
        rep = bc.laser_rep
        runs, last = repeats(d, None if rep is None else rep.last,
                             None if rep is None else np.full(3, rep.runs[0]))
        # all three repeated: one column, its share that of the three together
        flags, reps[k] = _stuck_of(runs.min(axis=1)[:, None], last, rep, STUCK_REPEATS_LASER)
        parts.append((k, data[0], np.where(flags, np.nan, d)))
    if not parts:
        return out
    j = np.concatenate([np.full(p[2].shape[0], tab.blades.index(p[0]), np.intp)
                        for p in parts])
    grid, margin = _calibrated(tab, np.concatenate([p[2] for p in parts]), j,
                               su.cfg.lasers.laser_min_m, su.cfg.lasers.laser_max_m)
    x = np.split(np.column_stack([grid, margin]), np.cumsum([p[2].shape[0] for p in parts])[:-1])
    both, ages = rt.held_many([p[1] for p in parts], x, rows,
                              [su.periods[schemas.laser_topic(p[0])] for p in parts])
    either = np.where(np.isfinite(both[:, :, :3]), both[:, :, :3], both[:, :, 3:])
    for b, (k, _, _) in enumerate(parts):
        # (the age of a row whose sample is neither: unused)
        out[k] = LaserRows(both[b, :, :3], both[b, :, 3:], ages[b], either[b], reps[k])
    return dict(sorted(out.items()))


def _filters(su: Setup, st: State, rotor_in: tuple[Array, Array, Array, Array],
             las: dict[int, LaserRows]
             ) -> tuple[Carry, Array, dict[int, dict[str, tuple[Array, Array]]],
                        dict[int, dict[str, Carry]]]:
    """The rotor's filter (:func:`_rotor`'s inputs; ψ within one turn, Ω and Ω̇ on the
    rows) and every blade's three laser angles tracked alone (the estimate before the
    first identification, and the prior motion of the accelerometers' known inputs and
    θ's de-rotation): one :func:`advance_stack` for all of them, independent as they
    are."""
    z_r, age_r, xr_r, shift_r = rotor_in
    keys = [(k, a) for k in las for a in ANGLES]
    n = z_r.shape[0]
    z = np.full((1 + len(keys), n, 4), np.nan)
    z[0] = z_r
    if keys:
        z[1:, :, 2] = np.stack([las[k].either for k in las]).transpose(0, 2, 1).reshape(-1, n)
    xr = np.zeros(z.shape[:2] + (3,))
    xr[0] = xr_r
    xr[1:, :, 0] = np.where(np.isnan(z[1:, :, 2]), 0.0, z[1:, :, 2])
    age = np.concatenate([age_r[None]] + [las[k].ages[None] for k, _ in keys])
    shift = np.zeros(z.shape[:2] + (3,))
    shift[0] = shift_r
    xs, sig, cs = advance_stack([su.rotor] + [su.tracks[k][a] for k, a in keys], z, age,
                                [st.rotor] + [st.blades[k].tracks[a] for k, a in keys], xr,
                                shift)
    rot = xs[0].copy()
    rot[:, 0] = np.mod(xs[0, :, 0], 2 * np.pi)
    tracks: dict[int, dict[str, tuple[Array, Array]]] = {k: {} for k in las}
    carry: dict[int, dict[str, Carry]] = {k: {} for k in las}
    for i, (k, a) in enumerate(keys, start=1):
        tracks[k][a], carry[k][a] = (xs[i], sig[i]), cs[i]
    return cs[0], rot, tracks, carry


def _accels(su: Setup, st: State, got: Samples, rows: NDArray[np.int64]
            ) -> dict[int, tuple[Array, Array, Repeats | None, NDArray[np.int8],
                                 tuple[int, NDArray[np.bool_]] | None]]:
    """Every blade's accelerometer readings at the rows they arrived, their age, what
    :func:`stuck` carries, how many channels the estimator has at each row (its newest
    reading at most three periods old, valid) and the newest reading's time and validity,
    carried. A reading at 98 % of its range or beyond is saturated, one that has repeated
    :func:`stuck_runs` times running (at least ``STUCK_REPEATS_ACCEL``) is stuck: neither
    is used (faults.md, causal). The blades' readings held on the rows in one pass."""
    n = rows.size
    out: dict[int, Any] = {}
    parts = []
    for k in sorted(st.blades):
        bc = st.blades[k]
        data = got.get(schemas.accel_topic(k))
        per = su.periods[schemas.accel_topic(k)]
        if data is None:
            out[k] = (np.full((n, 4), np.nan), np.full(n, np.nan), bc.accel_rep,
                      _channels(rows, np.zeros(0, np.int64), np.zeros((0, 4), bool),
                                bc.accel_last, per), bc.accel_last)
            continue
        x = np.column_stack([data[1][c] for c in CHANNELS])
        flags, rep = stuck(x, bc.accel_rep, STUCK_REPEATS_ACCEL)
        rng = su.cfg.accel_for(k).range_m_s2
        x = np.where(flags | (np.abs(x) >= 0.98 * rng), np.nan, x)
        ok = np.isfinite(x)
        parts.append((k, data[0], x, per))
        out[k] = (rep, _channels(rows, data[0], ok, bc.accel_last, per),
                  (int(data[0][-1]), ok[-1]))
    if parts:
        raw, age = rt.held_many([p[1] for p in parts], [p[2] for p in parts], rows,
                                [p[3] for p in parts])
        for b, (k, *_) in enumerate(parts):
            out[k] = (raw[b], age[b], *out[k])
    return dict(sorted(out.items()))


def _channels(rows: NDArray[np.int64], t: NDArray[np.int64], ok: NDArray[np.bool_],
              carried: tuple[int, NDArray[np.bool_]] | None, period_ns: float
              ) -> NDArray[np.int8]:
    """At each row, how many channels of the newest reading at or before it are valid,
    that reading at most ``MAX_AGE_PERIODS`` periods old (0 without one)."""
    i = np.searchsorted(t, rows, side="right") - 1
    t_new = np.where(i >= 0, t[np.maximum(i, 0)] if t.size else 0,
                     carried[0] if carried is not None else np.iinfo(np.int64).min // 2)
    valid = np.where((i >= 0)[:, None], ok[np.maximum(i, 0)] if t.size else False,
                     carried[1] if carried is not None else False)
    fresh = (rows - t_new) <= rt.MAX_AGE_PERIODS * period_ns
    return np.where(fresh, valid.sum(axis=1), 0).astype(np.int8)


def _axes(su: Setup, st: State, rows: NDArray[np.int64], rot: Array,
          hub: tuple[NDArray[np.int64], Array], las: dict[int, LaserRows],
          tracks: dict[int, dict[str, tuple[Array, Array]]], prior: dict[int, Array],
          acc: dict[int, tuple[Any, ...]], fresh: dict[int, NDArray[np.bool_]]
          ) -> tuple[Any, Any, Any, int, dict[int, Orientation], dict[int, NDArray[np.int8]]]:
    """Every blade's axis filters with the accelerometers (est. 13): each
    identification's models from its time on, the rigid state carried from one to the
    next; before the first, the lasers' tracks. One :func:`advance_stack` per
    identification in the block for all blades and both axes; for a blade whose prior
    is another blade's somewhere in it (its lasers lost), its lag filter again with its
    own flap estimate in the known inputs (:func:`_own_flap`, est. 13.5). Each
    accelerometer channel is read with the sign :func:`_oriented` finds for it."""
    n = rows.size
    ks = list(las)
    keys = [(k, a) for k in ks for a in AXES]
    started = rows >= su.t_start_ns
    # every filter's states, σ and pseudo-measurements (2 K, n, ·): the tracks' before
    # the first identification
    X = np.stack([tracks[k][a][0][:, :3] for k, a in keys])
    S = np.stack([tracks[k][a][1] for k, a in keys])
    if not started.all():
        X[:, ~started] = np.nan
        S[:, ~started] = np.nan
    P = np.full((len(keys), n, 2), np.nan)
    axes = {k: dict(st.blades[k].axes) for k in ks}
    orient = {k: st.blades[k].orient for k in ks}
    flipped = np.repeat(_bits(np.stack([orient[k].flip for k in ks])[:, None]), n, axis=1)
    ident = next(iter(st.blades.values())).ident
    which = np.searchsorted(su.ident_t_ns, rows, side="right") - 1
    if (which >= 0).any():
        motion = _motion(su, rows, rot, hub, [prior[k] for k in ks], [acc[k][1] for k in ks],
                         ks)
        for i in np.unique(which[which >= 0]).tolist():
            sel = np.flatnonzero(which == i)
            r = slice(int(sel[0]), int(sel[-1]) + 1)
            if i != ident:  # the new models from here: the rigid state carried over
                axes = {k: {a: _handover(axes[k][a], su.axes[i][k][a].d,
                                         *_track_before(st, las, tracks, su.axes[i][k][a],
                                                        k, a, r.start))
                            for a in AXES} for k in ks}
                ident = i
            Y = _corrected(su, ks, i, r, acc)
            signs = _signs(su, i, ks, orient)
            y = Y * np.repeat(signs[0], r.stop - r.start, axis=0)  # as carried in
            Z = _pseudo(su, ks, r, n, acc, y, motion, las, tracks)  # (2 K, m, 4)
            terms = _gate_terms(su, i, ks, r, tracks, fresh)
            sgn, orient, turned = _oriented(su, ks, r, n, y, motion, Z, terms, orient, signs)
            Y = Y * sgn
            if turned:  # a channel read the other way from a row on
                Z = _pseudo(su, ks, r, n, acc, Y, motion, las, tracks)
            flipped[:, r] = _bits(sgn.reshape(len(ks), -1, 4))
            P[:, r] = Z[:, :, :2]  # the pseudo-measurements themselves, before the gate
            Z = _gated(Z, terms)
            cms = [su.axes[i][k][a] for k, a in keys]
            xr = rt.restart_states(Z, max(cm.d for cm in cms))
            age = np.stack([las[k].ages[r] for k in ks]).repeat(len(AXES), axis=0)
            carried = [axes[k][a] for k, a in keys]
            xs, sig, cs = advance_stack(cms, Z, age, carried, xr)
            redo = [b for b, k in enumerate(ks) if not fresh[k][r].all()]
            if redo:
                _own_flap(su, i, r, rows, rot, hub, las, tracks, prior, acc, fresh, redo, ks,
                          xs, sig, cs, Z, P, cms, age, carried, Y)
            # σ as the identification found it over its window (est. 13.3b)
            X[:, r], S[:, r] = xs[:, :, :3], sig * su.sigma_scales(i, ks)
            for j, (k, a) in enumerate(keys):
                axes[k][a] = cs[j]
    out = {k: {a: (X[j], S[j]) for j, a in zip(range(2 * b, 2 * b + 2), AXES, strict=True)}
           for b, k in enumerate(ks)}
    pseudo = {k: {a: (P[j, :, 0], P[j, :, 1])
                  for j, a in zip(range(2 * b, 2 * b + 2), AXES, strict=True)}
              for b, k in enumerate(ks)}
    return out, pseudo, axes, ident, orient, {k: flipped[b] for b, k in enumerate(ks)}


def _bits(sgn: Array) -> NDArray[np.int8]:
    """The channels read reversed (sign −1 on the last axis, 4) as bits."""
    return ((sgn < 0) * (1 << np.arange(4))).sum(axis=-1).astype(np.int8)


GateTerms = tuple[Array, Array, NDArray[np.bool_]]


def _gate_terms(su: Setup, i: int, ks: list[int], r: slice,
                tracks: dict[int, dict[str, tuple[Array, Array]]],
                fresh: dict[int, NDArray[np.bool_]]) -> GateTerms | None:
    """What the gate (:func:`_gated`) and the reversal test (:func:`_oriented`) compare
    the blades' pseudo-α with over the rows ``r`` under identification i, (2 K, m) in the
    order (blade, axis): the laser tracks' α, the expected difference (the pseudo-α's
    error, :func:`.realtime.pseudo_alpha_sigma`, and the track's σ) and where the track is
    fresh. ``None`` where the identification has no gate (its own set-up, without bands)."""
    if not su.gate_sigma:
        return None
    g = su.gate_sigma[i]
    sig = np.array([g[k][a] for k in ks for a in AXES])
    if not np.isfinite(sig).any():
        return None
    track = np.stack([tracks[k][a][0][r, 0] for k in ks for a in AXES])
    track_sig = np.stack([tracks[k][a][1][r, 0] for k in ks for a in AXES])
    ok = np.stack([fresh[k][r] for k in ks for _ in AXES])
    return track, np.sqrt(sig[:, None] ** 2 + track_sig**2), ok


def _gated(Z: Array, terms: GateTerms | None) -> Array:
    """``Z`` (2 K, m, 4, blade-major) with an axis's pseudo-measurements (α and α̈) left
    out at a row where its α differs from the blade's fresh laser track by more than
    ``GATE_SIGMAS`` of their expected difference (est. 13.5, :func:`_gate_terms`). Each
    system checks the other there; where the track is not fresh (the lasers lost), there
    is nothing to check against. Row by row, so the blocks' starts do not matter."""
    if terms is None:
        return Z
    track, scale, ok = terms
    lim = rt.GATE_SIGMAS * scale
    out = np.abs(Z[:, :, 0] - track) > lim  # NaN compares False: kept
    out &= ok & np.isfinite(lim)
    if not out.any():
        return Z
    Z = Z.copy()
    Z[:, :, :2][out] = np.nan
    return Z


def _own_flap(su: Setup, i: int, r: slice, rows: NDArray[np.int64], rot: Array,
              hub: tuple[NDArray[np.int64], Array], las: dict[int, LaserRows],
              tracks: dict[int, dict[str, tuple[Array, Array]]], prior: dict[int, Array],
              acc: dict[int, tuple[Any, ...]], fresh: dict[int, NDArray[np.bool_]],
              redo: list[int], ks: list[int], xs: Array, sig: Array, cs: list[Carry],
              Z: Array, P: Array, cms: list[Compiled], age: Array, carried: list[Carry],
              Y: Array) -> None:
    """The lag filters of the blades ``redo`` (their places in ``ks``) again over the
    rows ``r``, with the blade's own flap estimate (β, β̇, β̈ at the row, its flap
    filter's, so causal) in the known inputs where its prior is another blade's
    (est. 13.5). The lag readings carry the Coriolis term 2Ω(r−e)ββ̇ (physics.md
    eq. 2.9, about 1 m/s²), and the blade ahead's β a quarter revolution earlier errs by
    ten times the blade's own flap filter (a1's blade 3 while stuck: 0.18° against
    0.019°). At a row where the prior is the blade's own, the pass is the first's, so
    the result does not depend on where the blocks begin. ``xs``, ``sig``, ``cs``, ``Z``
    (the stack's, blade-major) and ``P`` (the block's pseudo-measurements, rows ``r``)
    are updated in place. ``Y``: the blades' corrected readings over ``r``, as read
    (:func:`_oriented`)."""
    kr = [ks[b] for b in redo]
    lag = [2 * b + 1 for b in redo]
    pr = []
    for k, b in zip(kr, redo, strict=True):
        p = prior[k].copy()
        flap = xs[2 * b, :, :3]
        use = ~fresh[k][r] & np.isfinite(flap[:, 0])
        p[r][use, :3] = flap[use]
        pr.append(p)
    Yr = Y.reshape(len(ks), -1, 4)[redo].reshape(-1, 4)
    Zr = _pseudo(su, kr, r, rows.size, acc, Yr,
                 _motion(su, rows, rot, hub, pr, [acc[k][1] for k in kr], kr), las, tracks)
    P[lag, r] = Zr[1::2, :, :2]  # before the gate
    Zk = _gated(Zr, _gate_terms(su, i, kr, r, tracks, fresh))[1::2]
    sub = [cms[f] for f in lag]
    d = max(cm.d for cm in sub)
    x2, s2, c2 = advance_stack(sub, Zk, age[lag], [carried[f] for f in lag],
                               rt.restart_states(Zk, d))
    xs[lag] = 0.0
    xs[lag, :, :d] = x2
    sig[lag] = s2
    Z[lag] = Zk
    for f, c in zip(lag, c2, strict=True):
        cs[f] = c


def _motion(su: Setup, rows: NDArray[np.int64], rot: Array,
            hub: tuple[NDArray[np.int64], Array], prior: list[Array], age_s: list[Array],
            ks: list[int]) -> tuple[BladeMotion, Array]:
    """The blades' known motion where their readings were taken, their age before the
    row (est. 13.2), and the hub's specific force then: the blades ``ks`` laid end to
    end (blade-major, ``len(ks)`` × the rows), so that each step is one pass for all."""
    K = len(ks)
    p = np.concatenate(prior)
    psi = np.concatenate([blade_azimuth(rot[:, 0], k, su.cfg.n_blades) for k in ks])
    known = BladeMotion(p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 4], p[:, 5], p[:, 6],
                        np.tile(rot[:, 1], K), np.tile(rot[:, 2], K), psi)
    tau = np.concatenate(age_s)
    tau = np.where(np.isnan(tau), 0.0, tau)
    return (rt.earlier(known, p[:, 7], tau),
            hub_at(hub, np.tile(rows, K) - np.rint(tau * 1e9).astype(np.int64)))


def ahead_rows(su: Setup) -> int:
    """Grid rows in a quarter revolution at the nominal speed: the time the blade ahead
    takes to reach a blade's azimuth (for N blades, 1/N revolution)."""
    return max(int(round(2 * np.pi / (su.cfg.n_blades * su.cfg.rotor.nominal_speed_rad_s
                                      * su.dt_s))), 1)


def _fresh(su: Setup, st: State, las: dict[int, LaserRows]) -> dict[int, NDArray[np.bool_]]:
    """The rows where each blade's lasers' tracks are fresh: a sample at most
    ``FRESH_PERIODS`` laser periods old (the rows since the last, carried in the flap
    track's carry). Beyond, a track is the jerk model's extrapolation, which drifts."""
    ks = list(las)
    since = _since(np.isfinite(np.stack([las[k].either[:, 0] for k in ks])),
                   np.array([st.blades[k].tracks["flap"].blind for k in ks])[:, None])
    per_rows = np.array([su.periods.get(schemas.laser_topic(k), 0.0) for k in ks]) \
        * 1e-9 / su.dt_s
    fresh = since <= np.maximum(FRESH_PERIODS * per_rows, 1.0)[:, None]
    return {k: fresh[b] for b, k in enumerate(ks)}


def _sources(las: dict[int, LaserRows], fresh: dict[int, NDArray[np.bool_]],
             prior: dict[int, Array], st: State
             ) -> tuple[dict[int, NDArray[np.int8]], dict[int, int]]:
    """Each blade's source of the prior motion and θ at each row (``rebuild.SOURCES``):
    the kind of the blade's newest laser sample (inside the hangar grid or extrapolated)
    while its track is fresh; else the other blades' where they gave θ; else none. And
    the newest sample's kind, carried."""
    ks = list(las)
    ang = np.stack([las[k].ang[:, 0] for k in ks])
    ang_m = np.stack([las[k].ang_m[:, 0] for k in ks])
    kind = np.where(np.isfinite(ang), SRC_LASER, np.where(np.isfinite(ang_m), SRC_EXTRAP, -1))
    idx = _last(kind >= 0)
    kind0 = np.array([st.blades[k].laser_kind for k in ks])[:, None]
    last = np.where(idx >= 0, np.take_along_axis(kind, np.maximum(idx, 0), axis=1), kind0)
    theta = np.stack([prior[k][:, 6] for k in ks])
    src = np.where(np.stack([fresh[k] for k in ks]) & (last >= 0), last,
                   np.where(np.isfinite(theta), SRC_REBUILT, SRC_NONE)).astype(np.int8)
    return ({k: src[b] for b, k in enumerate(ks)},
            {k: int(last[b, -1]) for b, k in enumerate(ks)})


def _ahead(su: Setup, st: State, tracks: dict[int, dict[str, tuple[Array, Array]]],
           fresh: dict[int, NDArray[np.bool_]], rot: Array
           ) -> tuple[dict[int, Array], dict[int, Array]]:
    """Each blade's prior motion (n, 8: β, β̇, β̈, ζ, ζ̇, ζ̈, θ, θ̇) for the
    accelerometers' known inputs and θ's de-rotation (est. 13.5): its lasers' tracks;
    where they have no estimate (the lasers lost), the tracks of the blade ahead when
    it passed this azimuth, ``m`` blades ahead ``m/N`` revolution earlier, the nearest
    that has one. The blades share one swashplate and one flow: at one azimuth, their
    motion differs by their dissimilarity and by what changed in that time. Where no
    blade ahead had one either, the blade's own track while it still predicts (up to
    ``TRACK_HORIZON_REV``, est. 13.5d; the outputs' source says ``rebuilt`` there too).
    The history carried is the rows the farthest blade ahead needs."""
    N = su.cfg.n_blades
    L = ahead_rows(su)
    n = rot.shape[0]
    keep = (N - 1) * L
    mine = {k: np.column_stack([tracks[k][a][0] for a in ANGLES]) for k in tracks}
    own = {k: np.where(fresh[k][:, None], x, np.nan) for k, x in mine.items()}
    hist = {k: np.vstack([st.history.get(k, np.full((keep, 9), np.nan)), own[k]])
            for k in own}
    prior = {}
    for k in own:
        x = own[k].copy()
        for m in range(1, N):
            j = (k - 1 + m) % N + 1
            if j not in hist:
                continue
            lost = np.isnan(x[:, 0])
            if not lost.any():
                break
            src = hist[j][keep - m * L:keep - m * L + n]
            x[lost] = src[lost]
        # where no blade ahead had its lasers at this azimuth either (a pull-up takes
        # every blade's beyond the grid at the same azimuth), the blade's own track
        # while it still predicts (up to TRACK_HORIZON_REV, est. 13.5d): the known inputs'
        # motion is needed only roughly, and without it there are no
        # pseudo-measurements at all
        lost = np.isnan(x[:, 0])
        x[lost] = mine[k][lost]
        prior[k] = x[:, :8]
    return prior, {k: h[-keep:] for k, h in hist.items()}


def swashplates(psi_k: Array, theta: Array) -> Array:
    """Every blade's θ and θ̇ (n, N, 2) from the other blades' at the same rows
    (est. 13.5): they share one swashplate, so at each instant ``θ_j = θ₀ + θ₁c cos ψ_j
    + θ₁s sin ψ_j``, fitted to those that have one (:func:`.mbc.rebuild_blades`, all
    leave-one-out fits at once); NaN where fewer than three do. ``psi_k`` (n, N) every
    blade's azimuth, ``theta`` (n, N, 2) every blade's θ and θ̇."""
    # θ̇_j is linear in (1, cos ψ_j, sin ψ_j) too (mbc. 3): the same fit of the rates
    # gives θ̇_k, the Ω terms included
    n = theta.shape[0]
    both = mbc.rebuild_blades(np.vstack([theta[:, :, 0], theta[:, :, 1]]),
                              np.vstack([psi_k, psi_k]))
    return np.stack([both[:n], both[n:]], axis=2)


def _theta_prior(su: Setup, st: State, own: dict[int, Array],
                 fresh: dict[int, NDArray[np.bool_]], prior: dict[int, Array],
                 rot: Array) -> dict[int, float]:
    """θ and θ̇ of a blade without its lasers from :func:`swashplate` of the others,
    plus the blade's own offset from it, learned while its lasers were there (an
    exponential mean over ``THETA_OFFSET_S``); in ``prior`` in place. Returns the
    offsets carried."""
    N = su.cfg.n_blades
    if N < 4:  # with one lost, the others cannot fit θ₀, θ₁c, θ₁s and check them
        return dict(st.theta_offset)
    own = {k: np.where(fresh[k][:, None], x, np.nan) for k, x in own.items()}
    psi_k = np.column_stack([blade_azimuth(rot[:, 0], k, N) for k in range(1, N + 1)])
    theta = np.stack([own[k][:, 6:8] if k in own else np.full((rot.shape[0], 2), np.nan)
                      for k in range(1, N + 1)], axis=1)
    a = min(su.dt_s / THETA_OFFSET_S, 1.0)
    carried = {}
    sws = swashplates(psi_k, theta)
    ks = list(own)
    diff = np.stack([own[k][:, 6] - sws[:, k - 1, 0] for k in ks])  # (K, n)
    seen = np.isfinite(diff)
    prev0 = np.array([st.theta_offset.get(k, np.nan) for k in ks])
    # the exponential mean over the rows where both are known, from the last block's
    # (the first: from itself)
    ema = np.full(diff.shape, np.nan)
    if seen.all() and diff.shape[1]:  # the usual block: every blade's, in one filter
        prev = np.where(np.isnan(prev0), diff[:, 0], prev0)
        ema, _ = signal.lfilter([a], [1.0, a - 1.0], diff, axis=1,
                                zi=((1.0 - a) * prev)[:, None])
    else:
        prev = prev0.copy()
        for b in np.flatnonzero(seen.any(axis=1)).tolist():
            x = diff[b, seen[b]]
            if np.isnan(prev[b]):
                prev[b] = x[0]
            ema[b, seen[b]] = signal.lfilter([a], [1.0, a - 1.0], x,
                                             zi=[(1.0 - a) * prev[b]])[0]
    idx = _last(seen)
    last_ema = ema[np.arange(len(ks))[:, None], np.maximum(idx, 0)]
    offset = np.where(idx >= 0, last_ema, np.where(np.isfinite(prev), prev, 0.0)[:, None])
    for b, k in enumerate(ks):
        carried[k] = float(last_ema[b, -1]) if idx[b, -1] >= 0 else float(prev[b])
        sw = sws[:, k - 1]
        lost = np.isnan(own[k][:, 6]) & np.isfinite(sw[:, 0])
        prior[k][lost, 6] = sw[lost, 0] + offset[b, lost]
        prior[k][lost, 7] = sw[lost, 1]
    return carried


def mbc_basis(psi_k: Array) -> tuple[Array, Array]:
    """The multi-blade basis (n, N, N) at the blades' azimuths (n, N) and its derivative
    in ψ: the collective 1, then cos mψ_k, sin mψ_k for m = 1 … (N − 1)/2, and for an
    even N the reactionless (−1)^k: square and invertible (docs/estimation.md §7)."""
    n, N = psi_k.shape
    cols, dcols = [np.ones((n, N))], [np.zeros((n, N))]
    for m in range(1, (N - 1) // 2 + 1):
        cols += [np.cos(m * psi_k), np.sin(m * psi_k)]
        dcols += [-m * np.sin(m * psi_k), m * np.cos(m * psi_k)]
    if N % 2 == 0:
        alt = np.tile((-1.0) ** np.arange(N), (n, 1))
        cols.append(alt)
        dcols.append(np.zeros((n, N)))
    return np.stack(cols, axis=2), np.stack(dcols, axis=2)


def mbc_weights(N: int) -> Array:
    """``1 / diag(BᵀB)`` of :func:`mbc_basis` for N blades equally spaced: 1/N for the
    collective and the reactionless, 2/N for each cos mψ and sin mψ."""
    w = np.full(N, 2.0 / N)
    w[0] = 1.0 / N
    if N % 2 == 0:
        w[-1] = 1.0 / N
    return w


def _theta_swash(su: Setup, st: State, prior: dict[int, Array], rot: Array
                 ) -> tuple[Carry, ...]:
    """Every blade's θ and θ̇ through the swashplate (est. 13.5b): the blades' θ at each
    row in multi-blade coordinates (:func:`mbc_basis`, an instantaneous change of basis),
    each coordinate tracked by the jerk model of ``THETA_MBC_PSD`` (it is the
    swashplate's motion, slow beside θ's 1/rev), and back: θ_k = Σ_j B_kj c_j, θ̇_k =
    Σ_j (B_kj ċ_j + Ω ∂B_kj/∂ψ c_j). In ``prior`` in place where every blade has a θ.
    Each blade thus reads the noise of all N lasers, less the motion's own bandwidth."""
    N = su.cfg.n_blades
    if su.swash is None or sorted(prior) != list(range(1, N + 1)):
        return st.swash
    n = rot.shape[0]
    psi_k = np.column_stack([blade_azimuth(rot[:, 0], k, N) for k in range(1, N + 1)])
    B, dB = mbc_basis(psi_k)
    th = np.column_stack([prior[k][:, 6] for k in range(1, N + 1)])
    ok = np.isfinite(th).all(axis=1) & np.isfinite(psi_k).all(axis=1)
    # the basis's columns are orthogonal at the ICD's azimuths, (k − 1)/N turn apart:
    # BᵀB = diag(N, N/2, …, N/2, N), so c = (BᵀB)⁻¹ Bᵀ θ without a solve
    c = np.where(ok[:, None], np.einsum("nkj,nk->nj", B, th) * mbc_weights(N), np.nan)
    z = np.full((N, n, 4), np.nan)
    z[:, :, 2] = c.T
    xr = np.zeros((N, n, 3))
    xr[:, :, 0] = np.where(np.isnan(z[:, :, 2]), 0.0, z[:, :, 2])
    carry = st.swash if st.swash else tuple(Carry(np.zeros(3)) for _ in range(N))
    xs, _, cs = advance_stack([su.swash] * N, z, np.zeros((N, n)), list(carry), xr)
    cf, cd = xs[:, :, 0].T, xs[:, :, 1].T
    theta = np.einsum("nkj,nj->nk", B, cf)
    theta_dot = np.einsum("nkj,nj->nk", B, cd) + rot[:, 1:2] * np.einsum("nkj,nj->nk", dB, cf)
    for k in range(1, N + 1):
        use = np.isfinite(theta[:, k - 1])
        prior[k][use, 6] = theta[use, k - 1]
        prior[k][use, 7] = theta_dot[use, k - 1]
    return tuple(cs)


def _handover(c: Carry, d: int, x_track: Array, since_track: int) -> Carry:
    """An axis filter's carry into a new identification's model of ``d`` states: its
    rigid state, or, where it had none (the first identification, or after a break),
    the lasers' track's state ``x_track`` after the row before, with the rows since the
    lasers' last sample (``since_track``, :func:`_track_before`) as the rows since its
    last measurement and since its last laser row: the phase its first row's gain is
    taken at (est. 13.2b), not "long ago" (``PHASES``, the gain of a filter whose lasers
    have been lost)."""
    x = np.zeros(d)
    if c.live:
        src, since, blind = c.x[:3], c.since, c.blind
    else:
        src, since, blind = x_track[:3], since_track, since_track
    if not np.isfinite(src).all():
        return Carry(x, c.blind, False, since)
    x[:3] = src
    return Carry(x, blind, True, since)


def _track_before(st: State, las: dict[int, LaserRows],
                  tracks: dict[int, dict[str, tuple[Array, Array]]], cm: Compiled, k: int,
                  axis: str, r0: int) -> tuple[Array, int]:
    """Blade k's laser track of ``axis`` after the block's row ``r0 − 1`` (the carried
    one for ``r0 = 0``; NaN where it had none), and the rows since its lasers' last
    sample that the filter ``cm`` can use (the grid's where its laser row has a noise,
    the margin's where its extrapolated row has; 0 at a sample), counted on from the
    track's carry where the block has none before ``r0``; at most ``PHASES``. The
    state after the row before: the row ``r0`` itself is the new filter's first."""
    j = AXES.index(axis)
    c = st.blades[k].tracks[axis]
    x = tracks[k][axis][0][r0 - 1] if r0 else (c.x if c.live else np.full(3, np.nan))
    seen = ((np.isfinite(las[k].ang[:r0, j]) & cm.usable[2])
            | (np.isfinite(las[k].ang_m[:r0, j]) & cm.usable[3]))
    got = np.flatnonzero(seen)
    since = r0 - 1 - int(got[-1]) if got.size else c.since + r0
    return x, min(since, PHASES)


def _at_rows(motion: tuple[BladeMotion, Array], K: int, n: int, r: slice
             ) -> tuple[BladeMotion, Array]:
    """:func:`_motion`'s known motion and hub force of the ``K`` blades over the rows
    ``r`` of the block's ``n`` (blade-major)."""
    at_reading, h = motion
    if r.stop - r.start == n:
        return at_reading, h
    idx = (np.arange(K)[:, None] * n + np.arange(r.start, r.stop)).ravel()
    return at_reading.rows(idx), h[idx]  # type: ignore[arg-type]


def _by_geometry(su: Setup, ks: list[int], m: int
                 ) -> list[tuple[AccelerometerConfig, NDArray[np.intp] | None]]:
    """The blades ``ks`` by their accelerometers' geometry, for one pass per geometry:
    each with its rows of a blade-major (K m)-row array, ``None`` where every blade has
    it (the usual case: no gather)."""
    geos = [su.cfg.accel_for(k) for k in ks]
    if all(g == geos[0] for g in geos):
        return [(geos[0], None)]
    return [(geo, (np.array([j for j, g in enumerate(geos) if g == geo])[:, None] * m
                   + np.arange(m)).ravel()) for geo in dict.fromkeys(geos)]


def _corrected(su: Setup, ks: list[int], i: int, r: slice, acc: dict[int, Any]) -> Array:
    """The blades' readings over the rows ``r`` corrected by identification i's errors,
    ``(reading − b)/k`` (est. 3.3), (K m, 4) blade-major."""
    m = r.stop - r.start
    raw = np.concatenate([acc[k][0][r] for k in ks])
    bias, scale = (np.repeat(v, m, axis=0) for v in su.corrections(i, tuple(ks)))
    return (raw - bias) / scale


def _signs(su: Setup, i: int, ks: list[int], orient: dict[int, Orientation]
           ) -> tuple[Array, Array]:
    """The sign each channel of the blades ``ks`` is read with under identification i
    (K, 4), and the signs of its scale factors: the reading's own sign is kept where the
    identification's scale factor has another than the one it was read with before
    (:func:`_oriented`)."""
    k_sign = np.sign(su.corrections(i, tuple(ks))[1])
    prev = np.stack([orient[k].k_sign for k in ks])
    flip = np.stack([orient[k].flip for k in ks])
    flip = np.where(np.isfinite(k_sign) & np.isfinite(prev), flip * k_sign * prev, flip)
    return flip, np.where(np.isfinite(k_sign), k_sign, prev)


def _oriented(su: Setup, ks: list[int], r: slice, n: int, y: Array,
              motion: tuple[BladeMotion, Array], Z: Array, terms: GateTerms | None,
              orient: dict[int, Orientation], signs: tuple[Array, Array]
              ) -> tuple[Array, dict[int, Orientation], bool]:
    """The sign each channel's corrected reading is read with over the rows ``r``: the
    reversal test (est. 13.5, faults.md). ``y`` (K m, 4) holds the readings as carried in
    (the corrected ones times ``signs``' first), ``Z`` the pseudo-measurements from them
    (:func:`_pseudo`).

    Where the blade's laser track is fresh, the gate's differences (:func:`_gated`: each
    axis's pseudo-α less the track's, in their expected error, ``d``) are set against
    what they would be with one channel read the other way, ``d + Δ_c``
    (:func:`.measurements.flip_effects`). The evidence for that channel is the CUSUM of
    ``|d|² − |d + Δ_c|²``, twice the log-likelihood ratio were they white. A channel is
    read the other way from the row where its CUSUM passes ``REVERSED_EVIDENCE``, the
    flipped reading having kept every row within the gate since the CUSUM last stood at
    zero, for at least ``REVERSED_HOLD_S``: a reversal fits from its onset on, an impact
    burst no flip explains for long. The test then starts again from that row, with the
    channel as now read. A healthy channel's evidence falls by ``|Δ_c|²`` a row.

    ``signs``: :func:`_signs`'s, the channels' signs as carried into the identification
    in force and its scale factors' (the reading's own sign is kept where a new
    identification's scale factor has another). Each row's decision uses
    the rows up to it, with the CUSUM carried, so the blocks' starts do not matter.
    Returns the signs, the orientations carried on and whether any channel turned here."""
    K, m = len(ks), r.stop - r.start
    flip, k_sign = signs
    carried = np.stack([orient[k].evidence for k in ks])  # (K, 3, 4)
    if terms is None:
        return (np.repeat(flip, m, axis=0), {k: Orientation(flip[b], carried[b], k_sign[b])
                                             for b, k in enumerate(ks)}, False)
    sub, _ = _at_rows(motion, K, n, r)
    e = su.cfg.rotor.hinge_offset_m
    eff = np.empty((K * m, 4, 2))
    for geo, at in _by_geometry(su, ks, m):  # each geometry's blades at once
        sel = slice(None) if at is None else at
        eff[sel] = flip_effects(y[sel], sub.theta[sel], sub.omega[sel] ** 2, geo, e)
    track, scale, fresh_ = (x.reshape(K, 2, m).transpose(0, 2, 1) for x in terms)
    base = (Z[:, :, 0].reshape(K, 2, m).transpose(0, 2, 1) - track) / scale  # (K, m, 2)
    step_ = eff.reshape(K, m, 4, 2) / scale[:, :, None, :]  # each channel flipped
    ok = (np.isfinite(base).all(axis=-1) & np.isfinite(step_).all(axis=(-1, -2))
          & fresh_[..., 0])
    if not ok.all():
        base = np.where(ok[..., None], base, 0.0)
        step_ = np.where(ok[..., None, None], step_, 0.0)
    s = np.ones((K, m, 4))  # each channel's sign against ``flip``, row by row
    hold = rt.REVERSED_HOLD_S / su.dt_s

    def evidence(bs: Any, j: int, S0: Array) -> tuple[Array, Array, Array, Array]:
        # the blades ``bs`` from row j: each channel flipped against as read, the drop of
        # the squared differences (twice the Gaussian log-likelihood ratio), its CUSUM
        # from S0 on (Lindley's recursion, S = C − min(0, min C), C its running sum);
        # since the CUSUM last stood at zero, how many rows the flipped reading leaves
        # beyond the gate, and how many rows that is; and where a channel turns
        x = ((base[bs, j:, None] + s[bs, j:, :, None] * step_[bs, j:]) ** 2).sum(-1)
        use = ok[bs, j:, None]
        L = (base[bs, j:] ** 2).sum(-1)[..., None] - x  # 0 where not used (base, step 0)
        if j == 0 and not (L > 0.0).any() and not S0[:, 0].any():
            z = np.zeros((S0.shape[0], 1, 4))  # no evidence at all: the CUSUM stays at 0
            return z, z, z, np.zeros((S0.shape[0], 1, 4), bool)
        C = S0[:, :1] + np.cumsum(L, axis=1)
        S = C - np.minimum(np.minimum.accumulate(C, axis=1), 0.0)
        cb = np.cumsum(use & (x > rt.GATE_SIGMAS**2), axis=1)
        rows_ = np.arange(S.shape[1])[None, :, None]
        lz = np.maximum.accumulate(np.where(S <= 0.0, rows_, -1), axis=1)
        since = lz >= 0
        bad = np.where(since, cb - np.take_along_axis(cb, np.maximum(lz, 0), axis=1),
                       S0[:, 1:2] + cb)
        held = np.where(since, rows_ - lz, S0[:, 2:3] + rows_ + 1)
        return S, bad, held, (S > rt.REVERSED_EVIDENCE) & (bad == 0) & (held >= hold)

    S, bad, held, fit = evidence(slice(None), 0, carried)
    last = np.stack([S[:, -1], bad[:, -1], held[:, -1]], axis=1)  # (K, 3, 4)
    turned = bool(fit.any())
    for b in np.flatnonzero(fit.any(axis=(1, 2))):  # rare: a blade with a channel turning
        j, Sb, badb, heldb, fitb = 0, S[b:b + 1], bad[b:b + 1], held[b:b + 1], fit[b:b + 1]
        while (hit := np.flatnonzero(fitb[0].any(axis=1))).size:
            row = j + int(hit[0])
            c = int(np.argmax(np.where(fitb[0, hit[0]], Sb[0, hit[0]], -np.inf)))
            base[b, row:] += s[b, row:, c, None] * step_[b, row:, c]
            s[b, row:, c] *= -1.0
            if row + 1 == m:
                Sb = badb = heldb = np.zeros((1, 1, 4))
                break
            j = row + 1
            Sb, badb, heldb, fitb = evidence(slice(b, b + 1), j, np.zeros((1, 3, 4)))
        last[b] = Sb[0, -1], badb[0, -1], heldb[0, -1]
    sgn = flip[:, None] * s
    out = {k: Orientation(sgn[b, -1], last[b], k_sign[b]) for b, k in enumerate(ks)}
    return sgn.reshape(K * m, 4), out, turned


def _pseudo(su: Setup, ks: list[int], r: slice, n: int, acc: dict[int, Any], corrected: Array,
            motion: tuple[BladeMotion, Array], las: dict[int, LaserRows],
            tracks: dict[int, dict[str, tuple[Array, Array]]]) -> Array:
    """The blades' measurement rows ``[pseudo α, pseudo α̈, laser, extrapolated laser]``
    of flap and lag over the rows ``r``, (2 K, m, 4) in the order (blade, axis): the
    pseudo-measurements (est. 4.0–4.2) from the ``corrected`` readings
    (:func:`_corrected`, as :func:`_oriented` reads them), the lasers at their age
    (est. 13.2). ``motion`` is :func:`_motion`'s for the block's ``n`` rows; the blades
    sharing one geometry go in one pass."""
    e = su.cfg.rotor.hinge_offset_m
    m = r.stop - r.start
    K = len(ks)
    sub, hs = _at_rows(motion, K, n, r)
    age_a = np.concatenate([acc[k][1][r] for k in ks])
    est = np.empty((K * m, 4))
    for geo, at in _by_geometry(su, ks, m):  # each geometry's blades at once
        part, h, a = ((sub, hs, corrected) if at is None else
                      (sub.rows(at), hs[at], corrected[at]))  # type: ignore[arg-type]
        PQ = derotated({c: a[:, j] for j, c in enumerate(CHANNELS)}, part, geo, e, h, None)
        est[slice(None) if at is None else at] = states_from_pq(PQ, e, part.omega**2)
    b, bdd, zz, zdd = est.T
    # each reading is its age old at the row: α then was α − τ α̇ (est. 13.2)
    b, zz = b + age_a * sub.beta_dot, zz + age_a * sub.zeta_dot
    ages = np.concatenate([las[k].ages[r] for k in ks])
    Z = np.empty((K, 2, m, 4))
    for j, (axis, za, zdda) in enumerate((("flap", b, bdd), ("lag", zz, zdd))):
        # the lasers' age beyond its rounding, carried by the track's rate
        rate = np.concatenate([tracks[k][axis][0][r, 1] for k in ks])
        rest = (ages - np.rint(ages / rt.AGE_BIN_S) * rt.AGE_BIN_S) * rate
        ang = np.concatenate([las[k].ang[r, j] for k in ks])
        ang_m = np.concatenate([las[k].ang_m[r, j] for k in ks])
        Z[:, j] = np.stack([za, zdda, ang + rest, ang_m + rest], axis=1).reshape(K, m, 4)
    return Z.reshape(2 * K, m, 4)


# --------------------------------------------------------------------------- drivers


def whole_flight(su: Setup, flight: Flight, rows: NDArray[np.int64],
                 block_rows: int = WHOLE_BLOCK_ROWS) -> Estimates:
    """The real-time estimates of a whole recorded flight on ``rows`` (``run --mode
    realtime``): :func:`step` over it in blocks of ``block_rows`` rows, each with the
    samples stamped up to its last row (the working arrays are a block's, not the
    flight's)."""
    st = start(su)
    parts = []
    prev: int | None = None
    for i in range(0, rows.size, block_rows):
        r = rows[i:i + block_rows]
        st, est = step(su, st, _stamped(flight, prev, int(r[-1])), r)
        parts.append(est)
        prev = int(r[-1])
    return parts[0] if len(parts) == 1 else _joined(parts)


def _stamped(flight: Flight, after_ns: int | None, upto_ns: int) -> Samples:
    """Every topic's samples stamped after ``after_ns`` (``None``: from the first) and up
    to ``upto_ns``: what a block receives."""
    samples = {}
    for name, td in flight.topics.items():
        a = 0 if after_ns is None else int(np.searchsorted(td.t_ns, after_ns, side="right"))
        b = int(np.searchsorted(td.t_ns, upto_ns, side="right"))
        if b > a:
            samples[name] = (td.t_ns[a:b], {f: v[a:b] for f, v in td.fields.items()})
    return samples


def _joined(parts: list[Estimates]) -> Estimates:
    """Consecutive blocks' estimates as one."""
    def cat(get: Any) -> Any:
        return np.concatenate([get(p) for p in parts])

    ks = list(parts[0].states)
    return Estimates(
        cat(lambda p: p.t_ns), cat(lambda p: p.rotor),
        {k: {a: (cat(lambda p, k=k, a=a: p.states[k][a][0]),
                 cat(lambda p, k=k, a=a: p.states[k][a][1])) for a in AXES} for k in ks},
        {k: (cat(lambda p, k=k: p.theta[k][0]), cat(lambda p, k=k: p.theta[k][1]))
         for k in ks},
        {k: cat(lambda p, k=k: p.ang[k]) for k in ks},
        {k: {a: (cat(lambda p, k=k, a=a: p.pseudo[k][a][0]),
                 cat(lambda p, k=k, a=a: p.pseudo[k][a][1])) for a in AXES} for k in ks},
        {k: cat(lambda p, k=k: p.source[k]) for k in ks},
        {k: cat(lambda p, k=k: p.channels[k]) for k in ks},
        {k: cat(lambda p, k=k: p.reversed[k]) for k in ks})


def replay(flight: Flight, rows: NDArray[np.int64], block_ns: int
           ) -> Iterator[tuple[Samples, NDArray[np.int64]]]:
    """A recorded flight as a flight computer would have received it: for each block of
    ``block_ns``, the samples stamped in it and the rows it completes, in order."""
    prev = int(rows[0]) - block_ns
    for end in range(int(rows[0]), int(rows[-1]) + block_ns, block_ns):
        r0, r1 = np.searchsorted(rows, [prev, end], side="right")
        yield _stamped(flight, prev, end), rows[r0:r1]
        prev = end


class Stream:
    """The stream as an object for a caller that keeps no state: ``push(samples, rows)``
    returns the block's :class:`Estimates` (:func:`step`)."""

    def __init__(self, su: Setup) -> None:
        self.setup = su
        self.state = start(su)
        self._warmed: set[int] = set()  # the gain caches warmed already (by id)

    def push(self, samples: Samples, rows: NDArray[np.int64]) -> Estimates:
        self.state, est = step(self.setup, self.state, samples, rows)
        return est

    def prepare(self) -> int:
        """Work a flight computer does before the flight and between blocks, in the
        background: every gain a block could need, solved ahead (:func:`gain_codes`):
        the rotor's, the lasers' tracks' and θ's coordinates' once, and each
        identification's before it takes over, with the stacked tables the blocks
        gather from. Returns how many gains it computed. The estimates do not
        depend on it: a gain not solved ahead is solved in the block that needs it."""
        su = self.setup
        cur = next(iter(self.state.blades.values())).ident
        blades = sorted(self.state.blades)
        todo = [(su.rotor, False)] + [(cm, False) for t in su.tracks.values()
                                       for cm in t.values()]
        # the stacks as the block takes them: the rotor with every laser track
        # (:func:`_filters`), θ's coordinates (:func:`_theta_swash`), the next axes
        stacks = [[su.rotor] + [su.tracks[k][a] for k in blades for a in ANGLES]]
        if su.swash is not None:
            todo.append((su.swash, False))
            stacks.append([su.swash] * su.cfg.n_blades)
        if cur + 1 < len(su.axes):
            nxt = su.axes[cur + 1]
            todo += [(cm, True) for axes in nxt.values() for cm in axes.values()]
            stacks.append([nxt[k][a] for k in blades if k in nxt for a in AXES])
        done = 0
        for cm, pseudo in todo:
            if id(cm.gains) in self._warmed:
                continue
            before = len(cm.gains.index)
            cm.gains.warm(gain_codes(cm, su.dt_s, pseudo))
            done += len(cm.gains.index) - before
            self._warmed.add(id(cm.gains))
        for cms in stacks:  # their tables laid out as the block will gather them
            if cms:
                _stacked(cms, max(cm.d for cm in cms))
        return done


def gain_codes(cm: Compiled, dt_s: float, pseudo: bool) -> list[int]:
    """The (phase, availability, age bin) codes a filter meets: the pseudo rows both or
    neither (``pseudo``: the axis filters'), with the laser, its extrapolation or
    neither; a laser row at every age bin up to a grid step past the step (a sample is
    newer than its row's step, but for a scattered clock's) and at the phases of its
    nominal period, a row short or two long, and after a loss; a row without one at every
    phase. Only rows the filter can use."""
    top = int(np.ceil(2 * dt_s / cm.bin_s)) + 1
    p = cm.gains.period_rows
    laser_phases = sorted({*range(max(p - 1, 1), min(p + 2, PHASES - 1) + 1), PHASES})
    masks = [m | q for m in (0b0100, 0b1000, 0) for q in ((0, 0b0011) if pseudo else (0,))]
    usable = int(cm.usable @ (1 << np.arange(4)))
    return [j * PHASE_CODE + m * rt.BIN_CODES + (b + 1 if m & 0b1100 else 0)
            for m in masks if m & usable == m
            for j in (laser_phases if m & 0b1100 else range(1, PHASES + 1))
            for b in (range(top) if m & 0b1100 else (0,))]


def run(m: rt.AxisModel, dt_s: float, z: Array, age_s: Array, x0: Array | None = None,
        bin_s: float = rt.AGE_BIN_S, period_s: float | None = None
        ) -> tuple[Array, Array]:
    """One axis model over the rows of ``z`` (n, 4) as one block (:func:`advance`): from
    ``x0``, else from its first measurement; its nominal pattern the pseudo rows at every
    row and the laser every ``period_s`` (None: every row). States (n, d) and 1-σ (n, 3)."""
    cm = compiled(m, dt_s, bin_s, period_s, pseudo=True)
    c = Carry(np.zeros(cm.d)) if x0 is None else Carry(np.asarray(x0, float), 0, True)
    xs, sig, _ = advance(cm, z, age_s, c, rt.restart_states(z, cm.d))
    return xs, sig
