"""Accelerometers at their own stations (ICD section 5; physics.md eq. 2.14, est. 4.1–4.3).

Oracles: the exact kinematics (a rigid blade's specific force at any four stations, from
accel_model) solved back to the truth it came from; the noise covariance by Monte Carlo;
the simulator's truth for a flight with separate flap and lag stations and a per-blade
override; and the configuration's refusal of the one layout that is not observable.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from rascal_reduce.core.errors import ConfigError, InputError
from rascal_reduce.core.resources import calibrations_dir
from rascal_reduce.estimation import prefilter
from rascal_reduce.estimation.measurements import (
    CHANNELS,
    derotated,
    flip_effects,
    hub_noise,
    pseudo_measurements,
    pseudo_noise,
    reading_transform,
)
from rascal_reduce.physics.accel_model import BladeMotion, specific_force_exact
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.score import score_folder
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

CFG = load_config(shipped_config_path())
E = CFG.rotor.hinge_offset_m
SEPARATE = calibrations_dir() / "rascal-uh60-separate-stations.toml"
LAYOUTS = [(0.75, 1.05, 0.75, 1.05), (0.70, 1.00, 0.72, 1.02), (0.60, 0.95, 1.10, 1.40),
           (1.20, 1.50, 0.50, 0.62)]


def _geo(radii):
    return replace(CFG.accel_for(1), **dict(zip(("r_f1_m", "r_f2_m", "r_l1_m", "r_l2_m"),
                                                radii, strict=True)))


def _motion(seed: int, n: int = 4000) -> tuple[BladeMotion, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    W = 27.0 + 0.4 * np.sin(0.9 * t)
    m = BladeMotion(beta=0.06 + 0.03 * np.cos(W * t), beta_dot=-0.8 * np.sin(W * t),
                    beta_ddot=-21.0 * np.cos(W * t), zeta=0.02 + 0.01 * np.sin(W * t),
                    zeta_dot=0.27 * np.cos(W * t), zeta_ddot=-7.3 * np.sin(W * t),
                    theta=0.2 + 0.1 * np.sin(W * t + 0.4), omega=W,
                    omega_dot=0.36 * np.cos(0.9 * t), psi_k=W * t)
    h = np.column_stack([rng.normal(0, 0.5, n), rng.normal(0, 0.5, n), 9.8 + rng.normal(0, 1, n)])
    return m, h


@pytest.mark.parametrize("radii", LAYOUTS)
def test_the_solve_returns_the_motion_that_made_the_readings(radii):
    """Exact readings at four stations, and the prior equal to the truth: the span fits,
    the de-rotation and the solve give back (β, β̈, ζ, ζ̈) to rounding, whatever the
    stations (est. 4.1–4.2). A prior off by 1e-3 rad leaves only a second-order error."""
    geo = _geo(radii)
    m, h = _motion(1)
    r = {"f1": geo.r_f1_m, "f2": geo.r_f2_m, "l1": geo.r_l1_m, "l2": geo.r_l2_m}
    a = {c: specific_force_exact(m, r[c], E, h, "flap" if c[0] == "f" else "lag")
         for c in CHANNELS}
    PQ = derotated(a, m, geo, E, h)
    W2 = m.omega**2
    # β = P⁰/(eΩ²), β̈ = P¹ − P⁰/e, ζ = Q⁰/(eΩ²), ζ̈ = Q¹                        (est. 4.2)
    got = np.column_stack([PQ[:, 0] / (E * W2), PQ[:, 1] - PQ[:, 0] / E,
                           PQ[:, 2] / (E * W2), PQ[:, 3]])
    want = np.column_stack([m.beta, m.beta_ddot, m.zeta, m.zeta_ddot])
    for j, tol in enumerate((1e-12, 1e-9, 1e-12, 1e-9)):  # rad, rad/s²
        np.testing.assert_allclose(got[:, j], want[:, j], rtol=0, atol=tol)
    # the prior's (β, ζ) enter only the known input's products (Coriolis 2Ωρβ̇, the hub
    # force's −h_x): 1e-3 rad off costs 1e-5 rad, a hundredth (est. 4.0)
    off = replace(m, beta=m.beta + 1e-3, zeta=m.zeta - 1e-3)
    PQ = derotated(a, off, geo, E, h)
    assert np.max(np.abs(PQ[:, 0] / (E * W2) - m.beta)) < 1.5e-5
    # θ is the de-rotation's own: 1e-3 rad off turns the lag plane's reading at the hinge,
    # Q⁰ (eΩ²ζ, the hub's and Euler's terms), into P⁰, first order: −δθ·Q⁰/(eΩ²)
    from rascal_reduce.physics.accel_model import derotated_projections

    PQ = derotated(a, replace(m, theta=m.theta + 1e-3), geo, E, h)
    err = PQ[:, 0] / (E * W2) - m.beta
    q0 = derotated_projections(m, E, h).lag0
    np.testing.assert_allclose(err, -1e-3 * q0 / (E * W2), rtol=0.01, atol=2e-7)


@pytest.mark.parametrize("radii", LAYOUTS)
def test_a_channel_read_the_other_way_moves_the_solve_by_its_flip_effect(radii):
    """The reversal test's hypotheses (est. 13.5): the solve's (β, ζ) of the readings
    with one channel's sign turned, less those as read, are that channel's
    :func:`flip_effects` row, to rounding, at any stations, θ and Ω (the readings being
    any values: the solve is affine in them)."""
    geo = _geo(radii)
    m, h = _motion(3, 500)
    rng = np.random.default_rng(13)
    a = {c: rng.normal(0, 30, 500) for c in CHANNELS}
    W2 = m.omega**2

    def solve(x):
        PQ = derotated(x, m, geo, E, h)
        return np.column_stack([PQ[:, 0] / (E * W2), PQ[:, 1] - PQ[:, 0] / E,
                                PQ[:, 2] / (E * W2), PQ[:, 3]])

    eff = flip_effects(np.column_stack([a[c] for c in CHANNELS]), m.theta, W2, geo, E)
    as_read = solve(a)
    for j, c in enumerate(CHANNELS):
        turned = solve({**a, c: -a[c]})
        np.testing.assert_allclose((turned - as_read)[:, [0, 2]], eff[:, j], rtol=1e-9,
                                   atol=1e-12)


@pytest.mark.parametrize("radii", LAYOUTS)
def test_pseudo_noise_is_the_transform_of_the_sensor_noise(radii):
    """R of est. 4.3 against Monte Carlo: white noise of four different σ through the
    readings-to-states transform (span fits, de-rotation by θ, solve)."""
    geo = _geo(radii)
    nv = {"f1": 0.002, "f2": 0.003, "l1": 0.0025, "l2": 0.004}
    theta, w2 = 0.25, 27.0**2
    R_flap, R_lag = pseudo_noise(geo, E, theta, w2, nv)
    rng = np.random.default_rng(7)
    v = rng.normal(size=(200_000, 4)) * np.sqrt([nv[c] for c in CHANNELS])
    s = v @ reading_transform(geo, E, theta, w2).T
    C = np.cov(s.T)
    np.testing.assert_allclose(R_flap, C[:2, :2], rtol=0.02)
    np.testing.assert_allclose(R_lag, C[2:, 2:], rtol=0.02)


@pytest.mark.parametrize("radii", LAYOUTS[1:3])
def test_hub_force_noise_enters_the_intercepts_only(radii):
    """R's hub-force term (est. 4.3a) against Monte Carlo through the real path: exact
    readings, and the known input made with a noisy hub force (σ 0.05, 0.06, 0.08 m/s²
    on x, y, z). The intercepts take the noise, the slopes none: β̈ = P¹ − P⁰/e takes
    σ_z/e, ζ̈ = Q¹ nothing."""
    geo = _geo(radii)
    m, h = _motion(3)
    m = replace(m, omega=np.full_like(m.beta, 27.0), omega_dot=np.zeros_like(m.beta))
    r = {"f1": geo.r_f1_m, "f2": geo.r_f2_m, "l1": geo.r_l1_m, "l2": geo.r_l2_m}
    a = {c: specific_force_exact(m, r[c], E, h, "flap" if c[0] == "f" else "lag")
         for c in CHANNELS}
    sig = np.array([0.05, 0.06, 0.08])
    w2 = 27.0**2
    rng = np.random.default_rng(11)
    errs = []
    for _ in range(40):
        PQ = derotated(a, m, geo, E, h + rng.normal(size=h.shape) * sig)
        errs.append(np.column_stack([PQ[:, 0] / (E * w2) - m.beta,
                                     PQ[:, 1] - PQ[:, 0] / E - m.beta_ddot,
                                     PQ[:, 2] / (E * w2) - m.zeta, PQ[:, 3] - m.zeta_ddot]))
    C = np.cov(np.concatenate(errs).T)
    R_flap, R_lag = hub_noise(E, w2, tuple(sig**2))
    np.testing.assert_allclose(C[:2, :2], R_flap, rtol=0.03)
    assert abs(C[2, 2] / R_lag[0, 0] - 1) < 0.03
    assert C[3, 3] < 1e-20 and R_lag[1, 1] == 0.0  # the slope sees no hub force


def test_two_sensors_at_one_station_are_refused_with_the_reason():
    text = SEPARATE.read_text().replace("r_l2_m = 1.12", "r_l2_m = 0.82")
    import tomllib

    from rascal_reduce.physics.config import parse_config
    with pytest.raises(ConfigError, match="cannot tell the angle from its acceleration"):
        parse_config(tomllib.loads(text), source="x.toml")
    from rascal_reduce.estimation.measurements import station_fit

    with pytest.raises(InputError, match="same radius"):
        station_fit(0.8, 0.8, E)


@pytest.mark.slow
def test_separate_stations_flight_is_reduced_to_the_truth(tmp_path: Path, cli_reduce):
    """The shipped second configuration: flap pair at 0.70/1.00 m, lag pair at 0.82/1.12 m,
    blade 3's outboard lag sensor at 1.08 m. Simulated with timing scatter, reduced from
    the CLI, scored by the acceptance rules (sim/score.py). Measured (worst blade): β
    0.0015°, ζ 0.0014°, θ 0.0015°, β̈ 0.87 %, ζ̈ 1.41 %, scale factors within 0.05 %; the
    bounds are about 1.25 times these."""
    cfg = load_config(SEPARATE)
    assert cfg.accel_for(3).r_l2_m == 1.08 and cfg.accel_for(2).r_l2_m == 1.12
    sim = simulate_flight(cfg, SimulationOptions(duration_s=30.0, seed=6, scenario="maneuver"))
    d = write_simulation(tmp_path / "sim", sim, cfg)
    out = cli_reduce(d, d / "aircraft.toml", tmp_path)
    s = score_folder(out, d, 4)
    for k, res in s.blades.items():
        assert res["beta"] < 0.0019 and res["zeta"] < 0.0017 and res["theta"] < 0.0019, k
        assert res["beta_ddot"] < 1.1 and res["zeta_ddot"] < 1.8, k
    for k, chans in s.scale_factor_error.items():
        for c, e in chans.items():
            assert abs(e) < 0.00065, (k, c)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["faults"] == []
    assert not any(w.startswith("ConfigurationMismatchWarning") for w in doc["warnings"])
    assert pd.read_parquet(out / "blades.parquet")["t_ns"].is_monotonic_increasing
    # reduced with the other shipped configuration (issue 26: exit 0, silent, blade 1's l1
    # scale factor 1.054 against 0.998): the flight's metadata records its own, and the
    # warning names each station that differs
    (tmp_path / "other").mkdir()
    other = cli_reduce(d, shipped_config_path(), tmp_path / "other")
    [w] = [w for w in json.loads((other / "summary.json").read_text())["warnings"]
           if w.startswith("ConfigurationMismatchWarning")]
    for diff in ("accelerometers.r_f1_m: 0.7 vs 0.75", "accelerometers.r_l1_m: 0.82 vs 0.75",
                 "accelerometers.r_l2_m: 1.12 vs 1.05",
                 "blade.3.accelerometers.r_l2_m: 1.08 vs 1.05"):
        assert diff in w, w


def test_a_flap_mode_is_not_turned_into_the_lag_by_a_cyclic_pitch():
    """est. 4.1b. A flap mode at 2.8/rev in the flap sensors' own axes, and θ with a cyclic
    part θ₁: de-rotating the readings as they are turns ``sin θ · a_F`` into the lag,
    a sideband at 1.8/rev of amplitude ``θ₁/2`` times the mode's slope along the span
    (closed form, first order), inside the prefilter's band. With the cross-axis terms
    from the readings in band, only the mode's leak through the prefilter is turned:
    the sideband falls by the prefilter's gain at 2.8/rev (closed form)."""
    n, W = 20_000, 27.0
    t = np.arange(n) * 1e-3
    psi = W * t
    th1 = 0.08
    m = BladeMotion(beta=0.06 + 0.03 * np.cos(psi), beta_dot=-0.03 * W * np.sin(psi),
                    beta_ddot=-0.03 * W * W * np.cos(psi), zeta=0.01 * np.sin(psi),
                    zeta_dot=0.01 * W * np.cos(psi), zeta_ddot=-0.01 * W * W * np.sin(psi),
                    theta=0.2 + th1 * np.cos(psi), omega=np.full(n, W),
                    omega_dot=np.zeros(n), psi_k=psi)
    h = np.broadcast_to(np.array([0.0, 0.0, 9.80665]), (n, 3))
    geo = _geo((0.70, 1.00, 0.72, 1.02))
    slope = 0.9  # the mode's reading per metre of span, m/s² per m
    mode = np.sin(2.8 * psi + 0.3)
    a = {c: specific_force_exact(m, getattr(geo, f"r_{c}_m"), E, h,
                                 "flap" if c[0] == "f" else "lag") for c in CHANNELS}
    for c in ("f1", "f2"):
        a[c] = a[c] + slope * (getattr(geo, f"r_{c}_m") - E) * mode
    pf = prefilter.design("offline", 1000.0, 16, 2.5 * W / (2 * np.pi))
    mid = slice(n // 4, 3 * n // 4)
    basis = np.column_stack([np.sin(1.8 * psi), np.cos(1.8 * psi)])[mid]

    def sideband(PQ: np.ndarray) -> tuple[float, float]:
        err = prefilter.apply(pf, PQ[:, 3])[mid] - m.zeta_ddot[mid]  # ζ̈ = Q¹ (est. 4.2)
        c = np.linalg.lstsq(basis, err, rcond=None)[0]
        return float(np.hypot(*c)), float(np.sqrt(np.mean((err - basis @ c) ** 2)))

    turned, rest = sideband(derotated(a, m, geo, E, h))
    assert turned == pytest.approx(th1 / 2 * slope, rel=0.03)
    kept, rest_b = sideband(derotated(a, m, geo, E, h, pf))
    # what is left is the mode's leak through the prefilter: its zero-phase gain |H|² at
    # 2.8/rev (0.027), before the turn (measured 0.0009 of 0.035)
    gain = np.abs(signal.sosfreqz(pf.sos, worN=[2.8 * W / (2 * np.pi)], fs=1000.0)[1][0]) ** 2
    assert kept == pytest.approx(gain * turned, rel=0.1)
    assert rest_b < 0.1 * rest  # the direct sin θ₀ leak at 2.8/rev goes too (8e-5, 3.3e-3)


def test_a_gap_in_the_accelerometers_costs_a_few_main_lobes_not_a_settling_length():
    """est. 3.0b. The pseudo-measurements are the prefiltered prior's plus the
    prefiltered residual from it, and only the residual has the gap: NaN within
    ``residual_samples`` of a 1-s dropout (67 ms at 1 kHz, against the settling length's
    1.47 s), and next to it the same as without the dropout to a fraction of their
    noise (measured 0.17 of ζ̈'s, 0.09 of β̈'s, RMS over the 0.5 s each side)."""
    n, W = 20_000, 27.0
    m, h = _motion(4, n)
    geo = _geo((0.70, 1.00, 0.72, 1.02))
    rng = np.random.default_rng(4)
    a = {c: specific_force_exact(m, getattr(geo, f"r_{c}_m"), E, h,
                                 "flap" if c[0] == "f" else "lag") + rng.normal(0, 0.05, n)
         for c in CHANNELS}
    pf = prefilter.design("offline", 1000.0, 16, 2.5 * W / (2 * np.pi))
    whole = pseudo_measurements(derotated(a, m, geo, E, h, pf), m, geo, E, pf)
    gap = slice(10_000, 11_000)
    cut = {c: v.copy() for c, v in a.items()}
    for v in cut.values():
        v[gap] = np.nan
    holed = pseudo_measurements(derotated(cut, m, geo, E, h, pf), m, geo, E, pf)
    r = pf.residual_samples
    assert r < 0.1 * pf.settle_samples
    lost = ~np.isfinite(holed.z_lag[:, 1])
    lost_rows = np.flatnonzero(lost)
    assert lost_rows.min() == gap.start - r and lost_rows.max() == gap.stop - 1 + r
    near = np.r_[gap.start - r - 500:gap.start - r, gap.stop + r:gap.stop + r + 500]
    for z_w, z_h, name in ((whole.z_lag, holed.z_lag, "zeta"),
                           (whole.z_flap, holed.z_flap, "beta")):
        noise = np.std(z_w[2000:8000, 1] - getattr(m, f"{name}_ddot")[2000:8000])
        d = np.sqrt(np.mean((z_h[near, 1] - z_w[near, 1]) ** 2))
        assert d < {"zeta": 0.22, "beta": 0.12}[name] * noise, (name, d, noise)
