"""Laser-derived blade motion: smoothed β, ζ, θ and their first two time derivatives.

``docs/estimation.md`` §3 (est. 3.1–3.2). The calibrated laser angles are the
scale-factor fit's reference (est. 3.3) and the estimator's prior (est. 4.0). Their rates
come from differentiating them, which must not be fooled by the recorder's timing:

1. the angles are resampled, at their true sample times, onto a uniform *motion grid*
   (:func:`~.align.interp_gapped`, est. 1.1), whose period is the laser's own but at
   most ``MOTION_PERIOD_MAX_S``;
2. they are smoothed with a zero-phase low-pass at ``SMOOTH_HZ``, far above the rigid
   content (≤ 2/rev) and below the grid's Nyquist rate; θ, which is not differentiated and
   is an output of its own, at ``THETA_SMOOTH_PER_REV`` (a swashplate commands it at
   1/rev; its 2/rev loses 1 % there, its noise half its variance against 30 Hz);
3. they are differentiated with the five-point central difference (est. 3.2), whose
   error on a sinusoid of ω is ``(ωh)⁴/30``: 5e-6 at 2/rev on a 2-ms grid, where
   ``np.gradient``'s three-point one, ``(ωh)²/6``, is 2e-3.

Pure: arrays in, a :class:`~.accel_model.BladeMotion` out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation.align import derivative, interp_gapped
from rascal_reduce.estimation.rotor import RotorState
from rascal_reduce.physics.accel_model import BladeMotion

Array = NDArray[Any]

#: zero-phase smoothing of the laser angles before differentiation: far above the rigid
#: content (≤ 2/rev), it removes only noise
SMOOTH_HZ = 30.0
#: order of that smoothing (Butterworth, applied forwards and backwards)
SMOOTH_ORDER = 4
#: θ's own smoothing corner, per rev
THETA_SMOOTH_PER_REV = 3.5
#: the motion grid is at least this fine, s (the five-point derivative's error at 2/rev is
#: then below 5e-6)
MOTION_PERIOD_MAX_S = 2e-3


def smooth(x: Array, fs_hz: float, corner_hz: float = SMOOTH_HZ,
           ends_valid: bool | None = None) -> Array:
    """Zero-phase low-pass of the laser angles (step 2), NaN-aware (prefilter.apply).

    The record is first extended at each end by the filter's settling length, by the
    odd reflection about its end sample (value and slope continue), so that the edge
    transient stays in the extension: the few samples of ``filtfilt``'s own padding are
    short for a corner this far below the sample rate. It is extended only if its end
    samples are valid (``ends_valid``: default, those of ``x``)."""
    pf = pf_mod.design("offline", fs_hz, SMOOTH_ORDER, min(corner_hz, 0.4 * fs_hz))
    x = np.asarray(x, float)
    m = min(pf.settle_samples, x.shape[0] - 1)
    if ends_valid is None:
        ends_valid = bool(np.isfinite(x[[0, -1]]).all())
    if m < 2 or not ends_valid:
        return pf_mod.apply(pf, x)
    ext = np.concatenate([2 * x[:1] - x[m:0:-1], x, 2 * x[-1:] - x[-2:-m - 2:-1]])
    return pf_mod.apply(pf, ext)[m:m + x.shape[0]]


def _smooth_angles(ang: Array, fs_hz: float, rev_hz: float) -> Array:
    """Step 2 for (β, ζ, θ): β and ζ at ``SMOOTH_HZ``, θ at ``THETA_SMOOTH_PER_REV``
    (each column filtered on its own; β and ζ extended at the ends if all three angles
    are valid there, θ if θ is)."""
    ends = bool(np.isfinite(ang[[0, -1]]).all()) if ang.shape[0] else True
    s = np.empty(ang.shape)
    s[:, :2] = smooth(ang[:, :2], fs_hz, ends_valid=ends)
    s[:, 2] = smooth(ang[:, 2], fs_hz, THETA_SMOOTH_PER_REV * rev_hz)
    return s


def smoothing_gain(fs_hz: float, corner_hz: float = SMOOTH_HZ) -> float:
    """Variance ratio of white noise through :func:`smooth`: the sum of the squares of
    its zero-phase impulse response."""
    n = int(2 * fs_hz)
    imp = np.zeros(n)
    imp[n // 2] = 1.0
    return float(np.sum(smooth(imp, fs_hz, corner_hz) ** 2))


def motion_on_grid(ang: Array, h_s: float, rot: RotorState, psi_k: Array, rev_hz: float
                   ) -> BladeMotion:
    """Steps 2–3 on angles already on a uniform grid of period ``h_s``.

    Parameters
    ----------
    ang : ndarray, shape (n, 3)
        β, ζ, θ, rad; NaN where invalid.
    rot, psi_k
        The rotor state and the blade's azimuth on the same grid.
    rev_hz : float
        The rotor's mean speed, rev/s (θ's smoothing).
    """
    s = _smooth_angles(ang, 1.0 / h_s, rev_hz)
    d1 = derivative(s, h_s)
    d2 = derivative(d1, h_s)
    return BladeMotion(s[:, 0], d1[:, 0], d2[:, 0], s[:, 1], d1[:, 1], d2[:, 1], s[:, 2],
                       rot.omega_rad_s, rot.omega_dot_rad_s2, psi_k)


def motion_at(t_src_ns: NDArray[np.int64], ang: Array, period_ns: float, max_gap_ns: float,
              t_ns: NDArray[np.int64], rot: RotorState, psi_k: Array, rev_hz: float
              ) -> BladeMotion:
    """Steps 1–3 from laser samples at their own times, evaluated at times ``t_ns``.

    Parameters
    ----------
    t_src_ns, ang : ndarray, shapes (m,) and (m, 3)
        The laser samples' true times and their angles (NaN where invalid).
    period_ns : float
        The laser's sample period (align.nominal_period_ns).
    max_gap_ns : float
        Never interpolated across (:func:`~.align.interp_gapped`).
    t_ns, rot, psi_k
        Where the motion is wanted, with the rotor state and blade azimuth there.
    rev_hz : float
        The rotor's mean speed, rev/s (θ's smoothing).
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
    s = _smooth_angles(on_grid, 1e9 / h_ns, rev_hz)
    d1 = derivative(s, h_ns * 1e-9)
    d2 = derivative(d1, h_ns * 1e-9)
    cols = np.column_stack([s[:, 0], d1[:, 0], d2[:, 0], s[:, 1], d1[:, 1], d2[:, 1],
                            s[:, 2]])
    mot = interp_gapped(grid, cols, t_ns, max(max_gap_ns, 3 * h_ns))
    return BladeMotion(mot[:, 0], mot[:, 1], mot[:, 2], mot[:, 3], mot[:, 4], mot[:, 5],
                       mot[:, 6], rot.omega_rad_s, rot.omega_dot_rad_s2, psi_k)
