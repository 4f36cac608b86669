"""Simulator truth (docs/physics.md section 4): exact derivatives and physical sizes."""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.sim.motion import MotionModel
from rascal_reduce.sim.scenarios import LAG_MODE_PER_REV, make_profile


def _model(scenario="maneuver", duration=40.0, seed=3):
    rng = np.random.default_rng(seed)
    return MotionModel.from_profile(make_profile(scenario, duration, rng), 4, rng)


def _d(f, t, h=1e-4):
    """8th-order central first derivative."""
    c = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    return sum(ci * f(t + (i - 4) * h) for i, ci in enumerate(c) if ci) / h


@pytest.mark.parametrize("k", [1, 3])
def test_truth_derivatives_are_exact(k):
    m = _model()
    t = np.linspace(1.0, 39.0, 301)
    b = m.blade(t, k)
    for name in ("beta", "zeta"):
        num = _d(lambda tt, name=name: getattr(m.blade(tt, k), name), t)
        np.testing.assert_allclose(getattr(b, f"{name}_dot"), num, atol=1e-9)
        num2 = _d(lambda tt, name=name: getattr(m.blade(tt, k), f"{name}_dot"), t)
        np.testing.assert_allclose(getattr(b, f"{name}_ddot"), num2, atol=1e-7)
    rot = m.rotor(t)
    np.testing.assert_allclose(_d(lambda tt: m.rotor(tt).psi, t), rot.omega, rtol=1e-9)
    np.testing.assert_allclose(_d(lambda tt: m.rotor(tt).omega, t), rot.omega_dot, atol=1e-8)


def test_sizes_follow_the_physics_checklist():
    # checklist: beta ~ 0.06 +- 0.03 at 1/rev, zeta ~ 0.02 +- 0.005, theta ~ 0.17-0.35
    m = _model("nominal", 120.0, seed=5)
    t = np.arange(100.0, 119.0, 1e-3)  # cruise
    b = m.blade(t, 1)
    assert 0.04 < b.beta.mean() < 0.07
    assert 0.02 < (b.beta.max() - b.beta.min()) / 2 < 0.05
    assert 0.015 < b.zeta.mean() < 0.035
    assert 0.10 < b.theta.min() and b.theta.max() < 0.40


def test_maneuver_droops_the_rotor_and_rings_the_lag_mode():
    m = _model("maneuver", 60.0, seed=2)
    t = np.arange(0.0, 60.0, 1e-3)
    rot = m.rotor(t)
    droop = 1 - rot.omega.min() / np.median(rot.omega)
    assert 0.015 < droop < 0.03
    # lag regressive mode: a spectral peak at 0.27/rev in the rotating frame after the pull-up
    z = m.blade(t, 2).zeta
    sel = (t > 18.5) & (t < 34.0)
    zz = z[sel] - np.polyval(np.polyfit(t[sel], z[sel], 2), t[sel])
    f = np.fft.rfftfreq(zz.size, 1e-3)
    spec = np.abs(np.fft.rfft(zz * np.hanning(zz.size)))
    per_rev = f * 2 * np.pi / np.median(rot.omega)
    band = (per_rev > 0.1) & (per_rev < 0.6)
    assert abs(per_rev[band][np.argmax(spec[band])] - LAG_MODE_PER_REV) < 0.03
