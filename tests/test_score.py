"""``sim.score`` on a reduction whose summary has a channel it could not fit."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from rascal_reduce.sim.score import score

STATES = ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot")


def test_a_channel_not_fitted_scores_nan_and_the_others_as_before() -> None:
    """summary.json writes a scale factor or bias it could not fit as null: that channel's
    errors are NaN, the other channels' the estimate against the truth (k 1.1 against 1.0:
    +10 %; b 0.25 against 0.1 m/s²: +0.15), and the states scored as ever (an estimate
    equal to the truth: 0°)."""
    rng = np.random.default_rng(7)
    t = np.arange(0, 10_000_000_000, 10_000_000, dtype=np.int64)
    truth = {"t_ns": t, "psi": np.mod(27.0 * t * 1e-9, 2 * np.pi), "omega": np.full(t.size, 27.0)}
    for k in (1, 2, 3):
        for st in STATES:
            truth[f"{st}_{k}"] = rng.normal(0.0, 0.01, t.size) + 0.05
    tr = pd.DataFrame(truth)
    blades = tr.drop(columns=["psi", "omega"])
    summary = {"accelerometers": {"1": {"f1": {"scale_factor": None, "bias_m_s2": None},
                                        "f2": {"scale_factor": 1.1, "bias_m_s2": 0.25}}},
               "faults": []}
    truth_summary = {"accelerometers": {"1": {"f1": {"scale_factor": 1.0, "bias_m_s2": 0.0},
                                              "f2": {"scale_factor": 1.0, "bias_m_s2": 0.1}}},
                     "faults": []}
    s = score(blades, pd.DataFrame(), summary, tr, truth_summary, 3)
    assert math.isnan(s.scale_factor_error[1]["f1"]) and math.isnan(s.bias_error_m_s2[1]["f1"])
    assert s.scale_factor_error[1]["f2"] == 1.1 - 1.0
    assert s.bias_error_m_s2[1]["f2"] == 0.25 - 0.1
    assert all(v == 0.0 for k in s.blades for st, v in s.blades[k].items()
               if st in ("beta", "zeta", "theta", "beta_dot", "zeta_dot"))
