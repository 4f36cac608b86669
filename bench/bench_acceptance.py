"""Acceptance figures: the independent flights of ``../shared/acceptance/`` (issue 13).

Each case is reduced from the CLI as a user would (``calibrate fit`` on its hangar CSV,
``run`` with its aircraft TOML) and scored against its truth by the README's rules
(``rascal_reduce.sim.score``). Beside each blade's β̈ and ζ̈ are their floors
(``rascal_reduce.sim.floors``): the best linear estimate with the accelerometers in the
rigid-blade band, the same with them at every frequency, and the share of the truth's
acceleration that its own rate does not hold.
``docs/accuracy.md`` quotes these lines; ``.venv/bin/python bench/bench_acceptance.py``
prints them alone.
"""

from __future__ import annotations

import io
import json
import tempfile
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pandas as pd

from rascal_reduce.cli import main as cli_main
from rascal_reduce.estimation.reduce import OFFLINE_CUTOFF_PER_REV
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import load_calibration
from rascal_reduce.physics.config import load_config
from rascal_reduce.sim.floors import floors
from rascal_reduce.sim.score import ACCELERATIONS, ANGLES, score_folder, sigma_calibration

ACCEPTANCE = Path(__file__).resolve().parents[2] / "shared" / "acceptance"
CASES = ("a1-maneuver", "a2-rascal263-protobuf", "a3-hover")
TARGETS = {"beta": 0.005, "zeta": 0.005, "theta": 0.005, "beta_dot": 0.003,
           "zeta_dot": 0.002, "beta_ddot": 2.0, "zeta_ddot": 8.0}


def _floors(reduced: Path, src: Path) -> dict[str, dict[str, list[float]]]:
    """Per acceleration, per blade: the truth's inconsistency, the rigid-band floor and the
    all-bands floor (sim/floors.py), in % of the truth's RMS."""
    truth = pd.read_parquet(src / "truth.parquet")
    rev_hz = float(np.mean(truth["omega"])) / (2 * np.pi)
    fl = floors(read_flight(src / "flight.mcap"), load_config(src / "aircraft.toml"),
                load_calibration(reduced.parent / "cal.toml"), truth,
                json.loads((src / "truth.json").read_text()), OFFLINE_CUTOFF_PER_REV * rev_hz)
    return {st: {"inconsistency": [fl.inconsistency[k][st] for k in sorted(fl.rigid_band)],
                 "rigid_band": [fl.rigid_band[k][st] for k in sorted(fl.rigid_band)],
                 "all_bands": [fl.all_bands[k][st] for k in sorted(fl.rigid_band)]}
            for st in ACCELERATIONS}


def run() -> dict:
    res: dict = {}
    if not ACCEPTANCE.is_dir():
        return {"missing": str(ACCEPTANCE)}
    with tempfile.TemporaryDirectory(prefix="rascal-bench-acceptance-") as d:
        for name in CASES:
            src, out = ACCEPTANCE / name, Path(d) / name
            out.mkdir()
            t0 = time.perf_counter()
            err = io.StringIO()
            with redirect_stderr(err), redirect_stdout(io.StringIO()):
                rc = cli_main(["-q", "calibrate", "fit", str(src / "hangar.csv"), "--out",
                               str(out / "cal.toml")]) or cli_main(
                    ["-q", "run", str(src / "flight.mcap"), "--config",
                     str(src / "aircraft.toml"), "--calibration", str(out / "cal.toml"),
                     "--out", str(out / "reduced"), "--no-plots"])
            if rc:
                raise RuntimeError(f"{name}: exit {rc}: {err.getvalue()}")
            s = score_folder(out / "reduced", src, 4)
            sc = sigma_calibration(pd.read_parquet(out / "reduced" / "blades.parquet"),
                                   pd.read_parquet(src / "truth.parquet"), 4)
            res[name] = {
                "sigma": {st: (sc.within_2sigma[st], sc.median_ratio[st])
                          for st in sc.within_2sigma},
                "seconds": time.perf_counter() - t0,
                "worst": {st: max(s.blades[k][st] for k in s.blades) for st in TARGETS},
                "per_blade": {st: [s.blades[k][st] for k in sorted(s.blades)]
                              for st in ACCELERATIONS},
                "floors": _floors(out / "reduced", src),
                "scale_factor_pct": 100 * max(abs(v) for c in s.scale_factor_error.values()
                                              for v in c.values()),
                "bias_m_s2": max(abs(v) for c in s.bias_error_m_s2.values()
                                 for v in c.values()),
                "tpp_deg": max(s.tpp_deg.values()),
                "coverage": [c["coverage"] for c in s.coverage],
                "false_alarm_s": s.false_alarm_s,
                "during_fault_deg": {f"{k}/{st}": v for (k, st), v in
                                     s.during_fault_deg.items()},
            }
    return res


def format_lines(res: dict) -> list[str]:
    if "missing" in res:
        return [f"skipped: {res['missing']} is not here"]
    lines = []
    for name, r in res.items():
        cells = []
        for st, v in r["worst"].items():
            unit = "deg" if st in ANGLES else ("%" if st in ACCELERATIONS else "rad/s")
            ok = "met" if v <= TARGETS[st] else "NOT met"
            cells.append(f"{st} {v:.4g} {unit} ({ok})")
        lines.append(f"{name}: worst blade " + ", ".join(cells))
        for st, fl in r["floors"].items():
            got = " ".join(f"{v:.2f}" for v in r["per_blade"][st])
            lines.append(
                f"{name}: {st} per blade {got} %; floors: rigid band "
                + " ".join(f"{v:.2f}" for v in fl["rigid_band"]) + ", all bands "
                + " ".join(f"{v:.2f}" for v in fl["all_bands"]) + ", of which the truth's "
                "own inconsistency " + " ".join(f"{v:.2f}" for v in fl["inconsistency"]))
        lines.append(f"{name}: ratio to the rigid-band floor, blades 1-4 (issue 24's target "
                     "1.15): " + "; ".join(
                         f"{st} " + " ".join(f"{v / fl:.2f}" for v, fl in zip(
                             r["per_blade"][st], r["floors"][st]["rigid_band"], strict=True))
                         for st in r["floors"]))
        cov = min(r["coverage"]) if r["coverage"] else float("nan")
        lines.append(f"{name}: scale factors {r['scale_factor_pct']:.3f} % (target 0.5), biases "
                     f"{r['bias_m_s2']:.3f} m/s2 (target 0.1), tpp {r['tpp_deg']:.4f} deg "
                     f"(target 0.005), faults covered {100 * cov:.0f} % at least, false "
                     f"alarms {r['false_alarm_s']:.2f} s; {r['seconds']:.1f} s to reduce")
        lines.append(f"{name}: σ columns, share within ±2σ and median |e|/σ (target 90-99 %; "
                     "for angles also 0.45-0.9): " + ", ".join(
                         f"{st} {100 * w:.1f} % {m:.2f}" for st, (w, m) in r["sigma"].items()))
    return lines


if __name__ == "__main__":
    r = run()
    print(json.dumps(r, indent=2))
    print("\n".join(format_lines(r)))
