"""Accelerometer measurement model: the specific force a blade-root sensor reads.

Derivation and equation numbers: ``docs/physics.md`` section 2. Two forms are provided:

* :func:`specific_force_exact` — full nonlinear rigid-blade kinematics in vector form
  (eqs. 2.1–2.6): position on the rotated span axis, its first and second time
  derivatives, the rotating-frame acceleration (relative, Coriolis, Euler and
  centripetal), the hub specific force rotated into the blade's rotating frame, and the
  projection on the sensitive axes ``+z_B`` (flap) and ``-y_B`` (lag), which rotate with θ.
* :func:`specific_force_small_angle` — the closed form of eqs. 2.8–2.10, first order in
  β and ζ (keeping the Coriolis products ββ̇ and βζ̇) and exact in θ. It is written
  independently of the exact form, term by term, so that each can check the other.

The simulator uses the exact form. The estimator builds its linear measurement matrix from
the closed form (eq. 2.11).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: standard gravity, m/s² (ICD section 2 default hub specific force)
G_M_S2 = 9.80665


@dataclass(frozen=True)
class BladeMotion:
    """Rigid-blade state and rotor state at a set of sample times.

    All arrays have shape (n,) and broadcast together; angles in rad, rates in rad/s,
    accelerations in rad/s².
    """

    beta: Array
    beta_dot: Array
    beta_ddot: Array
    zeta: Array
    zeta_dot: Array
    zeta_ddot: Array
    theta: Array
    omega: Array
    omega_dot: Array
    psi_k: Array

    def rows(self, sub: slice) -> BladeMotion:
        """The motion on the rows ``sub`` only."""
        return replace(self, **{f.name: getattr(self, f.name)[sub] for f in fields(self)})


@dataclass(frozen=True)
class SensorReadings:
    """Specific force along each sensor's sensitive axis, m/s², shape (n,)."""

    f1: Array
    f2: Array
    l1: Array
    l2: Array


def hub_force_rotating(hub_force_S: ArrayLike, psi_k_rad: ArrayLike) -> Array:
    """Hub specific force in blade k's rotating frame R (physics.md eq. 2.5).

    Parameters
    ----------
    hub_force_S : array_like, shape (n, 3) or (3,)
        ``(fx, fy, fz)`` in shaft axes S, m/s².
    psi_k_rad : array_like, shape (n,)
        Blade azimuth.

    Returns
    -------
    h_R : ndarray, shape (n, 3)
        ``h_R = Rz(psi_k)^T h_S``.
    """
    h = np.asarray(hub_force_S, float)
    c, s = np.cos(psi_k_rad), np.sin(psi_k_rad)
    # h_R = Rz(psi_k)^T h_S                                          (eq. 2.5)
    return np.stack([c * h[..., 0] + s * h[..., 1], -s * h[..., 0] + c * h[..., 1],
                     np.broadcast_to(h[..., 2], np.shape(c))], axis=-1)


@dataclass(frozen=True)
class AxisProjections:
    """The exact reading of a sensor at distance ρ outboard of the hinge is affine in ρ:
    ``a(ρ) = c0 + ρ · c1`` on each axis (physics.md eq. 2.7 with eqs. 2.2–2.4).

    Attributes
    ----------
    flap0, flap1, lag0, lag1 : ndarray, shape (n,)
        ``c0`` and ``c1`` for the flap axis (+z_B) and the lag axis (−y_B).
    """

    flap0: Array
    flap1: Array
    lag0: Array
    lag1: Array

    def reading(self, rho_m: float, axis: str) -> Array:
        """Specific force on ``axis`` for a sensor at ``rho_m = r − e``, m/s²."""
        if axis == "flap":
            return self.flap0 + rho_m * self.flap1
        if axis == "lag":
            return self.lag0 + rho_m * self.lag1
        raise ValueError(f"axis must be 'flap' or 'lag', got {axis!r}")


@dataclass(frozen=True)
class _Kinematics:
    """Per-sample pieces of eq. 2.4 shared by every sensor axis: the blade's β and ζ
    trig, the ρ-independent specific force ``f0`` and the per-unit-ρ one ``g`` (both in
    the rotating frame R; hub force included in ``f0``)."""

    cb: Array
    sb: Array
    cz: Array
    sz: Array
    f0: tuple[Array, Array, Array]
    g: tuple[Array, Array, Array]


def _kinematics(m: BladeMotion, e_m: float, hub_force_S: ArrayLike) -> _Kinematics:
    """Exact kinematics of one blade (physics.md eqs. 2.1–2.5).

    With ``p = e x_R + ρ u``, ``ṗ = ρ u̇`` and ``p̈ = ρ ü`` (eqs. 2.2–2.3), the
    rotating-frame acceleration (eq. 2.4) splits into a part independent of ρ and a part
    proportional to it::

        a = (−Ω² e, Ω̇ e, 0) + ρ (ü + 2 ω × u̇ + ω̇ × u + ω × (ω × u))
    """
    cb, sb = np.cos(m.beta), np.sin(m.beta)
    cz, sz = np.cos(m.zeta), np.sin(m.zeta)
    bd, zd, bdd, zdd = m.beta_dot, m.zeta_dot, m.beta_ddot, m.zeta_ddot
    W, Wd = m.omega, m.omega_dot
    # u = x_B and its time derivatives from the partials of eq. 2.1 (the z parts of u and
    # u̇ do not enter eq. 2.4: the rotation is about z)
    ux, uy = cb * cz, -cb * sz
    vx = -sb * cz * bd - cb * sz * zd
    vy = sb * sz * bd - cb * cz * zd
    bd2, zd2, bzd = bd * bd, zd * zd, bd * zd
    accx = -cb * cz * (bd2 + zd2) + 2.0 * sb * sz * bzd - sb * cz * bdd - cb * sz * zdd
    accy = cb * sz * (bd2 + zd2) + 2.0 * sb * cz * bzd + sb * sz * bdd - cb * cz * zdd
    accz = -sb * bd2 + cb * bdd
    # per-unit-ρ rotating-frame acceleration (eq. 2.4)
    W2 = W * W
    gx = accx - 2.0 * W * vy - Wd * uy - W2 * ux
    gy = accy + 2.0 * W * vx + Wd * ux - W2 * uy
    # ρ-independent part: the hinge's own centripetal and Euler acceleration, plus the hub
    hR = hub_force_rotating(hub_force_S, m.psi_k)  # eq. 2.5
    f0 = (hR[..., 0] - W2 * e_m, hR[..., 1] + Wd * e_m, hR[..., 2])
    return _Kinematics(cb, sb, cz, sz, f0, (gx, gy, accz))


def _project(n: tuple[Any, Any, Any], k: _Kinematics) -> tuple[Array, Array]:
    """``(n·f0, n·g)``: the affine coefficients of a reading on the axis ``n``."""
    return (n[0] * k.f0[0] + n[1] * k.f0[1] + n[2] * k.f0[2],
            n[0] * k.g[0] + n[1] * k.g[1] + n[2] * k.g[2])


def axis_projections(m: BladeMotion, e_m: float, hub_force_S: ArrayLike) -> AxisProjections:
    """Exact kinematics of one blade, shared by all its sensors (physics.md eqs. 2.1–2.7),
    projected on the sensor axes: z_B and −y_B, columns of R_B (eq. 2.7)."""
    k = _kinematics(m, e_m, hub_force_S)
    ct, st = np.cos(m.theta), np.sin(m.theta)
    cb, sb, cz, sz = k.cb, k.sb, k.cz, k.sz
    flap0, flap1 = _project((-st * sz - ct * cz * sb, -st * cz + ct * sz * sb, ct * cb), k)
    lag0, lag1 = _project((-(ct * sz - st * cz * sb), -(ct * cz + st * sz * sb), -st * cb), k)
    return AxisProjections(flap0, flap1, lag0, lag1)


def derotated_projections(m: BladeMotion, e_m: float, hub_force_S: ArrayLike
                          ) -> AxisProjections:
    """The same kinematics on the de-rotated axes of est. 4.1 (physics.md eq. 2.10):
    ``n_P = cos θ n_F − sin θ n_L = (−cos ζ sin β, sin ζ sin β, cos β)`` and
    ``n_Q = sin θ n_F + cos θ n_L = (−sin ζ, −cos ζ, 0)``. Feathering drops out: θ
    rotates the sensors about the feathering axis, and de-rotation undoes it. Returned
    in the ``flap`` (P) and ``lag`` (Q) fields."""
    k = _kinematics(m, e_m, hub_force_S)
    cb, sb, cz, sz = k.cb, k.sb, k.cz, k.sz
    p0, p1 = _project((-cz * sb, sz * sb, cb), k)
    q0 = -sz * k.f0[0] - cz * k.f0[1]
    q1 = -sz * k.g[0] - cz * k.g[1]
    return AxisProjections(p0, p1, q0, q1)


def specific_force_exact(
    m: BladeMotion, r_m: ArrayLike, e_m: float, hub_force_S: ArrayLike, axis: str
) -> Array:
    """Exact specific force at a sensor on the feathering axis (physics.md eqs. 2.1–2.7).

    Parameters
    ----------
    m : BladeMotion
        Blade and rotor state, arrays of shape (n,).
    r_m : float or array_like
        Sensor radius from the shaft, measured along the undeflected span, m.
    e_m : float
        Hinge (bearing) offset, m.
    hub_force_S : array_like, shape (n, 3) or (3,)
        Hub specific force in S axes, m/s² (gravity included: at rest ``(0, 0, g)``).
    axis : {"flap", "lag"}
        ``"flap"`` reads along ``+z_B``; ``"lag"`` along ``-y_B`` (ICD section 2).

    Returns
    -------
    a : ndarray, shape (n,)
        Specific force along the sensitive axis, m/s².
    """
    if axis not in ("flap", "lag"):
        raise ValueError(f"axis must be 'flap' or 'lag', got {axis!r}")
    rho = np.asarray(r_m, float) - e_m
    return axis_projections(m, e_m, hub_force_S).reading(rho, axis)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SmallAngleTerms:
    """The terms of the closed-form model (physics.md eqs. 2.8–2.9), each m/s², shape (n,).

    ``A_F`` is the flap-plane specific force, ``A_L`` the lag-plane one; the sensors read
    them rotated by θ (eq. 2.10).
    """

    flap_centrifugal: Array  # r Ω² β
    flap_angular: Array  # (r - e) β̈
    flap_coriolis: Array  # -2 Ω (r - e) β ζ̇
    flap_hub: Array  # h_z - β h_x
    lag_centrifugal: Array  # e Ω² ζ
    lag_angular: Array  # (r - e) ζ̈
    lag_coriolis: Array  # 2 Ω (r - e) β β̇
    lag_euler: Array  # -r Ω̇
    lag_hub: Array  # -h_y - ζ h_x

    @property
    def A_F(self) -> Array:
        """Flap-plane specific force, eq. 2.8."""
        return self.flap_centrifugal + self.flap_angular + self.flap_coriolis + self.flap_hub

    @property
    def A_L(self) -> Array:
        """Lag-plane specific force, eq. 2.9."""
        return (self.lag_centrifugal + self.lag_angular + self.lag_coriolis + self.lag_euler
                + self.lag_hub)


def small_angle_terms(
    m: BladeMotion, r_m: ArrayLike, e_m: float, hub_force_S: ArrayLike
) -> SmallAngleTerms:
    """Term-by-term closed form of the sensor specific force (physics.md eqs. 2.8–2.9)."""
    r = np.asarray(r_m, float)
    rho = r - e_m
    W = m.omega
    h = hub_force_rotating(hub_force_S, m.psi_k)
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    return SmallAngleTerms(
        flap_centrifugal=r * W**2 * m.beta,
        flap_angular=rho * m.beta_ddot,
        flap_coriolis=-2.0 * W * rho * m.beta * m.zeta_dot,
        flap_hub=hz - m.beta * hx,
        lag_centrifugal=e_m * W**2 * m.zeta,
        lag_angular=rho * m.zeta_ddot,
        lag_coriolis=2.0 * W * rho * m.beta * m.beta_dot,
        lag_euler=-r * m.omega_dot,
        lag_hub=-hy - m.zeta * hx,
    )


def specific_force_small_angle(
    m: BladeMotion, r_m: ArrayLike, e_m: float, hub_force_S: ArrayLike, axis: str
) -> Array:
    """Closed-form specific force (physics.md eq. 2.10).

    ``a_flap = cos θ · A_F + sin θ · A_L`` and ``a_lag = cos θ · A_L − sin θ · A_F``.
    """
    t = small_angle_terms(m, r_m, e_m, hub_force_S)
    ct, st = np.cos(m.theta), np.sin(m.theta)
    if axis == "flap":
        # a_F = cos(theta) A_F + sin(theta) A_L                              (eq. 2.10)
        return ct * t.A_F + st * t.A_L
    if axis == "lag":
        # a_L = cos(theta) A_L - sin(theta) A_F                              (eq. 2.10)
        return ct * t.A_L - st * t.A_F
    raise ValueError(f"axis must be 'flap' or 'lag', got {axis!r}")
