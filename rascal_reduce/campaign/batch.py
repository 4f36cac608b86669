"""Reprocess a campaign: each flight into ``OUT/<id>/``, incrementally, on local worker
processes or an existing Dask cluster, one code path for both (``docs/campaign.md``).

- **Engine.** A :class:`dask.distributed.Client`: on a ``LocalCluster`` of ``workers``
  single-threaded processes by default, or on the scheduler at ``--scheduler``. Each
  task reduces one flight and returns a small row (:func:`reduce_one`).
- **Isolation.** A task runs ``rascal-reduce run`` in a child process, with one worker
  process of its own (the flights are the parallel unit). A flight that crashes, hangs
  past ``timeout_s`` or runs out of memory takes only itself down. The child's exit code
  and last error line become the row's status and error; its peak RSS is measured.
- **Incremental.** After a flight's outputs are in place, ``OUT/<id>/fingerprint.json``
  records the sha256 of the input file, configuration, calibration and options, and the
  software version. A flight whose fingerprint matches is skipped, unless ``force``.
  The input's hash is reused while its size and mtime are unchanged, so a rerun with
  everything up to date reads no flight.
- **Atomic, and one batch at a time.** ``run`` writes each flight's folder atomically;
  the fingerprint is written last. A batch killed midway loses only the flights in
  progress. ``OUT/.batch.lock`` (an advisory ``flock``) keeps a second batch out.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import hashlib
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from rascal_reduce import __version__
from rascal_reduce.campaign.manifest import Campaign, FlightSpec, resolve
from rascal_reduce.campaign.table import row_from_outputs
from rascal_reduce.core.errors import BatchLockedError, InputError
from rascal_reduce.core.files import atomic_write_bytes
from rascal_reduce.flightlog.schemas import FLIGHT_METADATA_NAME, metadata_date

log = logging.getLogger(__name__)

LOCK_NAME = ".batch.lock"
FINGERPRINT_NAME = "fingerprint.json"
#: the fingerprint's record of the run that made the outputs, and its columns
RUN_RECORD = "run"
RUN_COLUMNS = ("status", "wall_s", "peak_rss_mb")
#: where the MCAP of each Chapter 10 flight goes, with its import's fingerprint
IMPORTS_DIR = ".imports"
STATUSES = ("ok", "partial", "failed", "skipped")


@dataclass(frozen=True)
class BatchOptions:
    """How every flight of a batch is reduced."""

    mode: str = "offline"
    plots: bool = True
    force: bool = False
    timeout_s: float | None = None


@dataclass(frozen=True)
class _Import:
    """A Chapter 10 flight's import: the map, the TMATS file and the date it is imported
    with, where the MCAP goes (``OUT/.imports/<id>.mcap``), and what it is made from."""

    map: str
    tmats: str | None
    date: str | None
    mcap: str
    fingerprint: dict[str, Any]


@dataclass(frozen=True)
class _Job:
    """One flight to reduce: everything a worker needs, all picklable and small."""

    id: str
    path: str
    tags: tuple[str, ...]
    config: str | None
    calibration: str | None
    dest: str
    fingerprint: dict[str, Any]
    mode: str
    plots: bool
    timeout_s: float | None
    recording: _Import | None = None


# --------------------------------------------------------------------------- fingerprints


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _reused_sha256(path: Path, previous: dict[str, Any] | None, key: str
                   ) -> tuple[str, list[int]]:
    """A file's sha256 and its [size, mtime]: the hash ``previous`` recorded under
    ``<key>_sha256`` while the file's size and mtime (``<key>_stat``) are unchanged, so
    that a rerun with everything up to date reads no flight."""
    st = path.stat()
    stat = [st.st_size, st.st_mtime_ns]
    if previous and previous.get(f"{key}_stat") == stat and previous.get(f"{key}_sha256"):
        return str(previous[f"{key}_sha256"]), stat
    return file_sha256(path), stat


def fingerprint(flight: Path, config: Path | None, calibration: Path | None,
                opts: BatchOptions, previous: dict[str, Any] | None = None,
                imported: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a flight's outputs were made from. ``previous`` (the recorded fingerprint)
    lends its input hash while the file's size and mtime are unchanged; ``imported`` is
    a Chapter 10 flight's import fingerprint (its map, TMATS file and date)."""
    from rascal_reduce.physics.calibration import shipped_calibration_path
    from rascal_reduce.physics.config import shipped_config_path

    input_sha, stat = _reused_sha256(flight, previous, "input")
    parts = {
        "input_sha256": input_sha,
        "config_sha256": file_sha256(config or shipped_config_path()),
        "calibration_sha256": file_sha256(calibration or shipped_calibration_path()),
        "options": {"mode": opts.mode, "plots": opts.plots},
        "software_version": __version__,
    }
    if imported is not None:
        parts["import_sha256"] = imported["sha256"]
    whole = hashlib.sha256(orjson.dumps(parts, option=orjson.OPT_SORT_KEYS)).hexdigest()
    return {**parts, "sha256": whole, "input_stat": stat}


def import_fingerprint(recording: Path, map_path: Path, tmats: Path | None,
                       date: str | None, previous: dict[str, Any] | None) -> dict[str, Any]:
    """What a Chapter 10 flight's imported MCAP is made from: the recording (its hash
    reused while its size and mtime are unchanged), the map, the TMATS file, the date,
    the software version."""
    rec_sha, stat = _reused_sha256(recording, previous, "recording")
    parts = {"recording_sha256": rec_sha, "map_sha256": file_sha256(map_path),
             "tmats_sha256": file_sha256(tmats) if tmats else None, "date": date,
             "software_version": __version__}
    whole = hashlib.sha256(orjson.dumps(parts, option=orjson.OPT_SORT_KEYS)).hexdigest()
    return {**parts, "sha256": whole, "recording_stat": stat}


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        doc = orjson.loads(path.read_bytes())
    except (OSError, orjson.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def recorded_fingerprint(dest: Path) -> dict[str, Any] | None:
    """The fingerprint of a complete earlier reduction in ``dest``, if any."""
    try:
        doc = orjson.loads((dest / FINGERPRINT_NAME).read_bytes())
    except (OSError, orjson.JSONDecodeError):
        return None
    if not (dest / "summary.json").is_file() or not isinstance(doc, dict):
        return None
    return doc


# --------------------------------------------------------------------------- the task


def reduce_one(job: _Job) -> dict[str, Any]:
    """Reduce one flight in a child process; its campaign row. Runs on a Dask worker.

    Never raises for a bad flight: the row says ``failed`` and why.
    """
    t0 = time.perf_counter()
    dest = Path(job.dest)
    flight = job.path
    peak_import = 0
    if job.recording is not None:  # a Chapter 10 flight: imported once, then reduced
        imp = job.recording
        mcap = Path(imp.mcap)
        done = _read_json(mcap.with_suffix(".json"))
        if not (mcap.is_file() and done and done.get("sha256") == imp.fingerprint["sha256"]):
            icmd = [sys.executable, "-m", "rascal_reduce", "-q", "import", job.path, "--map",
                    imp.map, "--out", imp.mcap, "--overwrite"]
            if imp.tmats:
                icmd += ["--tmats", imp.tmats]
            if imp.date:
                icmd += ["--date", imp.date]
            mcap.parent.mkdir(parents=True, exist_ok=True)
            code, err, peak_import, timed_out = _run_child(icmd, job.timeout_s)
            if code != 0:
                return _finished(job, t0, peak_import, {
                    "status": "failed", "error": "import: " + _failure(job, err, code,
                                                                       timed_out)})
            atomic_write_bytes(mcap.with_suffix(".json"),
                               orjson.dumps(imp.fingerprint, option=orjson.OPT_INDENT_2))
        flight = imp.mcap
    cmd = [sys.executable, "-m", "rascal_reduce", "run", flight, "--out", job.dest,
           "--overwrite", "--workers", "1", "--mode", job.mode]
    if job.config:
        cmd += ["--config", job.config]
    if job.calibration:
        cmd += ["--calibration", job.calibration]
    if not job.plots:
        cmd.append("--no-plots")
    code, err, peak_kib, timed_out = _run_child(cmd, job.timeout_s)
    if code != 0:
        return _finished(job, t0, max(peak_kib, peak_import),
                         {"status": "failed", "error": _failure(job, err, code, timed_out)})
    row = row_from_outputs(dest)
    row["status"] = "partial" if row.get("truncated") else "ok"
    row["error"] = ""
    row = _finished(job, t0, max(peak_kib, peak_import), row)
    # the fingerprint, with the record of the run that made the outputs: a later batch
    # that skips the flight reports these (they are not part of the hash)
    record = {**job.fingerprint, RUN_RECORD: {c: row[c] for c in RUN_COLUMNS}}
    atomic_write_bytes(dest / FINGERPRINT_NAME, orjson.dumps(record, option=orjson.OPT_INDENT_2))
    return row


def _failure(job: _Job, err: str, code: int, timed_out: bool) -> str:
    """Why a child process failed, in one line."""
    return f"timed out after {job.timeout_s:g} s" if timed_out else _last_error(err, code)


def _finished(job: _Job, t0: float, peak_kib: int, row: dict[str, Any]) -> dict[str, Any]:
    """A flight's campaign row: ``row`` (its status and outputs) and the job's own
    columns."""
    row.update({"id": job.id, "file": job.path, "tags": ",".join(job.tags),
                "fingerprint": job.fingerprint["sha256"],
                "wall_s": round(time.perf_counter() - t0, 3),
                "peak_rss_mb": round(peak_kib / 1024.0, 1)})
    return row


def _run_child(cmd: list[str], timeout_s: float | None) -> tuple[int, str, int, bool]:
    """Run ``cmd`` in its own process group; exit code, stderr, peak RSS (KiB), and
    whether it was killed for the timeout. The child is reaped with ``wait4`` for its own
    resource usage."""
    with tempfile.TemporaryFile("w+b") as err:
        # the child's cli pins BLAS to one thread itself
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        timed_out = False
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid == proc.pid:
                break
            if deadline is not None and time.monotonic() > deadline and not timed_out:
                timed_out = True
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            time.sleep(0.02)
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        err.seek(0)
        text = err.read().decode("utf-8", "replace")
    return proc.returncode, text, int(usage.ru_maxrss), timed_out


def _last_error(stderr: str, code: int) -> str:
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "error:" in ln:
            return ln.removeprefix("rascal-reduce: ").removeprefix("error: ")
    if code < 0:
        return f"killed by signal {-code}"
    return lines[-1] if lines else f"exit code {code}"


# --------------------------------------------------------------------------- the engine


@contextlib.contextmanager
def batch_lock(out: Path) -> Iterator[None]:
    """Hold ``OUT/.batch.lock`` for the batch; :class:`BatchLockedError` if another
    batch holds it. The kernel frees it when the holder exits, even killed."""
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
            raise BatchLockedError(f"{out}: another batch is writing here ({holder or 'pid ?'})"
                                   "; wait for it to finish") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} since {dt.datetime.now(dt.UTC):%Y-%m-%dT%H:%M:%SZ}"
                  .encode(), 0)
        yield
    finally:
        os.close(fd)


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A ``Client`` on ``scheduler``, or on a ``LocalCluster`` of ``workers``
    single-threaded worker processes (the same code path for both)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    # the scheduler's HTTP server on a free port: on its default, 8787, a second batch on
    # the same machine (or a Jupyter Dask session) made the cluster fail to start
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=":0", memory_limit=0,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def _failed(f: FlightSpec, error: str) -> dict[str, Any]:
    return {"id": f.id, "file": str(f.path), "tags": ",".join(f.tags), "status": "failed",
            "error": error, "fingerprint": "", "wall_s": 0.0, "peak_rss_mb": 0.0}


def _import_of(campaign: Campaign, f: FlightSpec, out: Path, map_path: Path | None,
               tmats: Path | None) -> _Import | str:
    """A Chapter 10 flight's import (its map: the flight's, the manifest's default, the
    command line's), or why it cannot be imported."""
    m = f.map or campaign.map or map_path
    if m is None:
        return (f"{f.path}: a Chapter 10 recording needs an import map: give 'map' in the "
                "manifest (the flight's or [defaults]) or batch --map")
    t = f.tmats or campaign.tmats or tmats
    mcap = out / IMPORTS_DIR / f"{f.id}.mcap"
    date = f.date.isoformat() if f.date else None
    fp = import_fingerprint(f.path, m, t, date, _read_json(mcap.with_suffix(".json")))
    return _Import(str(m), str(t) if t else None, date, str(mcap), fp)


def plan(campaign: Campaign, out: Path, opts: BatchOptions, config: Path | None,
         calibration: Path | None, map_path: Path | None = None,
         tmats: Path | None = None) -> tuple[list[_Job], list[dict[str, Any]]]:
    """The jobs to run, and the rows of the flights that are up to date (skipped)."""
    from rascal_reduce.flightlog.ch10.recording import is_chapter10

    jobs, skipped = [], []
    for f in campaign.flights:
        dest = out / f.id
        if not f.path.is_file():
            skipped.append(_failed(f, f"{f.path}: no such file"))
            continue
        imp = None
        if is_chapter10(f.path):
            got = _import_of(campaign, f, out, map_path, tmats)
            if isinstance(got, str):
                skipped.append(_failed(f, got))
                continue
            imp = got
        # the log's own date matters only for date-ranged sets: no read otherwise
        date = _flight_date(f) if campaign.sets and f.date is None else f.date
        cfg, cal = resolve(campaign, f, date, config, calibration)
        previous = recorded_fingerprint(dest)
        fp = fingerprint(f.path, cfg, cal, opts, previous,
                         imp.fingerprint if imp is not None else None)
        if not opts.force and previous and previous.get("sha256") == fp["sha256"]:
            # up to date: the row of the run that made the outputs (its time and memory;
            # unknown, not 0, for outputs made before runs were recorded)
            made = previous.get(RUN_RECORD)
            made = made if isinstance(made, dict) else {}
            row = row_from_outputs(dest)
            row.update({"id": f.id, "file": str(f.path), "tags": ",".join(f.tags),
                        "status": "skipped", "error": "", "fingerprint": fp["sha256"],
                        "wall_s": made.get("wall_s"), "peak_rss_mb": made.get("peak_rss_mb")})
            skipped.append(row)
            continue
        jobs.append(_Job(f.id, str(f.path), f.tags, str(cfg) if cfg else None,
                         str(cal) if cal else None, str(dest), fp, opts.mode, opts.plots,
                         opts.timeout_s, imp))
    return jobs, skipped


def run_batch(campaign: Campaign, out: Path, opts: BatchOptions, *, workers: int = 0,
              scheduler: str | None = None, config: Path | None = None,
              calibration: Path | None = None, map_path: Path | None = None,
              tmats: Path | None = None) -> Iterator[dict[str, Any]]:
    """Reduce every flight that is not up to date; yield each flight's row as it is
    known (the skipped ones first, then the others as they finish).

    The caller holds the lock (:func:`batch_lock`) and writes the campaign table.
    """
    jobs, skipped = plan(campaign, out, opts, config, calibration, map_path, tmats)
    yield from skipped
    if not jobs:
        return
    from dask.distributed import as_completed

    from rascal_reduce.core.processes import resolve_workers

    n = min(resolve_workers(workers), len(jobs))
    with dask_client(n, scheduler) as client:
        futures = {client.submit(reduce_one, j, key=f"reduce-{j.id}-{j.fingerprint['sha256'][:12]}",
                                 pure=False): j for j in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                yield fut.result()
            except Exception as exc:  # the worker itself died: still one row, not a crash
                yield {"id": job.id, "file": job.path, "tags": ",".join(job.tags),
                       "status": "failed", "error": f"worker failed: {exc}".splitlines()[0],
                       "fingerprint": job.fingerprint["sha256"], "wall_s": 0.0,
                       "peak_rss_mb": 0.0}


def _flight_date(f: FlightSpec) -> dt.date | None:
    """The flight's date: the manifest's, else its log's ``rascal.flight`` metadata, else
    the day (UTC) of its first message; ``None`` if the file cannot tell."""
    if f.date is not None:
        return f.date
    from rascal_reduce.flightlog.ch10.recording import is_chapter10

    if is_chapter10(f.path):  # a recording: its TMATS recording date, if it gives one
        try:
            from rascal_reduce.flightlog.ch10.recording import setup_tmats
            from rascal_reduce.flightlog.ch10.tmats import recording_date

            tm = setup_tmats(f.path)  # its first packets only, not the whole recording
            return recording_date(tm) if tm is not None else None
        except Exception:  # the import will say what is wrong with it
            return None
    try:
        from mcap.reader import make_reader

        with open(f.path, "rb") as fh:
            reader = make_reader(fh)
            for m in reader.iter_metadata():
                if m.name == FLIGHT_METADATA_NAME and "date" in m.metadata:
                    return metadata_date(m.metadata["date"])
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                ns = summary.statistics.message_start_time
                return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).date()
    except Exception:  # a damaged file: its date is unknown, the reduction will say why
        return None
    return None


