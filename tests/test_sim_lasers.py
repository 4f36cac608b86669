"""Laser geometry (sim/lasers.py) and hangar rig (sim/hangar.py).

Oracles: an independent per-point ray/plane implementation, closed-form sign checks at
zero angles, central differences for the Jacobian, Newton round trips, the noise model's
own statistics, and plain numpy least-squares fits for the calibration difficulty that
docs/lasers.md section 4 reports.
"""

from __future__ import annotations

import itertools
import math
import os

import numpy as np
import pandas as pd
import pytest

from rascal_reduce.core.errors import CalibrationError, InputError
from rascal_reduce.sim import hangar as H
from rascal_reduce.sim import lasers as L

NOMINAL = L.nominal_laser_geometry()
BLADES = {k: L.rascal_laser_geometry(k, seed=0) for k in range(1, 5)}
ALL_GEOMS = [NOMINAL, *BLADES.values(), *(L.rascal_laser_geometry(k, seed=3) for k in (1, 2))]
FE, HE = L.FLIGHT_ENVELOPE, L.HANGAR_ENVELOPE


def _dense_grid(env: L.AngleEnvelope, n: int = 17) -> np.ndarray:
    axes = [np.linspace(env.lower[j], env.upper[j], n) for j in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


# ---------------------------------------------------------------- independent reference
def _rodrigues(v: list[float], axis: list[float], a: float) -> list[float]:
    """Rotate v about the unit axis by a (right hand), written out component-wise."""
    c, s = math.cos(a), math.sin(a)
    kx, ky, kz = axis
    vx, vy, vz = v
    kv = kx * vx + ky * vy + kz * vz
    cx, cy, cz = ky * vz - kz * vy, kz * vx - kx * vz, kx * vy - ky * vx
    return [vx * c + cx * s + kx * kv * (1 - c), vy * c + cy * s + ky * kv * (1 - c),
            vz * c + cz * s + kz * kv * (1 - c)]


def _reference_distance(geom: L.LaserGeometry, beta: float, zeta: float, theta: float
                        ) -> tuple[list[float], list[list[float]]]:
    """Per-point d_i by rotating the blade's own axes in turn (ICD section 1, in words).

    1. lag zeta about -z, 2. flap beta about the lagged frame's -y, 3. feathering theta
    about the new span axis +x. The axes after step 3 are x_B, y_B, z_B in R axes.
    Returns the distances and the hit points (R axes).
    """
    axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    axes = [_rodrigues(a, [0.0, 0.0, -1.0], zeta) for a in axes]
    y1 = axes[1]
    axes = [_rodrigues(a, [-y1[0], -y1[1], -y1[2]], beta) for a in axes]
    x2 = axes[0]
    xb, yb, zb = [_rodrigues(a, x2, theta) for a in axes]

    def to_r(b: np.ndarray) -> list[float]:
        return [xb[j] * b[0] + yb[j] * b[1] + zb[j] * b[2] for j in range(3)]

    d, hits = [], []
    for i in range(3):
        q = to_r(geom.target_points_m[i])
        n = to_r(geom.target_normals[i])
        p0 = [geom.hinge_offset_m + q[0], q[1], q[2]]  # a point of the plane
        o, u = geom.origins_m[i], geom.directions[i]
        num = sum(n[j] * (p0[j] - o[j]) for j in range(3))
        den = sum(n[j] * u[j] for j in range(3))
        d.append(num / den)
        hits.append([o[j] + d[-1] * u[j] for j in range(3)])
    return d, hits


def test_distances_match_independent_per_point_implementation():
    rng = np.random.default_rng(11)
    pts = rng.uniform(HE.lower, HE.upper, (25, 3))
    for geom in (NOMINAL, BLADES[3]):
        got = L.laser_distances(geom, pts[:, 0], pts[:, 1], pts[:, 2])
        assert got.shape == (25, 3)
        for k, (b, z, t) in enumerate(pts):
            ref, hits = _reference_distance(geom, b, z, t)
            np.testing.assert_allclose(got[k], ref, rtol=0, atol=1e-12)
            # the hit point lies on the target plane (the plane's own equation, in B axes)
            R_B = L.blade_rotation(b, z, t)
            for i in range(3):
                p_B = R_B.T @ (np.asarray(hits[i]) - geom.hinge_m)
                gap = geom.target_normals[i] @ (p_B - geom.target_points_m[i])
                assert abs(gap) < 1e-13


def test_broadcasting_shapes():
    d0 = L.laser_distances(NOMINAL, 0.0, 0.0, 0.0)
    assert d0.shape == (3,)
    b = np.linspace(0.0, 0.1, 6).reshape(2, 3)
    d = L.laser_distances(NOMINAL, b, 0.01, 0.2)
    J = L.distance_jacobian(NOMINAL, b, 0.01, 0.2)
    assert d.shape == (2, 3, 3) and J.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(d[1, 2], L.laser_distances(NOMINAL, b[1, 2], 0.01, 0.2),
                               rtol=0, atol=1e-15)
    sol = L.invert_distances(NOMINAL, d)
    assert sol.beta_rad.shape == (2, 3)
    np.testing.assert_allclose(sol.beta_rad, b, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- signs at zero angles
def test_zero_angle_geometry_and_signs():
    g = NOMINAL
    d0 = L.laser_distances(g, 0.0, 0.0, 0.0)
    # At zero angles R_B = I and, by construction (docs/lasers.md table 1), beam i hits
    # its target point: o_i + d0_i u_i = h + q_i with d0 = (0.128, 0.141, 0.076) m.
    np.testing.assert_allclose(d0, [0.128, 0.141, 0.076], rtol=0, atol=1e-15)
    np.testing.assert_allclose(g.origins_m + d0[:, None] * g.directions,
                               g.hinge_m + g.target_points_m, rtol=0, atol=1e-15)
    h = 1e-6

    def target(i: int, b: float, z: float, t: float) -> np.ndarray:
        return g.hinge_m + L.blade_rotation(b, z, t) @ g.target_points_m[i]

    # flap, tip up (ICD 1): the span axis and the cuff pad rise; d1 (looking up) grows
    assert L.blade_rotation(h, 0.0, 0.0)[2, 0] > 0
    assert target(0, h, 0, 0)[2] - target(0, 0, 0, 0)[2] == pytest.approx(
        g.target_points_m[0, 0] * h, rel=1e-4)
    # lag, swept back (-y_R): the trailing face comes towards its laser; d2 shrinks
    assert L.blade_rotation(0.0, h, 0.0)[1, 0] < 0
    assert target(1, 0, h, 0)[1] - target(1, 0, 0, 0)[1] == pytest.approx(
        -g.target_points_m[1, 0] * h, rel=1e-4)
    # feathering, leading edge up: the pitch horn (leading side, y_B > 0) rises; d3 grows
    assert L.blade_rotation(0.0, 0.0, h)[2, 1] > 0
    assert g.target_points_m[2, 1] > 0
    assert target(2, 0, 0, h)[2] > target(2, 0, 0, 0)[2]
    J0 = L.distance_jacobian(g, 0.0, 0.0, 0.0)
    assert J0[0, 0] > 0.15 and J0[1, 1] < -0.15 and J0[2, 2] > 0.15
    # the mapping is coupled: every laser feels at least two angles
    assert np.all(np.sum(np.abs(J0) > 0.01, axis=1) >= 2)


# ---------------------------------------------------------------- Jacobian, inversion
def test_analytic_jacobian_matches_central_differences():
    rng = np.random.default_rng(5)
    x = rng.uniform(HE.lower, HE.upper, (200, 3))
    for geom in (NOMINAL, BLADES[2]):
        J = L.distance_jacobian(geom, *x.T)
        step = 1e-6
        for j in range(3):
            e = np.zeros(3)
            e[j] = step
            fd = (L.laser_distances(geom, *(x + e).T) - L.laser_distances(geom, *(x - e).T)) / (
                2 * step)
            np.testing.assert_allclose(J[:, :, j], fd, rtol=0, atol=1e-9)


@pytest.mark.parametrize("geom", ALL_GEOMS)
def test_round_trip_through_newton_inversion(geom):
    rng = np.random.default_rng(23)
    x = np.vstack([rng.uniform(HE.lower, HE.upper, (2000, 3)),
                   np.stack(np.meshgrid(*zip(HE.lower, HE.upper, strict=True), indexing="ij"),
                            -1).reshape(-1, 3)])  # plus the 8 corners
    d = L.laser_distances(geom, *x.T)
    sol = L.invert_distances(geom, d)
    got = np.stack(sol, axis=-1)
    assert np.max(np.abs(got - x)) < 1e-10


def test_inversion_invalid_and_nonconverged_samples():
    d = L.laser_distances(NOMINAL, [0.0, 0.1, 0.05], 0.02, [0.1, 0.3, 0.2])
    d[1, 2] = np.nan
    sol = L.invert_distances(NOMINAL, d)
    assert np.isnan(sol.theta_rad[1]) and np.isnan(sol.beta_rad[1])
    assert sol.beta_rad[0] == pytest.approx(0.0, abs=1e-12)
    with pytest.warns(L.LaserInversionWarning, match="did not converge"):
        sol = L.invert_distances(NOMINAL, d, max_iter=1)
    assert np.all(np.isnan(sol.zeta_rad))
    with pytest.raises(InputError, match=r"shape \(4,\)"):
        L.invert_distances(NOMINAL, np.ones(4))


@pytest.mark.parametrize("geom", ALL_GEOMS)
def test_conditioning_range_and_incidence_over_hangar_envelope(geom):
    x = _dense_grid(HE)
    J = L.distance_jacobian(geom, *x.T)
    cond = np.linalg.cond(J)
    assert cond.max() < L.JACOBIAN_CONDITION_BOUND
    # sensitivities of order 0.1-0.4 m/rad
    diag = np.abs(np.diagonal(J, axis1=-2, axis2=-1))
    assert diag.min() > 0.1 and np.abs(J).max() < 0.4
    d = L.laser_distances(geom, *x.T)
    assert L.LASER_MIN_M < d.min() and d.max() < L.LASER_MAX_M
    assert 0.05 < d.min() and d.max() < 0.20  # the documented margin
    R_B = L.blade_rotation(*x.T)
    n_R = np.einsum("njk,ik->nij", R_B, geom.target_normals)
    cos_inc = -np.sum(n_R * geom.directions, axis=-1)
    assert cos_inc.min() > 0.9  # never grazing (incidence < 26 deg)


# ---------------------------------------------------------------- per-blade mounting
def test_per_blade_mounting_is_deterministic_and_small():
    a = L.rascal_laser_geometry(2, seed=4)
    b = L.rascal_laser_geometry(2, seed=4)
    for name in ("origins_m", "directions", "target_points_m", "target_normals"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.origins_m, L.rascal_laser_geometry(3, seed=4).origins_m)
    assert not np.array_equal(a.origins_m, L.rascal_laser_geometry(2, seed=5).origins_m)
    for g in BLADES.values():
        dp = np.abs(g.origins_m - NOMINAL.origins_m).max()
        dq = np.abs(g.target_points_m - NOMINAL.target_points_m).max()
        assert 0 < dp < 5e-3 and 0 < dq < 5e-3  # < 5 sigma
        for v, v0 in ((g.directions, NOMINAL.directions),
                      (g.target_normals, NOMINAL.target_normals)):
            np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=0, atol=1e-14)
            ang = np.degrees(np.arccos(np.clip(np.sum(v * v0, axis=1), -1, 1)))
            assert np.all(ang < 1.5)
        assert g.hinge_offset_m == L.UH60_HINGE_OFFSET_M
    assert not a.origins_m.flags.writeable


def test_geometry_validation():
    g = NOMINAL
    bad = g.directions.copy()
    bad[0] *= 1.01
    with pytest.raises(CalibrationError, match="unit"):
        L.LaserGeometry(g.origins_m, bad, g.target_points_m, g.target_normals)
    with pytest.raises(CalibrationError, match=r"shape \(2, 3\)"):
        L.LaserGeometry(g.origins_m[:2], g.directions, g.target_points_m, g.target_normals)
    with pytest.raises(InputError, match="blade = 0"):
        L.rascal_laser_geometry(0)
    with pytest.raises(InputError, match="seed = -1"):
        L.rascal_laser_geometry(1, seed=-1)


def test_envelopes():
    assert np.all(HE.lower < FE.lower) and np.all(HE.upper > FE.upper)
    assert FE.contains(0.0, 0.0, 0.2) and not FE.contains(0.0, 0.0, 0.0)
    np.testing.assert_array_equal(FE.contains([0.0, 0.2], 0.0, 0.2), [True, False])


# ---------------------------------------------------------------- hangar rig
COLUMNS = ["blade", "beta_rad", "zeta_rad", "theta_rad", "d1_m", "d2_m", "d3_m"]


def test_hangar_columns_counts_and_reproducibility():
    df = H.hangar_points(BLADES, rng=np.random.default_rng(8))
    assert list(df.columns) == COLUMNS
    assert df["blade"].dtype == np.int64
    assert df.groupby("blade").size().to_dict() == {k: 7 * 5 * 7 + 150 for k in range(1, 5)}
    again = H.hangar_points(BLADES, rng=np.random.default_rng(8))
    pd.testing.assert_frame_equal(df, again)
    other = H.hangar_points(BLADES, rng=np.random.default_rng(9))
    assert not np.allclose(df["d1_m"], other["d1_m"])
    # the grid spans the hangar envelope, which exceeds the flight envelope
    one = df[df["blade"] == 1]
    for j, col in enumerate(("beta_rad", "zeta_rad", "theta_rad")):
        assert one[col].min() == pytest.approx(HE.lower[j], abs=1e-15)
        assert one[col].max() == pytest.approx(HE.upper[j], abs=1e-15)
        assert len(np.unique(one[col].to_numpy()[:245])) == (7, 5, 7)[j]
    small = H.hangar_points({2: BLADES[2]}, rng=np.random.default_rng(1), n_grid=(2, 2, 3),
                            n_random=4)
    assert len(small) == 16 and set(small["blade"]) == {2}


def test_hangar_noise_model_statistics():
    rng = np.random.default_rng(2)
    n = dict(n_grid=(9, 9, 9), n_random=0)
    g = NOMINAL
    # distances only: d - d(set) is the laser noise
    df = H.hangar_points({1: g}, rng=rng, angle_noise_rad=0.0, distance_noise_m=10e-6, **n)
    a = df[["beta_rad", "zeta_rad", "theta_rad"]].to_numpy()
    r = df[["d1_m", "d2_m", "d3_m"]].to_numpy() - L.laser_distances(g, *a.T)
    assert np.std(r) == pytest.approx(10e-6, rel=0.05) and abs(np.mean(r)) < 1e-6
    # fixture only: the exact inverse of the readings is the set angle plus the noise
    df = H.hangar_points({1: g}, rng=rng, angle_noise_rad=H.FIXTURE_ANGLE_NOISE_RAD,
                         distance_noise_m=0.0, **n)
    a = df[["beta_rad", "zeta_rad", "theta_rad"]].to_numpy()
    got = np.stack(L.invert_distances(g, df[["d1_m", "d2_m", "d3_m"]].to_numpy()), -1)
    assert np.std(got - a) == pytest.approx(math.radians(0.003), rel=0.05)


def test_hangar_rejects_bad_input():
    with pytest.raises(InputError, match="at least one blade"):
        H.hangar_points({}, rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="n_grid"):
        H.hangar_points(BLADES, rng=np.random.default_rng(0), n_grid=(7, 1, 7))
    with pytest.raises(InputError, match="distance_noise_m"):
        H.hangar_points(BLADES, rng=np.random.default_rng(0), distance_noise_m=-1.0)
    with pytest.raises(CalibrationError, match="outside the valid window"):
        H.hangar_points(BLADES, rng=np.random.default_rng(0), laser_window_m=(0.03, 0.15))


def test_hangar_csv_round_trip_and_atomic_write(tmp_path):
    df = H.hangar_points(BLADES, rng=np.random.default_rng(3))
    path = tmp_path / "hangar.csv"
    path.write_text("stale\n")
    assert H.write_hangar_csv(df, path) == path
    assert sorted(os.listdir(tmp_path)) == ["hangar.csv"]  # no temp file left behind
    text = path.read_text()
    assert text.splitlines()[0] == ",".join(COLUMNS)
    assert text.splitlines()[1].startswith("1,")
    back = pd.read_csv(path)
    assert list(back.columns) == COLUMNS and back["blade"].dtype == np.int64
    np.testing.assert_array_equal(back["blade"], df["blade"])
    np.testing.assert_allclose(back[COLUMNS[1:]].to_numpy(), df[COLUMNS[1:]].to_numpy(),
                               rtol=0, atol=6e-10)
    with pytest.raises(CalibrationError, match="lacks columns"):
        H.write_hangar_csv(df.drop(columns="d3_m"), tmp_path / "x.csv")
    assert sorted(os.listdir(tmp_path)) == ["hangar.csv"]


# ---------------------------------------------------------------- calibration difficulty
def _monomials(z: np.ndarray, order: int) -> np.ndarray:
    """Full polynomial basis in the columns of z (1, z_i, z_i z_j, ...), shape (n, terms)."""
    cols = [np.ones(len(z))]
    for p in range(1, order + 1):
        for c in itertools.combinations_with_replacement(range(z.shape[1]), p):
            cols.append(np.prod(z[:, list(c)], axis=1))
    return np.stack(cols, axis=1)


def fit_polynomial_rms(fit_d: np.ndarray, fit_a: np.ndarray, test_d: np.ndarray,
                       test_a: np.ndarray, order: int) -> np.ndarray:
    """RMS error, deg, per angle, of a full polynomial of ``order`` in standardised d.

    Least squares per angle on (fit_d, fit_a), evaluated on the held-out (test_d, test_a).
    The standardisation (mean, std of each distance) is the fit set's.
    """
    mu, sd = fit_d.mean(axis=0), fit_d.std(axis=0)
    coef, *_ = np.linalg.lstsq(_monomials((fit_d - mu) / sd, order), fit_a, rcond=None)
    err = _monomials((test_d - mu) / sd, order) @ coef - test_a
    return np.degrees(np.sqrt(np.mean(err**2, axis=0)))


def _split(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    return (df[["d1_m", "d2_m", "d3_m"]].to_numpy(),
            df[["beta_rad", "zeta_rad", "theta_rad"]].to_numpy())


def test_n_terms_of_polynomial_basis():
    z = np.ones((4, 3))
    assert [_monomials(z, p).shape[1] for p in (2, 3, 4)] == [10, 20, 35]


@pytest.mark.parametrize("geom", [NOMINAL, BLADES[1], BLADES[4]])
def test_quadratic_and_cubic_residuals_noise_free(geom):
    # fit on a noise-free hangar run (grid + random over HANGAR_ENVELOPE); test on
    # independent points uniform inside FLIGHT_ENVELOPE. docs/lasers.md table 3.
    fit_d, fit_a = _split(H.hangar_points({1: geom}, rng=np.random.default_rng(1),
                                          angle_noise_rad=0.0, distance_noise_m=0.0))
    test_a = np.random.default_rng(2).uniform(FE.lower, FE.upper, (4000, 3))
    test_d = L.laser_distances(geom, *test_a.T)
    q2 = fit_polynomial_rms(fit_d, fit_a, test_d, test_a, 2)
    q3 = fit_polynomial_rms(fit_d, fit_a, test_d, test_a, 3)
    assert 0.02 <= q2[0] <= 0.05  # beta: the paper's quadratic surface is visibly short
    assert q2[1] <= 0.025 and q2[2] <= 0.025  # zeta, theta
    assert np.all(q3 < 0.005)
    assert q2[0] > 10 * q3[0]


def test_order_3_and_4_reach_noise_floor_on_held_out_hangar_run():
    # fit on one noisy hangar run, test on the flight-envelope points of a second run
    # (its own fixture and laser noise, about 0.004 deg RMS by itself)
    geom = BLADES[3]
    rng = np.random.default_rng(17)
    fit_d, fit_a = _split(H.hangar_points({3: geom}, rng=rng))
    test_d, test_a = _split(H.hangar_points({3: geom}, rng=rng))
    inside = FE.contains(*test_a.T)
    assert inside.sum() > 80
    q = {p: fit_polynomial_rms(fit_d, fit_a, test_d[inside], test_a[inside], p)
         for p in (2, 3, 4)}
    assert np.all(q[3] <= 0.01) and np.all(q[4] <= 0.01)
    assert q[2][0] > 0.03  # the quadratic stays above the noise
