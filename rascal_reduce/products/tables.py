"""The reduced tables of ICD section 6 (``docs/outputs.md``): ``blades.parquet``,
``tpp.parquet`` and ``health.parquet`` chunk by chunk (:class:`ParquetSink`), and
``evidence.parquet`` and ``consistency.parquet``. Pure column builders, and the sink that
appends each chunk as a row group, so the whole flight is never held in memory twice.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rascal_reduce.core.files import start_writeback
from rascal_reduce.estimation.measurements import CHANNELS
from rascal_reduce.estimation.reduce import (
    HEALTH_NAMES,
    LASER_COLUMNS,
    OUT_COLUMNS,
    SIGMA_COLUMNS,
    SOURCES,
    ChunkResult,
    Reduction,
)

TPP_COLUMNS = tuple(f"{a}_{s}" for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d")) + \
    tuple(f"{a}_{s}_dot" for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d"))
#: the 1-σ of each coefficient (mbc.tpp_sigma), after the coefficients
TPP_SIGMA_COLUMNS = tuple(f"{c}_sigma" for c in TPP_COLUMNS)
#: Parquet settings: no dictionary for float columns (it never pays); LZ4, which skips the
#: noisy float columns almost for free (zstd at level 1 would save 7 % of the bytes for
#: 50 % more writing time: 0.64 against 0.43 s on a 10-minute flight). The dictionary
#: columns (health's codes) are written as dictionaries too (:func:`parquet_options`):
#: without, Parquet writes each code as its string, which took 0.32 of a 10-minute
#: flight's 0.85 CPU-s of writing, for a larger file. Column statistics (each row
#: group's min and max) only for the times, which a reader filters on: for the float
#: columns they were a fifth of the writing (uncompressed: 6.6 against 5.2 ms a 10-MB
#: row group)
PARQUET: dict[str, Any] = {"compression": "lz4", "use_dictionary": ["blades_used"],
                           "write_statistics": ["t_ns", "start_ns"]}


def parquet_options(schema: pa.Schema) -> dict[str, Any]:
    """:data:`PARQUET`, with every dictionary column of ``schema`` dictionary-encoded."""
    dict_cols = [f.name for f in schema if pa.types.is_dictionary(f.type)]
    return {**PARQUET, "use_dictionary": [*PARQUET["use_dictionary"], *dict_cols]}


_ARROW_TYPES = {np.dtype(np.float64): pa.float64(), np.dtype(np.int64): pa.int64(),
                np.dtype(np.int8): pa.int8()}


def arrow(a: Any) -> pa.Array:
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
    """``blades.parquet`` columns of one chunk: ``t_ns``, per blade k the ICD seven, then
    per blade their seven 1-σ columns (``beta_sigma_k`` …), then per blade the laser
    flap and lag (``laser_beta_k``, ``laser_zeta_k``)."""
    cols: dict[str, Any] = {"t_ns": chunk.t_ns.astype(np.int64)}
    # the ICD's columns of every blade first, then their 1-σ, then the laser angles
    # (outputs.md)
    for group in (OUT_COLUMNS, SIGMA_COLUMNS, LASER_COLUMNS):
        for k, b in sorted(chunk.blades.items()):
            for c in group:
                cols[f"{c}_{k}"] = b[c]
    return cols


def tpp_columns(chunk: ChunkResult) -> dict[str, Any]:
    """``tpp.parquet`` columns of one chunk."""
    cols: dict[str, Any] = {"t_ns": chunk.t_ns.astype(np.int64)}
    for c in (*TPP_COLUMNS, *TPP_SIGMA_COLUMNS):
        cols[c] = chunk.tpp[c]
    cols["blades_used"] = chunk.tpp["blades_used"].astype(np.int64)
    # the rotor state the coefficients were fitted with: ψ of blade 1 as the encoder
    # gives it (ICD section 2, wrapped to [0, 2π)) and Ω = dψ/dt (docs/outputs.md)
    cols["psi_rad"] = np.mod(chunk.psi_rad, 2.0 * np.pi)
    cols["omega_rad_s"] = np.asarray(chunk.omega_rad_s, float)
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
                arrow(b[f"{system}_status"].astype(np.int8)), names)
        if "theta_source" in b:
            cols[f"theta_source_{k}"] = pa.DictionaryArray.from_arrays(
                arrow(b["theta_source"].astype(np.int8)), sources)
    return cols


class ParquetSink:
    """Append each chunk as a row group of ``blades.parquet``, ``tpp.parquet`` and
    ``health.parquet``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._writers: dict[str, pq.ParquetWriter] = {}
        self._fds: dict[str, int] = {}  # each file's, for its writeback
        self.rows = 0

    def _write(self, name: str, cols: dict[str, Any]) -> None:
        table = pa.Table.from_arrays([arrow(v) for v in cols.values()], names=list(cols))
        w = self._writers.get(name)
        if w is None:
            w = pq.ParquetWriter(self.folder / name, table.schema,
                                 **parquet_options(table.schema))
            self._writers[name] = w
            self._fds[name] = os.open(self.folder / name, os.O_RDONLY)
        w.write_table(table)
        start_writeback(self._fds[name])  # on disk by the commit (core/files.py)

    def __call__(self, chunk: ChunkResult) -> None:
        self._write("blades.parquet", blade_columns(chunk))
        self._write("tpp.parquet", tpp_columns(chunk))
        self._write("health.parquet", health_columns(chunk))
        self.rows += chunk.t_ns.size

    def close(self) -> None:
        try:
            for w in self._writers.values():
                w.close()
        finally:
            for fd in self._fds.values():
                os.close(fd)
            self._writers.clear()
            self._fds.clear()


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
            "channel": pa.DictionaryArray.from_arrays(arrow(cat(chan, np.int8)),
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
