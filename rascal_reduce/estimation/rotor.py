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

from rascal_reduce.core.errors import InputError
from rascal_reduce.estimation import prefilter
from rascal_reduce.estimation.align import derivative, interp_gapped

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

    def at(self, t_ns: NDArray[np.int64]) -> RotorState:
        """ψ, Ω, Ω̇ at ``t_ns`` by linear interpolation; NaN across encoder gaps."""
        tq = (t_ns - self.t_ref_ns) * 1e-9
        ts, tg = self.ts, self.tg
        out = RotorState(self.omega_bar * tq + np.interp(tq, tg, self.delta),
                         self.omega_bar + np.interp(tq, tg, self.delta_dot),
                         np.interp(tq, tg, self.delta_ddot))
        g = self.max_gap_s
        bad = (tq < ts[0] - g) | (tq > ts[-1] + g)
        i = np.clip(np.searchsorted(ts, tq, side="right"), 1, ts.size - 1)
        bad |= (ts[i] - ts[i - 1]) > g
        if bad.any():
            for arr in (out.psi_rad, out.omega_rad_s, out.omega_dot_rad_s2):
                arr[bad] = np.nan
        return out


def rotor_track(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, t_ref_ns: int,
                max_gap_s: float = 0.05) -> RotorTrack:
    """Smooth the encoder record (est. 2.1).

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
    ok = np.isfinite(psi_enc_rad)
    t_e, psi = t_enc_ns[ok], psi_enc_rad[ok]
    if t_e.size < 16:
        raise InputError(f"/rotor/azimuth: only {t_e.size} valid samples; the rotor "
                         "azimuth cannot be reconstructed")
    ts = (t_e - t_ref_ns) * 1e-9
    psi_u = np.unwrap(psi)
    omega_bar = float(np.polyfit(ts, psi_u, 1)[0])
    if not omega_bar > 0:
        raise InputError(f"/rotor/azimuth: the azimuth does not increase (mean rotor speed "
                         f"{omega_bar:.3g} rad/s); ICD section 1 requires Omega > 0")
    delta = psi_u - omega_bar * ts
    h = float(np.median(np.diff(ts)))
    fs = 1.0 / h
    # onto a uniform grid at the encoder's own times (est. 1.1), never across a gap
    tg = ts[0] + np.arange(int((ts[-1] - ts[0]) / h) + 1) * h
    tg_ns = t_ref_ns + np.round(tg * 1e9).astype(np.int64)
    d_g = interp_gapped(t_e, delta, tg_ns, max(max_gap_s * 1e9, 3 * h * 1e9))
    pf1 = prefilter.design("offline", fs, 4, min(OMEGA_CORNER_HZ, 0.4 * fs))
    pf2 = prefilter.design("offline", fs, 4, min(OMEGA_CORNER_HZ / 2, 0.2 * fs))
    # encoder gaps are bridged for the filters' sake; :meth:`RotorTrack.at` never reads
    # across them
    bad = ~np.isfinite(d_g)
    if bad.any():
        d_g[bad] = np.interp(tg[bad], tg[~bad], d_g[~bad])
    d_s = prefilter.filtfilt(pf1, d_g)
    d_1 = derivative(d_s, h)
    d_2 = derivative(prefilter.filtfilt(pf2, d_1), h)
    return RotorTrack(t_ref_ns, ts, tg, omega_bar, d_s, d_1, d_2, max_gap_s)


def rotor_state(t_enc_ns: NDArray[np.int64], psi_enc_rad: Array, t_ns: NDArray[np.int64],
                t_ref_ns: int, max_gap_s: float = 0.05) -> RotorState:
    """ψ, Ω, Ω̇ at times ``t_ns`` from encoder samples (est. 2.1)."""
    return rotor_track(t_enc_ns, psi_enc_rad, t_ref_ns, max_gap_s).at(t_ns)
