"""Benchmark: a campaign batch (``rascal-reduce batch``, ``docs/campaign.md``).

Eight simulated 2-minute ``maneuver`` flights (seeds 1–8, JSON), reduced by the
``batch`` command as a whole process:

1. with ``--workers 1`` and with ``--workers 2``, into fresh folders: the speed-up of two
   local workers on this 2-core machine. Target ≥ 1.7×;
2. again with everything up to date: the rerun's wall time against the first run's.
   Target < 5 %;
3. each flight's peak RSS (its ``run`` child, measured by ``wait4``), the largest of them
   reported against one flight's decoded data: bounded by one flight's needs.

Run ``python bench/bench_batch.py``; :func:`run` returns the numbers and
:func:`format_lines` prints them with their targets.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLIGHTS, MINUTES = 8, 2.0
TARGETS = {"speedup": 1.7, "rerun_fraction": 0.05}

_SIMULATE = r"""
import sys
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation
cfg = load_config(shipped_config_path())
for seed in range(1, int(sys.argv[2]) + 1):
    sim = simulate_flight(cfg, SimulationOptions(duration_s=float(sys.argv[3]) * 60, seed=seed,
                                                 scenario="maneuver"))
    write_simulation(f"{sys.argv[1]}/sim{seed}", sim, cfg, overwrite=True)
"""


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("rascal-reduce")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rascal_reduce"]


def _batch(campaign: Path, out: Path, aircraft: Path, *extra: str) -> float:
    t = time.perf_counter()
    subprocess.run([*_cli(), "batch", str(campaign), "--out", str(out), "--config",
                    str(aircraft), "--no-plots", *extra], check=True, capture_output=True)
    return time.perf_counter() - t


def run() -> dict:
    import pandas as pd

    with tempfile.TemporaryDirectory(prefix="rascal-bench-batch-") as tmp_s:
        tmp = Path(tmp_s)
        subprocess.run([sys.executable, "-c", _SIMULATE, str(tmp), str(FLIGHTS), str(MINUTES)],
                       check=True, capture_output=True)
        camp = tmp / "campaign"
        camp.mkdir()
        for seed in range(1, FLIGHTS + 1):
            (tmp / f"sim{seed}" / "flight.mcap").rename(camp / f"F{seed:03d}.mcap")
        aircraft = tmp / "sim1" / "aircraft.toml"
        one = _batch(camp, tmp / "out1", aircraft, "--workers", "1")
        two = _batch(camp, tmp / "out2", aircraft, "--workers", "2")
        rerun = _batch(camp, tmp / "out2", aircraft, "--workers", "2")
        t = pd.read_parquet(tmp / "out2" / "campaign.parquet")
        first = pd.read_parquet(tmp / "out1" / "campaign.parquet")
        statuses = sorted(set(t["status"]))
        peak = float(first["peak_rss_mb"].max())
        from rascal_reduce.flightlog.reader import read_flight

        fl = read_flight(camp / "F001.mcap", workers=1)
        decoded_mb = sum(td.t_ns.nbytes + sum(v.nbytes for v in td.fields.values())
                         for td in fl.topics.values()) / 2**20
    return {"flights": FLIGHTS, "minutes": MINUTES, "one_worker_s": round(one, 2),
            "two_workers_s": round(two, 2), "speedup": round(one / two, 3),
            "rerun_s": round(rerun, 2), "rerun_fraction": round(rerun / two, 4),
            "rerun_statuses": statuses, "peak_rss_mb_per_flight": round(peak, 1),
            "decoded_mb_per_flight": round(decoded_mb, 1),
            "mean_wall_s_per_flight": round(float(first["wall_s"].mean()), 2),
            "met": {"speedup": one / two >= TARGETS["speedup"],
                    "rerun": rerun / two < TARGETS["rerun_fraction"]}}


def format_lines(r: dict) -> list[str]:
    def ok(b: bool) -> str:
        return "met" if b else "NOT met"

    return [
        f"{r['flights']} flights of {r['minutes']:g} min: 1 worker {r['one_worker_s']:.1f} s, "
        f"2 workers {r['two_workers_s']:.1f} s: speed-up {r['speedup']:.2f}x (target >= "
        f"{TARGETS['speedup']:g}x, {ok(r['met']['speedup'])})",
        f"rerun, everything up to date ({', '.join(r['rerun_statuses'])}): "
        f"{r['rerun_s']:.2f} s = {100 * r['rerun_fraction']:.1f} % of the first run "
        f"(target < {100 * TARGETS['rerun_fraction']:.0f} %, {ok(r['met']['rerun'])})",
        f"per flight: peak RSS of its run {r['peak_rss_mb_per_flight']:.0f} MB at most, "
        f"{r['peak_rss_mb_per_flight'] / r['decoded_mb_per_flight']:.1f}x its decoded data "
        f"({r['decoded_mb_per_flight']:.0f} MiB); mean wall {r['mean_wall_s_per_flight']:.1f} s",
    ]


if __name__ == "__main__":
    res = run()
    for line in format_lines(res):
        print(line)
