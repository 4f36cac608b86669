"""Laser-derived blade motion: smoothed β, ζ, θ and their first two time derivatives.

``docs/estimation.md`` §3.1. The calibrated laser angles are the scale-factor fit's
reference (est. 3.1) and the estimator's prior (est. 4.0). Their rates come from
differentiating them, which must not be fooled by the recorder's timing:

1. the angles are resampled, at their true sample times, onto a uniform *motion grid*
   (:func:`~.align.interp_gapped`, est. 1.1), whose period is the laser's median
   interval but at most ``MOTION_PERIOD_MAX_S``;
2. they are smoothed with a zero-phase low-pass at ``SMOOTH_HZ``, far above the rigid
   content (≤ 2/rev) and below the grid's Nyquist rate;
3. they are differentiated with the five-point central difference (est. 3.2), whose
   error on a sinusoid of ω is ``(ωh)⁴/30``: 5e-6 at 2/rev on a 2-ms grid, where
   ``np.gradient``'s three-point one, ``(ωh)²/6``, is 2e-3.

Pure: arrays in, a :class:`~.accel_model.BladeMotion` out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import prefilter as pf_mod
from .accel_model import BladeMotion
from .align import derivative, interp_gapped
from .rotor import RotorState

Array = NDArray[Any]

#: zero-phase smoothing of the laser angles before differentiation: far above the rigid
#: content (≤ 2/rev), it removes only noise
SMOOTH_HZ = 30.0
#: order of that smoothing (Butterworth, applied forwards and backwards)
SMOOTH_ORDER = 4
#: the motion grid is at least this fine, s (the five-point derivative's error at 2/rev is
#: then below 5e-6)
MOTION_PERIOD_MAX_S = 2e-3


def smooth(x: Array, fs_hz: float) -> Array:
    """Zero-phase low-pass of the laser angles (step 2), NaN-aware (prefilter.apply)."""
    return pf_mod.apply(pf_mod.design("offline", fs_hz, SMOOTH_ORDER,
                                      min(SMOOTH_HZ, 0.4 * fs_hz)), x)


def smoothing_gain(fs_hz: float) -> float:
    """Variance ratio of white noise through :func:`smooth`: the sum of the squares of
    its zero-phase impulse response."""
    n = int(2 * fs_hz)
    imp = np.zeros(n)
    imp[n // 2] = 1.0
    return float(np.sum(smooth(imp, fs_hz) ** 2))


def motion_on_grid(ang: Array, h_s: float, rot: RotorState, psi_k: Array) -> BladeMotion:
    """Steps 2–3 on angles already on a uniform grid of period ``h_s``.

    Parameters
    ----------
    ang : ndarray, shape (n, 3)
        β, ζ, θ, rad; NaN where invalid.
    rot, psi_k
        The rotor state and the blade's azimuth on the same grid.
    """
    s = smooth(ang, 1.0 / h_s)
    d1 = derivative(s, h_s)
    d2 = derivative(d1, h_s)
    return BladeMotion(s[:, 0], d1[:, 0], d2[:, 0], s[:, 1], d1[:, 1], d2[:, 1], s[:, 2],
                       rot.omega_rad_s, rot.omega_dot_rad_s2, psi_k)


def motion_at(t_src_ns: NDArray[np.int64], ang: Array, period_ns: float, max_gap_ns: float,
              t_ns: NDArray[np.int64], rot: RotorState, psi_k: Array) -> BladeMotion:
    """Steps 1–3 from laser samples at their own times, evaluated at times ``t_ns``.

    Parameters
    ----------
    t_src_ns, ang : ndarray, shapes (m,) and (m, 3)
        The laser samples' true times and their angles (NaN where invalid).
    period_ns : float
        The laser's median sample interval.
    max_gap_ns : float
        Never interpolated across (:func:`~.align.interp_gapped`).
    t_ns, rot, psi_k
        Where the motion is wanted, with the rotor state and blade azimuth there.
    """
    n = t_ns.size
    if t_src_ns.size < 16 or n == 0:
        nan = np.full(n, np.nan)
        return BladeMotion(nan, nan, nan, nan, nan, nan, nan, rot.omega_rad_s,
                           rot.omega_dot_rad_s2, psi_k)
    h_ns = min(period_ns, MOTION_PERIOD_MAX_S * 1e9)
    g0 = int(t_src_ns[0])
    grid = g0 + np.round(np.arange(int((t_src_ns[-1] - g0) // h_ns) + 1) * h_ns
                         ).astype(np.int64)
    on_grid = interp_gapped(t_src_ns, ang, grid, max_gap_ns)
    s = smooth(on_grid, 1e9 / h_ns)
    d1 = derivative(s, h_ns * 1e-9)
    d2 = derivative(d1, h_ns * 1e-9)
    cols = np.column_stack([s[:, 0], d1[:, 0], d2[:, 0], s[:, 1], d1[:, 1], d2[:, 1],
                            s[:, 2]])
    mot = interp_gapped(grid, cols, t_ns, max(max_gap_ns, 3 * h_ns))
    return BladeMotion(mot[:, 0], mot[:, 1], mot[:, 2], mot[:, 3], mot[:, 4], mot[:, 5],
                       mot[:, 6], rot.omega_rad_s, rot.omega_dot_rad_s2, psi_k)
