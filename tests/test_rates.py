"""Every topic at its own rate, its samples scattered in time (issue 13, ICD section 3).

The simulator gives each sensor group its own rate and every sample ±15 % of a period of
scatter (the most the issue allows), stamped with its true time. The oracle is the truth:
the scale factors, the blade states and the absence of false alarms. And a quiet hover,
where a still blade must not look stuck.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rascal_reduce.estimation.reduce import ReduceOptions
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import fit_calibration, read_hangar_csv
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.products.folder import reduce_to_folder
from rascal_reduce.sim.score import score_folder
from rascal_reduce.sim.simulate import (
    SensorRates,
    SimulationOptions,
    simulate_flight,
    write_simulation,
)

CFG = load_config(shipped_config_path())

#: (rates, worst |k̂/k − 1| measured, worst β deg measured)
CASES = {
    "all-100": (SensorRates(100.0, 100.0, 100.0, 100.0), 0.00099, 0.0019),
    "accel-2k-laser-100": (SensorRates(2000.0, 100.0, 263.0, 50.0), 0.00052, 0.0030),
    "laser-2k-accel-263": (SensorRates(263.0, 2000.0, 1000.0, 100.0), 0.00077, 0.0011),
}


def _reduce(tmp: Path, opt: SimulationOptions):
    sim = simulate_flight(CFG, opt)
    d = write_simulation(tmp / "sim", sim, CFG)
    cal = fit_calibration(read_hangar_csv(d / "hangar.csv"))
    reduce_to_folder(tmp / "out", read_flight(d / "flight.mcap"), CFG, cal, ReduceOptions(),
                     overwrite=False, plots=False)
    return score_folder(tmp / "out", d, CFG.n_blades)


@pytest.mark.parametrize("name", [n if n == "all-100" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(CASES)])
def test_any_rates_with_scatter(name: str, tmp_path: Path) -> None:
    """Scale factors within ±0.5 % at every rate, near what was measured; flap within
    0.005°; no fault reported (none injected)."""
    rates, sf_measured, beta_measured = CASES[name]
    s = _reduce(tmp_path, SimulationOptions(duration_s=20.0, seed=5, scenario="maneuver",
                                            rates=rates, timing_scatter=0.15))
    sf = max(abs(v) for d in s.scale_factor_error.values() for v in d.values())
    assert sf <= min(0.005, 1.25 * sf_measured), (name, sf)
    beta = max(r["beta"] for r in s.blades.values())
    assert beta <= min(0.005, 1.25 * beta_measured), (name, beta)
    assert s.false_alarm_s == 0.0


@pytest.mark.slow
def test_quiet_hover_flags_nothing(tmp_path: Path) -> None:
    """A minute of quiet hover (the lag still to 3e-4 rad at 1/rev) with the default
    scatter: not one fault, and the states within what was measured (β 0.0008°, ζ and θ
    0.0012°, scale factors 0.14 %: little excitation to fit them by)."""
    s = _reduce(tmp_path, SimulationOptions(duration_s=60.0, seed=8, scenario="hover"))
    assert s.coverage == [] and s.false_alarm_s == 0.0
    for k, r in s.blades.items():
        assert r["beta"] < 0.0011 and r["zeta"] < 0.0015 and r["theta"] < 0.0015, k
    sf = max(abs(v) for d in s.scale_factor_error.values() for v in d.values())
    assert sf < 0.0018


@pytest.mark.slow
def test_an_azimuth_gap_at_a_slow_encoder_rate_is_a_dropout_not_a_wrong_turn(tmp_path: Path
                                                                           ) -> None:
    """A 100-Hz encoder (the ICD allows any rate) loses 0.2 s, 0.86 of a revolution: the
    turns cannot be counted across it. The gap is a dropout of every blade's
    accelerometers (channel ``azimuth``) from the last sample before it to the first
    after, with a warning, and the tip-path plane is NaN there; the flight's scale factors
    stay right (an 8-s manoeuvre: measured within 0.15 %, 0.06 % without the gap).
    (Issue 26's mutation run: the unwrapping had bridged 30 encoder periods, 0.3 s here;
    the turn it lost made every scale factor implausible, 0.006 to -0.0001,
    and excluded every accelerometer.)"""
    import json

    import numpy as np
    import pandas as pd

    from rascal_reduce.estimation.rotor import unwrap_gap_s
    from rascal_reduce.flightlog import schemas

    assert unwrap_gap_s(27.0) == pytest.approx(np.pi / 54.0)  # a quarter turn: 58 ms
    sim = simulate_flight(CFG, SimulationOptions(
        duration_s=8.0, seed=5, scenario="maneuver", rates=SensorRates(1000.0, 500.0, 100.0,
                                                                        200.0)))
    t, f = sim.series[schemas.AZIMUTH_TOPIC]
    s = (t - t[0]) * 1e-9
    keep = (s < 4.0) | (s > 4.2)
    sim.series[schemas.AZIMUTH_TOPIC] = (t[keep], {k: v[keep] for k, v in f.items()})
    before, after = int(t[keep][s[keep] < 4.0][-1]), int(t[keep][s[keep] > 4.2][0])
    d = write_simulation(tmp_path / "sim", sim, CFG)
    cal = fit_calibration(read_hangar_csv(d / "hangar.csv"))
    reduce_to_folder(tmp_path / "out", read_flight(d / "flight.mcap"), CFG, cal,
                     ReduceOptions(), overwrite=False, plots=False)
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert doc["faults"] == [{"blade": k, "sensor": "accel", "channel": "azimuth",
                              "start_ns": before, "end_ns": after, "kind": "dropout"}
                             for k in range(1, 5)]
    [w] = [w for w in doc["warnings"] if "/rotor/azimuth" in w]
    assert w.startswith("SensorFaultWarning") and "1 gap(s)" in w and "58 ms" in w
    tpp = pd.read_parquet(tmp_path / "out" / "tpp.parquet")
    inside = (tpp["t_ns"] > before) & (tpp["t_ns"] < after)
    assert inside.sum() > 150 and tpp.loc[inside, "beta_1c"].isna().all()
    assert tpp.loc[~inside, "beta_1c"].notna().mean() > 0.99
    sc = score_folder(tmp_path / "out", d, CFG.n_blades)
    sf = max(abs(v) for dd in sc.scale_factor_error.values() for v in dd.values())
    assert sf < 0.002, sf  # measured 0.0015 (0.0006 without the gap)
