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

from dataclasses import dataclass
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
    rho = np.asarray(r_m, float) - e_m
    cb, sb = np.cos(m.beta), np.sin(m.beta)
    cz, sz = np.cos(m.zeta), np.sin(m.zeta)
    ct, st = np.cos(m.theta), np.sin(m.theta)
    bd, zd = m.beta_dot, m.zeta_dot
    # span axis u = x_B = Rz(-zeta) Ry(-beta) e_x and its partial derivatives   (eq. 2.1)
    u = np.stack([cb * cz, -cb * sz, sb], -1)
    u_b = np.stack([-sb * cz, sb * sz, cb], -1)
    u_z = np.stack([-cb * sz, -cb * cz, np.zeros_like(cb)], -1)
    u_bb = np.stack([-cb * cz, cb * sz, -sb], -1)
    u_bz = np.stack([sb * sz, sb * cz, np.zeros_like(cb)], -1)
    u_zz = np.stack([-cb * cz, cb * sz, np.zeros_like(cb)], -1)
    # p = e x_R + rho u;  p' = rho (u_b b' + u_z z')                        (eq. 2.2)
    p = rho[..., None] * u if np.ndim(rho) else rho * u
    p = p + np.array([e_m, 0.0, 0.0])
    v = rho_mul(rho, u_b * bd[..., None] + u_z * zd[..., None])
    # p'' = rho (u_bb b'^2 + 2 u_bz b' z' + u_zz z'^2 + u_b b'' + u_z z'')    (eq. 2.3)
    acc = rho_mul(
        rho,
        u_bb * (bd * bd)[..., None]
        + 2.0 * u_bz * (bd * zd)[..., None]
        + u_zz * (zd * zd)[..., None]
        + u_b * m.beta_ddot[..., None]
        + u_z * m.zeta_ddot[..., None],
    )
    W, Wd = m.omega, m.omega_dot
    # a = p'' + 2 w x p' + w' x p + w x (w x p),  w = (0, 0, Omega)          (eq. 2.4)
    ax = acc[..., 0] - 2.0 * W * v[..., 1] - Wd * p[..., 1] - W * W * p[..., 0]
    ay = acc[..., 1] + 2.0 * W * v[..., 0] + Wd * p[..., 0] - W * W * p[..., 1]
    az = acc[..., 2]
    h = hub_force_rotating(hub_force_S, m.psi_k)
    # f = h_R + a                                                             (eq. 2.6)
    f = np.stack([ax, ay, az], -1) + h
    # sensitive axes: z_B and y_B, columns of R_B = Rz(-zeta) Ry(-beta) Rx(theta)  (eq. 2.7)
    if axis == "flap":
        n = np.stack([-st * sz - ct * cz * sb, -st * cz + ct * sz * sb, ct * cb], -1)
    elif axis == "lag":
        n = -np.stack([ct * sz - st * cz * sb, ct * cz + st * sz * sb, st * cb], -1)
    else:
        raise ValueError(f"axis must be 'flap' or 'lag', got {axis!r}")
    return np.einsum("...i,...i->...", n, f)


def rho_mul(rho: Array, vec: Array) -> Array:
    """``rho * vec`` for a scalar or per-sample ``rho`` against vectors of shape (..., 3)."""
    return rho[..., None] * vec if np.ndim(rho) else rho * vec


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
