"""The floors of sim/floors.py, against closed forms and invariants.

Oracles: the derivative of a sinusoidal rate (closed form); the Wiener floor of white noise
on a band-limited signal (closed form); on a simulated flight, whose
truth is self-consistent, a zero inconsistency; more information never raises the floor
(the accelerometers at every frequency against the rigid band only); and no reduction
beats the best linear estimate (the reduction's own score against the floor).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import load_calibration
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.floors import acceleration_floor, consistent_truth, floors
from rascal_reduce.sim.score import score_folder
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation


def test_consistent_truth_is_the_derivative_of_the_rate():
    """ζ̈ replaced by d/dt ζ̇: a sinusoid's derivative to the five-point difference's
    (ωh)⁴/30; white noise in the truth's ζ̈ column is gone; other columns untouched."""
    rng = np.random.default_rng(2)
    t_ns = np.arange(20_000, dtype=np.int64) * 1_000_000 + 10**15
    t = (t_ns - t_ns[0]) * 1e-9
    w = 27.0
    truth = pd.DataFrame({"t_ns": t_ns, "zeta_dot_1": 0.01 * w * np.cos(w * t),
                          "zeta_ddot_1": -0.01 * w * w * np.sin(w * t)
                          + rng.normal(0, 0.05, t.size),
                          "beta_dot_1": np.zeros(t.size), "beta_ddot_1": np.zeros(t.size)})
    out = consistent_truth(truth)
    want = -0.01 * w * w * np.sin(w * t)
    h = 1e-3
    assert np.max(np.abs(out["zeta_ddot_1"] - want)[2:-2]) < 7.29 * (w * h) ** 4 / 30 * 1.01
    np.testing.assert_array_equal(out["zeta_dot_1"], truth["zeta_dot_1"])
    # scattered times: second-order differences at the true times
    t_sc = t_ns + rng.integers(-50_000, 50_000, t.size)
    t_s = (t_sc - t_sc[0]) * 1e-9
    sc = truth.assign(t_ns=t_sc, zeta_dot_1=0.01 * w * np.cos(w * t_s))
    got = consistent_truth(sc)["zeta_ddot_1"].to_numpy()
    np.testing.assert_allclose(got[1:-1], -0.01 * w * w * np.sin(w * t_s[1:-1]), atol=2e-3)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, cli_reduce):
    """A 30-s manoeuvre, reduced from the CLI, scored, and its floors."""
    tmp = tmp_path_factory.mktemp("floors")
    cfg = load_config(shipped_config_path())
    sim = simulate_flight(cfg, SimulationOptions(duration_s=30.0, seed=4, scenario="maneuver"))
    d = write_simulation(tmp / "sim", sim, cfg)
    reduced = cli_reduce(d, d / "aircraft.toml", tmp)
    truth = pd.read_parquet(d / "truth.parquet")
    rev_hz = float(np.mean(truth["omega"])) / (2 * np.pi)
    fl = floors(read_flight(d / "flight.mcap"), cfg, load_calibration(tmp / "cal.toml"), truth,
                json.loads((d / "truth.json").read_text()), 2.5 * rev_hz)
    return score_folder(reduced, d, 4), fl


@pytest.mark.slow
def test_floors_on_a_self_consistent_truth(simulated):
    """The simulator's truth: no inconsistency (0.021 % of β̈ measured); the accelerometers
    at every frequency never raise the floor; nothing the reduction gives beats the best
    linear estimate."""
    s, fl = simulated
    for k in s.blades:
        for st in ("beta_ddot", "zeta_ddot"):
            assert fl.inconsistency[k][st] < 0.03, (k, st)  # measured 0.021 %
            assert 0 < fl.all_bands[k][st] <= fl.rigid_band[k][st] * 1.0001, (k, st)
            assert s.blades[k][st] >= 0.95 * fl.all_bands[k][st], (k, st)


def _band_limited(rng: np.random.Generator, n: int, fs: float, band_hz: float) -> np.ndarray:
    """Gaussian noise with a flat spectrum up to ``band_hz`` and none above, unit variance."""
    spec = np.fft.rfft(rng.normal(size=n))
    spec[np.fft.rfftfreq(n, 1 / fs) > band_hz] = 0
    x = np.fft.irfft(spec, n)
    return x / np.std(x)


def test_the_wiener_floor_of_white_noise_on_a_band_limited_signal():
    """The floor's closed form (issue 24, part 4). A signal of variance 1 flat up to B
    (one-sided density S₀ = 1/B), read by two sensors of unit gain with independent white
    noise of densities N₁, N₂, and no laser: the best linear estimate errs by
    E = 1/(1/S₀ + 1/N₁ + 1/N₂) per Hz inside B and nothing above, so the floor is
    ``100/√(1 + S₀/N₁ + S₀/N₂)`` % of the signal's RMS. With the sensors limited to B/2,
    the upper half is the prior's alone: ``100 √((E/S₀ + 1)/2)``. Both from samples through
    ``acceleration_floor`` (Welch, as a flight's), to 1 % (measured 0.1–0.4 %)."""
    rng = np.random.default_rng(21)
    fs, n, B, nper = 1000.0, 400_000, 40.0, 4000
    x = _band_limited(rng, n, fs, B)
    s1, s2 = 1.5, 3.0  # per-sample σ: densities 2σ²/fs
    res = np.vstack([rng.normal(0, s1, n), rng.normal(0, s2, n)])
    f = np.fft.rfftfreq(nper, 1 / fs)
    H = np.ones((f.size, 2))
    S0, N1, N2 = 1 / B, 2 * s1**2 / fs, 2 * s2**2 / fs
    E = 1 / (1 / S0 + 1 / N1 + 1 / N2)
    no_laser = np.full(f.size, np.inf)
    inc, rigid, every, spec = acceleration_floor(x, x, res, H, np.ones(f.size), no_laser, fs,
                                                 nper, fs)
    assert inc == 0.0
    assert rigid == pytest.approx(100 / np.sqrt(1 + S0 / N1 + S0 / N2), rel=0.01)
    assert every == pytest.approx(rigid, rel=1e-9)
    _, half, every_h, _ = acceleration_floor(x, x, res, H, np.ones(f.size), no_laser, fs, nper,
                                             B / 2)
    assert half == pytest.approx(100 * np.sqrt((E / S0 + 1) / 2), rel=0.01)
    assert every_h == pytest.approx(every, rel=1e-9)
    # a laser of density N_L and gain 1/ω² adds its information ω⁻⁴/N_L per frequency
    NL = 1e-9
    w = 2 * np.pi * np.maximum(f, f[1])
    _, with_laser, _, sp = acceleration_floor(x, x, res, H, 1 / w**2, np.full(f.size, NL), fs,
                                              nper, fs)
    inside = (f > 1) & (f < B - 1)
    want = 1 / (1 / S0 + 1 / N1 + 1 / N2 + 1 / (w**4 * NL))
    assert sp.band[inside].sum() == pytest.approx(want[inside].sum(), rel=0.02)  # 1.1 %
    assert with_laser < rigid
