"""Estimation core (docs/estimation.md): engines, invariants, and accuracy against truth.

Oracles: the filterpy reference engine on the same model (time-varying Ω and θ in the
measurement transform), closed-form steady states, covariance invariants, and the
simulator's truth.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from rascal_reduce.estimation import kalman
from rascal_reduce.estimation.accel_errors import fit_scale_and_bias
from rascal_reduce.estimation.align import delay_ms
from rascal_reduce.estimation.measurements import derotated, pseudo_measurements
from rascal_reduce.estimation.prefilter import design
from rascal_reduce.estimation.reduce import H_BLOCK, ReduceOptions, reduce_flight
from rascal_reduce.estimation.rotor import rotor_state
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.accel_model import BladeMotion
from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

#: the block's rows without the extrapolated-laser one: pseudo α, pseudo α̈, laser α
H3 = H_BLOCK[:3]
CFG = load_config(shipped_config_path())
CAL = load_calibration(shipped_calibration_path())
DEG = 180 / np.pi


@pytest.fixture(scope="module")
def maneuver(tmp_path_factory):
    """A 40 s manoeuvre flight (pull-up with rotor droop at 12 s), written and read back."""
    out = tmp_path_factory.mktemp("est") / "sim"
    sim = simulate_flight(CFG, SimulationOptions(duration_s=40.0, seed=11, scenario="maneuver"))
    write_simulation(out, sim, CFG)
    return sim, read_flight(out / "flight.mcap")


@pytest.fixture(scope="module")
def reduced(maneuver):
    return reduce_flight(maneuver[1], CFG, CAL, ReduceOptions(chunk_s=15.0))


def _truth_motion(truth: pd.DataFrame, k: int, rows=slice(None)) -> BladeMotion:
    c = {n: truth[f"{n}_{k}"].to_numpy()[rows] for n in
         ("beta", "beta_dot", "beta_ddot", "zeta", "zeta_dot", "zeta_ddot", "theta")}
    return BladeMotion(omega=truth["omega"].to_numpy()[rows],
                       omega_dot=truth["omega_dot"].to_numpy()[rows],
                       psi_k=truth["psi"].to_numpy()[rows] + (k - 1) * np.pi / 2, **c)


# --------------------------------------------------------------------------- engines


def test_steady_state_matches_scalar_closed_form():
    # scalar random walk: P = (q + sqrt(q^2 + 4 q r)) / 2 (a priori), K = P / (P + r)
    q, r = 0.3, 2.0
    ss = kalman.steady_state(np.eye(1), np.array([[q]]), np.eye(1), np.array([[r]]))
    P = (q + np.sqrt(q * q + 4 * q * r)) / 2
    assert ss.P_pred[0, 0] == pytest.approx(P, rel=1e-12)
    assert ss.K[0, 0] == pytest.approx(P / (P + r), rel=1e-12)


@pytest.mark.parametrize("q", [1.0, 480.0, 1e6])
def test_covariance_invariants(q):
    F, Q = kalman.jerk_model(1e-3, q)
    R = np.diag([2e-7, 1e-2, 4e-9])
    ss = kalman.steady_state(F, Q, H3, R)
    for P in (ss.P_pred, ss.P_filt, ss.P_smooth):
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
        assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()
    # smoothing never loses information, and neither does a measurement
    assert np.linalg.eigvalsh(ss.P_filt - ss.P_smooth).min() > -1e-12 * np.abs(ss.P_filt).max()
    assert np.linalg.eigvalsh(ss.P_pred - ss.P_filt).min() > -1e-12 * np.abs(ss.P_pred).max()
    # the steady state is a fixed point of the Riccati recursion
    np.testing.assert_allclose(F @ ss.P_filt @ F.T + Q, ss.P_pred, rtol=1e-9,
                               atol=1e-12 * np.abs(ss.P_pred).max())


@pytest.mark.slow
def test_production_engine_equals_filterpy_on_varying_omega_and_theta(maneuver):
    """The LTI engine against filterpy's KalmanFilter + rts_smoother, same model.

    The measurements are the production pseudo-measurements of a pull-up with a 2 %
    rotor droop, so Ω(t) and θ(t) vary along the stretch, plus the laser flap.
    """
    from filterpy.kalman import KalmanFilter, rts_smoother

    sim, _ = maneuver
    truth = sim.truth
    rows = slice(10_000, 16_000)  # 6 s through the pull-up
    k = 2
    m = _truth_motion(truth, k, rows)
    assert np.ptp(m.omega) > 0.2 and np.ptp(m.theta) > 0.1
    a = {c: sim.series[f"/blade/{k}/accel"][1][c][rows] for c in ("f1", "f2", "l1", "l2")}
    err = sim.truth_summary()["accelerometers"][str(k)]
    a = {c: (v - err[c]["bias_m_s2"]) / err[c]["scale_factor"] for c, v in a.items()}
    pf = design("offline", 1000.0, 8, 10.3)
    pm = pseudo_measurements(derotated(a, m, CFG.accel_for(k), 0.381, np.array([0, 0, 9.80665])),
                             m, CFG.accel_for(k), 0.381, pf,
                             {"f1": 0.0025, "f2": 0.0025, "l1": 0.0025, "l2": 0.0025})
    rng = np.random.default_rng(5)
    z = np.column_stack([pm.z_flap, m.beta + rng.normal(0, 7e-5, m.beta.size)])
    R = np.zeros((3, 3))
    R[:2, :2] = pm.R_flap
    R[2, 2] = 7e-5**2
    F, Q = kalman.jerk_model(1e-3, 480.0)
    x0 = np.array([z[0, 2], 0.0, z[0, 1]])
    ours = kalman.rts_smooth(F, Q, H3, R, kalman.run_filter(F, Q, H3, R, z, x0))
    kf = KalmanFilter(dim_x=3, dim_z=3)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H3, R
    kf.x = x0.copy()  # 1-D x: filterpy 2.0's batch_filter breaks on a column vector
    kf.P = kalman.steady_state(F, Q, H3, R).P_filt.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        mu, cov, _, _ = kf.batch_filter(z)
        xs, _, _, _ = rts_smoother(mu, cov, [F] * len(z), [Q] * len(z))
    assert np.max(np.abs(xs[:, 0] - ours.x[:, 0])) < 1e-6  # rad
    assert np.max(np.abs(xs[:, 1] - ours.x[:, 1])) < 1e-6  # rad/s


def _one_per_rev_block(seed: int, n: int, dt: float = 1e-3):
    """A flap block's measurements for β = 0.06 + 0.03 cos Ωt: noisy pseudo β (5e-4 rad),
    pseudo β̈ (0.1 rad/s²) and laser β (7e-5 rad), with their R."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    beta = 0.06 + 0.03 * np.cos(27 * t)
    bdd = -729 * 0.03 * np.cos(27 * t)
    z = np.column_stack([beta + rng.normal(0, 5e-4, n), bdd + rng.normal(0, 0.1, n),
                         beta + rng.normal(0, 7e-5, n)])
    return beta, z, np.diag([2.5e-7, 1e-2, 4.9e-9])


def test_gain_schedules_across_a_gap():
    """A stretch without the laser row runs on the pseudo-measurements alone; the estimate
    stays continuous across the switches (no jump at either boundary)."""
    dt = 1e-3
    beta, z, R = _one_per_rev_block(2, 4000, dt)
    z[1500:2500, 2] = np.nan
    F, Q = kalman.jerk_model(dt, 480.0)
    fr = kalman.run_filter(F, Q, H3, R, z, np.array([0.09, 0.0, -21.87]))
    assert [s[2] for s in fr.segments] == [(True, True, True), (True, True, False),
                                           (True, True, True)]
    sm = kalman.rts_smooth(F, Q, H3, R, fr)
    err = np.abs(sm.x[100:, 0] - beta[100:])
    assert err[1400:1600].max() < 5 * err[:1400].std() + 2e-4
    assert np.sqrt(np.mean(err[1500:2500] ** 2)) < 3e-4  # accelerometers alone carry it


# --------------------------------------------------------------------------- stages


def test_paper_prefilter_delay_is_about_fifty_ms():
    # physics-checklist: a 6-pole Butterworth at 12 Hz delays by about 51 ms at low frequency
    assert design("causal", 1000.0, 6, 12.0).group_delay_s * 1e3 == pytest.approx(51.2, abs=0.5)
    assert design("offline", 1000.0, 8, 10.3).group_delay_s == 0.0


@pytest.mark.slow
def test_rotor_state_against_truth(maneuver):
    sim, flight = maneuver
    az = flight.topics["/rotor/azimuth"]
    t = sim.truth["t_ns"].to_numpy()
    rot = rotor_state(az.t_ns, az.fields["psi"], t, int(t[0]))
    sl = slice(500, -500)
    dpsi = np.angle(np.exp(1j * (rot.psi_rad - sim.truth["psi"].to_numpy())))[sl]
    assert np.sqrt(np.mean(dpsi**2)) < 2e-4  # the encoder's own quantum is 3.8e-4 rad
    assert np.sqrt(np.mean((rot.omega_rad_s - sim.truth["omega"])[sl] ** 2)) < 2e-3
    assert np.sqrt(np.mean((rot.omega_dot_rad_s2 - sim.truth["omega_dot"])[sl] ** 2)) < 0.1


def test_robust_scale_fit_ignores_outliers():
    rng = np.random.default_rng(9)
    f = 40 + 8 * np.sin(np.linspace(0, 200, 20_000))
    y = 1.3 * f + 0.25 + rng.normal(0, 0.05, f.size)
    y[::97] += rng.normal(0, 30, y[::97].size)  # 1 % gross outliers
    est = fit_scale_and_bias(y, f, np.ones(f.size, bool), decimate=1)
    assert est.scale_factor == pytest.approx(1.3, abs=1e-3)
    assert est.bias_m_s2 == pytest.approx(0.25, abs=0.03)


def test_scale_fit_uses_the_usable_finite_samples_alone_and_needs_fifty():
    """The fit over a mask equals the fit of those samples alone (NaN in either signal
    and unusable samples, here wild, left out), decimated as asked; with fewer than 50
    samples nothing is fitted (NaN, and the count)."""
    rng = np.random.default_rng(91)
    n = 6000
    f = 40 + 8 * np.sin(np.linspace(0, 60, n))
    y = 0.75 * f - 0.4 + rng.normal(0, 0.05, n)
    usable = np.ones(n, bool)
    usable[1000:2000] = False
    y[1000:2000] = 1e3  # a saturated stretch, marked unusable
    y[rng.integers(0, n, 50)] = np.nan
    f[rng.integers(0, n, 50)] = np.nan
    keep = usable & np.isfinite(y) & np.isfinite(f)
    for dec in (1, 10):
        got = fit_scale_and_bias(y, f, usable, decimate=dec)
        want = fit_scale_and_bias(y[keep], f[keep], np.ones(keep.sum(), bool), decimate=dec)
        assert got == want and got.n_used == len(range(0, int(keep.sum()), dec))
        assert got.scale_factor == pytest.approx(0.75, abs=5e-4)
        assert got.bias_m_s2 == pytest.approx(-0.4, abs=0.02)
    f50 = 40 + 0.1 * np.arange(50)
    y50 = 1.2 * f50 + rng.normal(0, 0.01, 50)
    assert fit_scale_and_bias(y50, f50, np.ones(50, bool), 1).scale_factor == \
        pytest.approx(1.2, abs=0.01)
    few = fit_scale_and_bias(y50[:49], f50[:49], np.ones(49, bool), 1)
    assert few.n_used == 49 and np.isnan([few.scale_factor, few.bias_m_s2,
                                          few.residual_rms_m_s2, few.slope_se]).all()


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_scale_fit_standard_error_and_noise_are_the_spread_over_flights(rho):
    """The slope's standard error is the spread of k over 300 seeded repeats of the fit,
    with white residuals and with AR(1) residuals of lag-1 correlation 0.8 (the effective
    sample size); the residual RMS is the noise's σ. Measured: se/spread 0.954 (white),
    0.959 (AR 0.8); residual RMS within 0.5 %."""
    n, sigma = 3000, 0.05
    f = 40 + 8 * np.sin(np.linspace(0, 90, n))
    ks, ses, rms = [], [], []
    for seed in range(300):
        rng = np.random.default_rng([seed, 7])
        w = rng.normal(0, sigma * np.sqrt(1 - rho**2), n)
        e = signal.lfilter([1.0], [1.0, -rho], w)  # AR(1), stationary σ
        e[0] = rng.normal(0, sigma)
        est = fit_scale_and_bias(1.1 * f + 0.2 + e, f, np.ones(n, bool), decimate=1)
        ks.append(est.scale_factor)
        ses.append(est.slope_se)
        rms.append(est.residual_rms_m_s2)
    ratio = np.mean(ses) / np.std(ks)
    assert 0.9 < ratio < 1.02, ratio
    assert np.mean(rms) == pytest.approx(sigma, rel=0.01)


# --------------------------------------------------------------------------- end to end


#: worst blade measured on this flight (docs/accuracy.md has the 120-s figures): deg for
#: the angles, rad/s for the rates, % of the truth's RMS for the accelerations; the bounds
#: are 1.25 times these
MEASURED = {"beta": 0.00130, "zeta": 0.00101, "theta": 0.00109, "beta_dot": 0.00163,
            "zeta_dot": 0.00068, "beta_ddot": 0.95, "zeta_ddot": 1.72}


@pytest.mark.slow
def test_accuracy_against_truth(maneuver, reduced):
    """On the manoeuvre (edges of 1 s excluded), every blade within 1.25 times the worst
    blade measured (well inside docs/accuracy.md's targets); scale factors within 0.1 %
    (measured 0.061 %)."""
    sim, _ = maneuver
    truth = sim.truth
    T = reduced.column("t_ns")
    tt = truth["t_ns"].to_numpy()
    sl = slice(1000, -1000)

    def err(col):
        est, tru = reduced.column(col), np.interp(T, tt, truth[col].to_numpy())
        return np.sqrt(np.mean((est[sl] - tru[sl]) ** 2)), np.sqrt(np.mean(tru[sl] ** 2))

    for k in range(1, 5):
        for name, bound in MEASURED.items():
            e, rms = err(f"{name}_{k}")
            got = e * DEG if name in ("beta", "zeta", "theta") else (
                100 * e / rms if name.endswith("ddot") else e)
            assert got <= 1.25 * bound, (k, name, got)
        true_sf = sim.truth_summary()["accelerometers"][str(k)]
        for c in ("f1", "f2", "l1", "l2"):
            assert reduced.accel_errors[k][c].scale_factor == pytest.approx(
                true_sf[c]["scale_factor"], rel=0.001), (k, c)
    # the 30 % sensor is found
    worst = max(reduced.accel_errors[k][c].scale_factor for k in range(1, 5)
                for c in ("f1", "f2", "l1", "l2"))
    assert worst == pytest.approx(1.30, abs=0.01)
    # no lag offline: the smoothed flap against the truth
    d = delay_ms(np.interp(T, tt, truth["beta_1"].to_numpy()), reduced.column("beta_1"), 1e-3)
    assert abs(d) <= 1.0
    # the causal filter, as the flight-control system would see it, lags like the paper's
    assert 45.0 <= reduced.causal_delay_ms <= 60.0


@pytest.mark.slow
def test_chunking_does_not_change_the_result(maneuver, reduced):
    """Chunks of 15 s and one chunk of the whole flight: the margins make them agree. The
    laser angles, linear between the grid rows, are the same to rounding: an output row
    past a core's last grid row is interpolated towards the next chunk's first (it was
    held at the last one, 1e-3 rad off at the boundaries of this manoeuvre)."""
    whole = reduce_flight(maneuver[1], CFG, CAL, ReduceOptions(chunk_s=1000.0))
    assert len(whole.chunks) == 1 and len(reduced.chunks) > 2
    for col, tol in (("beta_3", 1e-9), ("zeta_3", 1e-9), ("beta_ddot_3", 1e-5),
                     ("theta_3", 1e-12), ("laser_beta_3", 1e-12), ("laser_zeta_1", 1e-12)):
        np.testing.assert_allclose(reduced.column(col), whole.column(col), rtol=0, atol=tol)
    for c in ("f1", "l2"):
        assert reduced.accel_errors[1][c].scale_factor == pytest.approx(
            whole.accel_errors[1][c].scale_factor, rel=1e-6)


@pytest.mark.slow
def test_worker_processes_do_not_change_the_result(maneuver, reduced):
    """Stages run in forked processes (core/processes.py) or inline: bit-identical results."""
    inline = reduce_flight(maneuver[1], CFG, CAL, ReduceOptions(chunk_s=15.0, workers=1))
    two = reduce_flight(maneuver[1], CFG, CAL, ReduceOptions(chunk_s=15.0, workers=2))
    for col in ("beta_1", "zeta_4", "theta_2", "beta_ddot_3", "beta_0", "t_ns"):
        np.testing.assert_array_equal(two.column(col), inline.column(col))
    assert two.faults == inline.faults
    assert two.figure4.delay_ms == inline.figure4.delay_ms
    from rascal_reduce.products.summary import noise_doc
    assert noise_doc(two) == noise_doc(inline)
    assert (two.accel_errors[2]["f1"].scale_factor == inline.accel_errors[2]["f1"].scale_factor)


def test_alignment_never_extrapolates_into_invalid_samples():
    from rascal_reduce.estimation.align import interp_gapped
    t_src = np.arange(0, 100, 10, dtype=np.int64)  # 10 ns period
    v = np.where((t_src >= 30) & (t_src <= 50), np.nan, t_src * 2.0)
    t_dst = np.arange(0, 91, 1, dtype=np.int64)
    whole = interp_gapped(t_src, v, t_dst, 30.0)
    assert np.isnan(whole[(t_dst > 20) & (t_dst < 60)]).all()
    np.testing.assert_allclose(whole[t_dst <= 20], 2.0 * t_dst[t_dst <= 20])
    # windows that begin or end inside the invalid stretch: the same targets as the whole
    for rows in (slice(4, None), slice(None, 5), slice(3, 6)):
        part = interp_gapped(t_src[rows], v[rows], t_dst, 30.0)
        inside = (t_dst >= t_src[rows][0]) & (t_dst <= t_src[rows][-1])
        np.testing.assert_array_equal(part[inside], whole[inside])
    # a valid end still extends by half the gap
    assert np.isfinite(interp_gapped(t_src[:3], v[:3], np.array([25], np.int64), 30.0)).all()


def test_filtfilt_is_scipys_sosfiltfilt():
    from scipy import signal

    from rascal_reduce.estimation.prefilter import filtfilt
    rng = np.random.default_rng(5)
    for fs, order, fc in ((1000.0, 8, 10.8), (500.0, 4, 30.0), (100.0, 6, 12.0)):
        pf = design("offline", fs, order, fc)
        for shape in ((4000,), (4000, 3), (200, 2)):
            x = rng.normal(size=shape)
            np.testing.assert_array_equal(filtfilt(pf, x), signal.sosfiltfilt(pf.sos, x, axis=0))


@pytest.mark.slow
def test_tpp_is_the_multiblade_transform_of_the_blades(reduced):
    from rascal_reduce.physics.mbc import blades_from_tpp

    psi = reduced.column("psi_rad")
    psi_k = np.column_stack([psi + (k - 1) * np.pi / 2 for k in range(1, 5)])
    coef = np.column_stack([reduced.column(f"beta_{s}") for s in ("0", "1c", "1s", "d")])
    back = blades_from_tpp(coef, psi_k)
    for k in range(1, 5):
        np.testing.assert_allclose(back[:, k - 1], reduced.column(f"beta_{k}"), atol=1e-12)
    assert set(np.unique(reduced.column("blades_used"))) == {15}


@pytest.mark.slow
def test_summary_facts(reduced, maneuver):
    from rascal_reduce.products.summary import input_facts, noise_doc

    facts = input_facts(reduced, maneuver[1])
    assert facts["duration_s"] == pytest.approx(40.0, abs=0.01)
    assert facts["rates_hz"]["/blade/1/laser"] == pytest.approx(500.0, rel=1e-3)
    q = reduced.noise.process_jerk_psd
    assert q["flap"] > q["lag"] > 0
    json.dumps(noise_doc(reduced))  # JSON-able


def test_a_long_blind_stretch_is_a_break_not_a_bridge():
    """No measurement for 2 s: NaN there, and no divergence leaks into either side."""
    dt = 1e-3
    beta, z, R = _one_per_rev_block(4, 6000, dt)
    z[2000:4000] = np.nan
    F, Q = kalman.jerk_model(dt, 480.0)

    def init(zz):
        return np.array([zz[0, 2], 0.0, zz[0, 1]])

    fr = kalman.run_filter(F, Q, H3, R, z, init(z), max_blind=20, reinit=init)
    sm = kalman.rts_smooth(F, Q, H3, R, fr)
    assert np.isnan(sm.x[2000:4000]).all()
    err = np.abs(sm.x[:, 0] - beta)
    assert np.nanmax(err[200:2000]) < 5e-4 and np.nanmax(err[4200:]) < 5e-4


def test_refined_prior_replaces_only_the_rows_outside_the_grid() -> None:
    """est. 4.6: the estimates' β, β̇, β̈, ζ, ζ̇, ζ̈ replace the prior motion where the
    lasers are not inside the grid and the estimate exists; θ, Ω and ψ stay; inside the
    grid the lasers' own motion stays."""
    from rascal_reduce.estimation.chunks import refined_prior
    from rascal_reduce.physics.accel_model import BladeMotion

    rng = np.random.default_rng(46)
    n = 6
    prior = BladeMotion(*(rng.normal(size=n) for _ in range(10)))
    est = {a: (rng.normal(size=(n, 3)), np.ones((n, 3))) for a in ("flap", "lag")}
    est["lag"][0][4, 1] = np.nan  # a break: the prior stays there
    grid = np.array([True, True, False, False, False, True])
    got = refined_prior(prior, grid, est)
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        for j, suffix in enumerate(("", "_dot", "_ddot")):
            new, old = getattr(got, name + suffix), getattr(prior, name + suffix)
            x = est[axis][0][:, j]
            want = np.where(~grid & np.isfinite(x), x, old)
            np.testing.assert_array_equal(new, want)
    assert got.zeta_dot[4] == prior.zeta_dot[4]
    for f in ("theta", "omega", "omega_dot", "psi_k"):
        np.testing.assert_array_equal(getattr(got, f), getattr(prior, f))
