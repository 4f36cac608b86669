"""The real-time mode's pieces (docs/estimation.md §13, issue 27): every sample at the
first row after it with its age, the causal filter against filterpy (its definition row
by row, with each row's phase, is tests/test_stream.py's), causality itself, the error
bands recovered from a known resonance, and the identification schedule."""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.estimation import kalman, stream
from rascal_reduce.estimation import realtime as rt


def test_a_sample_is_held_at_the_first_row_after_it_with_its_age():
    """Rows every 10 ns: a sample at a row's time is that row's (age 0); of two samples
    before one row the newer; one past the last row is dropped; one older than three
    periods at its row is not used."""
    rows = np.array([0, 10, 20, 30, 40], np.int64)
    t = np.array([0, 3, 7, 12, 31, 45], np.int64)
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    v, age = rt.held(t, x, rows, period_ns=5.0)
    np.testing.assert_array_equal(v, [1.0, 3.0, 4.0, np.nan, 5.0])
    np.testing.assert_allclose(age, [0.0, 3e-9, 8e-9, np.nan, 9e-9])
    v, age = rt.held(t, x, rows, period_ns=2.0)  # at most 6 ns old
    np.testing.assert_array_equal(v, [1.0, 3.0, np.nan, np.nan, np.nan])


def _model(bands=()):
    F0, Q0 = kalman.jerk_model(1e-3, 2000.0)
    R = np.array([[3e-7, -2e-4, 0, 0], [-2e-4, 0.35, 0, 0], [0, 0, 8e-8, 0],
                  [0, 0, 0, 1e-5]])
    return rt.AxisModel(F0, Q0, R, bands)


def _measurements(rng, n, dt=1e-3):
    t = np.arange(n) * dt
    beta = 0.05 * np.cos(27 * t) + 0.01 * np.sin(54 * t)
    bdd = -0.05 * 27**2 * np.cos(27 * t) - 0.01 * 54**2 * np.sin(54 * t)
    z = np.column_stack([beta + rng.normal(0, 5e-4, n), bdd + rng.normal(0, 0.6, n),
                         beta + rng.normal(0, 3e-4, n), np.full(n, np.nan)])
    z[rng.random(n) < 0.5, 2] = np.nan  # the lasers at every other row or so
    z[rng.random(n) < 0.02, :2] = np.nan  # a reading lost now and then
    age = np.where(np.isfinite(z[:, 2]), rng.uniform(0, 1e-3, n), np.nan)
    return z, age, beta


def test_the_gain_is_filterpys_converged_gain():
    """Every row with every measurement at age 0: after filterpy's Kalman filter has
    converged, its estimates equal the steady-state filter's to 1e-9."""
    filterpy = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(28)
    m = _model()
    n = 4000
    z, _, _ = _measurements(rng, n)
    z[:, 2] = z[:, 0] + rng.normal(0, 3e-4, n)
    z[:, :3] = np.nan_to_num(z[:, :3], nan=0.0)
    z[:, 3] = np.nan
    got, _ = stream.run(m, 1e-3, z, np.zeros(n), np.zeros(3))
    F, Q, H = rt.augmented(m, 1e-3)
    kf = filterpy.KalmanFilter(dim_x=3, dim_z=3)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H[:3], m.R[:3, :3]
    kf.x, kf.P = np.zeros(3), np.eye(3)
    xs = np.array([(kf.predict(), kf.update(zi), kf.x.copy())[2] for zi in z[:, :3]])
    tail = slice(n // 2, None)
    assert (np.abs(got[tail] - xs[tail]).max(axis=0)
            <= 1e-9 * np.abs(xs[tail]).max(axis=0)).all()


def test_an_estimate_uses_nothing_after_its_row():
    """Causality: the estimates of the first j rows do not change when every measurement
    after row j is replaced (to 1e-12 of their scale)."""
    rng = np.random.default_rng(29)
    m = _model((rt.ErrorBand(12.0, 0.02, 1.0, -3.9e-4),))
    z, age, _ = _measurements(rng, 4000)
    a, _ = stream.run(m, 1e-3, z, age)
    j = 2500
    z2 = z.copy()
    z2[j:] = rng.normal(size=z2[j:].shape) * np.where(np.isfinite(z[j:]), 1.0, np.nan)
    b, _ = stream.run(m, 1e-3, z2, age)
    assert (np.abs(b[:j] - a[:j]).max(axis=0) <= 1e-12 * np.abs(a[:j]).max(axis=0)).all()
    assert not np.allclose(b[j:], a[j:])


def test_the_laser_rows_age_is_taken_out():
    """A motion the jerk model holds exactly (a parabola), read noise-free by a laser
    whose samples are up to 1 ms old at their rows: the estimate at each row is the
    motion at the row's time, not at the sample's (to 1e-7 rad once settled); without
    the age it lags by the slope times the age."""
    n, dt = 4000, 1e-3
    rng = np.random.default_rng(30)
    age = rng.uniform(0, 1e-3, n)
    t = np.arange(n) * dt
    alpha = lambda s: 0.02 + 0.3 * s - 0.1 * s**2  # noqa: E731
    z = np.full((n, 4), np.nan)
    z[:, 2] = alpha(t - age)
    F0, Q0 = kalman.jerk_model(dt, 1e3)
    R = np.full((4, 4), np.inf)
    R[2, 2] = 1e-10
    m = rt.AxisModel(F0, Q0, R)
    x, _ = stream.run(m, dt, z, age)
    settled = slice(n // 2, None)
    # the age rounded to AGE_BIN_S: each reading off by at most half of it, 50 µs, of the
    # slope (|α̇| ≤ 0.5); the estimate, their weighted sum, measured within 1.45 times that
    slope = np.abs(0.3 - 0.2 * t[settled])
    assert (np.abs(x[settled, 0] - alpha(t[settled])) <= 1.6 * slope * rt.AGE_BIN_S / 2
            + 1e-7).all()
    x0, _ = stream.run(m, dt, z, np.zeros(n))  # the age ignored: late by the mean age, 0.5 ms
    assert np.abs(x0[settled, 0] - alpha(t[settled])).mean() > 0.8 * (slope * 5e-4).mean()


def test_error_bands_recover_a_resonance_and_its_ratio():
    """An α̈ error made of a resonance at 12 Hz (damping 0.02, RMS 1 rad/s²) and white
    noise, the α error ``-3.9e-4`` s² times it plus its own noise: the first band is at
    12 Hz (within a bin, 0.25 Hz), with the ratio within 3 % and the RMS within 15 %."""
    fs, n = 1000.0, 60_000
    rng = np.random.default_rng(31)
    F, Q = rt.resonator(1 / fs, 12.0, 0.02, 1.0)
    w = rng.multivariate_normal(np.zeros(2), Q, n)
    eta = np.empty(n)
    s = np.zeros(2)
    for i in range(n):  # the resonator's own recursion: the oracle of its spectrum
        s = F @ s + w[i]
        eta[i] = s[0]
    e2 = eta + rng.normal(0, 0.2, n)
    e1 = -3.9e-4 * eta + rng.normal(0, 2e-5, n)
    bands = rt.error_bands(e1, e2, fs, 27 / (2 * np.pi))
    first = max(bands, key=lambda b: b.rms if b.damping < 0.3 else 0)
    assert abs(first.freq_hz - 12.0) <= 0.25
    assert first.ratio_s2 == pytest.approx(-3.9e-4, rel=0.03)
    assert first.rms == pytest.approx(np.std(eta), rel=0.15)
    assert float(np.std(eta)) == pytest.approx(1.0, rel=0.1)  # the resonator's own RMS


def test_bands_against_an_untrusted_reference_edge_are_the_bands_without_it():
    """A window whose reference has the lasers alone over its first and last 1.5 s (its
    own α̈ σ 200 against 0.1 rad/s², the offline reduction's prefilter margins), there
    erring by 70 rad/s² at 150 Hz: those rows are left out, so the bands are those of
    the trusted rows alone (the same 12-Hz resonance, the same ratio), where with the
    edges the largest narrow band moves to 150 Hz. Interior rows never trusted are
    NaN, not cut."""
    fs, n, edge = 1000.0, 24_000, 1500
    rng = np.random.default_rng(41)
    F, Q = rt.resonator(1 / fs, 12.0, 0.02, 1.0)
    w = rng.multivariate_normal(np.zeros(2), Q, n)
    eta = np.empty(n)
    s = np.zeros(2)
    for i in range(n):
        s = F @ s + w[i]
        eta[i] = s[0]
    e2 = eta + rng.normal(0, 0.2, n)
    e1 = -3.9e-4 * eta + rng.normal(0, 2e-5, n)
    t = np.arange(n) / fs
    bad = np.r_[np.ones(edge, bool), np.zeros(n - 2 * edge, bool), np.ones(edge, bool)]
    e2_bad = np.where(bad, e2 + 70 * np.sqrt(2) * np.sin(2 * np.pi * 150 * t), e2)
    sigma = np.where(bad, 200.0, 0.1)
    sigma[10_000:10_050] = 150.0  # an interior stretch without the accelerometers
    a, b = rt.trusted_reference(e1, e2_bad, sigma)
    assert a.size == b.size == n - 2 * edge
    np.testing.assert_array_equal(np.isnan(b), sigma[edge:-edge] > 100)
    np.testing.assert_array_equal(b[~np.isnan(b)], e2[edge:-edge][sigma[edge:-edge] < 1])
    rev = 27 / (2 * np.pi)
    narrow = lambda bands: max(bands, key=lambda x: x.rms if x.damping < 0.3 else 0)  # noqa: E731
    kept = narrow(rt.error_bands(a, b, fs, rev))
    assert abs(kept.freq_hz - 12.0) <= 0.25
    assert kept.ratio_s2 == pytest.approx(-3.9e-4, rel=0.03)
    assert abs(narrow(rt.error_bands(e1, e2_bad, fs, rev)).freq_hz - 150.0) <= 0.5


def test_sigma_scale_is_the_error_beyond_the_reference_over_sigma():
    """est. 13.3b against its closed form: an estimate erring by N(0, 2²) against a
    reference of σ 1, its own σ claiming 1: √(4 − 1) = √3 (within the sample's spread,
    40 000 rows); the reference's untrusted edge (σ 100 times its median, errors of 50)
    left out; at least 1 (an estimate better than its σ keeps it); 1 without rows to
    tell."""
    rng = np.random.default_rng(133)
    n = 40_000
    err = rng.normal(0.0, 2.0, n)
    ones = np.ones(n)
    assert rt.sigma_scale(err, ones, ones) == pytest.approx(np.sqrt(3.0), rel=0.02)
    edge = err.copy()
    edge[:500], ref = 50.0, ones.copy()
    ref[:500] = 100.0
    assert rt.sigma_scale(edge, ones, ref) == pytest.approx(np.sqrt(3.0), rel=0.02)
    assert rt.sigma_scale(rng.normal(0.0, 0.5, n), ones, 0.1 * ones) == 1.0
    assert rt.sigma_scale(np.full(n, np.nan), ones, ones) == 1.0


def _periodic_motion(rng, q, om, n, dt=1e-3):
    """(α̇, α̈) of the periodic jerk model driven at density ``q`` (est. 13.5c), exactly
    discretised, from a 1/rev of 0.05 rad."""
    F, Q = kalman.periodic_jerk_model(dt, q, om)
    w = rng.multivariate_normal(np.zeros(3), Q, n)
    x = np.empty((n, 3))
    x[0] = [0.02, 0.05 * om, 0.0]
    for i in range(1, n):  # a test's oracle, not a production path
        x[i] = F @ x[i - 1] + w[i]
    return x[:, 1], x[:, 2]


def test_periodic_density_is_the_driving_noise_of_the_models_own_motion():
    """est. 13.3c against its closed form: the motion of the periodic jerk model driven
    at q = 40 (rad/s³)²/Hz (60 s at 1 kHz) gives q back (Welch's mean over 0.05–2.4/rev:
    over 20 seeds 39.4 ± 1.3, so within 10 %); its free motion alone, a constant and a
    1/rev of 0.05 rad, gives none (its central difference's 1/rev, 10⁻⁵ of that q); an
    untrusted edge (a tenth of the rows, α̈ wrong by 1000 rad/s², its σ 1000 times the
    median), or untrusted rows inside the span (every 20th of its second half, the
    differences that reach them left out with them: 57 with them), change nothing beyond
    the spread, nor does a block of 30 % of the rows untrusted inside it (the density
    over the rows left: 27 without that correction); under ``PERIODIC_MIN_S`` of trusted
    rows tell nothing (NaN)."""
    rng = np.random.default_rng(7)
    om, fs, n = 27.0, 1000.0, 60_000
    rev = om / (2 * np.pi)
    ad, add = _periodic_motion(rng, 40.0, om, n)
    ones = np.ones(n)
    assert rt.periodic_density(ad, add, ones, om, fs, rev) == pytest.approx(40.0, rel=0.10)
    t = np.arange(n) / fs
    free = rt.periodic_density(-0.05 * om * np.sin(om * t), -0.05 * om**2 * np.cos(om * t),
                               ones, om, fs, rev)
    assert 0 <= free < 4e-4
    edge, sig = add.copy(), ones.copy()
    edge[: n // 10] += rng.normal(0, 1000.0, n // 10)
    sig[: n // 10] = 1000.0
    assert rt.periodic_density(ad, edge, sig, om, fs, rev) == pytest.approx(40.0, rel=0.10)
    gaps, sig = add.copy(), ones.copy()  # and untrusted rows inside the span, 1 in 20
    gaps[n // 2::20] += 1000.0  # (57 with the differences into them kept)
    sig[n // 2::20] = 1000.0
    assert rt.periodic_density(ad, gaps, sig, om, fs, rev) == pytest.approx(40.0, rel=0.10)
    block, sig = add.copy(), ones.copy()  # a block of 30 % untrusted inside the span
    block[20_000:38_000] += 1000.0  # (27 without the correction for the rows left out)
    sig[20_000:38_000] = 1000.0
    assert rt.periodic_density(ad, block, sig, om, fs, rev) == pytest.approx(40.0, rel=0.10)
    few = int(rt.PERIODIC_MIN_S * fs) - 1
    assert np.isnan(rt.periodic_density(ad[:few], add[:few], ones[:few], om, fs, rev))


def test_an_axis_density_is_the_blades_mean_times_the_margin():
    """``reduce._periodic_densities`` (est. 13.3c) on a window's reduction (read on its rows
    by ``reduce._on_rows``): blades driven at 20 and 60 give each axis their mean, 40,
    times ``PERIODIC_MARGIN`` (within the
    estimates' spread); a blade without a trusted row (its σ NaN) is left out, not
    counted as nothing; an axis no blade tells is NaN (its jerk model kept)."""
    from rascal_reduce.estimation.reduce import _on_rows, _periodic_densities

    rng = np.random.default_rng(11)
    om, fs, n = 27.0, 1000.0, 60_000
    rows = np.arange(n, dtype=np.int64) * 1_000_000
    cols = {"t_ns": rows}
    for k, q in ((1, 20.0), (2, 60.0), (3, 40.0)):
        ad, add = _periodic_motion(rng, q, om, n)
        cols |= {f"beta_dot_{k}": ad, f"beta_ddot_{k}": add,
                 f"beta_ddot_sigma_{k}": np.ones(n) if k < 3 else np.full(n, np.nan)}
        for d in ("dot_", "ddot_", "ddot_sigma_"):
            cols[f"zeta_{d}{k}"] = np.full(n, np.nan)

    class _Window:  # the reduction's columns, as Reduction.column gives them
        def column(self, name: str) -> np.ndarray:
            return cols[name]

    ref = _on_rows(_Window(), rows)  # type: ignore[arg-type]
    got = _periodic_densities(ref, om, fs, om / (2 * np.pi), 3)
    assert got["flap"] == pytest.approx(40.0 * rt.PERIODIC_MARGIN, rel=0.10)
    assert np.isnan(got["lag"])


def test_an_identified_axis_takes_the_periodic_model_where_given_else_the_jerk_models():
    """``realtime.identified``: an axis given a periodic model (est. 13.3c) takes its F, Q
    and density as they are, marked periodic; the other keeps the window's jerk model at
    ``Q_MARGIN`` times its density within ``Q_BOUNDS`` (a density of 20 becomes 10³)."""
    jerk = kalman.jerk_model(1e-3, 20.0)
    per = kalman.periodic_jerk_model(1e-3, 7.5, 27.0)
    R = {"flap": np.eye(4), "lag": 2 * np.eye(4)}
    got = rt.identified({"flap": jerk, "lag": jerk}, R, {}, {"lag": (*per, 7.5)})
    assert got["lag"].periodic and got["lag"].psd == 7.5
    np.testing.assert_array_equal(got["lag"].F0, per[0])
    np.testing.assert_array_equal(got["lag"].Q0, per[1])
    np.testing.assert_array_equal(got["lag"].R, R["lag"])
    assert not got["flap"].periodic
    assert got["flap"].psd == pytest.approx(1e3, rel=1e-9)
    np.testing.assert_allclose(got["flap"].Q0, kalman.jerk_model(1e-3, 1e3)[1], rtol=1e-9)


def test_schedule_grows_then_slides():
    """Windows end 1.5, 3, 6, 12, 24 and 48 s after the start, from it; then every 30 s,
    the last 60 s (est. 13.3); each window's models apply a quarter of its length after
    its end, 0.5 s at least."""
    s = int(1e9)
    h = s // 2
    assert rt.schedule(0, 100 * s) == [(0, 3 * h), (0, 3 * s), (0, 6 * s), (0, 12 * s),
                                       (0, 24 * s), (0, 48 * s), (18 * s, 78 * s)]
    assert rt.schedule(0, 3 * s) == [(0, 3 * h)]
    assert rt.applies_from(0, 3 * h) == 2 * s
    assert rt.applies_from(0, 12 * s) == 15 * s
    assert rt.applies_from(18 * s, 78 * s) == 93 * s


def test_the_periodic_jerk_model_carries_the_1rev_and_is_the_jerk_model_at_rest():
    """est. 13.5c: F carries a + b cos Ωt + c sin Ωt exactly (its free motion); Q is
    q ∫₀ʰ e^{As} g gᵀ e^{Aᵀs} ds (quadrature); at Ω = 0 both are the jerk model's
    closed form (est. 5.2)."""
    from scipy import integrate, linalg

    h, q, om = 1 / 263.0, 1e3, 27.0
    F, Q = kalman.periodic_jerk_model(h, q, om)
    a, b, c, t = 0.2, 0.07, -0.03, 0.31

    def x(t: float) -> np.ndarray:
        s, co = np.sin(om * t), np.cos(om * t)
        return np.array([a + b * co + c * s, om * (c * co - b * s), -om**2 * (b * co + c * s)])

    np.testing.assert_allclose(F @ x(t), x(t + h), rtol=0, atol=1e-14 * np.abs(x(t)).max())
    A = np.array([[0, 1, 0], [0, 0, 1], [0, -om**2, 0]], float)
    g = np.array([0.0, 0.0, 1.0])
    want, _ = integrate.quad_vec(lambda s: q * np.outer(linalg.expm(A * s) @ g,
                                                        linalg.expm(A * s) @ g), 0, h,
                                 epsabs=0, epsrel=1e-13)
    np.testing.assert_allclose(Q, want, rtol=1e-10, atol=0)
    assert np.linalg.eigvalsh(Q).min() > 0
    for got, closed in zip(kalman.periodic_jerk_model(h, q, 0.0), kalman.jerk_model(h, q),
                           strict=True):
        np.testing.assert_allclose(got, closed, rtol=1e-12, atol=0)


def test_a_theta_track_that_predicts_the_1rev_errs_by_half_the_jerk_tracks():
    """θ's laser track alone (est. 13.5c): a swashplate's 1/rev of 5° with its collective
    stepping by 1° at 2 s, read at 263 Hz with a noise of 0.0085° (a2's lasers), each
    sample up to a row before the row it is held at, with its age. At its rows the
    periodic model of ``TRACK_PSD`` errs as the raw samples do (at their own times);
    the plain jerk model of 10^5.5 (every track's before), which follows the 1/rev by
    passing the noise, twice as much (measured: 1.02 and 2.06 times the noise). The
    swashplate's filter after it (13.5b) takes the rest."""
    rng = np.random.default_rng(27)
    dt, om, sigma = 1 / 263.0, 27.0, np.deg2rad(0.0085)
    n = int(6 / dt)
    t_rows = np.arange(n) * dt
    t_s = t_rows - rng.uniform(0, dt, n)  # a scattered sampler, ahead of its row
    truth = lambda t: np.deg2rad(5 * np.cos(om * t + 0.4) + 12 + (t > 2))  # noqa: E731
    z = np.full((n, 4), np.nan)
    z[:, 2] = truth(t_s) + rng.normal(0, sigma, n)
    age = t_rows - t_s
    R = np.full((4, 4), np.inf)
    R[2, 2] = R[3, 3] = sigma**2
    rms = {}
    for name, (F, Q) in (("periodic", kalman.periodic_jerk_model(dt, rt.TRACK_PSD, om)),
                         ("jerk", kalman.jerk_model(dt, 10.0 ** 5.5))):
        xs, _ = stream.run(rt.laser_only(rt.AxisModel(F, Q, R)), dt, z, age,
                           bin_s=rt.TRACK_BIN_S, period_s=dt)
        keep = (t_rows > 1) & ((t_rows < 2) | (t_rows > 2.5))  # settled, past the step
        rms[name] = np.sqrt(np.mean((xs[keep, 0] - truth(t_rows[keep])) ** 2)) / sigma
    assert rms["periodic"] <= 1.02 * 1.1, rms
    assert rms["jerk"] >= 2.06 / 1.1, rms


def test_the_rotor_speed_is_the_encoders_slope_else_the_nominal_assumed():
    """``realtime.rotor_speed``: the least-squares slope of the unwrapped azimuth up to
    the time given (to rounding, on a scattered clock); the nominal, said to be
    assumed, with too few samples or a gap of a quarter turn."""
    from types import SimpleNamespace

    from rascal_reduce.flightlog import schemas

    rng = np.random.default_rng(3)
    t_ns = np.cumsum(rng.integers(900_000, 1_100_000, 3000)).astype(np.int64)
    psi = np.mod(1.0 + 26.7 * t_ns * 1e-9, 2 * np.pi)

    def flight(t: np.ndarray, p: np.ndarray) -> SimpleNamespace:
        return SimpleNamespace(topics={schemas.AZIMUTH_TOPIC: SimpleNamespace(
            t_ns=t, fields={"psi": p})})

    got, assumed = rt.rotor_speed(flight(t_ns, psi), int(t_ns[1000]), 27.0)  # type: ignore[arg-type]
    assert got == pytest.approx(26.7, rel=1e-9) and not assumed
    assert rt.rotor_speed(flight(t_ns[:5], psi[:5]), int(t_ns[-1]), 27.0) == (27.0, True)  # type: ignore[arg-type]
    sparse = np.arange(0, 3000, 70)  # 70 ms apart: more than a quarter turn
    assert rt.rotor_speed(flight(t_ns[sparse], psi[sparse]), int(t_ns[-1]), 27.0) == (27.0, True)  # type: ignore[arg-type]
    assert rt.rotor_speed(SimpleNamespace(topics={}), 0, -27.0) == (27.0, True)  # type: ignore[arg-type]


def test_an_assumed_rotor_speed_is_a_warning_and_a_summary_line():
    """No silent fallbacks (faults.md): the nominal speed taken for θ's tracks is an
    ``AssumptionWarning`` naming it, in ``summary.json`` ``warnings``; a fitted one is
    none."""
    from rascal_reduce.core.errors import AssumptionWarning
    from rascal_reduce.estimation import reduce

    notes = reduce._realtime_notes({"theta_track_omega_rad_s": 27.0,
                                    "theta_track_omega_assumed": True, "reversed": []})
    assert [n.cls for n in notes] == [AssumptionWarning]
    assert "27 rad/s" in notes[0].line and notes[0].line.startswith("AssumptionWarning: ")
    assert reduce._realtime_notes({"theta_track_omega_rad_s": 26.9,
                                   "theta_track_omega_assumed": False, "reversed": []}) == []


def test_an_identification_windows_warnings_are_its_own_not_the_flights(tmp_path):
    """est. 13.3: each identification reduces its window offline, and what that
    reduction warns (its own counts and fits) is kept in ``summary.json`` ``realtime``
    ``identifications`` ``warnings``, not issued again as the flight's: a flight without
    the hub force topic warns of it once, and each identification lists it."""
    import warnings

    from rascal_reduce.core.errors import AssumptionWarning
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.flightlog.writer import FlightWriter
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight

    cfg = load_config(shipped_config_path())
    cal = load_calibration(shipped_calibration_path())
    s = simulate_flight(cfg, SimulationOptions(duration_s=6.0, seed=12, scenario="maneuver"))
    series = {t: v for t, v in s.series.items() if t != "/aircraft/hub_force"}
    with FlightWriter(tmp_path / "f.mcap", encoding="protobuf") as w:
        w.write_segment(series)
    flight = read_flight(tmp_path / "f.mcap", workers=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = reduce_flight(flight, cfg, cal, ReduceOptions(mode="realtime", workers=1))
    hub = [w for w in caught if "no /aircraft/hub_force topic" in str(w.message)]
    assert [w.category for w in hub] == [AssumptionWarning]
    idents = r.realtime["identifications"]
    assert idents and all(any("no /aircraft/hub_force topic" in x for x in i["warnings"])
                          for i in idents)


def test_a_windows_other_warnings_pass_through_under_their_own_filters(monkeypatch):
    """``reduce._window_reduction`` keeps a window's RascalWarnings (its reduction's
    ``warnings`` lines, each once) without issuing them, and shows every other warning
    as it would have been shown: a numpy-style RuntimeWarning raised twice at one place
    is shown once under the default filter."""
    import warnings

    from rascal_reduce.core.errors import AssumptionWarning
    from rascal_reduce.estimation import reduce

    class Reduced(str):  # a reduction's lines, as reduce_flight records what it issues
        warnings = ["AssumptionWarning: q assumed"] * 2

    def fake(*_: object, **__: object) -> str:
        for _i in range(2):
            warnings.warn("overflow", RuntimeWarning, stacklevel=1)
            warnings.warn("q assumed", AssumptionWarning, stacklevel=1)
        return Reduced("reduced")

    monkeypatch.setattr(reduce, "reduce_flight", fake)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        r, said = reduce._window_reduction(None, None, None,  # type: ignore[arg-type]
                                           reduce.ReduceOptions())
    assert r == "reduced" and said == ("AssumptionWarning: q assumed",)
    assert [(w.category, str(w.message)) for w in caught] == [(RuntimeWarning, "overflow")]


def test_the_summary_says_which_identifications_kept_their_allowance():
    """``reduce.realtime_doc``: each identification's ``allowance_s`` is the time from its
    window's end to when its models apply (a quarter of the window, 0.5 s at least:
    ``applies_from``), and ``within_allowance`` whether the wall time it took, as
    written (ms), was at most that; a computer slower than its allowance is said so."""
    from rascal_reduce.estimation.reduce import realtime_doc

    t0 = 1_000_000_000
    ends = [t0 + 1_500_000_000, t0 + 3_000_000_000, t0 + 6_000_000_000]
    took = [0.6, 0.7504, 0.2]  # beyond 0.5 s, 0.75 s as written, within 1.5 s
    ids = tuple(rt.Identification(rt.applies_from(t0, e), {}, {}, t0, e, c)
                for e, c in zip(ends, took, strict=True))
    doc = realtime_doc(rt.Realtime(t0 + 1_000_000_000, {}, ids, 27.0, False), t0)
    got = [(d["allowance_s"], d["compute_s"], d["within_allowance"])
           for d in doc["identifications"]]
    assert got == [(0.5, 0.6, False), (0.75, 0.75, True), (1.5, 0.2, True)]


def test_the_summary_gives_each_axis_rigid_model_and_its_density():
    """``reduce.realtime_doc`` ``rigid_model``: per blade and axis, ``periodic`` (est.
    13.3c) or ``jerk`` and the density the filter ran with, to four digits."""
    from rascal_reduce.estimation.reduce import realtime_doc

    jerk = kalman.jerk_model(1e-3, 20.0)
    per = kalman.periodic_jerk_model(1e-3, 7.5, 27.0)
    axes = {2: rt.identified({"flap": jerk, "lag": jerk}, {"flap": np.eye(4), "lag": np.eye(4)},
                             {}, {"lag": (*per, 7.123456)})}
    t0 = 1_000_000_000
    ident = rt.Identification(t0 + 2_000_000_000, axes, {}, t0, t0 + 1_500_000_000, 0.1)
    doc = realtime_doc(rt.Realtime(t0, {}, (ident,), 27.0, False), t0)
    assert doc["identifications"][0]["rigid_model"] == {
        "2": {"flap": {"model": "jerk", "psd": 1000.0},
              "lag": {"model": "periodic", "psd": 7.123}}}
