"""The output folder of ICD section 6 (``docs/outputs.md``): :func:`reduce_to_folder`
is the I/O edge. It reduces a flight straight into a temporary folder, its tables chunk by
chunk (``tables.py``), then the summary (``summary.py``) and figure 4, and the folder
replaces ``--out`` in one rename.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path

import orjson
import pyarrow as pa
import pyarrow.parquet as pq

from rascal_reduce.core.files import atomic_output_dir
from rascal_reduce.core.spill import Spill
from rascal_reduce.estimation.reduce import Progress, ReduceOptions, Reduction, reduce_flight
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AircraftConfig
from rascal_reduce.products.summary import summary
from rascal_reduce.products.tables import (
    ParquetSink,
    arrow,
    consistency_columns,
    evidence_columns,
    parquet_options,
)

log = logging.getLogger(__name__)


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
    with atomic_output_dir(out_dir, overwrite=overwrite) as tmp:
        r, files = write_reduction(tmp, flight, cfg, cal, opts, plots=plots)
    log.info("reduction written to %s", out_dir)
    return Path(out_dir), r, files


def write_reduction(tmp: Path, flight: Flight, cfg: AircraftConfig, cal: Calibration,
                    opts: ReduceOptions, *, plots: bool = True, spill: Spill | None = None,
                    progress: Progress | None = None, warned: list[str] | None = None
                    ) -> tuple[Reduction, list[str]]:
    """Reduce ``flight`` into the (temporary) folder ``tmp``: the tables as the chunks
    arrive, then the summary and figure 4. ``spill`` and ``progress``: as for
    :func:`~rascal_reduce.estimation.reduce.reduce_flight`; ``warned``: the caller's
    warning lines (what it assumed), first in ``summary.json``'s ``warnings``."""
    options = {"mode": opts.mode, "prefilter_order": opts.prefilter_order,
               "prefilter_cutoff_hz": opts.prefilter_cutoff_hz,
               "figure_blade": opts.figure_blade, "plots": plots}
    sink = ParquetSink(tmp)
    try:
        r = reduce_flight(flight, cfg, cal, opts, sink=sink, spill=spill, progress=progress)
    finally:
        sink.close()
    files = ["blades.parquet", "tpp.parquet", "health.parquet"]
    for name, cols in (("evidence.parquet", evidence_columns(r)),
                       ("consistency.parquet", consistency_columns(r))):
        if cols:
            table = pa.Table.from_arrays([arrow(v) for v in cols.values()], names=list(cols))
            pq.write_table(table, tmp / name, **parquet_options(table.schema))
            files.append(name)
    files.append("summary.json")
    if plots and r.figure4 is not None:
        from rascal_reduce.plots.figure4 import Figure4, plot_figure4

        plot_figure4(Figure4(**asdict(r.figure4)), tmp / "plots" / "figure4.png",
                     t0_ns=r.t_start_ns)
        files.append("plots/figure4.png")
    doc = summary(r, flight, cfg, cal, options)
    doc["warnings"] = [*(warned or []), *doc["warnings"]]
    doc["outputs"] = files
    (tmp / "summary.json").write_bytes(orjson.dumps(
        doc, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY))
    return r, files
