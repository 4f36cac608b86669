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
from scipy import signal

from rascal_reduce.estimation import kalman
from rascal_reduce.estimation.accel_errors import AccelErrorEstimate
from rascal_reduce.estimation.filtering import H_BLOCK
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
    in_band : dict of axis to ndarray (3,), optional
        With every sensor inside the grid: the variances of (α, α̇, α̈) of the actual
        estimator's error (est. 12.7), its noise through the smoother's transfer and the
        flown motion it does not pass.
    """

    surface_rad: tuple[float, float, float]
    theta_noise_rad: float
    systematic: dict[str, Array]
    scale_rel: dict[str, float]
    in_band: dict[str, Array] | None = None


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
                prior_sigma: Array, omega_rad_s: Array | float,
                every_sensor: dict[str, NDArray[np.bool_]] | None = None,
                theta_noise_rad: Array | None = None) -> dict[str, Array]:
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
    every_sensor : dict of axis to ndarray of bool, shape (n,), optional
        The rows where the axis's pseudo-measurements and its lasers inside the grid are
        all available (``ROWS_ALL``): there, with ``b.in_band``, est. 12.7's variances.
    theta_noise_rad : ndarray, shape (n,), optional
        The θ estimate's own noise at each row, in place of ``b.theta_noise_rad`` (the
        offline smoother's): the real-time mode's, whose θ is causal (est. 13.5b–c).
    """
    out: dict[str, Array] = {}
    sig_theta = prior_sigma[:, 2]
    lost = ~(inside | extrapolated)
    for i, (axis, name, other) in enumerate((("flap", "beta", "zeta"),
                                             ("lag", "zeta", "beta"))):
        s = model[axis]
        sys_cov = b.systematic[axis]
        ib = (b.in_band or {}).get(axis)
        if ib is not None and every_sensor is not None:
            # every sensor in: the rates' and accelerations' model variance replaced by the
            # actual estimator's (est. 12.7)
            every = inside & every_sensor[axis]
            s = s.copy()
            s[:, 1:] = np.where(every[:, None], np.sqrt(ib[1:])[None, :], s[:, 1:])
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
    noise = b.theta_noise_rad if theta_noise_rad is None else theta_noise_rad
    theta_in = np.asarray(noise, float) ** 2 + b.surface_rad[2] ** 2
    out["theta_sigma"] = np.where(inside, np.sqrt(theta_in), np.where(
        np.isfinite(sig_theta), sig_theta, np.nan))
    for name in ("beta", "zeta", "theta"):
        out[f"{name}_sigma"] = np.where(np.isfinite(states[name]), out[f"{name}_sigma"], np.nan)
    return {c: np.ascontiguousarray(out[c]) for c in SIGMA_COLUMNS}


def smoother_transfer(ss: kalman.SteadyState, F: Array, f_hz: Array, dt_s: float) -> Array:
    """The steady-state filter-and-smoother's frequency response (nf, 3, m): state j's
    response to a unit sinusoid of frequency f in measurement row r (est. 5.3, 5.5)::

        X_f = (I − A z⁻¹)⁻¹ K,   X_s = (I − C z)⁻¹ (I − C F) X_f,   z = e^{iωh}
    """
    z = np.exp(1j * 2 * np.pi * f_hz * dt_s)[:, None, None]
    eye = np.eye(F.shape[0])[None]
    Xf = np.linalg.solve(eye - ss.A[None] / z, np.broadcast_to(ss.K, (f_hz.size,) + ss.K.shape))
    rhs = (np.eye(F.shape[0]) - ss.C @ F)[None] @ Xf
    return np.asarray(np.linalg.solve(eye - ss.C[None] * z, rhs))


def estimator_variance(F: Array, Q: Array, R: Array, dt_s: float, pf_sos: Array,
                       motion_f_hz: Array, motion_psd: Array) -> Array:
    """With every sensor in (the rows pseudo α, pseudo α̈, laser α of ``H_BLOCK``): the
    variances of (α, α̇, α̈) of the actual estimator's error (est. 12.7).

    The white-noise model (est. 5.6) prices the estimates against its own signal, the
    jerk model, whose α̈ is a random walk with broadband content the lasers cannot see: on
    the acceptance flights it put σ of ζ̈ at 3–6 times the error. The actual error of
    the LTI smoother, with transfer ``T(f)`` (:func:`smoother_transfer`), is per frequency

        E_j(f) = T_j(f) N(f) T_j(f)ᴴ + |T_j0 G + T_j1 G (iω)² + T_j2 − (iω)^j|² S_α(f)

    the noise of the rows through it (the pseudo-measurements' white-equivalent density
    ``2R/fs`` passed by the zero-phase prefilter, power gain ``|H|⁴``; the laser's ``2R/fs``)
    and the flown motion it does not pass: the pseudo-measurements carry ``G = |H|²`` of
    the motion ``S_α`` (what the lasers and the accelerometers share of it,
    ``noise.motion_spectrum``, one-sided), so above the prefilter's band only the lasers
    restore it. ``∫ E_j df`` over [0, fs/2].
    """
    fs = 1.0 / dt_s
    f = np.linspace(0.0, fs / 2, 8193)[1:]
    Rr = R[:3, :3]
    T = smoother_transfer(kalman.steady_state(F, Q, H_BLOCK[:3], Rr), F, f, dt_s)
    _, h = signal.sosfreqz(pf_sos, worN=f, fs=fs)
    G = np.abs(h) ** 2
    N = np.zeros((f.size, 3, 3))
    N[:, :2, :2] = (G**2)[:, None, None] * (2 * Rr[:2, :2] / fs)[None]
    N[:, 2, 2] = 2 * Rr[2, 2] / fs
    noise_psd = np.einsum("fjr,frs,fjs->fj", T, N, np.conj(T)).real
    iw = 1j * 2 * np.pi * f
    S = np.interp(f, motion_f_hz, motion_psd, right=0.0)
    E = (T[:, :, 0] * G[:, None] + T[:, :, 1] * (G * iw**2)[:, None] + T[:, :, 2]
         - iw[:, None] ** np.arange(3)[None, :])
    err_psd = noise_psd + np.abs(E) ** 2 * S[:, None]
    return np.asarray(err_psd.sum(axis=0) * (f[1] - f[0]))
