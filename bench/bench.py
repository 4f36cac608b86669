"""``make bench``: the project's benchmarks, all measured in one run, with public tools only.

Prints ratios measured in this run (so they hold when the machine's speed drifts) and
absolute figures for context. Sections grow with the issues:

* simulate: a 10-minute flight (1 kHz accelerometers, 500 Hz lasers), target ≤ 60 s;
* decode: JSON and protobuf reading speed against a bare decoder, and peak memory;
* calibration: held-out accuracy of orders 2, 3 and auto in the flight envelope;
* reduce: run speed against a bare decode, peak memory, filter cost against filterpy,
  scaling with flight length, and the accuracy table of docs/accuracy.md;
* streaming: peak memory of 5-minute, 30-minute and 2-hour flights, and the reduction's
  own cost in flight seconds per CPU second, from 1 minute to 2 hours;
* content: the reduction's cost per flight second when the measurement availability
  changes every revolution, against the same flight with steady availability;
* acceptance: the independent flights of ../shared/acceptance/ against their truth;
* ch10: a recorder's Chapter 10 file: the reader's and the import's MB/s, import + run
  against run, and the import's memory from 5 to 30 minutes;
* realtime: a 10-minute flight streamed through the real-time estimator in 10-ms
  blocks: the latency per block (median, 99.9th percentile) and its CPU, against the
  whole flight in long blocks (the run's own path).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _child_peak_rss_mb(code: str) -> tuple[float, str]:
    """Run ``code`` in a fresh interpreter; return its peak RSS (MB) and its stdout."""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, proc.stdout


def bench_simulate(minutes: float, out: Path) -> dict:
    code = f"""
import time, json
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation
cfg = load_config(shipped_config_path())
t0 = time.perf_counter()
sim = simulate_flight(cfg, SimulationOptions(duration_s={minutes * 60}, seed=1,
                                             scenario="maneuver"))
t1 = time.perf_counter()
write_simulation({str(out)!r}, sim, cfg, encoding="json", overwrite=True)
t2 = time.perf_counter()
print(json.dumps({{"simulate_s": t1 - t0, "write_s": t2 - t1, "total_s": t2 - t0}}))
"""
    rss, stdout = _child_peak_rss_mb(code)
    res = json.loads(stdout.strip().splitlines()[-1])
    res["peak_rss_mb"] = rss
    res["flight_minutes"] = minutes
    res["target_total_s"] = 60.0
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        results["simulate"] = bench_simulate(args.minutes, Path(tmp) / "sim")
        print(f"[simulate] {args.minutes:g}-min maneuver flight: "
              f"{results['simulate']['total_s']:.1f} s "
              f"(physics {results['simulate']['simulate_s']:.1f} s, "
              f"write {results['simulate']['write_s']:.1f} s), target <= 60 s; "
              f"peak RSS {results['simulate']['peak_rss_mb']:.0f} MB", flush=True)
        import importlib

        # each section: its module's run(), then its lines, prefixed with its name
        for name, kwargs in (("decode", {"minutes": args.minutes}), ("faults", {}),
                             ("calibration", {}), ("reduce", {"minutes": args.minutes}),
                             ("content", {}), ("streaming", {}), ("batch", {}),
                             ("acceptance", {}),
                             ("ch10", {}), ("realtime", {"minutes": args.minutes})):
            mod = importlib.import_module(f"bench_{name}")
            results[name] = mod.run(**kwargs)
            for line in mod.format_lines(results[name]):
                print(f"[{name}] {line}", flush=True)
        results["wall_s"] = time.perf_counter() - t
    out = Path("bench-results.json")
    out.write_text(json.dumps(results, indent=2))
    print(f"all figures written to {out}")


if __name__ == "__main__":
    main()
