"""One flight, end to end: read, reduce, write. The library call behind ``rascal-reduce run``
(and, later, each task of a batch).

The reduction's modules (``products``, ``reduce``: pyarrow, scipy.signal, about a
second) are imported while the flight log is decoded: :func:`run_flight` starts the
read (:func:`~rascal_reduce.flightlog.reader.start_read`, whose worker processes need
only what the reader has imported), imports them, then collects the read. Importing
this module stays light for the same reason.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from rascal_reduce.core.errors import (
    AssumptionWarning,
    ConfigError,
    ConfigurationMismatchWarning,
)
from rascal_reduce.core.files import atomic_output_dir, check_output_dir
from rascal_reduce.core.spill import Spill
from rascal_reduce.estimation.notes import Note, issue
from rascal_reduce.estimation.setup import check_configuration
from rascal_reduce.flightlog.reader import start_read
from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
from rascal_reduce.physics.config import (
    METADATA_KEY,
    config_differences,
    load_config,
    parse_config,
    shipped_config_path,
)

if TYPE_CHECKING:  # the heavy modules are imported while the flight is read
    from rascal_reduce.estimation.reduce import Progress, Reduction
    from rascal_reduce.flightlog.reader import Flight
    from rascal_reduce.physics.calibration import Calibration
    from rascal_reduce.physics.config import AircraftConfig

log = logging.getLogger(__name__)

#: the spill folder inside the output's temporary folder
SPILL_FOLDER = ".spill"


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_flight` did."""

    out_dir: Path
    duration_s: float
    n_blades: int
    truncated: bool
    plots: tuple[str, ...]


def run_flight(flight_path: str | Path, out_dir: str | Path, *,
               config_path: str | Path | None = None,
               calibration_path: str | Path | None = None, mode: str = "offline",
               prefilter_order: int | None = None, prefilter_cutoff_hz: float | None = None,
               figure_blade: int = 1, plots: bool = True, overwrite: bool = False,
               workers: int = 0, progress: Progress | None = None) -> RunResult:
    """Reduce ``flight_path`` into ``out_dir`` (ICD section 6), atomically.

    Inputs are checked before any work: an existing non-empty ``out_dir`` without
    ``overwrite``, the configuration, the calibration and its blades.

    The decoded flight and the whole-flight arrays derived from it are spilled to
    ``SPILL_FOLDER`` inside the output's temporary folder and memory-mapped
    (core/spill.py), so that memory does not grow with the flight; the folder is removed
    before the output is committed. ``progress``: as for ``reduce_flight``.
    """
    out = Path(out_dir)
    check_output_dir(out, overwrite)
    cfg = load_config(config_path or shipped_config_path())
    cal = load_calibration(calibration_path or shipped_calibration_path())
    check_configuration(cfg, cal, figure_blade, mode)
    assumed = default_notes(config_path, calibration_path)
    t_start = time.perf_counter()
    with atomic_output_dir(out, overwrite=overwrite) as tmp:
        spill_dir = tmp / SPILL_FOLDER
        try:
            flight, r, files, assumed = _read_and_reduce(
                flight_path, tmp, Spill(spill_dir), cfg, cal, workers, progress,
                assumed=assumed, mode=mode, prefilter_order=prefilter_order,
                prefilter_cutoff_hz=prefilter_cutoff_hz, figure_blade=figure_blade,
                plots=plots)
        finally:  # the spill files go before the folder is committed (mapped ones too)
            shutil.rmtree(spill_dir, ignore_errors=True)
    issue(assumed, [])
    truncated = flight.truncated
    del flight
    log.info("reduced and wrote %s in %.2f s", out, time.perf_counter() - t_start)
    return RunResult(out, r.duration_s, cfg.n_blades, bool(truncated),
                     tuple(f for f in files if f.startswith("plots/")))


def _read_and_reduce(flight_path: str | Path, tmp: Path, spill: Spill, cfg: AircraftConfig,
                     cal: Calibration, workers: int, progress: Progress | None, *,
                     plots: bool, assumed: list[Note], **options: Any
                     ) -> tuple[Flight, Reduction, list[str], list[Note]]:
    """The read (the reduction's imports meanwhile), then the reduction into ``tmp``;
    ``assumed`` and what the flight's metadata adds to it (:func:`metadata_notes`)."""
    t0 = time.perf_counter()
    with start_read(flight_path, workers=workers, spill=spill, progress=progress) as reading:
        t_started = time.perf_counter()
        # the reduction's heavy imports, while the workers decode (cancelled if they fail)
        from rascal_reduce.estimation.reduce import ReduceOptions
        from rascal_reduce.products.folder import write_reduction

        t_imported = time.perf_counter()
        flight = reading.result()
    t1 = time.perf_counter()
    if reading.parallel:
        log.info("read %s in %.2f s, in parallel; the reduction's imports (%.2f s) ran "
                 "meanwhile", flight_path, t1 - t0, t_imported - t_started)
    else:
        log.info("read %s in %.2f s; the reduction's imports took %.2f s", flight_path,
                 (t_started - t0) + (t1 - t_imported), t_imported - t_started)
    if flight.truncated:
        log.warning("%s: truncated recording, reduced up to %s ns (the last good sample)",
                    flight_path, flight.recovered_until_ns)
    # what the run assumed: in summary.json's warnings now, said once the run succeeded
    # (a failure is one line)
    assumed = [*assumed, *metadata_notes(flight.metadata, cfg)]
    r, files = write_reduction(tmp, flight, cfg, cal, ReduceOptions(workers=workers, **options),
                               plots=plots, spill=spill, progress=progress,
                               warned=[n.line for n in assumed])
    return flight, r, files, assumed


def default_notes(config_path: str | Path | None, calibration_path: str | Path | None
                  ) -> list[Note]:
    """What a run assumes when it is not told: the shipped aircraft configuration (its
    sensor stations, rotor and ranges) or the shipped laser calibration. Each is a warning
    and a line of ``summary.json``'s ``warnings`` (no silent fallbacks): a flight reduced
    with another aircraft's stations gets wrong scale factors and no error."""
    notes = []
    if config_path is None:
        notes.append(Note(AssumptionWarning, "no --config: the shipped aircraft "
                          f"configuration {shipped_config_path()} assumed (its sensor "
                          "stations, rotor and ranges); pass the flight's own with --config"))
    if calibration_path is None:
        notes.append(Note(AssumptionWarning, "no --calibration: the shipped laser "
                          f"calibration {shipped_calibration_path()} assumed; pass the "
                          "hangar fit of this aircraft's lasers with --calibration"))
    return notes


#: differences named in the warning, the rest counted
MAX_DIFFERENCES = 6


def metadata_notes(metadata: Mapping[str, str], cfg: AircraftConfig) -> list[Note]:
    """The configuration against the flight's own record of it: where the ``rascal.flight``
    metadata has ``aircraft_config`` (the ICD section-5 document as JSON,
    docs/icd-extensions.md) and ``cfg`` differs from it, a
    :class:`~rascal_reduce.core.errors.ConfigurationMismatchWarning` naming each key with
    the flight's value and the run's; an unreadable record is a warning too. Without the
    key nothing is said: the ICD's metadata need not carry it."""
    text = metadata.get(METADATA_KEY)
    if text is None:
        return []
    aircraft = metadata.get("aircraft")
    whose = f"aircraft {aircraft!r}" if aircraft else "the flight"
    try:
        recorded = parse_config(orjson.loads(text), source=f"metadata {METADATA_KEY}")
    except (orjson.JSONDecodeError, ConfigError) as exc:
        return [Note(ConfigurationMismatchWarning, f"the flight's metadata "
                     f"{METADATA_KEY} is not an ICD section-5 configuration, so the "
                     f"run's {cfg.source} is not checked against it ({exc})")]
    diffs = config_differences(recorded, cfg)
    if not diffs:
        return []
    more = len(diffs) - MAX_DIFFERENCES
    listed = "; ".join(diffs[:MAX_DIFFERENCES]) + (f"; and {more} more" if more > 0 else "")
    return [Note(ConfigurationMismatchWarning, f"{cfg.source} is not the configuration "
                 f"{whose} was recorded with (metadata {METADATA_KEY}, the flight's "
                 f"value vs the run's): {listed}; pass the flight's own with --config")]
