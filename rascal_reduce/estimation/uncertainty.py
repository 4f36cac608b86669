"""Per-sample 1-σ of every estimated state (estimation.md §12).

The smoother's covariance (est. 5.6) is the error of the white-noise model alone. The
estimates also carry errors that model leaves out, each taken here from what the
reduction itself measured:

* the calibration surface's own error (cal. 3): where the lasers are inside the hangar
  grid, the fitted polynomial's error, ``σ_surf = fit_rms · √(p/(n − p))`` (est. 12.1),
  and in the rates, its change as the blade moves through the grid, ``Ω·σ_surf``
  (est. 12.1b);
* the accelerometer system's systematic error (est. 12.2): the scale-factor fit's
  residual against the lasers (elastic residual, bias and scale-factor uncertainty,
  model error) through the pseudo-measurement map of est. 4.3, where a blade's lasers
  are lost and its flap and lag come from the accelerometers alone;
* a rebuilt or extrapolated θ's error (est. 4.5) and what it turns into flap and lag
  through the de-rotation (est. 12.3);
* the scale factor's standard error in the accelerations (est. 12.4).

The terms are independent and add in variance. An error that cannot be quantified (a
blade whose accelerometers have no scale-factor fit, a θ rebuilt without the blade's own
track offset) makes σ NaN, never small. Pure functions over arrays; the budget of each
blade is plain data for the pass-B workers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.estimation.accel_errors import AccelErrorEstimate
from rascal_reduce.estimation.measurements import CHANNELS, pseudo_noise
from rascal_reduce.physics.calibration import AngleFit, BladeCalibration
from rascal_reduce.physics.config import AccelerometerConfig

Array = NDArray[Any]
#: the channels of each axis's pseudo-measurements (est. 4.1)
AXIS_CHANNELS = {"flap": ("f1", "f2"), "lag": ("l1", "l2")}
#: the ``blades.parquet`` σ columns, in the order of the states they belong to
SIGMA_COLUMNS = ("beta_sigma", "zeta_sigma", "theta_sigma", "beta_dot_sigma",
                 "zeta_dot_sigma", "beta_ddot_sigma", "zeta_ddot_sigma")


@dataclass(frozen=True)
class SigmaBudget:
    """One blade's errors beyond the white-noise model (est. 12).

    Attributes
    ----------
    surface_rad : (float, float, float)
        β, ζ, θ: the calibration surface's 1-σ inside the hangar grid (est. 12.1).
    theta_noise_rad : float
        The laser θ's white noise through its smoothing (``summary.json``
        ``steady_state_sigma.theta_rad``); NaN without lasers.
    systematic : dict of axis to ndarray (2, 2)
        Covariance of the accelerometers' ``(α, α̈)`` pseudo-measurement from their fit
        residual against the lasers (est. 12.2); NaN where not fitted.
    scale_rel : dict of axis to float
        The largest relative standard error of the axis's scale factors (est. 12.4).
    """

    surface_rad: tuple[float, float, float]
    theta_noise_rad: float
    systematic: dict[str, Array]
    scale_rel: dict[str, float]


def surface_sigma_rad(fit: AngleFit) -> float:
    """The calibration surface's 1-σ at a flight sample inside the grid (est. 12.1).

    A least-squares fit of p terms to n points with residual variance σ² predicts at the
    points with the mean variance ``σ² p/n`` (the hat matrix's trace is p); with the
    unbiased ``σ² = fit_rms² · n/(n − p)``, ``σ_surf = fit_rms · √(p/(n − p))``. The
    hangar points' own scatter is not in it: that is the points', not the surface's.
    """
    p, n = int(np.asarray(fit.exponents).shape[0]), int(fit.n_points)
    if n <= p:
        return float(fit.cv_rms_rad)
    return float(fit.fit_rms_rad * math.sqrt(p / (n - p)))


def systematic_covariance(geo: AccelerometerConfig, e_m: float, theta_rad: float,
                          omega2: float, errs: dict[str, AccelErrorEstimate]
                          ) -> dict[str, Array]:
    """The accelerometers' systematic error in ``(β, β̈)`` and ``(ζ, ζ̈)`` (est. 12.2):
    each corrected reading's fit residual against the laser system (``residual_rms``
    divided by k), through the map of est. 4.3 at the flight's median θ and Ω². The
    residual holds what the white noise does not: the elastic content left by the
    prefilter, the bias and scale factor's error, and the model's; it lies in the
    prefilter's band, where the filter passes it."""
    var = {}
    for c in CHANNELS:
        e = errs[c]
        k = e.scale_factor if np.isfinite(e.scale_factor) and e.scale_factor != 0 else np.nan
        var[c] = (e.residual_rms_m_s2 / k) ** 2
    flap, lag = pseudo_noise(geo, e_m, theta_rad, omega2, var)
    return {"flap": flap, "lag": lag}


def blade_budget(bc: BladeCalibration | None, theta_noise_rad: float,
                 systematic: dict[str, Array], errs: dict[str, AccelErrorEstimate]
                 ) -> SigmaBudget:
    """A blade's :class:`SigmaBudget`."""
    surf = tuple(surface_sigma_rad(bc.angles[a]) if bc is not None else math.nan
                 for a in ("beta", "zeta", "theta"))
    scale = {}
    for axis, chans in AXIS_CHANNELS.items():
        rel = [abs(errs[c].slope_se / errs[c].scale_factor) for c in chans
               if np.isfinite(errs[c].slope_se) and np.isfinite(errs[c].scale_factor)
               and errs[c].scale_factor != 0]
        scale[axis] = max(rel) if rel else math.nan
    return SigmaBudget((surf[0], surf[1], surf[2]), float(theta_noise_rad), systematic, scale)


def _add(*variances: Array) -> Array:
    """σ from independent variances. A term that does not apply is 0; a NaN or infinite
    one (an error that cannot be quantified) makes σ NaN: unknown, never small."""
    total = variances[0]
    for v in variances[1:]:
        total = total + v
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(total), np.sqrt(np.abs(total)), np.nan)


def blade_sigma(b: SigmaBudget, model: dict[str, Array], states: dict[str, Array],
                inside: NDArray[np.bool_], extrapolated: NDArray[np.bool_],
                prior_sigma: Array, omega_rad_s: Array | float) -> dict[str, Array]:
    """Per-sample 1-σ of a blade's seven states (``SIGMA_COLUMNS``), est. 12.5.

    Parameters
    ----------
    model : dict of axis to ndarray, shape (n, 3)
        The white-noise model's 1-σ of (α, α̇, α̈) (:func:`.filtering.estimate_with_sigma`).
    states : dict of str to ndarray, shape (n,)
        The estimates ``beta``, ``zeta``, ``theta``, ``beta_ddot``, ``zeta_ddot``.
    inside, extrapolated : ndarray of bool, shape (n,)
        The blade's lasers inside the hangar grid; beyond it, within the calibration's
        margin (health ``ok`` and ``degraded``). Elsewhere they are lost.
    prior_sigma : ndarray, shape (n, 3)
        Outside the grid, the 1-σ of the source each prior angle came from (β, ζ, θ:
        extrapolated or rebuilt, est. 4.5); NaN inside it.
    omega_rad_s : ndarray, shape (n,), or float
        The rotor speed Ω (the surface error's rate, est. 12.1b).
    """
    out: dict[str, Array] = {}
    sig_theta = prior_sigma[:, 2]
    lost = ~(inside | extrapolated)
    for i, (axis, name, other) in enumerate((("flap", "beta", "zeta"),
                                             ("lag", "zeta", "beta"))):
        s = model[axis]
        sys_cov = b.systematic[axis]
        # inside the grid the surface's error (est. 12.1); within the margin the
        # extrapolation's (cal. 2); lasers lost: the accelerometers' systematic error
        # (est. 12.2) and θ's, turned by the de-rotation, ∂β/∂θ = −ζ, ∂ζ/∂θ = β (est. 12.3)
        extra = np.where(inside, b.surface_rad[i] ** 2,
                         np.where(extrapolated, prior_sigma[:, i] ** 2,
                                  sys_cov[0, 0] + (states[other] * sig_theta) ** 2))
        out[f"{name}_sigma"] = _add(s[:, 0] ** 2, extra)
        # the surface error moves with the blade through the grid, once per revolution:
        # its rate, Ω·σ_surf (est. 12.1b)
        out[f"{name}_dot_sigma"] = _add(s[:, 1] ** 2, np.where(
            inside, (omega_rad_s * b.surface_rad[i]) ** 2, 0.0))
        # the accelerations: the scale factor's standard error (est. 12.4), and lasers
        # lost, the systematic error of the α̈ pseudo-measurement
        acc = np.where(lost, sys_cov[1, 1], 0.0)
        out[f"{name}_ddot_sigma"] = _add(s[:, 2] ** 2, acc,
                                         (b.scale_rel[axis] * states[f"{name}_ddot"]) ** 2)
    theta_in = b.theta_noise_rad ** 2 + b.surface_rad[2] ** 2
    out["theta_sigma"] = np.where(inside, math.sqrt(theta_in) if np.isfinite(theta_in)
                                  else np.nan, np.where(np.isfinite(sig_theta), sig_theta,
                                                        np.nan))
    for name in ("beta", "zeta", "theta"):
        out[f"{name}_sigma"] = np.where(np.isfinite(states[name]), out[f"{name}_sigma"], np.nan)
    return {c: np.ascontiguousarray(out[c]) for c in SIGMA_COLUMNS}
