"""The floors of sim/floors.py, against closed forms and invariants.

Oracles: the derivative of a sinusoidal rate (closed form); on a simulated flight, whose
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
from rascal_reduce.sim.floors import consistent_truth, floors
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
