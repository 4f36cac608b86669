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
