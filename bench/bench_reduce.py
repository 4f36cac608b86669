"""Benchmark: speed, memory, filter cost, scaling and accuracy of the reduction.

All figures are measured in one run, with public tools only (``docs/accuracy.md``):

1. **speed**: wall time (median of 3, interleaved with the baseline) of the whole process
   ``rascal-reduce run FLIGHT --out X --no-plots --overwrite`` on a 10-minute ``maneuver``
   JSON flight (1 kHz accelerometers, 500 Hz lasers), against a *bare decode* process:
   ``mcap``'s ``iter_messages`` + ``orjson.loads`` per message, one ``np.array`` per field
   and message, concatenated per topic. Target: run/bare ≤ 2.0 (issue 25, on a 10-min
   manoeuvring flight; issue 15 had asked 1.3 and was blocked).
2. **memory**: the peak, over the run, of the *process tree's* proportional set size (PSS,
   ``/proc/PID/smaps_rollup`` of the run and of its forked workers, sampled every 50 ms; PSS
   counts a page shared by k processes 1/k times, so the inherited flight is counted
   once), against the decoded data (``t_ns`` and value arrays of every topic), absolute
   and above an interpreter-plus-imports baseline. Target ≤ 4×. The run's own peak RSS
   (``VmHWM``) is reported beside it.
3. **filterpy**: per-step cost of ``run_filter`` + ``rts_smooth`` (200 000 steps) against
   filterpy's ``KalmanFilter.batch_filter`` + ``rts_smoother`` (20 000 steps) on a 3-state
   jerk block with a real reduction's R; the two must agree to 1e-6. Target ≥ 100×.
4. **scaling**: in-process ``reduce_flight`` (read excluded) of 1, 2, 4 and 8-minute
   flights, seconds per flight-minute, in one process (the target: max/min within 20 %)
   and with the default worker processes (reported).
5. **accuracy**: 120 s ``maneuver`` and ``nominal`` flights (seed 3), first and last 1 s
   excluded; worst-blade RMS error of the offline smoother, the causal filter and the
   laser-only smoother against the simulator's truth; scale factors; delays.

Run ``python bench/bench_reduce.py [minutes]``; :func:`run` returns the numbers as a dict
and :func:`format_lines` prints them with their targets.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

DEG = 180.0 / np.pi
EDGE_S = 1.0  # excluded at each end of the accuracy flights
ACCURACY_SEED = 3
ACCURACY_S = 120.0
SCALING_MINUTES = (1, 2, 4, 8)

#: targets (offline estimates; the causal filter and the laser-only smoother are reported
#: for comparison)
TARGETS: dict[str, Any] = {
    "run_over_bare": 2.0,
    "rss_ratio": 4.0,
    "filterpy_speedup": 100.0,
    "scaling_spread": 0.20,
    "beta": 0.01, "zeta": 0.01, "theta": 0.01,  # deg
    "beta_dot": 0.005, "zeta_dot": 0.005,  # rad/s
    "beta_ddot": 3.0, "zeta_ddot": 10.0,  # % of the truth RMS
    "scale_factor_pct": 1.0,
    "offline_delay_ms": 1.0,
    "causal_delay_ms": (45.0, 55.0),  # "about 50 ms": 50 ± 5
}
QUANTITIES = (("beta", "deg"), ("zeta", "deg"), ("theta", "deg"), ("beta_dot", "rad/s"),
              ("zeta_dot", "rad/s"), ("beta_ddot", "%"), ("zeta_ddot", "%"))


# --------------------------------------------------------------------------- helpers


def _py(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          check=True)


_SIMULATE = r"""
import sys
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation
out, duration_s, seed, scenario = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
cfg = load_config(shipped_config_path())
sim = simulate_flight(cfg, SimulationOptions(duration_s=duration_s, seed=seed, scenario=scenario))
write_simulation(out, sim, cfg, encoding="json", overwrite=True)
"""


def _simulate(out: Path, duration_s: float, seed: int, scenario: str) -> Path:
    """Simulate a flight in a child process (the simulator's peak memory stays there)."""
    _py(_SIMULATE, str(out), str(duration_s), str(seed), scenario)
    return out


def _status_kib_code(key: str) -> str:
    return (f"next(int(l.split()[1]) for l in open('/proc/self/status') "
            f"if l.startswith('{key}:'))")


#: the bare decoder: per message orjson, one np.array per field, concatenated per topic
_BARE = r"""
import sys, orjson, numpy as np
from mcap.reader import make_reader
parts = {}
with open(sys.argv[1], "rb") as f:
    for _schema, channel, message in make_reader(f).iter_messages():
        d = orjson.loads(message.data)
        for k, v in d.items():
            if k != "t0_ns":
                parts.setdefault((channel.topic, k), []).append(np.array(v, dtype=float))
arrays = {k: np.concatenate(v) for k, v in parts.items()}
print(sum(a.size for k, a in arrays.items() if k[1] != "dt_ns"))
"""

#: the CLI's own entry point, reporting its peak RSS at exit
_RUN_HWM = r"""
import atexit, sys
def _report():
    hwm = """ + _status_kib_code("VmHWM") + r"""
    sys.stderr.write(f"\nVMHWM_KIB {hwm}\n")
atexit.register(_report)
from rascal_reduce.cli import console_main
sys.argv = ["rascal-reduce", *sys.argv[1:]]
console_main()
"""

_IMPORTS_HWM = r"""
import rascal_reduce.cli, rascal_reduce.estimation.reduce
import rascal_reduce.products.folder, rascal_reduce.products.pipeline
import numpy, scipy.signal, pyarrow
print(""" + _status_kib_code("VmHWM") + r""")
"""

_DECODED_BYTES = r"""
import sys
from rascal_reduce.flightlog.reader import read_flight
fl = read_flight(sys.argv[1])
print(sum(td.t_ns.nbytes + sum(v.nbytes for v in td.fields.values())
          for td in fl.topics.values()))
"""


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants (from ``/proc/PID/task/*/children``)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                todo.extend(int(c) for c in task.read_text().split())
            except OSError:
                pass
    return out


def _pss_bytes(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _run_sampling_pss(cmd: list[str], period_s: float = 0.05) -> tuple[str, int]:
    """Run ``cmd``; return its stderr and the peak PSS of its process tree."""
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, sum(_pss_bytes(p) for p in _tree(proc.pid)))
            time.sleep(period_s)
        if proc.returncode != 0:
            raise subprocess.CalledProcessError(proc.returncode, cmd)
        err.seek(0)
        return err.read(), peak


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("rascal-reduce")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rascal_reduce"]


# --------------------------------------------------------------------------- 1–2


def speed_and_memory(tmp: Path, minutes: float, repeat: int = 3) -> dict:
    """Sections 1 and 2 on one simulated ``maneuver`` flight."""
    t = time.perf_counter()
    flight = _simulate(tmp / "speed", minutes * 60, 1, "maneuver") / "flight.mcap"
    sim_s = time.perf_counter() - t
    out = tmp / "speed-out"
    run_cmd = [*_cli(), "run", str(flight), "--out", str(out), "--no-plots", "--overwrite"]
    bare_cmd = [sys.executable, "-c", _BARE, str(flight)]
    runs: list[float] = []
    bares: list[float] = []
    for i in range(repeat):  # interleaved, alternating which goes first, against drift
        pair = ((bare_cmd, bares), (run_cmd, runs))
        for cmd, acc in pair if i % 2 == 0 else pair[::-1]:
            t = time.perf_counter()
            subprocess.run(cmd, capture_output=True, text=True, check=True)
            acc.append(time.perf_counter() - t)
    run_s, bare_s = statistics.median(runs), statistics.median(bares)
    speed = {
        "flight_minutes": minutes, "file_bytes": flight.stat().st_size,
        "simulate_s": round(sim_s, 2),
        "run_s": [round(x, 3) for x in runs], "bare_s": [round(x, 3) for x in bares],
        "run_median_s": round(run_s, 3), "bare_median_s": round(bare_s, 3),
        "run_over_bare": round(run_s / bare_s, 3),
        "target": TARGETS["run_over_bare"],
        "met": run_s / bare_s <= TARGETS["run_over_bare"],
    }

    # the same run once more, for its memory; ``-v -v`` logs the stage times
    stderr, tree_pss = _run_sampling_pss([sys.executable, "-c", _RUN_HWM, "-v", "-v", "run",
                                          str(flight), "--out", str(out), "--no-plots",
                                          "--overwrite"])
    rss = int(stderr.rsplit("VMHWM_KIB", 1)[1].split()[0]) * 1024
    speed["stage_log"] = [ln.removeprefix("rascal-reduce: ") for ln in stderr.splitlines()
                          if ln.startswith("rascal-reduce: ") and re.search(r"\d s\b", ln)]
    base = int(_py(_IMPORTS_HWM).stdout.split()[-1]) * 1024
    decoded = int(_py(_DECODED_BYTES, str(flight)).stdout.split()[-1])
    ratio, over = tree_pss / decoded, (tree_pss - base) / decoded
    memory = {
        "decoded_bytes": decoded, "run_peak_tree_pss_bytes": tree_pss,
        "run_peak_rss_bytes": rss, "imports_peak_rss_bytes": base,
        "rss_ratio": round(ratio, 3), "rss_over_imports_ratio": round(over, 3),
        "parent_rss_ratio": round(rss / decoded, 3),
        "target": TARGETS["rss_ratio"],
        "met": ratio <= TARGETS["rss_ratio"],
        "met_over_imports": over <= TARGETS["rss_ratio"],
    }
    return {"speed": speed, "memory": memory}


# --------------------------------------------------------------------------- 3


def filterpy_ratio(R: np.ndarray, n_ours: int = 200_000, n_filterpy: int = 20_000,
                   repeat: int = 5) -> dict:
    """Per-step cost of our filter + smoother against filterpy's, on one 3-state block."""
    from filterpy.kalman import KalmanFilter, rts_smoother

    from rascal_reduce.estimation.kalman import jerk_model, rts_smooth, run_filter, steady_state

    dt_s, omega_rad_s = 1e-3, 27.0
    F, Q = jerk_model(dt_s, 480.0)
    H = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    rng = np.random.default_rng(5)
    t = np.arange(n_ours) * dt_s
    w = omega_rad_s
    # β = β0 + β1c cos ψ + β2s sin 2ψ: a 1/rev flapping with some 2/rev
    beta = 0.06 + 0.03 * np.cos(w * t) + 0.005 * np.sin(2 * w * t)
    beta_ddot = -w**2 * 0.03 * np.cos(w * t) - 4 * w**2 * 0.005 * np.sin(2 * w * t)
    z = np.column_stack([beta, beta_ddot, beta]) + rng.multivariate_normal(np.zeros(3), R,
                                                                           n_ours)
    x0 = np.array([0.09, 0.01 * w, -w**2 * 0.03])
    ss = steady_state(F, Q, H, R)

    fr = run_filter(F, Q, H, R, z, x0)  # warm-up (gain cache)
    ours = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fr = run_filter(F, Q, H, R, z, x0)
        sm = rts_smooth(F, Q, H, R, fr)
        ours.append(time.perf_counter() - t0)

    m = n_filterpy
    kf = KalmanFilter(dim_x=3, dim_z=3)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    kf.x = x0.copy()  # filterpy 2.0: 1-D state
    kf.P = ss.P_filt.copy()
    t0 = time.perf_counter()
    mu, cov, _, _ = kf.batch_filter(z[:m])
    t1 = time.perf_counter()
    xs, _, _, _ = rts_smoother(mu, cov, [F] * m, [Q] * m)
    t2 = time.perf_counter()

    # the common stretch: all of it for the filter; for the smoother, all but the last 3 s,
    # where filterpy's smoother (20 000 steps) lacks the future our 200 000 steps have
    tail = 3000
    d_filter = np.abs(mu - fr.x[:m]).max(axis=0)
    d_smooth = np.abs(xs[:m - tail] - sm.x[:m - tail]).max(axis=0)
    if not (np.all(d_filter <= 1e-6) and np.all(d_smooth <= 1e-6)):
        raise AssertionError(f"filterpy and rascal_reduce disagree: filter {d_filter}, "
                             f"smoother {d_smooth}")
    ours_step = min(ours) / n_ours
    fp_step = (t2 - t0) / m
    return {
        "steps_ours": n_ours, "steps_filterpy": m, "q": 480.0, "dt_s": dt_s,
        "R": R.tolist(),
        "ours_ns_per_step": round(ours_step * 1e9, 1),
        "filterpy_ns_per_step": round(fp_step * 1e9, 1),
        "filterpy_filter_ns_per_step": round((t1 - t0) / m * 1e9, 1),
        "filterpy_smoother_ns_per_step": round((t2 - t1) / m * 1e9, 1),
        "speedup": round(fp_step / ours_step, 1),
        "max_abs_diff_filter": d_filter.tolist(),
        "max_abs_diff_smoother": d_smooth.tolist(),
        "target": TARGETS["filterpy_speedup"],
        "met": fp_step / ours_step >= TARGETS["filterpy_speedup"],
    }


# --------------------------------------------------------------------------- 4


_SCALING = r"""
import json, logging, sys, time
from pathlib import Path
stages = []
class _Stages(logging.Handler):
    def emit(self, record):
        if "pass A" in record.getMessage():
            stages.append(record.getMessage())
_log = logging.getLogger("rascal_reduce.estimation.reduce")
_log.setLevel(logging.DEBUG)
_log.addHandler(_Stages())
from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
from rascal_reduce.physics.config import load_config
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
repeat, workers = int(sys.argv[1]), int(sys.argv[2])
cal = load_calibration(shipped_calibration_path())
out = {}
for folder in sys.argv[3:]:
    cfg = load_config(Path(folder) / "aircraft.toml")
    flight = read_flight(Path(folder) / "flight.mcap")
    best, stage = float("inf"), ""
    for _ in range(repeat):
        stages.clear()
        t0 = time.perf_counter()
        r = reduce_flight(flight, cfg, cal, ReduceOptions(workers=workers))
        dt = time.perf_counter() - t0
        if dt < best:
            best, stage = dt, (stages[-1] if stages else "")
        del r
    out[folder] = [best, stage]
    del flight
print(json.dumps(out))
"""


def scaling(tmp: Path, minutes: tuple[int, ...] = SCALING_MINUTES, repeat: int = 3) -> dict:
    """Seconds of ``reduce_flight`` per flight-minute (best of ``repeat``; read excluded).

    The flights are simulated first; a child process then reads each and times
    ``reduce_flight`` on it, in-process, with one BLAS thread as the CLI sets: once in one
    process (``workers=1``: the algorithm's own scaling, and how a batch runs each
    flight), which the target applies to, and once with the default worker processes,
    whose fixed cost per flight (forking five stages) is reported beside it.
    """
    folders = {m: _simulate(tmp / f"scale-{m}", m * 60.0, 1, "maneuver") for m in minutes}
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    res: dict = {"repeat": repeat, "target": TARGETS["scaling_spread"]}
    for label, workers in (("one_process", 1), ("default_workers", 0)):
        proc = subprocess.run([sys.executable, "-c", _SCALING, str(repeat), str(workers),
                               *(str(f) for f in folders.values())],
                              capture_output=True, text=True, check=True, env=env)
        got = json.loads(proc.stdout.strip().splitlines()[-1])
        secs = {str(m): round(got[str(f)][0], 3) for m, f in folders.items()}
        per_min = {str(m): round(got[str(f)][0] / m, 4) for m, f in folders.items()}
        spread = max(per_min.values()) / min(per_min.values()) - 1.0
        # t = fixed + slope · minutes: separates a per-flight cost from the per-minute one
        slope, fixed = np.polyfit(np.array(minutes, float), np.array(list(secs.values())), 1)
        res[label] = {"reduce_s": secs, "s_per_flight_minute": per_min,
                      "spread": round(spread, 3), "fit_fixed_s": round(float(fixed), 3),
                      "fit_s_per_minute": round(float(slope), 4),
                      "stages": {str(m): got[str(f)][1] for m, f in folders.items()}}
    res["spread"] = res["one_process"]["spread"]
    res["met"] = res["spread"] <= TARGETS["scaling_spread"]
    return res


# --------------------------------------------------------------------------- 5


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(a**2)))


def accuracy_one(folder: Path) -> tuple[dict, np.ndarray]:
    """The accuracy figures of one simulated flight; also blade 1's flap R (for 3)."""
    import pyarrow.parquet as pq

    from rascal_reduce.estimation.align import delay_ms
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config

    cfg = load_config(folder / "aircraft.toml")
    cal = load_calibration(shipped_calibration_path())
    flight = read_flight(folder / "flight.mcap")
    off = reduce_flight(flight, cfg, cal, ReduceOptions(mode="offline", baseline=True))
    cau = reduce_flight(flight, cfg, cal, ReduceOptions(mode="causal"))
    del flight
    truth = pq.read_table(folder / "truth.parquet").to_pandas()
    true_sf = json.loads((folder / "truth.json").read_text())["accelerometers"]

    t_ns = off.column("t_ns")
    if not np.array_equal(t_ns, cau.column("t_ns")):
        raise AssertionError("offline and causal time bases differ")
    dt_s = float(np.median(np.diff(t_ns))) * 1e-9
    keep = (t_ns >= t_ns[0] + EDGE_S * 1e9) & (t_ns <= t_ns[-1] - EDGE_S * 1e9)
    # times from the flight's first row, in int64 before float64 (1e18 ns has 256 ns steps)
    t_rel = (t_ns - t_ns[0]).astype(float)
    tt = (truth["t_ns"].to_numpy() - t_ns[0]).astype(float)

    def true_col(name: str) -> np.ndarray:
        return np.interp(t_rel, tt, truth[name].to_numpy())

    engines = {"offline": (off, ""), "causal": (cau, ""), "laser_only": (off, "laser_only_")}
    res: dict = {e: {} for e in engines}
    blades = range(1, cfg.n_blades + 1)
    for q, unit in QUANTITIES:
        for eng, (red, prefix) in engines.items():
            if eng == "laser_only" and q == "theta":
                continue  # θ comes from the lasers alone in every estimate
            worst, worst_k = -1.0, 0
            for k in blades:
                tru = true_col(f"{q}_{k}")[keep]
                err = _rms(red.column(f"{prefix}{q}_{k}")[keep] - tru)
                if unit == "deg":
                    err *= DEG
                elif unit == "%":
                    err *= 100.0 / _rms(tru)
                if err > worst:
                    worst, worst_k = err, k
            res[eng][q] = {"value": worst, "blade": worst_k, "unit": unit}

    sf_err = {f"{k}/{c}": 100.0 * abs(e.scale_factor / true_sf[str(k)][c]["scale_factor"] - 1)
              for k, chans in off.accel_errors.items() for c, e in chans.items()}
    worst_sf = max(sf_err, key=lambda key: sf_err[key])
    beta_true = {k: true_col(f"beta_{k}")[keep] for k in blades}
    off_delay = {str(k): delay_ms(beta_true[k], off.column(f"beta_{k}")[keep], dt_s)
                 for k in blades}
    cau_delay_truth = {str(k): delay_ms(beta_true[k], cau.column(f"beta_{k}")[keep], dt_s)
                       for k in blades}
    res.update({
        "scale_factor_worst_err_pct": sf_err[worst_sf], "scale_factor_worst": worst_sf,
        "offline_delay_ms": off_delay,
        "offline_delay_worst_abs_ms": max(abs(v) for v in off_delay.values()),
        "causal_delay_ms_vs_lasers": cau.causal_delay_ms,
        "causal_delay_ms_vs_truth": cau_delay_truth,
        "process_jerk_psd": off.noise.process_jerk_psd,
    })
    return res, np.asarray(off.noise.R[1]["flap"], dtype=float)


def accuracy(tmp: Path) -> tuple[dict, np.ndarray]:
    out: dict = {"duration_s": ACCURACY_S, "seed": ACCURACY_SEED, "edge_s": EDGE_S}
    R = np.diag([1e-6, 1.0, 2e-9])
    for scenario in ("maneuver", "nominal"):
        d = _simulate(tmp / f"acc-{scenario}", ACCURACY_S, ACCURACY_SEED, scenario)
        out[scenario], r = accuracy_one(d)
        if scenario == "maneuver":
            R = r
    return out, R


# --------------------------------------------------------------------------- run


def run(minutes: float = 10) -> dict:
    """All five sections in one run; see the module docstring."""
    t = time.perf_counter()
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="rascal-bench-reduce-") as tmp_s:
        tmp = Path(tmp_s)
        res.update(speed_and_memory(tmp, minutes))
        res["accuracy"], R = accuracy(tmp)
        # the block's three rows with the laser inside the grid (the extrapolated row's R
        # is the fourth)
        res["filterpy"] = filterpy_ratio(np.asarray(R)[:3, :3])
        res["scaling"] = scaling(tmp)
    res["wall_s"] = round(time.perf_counter() - t, 1)
    return res


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format_lines(res: dict) -> list[str]:
    """Each figure with its target and whether it is met, for ``make bench``."""
    lines = []
    s = res["speed"]
    lines.append(f"speed: {s['flight_minutes']:g}-min maneuver JSON flight: `rascal-reduce run` "
                 f"{s['run_median_s']:.2f} s, bare decode {s['bare_median_s']:.2f} s (medians "
                 f"of {len(s['run_s'])}), ratio run/bare {s['run_over_bare']:.2f} "
                 f"(target <= {s['target']:g}, {_met(s['met'])})")
    if s.get("stage_log"):
        lines.append("speed: stages of the memory run: " + "; ".join(s["stage_log"]))
    m = res["memory"]
    lines.append(f"memory: run peak PSS of the process tree (the run and its workers) "
                 f"{m['run_peak_tree_pss_bytes'] / 2**20:.0f} MiB = "
                 f"{m['rss_ratio']:.2f}x the decoded arrays "
                 f"({m['decoded_bytes'] / 2**20:.0f} MiB) (target <= {m['target']:g}x, "
                 f"{_met(m['met'])}); above the imports baseline "
                 f"({m['imports_peak_rss_bytes'] / 2**20:.0f} MiB) "
                 f"{m['rss_over_imports_ratio']:.2f}x ({_met(m['met_over_imports'])}); "
                 f"the run's own peak RSS {m['run_peak_rss_bytes'] / 2**20:.0f} MiB "
                 f"({m['parent_rss_ratio']:.2f}x)")
    f = res["filterpy"]
    lines.append(f"filterpy: ours {f['ours_ns_per_step']:.0f} ns/step "
                 f"({f['steps_ours']} steps), filterpy batch_filter + rts_smoother "
                 f"{f['filterpy_ns_per_step'] / 1e3:.1f} us/step ({f['steps_filterpy']} steps): "
                 f"{f['speedup']:.0f}x faster (target >= {f['target']:g}x, {_met(f['met'])}); "
                 f"max |difference| filter {max(f['max_abs_diff_filter']):.1e}, smoother "
                 f"{max(f['max_abs_diff_smoother']):.1e} (asserted <= 1e-6)")
    c = res["scaling"]
    for label, what in (("one_process", "one process (target)"),
                        ("default_workers", "default worker processes")):
        d = c[label]
        per = ", ".join(f"{k} min {v:.3f}" for k, v in d["s_per_flight_minute"].items())
        verdict = (f" (target <= {100 * c['target']:.0f} %, {_met(c['met'])})"
                   if label == "one_process" else "")
        lines.append(f"scaling, {what}: reduce_flight s per flight-minute: {per}; spread "
                     f"max/min {100 * d['spread']:.1f} %{verdict}; linear fit "
                     f"{d['fit_fixed_s']:.2f} s per flight + {d['fit_s_per_minute']:.3f} s "
                     "per minute")
    a = res["accuracy"]
    for scenario in ("maneuver", "nominal"):
        r = a[scenario]
        head = f"accuracy {scenario} ({a['duration_s']:g} s, seed {a['seed']})"
        for q, unit in QUANTITIES:
            o = r["offline"][q]
            fmt = ".2f" if unit == "%" else ".4f"
            parts = [f"offline {o['value']:{fmt}} (blade {o['blade']})",
                     f"causal {r['causal'][q]['value']:{fmt}}"]
            if q in r["laser_only"]:
                parts.append(f"laser-only {r['laser_only'][q]['value']:{fmt}}")
            lines.append(f"{head}: {q} RMS error [{unit}], worst blade: {', '.join(parts)}; "
                         f"target offline <= {TARGETS[q]:g}, "
                         f"{_met(o['value'] <= TARGETS[q])}")
        sf = r["scale_factor_worst_err_pct"]
        lines.append(f"{head}: scale factor worst |error| {sf:.3f} % ({r['scale_factor_worst']}) "
                     f"(target <= {TARGETS['scale_factor_pct']:g} %, "
                     f"{_met(sf <= TARGETS['scale_factor_pct'])})")
        od = r["offline_delay_worst_abs_ms"]
        lines.append(f"{head}: offline smoothed beta delay vs truth, worst blade |{od:.3f}| ms "
                     f"(target <= {TARGETS['offline_delay_ms']:g} ms, "
                     f"{_met(od <= TARGETS['offline_delay_ms'])})")
        cd = r["causal_delay_ms_vs_lasers"]
        lo, hi = TARGETS["causal_delay_ms"]
        cdt = statistics.median(r["causal_delay_ms_vs_truth"].values())
        lines.append(f"{head}: causal delay vs lasers {cd:.1f} ms (vs truth, median over blades "
                     f"{cdt:.1f} ms) (target about 50: {lo:g}..{hi:g} ms, "
                     f"{_met(lo <= cd <= hi)})")
    return lines


if __name__ == "__main__":
    result = run(float(sys.argv[1]) if len(sys.argv) > 1 else 10)
    print(json.dumps(result, indent=2))
    for line in format_lines(result):
        print(line)
