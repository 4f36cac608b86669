"""Benchmark: the real-time estimator as a flight computer runs it (issue 27;
``docs/estimation.md`` §13.4).

A 10-minute ``maneuver`` flight of the project's simulator (4 blades, accelerometers
1 kHz, lasers 500 Hz, timing scatter) is reduced with ``--mode realtime`` (its models
identified from the recorded past); the same set-up then takes the flight as a stream
of 10-ms blocks, each with the samples received in it. Measured in one run:

* the latency of each block (wall clock of :meth:`.stream.Stream.push`): median and
  99.9th percentile, against the target of 2 ms; and its CPU time per block. The cyclic
  garbage collector is off during the loop, as in a real-time loop (the stream makes no
  reference cycles: the count after the loop is printed), and BLAS on one thread
  (``threadpoolctl``). Between
  blocks, :meth:`.stream.Stream.prepare` solves the next identification's gains ahead
  (a flight computer's background work), timed apart;
* the stream's cost against the whole flight in long blocks (the ``run`` path), as a
  ratio, and the largest difference between the two (angles, rates, accelerations).

Run ``python bench/bench_realtime.py``; :func:`run` returns the numbers as a dict.
"""

from __future__ import annotations

import gc
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

TARGET_P999_MS = 2.0
BLOCK_NS = 10_000_000


def run(minutes: float = 10.0) -> dict:
    from rascal_reduce.estimation import stream
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.flightlog.writer import FlightWriter
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight

    cfg = load_config(shipped_config_path())
    cal = load_calibration(shipped_calibration_path())
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_flight(cfg, SimulationOptions(duration_s=minutes * 60, seed=5,
                                                     scenario="maneuver"))
        path = Path(tmp) / "f.mcap"
        with FlightWriter(path, encoding="protobuf") as w:
            w.write_segment(sim.series)
        del sim
        flight = read_flight(path)
    got: dict = {}
    whole = stream.whole_flight

    def capture(su, fl, rows):  # the set-up and the rows the reduction used
        got["su"], got["rows"] = su, rows
        tic = time.perf_counter()
        got["est"] = whole(su, fl, rows)
        got["whole_s"] = time.perf_counter() - tic
        return got["est"]

    made = stream.setup

    def remember(*args, **kwargs):  # the models, to set the stream up afresh
        got["setup_args"] = (args, kwargs)
        return made(*args, **kwargs)

    stream.whole_flight, stream.setup = capture, remember
    try:
        tic = time.perf_counter()
        reduce_flight(flight, cfg, cal, ReduceOptions(mode="realtime"))
        run_s = time.perf_counter() - tic
    finally:
        stream.whole_flight, stream.setup = whole, made
    rows, want = got["rows"], got["est"]
    args, kwargs = got["setup_args"]
    s = stream.Stream(stream.setup(*args, **kwargs))  # no gain solved yet
    b0 = time.process_time()
    before_flight = s.prepare()  # the tracks' gains and the first models', before the flight
    before_s = time.process_time() - b0
    # BLAS on one thread, as a flight computer's loop would have it: with its pool free,
    # 61 of a 1-minute flight's 5 700 blocks woke its threads (CPU 13 ms in 5 ms of
    # wall), the largest block 7.4-8.3 ms against 5.4-6.0 ms pinned. Set before the
    # collector is frozen and given back after the count, so that its own objects are
    # not counted as the stream's
    blas = threadpool_limits(limits=1, user_api="blas")
    gc.collect()
    gc.freeze()  # the flight's arrays out of the collector's way, as a real-time loop would
    # and the cyclic collector off during the loop, as a real-time loop would: the stream
    # makes no reference cycles (counted below), so reference counting frees every block's
    # garbage; with it on, its full collections over the kept estimates took single blocks
    # to 24–40 ms on a 2.5-minute flight (7 ms at most without)
    gc.disable()
    wall, cpu, out = [], [], []
    solved, background = 0, 0.0
    for samples, block_rows in stream.replay(flight, rows, BLOCK_NS):
        c0, w0 = time.process_time(), time.perf_counter()
        out.append(s.push(samples, block_rows))
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        b0 = time.process_time()
        solved += s.prepare()  # between blocks: the next models' gains
        background += time.process_time() - b0
    gc.enable()
    cycles = gc.collect()  # what reference counting could not free: the stream's cycles
    gc.unfreeze()
    blas.restore_original_limits()
    wall_ms, cpu_ms = np.array(wall) * 1e3, np.array(cpu) * 1e3
    diff = [0.0, 0.0, 0.0]
    for k in want.states:
        for axis in ("flap", "lag"):
            d = np.abs(np.vstack([o.states[k][axis][0] for o in out])
                       - want.states[k][axis][0])
            diff = [max(diff[j], float(np.nanmax(d[:, j]))) for j in range(3)]
    return {"flight_minutes": minutes, "blocks": int(wall_ms.size),
            "block_ms": BLOCK_NS * 1e-6,
            "latency_median_ms": float(np.median(wall_ms)),
            "latency_p999_ms": float(np.percentile(wall_ms, 99.9)),
            "latency_max_ms": float(wall_ms.max()),
            "cpu_median_ms": float(np.median(cpu_ms)), "cpu_mean_ms": float(cpu_ms.mean()),
            "stream_s": float(wall_ms.sum() * 1e-3), "whole_s": got["whole_s"],
            "run_s": run_s, "max_diff": diff, "target_p999_ms": TARGET_P999_MS,
            "background_gains": solved, "background_cpu_s": background,
            "preflight_gains": before_flight, "preflight_cpu_s": before_s,
            "cycles_left": cycles}


def format_lines(r: dict) -> list[str]:
    ok = "met" if r["latency_p999_ms"] <= r["target_p999_ms"] else "NOT met"
    return [
        f"{r['flight_minutes']:g}-min flight, 4 blades, {r['blocks']} blocks of "
        f"{r['block_ms']:g} ms: latency median {r['latency_median_ms']:.2f} ms, 99.9th "
        f"percentile {r['latency_p999_ms']:.2f} ms (target <= {r['target_p999_ms']:g} ms: "
        f"{ok}), max {r['latency_max_ms']:.1f} ms; CPU per block median "
        f"{r['cpu_median_ms']:.2f} ms, mean {r['cpu_mean_ms']:.2f} ms; gains solved ahead: "
        f"{r['preflight_gains']} before the flight ({r['preflight_cpu_s']:.1f} s CPU), "
        f"between blocks "
        f"{r['background_gains']} gains of the next models solved ahead "
        f"({r['background_cpu_s']:.1f} s CPU); the cyclic collector off during the loop, "
        f"{r['cycles_left']} objects in reference cycles left after it",
        f"the stream {r['stream_s']:.1f} s against the whole flight in long blocks "
        f"{r['whole_s']:.1f} s (ratio {r['stream_s'] / r['whole_s']:.1f}); largest "
        f"difference: angles {r['max_diff'][0]:.1e} rad, rates {r['max_diff'][1]:.1e} "
        f"rad/s, accelerations {r['max_diff'][2]:.1e} rad/s²; the whole run "
        f"(identification included) {r['run_s']:.0f} s",
    ]


if __name__ == "__main__":
    res = run(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
    print("\n".join(format_lines(res)))
    print(json.dumps(res))
