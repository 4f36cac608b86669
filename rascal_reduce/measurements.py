"""Accelerometer pseudo-measurements: eq. 2.11 turned into a time-invariant model.

``docs/estimation.md`` §4 gives the derivation. For the four accelerometers of a blade,
the measurement equations (physics.md eqs. 2.8–2.11) are linear in the state, with
coefficients that vary in time through Ω(t) and θ(t). Per sample we:

1. subtract the **known input** ``u = f_exact(x̂) − L(x̂)``: everything the linear part
   ``L`` of eq. 2.11 does not hold, at a prior estimate x̂. That is gravity and hub force,
   Coriolis, the Euler term −rΩ̇, and the cubic terms of the exact kinematics
   (physics.md eqs. 2.1–2.7). What remains is ``L(x)``, exact to second order in x − x̂;

2. de-rotate each flap/lag pair at one radius by θ (eq. 2.10 inverted). This is
   orthogonal, so white sensor noise stays white::

       P(r) = cos θ · y_F(r) − sin θ · y_L(r) = rΩ²β + (r − e)β̈                 (est. 4.1)
       Q(r) = sin θ · y_F(r) + cos θ · y_L(r) = eΩ²ζ + (r − e)ζ̈

3. prefilter P and Q (anti-spillover). Their rigid content lies below 2/rev, so the
   prefilter's passband leaves the model intact;

4. solve the two radii for the flap and lag states (observability, physics.md eq. 2.13)::

       β̈ = (r₁ X_F − P₁)/e,   β = (X_F − β̈)/Ω²,   X_F = (P₂ − P₁)/(r₂ − r₁)     (est. 4.2)
       ζ̈ = X_L,   ζ = ((Q₁ − r₁X_L)/e + ζ̈)/Ω²,   X_L = (Q₂ − Q₁)/(r₂ − r₁)

The pseudo-measurements ``(β, β̈)`` and ``(ζ, ζ̈)`` then enter the time-invariant
filter of :mod:`.kalman` with constant H, and with noise ``T R Tᵀ`` from the sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .accel_model import BladeMotion, axis_projections, derotated_projections
from .config import AccelerometerConfig
from .errors import InputError
from .prefilter import Prefilter
from .prefilter import apply as prefilter_apply

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

CHANNELS = ("f1", "f2", "l1", "l2")


def linear_pq(m: BladeMotion, r_m: float, e_m: float) -> tuple[Array, Array]:
    """``(P_L, Q_L)`` at radius r (est. 4.1): ``P = rΩ²β + (r − e)β̈``,
    ``Q = eΩ²ζ + (r − e)ζ̈``, the de-rotated linear part of eq. 2.11."""
    W2 = m.omega**2
    return (r_m * W2 * m.beta + (r_m - e_m) * m.beta_ddot,
            e_m * W2 * m.zeta + (r_m - e_m) * m.zeta_ddot)


def linear_part(m: BladeMotion, r_m: float, e_m: float, axis: str) -> Array:
    """``L(x)`` of eq. 2.11: the part of the reading linear in (β, β̈, ζ, ζ̈) at Ω, θ."""
    ct, st = np.cos(m.theta), np.sin(m.theta)
    P, Q = linear_pq(m, r_m, e_m)
    return ct * P + st * Q if axis == "flap" else ct * Q - st * P


def _radii(geo: AccelerometerConfig) -> dict[str, float]:
    return {"f1": geo.r_f1_m, "f2": geo.r_f2_m, "l1": geo.r_l1_m, "l2": geo.r_l2_m}


def predicted_readings(m: BladeMotion, geo: AccelerometerConfig, e_m: float,
                       hub_force_S: Array) -> dict[str, Array]:
    """Exact specific force at each of the four sensors (physics.md eq. 2.7)."""
    proj = axis_projections(m, e_m, hub_force_S)
    return {ch: proj.reading(r - e_m, "flap" if ch[0] == "f" else "lag")
            for ch, r in _radii(geo).items()}


def known_input(prior: BladeMotion, geo: AccelerometerConfig, e_m: float,
                hub_force_S: Array, pred: dict[str, Array] | None = None) -> dict[str, Array]:
    """``u = f_exact(x̂) − L(x̂)`` for each sensor (est. 4.0), as defined.

    :func:`derotated` subtracts it in the de-rotated axes without forming it (est. 4.1);
    this is the definition it is tested against. ``pred`` may pass
    :func:`predicted_readings` at the same prior, to avoid recomputing it.
    """
    if pred is None:
        pred = predicted_readings(prior, geo, e_m, hub_force_S)
    return {ch: pred[ch] - linear_part(prior, r, e_m, "flap" if ch[0] == "f" else "lag")
            for ch, r in _radii(geo).items()}


@dataclass(frozen=True)
class PseudoMeasurements:
    """Accelerometer-derived flap and lag measurements at the estimator's time base.

    Attributes
    ----------
    z_flap : ndarray, shape (n, 2)
        ``(β, β̈)`` from the flap pair, rad and rad/s²; NaN where unavailable.
    z_lag : ndarray, shape (n, 2)
        ``(ζ, ζ̈)`` from the lag pair.
    R_flap, R_lag : ndarray, shape (2, 2)
        Their noise covariances, from the sensors' white-noise variances (est. 4.3).
    """

    z_flap: Array
    z_lag: Array
    R_flap: Array
    R_lag: Array


def _pair_transform(r1: float, r2: float, e: float, omega2: float, kind: str) -> Array:
    """Matrix T with ``(α, α̈) = T (P₁, P₂)`` at one Ω² (est. 4.2)."""
    d = r2 - r1
    if kind == "flap":
        # X = (P2 − P1)/d ; b̈ = (r1 X − P1)/e ; b = (X − b̈)/Ω²
        X = np.array([-1.0, 1.0]) / d
        bdd = (r1 * X - np.array([1.0, 0.0])) / e
        b = (X - bdd) / omega2
        return np.vstack([b, bdd])
    X = np.array([-1.0, 1.0]) / d
    zdd = X
    z = ((np.array([1.0, 0.0]) - r1 * X) / e + zdd) / omega2
    return np.vstack([z, zdd])


def derotated(a: dict[str, Array], prior: BladeMotion, geo: AccelerometerConfig, e_m: float,
              hub_force_S: Array) -> Array:
    """Steps 1–2: ``(P₁, P₂, Q₁, Q₂)`` before the prefilter, shape (n, 4) (est. 4.0–4.1).

    The known input is subtracted in the de-rotated axes, where it is
    ``u_P(r) = n_P·f(x̂) − P_L(x̂)`` and ``u_Q(r) = n_Q·f(x̂) − Q_L(x̂)``, with the θ-free
    axes of :func:`~.accel_model.derotated_projections` and
    ``P_L = rΩ²β + (r − e)β̈``, ``Q_L = eΩ²ζ + (r − e)ζ̈`` (est. 4.1). That equals
    rotating ``y = a − u`` of step 1 by θ, term for term, in fewer operations.

    Parameters
    ----------
    a : dict of channel to ndarray, shape (n,)
        Corrected readings ``(reading − b)/k``, m/s²; NaN where invalid.
    prior : BladeMotion
        The prior estimate x̂, with θ, Ω, Ω̇ and ψ_k on the same time base.
    """
    if not (np.isclose(geo.r_f1_m, geo.r_l1_m) and np.isclose(geo.r_f2_m, geo.r_l2_m)):
        raise InputError(f"flap and lag accelerometers at different radii (r_f1 {geo.r_f1_m}, "
                         f"r_l1 {geo.r_l1_m}, r_f2 {geo.r_f2_m}, r_l2 {geo.r_l2_m} m) are not "
                         "supported yet (docs/estimation.md §4.4)")
    pq = derotated_projections(prior, e_m, hub_force_S)
    ct, st = np.cos(prior.theta), np.sin(prior.theta)
    out = np.empty((ct.size, 4))
    for i, (f, lg, r) in enumerate((("f1", "l1", geo.r_f1_m), ("f2", "l2", geo.r_f2_m))):
        rho = r - e_m
        P_L, Q_L = linear_pq(prior, r, e_m)
        # P = cos θ a_F − sin θ a_L − u_P ; Q = sin θ a_F + cos θ a_L − u_Q      (est. 4.1)
        out[:, i] = (ct * a[f] - st * a[lg]) - (pq.flap0 + rho * pq.flap1) + P_L
        out[:, 2 + i] = (st * a[f] + ct * a[lg]) - (pq.lag0 + rho * pq.lag1) + Q_L
    return out


def pseudo_measurements(PQ_raw: Array, prior: BladeMotion, geo: AccelerometerConfig,
                        e_m: float, pf: Prefilter, noise_var: dict[str, float] | None = None
                        ) -> PseudoMeasurements:
    """Steps 3–4: prefilter ``(P₁, P₂, Q₁, Q₂)`` and solve the radii (est. 4.2–4.3).

    Parameters
    ----------
    PQ_raw : ndarray, shape (n, 4)
        From :func:`derotated`.
    noise_var : dict of channel to float, optional
        White-noise variance of each corrected reading, (m/s²)²; without it the noise
        covariances are not computed (NaN).
    """
    PQ = prefilter_apply(pf, PQ_raw)
    r1, r2, e = geo.r_f1_m, geo.r_f2_m, e_m
    W2 = prior.omega**2
    XF = (PQ[:, 1] - PQ[:, 0]) / (r2 - r1)
    bdd = (r1 * XF - PQ[:, 0]) / e  # (est. 4.2)
    b = (XF - bdd) / W2
    XL = (PQ[:, 3] - PQ[:, 2]) / (r2 - r1)
    zdd = XL
    z = ((PQ[:, 2] - r1 * XL) / e + zdd) / W2
    if noise_var is None:
        R_flap = R_lag = np.full((2, 2), np.nan)
    else:
        R_flap, R_lag = pseudo_noise(geo, e, float(np.nanmedian(prior.theta)),
                                     float(np.nanmedian(W2)), noise_var)
    return PseudoMeasurements(np.column_stack([b, bdd]), np.column_stack([z, zdd]),
                              R_flap, R_lag)


def pseudo_noise(geo: AccelerometerConfig, e_m: float, theta_rad: float, omega2: float,
                 noise_var: dict[str, float]) -> tuple[Array, Array]:
    """Noise covariances of ``(β, β̈)`` and ``(ζ, ζ̈)`` from the sensors' (est. 4.3).

    The de-rotation mixes each radius's flap and lag noise:
    ``var P = cos²θ σ²_F + sin²θ σ²_L`` and ``var Q = sin²θ σ²_F + cos²θ σ²_L``; then
    ``R = T diag(var₁, var₂) Tᵀ`` with T of (est. 4.2), at one θ and one Ω².
    """
    c2, s2 = np.cos(theta_rad) ** 2, np.sin(theta_rad) ** 2
    nv = noise_var
    vP = np.array([c2 * nv["f1"] + s2 * nv["l1"], c2 * nv["f2"] + s2 * nv["l2"]])
    vQ = np.array([s2 * nv["f1"] + c2 * nv["l1"], s2 * nv["f2"] + c2 * nv["l2"]])
    TF = _pair_transform(geo.r_f1_m, geo.r_f2_m, e_m, omega2, "flap")
    TL = _pair_transform(geo.r_f1_m, geo.r_f2_m, e_m, omega2, "lag")
    return TF @ np.diag(vP) @ TF.T, TL @ np.diag(vQ) @ TL.T
