"""Accelerometer pseudo-measurements: eq. 2.11 turned into a time-invariant model.

``docs/estimation.md`` §4 gives the derivation. For the four accelerometers of a blade,
the measurement equations (physics.md eqs. 2.8–2.11) are linear in the state, with
coefficients that vary in time through Ω(t) and θ(t). Each sensor sits at its own
station (ICD section 5: ``r_f1 < r_f2``, ``r_l1 < r_l2``, the flap and lag pairs anywhere
along the feathering axis). Per sample we:

1. subtract the **known input** ``u = f_exact(x̂) − L(x̂)``: everything the linear part
   ``L`` of eq. 2.11 does not hold, at a prior estimate x̂. That is gravity and hub force,
   Coriolis, the Euler term −rΩ̇, and the cubic terms of the exact kinematics
   (physics.md eqs. 2.1–2.7). What remains is ``L(x)``, exact to second order in x − x̂;

2. fit each axis's pair along the span. A rigid blade's specific force is affine in the
   station ρ = r − e (physics.md eq. 2.14), so two sensors on an axis give that axis's
   reading at every station, ``a(ρ) = a⁰ + ρ a¹`` (est. 4.1);

3. de-rotate the two axes by θ (eq. 2.10 inverted), coefficient by coefficient::

       P(ρ) = cos θ · y_F(ρ) − sin θ · y_L(ρ) = eΩ²β + ρ (Ω²β + β̈)              (est. 4.1)
       Q(ρ) = sin θ · y_F(ρ) + cos θ · y_L(ρ) = eΩ²ζ + ρ ζ̈

4. prefilter ``(P⁰, P¹, Q⁰, Q¹)`` (anti-spillover). Their rigid content lies below
   2/rev, so the prefilter's passband leaves the model intact;

5. solve for the flap and lag states (observability, physics.md eq. 2.13)::

       β = P⁰/(eΩ²),   β̈ = P¹ − P⁰/e,   ζ = Q⁰/(eΩ²),   ζ̈ = Q¹                (est. 4.2)

Sensors co-located in pairs (``r_f = r_l``) are the special case where steps 2 and 3 are
a rotation of each pair; there is one code path. The pseudo-measurements ``(β, β̈)`` and
``(ζ, ζ̈)`` then enter the time-invariant filter of :mod:`.kalman` with constant H, and
with noise ``T G Σ Gᵀ Tᵀ`` from the sensor noise Σ (est. 4.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rascal_reduce.core.errors import InputError
from rascal_reduce.estimation.prefilter import Prefilter
from rascal_reduce.estimation.prefilter import apply as prefilter_apply
from rascal_reduce.physics.accel_model import BladeMotion, axis_projections, derotated_projections
from rascal_reduce.physics.config import AccelerometerConfig
from rascal_reduce.physics.sensors import ACCEL_CHANNELS

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: the accelerometer channels, in ICD order (physics/sensors.py holds the one list)
CHANNELS = ACCEL_CHANNELS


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


def station_fit(r1_m: float, r2_m: float, e_m: float) -> Array:
    """Matrix M with ``(a⁰, a¹) = M (a(ρ₁), a(ρ₂))``: the affine fit along the span of one
    axis's two sensors at radii r₁ ≠ r₂ (physics.md eq. 2.14, est. 4.1). ``a⁰`` is the
    reading the axis would have at the hinge (ρ = 0), ``a¹`` its change per metre."""
    rho1, rho2 = r1_m - e_m, r2_m - e_m
    d = rho2 - rho1
    if not abs(d) > 1e-9:
        raise InputError(f"two accelerometers on one axis at the same radius ({r1_m} m): "
                         "their difference, which makes the angular acceleration and the "
                         "angle separable, is zero (physics.md eq. 2.13)")
    return np.array([[rho2, -rho1], [-1.0, 1.0]]) / d


@lru_cache(maxsize=64)
def _stations(geo: AccelerometerConfig, e_m: float) -> tuple[Array, Array]:
    """Each axis's span fit (:func:`station_fit`), per geometry once (read-only)."""
    out = (station_fit(geo.r_f1_m, geo.r_f2_m, e_m), station_fit(geo.r_l1_m, geo.r_l2_m, e_m))
    for M in out:
        M.setflags(write=False)
    return out


def derotated(a: dict[str, Array], prior: BladeMotion, geo: AccelerometerConfig, e_m: float,
              hub_force_S: Array, pf: Prefilter | None = None) -> Array:
    """Steps 1–3: ``(P⁰, P¹, Q⁰, Q¹)`` before the prefilter, shape (n, 4) (est. 4.0–4.1).

    Each axis's pair is fitted along the span (:func:`station_fit`), then the two axes are
    de-rotated by θ. The known input is subtracted in the de-rotated axes, where it is
    ``u_P(ρ) = n_P·f(x̂) − P_L(x̂)`` and ``u_Q(ρ) = n_Q·f(x̂) − Q_L(x̂)``, both affine in ρ,
    with the θ-free axes of :func:`~.accel_model.derotated_projections` and
    ``P_L = eΩ²β + ρ(Ω²β + β̈)``, ``Q_L = eΩ²ζ + ρζ̈`` (est. 4.1). That equals fitting and
    rotating ``y = a − u`` of step 1, term for term, in fewer operations.

    **The cross-axis terms in band** (est. 4.1b). A blade's elastic modes move its
    sections along their own principal axes, which are the sensors' (they turn with θ):
    the flap pair reads the flap modes, the lag pair the lag modes. The de-rotation
    multiplies each axis's reading by ``sin θ`` into the other axis, and a θ with a cyclic
    part (forward flight) shifts a mode at ``f`` to ``f ± 1/rev``: the flap mode at
    2.8/rev lands at 1.8/rev in Q, inside the prefilter's band, where no later filter can
    remove it. With ``pf`` (the offline prefilter), the readings that enter the cross
    terms (``sin θ · a_L`` in P, ``sin θ · a_F`` in Q) are the prior's prediction of them
    plus their prefiltered residual, ``a_x = a(x̂) + PF(a − a(x̂))``: the mode removed in
    the sensors' own axes before it is turned, and the rigid content they hold beyond
    the band (θ's harmonics times the motion's) kept, from the prior. Next to a gap
    (``Prefilter.residual_samples``, est. 3.0b) the reading itself is used. The direct terms
    (``cos θ``) are unchanged: their modulation by θ's cyclic part is second order.
    ``a(x̂)`` comes from the same projections: the sensor axes are the de-rotated ones
    turned by θ, ``n_F = cos θ n_P + sin θ n_Q``, ``n_L = cos θ n_Q − sin θ n_P``.

    Parameters
    ----------
    a : dict of channel to ndarray, shape (n,)
        Corrected readings ``(reading − b)/k``, m/s²; NaN where invalid.
    prior : BladeMotion
        The prior estimate x̂, with θ, Ω, Ω̇ and ψ_k on the same time base.
    pf : Prefilter, optional
        The offline prefilter: the cross-axis terms from the readings in band (above).
        Without it, the readings themselves (as :func:`known_input` defines).

    Returns
    -------
    PQ : ndarray, shape (n, 4)
        ``P⁰, P¹`` (m/s², m/s² per m) and ``Q⁰, Q¹``.
    """
    MF, ML = _stations(geo, e_m)
    pq = derotated_projections(prior, e_m, hub_force_S)
    ct, st = np.cos(prior.theta), np.sin(prior.theta)
    W2 = prior.omega**2
    # the de-rotated linear part at the prior, per coefficient               (est. 4.1)
    PL = (e_m * W2 * prior.beta, W2 * prior.beta + prior.beta_ddot)
    QL = (e_m * W2 * prior.zeta, prior.zeta_ddot)
    known_P, known_Q = (pq.flap0, pq.flap1), (pq.lag0, pq.lag1)
    # each axis's line along the span, coefficient i = 0 at the hinge, 1 per metre
    Fa = [MF[i, 0] * a["f1"] + MF[i, 1] * a["f2"] for i in range(2)]
    La = [ML[i, 0] * a["l1"] + ML[i, 1] * a["l2"] for i in range(2)]
    Fx, Lx = Fa, La
    if pf is not None:
        # the cross terms' readings in band: a(x̂) + PF(a − a(x̂))              (est. 4.1b)
        pred_F = [ct * known_P[i] + st * known_Q[i] for i in range(2)]
        pred_L = [ct * known_Q[i] - st * known_P[i] for i in range(2)]
        res = prefilter_apply(pf, np.column_stack(
            [Fa[i] - pred_F[i] for i in range(2)] + [La[i] - pred_L[i] for i in range(2)]),
            spread=pf.residual_samples)
        Fx = [np.where(np.isfinite(res[:, i]), pred_F[i] + res[:, i], Fa[i]) for i in range(2)]
        Lx = [np.where(np.isfinite(res[:, 2 + i]), pred_L[i] + res[:, 2 + i], La[i])
              for i in range(2)]
    out = np.empty((ct.size, 4))
    for i in range(2):
        # P = cos θ a_F − sin θ a_L − u_P ; Q = sin θ a_F + cos θ a_L − u_Q      (est. 4.1)
        out[:, i] = (ct * Fa[i] - st * Lx[i]) - known_P[i] + PL[i]
        out[:, 2 + i] = (st * Fx[i] + ct * La[i]) - known_Q[i] + QL[i]
    return out


def pseudo_measurements(PQ_raw: Array, prior: BladeMotion, geo: AccelerometerConfig,
                        e_m: float, pf: Prefilter, noise_var: dict[str, float] | None = None
                        ) -> PseudoMeasurements:
    """Steps 4–5: prefilter ``(P⁰, P¹, Q⁰, Q¹)`` and solve for the states (est. 4.2–4.3).

    Parameters
    ----------
    PQ_raw : ndarray, shape (n, 4)
        From :func:`derotated`.
    noise_var : dict of channel to float, optional
        White-noise variance of each corrected reading, (m/s²)²; without it the noise
        covariances are not computed (NaN).
    """
    e = e_m
    W2 = prior.omega**2
    # the prior's own (P⁰, P¹, Q⁰, Q¹) and the residual from it are filtered apart: the
    # prefilter is linear, and a gap in the residual, which holds no rigid motion, is
    # bridged without harm a few main lobes from it (est. 3.0b)
    if np.isfinite(PQ_raw).all():  # no gap: the sum filtered at once is the same
        PQ = prefilter_apply(pf, PQ_raw)
    else:
        PQ_prior = np.column_stack([e * W2 * prior.beta, W2 * prior.beta + prior.beta_ddot,
                                    e * W2 * prior.zeta, prior.zeta_ddot])
        PQ = prefilter_apply(pf, PQ_prior) + prefilter_apply(pf, PQ_raw - PQ_prior,
                                                               spread=pf.residual_samples)
    b, bdd, z, zdd = states_from_pq(PQ, e, W2).T
    if noise_var is None:
        R_flap = R_lag = np.full((2, 2), np.nan)
    else:
        R_flap, R_lag = pseudo_noise(geo, e, float(np.nanmedian(prior.theta)),
                                     float(np.nanmedian(W2)), noise_var)
    return PseudoMeasurements(np.column_stack([b, bdd]), np.column_stack([z, zdd]),
                              R_flap, R_lag)


def states_from_pq(PQ: Array, e_m: float, omega2: ArrayLike) -> Array:
    """``(β, β̈, ζ, ζ̈)`` per row from ``(P⁰, P¹, Q⁰, Q¹)`` (n, 4), at Ω² per row or one:

        β = P⁰/(eΩ²),   β̈ = P¹ − P⁰/e,   ζ = Q⁰/(eΩ²),   ζ̈ = Q¹                (est. 4.2)

    The one place est. 4.2 is written: :func:`pseudo_measurements` applies it to the
    data, :func:`reading_transform` to the basis vectors (the noise's linear map)."""
    PQ = np.atleast_2d(PQ)
    W2 = np.asarray(omega2, float)
    return np.column_stack([PQ[:, 0] / (e_m * W2), PQ[:, 1] - PQ[:, 0] / e_m,
                            PQ[:, 2] / (e_m * W2), PQ[:, 3]])


def reading_transform(geo: AccelerometerConfig, e_m: float, theta_rad: float, omega2: float
                      ) -> Array:
    """The 4 × 4 matrix from the corrected readings ``(f1, f2, l1, l2)`` (less their known
    input) to the pseudo-measurements ``(β, β̈, ζ, ζ̈)`` at one θ and one Ω²: the span
    fits, the de-rotation and the solve of est. 4.1–4.2 composed."""
    MF, ML = _stations(geo, e_m)
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    # (P⁰, P¹, Q⁰, Q¹) from the readings                                    (est. 4.1)
    G = np.block([[c * MF, -s * ML], [s * MF, c * ML]])
    # (β, β̈, ζ, ζ̈) from (P⁰, P¹, Q⁰, Q¹): est. 4.2 applied to each basis vector
    T = states_from_pq(np.eye(4), e_m, omega2).T
    return T @ G


def flip_effects(a: Array, theta_rad: Array, omega2: Array, geo: AccelerometerConfig,
                 e_m: float) -> Array:
    """What reading each channel with the other sign does to the pseudo-angles, (n, 4, 2):
    per row, per channel (``CHANNELS``), the change of ``(β, ζ)``. They are linear in the
    corrected readings ``a`` (n, 4) at θ and Ω² (est. 4.1–4.2): ``β = P⁰/(eΩ²)`` and
    ``ζ = Q⁰/(eΩ²)`` with ``P⁰ = cos θ F⁰ − sin θ L⁰``, ``Q⁰ = sin θ F⁰ + cos θ L⁰`` and
    ``F⁰``, ``L⁰`` the span fits' values at the hinge, so the change is ``−2 a_c`` times
    the channel's share of them."""
    MF, ML = _stations(geo, e_m)
    c, s = np.cos(theta_rad)[:, None], np.sin(theta_rad)[:, None]
    w = -2.0 * a / (e_m * np.asarray(omega2, float))[:, None]
    f = np.array([MF[0, 0], MF[0, 1], 0.0, 0.0])  # the channel's share of F⁰
    lag = np.array([0.0, 0.0, ML[0, 0], ML[0, 1]])  # of L⁰
    return np.stack([w * (c * f - s * lag), w * (s * f + c * lag)], axis=-1)


def pseudo_noise(geo: AccelerometerConfig, e_m: float, theta_rad: float, omega2: float,
                 noise_var: dict[str, float]) -> tuple[Array, Array]:
    """Noise covariances of ``(β, β̈)`` and ``(ζ, ζ̈)`` from the sensors' (est. 4.3).

    ``R = A diag(σ²_f1, σ²_f2, σ²_l1, σ²_l2) Aᵀ`` with A of :func:`reading_transform`,
    at one θ and one Ω²; the flap and lag blocks are returned (the filter's blocks are
    decoupled, so their cross-covariance, which is zero when every σ is equal, is
    dropped).
    """
    A = reading_transform(geo, e_m, theta_rad, omega2)
    C = A @ np.diag([noise_var[c] for c in CHANNELS]) @ A.T
    return C[:2, :2], C[2:, 2:]


def hub_noise(e_m: float, omega2: float, hub_var: tuple[float, float, float]
              ) -> tuple[Array, Array]:
    """Noise covariances of ``(β, β̈)`` and ``(ζ, ζ̈)`` from the hub specific force's own
    noise (est. 4.3a).

    The known input holds the measured hub force, which enters every reading of an axis
    alike: the de-rotated intercepts take ``δP⁰ = n_P·δh_R ≈ δh_z`` and
    ``δQ⁰ = n_Q·δh_R ≈ −δh_y,R`` (physics.md eq. 2.10, first order in β and ζ), the slopes
    ``P¹``, ``Q¹`` nothing. Over the azimuth ``δh_y,R = −sin ψ δh_x + cos ψ δh_y`` has the
    variance ``(σ²_x + σ²_y)/2``. Through est. 4.2: ``β = P⁰/(eΩ²)`` and ``β̈ = P¹ − P⁰/e``
    take ``σ²_z`` with the gains ``1/(eΩ²)`` and ``−1/e``, and ``ζ = Q⁰/(eΩ²)`` takes
    ``(σ²_x + σ²_y)/2``; ``ζ̈ = Q¹`` none.

    Parameters
    ----------
    hub_var : (float, float, float)
        White-noise variances of the hub force's ``fx``, ``fy``, ``fz`` per row of the time
        base, (m/s²)²: a slower topic's already multiplied by the ratio of the rates.
    """
    vx, vy, vz = hub_var
    g = np.array([1.0 / (e_m * omega2), -1.0 / e_m])
    flap = vz * np.outer(g, g)
    lag = np.zeros((2, 2))
    lag[0, 0] = 0.5 * (vx + vy) / (e_m * omega2) ** 2
    return flap, lag
