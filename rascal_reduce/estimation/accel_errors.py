"""Accelerometer scale factor and bias, found by comparing the two systems.

``docs/estimation.md`` §3 gives the method. ICD section 2 says
``reading = k · f + b + noise``. The laser system gives (β, ζ, θ). Their rates come from
differentiating the smoothed laser angles, and the full exact model (physics.md eqs.
2.1–2.7) turns that motion into the specific force ``f_L`` that each sensor should read.
Then, per sensor:

    prefilter(reading) = k · prefilter(f_L) + b                              (est. 3.3)

This is fitted by iteratively reweighted least squares with Huber weights. The residual
scale comes from the median absolute deviation, so outliers and faulted spans barely
count. Samples that are invalid, saturated, or near a gap are excluded outright. Both
sides go through the same anti-spillover prefilter: the elastic content of the reading
is removed, and any response of the filter in its passband cancels from the ratio.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.estimation.noise import mad_sigma

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: Huber tuning constant (95 % efficiency for Gaussian residuals)
HUBER_C = 1.345
#: regression on every n-th sample: the prefiltered signals are heavily oversampled
DECIMATE = 10


@dataclass(frozen=True)
class AccelErrorEstimate:
    """Estimated ``reading = k · f + b`` of one accelerometer.

    Attributes
    ----------
    scale_factor : float
        k, the ratio of the recorded reading to the true specific force.
    bias_m_s2 : float
        b, m/s².
    residual_rms_m_s2 : float
        Robust RMS of the fit residual (MAD-based), m/s².
    n_used : int
        Samples in the fit (after decimation and exclusions).
    slope_se : float
        Standard error of k, with the residual autocorrelation accounted for by an
        effective sample size.
    """

    scale_factor: float
    bias_m_s2: float
    residual_rms_m_s2: float
    n_used: int
    slope_se: float


def fit_scale_and_bias(y: Array, f: Array, usable: NDArray[np.bool_],
                       decimate: int = DECIMATE) -> AccelErrorEstimate:
    """Robust fit of ``y = k f + b`` (est. 3.3) over the usable samples.

    Parameters
    ----------
    y : ndarray, shape (n,)
        Prefiltered reading.
    f : ndarray, shape (n,)
        Prefiltered predicted specific force from the laser-derived motion.
    usable : ndarray of bool, shape (n,)
    decimate : int
        Use every n-th usable sample (the prefiltered signals are heavily oversampled).
    """
    m = usable & np.isfinite(y) & np.isfinite(f)
    idx = np.flatnonzero(m)[::decimate]
    if idx.size < 50:
        return AccelErrorEstimate(float("nan"), float("nan"), float("nan"), int(idx.size),
                                  float("nan"))
    yy, ff = y[idx], f[idx]

    def wls(w: Array) -> tuple[float, float]:
        # weighted normal equations of y = k f + b, solved in closed form (2 × 2)
        sw, sf, sy = w.sum(), (w * ff).sum(), (w * yy).sum()
        sff, sfy = (w * ff * ff).sum(), (w * ff * yy).sum()
        det = sw * sff - sf * sf
        k = (sw * sfy - sf * sy) / det
        return float(k), float((sy - k * sf) / sw)

    k, b = wls(np.ones_like(yy))
    s = 1.0
    for _ in range(30):
        r = yy - (k * ff + b)
        s = mad_sigma(r) or 1e-12
        u = np.abs(r) / (HUBER_C * s)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12))
        k_new, b_new = wls(w)
        done = abs(k_new - k) <= 1e-10 * abs(k) and abs(b_new - b) <= 1e-10 * max(abs(b), 1.0)
        k, b = k_new, b_new
        if done:
            break
    coef = np.array([k, b])
    A = np.column_stack([ff, np.ones_like(ff)])
    r = yy - A @ coef
    # effective sample size from the lag-1 autocorrelation of the residual
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if r.size > 3 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    n_eff = r.size * (1 - rho) / (1 + rho)
    var_f = float(np.var(ff))
    se = s / np.sqrt(max(n_eff, 1.0) * var_f) if var_f > 0 else float("nan")
    return AccelErrorEstimate(float(coef[0]), float(coef[1]), s, int(idx.size), float(se))


#: the band of plausible sensitivity ratios |k| (faults.md): the seed paper's 30 % error,
#: and the ±30 % spread of the checklist, lie well inside; a ratio beyond a factor of two
#: is not a calibration error but a wrong sensor, range setting or amplifier
PLAUSIBLE_ABS_SCALE = (0.5, 2.0)


@dataclass(frozen=True)
class Correction:
    """How one accelerometer's readings are corrected before filtering (est. 3.3).

    Attributes
    ----------
    scale_factor, bias_m_s2 : float
        The applied ``(reading − b)/k``; NaN for an excluded channel.
    status : {"fitted", "reversed", "implausible", "not_fitted"}
        ``reversed``: a plausible |k| with a negative sign, a sensor wired or mounted
        backwards, corrected by its own negative k. ``implausible``: |k| outside
        ``PLAUSIBLE_ABS_SCALE``, so the channel is excluded. ``not_fitted``: no laser
        evidence to fit it, so ``k = 1, b = 0`` is assumed.
    """

    scale_factor: float
    bias_m_s2: float
    status: str


def correction(e: AccelErrorEstimate) -> Correction:
    """The correction of an estimate (the rules of :class:`Correction`)."""
    k, b = e.scale_factor, e.bias_m_s2
    if not (np.isfinite(k) and np.isfinite(b)):
        return Correction(1.0, 0.0, "not_fitted")
    lo, hi = PLAUSIBLE_ABS_SCALE
    if not lo <= abs(k) <= hi:
        return Correction(float("nan"), float("nan"), "implausible")
    return Correction(k, b, "reversed" if k < 0 else "fitted")


def corrected_readings(raw: dict[str, Array], errs: dict[str, AccelErrorEstimate]
                       ) -> dict[str, Array]:
    """Each channel's reading corrected, ``(reading − b)/k`` (est. 3.3); NaN for an
    excluded channel (:func:`correction`)."""
    out = {}
    for c, v in raw.items():
        corr = correction(errs[c])
        out[c] = (v - corr.bias_m_s2) / corr.scale_factor
    return out
