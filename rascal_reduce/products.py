"""The reduced outputs of ICD section 6 (``docs/outputs.md``): tables, summary, files.

:func:`summary` is pure: a :class:`~rascal_reduce.reduce.Reduction` in, a JSON-able dict
out. :class:`ParquetSink` receives the reduction's chunks as they are made, and appends
them as row groups to ``blades.parquet`` and ``tpp.parquet``, so the whole flight is never
held in memory twice. :func:`reduce_to_folder` is the I/O edge: it writes everything
into a temporary folder that replaces ``--out`` in one rename.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.parquet as pq

from . import __version__
from .accel_errors import correction
from .calibration import Calibration
from .config import AircraftConfig
from .flightlog.reader import Flight
from .measurements import CHANNELS
from .outputs import atomic_output_dir
from .reduce import (
    HEALTH_NAMES,
    OUT_COLUMNS,
    SOURCES,
    ChunkResult,
    ReduceOptions,
    Reduction,
    reduce_flight,
)

log = logging.getLogger(__name__)

TPP_COLUMNS = tuple(f"{a}_{s}" for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d")) + \
    tuple(f"{a}_{s}_dot" for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d"))
#: Parquet settings: no dictionary for float columns (it never pays); LZ4, which skips the
#: noisy float columns almost for free (zstd at level 1 would save 7 % of the bytes for
#: 50 % more writing time: 0.64 against 0.43 s on a 10-minute flight)
PARQUET = {"compression": "lz4", "use_dictionary": ["blades_used"]}


_ARROW_TYPES = {np.dtype(np.float64): pa.float64(), np.dtype(np.int64): pa.int64(),
                np.dtype(np.int8): pa.int8()}


def _arrow(a: Any) -> pa.Array:
    """A zero-copy Arrow view of a numpy array (float64, int64 or int8).

    ``pa.array`` and ``pa.table`` probe every input for a pandas object, which imports
    pandas: 50 MB of memory and half a second that the reduction has no use for.
    """
    if isinstance(a, pa.Array):
        return a
    a = np.ascontiguousarray(a)
    return pa.Array.from_buffers(_ARROW_TYPES[a.dtype], a.size, [None, pa.py_buffer(a)])


def _strings(values: tuple[str, ...]) -> pa.Array:
    """An Arrow string array, built from buffers (see :func:`_arrow`)."""
    data = "".join(values).encode()
    offsets = np.cumsum([0] + [len(v.encode()) for v in values]).astype(np.int32)
    return pa.Array.from_buffers(pa.string(), len(values),
                                 [None, pa.py_buffer(offsets), pa.py_buffer(data)])


def blade_columns(chunk: ChunkResult) -> dict[str, Any]:
    """``blades.parquet`` columns of one chunk: ``t_ns`` and, per blade k, the ICD seven."""
    cols: dict[str, Any] = {"t_ns": chunk.t_ns.astype(np.int64)}
    for k, b in sorted(chunk.blades.items()):
        for c in OUT_COLUMNS:
            cols[f"{c}_{k}"] = b[c]
    return cols


def tpp_columns(chunk: ChunkResult) -> dict[str, Any]:
    """``tpp.parquet`` columns of one chunk."""
    cols: dict[str, Any] = {"t_ns": chunk.t_ns.astype(np.int64)}
    for c in TPP_COLUMNS:
        cols[c] = chunk.tpp[c]
    cols["blades_used"] = chunk.tpp["blades_used"].astype(np.int64)
    return cols


def health_columns(chunk: ChunkResult) -> dict[str, Any]:
    """``health.parquet`` columns of one chunk: ``t_ns`` and, per blade k, ``laser_k`` and
    ``accel_k``, each "ok", "degraded" or "failed", and ``theta_source_k``, where θ came
    from (``reduce.SOURCES``), all dictionary-encoded."""
    names = _strings(HEALTH_NAMES)
    sources = _strings(SOURCES)
    cols: dict[str, Any] = {"t_ns": chunk.t_ns.astype(np.int64)}
    for k, b in sorted(chunk.blades.items()):
        for system in ("laser", "accel"):
            cols[f"{system}_{k}"] = pa.DictionaryArray.from_arrays(
                _arrow(b[f"{system}_status"].astype(np.int8)), names)
        if "theta_source" in b:
            cols[f"theta_source_{k}"] = pa.DictionaryArray.from_arrays(
                _arrow(b["theta_source"].astype(np.int8)), sources)
    return cols


class ParquetSink:
    """Append each chunk as a row group of ``blades.parquet``, ``tpp.parquet`` and
    ``health.parquet``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._writers: dict[str, pq.ParquetWriter] = {}
        self.rows = 0

    def _write(self, name: str, cols: dict[str, Any]) -> None:
        table = pa.Table.from_arrays([_arrow(v) for v in cols.values()], names=list(cols))
        w = self._writers.get(name)
        if w is None:
            w = pq.ParquetWriter(self.folder / name, table.schema, **PARQUET)
            self._writers[name] = w
        w.write_table(table)

    def __call__(self, chunk: ChunkResult) -> None:
        self._write("blades.parquet", blade_columns(chunk))
        self._write("tpp.parquet", tpp_columns(chunk))
        self._write("health.parquet", health_columns(chunk))
        self.rows += chunk.t_ns.size

    def close(self) -> None:
        for w in self._writers.values():
            w.close()
        self._writers.clear()


def _f(x: float) -> float | None:
    """JSON-safe float: NaN and inf become null."""
    return float(x) if np.isfinite(x) else None


def summary(r: Reduction, cfg: AircraftConfig, cal: Calibration, options: dict[str, Any]
            ) -> dict[str, Any]:
    """``summary.json`` (ICD section 6 and ``docs/outputs.md``)."""
    accel: dict[str, Any] = {}
    for k, chans in sorted(r.accel_errors.items()):
        accel[str(k)] = {
            c: {"scale_factor": _f(chans[c].scale_factor),
                "bias_m_s2": _f(chans[c].bias_m_s2),
                "scale_factor_se": _f(chans[c].slope_se),
                "residual_rms_m_s2": _f(chans[c].residual_rms_m_s2),
                "n_used": int(chans[c].n_used),
                "status": correction(chans[c]).status}
            for c in CHANNELS}
    return {
        "accelerometers": accel,
        "faults": list(r.faults),
        "software_version": __version__,
        "mode": options.get("mode", "offline"),
        "options": options,
        "provenance": {
            "configuration": {"path": cfg.source, "sha256": cfg.sha256},
            "calibration": {"path": cal.source, "sha256": cal.sha256,
                            "hangar_sha256": cal.provenance.get("hangar_sha256", ""),
                            "created_utc": cal.provenance.get("created_utc", "")},
        },
        "input": r.input_facts,
        "causal_delay_ms": _f(r.causal_delay_ms),
        "prefilter": r.prefilter,
        "noise": r.noise,
        "lasers": {str(k): v for k, v in sorted(r.laser_counts.items())},
        "steady_state_sigma": {str(k): v for k, v in sorted(r.sigma.items())},
        "health_s": {str(k): v for k, v in sorted(r.health_s.items())},
        "consistency": {str(k): {c: {"centre": _f(w.centre), "nu_eff": _f(w.nu_eff),
                                     "threshold": _f(w.threshold),
                                     "windows_flagged": int(w.flagged.sum())}
                                 for c, w in sorted(tests.items())}
                        for k, tests in sorted(r.consistency.items())},
        "warnings": list(r.warnings),
    }


def evidence_columns(r: Reduction) -> dict[str, Any]:
    """``evidence.parquet``: the sample of scale-factor evidence, one row per sensor and
    time (``docs/outputs.md``)."""
    blade, chan, t, y, f = [], [], [], [], []
    for k, chans in sorted(r.evidence.items()):
        for j, c in enumerate(CHANNELS):
            if c not in chans:
                continue
            tt, yy, ff = chans[c]
            blade.append(np.full(tt.size, k, np.int8))
            chan.append(np.full(tt.size, j, np.int8))
            t.append(tt)
            y.append(yy)
            f.append(ff)

    def cat(parts: list[Any], dtype: Any) -> Any:
        return np.concatenate(parts).astype(dtype) if parts else np.empty(0, dtype)

    return {"blade": cat(blade, np.int8),
            "channel": pa.DictionaryArray.from_arrays(_arrow(cat(chan, np.int8)),
                                                      _strings(CHANNELS)),
            "t_ns": cat(t, np.int64), "reading_m_s2": cat(y, float),
            "predicted_m_s2": cat(f, float)}


def consistency_columns(r: Reduction) -> dict[str, Any]:
    """``consistency.parquet``: every sensor's windowed test statistic (est. 10), one row
    per window; the thresholds are in ``summary.json``."""
    cols: dict[str, Any] = {}
    for k, tests in sorted(r.consistency.items()):
        for c, w in sorted(tests.items()):
            if "start_ns" not in cols:
                cols["start_ns"] = w.start_ns.astype(np.int64)
            cols[f"mean_q_{k}_{c}"] = w.mean_q.astype(float)
    return cols


def reduce_to_folder(out_dir: str | Path, flight: Flight, cfg: AircraftConfig,
                     cal: Calibration, opts: ReduceOptions, *, overwrite: bool = False,
                     plots: bool = True) -> tuple[Path, Reduction, list[str]]:
    """Reduce ``flight`` straight into ``out_dir``, atomically (ICD section 6).

    Returns
    -------
    out_dir, reduction, files
        ``files`` lists what was written, relative to ``out_dir``.

    Raises
    ------
    OutputExistsError
        ``out_dir`` exists, is not empty, and ``overwrite`` is false.
    """
    options = {"mode": opts.mode, "prefilter_order": opts.prefilter_order,
               "prefilter_cutoff_hz": opts.prefilter_cutoff_hz,
               "figure_blade": opts.figure_blade, "plots": plots}
    with atomic_output_dir(out_dir, overwrite=overwrite) as tmp:
        sink = ParquetSink(tmp)
        try:
            r = reduce_flight(flight, cfg, cal, opts, sink=sink)
        finally:
            sink.close()
        files = ["blades.parquet", "tpp.parquet", "health.parquet"]
        for name, cols in (("evidence.parquet", evidence_columns(r)),
                           ("consistency.parquet", consistency_columns(r))):
            if cols:
                pq.write_table(pa.Table.from_arrays([_arrow(v) for v in cols.values()],
                                                    names=list(cols)), tmp / name, **PARQUET)
                files.append(name)
        files.append("summary.json")
        if plots and r.figure4 is not None:
            from .plots.figure4 import plot_figure4

            plot_figure4(r.figure4, tmp / "plots" / "figure4.png", t0_ns=r.t_start_ns)
            files.append("plots/figure4.png")
        doc = summary(r, cfg, cal, options)
        doc["outputs"] = files
        (tmp / "summary.json").write_bytes(orjson.dumps(
            doc, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY))
    log.info("reduction written to %s", out_dir)
    return Path(out_dir), r, files
