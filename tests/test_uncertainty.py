"""The per-sample 1-σ columns (issue 16; docs/estimation.md §12), term by term against
closed forms, Monte Carlo and filterpy; the calibration against truth is in
tests/test_acceptance.py."""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.estimation import kalman
from rascal_reduce.estimation.accel_errors import AccelErrorEstimate
from rascal_reduce.estimation.filtering import H_BLOCK, estimate, estimate_with_sigma
from rascal_reduce.estimation.uncertainty import (
    SigmaBudget,
    blade_sigma,
    surface_sigma_rad,
)
from rascal_reduce.physics import mbc
from rascal_reduce.physics.calibration import AngleFit, design_matrix, exponents


def test_surface_sigma_is_the_fits_mean_prediction_error() -> None:
    """fit_rms·√(p/(n−p)) against Monte Carlo: the RMS, over the design points, of a
    fitted order-4 surface's error from the true one (240 points, 35 terms)."""
    rng = np.random.default_rng(16)
    z = rng.uniform(-1, 1, (240, 3))
    exps = exponents(4)
    M = design_matrix(z, exps)
    truth = M @ rng.normal(0, 0.1, exps.shape[0])
    errs, predicted = [], []
    for _ in range(400):
        y = truth + rng.normal(0, 1e-4, z.shape[0])
        c, *_ = np.linalg.lstsq(M, y, rcond=None)
        fit = M @ c
        rms = float(np.sqrt(np.mean((y - fit) ** 2)))
        errs.append(np.mean((fit - truth) ** 2))
        predicted.append(surface_sigma_rad(AngleFit(4, exps, c, rms, 0.0, rms, 1.0, -1.0, 1.0,
                                                    0.1, 240)))
    mc = float(np.sqrt(np.mean(errs)))
    assert np.mean(predicted) == pytest.approx(mc, rel=0.02)
    assert np.mean(predicted) == pytest.approx(1e-4 * np.sqrt(35 / 240), rel=0.02)


@pytest.mark.parametrize("n_used", [4, 3])
def test_coefficient_sigma_against_monte_carlo(n_used: int) -> None:
    """mbc.coefficient_sigma against the scatter of fit_coefficients over noisy blades:
    four blades (mbc. 2) and three (least squares), unequal σ."""
    rng = np.random.default_rng(3 + n_used)
    n = 50
    psi = rng.uniform(0, 2 * np.pi, n)[:, None] + np.arange(4) * np.pi / 2
    sig = rng.uniform(1e-5, 5e-5, (n, 4))
    used = np.ones((n, 4), bool)
    if n_used == 3:
        used[:, 2] = False
    draws = np.stack([mbc.fit_coefficients(rng.normal(0, sig), psi, used)[0]
                      for _ in range(4000)])
    cols = 4 if n_used == 4 else 3
    mc = np.std(draws[..., :cols], axis=0)
    got = mbc.coefficient_sigma(sig, psi, used)
    np.testing.assert_allclose(got[:, :cols], mc[:, :cols], rtol=0.06)
    if n_used == 3:
        assert np.isnan(got[:, 3]).all()


def test_model_sigma_is_filterpys_smoothed_covariance() -> None:
    """The smoother's per-sample σ (kalman.runs_sigma) in a long run: filterpy's RTS
    covariance, started at the steady state, in the middle of the record."""
    from filterpy.kalman import KalmanFilter

    dt, n = 1e-3, 4000
    F, Q = kalman.jerk_model(dt, 1e5)
    R = np.diag([1e-8, 0.04, 1e-9, 1e-7])
    rng = np.random.default_rng(7)
    z = rng.normal(0, 1e-4, (n, 4))
    z[:, 3] = np.nan  # no extrapolated row
    x, s = estimate_with_sigma(F, Q, R, z, dt, True)
    np.testing.assert_array_equal(x, estimate(F, Q, R, z, dt, True))  # same states
    sel = [0, 1, 2]
    kf = KalmanFilter(dim_x=3, dim_z=3)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H_BLOCK[sel], R[np.ix_(sel, sel)]
    kf.P = kalman.gains(F, Q, H_BLOCK, R, (True, True, True, False)).P_pred
    kf.x = np.zeros(3)
    mu, cov, _, _ = kf.batch_filter(z[:, sel])
    _, Ps, _, _ = kf.rts_smoother(mu, cov)
    mid = n // 2
    np.testing.assert_allclose(s[mid], np.sqrt(np.diag(Ps[mid])), rtol=1e-6)
    # the filter's own (causal) σ is the a-posteriori covariance
    _, sf = estimate_with_sigma(F, Q, R, z, dt, False)
    np.testing.assert_allclose(sf[mid], np.sqrt(np.diag(cov[mid])), rtol=1e-6)


def test_short_blind_run_takes_its_neighbours_sigma() -> None:
    """A prediction-only run shorter than a break takes the larger σ next to it; a break
    is NaN."""
    P1, P2 = np.diag([1.0, 4.0, 9.0]), np.diag([4.0, 1.0, 1.0])
    inf = np.full((3, 3), np.inf)
    s = kalman.runs_sigma([(0, 5, P1), (5, 8, inf), (8, 10, P2),
                           (10, 40, np.full((3, 3), np.nan))], 40)
    np.testing.assert_array_equal(s[6], [2.0, 2.0, 3.0])
    np.testing.assert_array_equal(s[0], [1.0, 2.0, 3.0])
    assert np.isnan(s[20]).all()


def _budget() -> SigmaBudget:
    sys_cov = {"flap": np.diag([4e-8, 0.01]), "lag": np.diag([9e-8, 0.04])}
    return SigmaBudget((3e-5, 2e-5, 1e-5), 2e-5, sys_cov, {"flap": 1e-3, "lag": 2e-3})


def test_blade_sigma_terms_by_health() -> None:
    """The terms of est. 12.5 per laser status: inside the grid the surface; within the
    margin the extrapolation's σ; lost, the accelerometers' systematic error and θ's
    through the de-rotation (∂ζ/∂θ = β); θ from its source's σ outside the grid."""
    n = 3
    model = {a: np.full((n, 3), 1e-5) for a in ("flap", "lag")}
    states = {"beta": np.full(n, 0.07), "zeta": np.full(n, 0.02), "theta": np.full(n, 0.2),
              "beta_ddot": np.full(n, 10.0), "zeta_ddot": np.full(n, -1.0)}
    inside = np.array([True, False, False])
    extrap = np.array([False, True, False])
    prior = np.array([[np.nan] * 3, [5e-5, 6e-5, 7e-5], [1e-4, 1e-4, 1e-3]])
    out = blade_sigma(_budget(), model, states, inside, extrap, prior, 27.0)
    np.testing.assert_allclose(out["beta_sigma"], [np.hypot(1e-5, 3e-5), np.hypot(1e-5, 5e-5),
                                                   np.sqrt(1e-10 + 4e-8 + (0.02e-3) ** 2)])
    np.testing.assert_allclose(out["zeta_sigma"][2], np.sqrt(1e-10 + 9e-8 + (0.07e-3) ** 2))
    np.testing.assert_allclose(out["theta_sigma"], [np.hypot(2e-5, 1e-5), 7e-5, 1e-3])
    np.testing.assert_allclose(out["beta_ddot_sigma"], [np.hypot(1e-5, 1e-2)] * 2
                               + [np.sqrt(1e-10 + 0.01 + 1e-4)])
    # the rates: the surface error's rate Ω·σ_surf inside the grid only (est. 12.1b)
    np.testing.assert_allclose(out["zeta_dot_sigma"], [np.hypot(1e-5, 27.0 * 2e-5), 1e-5,
                                                       1e-5])
    # the real-time mode: θ's own noise at each row (its laser track's) in place of the
    # smoother's inside the grid, the surface's still added; elsewhere as before
    rt = blade_sigma(_budget(), model, states, inside, extrap, prior, 27.0,
                     theta_noise_rad=np.array([6e-5, 1.0, 1.0]))
    np.testing.assert_allclose(rt["theta_sigma"], [np.hypot(6e-5, 1e-5), 7e-5, 1e-3])
    for c in out:
        if c != "theta_sigma":
            np.testing.assert_array_equal(rt[c], out[c])


def test_systematic_covariance_is_the_residual_through_the_pseudo_map() -> None:
    """est. 12.2: the residuals (/k) through est. 4.3's map, the same as pseudo_noise with
    those variances."""
    from rascal_reduce.estimation.measurements import pseudo_noise
    from rascal_reduce.estimation.uncertainty import systematic_covariance
    from rascal_reduce.physics.config import load_config, shipped_config_path

    cfg = load_config(shipped_config_path())
    geo, e = cfg.accel_for(1), cfg.rotor.hinge_offset_m
    errs = {c: AccelErrorEstimate(k, 0.1, r, 1000, 1e-3)
            for c, k, r in (("f1", 1.3, 0.05), ("f2", 1.0, 0.04), ("l1", 1.0, 0.03),
                            ("l2", 0.8, 0.02))}
    got = systematic_covariance(geo, e, 0.2, 27.0**2, errs)
    want = pseudo_noise(geo, e, 0.2, 27.0**2, {"f1": (0.05 / 1.3) ** 2, "f2": 0.04**2,
                                                "l1": 0.03**2, "l2": (0.02 / 0.8) ** 2})
    np.testing.assert_allclose(got["flap"], want[0])
    np.testing.assert_allclose(got["lag"], want[1])


def test_an_error_that_cannot_be_quantified_makes_sigma_nan() -> None:
    """Accelerometers without a scale-factor fit (no laser evidence: k = 1, b = 0 assumed,
    possibly 30 % off) give no σ where their flap and lag stand alone: NaN, not the
    white-noise model's small one; nor does a θ rebuilt without its track offset (σ inf)."""
    n = 2
    nan_sys = {a: np.full((2, 2), np.nan) for a in ("flap", "lag")}
    b = SigmaBudget((3e-5, 2e-5, 1e-5), 2e-5, nan_sys, {"flap": np.nan, "lag": np.nan})
    model = {a: np.full((n, 3), 1e-5) for a in ("flap", "lag")}
    states = {"beta": np.full(n, 0.07), "zeta": np.full(n, 0.02), "theta": np.full(n, 0.2),
              "beta_ddot": np.full(n, 10.0), "zeta_ddot": np.full(n, -1.0)}
    inside = np.array([True, False])
    prior = np.array([[np.nan] * 3, [np.inf, np.inf, np.inf]])
    out = blade_sigma(b, model, states, inside, np.zeros(n, bool), prior, 27.0)
    assert np.isfinite(out["beta_sigma"][0]) and np.isnan(out["beta_sigma"][1])
    assert np.isnan(out["zeta_sigma"][1]) and np.isnan(out["theta_sigma"][1])
    assert np.isnan(out["beta_ddot_sigma"]).all()  # the scale factor's error is unknown
