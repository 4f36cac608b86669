"""Rotor azimuth, speed and acceleration from the shaft encoder (``docs/estimation.md`` §2).

The encoder gives ψ of blade 1, wrapped to [0, 2π) and quantised. We unwrap it and remove
a straight line at the mean rotor speed, leaving a small, smooth residual δ(t). δ is
resampled, at the encoder's true sample times, onto a uniform grid at the encoder's
median rate (est. 1.1); a zero-phase low-pass smooths it there, and its five-point
derivatives (est. 3.2) give Ω and Ω̇::

    ψ(t) = ψ₀ + Ω̄ t + δ(t),     Ω = Ω̄ + δ̇,     Ω̇ = δ̈                      (est. 2.1)

Then ψ, Ω and Ω̇ are interpolated onto the estimator's time base. Because ψ is almost
linear in time, linear interpolation of the unwrapped azimuth is exact to
``Ω̇ h²/8`` (about 1e-7 rad at 1 kHz).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import windowed_median
from rascal_reduce.core.errors import InputError, SensorFaultWarning
from rascal_reduce.core.spill import Appender, Spill, windows
from rascal_reduce.estimation import prefilter
from rascal_reduce.estimation.align import derivative, interp_gapped
from rascal_reduce.estimation.faults import every_blade_dropout
from rascal_reduce.estimation.notes import Note

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: low-pass corner for ψ and Ω (Hz); Ω̇ uses half of it
OMEGA_CORNER_HZ = 8.0


@dataclass(frozen=True)
class RotorState:
    """Rotor state on a time base, shape (n,) each.

    Attributes
    ----------
    psi_rad : ndarray
        Unwrapped azimuth of blade 1.
    omega_rad_s, omega_dot_rad_s2 : ndarray
    """

    psi_rad: Array
    omega_rad_s: Array
    omega_dot_rad_s2: Array


@dataclass(frozen=True)
class RotorTrack:
    """The smoothed encoder record (est. 2.1), at the encoder's own sample times.

    Attributes
    ----------
    t_ref_ns : int
        Origin of ``ts`` and ``tg``.
    ts : ndarray, shape (m,)
        Encoder sample times, s from ``t_ref_ns`` (for the gap test).
    tg : ndarray, shape (g,)
        The uniform grid of ``delta`` and its derivatives, s from ``t_ref_ns``.
    omega_bar : float
        Mean rotor speed, rad/s.
    delta, delta_dot, delta_ddot : ndarray, shape (m,)
        Smoothed residual δ and its derivatives.
    max_gap_s : float
    """

    t_ref_ns: int
    ts: Array
    tg: Array
    omega_bar: float
    delta: Array
    delta_dot: Array
    delta_ddot: Array
    max_gap_s: float

    def gaps_ns(self) -> list[tuple[int, int]]:
        """The encoder's gaps longer than ``max_gap_s``, where :meth:`at` is NaN:
        ``(last sample before, first sample after)``, ns (the samples' times to the
        nanosecond, from ``ts``)."""
        out: list[tuple[int, int]] = []
        for a, b, _, _ in windows(self.ts.size, TRACK_WINDOW):
            lo = max(a - 1, 0)
            i = np.flatnonzero(np.diff(self.ts[lo:b]) > self.max_gap_s) + lo
            out += [(self.t_ref_ns + round(float(self.ts[j]) * 1e9),
                     self.t_ref_ns + round(float(self.ts[j + 1]) * 1e9)) for j in i.tolist()]
        return out

    def at(self, t_ns: NDArray[np.int64]) -> RotorState:
        """ψ, Ω, Ω̇ at ``t_ns`` by linear interpolation; NaN across encoder gaps."""
        tq = (t_ns - self.t_ref_ns) * 1e-9
        ts = self.ts
        # the grid points around ``tq`` only: ``np.interp`` reads the whole of its
        # ``xp`` and ``fp`` (the spilled record's every page), and the neighbours of
        # each query are the same in the slice
        lo, hi = np.searchsorted(self.tg, [tq.min(), tq.max()]) if tq.size else (0, 0)
        near: slice | NDArray[np.intp] = slice(max(int(lo) - 1, 0), min(int(hi) + 1,
                                                                          self.tg.size))
        if tq.size and (hi - lo) > 8 * tq.size:  # sparse queries: their brackets alone
            i = np.searchsorted(self.tg, tq)
            near = np.unique(np.clip(np.r_[i - 1, i], 0, self.tg.size - 1))
        tg = self.tg[near]
        out = RotorState(self.omega_bar * tq + np.interp(tq, tg, self.delta[near]),
                         self.omega_bar + np.interp(tq, tg, self.delta_dot[near]),
                         np.interp(tq, tg, self.delta_ddot[near]))
        g = self.max_gap_s
        bad = (tq < ts[0] - g) | (tq > ts[-1] + g)
        # (searched within the samples around tq: the same indices, fewer pages read)
        a, b = np.searchsorted(ts, [tq.min(), tq.max()], side="right") if tq.size else (0, 0)
        a, b = max(int(a) - 1, 0), min(int(b) + 1, ts.size)
        i = np.clip(np.searchsorted(ts[a:b], tq, side="right") + a, 1, ts.size - 1)
        bad |= (ts[i] - ts[i - 1]) > g
        if bad.any():
            for arr in (out.psi_rad, out.omega_rad_s, out.omega_dot_rad_s2):
                arr[bad] = np.nan
        return out


#: grid samples per window of :func:`rotor_track`, and the margin each side of a window,
#: s: the order-4 zero-phase smoothers' responses (corners 8 and 4 Hz, slowest pole time
#: constant 0.1 s) decay by e^-90 over it, so that a window's core is the whole
#: record's to rounding
TRACK_WINDOW, TRACK_MARGIN_S = 1 << 16, 10.0


def unwrap_gap_s(omega_rad_s: float) -> float:
    """The longest encoder gap the unwrapping bridges: a quarter of a revolution at the
    nominal speed (58 ms at 27 rad/s), whatever the encoder's rate. Across a longer one
    the count of turns is not known (half a revolution, π/Ω, is where it is lost; a
    quarter leaves the margin for droop and noise), so the state is NaN there."""
    return 0.5 * np.pi / omega_rad_s


def rotor_track(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, t_ref_ns: int,
                max_gap_s: float = 0.05, spill: Spill | None = None) -> RotorTrack:
    """Smooth the encoder record (est. 2.1).

    Window by window (``TRACK_WINDOW``), so that a long record's temporaries are a
    window's: the unwrapping carries its count of turns from window to window, the mean
    speed is a least-squares slope from sums, the grid step the exact median of the
    sample intervals (:func:`~rascal_reduce.core.arrays.windowed_median`), and each
    window of the grid is smoothed with ``TRACK_MARGIN_S`` of the record each side. The
    smoothed record is kept in ``spill`` when given.

    Parameters
    ----------
    t_enc_ns, psi_enc_rad : ndarray, shape (m,)
        Encoder sample times and wrapped readings; NaN readings are dropped.
    t_ref_ns : int
        Time origin for the float seconds used internally.
    max_gap_s : float
        A longer encoder gap cannot be unwrapped safely (a quarter of a revolution at
        27 rad/s takes 58 ms): the state is NaN across it.

    Raises
    ------
    InputError
        If the encoder does not turn (Ω ≤ 0) or has too few samples.
    """
    t_e, ts, psi_u = _unwrapped(t_enc_ns, psi_enc_rad, t_ref_ns, spill)
    m = ts.size
    if m < 16:
        raise InputError(f"/rotor/azimuth: only {m} valid samples; the rotor "
                         "azimuth cannot be reconstructed")
    omega_bar = _slope(ts, psi_u)
    if not omega_bar > 0:
        raise InputError(f"/rotor/azimuth: the azimuth does not increase (mean rotor speed "
                         f"{omega_bar:.3g} rad/s); ICD section 1 requires Omega > 0")
    h = windowed_median(lambda a, b: np.diff(ts[max(a - 1, 0):b]), m, TRACK_WINDOW)
    fs = 1.0 / h
    pf1 = prefilter.design("offline", fs, 4, min(OMEGA_CORNER_HZ, 0.4 * fs))
    pf2 = prefilter.design("offline", fs, 4, min(OMEGA_CORNER_HZ / 2, 0.2 * fs))
    ts0 = float(ts[0])
    g = int((float(ts[-1]) - ts0) / h) + 1
    margin = int(np.ceil(TRACK_MARGIN_S * fs))
    gap_ns = max(max_gap_s * 1e9, 3 * h * 1e9)
    out = {name: Appender(spill) for name in ("tg", "delta", "d1", "d2")}
    for g0, g1, e0, e1 in windows(g, TRACK_WINDOW, margin):
        # the grid at the encoder's own times (est. 1.1), never across a gap
        tg = ts0 + np.arange(e0, e1) * h
        tg_ns = t_ref_ns + np.round(tg * 1e9).astype(np.int64)
        i0, i1 = np.searchsorted(t_e, tg_ns[[0, -1]])
        i0, i1 = max(int(i0) - 8, 0), min(int(i1) + 8, m)
        delta = psi_u[i0:i1] - omega_bar * ts[i0:i1]
        d_g = interp_gapped(np.asarray(t_e[i0:i1]), delta, tg_ns, gap_ns)
        # encoder gaps are bridged for the filters' sake; :meth:`RotorTrack.at` never
        # reads across them
        bad = ~np.isfinite(d_g)
        if bad.any() and not bad.all():
            d_g[bad] = np.interp(tg[bad], tg[~bad], d_g[~bad])
        d_s = prefilter.filtfilt(pf1, d_g)
        d_1 = derivative(d_s, h)
        d_2 = derivative(prefilter.filtfilt(pf2, d_1), h)
        core = slice(g0 - e0, g1 - e0)
        for name, v in (("tg", tg), ("delta", d_s), ("d1", d_1), ("d2", d_2)):
            out[name].append(np.ascontiguousarray(v[core]))
    return RotorTrack(t_ref_ns, ts, out["tg"].done(), omega_bar, out["delta"].done(),
                      out["d1"].done(), out["d2"].done(), max_gap_s)


def _unwrapped(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, t_ref_ns: int,
               spill: Spill | None) -> tuple[NDArray[np.int64], Array, Array]:
    """The valid encoder samples: their times (ns, and s from ``t_ref_ns``) and
    ``np.unwrap`` of their readings, window by window (the same numbers: the running sum
    of the turns carries over)."""
    keep = {name: Appender(spill) for name in ("t", "ts", "psi")}
    last, carry = None, 0.0
    for a, b, _, _ in windows(t_enc_ns.size, TRACK_WINDOW):
        p = np.asarray(psi_enc_rad[a:b], float)
        ok = np.isfinite(p)
        p, t = p[ok], np.asarray(t_enc_ns[a:b])[ok]
        if not p.size:
            continue
        dd = np.diff(p if last is None else np.r_[last, p])
        ddmod = np.mod(dd + np.pi, 2 * np.pi) - np.pi  # np.unwrap's, step by step
        np.copyto(ddmod, np.pi, where=(ddmod == -np.pi) & (dd > 0))
        ph = ddmod - dd
        np.copyto(ph, 0, where=np.abs(dd) < np.pi)
        cum = np.cumsum(np.r_[carry if last is not None else 0.0, ph])
        up = p + (cum[1:] if last is not None else cum)
        last, carry = p[-1:], float(cum[-1])
        keep["t"].append(t)
        keep["ts"].append((t - t_ref_ns) * 1e-9)
        keep["psi"].append(up)
    if last is None:
        return np.empty(0, np.int64), np.empty(0), np.empty(0)
    return keep["t"].done(), keep["ts"].done(), keep["psi"].done()


def _slope(x: Array, y: Array) -> float:
    """The least-squares slope of ``y`` on ``x``, from centred sums over windows."""
    n = x.size
    xm = sum(float(np.sum(x[a:b])) for a, b, _, _ in windows(n, TRACK_WINDOW)) / n
    ym = sum(float(np.sum(y[a:b])) for a, b, _, _ in windows(n, TRACK_WINDOW)) / n
    sxy = sxx = 0.0
    for a, b, _, _ in windows(n, TRACK_WINDOW):
        dx = x[a:b] - xm
        sxy += float(np.dot(dx, y[a:b] - ym))
        sxx += float(np.dot(dx, dx))
    return sxy / sxx


def mean_speed(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, max_gap_s: float) -> float:
    """The encoder's mean speed, rad/s: the least-squares slope of its unwrapped reading,
    as :func:`rotor_track` fits ``omega_bar``; NaN with fewer than two valid samples or
    across a gap longer than ``max_gap_s`` (:func:`unwrap_gap_s`: the count of turns is
    not sure)."""
    t_ref = int(t_enc_ns[0]) if t_enc_ns.size else 0
    _, ts, psi_u = _unwrapped(t_enc_ns, psi_enc_rad, t_ref, None)
    if ts.size < 2 or np.diff(ts).max() >= max_gap_s:
        return float("nan")
    return _slope(ts, psi_u)


def rotor_state(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, t_ns: NDArray[np.int64],
                t_ref_ns: int, max_gap_s: float = 0.05) -> RotorState:
    """ψ, Ω, Ω̇ at times ``t_ns`` from encoder samples (est. 2.1)."""
    return rotor_track(t_enc_ns, psi_enc_rad, t_ref_ns, max_gap_s).at(t_ns)


def azimuth_gap_faults(track: RotorTrack, n_blades: int
                       ) -> tuple[list[dict[str, Any]], list[Note]]:
    """The encoder's gaps (:meth:`RotorTrack.gaps_ns`) as fault records, one per blade
    (``sensor: "accel"``, ``channel: "azimuth"``, ``kind: "dropout"``, as a hub-force
    gap's: every blade's accelerometer model needs ψ and Ω, so the accelerometers are not
    used there), and a warning: ψ and Ω, and so the tip-path plane, are NaN there
    (faults.md)."""
    gaps = track.gaps_ns()
    if not gaps:
        return [], []
    faults = every_blade_dropout("azimuth", gaps, n_blades)
    lost_s = sum(b - a for a, b in gaps) * 1e-9
    note = Note(SensorFaultWarning,
                f"/rotor/azimuth: {len(gaps)} gap(s) longer than the unwrapping bridges "
                f"({track.max_gap_s * 1e3:.0f} ms, a quarter of a revolution), {lost_s:.3g} s "
                "in all: the azimuth and rotor speed are not known there, so the "
                "accelerometers are not used and the tip-path plane is NaN (faults.md)")
    return faults, [note]
