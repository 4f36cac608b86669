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


@pytest.mark.parametrize("N", [3, 4, 5])
def test_partial_fits_are_per_row_least_squares(N):
    """Rows with some blades out (any rotor size, any weights): each row's (·_0, ·_1c,
    ·_1s) is its own weighted least-squares solution, and their 1-σ the rows of
    ``G = (AᵀWA)⁻¹AᵀW`` applied to the blades' variances (numpy's ``lstsq`` and ``pinv``,
    row by row, as the oracle)."""
    from rascal_reduce.physics.mbc import coefficient_sigma

    rng = np.random.default_rng(N)
    n = 400
    psi_k = rng.uniform(0, 2 * np.pi, n)[:, None] + 2 * np.pi * np.arange(N) / N
    values = rng.normal(0.05, 0.02, (n, N))
    weights = rng.uniform(0.5, 2.0, (n, N))
    used = np.ones((n, N), bool)
    for i in range(n):  # leave out 1 or 2 blades, keeping at least 3 (N = 4: exactly one)
        drop = 1 if N == 4 else rng.integers(0, N - 2)
        used[i, rng.choice(N, drop, replace=False)] = False
    sigma = rng.uniform(1e-4, 1e-3, (n, N))
    coef, _ = fit_coefficients(values, psi_k, used=used, weights=weights)
    sig = coefficient_sigma(sigma, psi_k, used)
    for i in range(n):
        u = used[i]
        A = np.column_stack([np.ones(u.sum()), np.cos(psi_k[i, u]), np.sin(psi_k[i, u])])
        sw = np.sqrt(weights[i, u])
        want = np.linalg.lstsq(A * sw[:, None], values[i, u] * sw, rcond=None)[0]
        np.testing.assert_allclose(coef[i, :3], want, rtol=0, atol=1e-14)
        G = np.linalg.pinv(A)
        np.testing.assert_allclose(sig[i, :3], np.sqrt((G * G) @ sigma[i, u] ** 2),
                                   rtol=1e-12)


def test_a_singular_partial_fit_is_nan():
    """Three blades allowed but one of zero weight: two blades cannot fix three
    coefficients, and the row is NaN (the stacked solve raised instead)."""
    values = np.array([[0.06, 0.05, np.nan, 0.04]])
    weights = np.array([[1.0, 0.0, 1.0, 1.0]])
    coef, used = fit_coefficients(values, _psi_k(np.array([0.4])), weights=weights)
    assert np.isnan(coef[0, :3]).all() and used[0] == 0b1011


def test_a_nan_blade_stays_out_even_when_allowed():
    """``used`` allows a blade; a NaN value still keeps it out of the fit (a mutant that
    let ``used`` replace the finite test survived the suite): the same three-blade answer
    as without the allowance, and its bit clear."""
    values = np.array([[0.07, 0.065, np.nan, 0.045]])
    psi_k = _psi_k(np.array([0.3]))
    want, mask = fit_coefficients(values, psi_k)
    got, used = fit_coefficients(values, psi_k, used=np.ones((1, 4), bool))
    np.testing.assert_array_equal(got, want)
    assert used[0] == mask[0] == 0b1011
