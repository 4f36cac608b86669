"""Flight content: the reduction's cost when the measurement availability changes every
revolution, against the same flight with steady availability (issue 25).

Two pairs of simulated flights, each pair identical but for the availability:

* ``edge``: a sustained climb at high collective whose feathering passes the hangar grid
  and its margin every revolution (the short hangar run), against the same flight
  calibrated over a hangar run that covers it (lasers always inside);
* ``toggle``: blade 1's ``d2`` lost over a quarter of every revolution, against the same
  flight without it;
* ``blade_out``: blade 3's laser topic missing for the whole flight (its angles rebuilt
  from the other blades, its accelerometers uncalibrated and so out of the tip-path
  plane: three blades in it at every sample), against the same flight with it.

Each flight is reduced in-process with one worker (``reduce_flight``, reading and
writing excluded), best of 3, CPU seconds per flight second; the ratio is the target
(at most 1.15). ``.venv/bin/python bench/bench_content.py`` prints the lines alone.
"""

from __future__ import annotations

import json
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.flightlog.schemas import laser_topic
from rascal_reduce.physics.calibration import Calibration, fit_calibration, read_hangar_csv
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

DURATION_S = 120.0
TARGET = 1.15


def _cpu_per_flight_s(d: Path, repeats: int = 3, drop: str | None = None
                      ) -> tuple[float, int]:
    cfg = load_config(d / "aircraft.toml")
    flight = read_flight(d / "flight.mcap")
    if drop is not None:  # a topic the recorder lost for the whole flight
        flight = replace(flight, topics={t: v for t, v in flight.topics.items() if t != drop})
    cal = fit_calibration_of(d)
    best = float("inf")
    not_inside = 0
    for _ in range(repeats):
        t0 = time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            red = reduce_flight(flight, cfg, cal, ReduceOptions(workers=1))
        best = min(best, time.process_time() - t0)
        not_inside = sum(c["laser_extrapolated"] + c["laser_outside_envelope"]
                         for c in red.laser_counts.values())
    return best / DURATION_S, not_inside


def fit_calibration_of(d: Path) -> Calibration:
    """The flight's own hangar run fitted, as ``calibrate fit`` does."""
    return fit_calibration(read_hangar_csv(d / "hangar.csv"))


def run() -> dict:
    cfg = load_config(shipped_config_path())
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="rascal-bench-content-") as tmp:
        pairs = {
            "edge": (SimulationOptions(duration_s=DURATION_S, seed=2, scenario="edge"),
                     SimulationOptions(duration_s=DURATION_S, seed=2, scenario="edge",
                                       short_hangar=False)),
            "toggle": (SimulationOptions(duration_s=DURATION_S, seed=2, scenario="maneuver",
                                         laser_toggle=True),
                       SimulationOptions(duration_s=DURATION_S, seed=2, scenario="maneuver")),
        }
        for name, (changing, steady) in pairs.items():
            out = {}
            for kind, opt in (("changing", changing), ("steady", steady)):
                d = write_simulation(Path(tmp) / f"{name}-{kind}", simulate_flight(cfg, opt),
                                     cfg)
                out[kind], out[f"{kind}_laser_samples_not_inside"] = _cpu_per_flight_s(d)
            out["ratio"] = out["changing"] / out["steady"]
            res[name] = out
        # the toggle pair's steady flight again, without blade 3's lasers
        d = Path(tmp) / "toggle-steady"
        out = {"steady": res["toggle"]["steady"],
               "steady_laser_samples_not_inside": res["toggle"][
                   "steady_laser_samples_not_inside"]}
        out["changing"], out["changing_laser_samples_not_inside"] = _cpu_per_flight_s(
            d, drop=laser_topic(3))
        out["ratio"] = out["changing"] / out["steady"]
        res["blade_out"] = out
    return res


def format_lines(res: dict) -> list[str]:
    lines = []
    for name, r in res.items():
        ok = "met" if r["ratio"] <= TARGET else "NOT met"
        what = ("blade 3's lasers lost for the whole flight" if name == "blade_out"
                else "availability changing every revolution")
        lines.append(
            f"{name}: reduce_flight CPU s per flight-second, {what} {r['changing']:.4f} "
            f"({r['changing_laser_samples_not_inside']} laser samples outside the grid), "
            f"steady {r['steady']:.4f}: ratio {r['ratio']:.2f} "
            f"(target <= {TARGET}, {ok}); {1 / r['changing']:.0f} and {1 / r['steady']:.0f} "
            "flight-s per CPU-s")
    return lines


if __name__ == "__main__":
    r = run()
    print(json.dumps(r, indent=2))
    print("\n".join(format_lines(r)))
