"""A reduction scored against a flight's truth (``truth.parquet`` and ``truth.json``).

The rules are those of ``../shared/acceptance/README.md``, and apply equally to the
simulator's own flights (``docs/simulator.md`` writes the same two files):

* the truth is interpolated linearly onto the reduction's ``t_ns``;
* the first and last ``edge_s`` (2 s) are left out, and for a blade each of its fault
  windows ±``fault_pad_s`` (1 s);
* angles are RMS errors in degrees per blade, rates in rad/s, β̈ and ζ̈ are RMS errors in
  % of the truth's own RMS over the same samples;
* the tip-path plane is compared with the truth's own multi-blade coefficients
  (``mbc.tpp_from_blades`` of the true blade angles) where every blade is healthy;
* each injected fault is matched by the reported faults of its blade and system; its
  coverage is the share of its window they cover. Reported faults outside every injected
  window (±``fault_pad_s``) are false alarms, in seconds.

Pure: frames and dicts in, a :class:`Score` out. :func:`score_folder` is the I/O edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
from numpy.typing import NDArray

from rascal_reduce.physics import mbc

Array = NDArray[Any]

STATES = ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot")
#: states scored in degrees (the angles); rates in rad/s; accelerations in % of truth RMS
ANGLES = ("beta", "zeta", "theta")
RATES = ("beta_dot", "zeta_dot")
ACCELERATIONS = ("beta_ddot", "zeta_ddot")


@dataclass(frozen=True)
class Score:
    """Per-blade errors and the fault census of one reduction.

    Attributes
    ----------
    blades : dict of blade to dict of state to float
        RMS error: degrees for the angles, rad/s for the rates, % of the truth's RMS for
        the accelerations; outside the edges and the blade's fault windows.
    scale_factor_error : dict of blade to dict of channel to float
        Estimated over true scale factor, less 1.
    bias_error_m_s2 : dict of blade to dict of channel to float
    tpp_deg : dict of str to float
        RMS error of ``beta_0 … zeta_1s`` on rows where no blade is in a fault window.
    coverage : list of dict
        Per injected fault: its record and the share of its window covered by reports of
        the same blade and system.
    false_alarm_s : float
        Reported fault time outside every injected window (± the pad).
    during_fault_deg : dict of (blade, state) to float
        RMS error inside each injected fault window (no pad), per blade and angle.
    """

    blades: dict[int, dict[str, float]]
    scale_factor_error: dict[int, dict[str, float]]
    bias_error_m_s2: dict[int, dict[str, float]]
    tpp_deg: dict[str, float]
    coverage: list[dict[str, Any]]
    false_alarm_s: float
    during_fault_deg: dict[tuple[int, str], float]


def _rms(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _num(x: float | None) -> float:
    """A summary.json number: null (NaN or ±inf when written) as NaN."""
    return float("nan") if x is None else float(x)


def _windows(faults: list[dict[str, Any]], blade: int | None = None) -> list[tuple[int, int]]:
    return [(int(f["start_ns"]), int(f["end_ns"])) for f in faults
            if blade is None or int(f["blade"]) == blade]


def _inside(t_ns: NDArray[np.int64], spans: list[tuple[int, int]], pad_ns: int) -> Array:
    m = np.zeros(t_ns.size, dtype=bool)
    for a, b in spans:
        m |= (t_ns >= a - pad_ns) & (t_ns <= b + pad_ns)
    return m


def _union_ns(spans: list[tuple[int, int]]) -> int:
    total, end = 0, None
    for a, b in sorted(spans):
        if end is None or a > end:
            total += b - a
            end = b
        elif b > end:
            total += b - end
            end = b
    return total


def _overlap_ns(a: int, b: int, spans: list[tuple[int, int]]) -> int:
    return _union_ns([(max(a, s), min(b, e)) for s, e in spans if min(b, e) > max(a, s)])


def score(blades: pd.DataFrame, tpp: pd.DataFrame, summary: dict[str, Any],
          truth: pd.DataFrame, truth_summary: dict[str, Any], n_blades: int,
          edge_s: float = 2.0, fault_pad_s: float = 1.0) -> Score:
    """Score one reduction (the module's rules).

    About 85 lines, on purpose: the acceptance README's rules one after the other, so
    that each can be checked against the README line by line.

    Parameters
    ----------
    blades, tpp : DataFrame
        ``blades.parquet`` and ``tpp.parquet`` (ICD section 6).
    summary : dict
        ``summary.json``.
    truth, truth_summary
        ``truth.parquet`` and ``truth.json``.
    """
    t = blades["t_ns"].to_numpy()
    tt = truth["t_ns"].to_numpy()
    t0 = int(tt[0])

    def true_col(name: str) -> Array:
        v = truth[name].to_numpy(float)
        if name == "psi":  # wrapped to [0, 2π): unwrap before interpolating
            v = np.unwrap(v)
        return np.interp((t - t0).astype(float), (tt - t0).astype(float), v)

    edge = int(edge_s * 1e9)
    pad = int(fault_pad_s * 1e9)
    inner = (t >= t[0] + edge) & (t <= t[-1] - edge)
    injected = list(truth_summary.get("faults", []))
    out: dict[int, dict[str, float]] = {}
    during: dict[tuple[int, str], float] = {}
    for k in range(1, n_blades + 1):
        keep = inner & ~_inside(t, _windows(injected, k), pad)
        res: dict[str, float] = {}
        for s in STATES:
            if f"{s}_{k}" not in truth:
                continue
            est, tru = blades[f"{s}_{k}"].to_numpy(float), true_col(f"{s}_{k}")
            err = est[keep] - tru[keep]
            if s in ANGLES:
                res[s] = float(np.degrees(_rms(err)))
            elif s in RATES:
                res[s] = _rms(err)
            else:
                res[s] = 100.0 * _rms(err) / _rms(tru[keep])
        out[k] = res
        for a, b in _windows(injected, k):
            m = (t >= a) & (t <= b)
            for s in ANGLES:
                during[(k, s)] = float(np.degrees(_rms(
                    blades[f"{s}_{k}"].to_numpy(float)[m] - true_col(f"{s}_{k}")[m])))
    sf: dict[int, dict[str, float]] = {}
    bias: dict[int, dict[str, float]] = {}
    for k_s, chans in truth_summary["accelerometers"].items():
        est = summary["accelerometers"].get(k_s, {})
        # a channel the reduction could not fit has null (summary.json's NaN): NaN here
        sf[int(k_s)] = {c: _num(est[c]["scale_factor"]) / v["scale_factor"] - 1.0
                        for c, v in chans.items() if c in est}
        bias[int(k_s)] = {c: _num(est[c]["bias_m_s2"]) - v["bias_m_s2"]
                          for c, v in chans.items() if c in est}
    # the truth's own multi-blade coefficients, where no blade is in a fault window
    healthy = inner & ~_inside(t, _windows(injected), pad)
    psi = true_col("psi")
    psi_k = np.column_stack([psi + 2 * np.pi * (k - 1) / n_blades
                             for k in range(1, n_blades + 1)])

    def stack(s: str) -> Array:
        return np.column_stack([true_col(f"{s}_{k}") for k in range(1, n_blades + 1)])

    true_tpp = mbc.tpp_from_blades(stack("beta"), stack("zeta"), stack("beta_dot"),
                                   stack("zeta_dot"), psi_k, true_col("omega"))
    tpp_deg = {}
    for c in ("beta_0", "beta_1c", "beta_1s", "zeta_0", "zeta_1c", "zeta_1s"):
        if c in tpp:
            tpp_deg[c] = float(np.degrees(_rms(tpp[c].to_numpy(float)[healthy]
                                               - true_tpp[c][healthy])))
    reported = summary.get("faults", [])
    coverage = []
    for f in injected:
        same = [(int(g["start_ns"]), int(g["end_ns"])) for g in reported
                if int(g["blade"]) == int(f["blade"]) and g["sensor"] == f["sensor"]]
        a, b = int(f["start_ns"]), int(f["end_ns"])
        if b > a:
            covered = _overlap_ns(a, b, same) / (b - a)
        else:  # one sample: found if a report holds it
            covered = float(any(s <= a <= e for s, e in same))
        coverage.append({**f, "coverage": covered})
    false_ns = 0
    for g in reported:
        a, b = int(g["start_ns"]), int(g["end_ns"])
        if g.get("kind") == "missing_topic":
            continue
        mine = [(s - pad, e + pad) for s, e in _windows(injected, int(g["blade"]))]
        false_ns += max(b - a, 0) - _overlap_ns(a, b, mine)
        if b == a and not any(s <= a <= e for s, e in mine):
            false_ns += 1  # a one-sample report still counts
    return Score(out, sf, bias, tpp_deg, coverage, false_ns * 1e-9, during)


def score_folder(reduced: Path, truth_dir: Path, n_blades: int) -> Score:
    """:func:`score` on a reduction folder and a folder holding ``truth.parquet`` and
    ``truth.json``."""
    return score(pd.read_parquet(reduced / "blades.parquet"),
                 pd.read_parquet(reduced / "tpp.parquet"),
                 orjson.loads((reduced / "summary.json").read_bytes()),
                 pd.read_parquet(truth_dir / "truth.parquet"),
                 orjson.loads((truth_dir / "truth.json").read_bytes()), n_blades)


def format_score(name: str, s: Score) -> list[str]:
    """Lines of a plain-text table of one score (worst blade per state, and faults)."""
    lines = [f"{name}:"]
    for k, res in s.blades.items():
        cells = []
        for st, v in res.items():
            unit = "deg" if st in ANGLES else ("rad/s" if st in RATES else "%")
            cells.append(f"{st} {v:.4f} {unit}" if unit != "%" else f"{st} {v:.2f} %")
        lines.append(f"  blade {k}: " + ", ".join(cells))
    sfe = [abs(v) for d in s.scale_factor_error.values() for v in d.values()]
    be = [abs(v) for d in s.bias_error_m_s2.values() for v in d.values()]
    lines.append(f"  scale factors: worst {100 * max(sfe):.3f} %; biases: worst "
                 f"{max(be):.3f} m/s2")
    lines.append("  tpp: " + ", ".join(f"{c} {v:.4f} deg" for c, v in s.tpp_deg.items()))
    for c in s.coverage:
        lines.append(f"  fault blade {c['blade']} {c['sensor']} {c['kind']}: coverage "
                     f"{100 * c['coverage']:.0f} %")
    for (k, st), v in s.during_fault_deg.items():
        lines.append(f"  during fault, blade {k} {st}: {v:.4f} deg")
    lines.append(f"  false alarms: {s.false_alarm_s:.3f} s")
    return lines


@dataclass(frozen=True)
class SigmaCalibration:
    """How well a reduction's 1-σ columns describe its errors, per state over every
    blade's scored samples, fault windows included (docs/estimation.md §12).

    Attributes
    ----------
    within_2sigma : dict of state to float
        The share of samples with ``|error| ≤ 2σ`` (a Gaussian: 0.954).
    median_ratio : dict of state to float
        The median of ``|error|/σ`` (a Gaussian: 0.674; an inflated σ gives less).
    samples : int
    """

    within_2sigma: dict[str, float]
    median_ratio: dict[str, float]
    samples: int


def sigma_calibration(blades: pd.DataFrame, truth: pd.DataFrame, n_blades: int,
                      edge_s: float = 2.0,
                      states: tuple[str, ...] = STATES) -> SigmaCalibration:
    """:class:`SigmaCalibration` of ``blades.parquet`` against the truth, interpolated
    linearly onto its rows; the first and last ``edge_s`` left out, and nothing else."""
    t = blades["t_ns"].to_numpy()
    keep = (t > t[0] + edge_s * 1e9) & (t < t[-1] - edge_s * 1e9)
    t_true = truth["t_ns"].to_numpy()
    within, median = {}, {}
    n = 0
    for st in states:
        ratios = []
        for k in range(1, n_blades + 1):
            tru = np.interp(t[keep], t_true, truth[f"{st}_{k}"].to_numpy(float))
            err = blades[f"{st}_{k}"].to_numpy()[keep] - tru
            sig = blades[f"{st}_sigma_{k}"].to_numpy()[keep]
            ok = np.isfinite(err) & np.isfinite(sig) & (sig > 0)
            ratios.append(np.abs(err[ok]) / sig[ok])
        r = np.concatenate(ratios)
        within[st], median[st] = float(np.mean(r <= 2.0)), float(np.median(r))
        n = max(n, r.size)
    return SigmaCalibration(within, median, n)
