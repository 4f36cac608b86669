"""Acceptance figures: the independent flights of ``../shared/acceptance/`` (issue 13).

Each case is reduced from the CLI as a user would (``calibrate fit`` on its hangar CSV,
``run`` with its aircraft TOML) and scored against its truth by the README's rules
(``rascal_reduce.sim.score``). Alongside the README's score, β̇, β̈ and ζ̈ are also
scored against the truth band-limited to 2.5/rev (a zero-phase order-16 Butterworth): the
rigid-blade band of ICD section 2, what any estimator that respects it can reach.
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
from scipy import signal

from rascal_reduce.cli import main as cli_main
from rascal_reduce.sim.score import ACCELERATIONS, ANGLES, score_folder

ACCEPTANCE = Path(__file__).resolve().parents[2] / "shared" / "acceptance"
CASES = ("a1-maneuver", "a2-rascal263-protobuf", "a3-hover")
TARGETS = {"beta": 0.005, "zeta": 0.005, "theta": 0.005, "beta_dot": 0.003,
           "zeta_dot": 0.002, "beta_ddot": 2.0, "zeta_ddot": 8.0}


def _band_limited(reduced: Path, src: Path) -> dict[str, float]:
    """Worst blade of β̇ (rad/s), β̈ and ζ̈ (% of the raw truth's RMS) against the truth
    low-passed at 2.5/rev, the first and last 2 s out (fault windows kept: no case but a1
    has any, and there they are the lasers')."""
    b = pd.read_parquet(reduced / "blades.parquet")
    tr = pd.read_parquet(src / "truth.parquet")
    t, tt = b["t_ns"].to_numpy(), tr["t_ns"].to_numpy()
    fs = 1e9 / float(np.median(np.diff(tt)))
    rev_hz = float(np.mean(tr["omega"])) / (2 * np.pi)
    sos = signal.butter(16, 2.5 * rev_hz, fs=fs, output="sos")
    faults = json.loads((src / "truth.json").read_text())["faults"]
    out = {}
    for st in ("beta_dot", "beta_ddot", "zeta_ddot"):
        worst = 0.0
        for k in range(1, 5):
            raw = tr[f"{st}_{k}"].to_numpy(float)
            lo = np.interp(t - tt[0], tt - tt[0], signal.sosfiltfilt(sos, raw))
            tru = np.interp(t - tt[0], tt - tt[0], raw)
            keep = (t > t[0] + 2e9) & (t < t[-1] - 2e9)
            for f in faults:
                if f["blade"] == k:
                    keep &= ~((t >= f["start_ns"] - 1e9) & (t <= f["end_ns"] + 1e9))
            e = b[f"{st}_{k}"].to_numpy()[keep] - lo[keep]
            rms = float(np.sqrt(np.nanmean(e**2)))
            if st in ACCELERATIONS:
                rms = 100 * rms / float(np.sqrt(np.mean(tru[keep] ** 2)))
            worst = max(worst, rms)
        out[st] = worst
    return out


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
            res[name] = {
                "seconds": time.perf_counter() - t0,
                "worst": {st: max(s.blades[k][st] for k in s.blades) for st in TARGETS},
                "band_limited": _band_limited(out / "reduced", src),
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
        bl = r["band_limited"]
        lines.append(f"{name}: against the truth band-limited to 2.5/rev: beta_dot "
                     f"{bl['beta_dot']:.4f} rad/s, beta_ddot {bl['beta_ddot']:.2f} %, "
                     f"zeta_ddot {bl['zeta_ddot']:.2f} %")
        cov = min(r["coverage"]) if r["coverage"] else float("nan")
        lines.append(f"{name}: scale factors {r['scale_factor_pct']:.3f} % (target 0.5), biases "
                     f"{r['bias_m_s2']:.3f} m/s2 (target 0.1), tpp {r['tpp_deg']:.4f} deg "
                     f"(target 0.005), faults covered {100 * cov:.0f} % at least, false "
                     f"alarms {r['false_alarm_s']:.2f} s; {r['seconds']:.1f} s to reduce")
    return lines


if __name__ == "__main__":
    r = run()
    print(json.dumps(r, indent=2))
    print("\n".join(format_lines(r)))
