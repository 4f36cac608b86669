"""Multi-blade coordinates (rascal_reduce/physics/mbc.py, docs/estimation.md §7)."""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.physics.mbc import (
    blades_from_tpp,
    fit_coefficients,
    rebuild_blade,
    tpp_from_blades,
)


def _psi_k(psi):
    return np.column_stack([psi + (k - 1) * np.pi / 2 for k in range(1, 5)])


def test_round_trip_blades_to_coordinates_and_back():
    rng = np.random.default_rng(0)
    psi_k = _psi_k(rng.uniform(0, 2 * np.pi, 500))
    coef = rng.normal(0, 0.05, (500, 4))
    blades = blades_from_tpp(coef, psi_k)
    got, used = fit_coefficients(blades, psi_k)
    np.testing.assert_allclose(got, coef, atol=1e-15)
    assert set(used) == {15}
    np.testing.assert_allclose(blades_from_tpp(got, psi_k), blades, atol=1e-15)


def test_three_blade_least_squares_hand_computed():
    # ψ = 0: blades 1, 2, 4 sit at ψ_k = 0, π/2, 3π/2 (blade 3 failed). Then
    # β_1 = β_0 + β_1c, β_2 = β_0 + β_1s, β_4 = β_0 − β_1s, so by hand:
    # β_0 = (β_2 + β_4)/2, β_1s = (β_2 − β_4)/2, β_1c = β_1 − β_0
    b1, b2, b4 = 0.07, 0.065, 0.045
    values = np.array([[b1, b2, np.nan, b4]])
    coef, used = fit_coefficients(values, _psi_k(np.array([0.0])))
    b0 = (b2 + b4) / 2
    np.testing.assert_allclose(coef[0, :3], [b0, b1 - b0, (b2 - b4) / 2], atol=1e-15)
    assert np.isnan(coef[0, 3])  # β_d needs all four blades
    assert used[0] == 0b1011


def test_fewer_than_three_blades_is_nan():
    values = np.array([[0.06, np.nan, np.nan, 0.05]])
    coef, used = fit_coefficients(values, _psi_k(np.array([0.3])))
    assert np.isnan(coef).all() and used[0] == 0


def test_rates_follow_the_rotating_basis():
    """Coefficients moving in time: the rate fit recovers their derivatives (mbc. 3)."""
    t = np.linspace(0, 2, 4001)
    omega = 27.0
    psi_k = _psi_k(omega * t)
    c = np.column_stack([0.06 + 0.01 * t, 0.02 * np.sin(t), -0.01 + 0.005 * t**2, 0.002 * t])
    dc = np.column_stack([0.01 + 0 * t, 0.02 * np.cos(t), 0.01 * t, 0.002 + 0 * t])
    b = blades_from_tpp(c, psi_k)
    # blade rates by the chain rule: d/dt of (mbc. 1)
    sign = (-1.0) ** np.arange(4)
    bd = (dc[:, [0]] + dc[:, [1]] * np.cos(psi_k) - c[:, [1]] * omega * np.sin(psi_k)
          + dc[:, [2]] * np.sin(psi_k) + c[:, [2]] * omega * np.cos(psi_k) + dc[:, [3]] * sign)
    out = tpp_from_blades(b, b, bd, bd, psi_k, np.full(t.size, omega))
    for j, s in enumerate(("0", "1c", "1s", "d")):
        np.testing.assert_allclose(out[f"beta_{s}_dot"], dc[:, j], atol=1e-12)


def test_rebuild_blade_from_the_others():
    rng = np.random.default_rng(1)
    psi_k = _psi_k(rng.uniform(0, 2 * np.pi, 200))
    coef = np.column_stack([rng.normal(0.2, 0.01, 200), rng.normal(0, 0.02, (200, 2)),
                            np.zeros(200)])
    theta = blades_from_tpp(coef, psi_k) + np.array([0.0, 0.0, 0.0015, 0.0])  # track offset
    theta[:, 2] = np.nan  # blade 3's lasers lost
    got = rebuild_blade(theta, psi_k, 3, offset=0.0015)
    want = blades_from_tpp(coef, psi_k)[:, 2] + 0.0015
    np.testing.assert_allclose(got, want, atol=1e-14)
    assert rebuild_blade(np.full((3, 4), np.nan), psi_k[:3], 3) == pytest.approx(
        np.full(3, np.nan), nan_ok=True)
