"""The noise the filter is told, and the σ it reports (est. 6.1b, 12.7).

Oracles: noise of a known covariance (the in-band reading of the pseudo-measurements'
R, with the laser's share and lines at the rotor harmonics in the way); a common signal
seen by two systems with their own additions (the flown motion's spectrum); and Monte
Carlo through the production filter and smoother (the estimator's variance).
"""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.estimation import kalman, noise
from rascal_reduce.estimation.filtering import estimate
from rascal_reduce.estimation.prefilter import apply as prefilter_apply
from rascal_reduce.estimation.prefilter import design
from rascal_reduce.estimation.uncertainty import estimator_variance

FS, W = 1000.0, 27.0
REV = W / (2 * np.pi)
PF = design("offline", FS, 16, 2.5 * REV)
R_TRUE = np.array([[4e-7, -3e-4], [-3e-4, 0.35]])  # correlation −0.80


def _white(rng: np.random.Generator, cov: np.ndarray, n: int) -> np.ndarray:
    return rng.normal(size=(n, cov.shape[0])) @ np.linalg.cholesky(cov).T


def test_pseudo_noise_is_read_in_band_despite_the_laser_and_the_harmonics():
    """e = the prefiltered pseudo-measurements' noise (covariance R) less the laser
    motion's error (its angle's white noise, and that noise's second derivative in α̈),
    with lines at 1 and 2/rev (model errors) 3–6 times its in-band RMS: R comes back
    within its own scatter (over 12 seeds, 30 s each: bias −3 % and +5 %, scatter 9 % and
    13 %, the correlation −0.80 ± 0.04; this seed 12 % and 9 % off, −0.81)."""
    rng = np.random.default_rng(11)
    n = 30_000
    t = np.arange(n) / FS
    e = prefilter_apply(PF, _white(rng, R_TRUE, n))
    s_l = 2e-4
    n_l = rng.normal(0, s_l, n)
    # the laser motion's α̈ error: its noise differentiated twice (est. 3.2)
    d2 = np.gradient(np.gradient(n_l, 1 / FS), 1 / FS)
    e[:, 0] -= n_l
    e[:, 1] -= prefilter_apply(design("offline", FS, 4, 30.0), d2)
    for k, amp in ((1, 0.5), (2, 0.3)):  # lines 3–6 times the in-band noise
        e[:, 1] += amp * np.sqrt(R_TRUE[1, 1]) * np.sin(k * W * t + k)
        e[:, 0] += amp * np.sqrt(R_TRUE[0, 0]) * np.cos(k * W * t)
    got = noise.pseudo_noise_in_band(e, W * W, FS, REV, PF.cutoff_hz, s_l**2, FS)
    assert got is not None
    np.testing.assert_allclose(np.diag(got), np.diag(R_TRUE), rtol=0.15)
    rho = got[0, 1] / np.sqrt(got[0, 0] * got[1, 1])
    assert rho == pytest.approx(-0.80, abs=0.05)


def test_pseudo_noise_is_not_read_where_the_laser_hides_it():
    """A laser whose α̈ error is above the pseudo-measurements' everywhere in the band:
    no bin is read, and the caller keeps the sensors' propagated R."""
    rng = np.random.default_rng(3)
    e = prefilter_apply(PF, _white(rng, R_TRUE * 1e-6, 20_000))
    assert noise.pseudo_noise_in_band(e, W * W, FS, REV, PF.cutoff_hz, 1e-6, FS) is None


def test_the_flown_motion_is_what_both_systems_share():
    """A common broadband motion (1.4–2.2/rev) in both records; the accelerometers also
    hold a mode at 2.8/rev and the lasers a line at 3/rev of their own, and both a line
    at 4/rev locked to the azimuth but unrelated (the lasers' the smaller). The spectrum
    keeps the common motion (to 25 %), drops what one system alone shows, and holds no
    more of the locked lines than the smaller record shows."""
    rng = np.random.default_rng(5)
    n = 60_000
    t = np.arange(n) / FS
    spec = np.fft.rfft(rng.normal(size=n))
    f = np.fft.rfftfreq(n, 1 / FS)
    spec[(f < 1.4 * REV) | (f > 2.2 * REV)] = 0
    common = np.fft.irfft(spec, n) * 1e-3 / np.std(np.fft.irfft(spec, n))
    laser = common + rng.normal(0, 2e-4, n) + 3e-4 * np.sin(3 * W * t)
    accel = common + rng.normal(0, 5e-4, n) + 2e-3 * np.sin(2.8 * W * t) \
        + 1e-3 * np.sin(4 * W * t + 1.0)
    laser = laser + 2e-4 * np.sin(4 * W * t)
    fm, S = noise.motion_spectrum(laser, accel, FS, REV, 2 * (2e-4) ** 2 / FS, 5 * REV)
    df = fm[1] - fm[0]
    band = (fm > 1.5 * REV) & (fm < 2.1 * REV)
    assert S[band].sum() * df == pytest.approx(np.var(common) * 0.6 / 0.8, rel=0.25)
    for line in (2.8, 3.0):
        near = np.abs(fm - line * REV) < 0.1 * REV
        assert S[near].sum() * df < 0.02 * (3e-4) ** 2
    near = np.abs(fm - 4 * REV) < 0.1 * REV
    assert S[near].sum() * df <= 1.2 * (2e-4) ** 2 / 2


@pytest.mark.parametrize("motion", [False, True])
def test_estimator_variance_is_the_monte_carlo_of_the_smoother(motion):
    """The production filter and smoother fed the prefiltered pseudo-measurements'
    noise of R, the laser's white noise, and (``motion``) a flap line at 3/rev, above the
    prefilter's band, that only the lasers pass: the error variance of each state is
    est. 12.7's, to 6 % (measured 0.1–2.9 %)."""
    rng = np.random.default_rng(8 + motion)
    n, h = 120_000, 1 / FS
    R = np.zeros((4, 4))
    R[:2, :2] = R_TRUE
    R[2, 2] = 4e-8
    R[3, 3] = np.inf
    F, Q = kalman.jerk_model(h, 1200.0)
    t = np.arange(n) * h
    A, w3 = 2e-4 if motion else 0.0, 3 * W
    x = np.column_stack([A * np.sin(w3 * t), A * w3 * np.cos(w3 * t),
                         -A * w3 * w3 * np.sin(w3 * t)])
    z = np.full((n, 4), np.nan)
    z[:, :2] = prefilter_apply(PF, x[:, [0, 2]] + _white(rng, R_TRUE, n))
    z[:, 2] = x[:, 0] + rng.normal(0, np.sqrt(R[2, 2]), n)
    est = estimate(F, Q, R, z, h, True)
    mid = slice(n // 10, -n // 10)
    mc = np.var(est[mid] - x[mid], axis=0)
    fm = np.linspace(0, FS / 2, 40_001)
    S = np.zeros(fm.size)
    if motion:  # the line's power A²/2 over a few bins at 3/rev
        near = np.abs(fm - w3 / (2 * np.pi)) < 0.03
        S[near] = A * A / 2 / (near.sum() * (fm[1] - fm[0]))
    var = estimator_variance(F, Q, R, h, PF.sos, fm, S)
    np.testing.assert_allclose(var, mc, rtol=0.06)


def test_a_transient_in_the_window_is_not_taken_for_noise():
    """A step of the motion in the noise window (a flight's joint, a fault) is broadband:
    no median over bins rejects it, and the reading comes out orders of magnitude above
    the sensors' floors; the fit keeps the floors' R then (est. 6.1b). A clean window's
    reading stands."""
    from rascal_reduce.estimation.fits import plausible_in_band

    rng = np.random.default_rng(12)
    n = 30_000
    e = prefilter_apply(PF, _white(rng, R_TRUE, n))
    clean = noise.pseudo_noise_in_band(e, W * W, FS, REV, PF.cutoff_hz, 4e-8, FS)
    assert clean is not None and plausible_in_band(clean, R_TRUE)
    e[n // 2:, 0] += 0.05  # a 0.05-rad step in the pseudo-measured angle
    e[n // 2:, 1] += 5.0
    stepped = noise.pseudo_noise_in_band(e, W * W, FS, REV, PF.cutoff_hz, 4e-8, FS)
    assert stepped is not None and not plausible_in_band(stepped, R_TRUE)
    assert stepped[0, 0] > 100 * R_TRUE[0, 0]
