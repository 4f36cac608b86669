"""Redundancy figures (issue "Redundancy"), in the form of its targets table.

- ``faults`` scenario (60 s): the share of each injected fault's interval that the
  reported faults cover, the tip-path plane against the truth on healthy stretches and
  while one blade's lasers are stuck, the truth's own 3-blade least-squares leakage over
  that span, and the stuck blade's flap.
- ``nominal`` scenario (10 min): false alarms, as seconds of reported fault per flight
  hour; ``hover`` (10 min, quiet): the faults reported, of which there should be none.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.physics.mbc import fit_coefficients
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

DEG = 180 / np.pi


def _reduce(tmp: Path, scenario: str, duration_s: float, seed: int):
    cfg = load_config(shipped_config_path())
    sim = simulate_flight(cfg, SimulationOptions(duration_s=duration_s, seed=seed,
                                                 scenario=scenario))
    write_simulation(tmp / scenario, sim, cfg)
    r = reduce_flight(read_flight(tmp / scenario / "flight.mcap"), cfg,
                      load_calibration(shipped_calibration_path()), ReduceOptions())
    return sim, r


def run() -> dict:
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="rascal-bench-faults-") as d:
        tmp = Path(d)
        sim, r = _reduce(tmp, "faults", 60.0, 3)
        cover = []
        for tf in sim.faults:
            span = max(tf.end_ns - tf.start_ns, 1)
            got = sum(max(0, min(f["end_ns"], tf.end_ns) - max(f["start_ns"], tf.start_ns))
                      for f in r.faults if (f["blade"], f["sensor"], f["channel"], f["kind"])
                      == (tf.blade, tf.sensor, tf.channel, tf.kind))
            hit = any((f["blade"], f["channel"], f["kind"]) == (tf.blade, tf.channel, tf.kind)
                      and f["start_ns"] <= tf.end_ns and f["end_ns"] >= tf.start_ns
                      for f in r.faults)
            cover.append(1.0 if (hit and tf.end_ns == tf.start_ns) else min(got / span, 1.0))
        out["injected"] = len(sim.faults)
        out["reported"] = len(r.faults)
        out["coverage_min"] = float(min(cover))
        T = r.column("t_ns")
        truth = sim.truth
        tt = truth["t_ns"].to_numpy()
        psi = np.interp(T, tt, np.unwrap(truth["psi"].to_numpy()))
        psi_k = np.column_stack([psi + (k - 1) * np.pi / 2 for k in range(1, 5)])
        B = np.column_stack([np.interp(T, tt, truth[f"beta_{k}"].to_numpy())
                             for k in range(1, 5)])
        c4, _ = fit_coefficients(B, psi_k)
        stuck = next(f for f in sim.faults if f.kind == "stuck")
        during = (T >= stuck.start_ns) & (T <= stuck.end_ns)
        B3 = B.copy()
        B3[:, stuck.blade - 1] = np.nan
        c3, _ = fit_coefficients(B3, psi_k)
        keep = np.zeros(T.size, bool)
        keep[1000:-1000] = True
        healthy, stuck_err, leak = {}, {}, {}
        for j, name in enumerate(("beta_0", "beta_1c", "beta_1s")):
            e = r.column(name) - c4[:, j]
            healthy[name] = float(np.sqrt(np.nanmean(e[keep & ~during] ** 2)) * DEG)
            stuck_err[name] = float(np.sqrt(np.nanmean(e[during] ** 2)) * DEG)
            leak[name] = float(np.sqrt(np.mean((c3[during, j] - c4[during, j]) ** 2)) * DEG)
        out["tpp_healthy_rms_deg"] = healthy
        out["tpp_stuck_rms_deg"] = stuck_err
        out["truth_3blade_leakage_rms_deg"] = leak
        e = r.column(f"beta_{stuck.blade}")[during] - B[during, stuck.blade - 1]
        out["stuck_blade_flap_rms_deg"] = float(np.sqrt(np.nanmean(e**2)) * DEG)
        sim, r = _reduce(tmp, "nominal", 600.0, 5)
        alarm_s = sum((f["end_ns"] - f["start_ns"]) * 1e-9 + 1e-3 for f in r.faults)
        out["nominal_false_alarms"] = len(r.faults)
        out["nominal_false_alarm_s_per_hour"] = alarm_s * 3600.0 / 600.0
        # a 10-minute quiet hover (issue 13): a still blade is not a stuck sensor
        sim, r = _reduce(tmp, "hover", 600.0, 6)
        out["hover_faults"] = len(r.faults)
    return out


def format_lines(res: dict) -> list[str]:
    def ok(b: bool) -> str:
        return "met" if b else "NOT met"

    h, s, lk = (res["tpp_healthy_rms_deg"], res["tpp_stuck_rms_deg"],
                res["truth_3blade_leakage_rms_deg"])
    return [
        f"faults scenario: {res['injected']} injected, {res['reported']} reported; worst "
        f"interval coverage {100 * res['coverage_min']:.0f} % (target >= 90 %, "
        f"{ok(res['coverage_min'] >= 0.9)})",
        "TPP healthy RMS [deg]: " + ", ".join(f"{k} {v:.4f}" for k, v in h.items())
        + f" (target <= 0.01, {ok(max(h.values()) <= 0.01)})",
        "TPP while a blade's lasers are stuck, RMS [deg]: " + ", ".join(
            f"{k} {s[k]:.4f} (truth's 3-blade leakage {lk[k]:.4f})" for k in s)
        + f" (target <= leakage + 0.02, {ok(all(s[k] <= lk[k] + 0.02 for k in s))})",
        f"flap of the stuck-laser blade: {res['stuck_blade_flap_rms_deg']:.4f} deg RMS "
        f"(target <= 0.05, {ok(res['stuck_blade_flap_rms_deg'] <= 0.05)})",
        f"false alarms on a 10-min nominal flight: {res['nominal_false_alarms']}, "
        f"{res['nominal_false_alarm_s_per_hour']:.2f} s per flight-hour (target <= 1, "
        f"{ok(res['nominal_false_alarm_s_per_hour'] <= 1.0)})",
        f"faults on a 10-min quiet hover: {res['hover_faults']} (target 0, "
        f"{ok(res['hover_faults'] == 0)})",
    ]


if __name__ == "__main__":
    for line in format_lines(run()):
        print(line)
