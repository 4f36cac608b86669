"""``rascal-reduce report DIR``: one static HTML page of a reduced flight (docs/report.md).

:func:`build_report` reads the files ``run`` wrote into ``DIR`` (docs/outputs.md), draws
every plot with the pure functions of :mod:`rascal_reduce.plots`, and writes
``DIR/report/index.html`` with its PNGs beside it, atomically. The page has no network
resources and no script: inline CSS, relative image paths. It is laid out by the jinja2
template ``templates/report.html.j2`` (autoescaped); this module computes plain data.

Only ``blades.parquet`` and ``summary.json`` are required. A plot whose input is missing
(an older run without ``evidence.parquet``, a ``--no-plots`` run without figure 4, a
calibration whose hangar data cannot be found) is replaced by a caption that says so. The
rotor speed is tpp.parquet's ``omega_rad_s``; a tpp.parquet without the rotor columns is
an :class:`InputError` (re-run ``run``).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import json
import logging
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.errors import InputError, RascalError
from rascal_reduce.core.files import atomic_output_dir, check_output_dir
from rascal_reduce.core.processes import fork_map, resolve_workers
from rascal_reduce.physics.sensors import ACCEL_CHANNELS

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
REQUIRED = ("blades.parquet", "summary.json")
#: the rotor state ``run`` writes into tpp.parquet (docs/outputs.md), read rather than re-fitted
ROTOR_COLUMNS = ("psi_rad", "omega_rad_s")
#: a scale factor further than this from 1 is highlighted (the paper found a 30 % error)
FAR_FROM_ONE = 0.05


# --------------------------------------------------------------------------- reading DIR


@dataclass
class _Inputs:
    """What the report reads from ``DIR``."""

    folder: Path
    summary: dict[str, Any]
    t_ns: NDArray[np.int64]
    blades: dict[int, dict[str, Array]]
    n_blades: int
    tpp: dict[str, Array] | None
    #: tpp.parquet's ``psi_rad`` and ``omega_rad_s`` (None without tpp.parquet)
    rotor: dict[str, Array] | None
    health: dict[str, NDArray[np.int64]] | None
    evidence: Any | None  # pandas.DataFrame
    consistency: dict[str, Array] | None
    #: per blade, the 1-σ of β, ζ, θ (``beta_sigma_k`` …; empty for an older folder)
    sigma: dict[int, dict[str, Array]] = field(default_factory=dict)

    @property
    def t0_ns(self) -> int:
        return int(self.t_ns[0]) if self.t_ns.size else int(self.summary["input"]["start_ns"])

    def seconds(self, t_ns: Any) -> Any:
        return (np.asarray(t_ns, dtype=np.int64) - self.t0_ns) * 1e-9


def _read_table(path: Path, columns: Sequence[str] | None = None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except (pa.ArrowInvalid, pa.ArrowKeyError, OSError, KeyError) as exc:
        raise InputError(f"{path}: not a readable Parquet table of reduced outputs "
                         f"({' '.join(str(exc).split())[:200]})") from None


def _status_codes(col: Any) -> NDArray[np.int64]:
    """A health column (dictionary strings) as codes 0 ok, 1 degraded, 2 failed, 3 other."""
    import pyarrow as pa
    import pyarrow.compute as pc

    from rascal_reduce.plots.health import STATUSES

    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    if not pa.types.is_dictionary(arr.type):
        arr = pc.dictionary_encode(arr)
    names = arr.dictionary.to_pylist()
    lut = np.array([STATUSES.index(v) if v in STATUSES else 3 for v in names] + [3],
                   dtype=np.int64)
    idx = pc.fill_null(arr.indices, len(names)).to_numpy(zero_copy_only=False)
    return lut[idx.astype(np.int64)]


def _load(folder: Path) -> _Inputs:
    for name in REQUIRED:
        if not (folder / name).is_file():
            raise InputError(f"{folder / name}: missing; {folder} is not a folder of reduced "
                             f"outputs (rascal-reduce run writes {' and '.join(REQUIRED)})")
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{folder / 'summary.json'}: not readable JSON ({exc})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("input"), dict):
        raise InputError(f"{folder / 'summary.json'}: not a rascal-reduce summary (no 'input' "
                         "object)")
    tb = _read_table(folder / "blades.parquet")
    if "t_ns" not in tb.column_names:
        raise InputError(f"{folder / 'blades.parquet'}: no 't_ns' column")
    t_ns = tb.column("t_ns").to_numpy().astype(np.int64)
    if t_ns.size < 2:
        raise InputError(f"{folder / 'blades.parquet'}: {t_ns.size} rows; nothing to report")
    ks = sorted({int(n.rsplit("_", 1)[1]) for n in tb.column_names
                 if n.startswith("beta_") and n.rsplit("_", 1)[1].isdigit()})
    blades, sigma = _angle_columns(tb, ks, ""), _angle_columns(tb, ks, "_sigma")
    n_blades = len(summary.get("accelerometers", {})) or len(ks)
    tpp = rotor = None
    if (folder / "tpp.parquet").is_file():
        tt = _read_table(folder / "tpp.parquet")
        lacking = [c for c in ROTOR_COLUMNS if c not in tt.column_names]
        if lacking:
            raise InputError(
                f"{folder / 'tpp.parquet'}: no column {', '.join(lacking)} (the rotor state "
                "ψ and Ω, docs/outputs.md): the folder was written by an older rascal-reduce; "
                "re-run `rascal-reduce run` on its flight, then the report")
        tpp = {n: tt.column(n).to_numpy() for n in tt.column_names
               if n != "t_ns" and n not in ROTOR_COLUMNS}
        rotor = {n: tt.column(n).to_numpy().astype(np.float64) for n in ROTOR_COLUMNS}
    health = None
    if (folder / "health.parquet").is_file():
        th = _read_table(folder / "health.parquet")
        health = {n: _status_codes(th.column(n)) for n in th.column_names if n != "t_ns"}
    evidence = None
    if (folder / "evidence.parquet").is_file():
        evidence = _read_table(folder / "evidence.parquet").to_pandas()
    consistency = None
    if (folder / "consistency.parquet").is_file():
        tc = _read_table(folder / "consistency.parquet")
        consistency = {n: tc.column(n).to_numpy() for n in tc.column_names}
    return _Inputs(folder, summary, t_ns, blades, max(n_blades, len(ks)), tpp, rotor,
                   health, evidence, consistency, sigma)


def _angle_columns(tb: Any, ks: Sequence[int], suffix: str) -> dict[int, dict[str, Array]]:
    """Per blade k, the columns ``<angle><suffix>_k`` of β, ζ, θ that the table has."""
    return {k: {a: tb.column(f"{a}{suffix}_{k}").to_numpy().astype(np.float64)
                for a in ("beta", "zeta", "theta") if f"{a}{suffix}_{k}" in tb.column_names}
            for k in ks}


def _num(x: Any) -> float:
    """A summary.json number (``null`` for NaN) as a float."""
    try:
        return float(x) if x is not None else float("nan")
    except (TypeError, ValueError):
        return float("nan")


def _faults(inp: _Inputs) -> list[Any]:
    from rascal_reduce.plots.style import FaultSpan

    out = []
    for f in inp.summary.get("faults", []) or []:
        try:
            out.append(FaultSpan(int(f["blade"]), str(f["sensor"]), str(f["channel"]),
                                 str(f["kind"]), float(inp.seconds(int(f["start_ns"]))),
                                 float(inp.seconds(int(f["end_ns"])))))
        except (KeyError, TypeError, ValueError):
            log.warning("summary.json: skipped a malformed fault record %r", f)
    return out


# --------------------------------------------------------------------------- the sections


@dataclass
class Section:
    """One plot of the page: its title, PNG (a file name in ``DIR/report/``, or ``None``
    when it could not be drawn) and one-line caption."""

    key: str
    title: str
    image: str | None
    caption: str


def _rotor_speed(inp: _Inputs) -> tuple[float, str]:
    """The mean rotor speed Ω (rad/s) over the flight and where it came from (for the
    captions): the mean of tpp.parquet's ``omega_rad_s``, the Ω the reduction used."""
    if inp.rotor is None:
        return float("nan"), "rotor speed unknown"
    om = inp.rotor["omega_rad_s"]
    ok = np.isfinite(om)
    if not ok.any():
        return float("nan"), "rotor speed unknown (tpp.parquet's omega_rad_s is all NaN)"
    return float(np.mean(om[ok])), "mean of omega_rad_s in tpp.parquet"


def _copy_figure4(inp: _Inputs, out: Path) -> Section:
    src = inp.folder / "plots" / "figure4.png"
    opts = inp.summary.get("options", {}) or {}
    blade = opts.get("figure_blade", 1)
    d = _num(inp.summary.get("causal_delay_ms"))
    title = "Figure 4: laser against filter"
    if not src.is_file():
        why = ("the run had --no-plots" if opts.get("plots") is False
               else f"{src} is missing")
        return Section("figure4", title, None, f"Not available: {why}; rerun rascal-reduce "
                       "run without --no-plots to draw it.")
    shutil.copyfile(src, out / "figure4.png")
    if opts.get("mode") == "causal":  # no smoother: the laser against the causal filter
        return Section("figure4", title, "figure4.png",
                       f"Blade {blade}: laser flap (thin) and the causal filter (dashed) "
                       f"over four revolutions; under it, the filter less the laser with "
                       f"the filter's ±2σ band; the zoom marks the causal delay ({d:.1f} ms, "
                       "median over blades). A causal run has no smoother.")
    return Section("figure4", title, "figure4.png",
                   f"Blade {blade}: laser flap (thin), causal filter (dashed) and smoother "
                   f"(wide) over four revolutions; under it, where the two systems disagree: "
                   f"the smoother less the laser, with the smoother's ±2σ band; the zoom "
                   f"marks the causal delay ({d:.1f} ms, median over blades).")


def _histories(inp: _Inputs, faults: list[Any], out: Path) -> Section:
    from rascal_reduce.plots.histories import plot_blade_histories

    plot_blade_histories(inp.seconds(inp.t_ns), inp.blades, faults, out / "histories.png",
                         sigma=inp.sigma)
    n = len(faults)
    return Section("histories", "Blade angle histories", "histories.png",
                   "β, ζ, θ of every blade (min/max band per screen column with its mean), "
                   "with the ±2σ band of each (outputs.md, the σ columns); "
                   + (f"the {n} fault interval{'s' if n != 1 else ''} of summary.json "
                      "shaded, red for lasers, grey for accelerometers." if n else
                      "no fault intervals in summary.json, so nothing is shaded."))


def _tpp(inp: _Inputs, out: Path, omega: float) -> list[Section]:
    from rascal_reduce.plots.tpp import plot_tpp

    if inp.tpp is None:
        return [Section("tpp", "Tip-path plane", None, "Not available: no tpp.parquet in "
                        f"{inp.folder}.")]
    t = inp.seconds(inp.t_ns)
    sections = []
    for axis, name, word in (("beta", "tpp_flap.png", "flap"), ("zeta", "tpp_lag.png", "lag")):
        plot_tpp(t, inp.tpp, out / name, axis=axis, blades_used=inp.tpp.get("blades_used"),
                 n_blades=inp.n_blades,
                 rev_s=2 * np.pi / omega if np.isfinite(omega) and omega > 0 else None)
        sym = "β" if axis == "beta" else "ζ"
        sections.append(Section(
            f"tpp_{word}", ("Tip-path plane (flap)" if axis == "beta"
                            else "Lag multi-blade coordinates"), name,
            f"{sym}_0, {sym}_1c, {sym}_1s against time (orange: rows fitted from fewer than "
            f"all blades) and the {sym}_1c–{sym}_1s trace"
            + (" of one-revolution means" if np.isfinite(omega) else "")
            + " coloured by time, from the start (●) to the end (■)."))
    return sections


def _spectra(inp: _Inputs, out: Path, omega: float, how: str) -> list[Section]:
    from rascal_reduce.plots.spectra import plot_spectra, plot_spectrogram

    if not np.isfinite(omega) or inp.t_ns.size < 2:
        return [Section("spectra", "Spectra", None, f"Not drawn: {how}, so no per-rev axis.")]
    fs = 1e9 / float(np.median(np.diff(inp.t_ns)))
    pre = inp.summary.get("prefilter", {}) or {}
    mode = pre.get("mode", inp.summary.get("mode", "offline"))
    cutoff = _num((pre.get(mode, {}) or {}).get("cutoff_hz"))
    plot_spectra(fs, inp.blades, omega, out / "spectra.png", cutoff_hz=cutoff,
                 n_blades=inp.n_blades)
    sec = [Section("spectra", "Spectra in per-rev terms", "spectra.png",
                   f"Welch PSD of each blade's flap and lag against harmonic number, "
                   f"Ω = {omega:.3f} rad/s ({how}); NaN stretches are skipped; dashed red: "
                   f"the {mode} prefilter cutoff.")]
    k = int((inp.summary.get("options", {}) or {}).get("figure_blade", 1) or 1)
    if k not in inp.blades:
        k = min(inp.blades) if inp.blades else 1
    if k in inp.blades and "beta" in inp.blades[k]:
        plot_spectrogram(inp.seconds(inp.t_ns), inp.blades[k]["beta"], fs, omega,
                         out / "spectrogram.png", title=f"blade {k} flap β")
        sec.append(Section("spectrogram", f"Spectrogram, blade {k} flap", "spectrogram.png",
                           "Flap PSD over time against harmonic number: a manoeuvre shows as "
                           "a change of the per-rev content; blank windows hold a NaN."))
    return sec


def _betas(path: Path) -> tuple[NDArray[np.int64], dict[int, Array], str]:
    """Per blade the flap ``beta_k`` of a reference or a compared reduction, its times and
    its name: a reduced folder (its ``blades.parquet``, named by its summary's mode), or a
    table of a truth (``t_ns`` and ``beta_k``, Parquet)."""
    table = path / "blades.parquet" if path.is_dir() else path
    if not table.is_file():
        raise InputError(f"{table}: no such file (a reduced folder or a truth table with "
                         "t_ns and beta_k columns)")
    tb = _read_table(table)
    ks = sorted(int(n.rsplit("_", 1)[1]) for n in tb.column_names
                if n.startswith("beta_") and n.rsplit("_", 1)[1].isdigit())
    if "t_ns" not in tb.column_names or not ks:
        raise InputError(f"{table}: no 't_ns' and 'beta_k' columns")
    name = "truth"
    if path.is_dir():
        try:
            doc = json.loads((path / "summary.json").read_text(encoding="utf-8"))
            name = f"{doc.get('mode', 'offline')} ({path.name})"
        except (OSError, ValueError):
            name = path.name
    return (tb.column("t_ns").to_numpy().astype(np.int64),
            {k: tb.column(f"beta_{k}").to_numpy().astype(np.float64) for k in ks}, name)


def _response(inp: _Inputs, out: Path, omega: float, reference: Path | None,
              compare: Sequence[Path]) -> Section:
    from rascal_reduce.plots.response import BAND_PER_REV, plot_response, response

    if reference is None:
        return Section("response", "Frequency response", None,
                       "Not drawn: no reference (`report --reference`: a truth table or "
                       "the offline reduction of the same flight).")
    if not np.isfinite(omega):
        return Section("response", "Frequency response", None,
                       "Not drawn: the rotor speed is not known, so no per-rev axis.")
    t_ref, ref, ref_name = _betas(reference)
    t = inp.t_ns

    def on_rows(tt: NDArray[np.int64], x: Array) -> Array:
        return np.interp(t, tt, x, left=np.nan, right=np.nan)

    ref_rows = {k: on_rows(t_ref, x) for k, x in ref.items()}
    series = {f"{inp.summary.get('mode', 'offline')} (this)":
              {k: v["beta"] for k, v in inp.blades.items() if "beta" in v}}
    for p in compare:
        tc, bc, name = _betas(p)
        series[name] = {k: on_rows(tc, x) for k, x in bc.items()}
    tb = _read_table(inp.folder / "blades.parquet")
    series["raw laser"] = {k: tb.column(f"laser_beta_{k}").to_numpy().astype(np.float64)
                           for k in inp.blades if f"laser_beta_{k}" in tb.column_names}
    fs = 1e9 / float(np.median(np.diff(t)))
    rev_hz = omega / (2 * np.pi)
    got = {n: r for n, x in series.items() if (r := response(ref_rows, x, fs, rev_hz))}
    if not got:
        return Section("response", "Frequency response", None,
                       "Not drawn: no blade has a record long enough for the lowest "
                       "frequency (20 revolutions per Welch segment).")
    plot_response(got, out / "response.png", ref_name, rev_hz)
    return Section("response", "Frequency response of the flap", "response.png",
                   f"Gain and phase of each flap estimate against {ref_name}, "
                   f"{BAND_PER_REV[0]:g} to {BAND_PER_REV[1]:g}/rev (Welch H₁ pooled over the "
                   "blades; low-coherence frequencies left out). A delay shows as a phase "
                   "falling with frequency; the legend gives the delay at 1/rev.")


def _evidence(inp: _Inputs, faults: list[Any], out: Path) -> Section:
    from rascal_reduce.plots.evidence import Evidence, ScaleFit, plot_scale_evidence

    title = "Scale-factor evidence"
    acc = inp.summary.get("accelerometers", {}) or {}
    fits = {(int(k), c): ScaleFit(_num(v.get("scale_factor")), _num(v.get("bias_m_s2")),
                                  _num(v.get("scale_factor_se")),
                                  _num(v.get("residual_rms_m_s2")))
            for k, chans in acc.items() for c, v in (chans or {}).items()}
    if inp.evidence is None:
        return Section("evidence", title, None,
                       f"Not available: no evidence.parquet in {inp.folder} (written by "
                       "rascal-reduce run since the report was added; rerun it).")
    ev: dict[tuple[int, str], Evidence] = {}
    df = inp.evidence
    for (k, c), g in df.groupby(["blade", "channel"], observed=True, sort=True):
        ev[(int(k), str(c))] = Evidence(inp.seconds(g["t_ns"].to_numpy(np.int64)),
                                        g["predicted_m_s2"].to_numpy(np.float64),
                                        g["reading_m_s2"].to_numpy(np.float64))
    blades = sorted({k for k, _ in fits} | {k for k, _ in ev})
    plot_scale_evidence(ev, fits, out / "evidence.png", blades=blades, faults=faults)
    far = [f"blade {k} {c} (k = {f.scale_factor:.3f})" for (k, c), f in sorted(fits.items())
           if np.isfinite(f.scale_factor) and abs(f.scale_factor - 1) > FAR_FROM_ONE]
    return Section("evidence", title, "evidence.png",
                   "Each accelerometer's prefiltered reading against the specific force "
                   "predicted from the laser motion, with the fitted line (red) and slope 1 "
                   "(grey dashed), orange where a fault was found; "
                   + (f"more than 5 % off: {', '.join(far)}." if far
                      else "no scale factor is more than 5 % off."))


def _health(inp: _Inputs, out: Path) -> Section:
    from rascal_reduce.plots.health import plot_health

    if inp.health is None:
        return Section("health", "Sensor health", None,
                       f"Not available: no health.parquet in {inp.folder}.")
    systems: dict[str, NDArray[np.int64]] = {}
    for k in range(1, inp.n_blades + 1):
        for sys_, word in (("laser", "laser"), ("accel", "accelerometers")):
            col = inp.health.get(f"{sys_}_{k}")
            if col is not None:
                systems[f"blade {k} {word}"] = col
    plot_health(inp.seconds(inp.t_ns[:next(iter(inp.health.values())).size]), systems,
                out / "health.png")
    return Section("health", "Sensor health", "health.png",
                   "Each blade's laser and accelerometer systems along the flight: green ok, "
                   "orange degraded (some accelerometer channels valid), red failed "
                   "(lost, faulted or excluded).")


def _consistency(inp: _Inputs, faults: list[Any], out: Path) -> Section:
    from rascal_reduce.plots.consistency import ChiSquareStats, plot_consistency

    title = "Innovation statistics"
    if inp.consistency is None or "start_ns" not in inp.consistency:
        return Section("consistency", title, None,
                       f"Not available: no consistency.parquet in {inp.folder}.")
    summ = {}
    for k, chans in (inp.summary.get("consistency", {}) or {}).items():
        for c, v in (chans or {}).items():
            summ[(int(k), c)] = ChiSquareStats(_num(v.get("centre")), _num(v.get("nu_eff")),
                                               _num(v.get("threshold")),
                                               int(v.get("windows_flagged") or 0))
    q = {}
    for name, col in inp.consistency.items():
        parts = name.split("_")
        if name.startswith("mean_q_") and len(parts) == 4 and parts[2].isdigit():
            q[(int(parts[2]), parts[3])] = np.asarray(col, dtype=np.float64)
    plot_consistency(inp.seconds(inp.consistency["start_ns"]), q, summ,
                     out / "consistency.png", faults=faults)
    flagged = sum(s.windows_flagged for s in summ.values())
    return Section("consistency", title, "consistency.png",
                   "Window mean of (residual/σ)² of each accelerometer against the lasers "
                   "(0.5-s windows every 0.1 s, log scale) with its centre, 99 % χ² band and "
                   f"alarm threshold; {flagged} windows flagged in all, shaded where found "
                   "inconsistent.")


def _hangar_candidates(inp: _Inputs, cal_path: Path, hangar_file: str) -> list[Path]:
    flight = Path(str((inp.summary.get("input", {}) or {}).get("file", "")))
    cands = [cal_path.parent / hangar_file, flight.parent / "hangar.csv",
             flight.parent / hangar_file, inp.folder.parent / "hangar.csv"]
    seen: list[Path] = []
    for c in cands:
        if c not in seen:
            seen.append(c)
    return seen


@dataclass(frozen=True)
class _CalPlan:
    """What the calibration section draws: the calibration, the hangar points chosen,
    and how to describe them."""

    cal: Any  # calibration.Calibration
    cal_path: Path
    hangar: Any  # calibration.HangarData
    blades: list[int]
    note: str
    how: str


def _calibration_plan(inp: _Inputs) -> _CalPlan | Section:
    """Find the calibration of the run and hangar points for it, or say why not."""
    from rascal_reduce.physics.calibration import load_calibration, read_hangar_csv

    title = "Calibration surfaces (figure 3)"
    prov = (inp.summary.get("provenance", {}) or {}).get("calibration", {}) or {}
    path = prov.get("path")
    if not path:
        return Section("calibration", title, None,
                       "Not drawn: summary.json names no calibration.")
    cal_path = Path(path)
    try:
        cal = load_calibration(cal_path)
    except (RascalError, OSError) as exc:
        return Section("calibration", title, None,
                       f"Not drawn: the calibration {cal_path} cannot be read ({exc}).")
    changed = bool(prov.get("sha256")) and cal.sha256 and cal.sha256 != prov.get("sha256")
    want = str(prov.get("hangar_sha256") or cal.provenance.get("hangar_sha256", ""))
    hangar_file = str(cal.provenance.get("hangar_file") or "hangar.csv")
    found = []
    for cand in _hangar_candidates(inp, cal_path, hangar_file):
        if cand.is_file():
            try:
                found.append(read_hangar_csv(cand))
            except (RascalError, OSError) as exc:
                log.info("report: hangar candidate %s not readable: %s", cand, exc)
    if not found:
        return Section("calibration", title, None,
                       f"Not drawn: no hangar CSV found for {cal_path} (looked for "
                       f"{hangar_file} next to it and hangar.csv next to the flight).")
    match = [h for h in found if want and h.sha256 == want]
    hangar = (match or found)[0]
    if match:
        note = f"points: {Path(hangar.source).name}, the hangar run it was fitted to"
        how = (f"the hangar run the calibration was fitted to ({hangar.source}, sha256 "
               "matches)")
    else:
        note = f"points: {Path(hangar.source).name}, another hangar run (a check)"
        how = (f"another hangar run, {hangar.source} (sha256 {hangar.sha256[:12]}… is not the "
               f"fitted run's {want[:12]}…): a check of the calibration")
    if changed:
        how += "; the calibration file has changed since the run"
    blades = [b for b in hangar.blades if b in cal.blades]
    if not blades:
        return Section("calibration", title, None,
                       f"Not drawn: {hangar.source} has no blade of {cal_path}.")
    return _CalPlan(cal, cal_path, hangar, blades, note, how)


def _calibration_blade(plan: _CalPlan, b: int, out: Path) -> Section:
    from rascal_reduce.plots.calibration import plot_blade_surfaces

    ang, d = plan.hangar.select(b)
    name = f"calibration_blade{b}.png"
    plot_blade_surfaces(plan.cal.blades[b], ang, d, out / name, note=plan.note)
    return Section(f"calibration_{b}", f"Calibration surfaces (figure 3), blade {b}", name,
                   f"Blade {b}'s β, ζ, θ equations of {plan.cal_path.name} over their two "
                   f"dominant distances, with points from {plan.how}.")


# --------------------------------------------------------------------------- the page

# --------------------------------------------------------------------------- the page
# The page is laid out by templates/report.html.j2 (with _summary.html.j2 and report.css):
# the functions below only compute plain data, already formatted; the template escapes it.


@functools.cache
def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("rascal_reduce.products", "templates"),
        autoescape=jinja2.select_autoescape(("html", "html.j2"), default=True),
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
        keep_trailing_newline=True)


def _utc(t_ns: Any) -> str:
    try:
        return _dt.datetime.fromtimestamp(int(t_ns) * 1e-9, _dt.UTC).strftime(
            "%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"
    except (TypeError, ValueError, OverflowError, OSError):
        return "–"


def _by_blade(d: Mapping[str, Any]) -> list[str]:
    return sorted(d, key=lambda x: int(x))


def _flight_data(inp: _Inputs, omega: float, how: str) -> dict[str, Any]:
    """The "Flight" block: ``metadata`` (key, value) pairs, then the fixed rows."""
    s = inp.summary
    inp_ = s.get("input", {}) or {}
    d = _num(s.get("causal_delay_ms"))
    ru = inp_.get("recovered_until_ns")
    return {
        "metadata": [(str(k), str(v)) for k, v in (inp_.get("metadata", {}) or {}).items()],
        "file": str(inp_.get("file", "–")),
        "file_mb": f"{_num(inp_.get('file_bytes')) / 1e6:.1f}",
        "folder": str(inp.folder),
        "mode": str(s.get("mode", "–")),
        "software": f"rascal-reduce {s.get('software_version', '?')}",
        "start": _utc(inp_.get("start_ns")),
        "duration": f"{_num(inp_.get('duration_s')):.3f} s",
        "blades": f"{inp.n_blades}",
        "rotor_speed": f"{omega:.3f} rad/s ({how})" if np.isfinite(omega) else how,
        "causal_delay": f"{d:.1f} ms" if np.isfinite(d) else "not computable",
        "truncated": bool(inp_.get("truncated")),
        "recovered_until": (f"{float(inp.seconds(int(ru))):.3f} s from the first row "
                            f"({_utc(ru)})" if ru is not None else "–"),
        "lost_spans": [f"{float(inp.seconds(a)):.2f}–{float(inp.seconds(b)):.2f} s"
                       for a, b in inp_.get("lost_spans_ns") or []],
    }


def _scale_rows(acc: Mapping[str, Any]) -> tuple[list[dict[str, Any]], int]:
    """The scale-factor table: per blade, one cell per channel (``None``: not estimated),
    and how many are further than :data:`FAR_FROM_ONE` from 1."""
    rows = []
    n_far = 0
    for k in _by_blade(acc):
        cells: list[dict[str, Any] | None] = []
        for c in ACCEL_CHANNELS:
            v = (acc[k] or {}).get(c) or {}
            kk, se, b = (_num(v.get("scale_factor")), _num(v.get("scale_factor_se")),
                         _num(v.get("bias_m_s2")))
            if not np.isfinite(kk):
                cells.append(None)
                continue
            far = bool(abs(kk - 1.0) > FAR_FROM_ONE)
            n_far += far
            cells.append({"value": f"{kk:.4f}" + (f" ± {se:.4f}" if np.isfinite(se) else ""),
                          "bias": f"{b:+.3f}" if np.isfinite(b) else None,
                          "far": far,
                          "error_pct": f"{(kk - 1) * 100:+.1f}" if far else None})
        rows.append({"blade": str(k), "cells": cells})
    return rows, n_far


def _sigma_rows(inp: _Inputs) -> list[dict[str, Any]]:
    """Each blade's median 1-σ of β, ζ, θ over the flight, in degrees (docs/report.md)."""
    rows = []
    for k in sorted(inp.sigma):
        cells = []
        for a in ("beta", "zeta", "theta"):
            v = inp.sigma[k].get(a)
            if v is None or not np.isfinite(v).any():
                cells.append("–")
            else:
                cells.append(f"{np.degrees(np.nanmedian(v)):.4f}")
        rows.append({"blade": k, "cells": cells})
    return rows


def _summary_data(inp: _Inputs, faults: list[Any], omega: float, how: str) -> dict[str, Any]:
    """The context of ``_summary.html.j2`` (docs/report.md, "The summary table")."""
    s = inp.summary
    inp_ = s.get("input", {}) or {}
    prov = s.get("provenance", {}) or {}
    provenance = []
    for what in ("configuration", "calibration"):
        p = prov.get(what, {}) or {}
        cal = what == "calibration"
        provenance.append({"what": what, "path": str(p.get("path", "–")),
                           "sha256": str(p.get("sha256", "–")),
                           "hangar_sha256": str(p.get("hangar_sha256", "–")) if cal else None,
                           "created": str(p.get("created_utc", "–")) if cal else None})
    scale_rows, n_far = _scale_rows(s.get("accelerometers", {}) or {})
    hs = s.get("health_s", {}) or {}
    health_rows = []
    for k in _by_blade(hs):
        for sys_ in ("laser", "accel"):
            v = (hs[k] or {}).get(sys_, {}) or {}
            health_rows.append({"system": f"blade {k} {sys_}", "cells": [
                {"value": f"{_num(v.get(st)):.2f}",
                 "failed": st == "failed" and bool(_num(v.get(st)) > 0)}
                for st in ("ok", "degraded", "failed")]})
    return {
        "flight": _flight_data(inp, omega, how),
        "rates": [(str(t), f"{_num(hz):.2f}")
                  for t, hz in sorted((inp_.get("rates_hz", {}) or {}).items())],
        "provenance": provenance,
        "channels": list(ACCEL_CHANNELS),
        "scale_rows": scale_rows,
        "n_far": n_far,
        "health_rows": health_rows,
        "sigma_rows": _sigma_rows(inp),
        "faults": [[str(f.blade), f.sensor, f.channel, f.kind, f"{f.start_s:.3f}",
                    f"{f.end_s:.3f}", f"{f.end_s - f.start_s:.3f}"]
                   for f in sorted(faults, key=lambda f: (f.start_s, f.blade, f.sensor,
                                                          f.channel))],
        "notes": [str(n) for n in (*(s.get("warnings") or []), *(inp_.get("problems") or []))],
    }


def _page(inp: _Inputs, summary: Mapping[str, Any], sections: Sequence[Section]) -> str:
    """``index.html``: :data:`summary` (from :func:`_summary_data`) and the plots."""
    inp_ = inp.summary.get("input", {}) or {}
    meta = inp_.get("metadata", {}) or {}
    fid = meta.get("flight_id") or Path(str(inp_.get("file", ""))).stem or inp.folder.name
    secs = [dataclasses.asdict(s) for s in sections]
    groups: list[dict[str, Any]] = []
    for s in secs:
        pair = s["key"].startswith("calibration_")  # the per-blade surfaces, two a row
        if not groups or groups[-1]["pair"] != pair:
            groups.append({"pair": pair, "sections": []})
        groups[-1]["sections"].append(s)
    return _environment().get_template("report.html.j2").render(
        flight_id=str(fid), aircraft=str(meta.get("aircraft", "")), folder=str(inp.folder),
        made=_dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat(),
        sections=secs, figure_groups=groups, summary=summary)


def build_report(reduced_dir: Path, *, overwrite: bool = False, reference: Path | None = None,
                 compare: Sequence[Path] = ()) -> Path:
    """Build ``reduced_dir/report/index.html`` with its PNGs, atomically; return its path.
    ``reference`` (a truth table or a reduced folder) and ``compare`` (reduced folders of
    the same flight) give the frequency-response figure.

    Raises
    ------
    InputError
        ``reduced_dir`` lacks ``blades.parquet`` or ``summary.json`` (named), or a file in
        it cannot be read.
    OutputExistsError
        ``reduced_dir/report/`` exists and is not empty, and ``overwrite`` is false.
    """
    folder = Path(reduced_dir)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of reduced outputs (no such directory)")
    for name in REQUIRED:
        if not (folder / name).is_file():
            raise InputError(f"{folder / name}: missing; {folder} is not a folder of reduced "
                             f"outputs (rascal-reduce run writes {' and '.join(REQUIRED)})")
    final = folder / "report"
    check_output_dir(final, overwrite)  # before any work
    t_start = time.perf_counter()
    inp = _load(folder)
    faults = _faults(inp)
    omega, how = _rotor_speed(inp)
    log.info("report: %s loaded in %.2f s; %s", folder, time.perf_counter() - t_start, how)
    plan = _calibration_plan(inp)
    with atomic_output_dir(final, overwrite=overwrite) as tmp:
        # (page position, cost estimate in s, task); run costliest first, show in order
        tasks: list[tuple[float, float, Callable[[], Section | list[Section]]]] = [
            (1, 0.0, lambda: _copy_figure4(inp, tmp)),
            (2, 1.2, lambda: _histories(inp, faults, tmp)),
            (3, 1.0, lambda: _tpp(inp, tmp, omega)),
            (4, 0.9, lambda: _spectra(inp, tmp, omega, how)),
            (5, 1.7, lambda: _evidence(inp, faults, tmp)),
            (6, 0.2, lambda: _health(inp, tmp)),
            (8, 1.8, lambda: _consistency(inp, faults, tmp)),
            (4.5, 0.6, lambda: _response(inp, tmp, omega, reference, compare)),
        ]
        if isinstance(plan, _CalPlan):
            for i, b in enumerate(plan.blades):
                tasks.append((7 + 0.01 * i, 0.8, functools.partial(_calibration_blade, plan,
                                                                   b, tmp)))
        else:
            tasks.append((7, 0.0, functools.partial(lambda sec: sec, plan)))
        run = sorted(range(len(tasks)), key=lambda i: -tasks[i][1])

        def task(j: int) -> tuple[int, list[Section], float]:
            t = time.perf_counter()
            try:
                got = tasks[run[j]][2]()
            except (RascalError, ValueError, KeyError, TypeError, OSError,
                    FloatingPointError) as exc:
                # one plot that cannot be drawn must not cost the engineer the page
                log.warning("report: a plot could not be drawn: %s: %s",
                            type(exc).__name__, exc, exc_info=log.isEnabledFor(logging.DEBUG))
                got = Section(f"failed_{run[j]}", "Plot not drawn", None,
                              f"This plot could not be drawn ({type(exc).__name__}: {exc}); "
                              "see the log with -v -v.")
            return run[j], got if isinstance(got, list) else [got], time.perf_counter() - t

        done: dict[int, list[Section]] = {}
        for i, got, secs in fork_map(task, len(run), resolve_workers(0)):
            done[i] = got
            log.info("report: %s in %.2f s", ", ".join(s.key for s in got), secs)
        sections = [s for i in sorted(done, key=lambda i: tasks[i][0]) for s in done[i]]
        page = _page(inp, _summary_data(inp, faults, omega, how), sections)
        (tmp / "index.html").write_text(page, encoding="utf-8")
    log.info("report: %s written in %.2f s", final / "index.html", time.perf_counter() - t_start)
    return final / "index.html"

