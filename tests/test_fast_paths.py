"""Fast paths against their definitions: each shortcut gives exactly what the plain
computation gives (the oracle is the plain computation, written out here or kept in the
library as the unscreened function)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage, signal

from rascal_reduce.core.arrays import rows_all, rows_any, rows_finite
from rascal_reduce.estimation import faults, kalman


@pytest.mark.parametrize("shape", [(0, 3), (7, 1), (1000, 3), (500, 4, 3), (50, 0)])
def test_row_tests_equal_numpy_reductions(shape):
    rng = np.random.default_rng(0)
    x = rng.normal(size=shape)
    x[rng.random(shape) < 0.05] = np.nan
    m = rng.random(shape) < 0.7
    axes = tuple(range(1, len(shape)))
    np.testing.assert_array_equal(rows_finite(x), np.isfinite(x).all(axis=axes))
    np.testing.assert_array_equal(rows_all(m), m.all(axis=axes))
    np.testing.assert_array_equal(rows_any(m), m.any(axis=axes))


def _signal(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A blade-like channel (noise σ = 1 on a sinusoid) with stuck stretches (held, or
    toggling below the floor), live-noise stretches and invalid stretches at random places,
    some at the record's ends."""
    n = int(rng.integers(20, 6000))
    fs = float(rng.choice([200.0, 500.0, 1000.0]))
    t = np.arange(n) / fs
    x = rng.normal(size=n) + rng.uniform(0, 300) * np.sin(2 * np.pi * rng.uniform(0.5, 8) * t)
    for _ in range(int(rng.integers(0, 4))):
        a = int(rng.choice([0, n - 1, int(rng.integers(0, n))]))
        b = min(n, a + int(rng.integers(1, 800)))
        x[a:b] = x[a] + rng.normal(size=b - a) * rng.choice([0.0, 0.0, 0.02, 1.0])
    for _ in range(int(rng.integers(0, 3))):
        a = int(rng.integers(0, n))
        x[a:min(n, a + int(rng.integers(1, 300)))] = np.nan
    return x, fs


def test_screened_stuck_test_equals_the_sliding_test():
    """faults.stuck screens by blocks and slides only near candidates; the answer is the
    full sliding test's, sample for sample, ends and invalid stretches included."""
    rng = np.random.default_rng(11)
    found = 0
    for _ in range(400):
        x, fs = _signal(rng)
        w = max(int(round(faults.STUCK_WINDOW_S * fs)), 5)
        want = (faults._stuck_exact(x, w, faults.STUCK_FLOOR_FRACTION * 1.0) if x.size >= w
                else np.zeros(x.size, bool))
        got = faults.stuck(x, fs, 1.0)
        np.testing.assert_array_equal(got, want)
        found += int(want.any())
    assert found > 100  # the cases do exercise stuck stretches


def _slow_cubic_residual(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The definition of noise.cubic_residual, one sample at a time: the cubic through
    the four chosen neighbours by np.polyfit, its value at the sample, and the noise gain
    from the interpolation weights (the cubic of each unit vector)."""
    n = x.size
    r, g = np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        left, right = min(i, 2), min(n - 1 - i, 2)
        if left == 2 and right == 2:
            nb = [i - 2, i - 1, i + 1, i + 2]
        elif left < 2:
            nb = [i - 1, i + 1, i + 2, i + 3] if left == 1 else [i + 1, i + 2, i + 3, i + 4]
        else:
            nb = [i - 3, i - 2, i - 1, i + 1] if right == 1 else [i - 4, i - 3, i - 2, i - 1]
        tt = (t[nb] - t[i]) * 1e-6
        r[i] = x[i] - np.polyval(np.polyfit(tt, x[nb], 3), 0.0)
        w = [np.polyval(np.polyfit(tt, np.eye(4)[j], 3), 0.0) for j in range(4)]
        g[i] = np.sqrt(1.0 + np.sum(np.square(w)))
    return r, g


def test_cubic_residual_equals_its_definition_at_scattered_times():
    """noise.cubic_residual's vectorised Lagrange weights against np.polyfit per sample, on
    times with ±15 % scatter; a cubic's residual is zero whatever the spacing."""
    from rascal_reduce.estimation import noise

    rng = np.random.default_rng(21)
    n = 300
    t = (np.arange(n) * 2e6 + rng.uniform(-3e5, 3e5, n)).astype(np.int64)
    x = np.sin(t * 27e-9) + rng.normal(0, 1e-3, n)
    c = noise.cubic_residual(t, x)
    r, g = _slow_cubic_residual(t, x)
    np.testing.assert_allclose(c.r, r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.gain, g, rtol=1e-9)
    s = (t - t[0]) * 1e-9
    cub = noise.cubic_residual(t, 0.3 + s - 2 * s**2 + 0.7 * s**3)
    assert np.nanmax(np.abs(cub.r)) < 1e-9
    # on a uniform grid: the residual of white noise has σ·√(1 + 2/36 + 32/36)
    assert c.gain[c.two_sided][0] == pytest.approx(np.sqrt(70 / 36), rel=0.05)


def test_spike_peaks_equal_the_maximum_filter_definition():
    """Only samples beyond the bound are compared with their 9 neighbours; the flags are
    those of the whole-record maximum filter over the normalised cubic residual, at the
    samples four or more from either end."""
    from rascal_reduce.estimation import noise

    rng = np.random.default_rng(12)
    for _ in range(200):
        n = int(rng.integers(20, 3000))
        t = np.arange(n, dtype=np.int64) * 1000 + rng.integers(-150, 150, n)
        x = np.cumsum(rng.normal(size=n)) * 0.01 + rng.normal(size=n)
        k = rng.integers(0, n, int(rng.integers(0, 6)))
        x[k] += rng.choice([-1, 1], k.size) * rng.uniform(5, 60, k.size)
        got = faults.spikes(x, t)
        # the definition, written out
        c = noise.cubic_residual(t, x)
        q = c.r / c.gain
        qs = q[np.isfinite(q)][::4]
        s = 1.4826 * np.median(np.abs(qs - np.median(qs)))
        aq = np.where(np.isfinite(q), np.abs(q), 0.0)
        inner = np.zeros(n, bool)
        inner[4:n - 4] = True
        want = inner & (aq > faults.SPIKE_SIGMAS * s) & (
            aq >= ndimage.maximum_filter1d(aq, 9, mode="nearest"))
        np.testing.assert_array_equal(got, want)


def test_lazy_filter_products_equal_their_definitions():
    """x_pred, the innovation and the smoother's per-sample covariance are made on
    demand; they are what the recursion defines."""
    rng = np.random.default_rng(13)
    F, Q = kalman.jerk_model(1e-3, 480.0)
    H = np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    R = np.diag([2.5e-7, 1e-2, 4.9e-9])
    z = rng.normal(size=(3000, 3)) * 1e-3
    z[1000:1500, 2] = np.nan
    x0 = np.array([0.01, 0.0, 0.0])
    fr = kalman.run_filter(F, Q, H, R, z, x0)
    x_pred = np.vstack([F @ x0, fr.x[:-1] @ F.T])
    np.testing.assert_allclose(fr.x_pred, x_pred, rtol=0, atol=1e-15)
    np.testing.assert_allclose(fr.innovation, z - x_pred @ H.T, rtol=0, atol=1e-15)
    sm = kalman.rts_smooth(F, Q, H, R, fr)
    P = sm.P
    assert P.shape == (3000, 3, 3)
    for a, b, mask in fr.segments:
        np.testing.assert_array_equal(P[a:b], np.broadcast_to(
            kalman.gains(F, Q, H, R, mask).P_smooth, (b - a, 3, 3)))


@pytest.mark.parametrize("radii", [(0.75, 1.05, 0.75, 1.05), (0.70, 1.00, 0.72, 1.02),
                                   (0.60, 0.95, 1.10, 1.40)])
def test_derotation_in_theta_free_axes_equals_rotating_the_residual(radii):
    """measurements.derotated subtracts the known input in the de-rotated axes; the
    definition (est. 4.0–4.1) fits y = a − u, u = f_exact(x̂) − L(x̂), along the span per
    axis (two sensors at their own radii), then rotates the fits by θ. Co-located and
    separate flap and lag stations alike."""
    from dataclasses import replace

    from rascal_reduce.estimation.measurements import CHANNELS, derotated, known_input
    from rascal_reduce.physics.accel_model import BladeMotion
    from rascal_reduce.physics.config import load_config, shipped_config_path

    cfg = load_config(shipped_config_path())
    e = cfg.rotor.hinge_offset_m
    geo = replace(cfg.accel_for(1), **dict(zip(("r_f1_m", "r_f2_m", "r_l1_m", "r_l2_m"),
                                               radii, strict=True)))
    rng = np.random.default_rng(14)
    n = 5000
    t = np.arange(n) * 1e-3
    W = 27.0 + 0.3 * np.sin(0.7 * t)
    m = BladeMotion(beta=0.06 + 0.03 * np.cos(W * t), beta_dot=-0.8 * np.sin(W * t),
                    beta_ddot=-21.0 * np.cos(W * t), zeta=0.01 * np.sin(W * t),
                    zeta_dot=0.27 * np.cos(W * t), zeta_ddot=-7.3 * np.sin(W * t),
                    theta=0.17 + 0.1 * np.sin(W * t + 0.4), omega=W,
                    omega_dot=0.21 * np.cos(0.7 * t), psi_k=W * t)
    h = np.column_stack([rng.normal(0, 0.5, n), rng.normal(0, 0.5, n), 9.8 + rng.normal(0, 1, n)])
    a = {c: rng.normal(0, 50, n) for c in CHANNELS}
    u = known_input(m, geo, e, h)
    y = {c: a[c] - u[c] for c in CHANNELS}
    rf1, rf2, rl1, rl2 = (r - e for r in radii)
    # each axis's line through its two sensors, at the hinge (0) and per metre (1)
    F1 = (y["f2"] - y["f1"]) / (rf2 - rf1)
    L1 = (y["l2"] - y["l1"]) / (rl2 - rl1)
    F0, L0 = y["f1"] - rf1 * F1, y["l1"] - rl1 * L1
    ct, st = np.cos(m.theta), np.sin(m.theta)
    want = np.column_stack([ct * F0 - st * L0, ct * F1 - st * L1,
                            st * F0 + ct * L0, st * F1 + ct * L1])
    np.testing.assert_allclose(derotated(a, m, geo, e, h), want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n, nper", [(5000, 512), (131072, 4096), (4100, 4096), (3001, 256)])
def test_welch_psd_equals_scipy_welch(n, nper):
    from rascal_reduce.estimation.noise import welch_psd

    x = np.random.default_rng(15).normal(size=n) + np.sin(np.arange(n) * 0.01) * 5.0
    f, P = welch_psd(x, 1000.0, nper)
    fr, Pr = signal.welch(x, fs=1000.0, nperseg=nper, detrend="constant")
    np.testing.assert_allclose(f, fr, rtol=1e-15)
    np.testing.assert_allclose(P, Pr, rtol=1e-10, atol=0)




def test_welch_segment_rule_is_both_old_rules():
    """noise.segment_length with the floor's and the report's parameters is the two
    formulas it replaced, for every record length."""
    from rascal_reduce.estimation import noise
    from rascal_reduce.plots.spectra import segment_length as plot_segment

    for n in list(range(256, 40000, 97)) + [1 << 17, 200_000]:
        want = int(min(4096, 2 ** np.floor(np.log2(max(n // 8, 256)))))
        assert noise.segment_length(n, **noise.FLOOR_SEGMENT) == want
        for fs, om in ((1000.0, 27.0), (263.0, 27.0), (100.0, 40.0)):
            L = int(2 ** np.ceil(np.log2(max(16 * 2 * np.pi / om * fs, 16.0))))
            while L > 64 and 2 * L > n:
                L //= 2
            assert plot_segment(n, fs, om) == L
    for n in (4096, 4097, 6143, 6144, 131072):
        assert noise.welch_segments(n, 4096) == max(1, (n - 4096) // 2048 + 1)


def test_gapped_welch_is_welch_over_the_nan_free_stretches():
    """No NaN: scipy's welch. With NaN: the segment-weighted mean of welch over each
    finite stretch long enough for a segment, shorter ones and NaN left out."""
    from rascal_reduce.estimation import noise

    rng = np.random.default_rng(31)
    x = rng.normal(size=20000) + np.sin(np.arange(20000) * 0.03)
    f, P, n = noise.welch_psd_gapped(x, 1000.0, 1024)
    fr, Pr = signal.welch(x, 1000.0, nperseg=1024, detrend="constant")
    np.testing.assert_array_equal(f, fr)
    np.testing.assert_allclose(P, Pr, rtol=1e-12)
    assert n == (20000 - 1024) // 512 + 1
    y = x.copy()
    y[[5000, 5001, 12000]] = np.nan
    y[15000:15500] = np.nan
    y[19500:] = np.nan
    runs = [(0, 5000), (5002, 12000), (12001, 15000), (15500, 19500)]
    ks = [(b - a - 1024) // 512 + 1 for a, b in runs]
    want = sum(k * signal.welch(y[a:b], 1000.0, nperseg=1024)[1]
               for k, (a, b) in zip(ks, runs, strict=True)) / sum(ks)
    _, Pg, ng = noise.welch_psd_gapped(y, 1000.0, 1024)
    assert ng == sum(ks)
    np.testing.assert_allclose(Pg, want, rtol=1e-12)
    short = np.where(np.arange(5000) % 1000 == 0, np.nan, 1.0)  # no stretch of 1024
    _, Ps, ns = noise.welch_psd_gapped(short, 1000.0, 1024)
    assert ns == 0 and np.isnan(Ps).all()


@pytest.mark.parametrize("mode", ["offline", "causal"])
def test_prefilter_gap_spread_equals_its_convolution_definition(mode):
    """prefilter._spread (a sliding maximum) marks exactly the samples the old boxcar
    convolution did: n after a bad sample (causal, ``lfilter``), n either side (offline),
    per column, nothing beyond the ends."""
    from rascal_reduce.estimation import prefilter

    rng = np.random.default_rng(37)
    for n in (0, 1, 2, 7, 50, 701):
        for shape in ((3000,), (3000, 4)):
            bad = rng.random(shape) < 0.002
            bad[:3] = True
            bad[-2:] = True
            b = bad.astype(float)
            if mode == "causal":
                want = signal.lfilter(np.ones(n + 1), [1.0], b, axis=0) > 0
            else:
                want = np.apply_along_axis(
                    lambda v, n=n: np.convolve(v, np.ones(2 * n + 1), "same"), 0, b) > 0
            np.testing.assert_array_equal(prefilter._spread(bad, n, mode), want)


def _delay_by_lags(ref, est, dt_s, max_lag_s=0.12):
    """The delay as defined (est. §9): the correlation lag by lag, then the parabola."""
    ok = np.isfinite(ref) & np.isfinite(est)
    a = np.where(ok, ref - ref[ok].mean(), 0.0)
    b = np.where(ok, est - est[ok].mean(), 0.0)
    L, n = int(max_lag_s / dt_s), a.size
    lags = np.arange(-L, L + 1)
    c = np.array([np.dot(a[max(0, -k):n - max(0, k)], b[max(0, k):n - max(0, -k)])
                  for k in lags])
    i = int(np.argmax(c))
    den = c[i - 1] - 2 * c[i] + c[i + 1]
    return (lags[i] + 0.5 * (c[i - 1] - c[i + 1]) / den) * dt_s * 1e3


@pytest.mark.parametrize("delay_s, dt_s", [(0.0513, 1e-3), (-0.0207, 1e-3), (0.0, 2e-3),
                                           (0.1113, 1e-3)])
def test_delay_ms_is_the_lagged_correlation_peak(delay_s, dt_s):
    """align.delay_ms (scipy.signal.correlate by FFT) equals the lag-by-lag correlation
    with parabolic refinement, finds a known delay to within a sample (the overlap's
    taper leans the broad 1/rev peak by a fraction of one), and is NaN with fewer than
    1000 valid pairs."""
    from rascal_reduce.estimation.align import delay_ms

    rng = np.random.default_rng(41)
    t = np.arange(int(8.0 / dt_s)) * dt_s

    def blade(tt):
        return 0.05 * np.sin(27.0 * tt) + 0.01 * np.sin(54.0 * tt + 1.0)

    ref = blade(t) + rng.normal(0, 1e-4, t.size)
    est = blade(t - delay_s) + rng.normal(0, 1e-4, t.size) + 0.003
    est[rng.integers(0, t.size, 40)] = np.nan
    ref[t.size // 3:t.size // 3 + 300] = np.nan
    d = delay_ms(ref, est, dt_s)
    assert d == pytest.approx(_delay_by_lags(ref, est, dt_s), abs=1e-9)
    assert abs(d - delay_s * 1e3) < dt_s * 1e3
    assert np.isnan(delay_ms(ref[:999], est[:999], dt_s))

def test_monomials_equal_direct_products_for_any_exponents():
    """calibration.monomials builds each monomial from its parent one degree lower; for
    exponent sets without parents it falls back to the product itself. Both give the
    plain product of powers."""
    from rascal_reduce.physics.calibration import design_matrix, exponents

    z = np.random.default_rng(17).normal(size=(500, 3))
    for exps in (exponents(4), np.array([[0, 0, 0], [2, 1, 0], [0, 0, 3], [1, 1, 1]])):
        want = np.column_stack([np.prod(z ** e, axis=1) for e in exps])
        np.testing.assert_allclose(design_matrix(z, exps), want, rtol=1e-12, atol=1e-12)


def test_cubic_residual_in_blocks_equals_the_whole_record(monkeypatch):
    """noise.cubic_residual works in blocks with four samples of context: the same
    residuals, gains and masks as one pass, with NaNs and breaks at and near block edges."""
    from rascal_reduce.estimation import noise

    rng = np.random.default_rng(23)
    n = 150_000
    t = (np.arange(n) * 1e6 + rng.uniform(-1.5e5, 1.5e5, n)).astype(np.int64)
    x = np.sin(t * 27e-9) + rng.normal(0, 1e-3, n)
    x[rng.integers(0, n, 300)] = np.nan
    x[[65535, 65537, 131070]] = np.nan
    breaks = np.array([1000, 65534, 65536, 131071, 140000])
    blocks = noise.cubic_residual(t, x, breaks)
    monkeypatch.setattr(noise, "RESIDUAL_BLOCK", 10**9)
    whole = noise.cubic_residual(t, x, breaks)
    for f in ("r", "gain"):
        np.testing.assert_array_equal(getattr(blocks, f), getattr(whole, f))
    for f in ("two_sided", "inner"):
        np.testing.assert_array_equal(getattr(blocks, f), getattr(whole, f))


def _recursion_by_definition(mats, segs, u, x_start):
    """``x_k = M_s x_{k−1} + u_k`` step by step (the oracle of the batched engine)."""
    x = np.full(u.shape, np.nan)
    prev = np.asarray(x_start, float)
    for sg in segs:
        prev = sg.init if sg.init is not None else prev
        for k in range(sg.start, sg.stop):
            prev = mats[sg.matrix] @ prev + u[k]
            x[k] = prev
    return x


def _assert_recursion_by_definition(mats, segs, u, x0):
    """The batched engine against the step-by-step recursion, to 1e-12 of the scale."""
    from rascal_reduce.estimation import kalman as K

    got = np.full(u.shape, np.nan)
    K.segmented_recursion(mats, segs, u, x0, got)
    want = _recursion_by_definition(mats, segs, u, x0)
    assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))


@pytest.mark.parametrize("n_segments", [5, 600])
def test_segmented_recursion_equals_its_definition(n_segments):
    """issue 25: every run of availability at once (few runs: in turn) equals the
    recursion step by step, with restarts and a defective matrix (F, a prediction run)
    among the runs; to 1e-12 of the state's scale (measured 1.6e-14 and 1.1e-13)."""
    from rascal_reduce.estimation import kalman as K

    rng = np.random.default_rng(n_segments)
    F, Q = K.jerk_model(1e-3, 500.0)
    H = np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    R = np.diag([3e-7, 0.3, 4e-8])
    masks = [(True, True, True), (True, True, False), (False, False, True),
             (False, False, False)]
    mats = [K.gains(F, Q, H, R, m).A for m in masks]
    n = 12_000
    u = rng.normal(size=(n, 3))
    cuts = np.r_[0, np.sort(rng.choice(np.arange(1, n), n_segments - 1, replace=False)), n]
    segs = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        mid = 3 if (b - a <= 20 and rng.random() < 0.3) else int(rng.integers(0, 3))
        init = rng.normal(size=3) if rng.random() < 0.02 else None
        segs.append(K.Segment(int(a), int(b), mid, init))
    _assert_recursion_by_definition(mats, segs, u, rng.normal(size=3))


def _one_blade_block(rng, n):
    """One blade's flap block at 1 kHz (est. 5.1): the jerk model, its noise, and a 1/rev
    laser, pseudo-β̈ and two more laser rows with white noise."""
    from rascal_reduce.estimation import kalman as K

    F, Q = K.jerk_model(1e-3, 800.0)
    R = np.diag([3e-7, 0.3, 4e-8, 4e-7])
    t = np.arange(n) * 1e-3
    z = np.column_stack([0.05 * np.cos(27 * t), -36 * np.cos(27 * t), 0.05 * np.cos(27 * t),
                         0.05 * np.cos(27 * t)]) + rng.normal(0, 1e-3, (n, 4))
    return F, Q, R, t, z


def test_filter_smoother_sigma_and_likelihood_equal_the_run_by_run_definitions():
    """issue 25: availability that changes every few samples (a laser toggling at
    1/rev and an accelerometer channel lost now and then) and one break. The filter and
    smoother equal the steady-state recursions run by run (est. 5.3, 5.5) to 1e-9 of the
    state's scale; σ per run and the likelihood equal their per-run sums."""
    from rascal_reduce.estimation import kalman as K
    from rascal_reduce.estimation.filtering import H_BLOCK, initial_state

    rng = np.random.default_rng(25)
    F, Q, R, t, z = _one_blade_block(rng, 8000)
    n = t.size
    z[np.mod(27 * t, 2 * np.pi) < np.pi / 2, 2] = np.nan  # the laser toggling at 1/rev
    z[~np.isnan(z[:, 2]), 3] = np.nan  # the extrapolated row where the grid's is absent
    z[rng.random(n) < 0.01, :2] = np.nan  # the pseudo-measurements lost now and then
    z[4000:4050] = np.nan  # a break (longer than max_blind)
    fr = K.run_filter(F, Q, H_BLOCK, R, z, initial_state(z, 1e-3), max_blind=20,
                      reinit=lambda zr: initial_state(zr, 1e-3))
    # the filter by definition, run by run
    x = np.full((n, 3), np.nan)
    prev = initial_state(z, 1e-3)
    broken = False
    for a, b, mask in fr.segments:
        if not any(mask) and b - a > 20:
            broken = True
            continue
        if broken:
            prev, broken = initial_state(z[a:], 1e-3), False
        ss = K.gains(F, Q, H_BLOCK, R, mask)
        sel = np.array(mask, bool)
        for k in range(a, b):
            prev = ss.A @ prev + (ss.K @ z[k, sel] if sel.any() else 0.0)
            x[k] = prev
    scale = np.nanmax(np.abs(x), axis=0)
    np.testing.assert_array_equal(np.isnan(fr.x), np.isnan(x))
    assert (np.nanmax(np.abs(fr.x - x), axis=0) <= 1e-9 * scale).all()
    sr = K.rts_smooth(F, Q, H_BLOCK, R, fr)
    xs = np.full((n, 3), np.nan)
    nxt = fr.x[n - 1]
    xs[n - 1] = nxt
    for a, b, mask in reversed(fr.segments):
        if fr.is_break(a, b, mask):
            xs[a - 1] = nxt = fr.x[a - 1]
            continue
        ss = K.gains(F, Q, H_BLOCK, R, mask)
        C = ss.C if any(mask) else np.linalg.inv(F)
        hi = b if (b < n and not np.isnan(xs[b]).all()) else b - 1
        for k in range(hi - 1, a - 1, -1):
            nxt = C @ nxt + (np.eye(3) - C @ F) @ fr.x[k]
            xs[k] = nxt
        nxt = xs[a]
    np.testing.assert_array_equal(np.isnan(sr.x), np.isnan(xs))
    assert (np.nanmax(np.abs(sr.x - xs), axis=0) <= 1e-9 * scale).all()
    # σ: each run's steady-state σ, a prediction run its larger finite neighbour's
    sig = K.runs_sigma(sr.P_runs, n)
    runs = sorted(sr.P_runs, key=lambda r: r[0])
    for j, (a, b, P) in enumerate(runs):
        d = np.sqrt(np.diag(P))
        if np.isinf(d).any():
            near = [np.sqrt(np.diag(runs[i][2])) for i in (j - 1, j + 1)
                    if 0 <= i < len(runs) and np.isfinite(np.diag(runs[i][2])).all()]
            d = np.max(near, axis=0) if near else np.full(3, np.nan)
        np.testing.assert_array_equal(sig[a:b], np.broadcast_to(d, (b - a, 3)))
    # the likelihood (its windows have no break): the sum over runs
    zl = z.copy()
    zl[4000:4050] = z[3900:3950]
    fr = K.run_filter(F, Q, H_BLOCK, R, zl, initial_state(zl, 1e-3))
    want = 0.0
    for a, b, mask in fr.segments:
        a = max(a, 200)
        if not any(mask) or a >= b:
            continue
        ss = K.gains(F, Q, H_BLOCK, R, mask)
        e = fr.innovation[a:b][:, np.array(mask, bool)]
        want += -0.5 * (np.einsum("ki,ij,kj->", e, np.linalg.inv(ss.S), e)
                        + (b - a) * (np.linalg.slogdet(ss.S)[1]
                                     + e.shape[1] * np.log(2 * np.pi)))
    assert K.log_likelihood(fr, F, Q, H_BLOCK, R, skip=200) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("lens", [[1, 2, 3, 4, 5], [8, 9, 16, 17], [31, 32, 33, 3]])
def test_segmented_scan_equals_its_definition_at_every_length(lens):
    """The Hillis–Steele scan of segments laid end to end equals the recursion from rest
    in each segment, step by step, for lengths at and either side of powers of two
    (where a scan one doubling short first goes wrong), to 1e-12."""
    from rascal_reduce.estimation import kalman as K

    rng = np.random.default_rng(sum(lens))
    M = rng.normal(size=(3, 3)) * 0.4
    u = rng.normal(size=(sum(lens), 3))
    pos = np.concatenate([np.arange(L) for L in lens])
    want = np.empty_like(u)
    for k in range(u.shape[0]):
        want[k] = u[k] + (M @ want[k - 1] if pos[k] > 0 else 0.0)
    np.testing.assert_allclose(K._segmented_scan(M, u, pos), want, rtol=0, atol=1e-12)


def test_segmented_recursion_with_three_real_modes_equals_its_definition():
    """A matrix with three distinct real eigenvalues (no conjugate pair: each mode its
    own real IIR) among many runs, the batched path: equal to the recursion step by step
    to 1e-12 of the state's scale."""
    from rascal_reduce.estimation import kalman as K

    rng = np.random.default_rng(263)
    V = rng.normal(size=(3, 3))
    real3 = V @ np.diag([0.95, 0.6, -0.4]) @ np.linalg.inv(V)
    F, Q = K.jerk_model(1e-3, 500.0)
    H = np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    pair = K.gains(F, Q, H, np.diag([3e-7, 0.3, 4e-8]), (True, True, True)).A
    mats = [real3, pair]
    n = 6000
    u = rng.normal(size=(n, 3))
    cuts = np.r_[0, np.sort(rng.choice(np.arange(1, n), K.SEQUENTIAL_SEGMENTS * 4,
                                       replace=False)), n]
    segs = [K.Segment(int(a), int(b), int(rng.integers(0, 2)))
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    _assert_recursion_by_definition(mats, segs, u, rng.normal(size=3))


def test_filter_covariance_per_run_nan_only_over_a_break():
    """``filter_P_runs``: a measured run's steady-state P (est. 5.4) from its own mask, a
    short blind run (a prediction, not a break) an infinite P, and NaN over a break alone."""
    from rascal_reduce.estimation import kalman as K
    from rascal_reduce.estimation.filtering import H_BLOCK, initial_state

    rng = np.random.default_rng(54)
    F, Q, R, _, z = _one_blade_block(rng, 3000)
    z[:, 3] = np.nan
    z[1000:1010] = np.nan  # blind for 10 samples: a prediction
    z[2000:2100] = np.nan  # blind for 100: a break
    z[500:700, 2] = np.nan  # the laser lost: another mask
    fr = K.run_filter(F, Q, H_BLOCK, R, z, initial_state(z, 1e-3), max_blind=20,
                      reinit=lambda zr: initial_state(zr, 1e-3))
    got = K.filter_P_runs(fr, Q, R)
    assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in fr.segments]
    kinds = set()
    for (a, b, P), (_, _, mask) in zip(got, fr.segments, strict=True):
        if any(mask):
            np.testing.assert_array_equal(P, K.gains(F, Q, H_BLOCK, R, mask).P_filt)
            kinds.add("measured")
        elif b - a > 20:
            assert np.isnan(P).all() and (a, b) == (2000, 2100)
            kinds.add("break")
        else:
            # no steady state without a measurement: infinite, which runs_sigma takes from
            # the larger finite neighbour; a break's NaN would leave the run without σ
            assert np.isinf(P).all() and (a, b) == (1000, 1010)
            kinds.add("prediction")
    assert kinds == {"measured", "break", "prediction"}


@pytest.mark.parametrize("n, m", [(0, 4), (1, 4), (500, 4), (500, 70)])
def test_runs_of_equals_the_runs_by_definition(n, m):
    """``runs_of``: each run of equal availability rows, its mask an index into the
    distinct masks in order of first appearance, against a loop over the rows; with more
    columns than an integer's bits (70) too, and for no row and one."""
    from rascal_reduce.estimation import kalman as K

    rng = np.random.default_rng(n + m)
    # availability that changes now and then, from a few distinct masks
    pool = rng.random((5, m)) < 0.5
    avail = pool[np.repeat(rng.integers(0, 5, n // 7 + 1), 7)[:n]] if n else \
        np.zeros((0, m), bool)
    want, masks = [], []
    for i in range(n):
        mask = tuple(bool(v) for v in avail[i])
        if mask not in masks:
            masks.append(mask)
        if want and want[-1][2] == mask:
            want[-1][1] = i + 1
        else:
            want.append([i, i + 1, mask])
    runs = K.runs_of(avail)
    assert runs.masks == masks
    assert runs.as_list() == [tuple(w) for w in want]


def test_steady_state_without_a_measurement_is_the_prediction():
    """No measurement row (a blind run): no gain, the covariances unbounded, the
    closed loop ``F`` itself and the smoother's gain the identity (est. 5.4–5.5)."""
    from rascal_reduce.estimation import kalman as K

    F, Q = K.jerk_model(1e-3, 500.0)
    ss = K.steady_state(F, Q, np.zeros((0, 3)), np.zeros((0, 0)))
    assert ss.K.shape == (3, 0) and ss.S.shape == (0, 0)
    for P in (ss.P_pred, ss.P_filt, ss.P_smooth):
        assert P.shape == (3, 3) and np.isposinf(P).all()
    np.testing.assert_array_equal(ss.A, F)
    np.testing.assert_array_equal(ss.C, np.eye(3))
