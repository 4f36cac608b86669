"""Benchmark: memory that does not grow with the flight, and the reduction's own cost
(issue 15; ``docs/architecture.md`` "Memory", ``docs/accuracy.md`` "Memory").

Long flights are made of 5-minute ``maneuver`` tiles of the project's simulator (seeds
1, 2, …), one after the other at the same rates (4 blades, accelerometers 1 kHz, lasers
500 Hz, JSON): a 2-hour flight simulated whole would need about 15 GB. At a join the
blades' motion jumps (the tiles are independent flights), which the reduction sees as a
transient, as it would a real one. Measured in one run:

1. **memory**: the peak proportional set size of the process tree of
   ``rascal-reduce run FLIGHT --no-plots`` (the run and its forked workers, sampled every
   50 ms: ``bench_reduce._run_sampling_pss``) on 5-minute, 30-minute and 2-hour flights.
   Target: 30 min ≤ 1.5 × 5 min.
2. **cost**: CPU seconds of ``reduce_flight`` alone (read excluded, one process,
   ``workers=1``, spilled as ``run`` spills), on 1-minute to 2-hour flights: flight
   seconds per CPU second (target ≥ 150 for 4 blades at 1 kHz) and seconds per flight
   minute (target: within 15 % from 1 minute to 2 hours).

Run ``python bench/bench_streaming.py``; :func:`run` returns the numbers as a dict.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_reduce import _cli, _run_sampling_pss  # noqa: E402

TILE_S = 300.0
MEMORY_MINUTES = (5, 30, 120)
COST_MINUTES = (1, 5, 30, 120)
TARGETS = {"pss_30_over_5": 1.5, "flight_s_per_cpu_s": 150.0, "cost_spread": 0.15}

_TILED = r"""
import sys
import numpy as np
from rascal_reduce.flightlog.writer import FlightWriter
from rascal_reduce.physics.config import load_config, shipped_config_path, to_toml
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight
out, minutes, tile_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
cfg = load_config(shipped_config_path())
total_s = minutes * 60.0
n_tiles = int(np.ceil(total_s / tile_s - 1e-9))
last = {}
with FlightWriter(out + "/flight.mcap", metadata={"flight_id": f"tiled-{minutes:g}min"}) as w:
    for i in range(n_tiles):
        dur = min(tile_s, total_s - i * tile_s)
        sim = simulate_flight(cfg, SimulationOptions(duration_s=dur, seed=1 + i,
                                                     scenario="maneuver"))
        shift = int(round(i * tile_s * 1e9))
        t_lo = min(int(t[0]) for t, _ in sim.series.values())
        for a in range(t_lo, t_lo + int(dur * 1e9) + 10**9, 10**10):  # 10-s segments
            seg = {}
            for topic, (t, fields) in sim.series.items():
                i0, i1 = np.searchsorted(t, [a, a + 10**10])
                ts = t[i0:i1] + shift
                keep = ts > last.get(topic, -1)  # strictly after the previous tile's
                if keep.any():
                    seg[topic] = (ts[keep], {f: v[i0:i1][keep] for f, v in fields.items()})
                    last[topic] = int(ts[keep][-1])
            if seg:
                w.write_segment(seg)
        del sim
open(out + "/aircraft.toml", "w").write(to_toml(cfg))
"""

_COST = r"""
import json, sys, tempfile, time
from pathlib import Path
from rascal_reduce.core.spill import Spill
from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
from rascal_reduce.physics.config import load_config
cal = load_calibration(shipped_calibration_path())
out = {}
for folder in sys.argv[1:]:
    cfg = load_config(Path(folder) / "aircraft.toml")
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        spill = Spill(tmp)
        flight = read_flight(Path(folder) / "flight.mcap", spill=spill)
        c0, w0 = time.process_time(), time.perf_counter()
        r = reduce_flight(flight, cfg, cal, ReduceOptions(workers=1), sink=lambda c: None,
                          spill=spill)
        out[folder] = [time.process_time() - c0, time.perf_counter() - w0, r.duration_s]
        del flight, r
print(json.dumps(out))
"""


def tiled_flight(out: Path, minutes: float) -> Path:
    """A ``minutes``-long flight of 5-minute simulated tiles (see the module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-c", _TILED, str(out), str(minutes), str(TILE_S)],
                   check=True, capture_output=True, text=True)
    return out


def memory(flights: dict[int, Path]) -> dict:
    """Section 1."""
    res: dict = {}
    for m, d in flights.items():
        t = time.perf_counter()
        _, peak = _run_sampling_pss([*_cli(), "run", str(d / "flight.mcap"), "--config",
                                     str(d / "aircraft.toml"), "--out", str(d / "out"),
                                     "--no-plots", "--overwrite"])
        res[str(m)] = {"peak_tree_pss_mib": round(peak / 2**20, 1),
                       "run_s": round(time.perf_counter() - t, 2),
                       "file_mib": round((d / "flight.mcap").stat().st_size / 2**20, 1)}
    five, thirty = res["5"]["peak_tree_pss_mib"], res["30"]["peak_tree_pss_mib"]
    res["pss_30_over_5"] = round(thirty / five, 3)
    res["pss_120_over_5"] = round(res["120"]["peak_tree_pss_mib"] / five, 3)
    res["target"] = TARGETS["pss_30_over_5"]
    res["met"] = thirty / five <= TARGETS["pss_30_over_5"]
    return res


def cost(flights: dict[int, Path]) -> dict:
    """Section 2, in one child process with one BLAS thread (as the CLI sets)."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    proc = subprocess.run([sys.executable, "-c", _COST, *(str(d) for d in flights.values())],
                          capture_output=True, text=True, check=True, env=env)
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    res: dict = {"per_flight": {}}
    for m, d in flights.items():
        cpu_s, wall_s, dur_s = got[str(d)]
        res["per_flight"][str(m)] = {"cpu_s": round(cpu_s, 2), "wall_s": round(wall_s, 2),
                                     "flight_s_per_cpu_s": round(dur_s / cpu_s, 1),
                                     "cpu_s_per_flight_minute": round(cpu_s / (dur_s / 60), 3)}
    per_min = [v["cpu_s_per_flight_minute"] for v in res["per_flight"].values()]
    res["spread"] = round(max(per_min) / min(per_min) - 1.0, 3)
    res["flight_s_per_cpu_s"] = min(v["flight_s_per_cpu_s"] for v in res["per_flight"].values())
    res["targets"] = {"flight_s_per_cpu_s": TARGETS["flight_s_per_cpu_s"],
                      "spread": TARGETS["cost_spread"]}
    res["met_rate"] = res["flight_s_per_cpu_s"] >= TARGETS["flight_s_per_cpu_s"]
    res["met_spread"] = res["spread"] <= TARGETS["cost_spread"]
    return res


def run() -> dict:
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rascal-bench-streaming-") as tmp_s:
        tmp = Path(tmp_s)
        t0 = time.perf_counter()
        flights = {m: tiled_flight(tmp / f"tiled-{m}", m)
                   for m in sorted(set(MEMORY_MINUTES) | set(COST_MINUTES))}
        res: dict = {"simulate_s": round(time.perf_counter() - t0, 1)}
        res["memory"] = memory({m: flights[m] for m in MEMORY_MINUTES})
        res["cost"] = cost({m: flights[m] for m in COST_MINUTES})
    res["wall_s"] = round(time.perf_counter() - t, 1)
    return res


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format_lines(res: dict) -> list[str]:
    m, c = res["memory"], res["cost"]
    peaks = ", ".join(f"{k} min {m[k]['peak_tree_pss_mib']:.0f} MiB ({m[k]['run_s']:.0f} s)"
                      for k in map(str, MEMORY_MINUTES))
    lines = [f"memory: `run --no-plots` peak PSS of the process tree: {peaks}; "
             f"30 min / 5 min {m['pss_30_over_5']:.2f} (target <= {m['target']:g}, "
             f"{_met(m['met'])}), 2 h / 5 min {m['pss_120_over_5']:.2f}"]
    per = ", ".join(f"{k} min {v['cpu_s']:.1f} CPU-s ({v['flight_s_per_cpu_s']:.0f} flight-s "
                    f"per CPU-s)" for k, v in c["per_flight"].items())
    lines.append(f"cost: reduce_flight alone (read excluded, one process): {per}")
    lines.append(f"cost: slowest {c['flight_s_per_cpu_s']:.0f} flight-s per CPU-s (target >= "
                 f"{c['targets']['flight_s_per_cpu_s']:g}, {_met(c['met_rate'])}); CPU-s per "
                 f"flight-minute spread {100 * c['spread']:.1f} % from 1 min to 2 h (target "
                 f"<= {100 * c['targets']['spread']:g} %, {_met(c['met_spread'])})")
    lines.append(f"(tiled flights simulated in {res['simulate_s']:.0f} s; section "
                 f"{res['wall_s']:.0f} s)")
    return lines


if __name__ == "__main__":
    r = run()
    for line in format_lines(r):
        print(line)
