"""Accelerometer model (docs/physics.md section 2).

Oracles:
* each term of the closed form (eqs. 2.8-2.10) in isolation against the exact kinematics
  (eqs. 2.1-2.7), one input non-zero at a time;
* the exact kinematics against brute-force numerical differentiation of the sensor's
  inertial position (an implementation that shares nothing with eqs. 2.2-2.4);
* the sensitive axes against the rotation-matrix product of ICD section 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.physics.accel_model import (
    G_M_S2,
    BladeMotion,
    small_angle_terms,
    specific_force_exact,
    specific_force_small_angle,
)
from rascal_reduce.physics.frames import blade_rotation, rot_z

E_M, R_M, OMEGA = 0.381, 0.9, 27.0
RHO = R_M - E_M


def state(n=3, **kw):
    z = np.zeros(n)
    d = dict(beta=z, beta_dot=z, beta_ddot=z, zeta=z, zeta_dot=z, zeta_ddot=z, theta=z,
             omega=z + OMEGA, omega_dot=z, psi_k=np.linspace(0.3, 5.0, n))
    d.update({k: z + v for k, v in kw.items()})
    return BladeMotion(**d)


def delta(axis, hub=(0.0, 0.0, 0.0), theta=0.0, **kw):
    """Exact reading with the inputs ``kw`` minus the reading of the zero state."""
    base = specific_force_exact(state(theta=theta), R_M, E_M, np.array(hub), axis)
    return specific_force_exact(state(theta=theta, **kw), R_M, E_M, np.array(hub), axis) - base


@pytest.mark.parametrize("theta", [0.0, 0.3])
def test_centrifugal_flap_uses_full_radius(theta):
    b = 1e-4
    expect = R_M * OMEGA**2 * b  # r Omega^2 beta (eq. 2.8)
    np.testing.assert_allclose(delta("flap", theta=theta, beta=b), np.cos(theta) * expect,
                               rtol=1e-4)
    np.testing.assert_allclose(delta("lag", theta=theta, beta=b), -np.sin(theta) * expect,
                               rtol=1e-4, atol=1e-12)


def test_centrifugal_lag_scales_with_hinge_offset_not_radius():
    z = 1e-4
    got = delta("lag", zeta=z)
    np.testing.assert_allclose(got, E_M * OMEGA**2 * z, rtol=1e-4)  # e Omega^2 zeta (eq. 2.9)
    assert np.all(np.abs(got - R_M * OMEGA**2 * z) > 0.5 * R_M * OMEGA**2 * z)
    np.testing.assert_allclose(delta("flap", zeta=z), 0.0, atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 0.17, 0.35])
def test_angular_accelerations(theta):
    c, s = np.cos(theta), np.sin(theta)
    np.testing.assert_allclose(delta("flap", theta=theta, beta_ddot=1.0), c * RHO, rtol=1e-12)
    np.testing.assert_allclose(delta("lag", theta=theta, beta_ddot=1.0), -s * RHO, rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(delta("lag", theta=theta, zeta_ddot=1.0), c * RHO, rtol=1e-12)
    np.testing.assert_allclose(delta("flap", theta=theta, zeta_ddot=1.0), s * RHO, rtol=1e-12,
                               atol=1e-15)


@pytest.mark.parametrize("theta", [0.17, 0.35])
def test_axes_rotate_with_feathering(theta):
    # Gravity alone: the flap axis reads g cos(theta), the lag axis -g sin(theta) (eq. 2.10).
    hub = (0.0, 0.0, G_M_S2)
    for axis, expect in (("flap", G_M_S2 * np.cos(theta)), ("lag", -G_M_S2 * np.sin(theta))):
        got = specific_force_exact(state(theta=theta, omega=0.0), R_M, E_M, np.array(hub), axis)
        np.testing.assert_allclose(got, expect, rtol=1e-14)
    # The lag sensor sees sin(theta) of the flap-plane signal: about 30 % at theta = 0.3.
    b = 1e-4
    ratio = delta("lag", theta=theta, beta=b) / delta("flap", theta=theta, beta=b)
    np.testing.assert_allclose(ratio, -np.tan(theta), rtol=1e-4)


def test_coriolis_from_flap_rate_on_lag_axis():
    b0, bd = 1e-3, 0.5
    got = delta("lag", beta=b0, beta_dot=bd) - delta("lag", beta=b0)
    np.testing.assert_allclose(got, 2 * OMEGA * RHO * b0 * bd, rtol=1e-4)  # eq. 2.9


def test_coriolis_from_lag_rate_on_flap_axis():
    b0, zd = 1e-3, 0.02
    got = delta("flap", beta=b0, zeta_dot=zd) - delta("flap", beta=b0)
    np.testing.assert_allclose(got, -2 * OMEGA * RHO * b0 * zd, rtol=2e-3)  # eq. 2.8


def test_rotor_speed_change():
    np.testing.assert_allclose(delta("lag", omega_dot=1.0), -R_M * 1.0, rtol=1e-12)
    np.testing.assert_allclose(delta("flap", omega_dot=1.0), 0.0, atol=1e-12)


def test_gravity_with_flap_and_hub_force_times_flap():
    b = 1e-3
    m = state(beta=b, omega=0.0, psi_k=0.0)
    got = specific_force_exact(m, R_M, E_M, np.array([0.0, 0.0, G_M_S2]), "flap")
    np.testing.assert_allclose(got, G_M_S2 * np.cos(b), rtol=1e-14)  # g cos(theta) cos(beta)
    # A radial hub force h_x at psi_k = 0 adds -beta h_x on the flap axis (eq. 2.8)
    hx = 5.0
    got = specific_force_exact(m, R_M, E_M, np.array([hx, 0.0, 0.0]), "flap")
    np.testing.assert_allclose(got, -b * hx, rtol=1e-6)
    # in-plane hub force rotates into R at 1/rev (eq. 2.5): h_y(R) = -h_x(S) sin(psi_k)
    psi = np.array([0.0, np.pi / 2, np.pi])
    m = state(psi_k=psi, omega=0.0)
    got = specific_force_exact(m, R_M, E_M, np.array([hx, 0.0, 0.0]), "lag")
    np.testing.assert_allclose(got, hx * np.sin(psi), atol=1e-12)


def test_small_angle_terms_sum_to_closed_form_and_match_exact():
    rng = np.random.default_rng(1)
    n = 200
    kw = dict(beta=rng.uniform(-2e-3, 2e-3, n), beta_dot=rng.uniform(-0.05, 0.05, n),
              beta_ddot=rng.uniform(-1, 1, n), zeta=rng.uniform(-2e-3, 2e-3, n),
              zeta_dot=rng.uniform(-0.02, 0.02, n), zeta_ddot=rng.uniform(-1, 1, n),
              theta=rng.uniform(0.1, 0.4, n), omega=rng.uniform(25, 28, n),
              omega_dot=rng.uniform(-2, 2, n), psi_k=rng.uniform(0, 2 * np.pi, n))
    m = BladeMotion(**kw)
    hub = np.column_stack([rng.normal(0, 0.5, n), rng.normal(0, 0.5, n), G_M_S2 + 0 * kw["beta"]])
    for axis in ("flap", "lag"):
        exact = specific_force_exact(m, R_M, E_M, hub, axis)
        closed = specific_force_small_angle(m, R_M, E_M, hub, axis)
        # second-order residuals: (2e-3)^2 * r Omega^2 ~ 3e-3 m/s^2
        np.testing.assert_allclose(exact, closed, atol=5e-3)
    t = small_angle_terms(m, R_M, E_M, hub)
    np.testing.assert_allclose(t.A_F, t.flap_centrifugal + t.flap_angular + t.flap_coriolis
                               + t.flap_hub)


def _stencil_d2(f, t, h):
    """8th-order central second derivative."""
    c = np.array([-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560])
    return sum(ci * f(t + (i - 4) * h) for i, ci in enumerate(c)) / h**2


def test_exact_kinematics_against_numerical_differentiation():
    """Inertial position p_S(t) = Rz(psi(t)) (e x + rho x_B(t)), differentiated numerically."""
    W0, Wd = 27.0, 1.5

    def beta(t):
        return 0.06 + 0.03 * np.cos(W0 * t + 0.4) + 0.004 * np.sin(2 * W0 * t)

    def zeta(t):
        return 0.02 + 0.005 * np.sin(W0 * t) + 0.003 * np.cos(0.27 * W0 * t + 1)

    def theta(t):
        return 0.2 + 0.1 * np.sin(W0 * t + 0.2)

    def psi(t):
        return 0.7 + W0 * t + 0.5 * Wd * t**2

    def p_S(t):
        b, z = beta(t), zeta(t)
        x_B = np.stack([np.cos(b) * np.cos(z), -np.cos(b) * np.sin(z), np.sin(b)], -1)
        p_R = np.array([E_M, 0, 0]) + RHO * x_B
        return np.einsum("...ij,...j->...i", rot_z(psi(t)), p_R)

    t = np.linspace(0.01, 0.4, 23)
    h = 2e-3
    a_S = _stencil_d2(p_S, t, h)

    def d1(f):
        return lambda tt: (f(tt + 1e-5) - f(tt - 1e-5)) / 2e-5

    def d2(f):
        return lambda tt: _stencil_d2(f, tt, h)

    hub_S = np.array([0.4, -0.3, G_M_S2])
    m = BladeMotion(beta(t), d1(beta)(t), d2(beta)(t), zeta(t), d1(zeta)(t), d2(zeta)(t),
                    theta(t), W0 + Wd * t, np.full_like(t, Wd), psi(t))
    R_B = blade_rotation(beta(t), zeta(t), theta(t))
    R_RS = np.swapaxes(rot_z(psi(t)), -1, -2)
    f_R = np.einsum("nij,nj->ni", R_RS, a_S + hub_S)
    want_flap = np.einsum("ni,ni->n", R_B[..., :, 2], f_R)
    want_lag = -np.einsum("ni,ni->n", R_B[..., :, 1], f_R)
    np.testing.assert_allclose(specific_force_exact(m, R_M, E_M, hub_S, "flap"), want_flap,
                               atol=2e-6)
    np.testing.assert_allclose(specific_force_exact(m, R_M, E_M, hub_S, "lag"), want_lag,
                               atol=2e-6)
