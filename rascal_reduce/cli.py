"""The ``rascal-reduce`` command line: a thin click group over the library.

Errors become exit codes at exactly one boundary, :func:`main`:

* 0 success (warnings allowed);
* 1 a runtime failure (:class:`~rascal_reduce.core.errors.ReductionError`, an unexpected
  exception), or a batch in which some flights failed;
* 2 bad input or usage (:class:`~rascal_reduce.core.errors.InputError`, click usage errors).

Every failure is one line on stderr naming the file, field or key. ``-v -v`` shows the
traceback of an unexpected error.
"""

from __future__ import annotations

import os

# One BLAS thread: the reduction parallelises itself (chunks in processes, flights in
# processes), and a threaded BLAS on tall-by-3 products only burns the other core.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import atexit  # noqa: E402
import logging  # noqa: E402
import multiprocessing  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import click  # noqa: E402

from rascal_reduce import __version__  # noqa: E402
from rascal_reduce.core.errors import InputError, RascalError, RascalWarning  # noqa: E402
from rascal_reduce.estimation import MODES  # noqa: E402

log = logging.getLogger("rascal_reduce")


class _OneLineFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.levelno >= logging.WARNING:
            return f"rascal-reduce: {record.levelname.lower()}: {msg}"
        return f"rascal-reduce: {msg}"


class _CliHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """The command's one-line log output on its stderr (removed when the command ends)."""


_SHOW_WARNING = warnings.showwarning


def _teardown_logging() -> None:
    """Undo :func:`_setup_logging` when ``main`` returns: a caller that runs commands in
    its own process (a test, a notebook, a Dask worker) keeps no handler bound to a
    stream it has since closed."""
    for name in ("rascal_reduce", "py.warnings"):
        lg = logging.getLogger(name)
        if any(isinstance(h, _CliHandler) for h in lg.handlers):
            lg.handlers[:] = [h for h in lg.handlers if not isinstance(h, _CliHandler)]
            lg.propagate = True
    logging.getLogger("rascal_reduce").setLevel(logging.NOTSET)
    logging.captureWarnings(False)
    warnings.showwarning = _SHOW_WARNING


def _setup_logging(verbose: int, quiet: int) -> None:
    n = verbose - quiet
    levels = [logging.CRITICAL, logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG]
    level = levels[min(max(n + 2, 0), len(levels) - 1)]
    handler = _CliHandler(sys.stderr)
    handler.setFormatter(_OneLineFormatter())
    root = logging.getLogger("rascal_reduce")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    logging.captureWarnings(True)
    pyw = logging.getLogger("py.warnings")
    pyw.handlers[:] = [handler]
    pyw.propagate = False
    warnings.showwarning = _show_warning
    # the library's warnings describe the data: each is shown, every time
    warnings.filterwarnings("always", category=RascalWarning)


def _show_warning(message: Warning | str, category: type[Warning], filename: str,
                  lineno: int, file: Any = None, line: str | None = None) -> None:
    """One line per warning: the library's own (RascalWarning) by their message alone,
    anything else with its class."""
    text = str(message) if issubclass(category, RascalWarning) else \
        f"{category.__name__}: {message}"
    log.warning("%s", text)


def _existing_file(ctx: click.Context, param: click.Parameter, value: str | None):
    """Callback: the path exists and is a file (else a one-line usage error)."""
    if value is None:
        return None
    p = Path(value)
    if not p.exists():
        raise click.BadParameter(f"{p}: no such file", ctx, param)
    if p.is_dir():
        raise click.BadParameter(f"{p}: is a directory, expected a file", ctx, param)
    return p


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="rascal-reduce")
@click.option("-v", "--verbose", count=True, help="More log output (repeatable).")
@click.option("-q", "--quiet", count=True, help="Less log output (repeatable).")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: int) -> None:
    """Reduce RASCAL UH-60 rotor-blade motion: flap, lag, feathering and the tip-path plane."""
    _setup_logging(verbose, quiet)
    ctx.obj = {"verbose": verbose - quiet}


@cli.command()
@click.argument("flight", callback=_existing_file)
@click.option("--json", "as_json", is_flag=True, help="Print the inspection as JSON.")
@click.option("--tmats", "tmats", is_flag=False, flag_value="-", default=None,
              metavar="[FILE]",
              help="Chapter 10: print the TMATS text (alone); with FILE, read that TMATS "
                   "instead of the recording's setup record.")
@click.option("--date", "date", default=None, metavar="YYYY-MM-DD",
              help="Chapter 10: the year of day-of-year time (default: the TMATS "
                   "recording date).")
def inspect(flight: Path, as_json: bool, tmats: str | None, date: str | None) -> None:
    """Summarise a flight log (topics, rates, spans, gaps, invalid samples, metadata), or a
    Chapter 10 recording (sources, channels, time, PCM formats, TMATS measurements)."""
    import orjson

    from rascal_reduce.flightlog.ch10.recording import is_chapter10

    if is_chapter10(flight):
        from rascal_reduce.products.inspect_recording import inspect_recording

        tmats_file = None if tmats in (None, "-") else Path(tmats)
        if tmats_file is not None and not tmats_file.is_file():
            raise InputError(f"{tmats_file}: no such TMATS file")
        if tmats == "-" and not as_json:
            from rascal_reduce.flightlog.ch10.recording import setup_tmats

            setup = setup_tmats(flight)  # the leading packets only, not the recording
            if setup is None:
                raise InputError(f"{flight}: no TMATS setup record in the recording")
            click.echo(setup.text)
            return
        day = None
        if date:
            from rascal_reduce.flightlog.importer import check_date
            from rascal_reduce.flightlog.schemas import metadata_date

            day = metadata_date(check_date(date, "--date"))
        rec_result = inspect_recording(flight, tmats_file, day)
        if as_json:
            click.echo(orjson.dumps(rec_result.to_dict(), option=orjson.OPT_INDENT_2).decode())
        else:
            click.echo(rec_result.format_text())
        return
    if tmats is not None or date is not None:
        raise InputError(f"{flight}: --tmats and --date are for Chapter 10 recordings; it is "
                         "an MCAP flight log")
    from rascal_reduce.core.errors import NoICDTopicsError
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.products.inspect import inspect_flight

    try:
        decoded = read_flight(flight)
    except NoICDTopicsError:  # any other MCAP: what it holds, and how to map it
        from rascal_reduce.flightlog.contents import mcap_contents
        from rascal_reduce.products.inspect import format_mcap_contents, mcap_contents_dict

        contents = mcap_contents(flight)
        click.echo(orjson.dumps(mcap_contents_dict(contents), option=orjson.OPT_INDENT_2)
                   .decode() if as_json else format_mcap_contents(contents))
        return
    result = inspect_flight(decoded)
    if as_json:
        click.echo(orjson.dumps(result.to_dict(), option=orjson.OPT_INDENT_2).decode())
    else:
        click.echo(result.format_text())


def _reversed_accel(option: str | None) -> tuple[int, str, float] | None:
    """``--reverse-accel BLADE:CHANNEL:S`` parsed (the simulator checks the values)."""
    if option is None:
        return None
    blade, _, rest = option.partition(":")
    channel, _, start = rest.partition(":")
    try:
        return (int(blade), channel.strip(), float(start))
    except ValueError:
        raise click.BadParameter(f"{option!r}: expected BLADE:CHANNEL:SECONDS, e.g. 2:f1:12.5",
                                 param_hint="'--reverse-accel'") from None


@cli.command()
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Output folder (must be new or empty, unless --overwrite).")
@click.option("--duration", "duration_s", default=60.0, show_default=True, type=float,
              help="Flight length, s.")
@click.option("--seed", default=0, show_default=True, type=int, help="Random seed.")
@click.option("--scenario", default="nominal", show_default=True,
              type=click.Choice(["nominal", "maneuver", "faults", "hover", "pullup", "edge"]))
@click.option("--encoding", default="json", show_default=True,
              type=click.Choice(["json", "protobuf"]))
@click.option("--rate-hz", type=float, default=None,
              help="Set every sensor's rate (default: accel 1000, laser 500, azimuth 1000, "
                   "hub 200 Hz).")
@click.option("--rate", "rates_opt", multiple=True, metavar="SENSOR=HZ",
              help="One sensor group's rate, after --rate-hz: accel, laser, azimuth or hub "
                   "(repeatable), e.g. --rate laser=263.")
@click.option("--timing-scatter", type=click.FloatRange(0.0, 0.45), default=None,
              help="Every sample's time scatters uniformly by ± this many periods "
                   "(default 0.06, as a real recorder's; 0 for an ideal clock).")
@click.option("--config", "config_path", callback=_existing_file, default=None,
              help="Aircraft TOML (default: the shipped calibrations/rascal-uh60.toml).")
@click.option("--format", "fmt", default="mcap", show_default=True,
              type=click.Choice(["mcap", "ch10"]),
              help="ch10: also the recorder's own IRIG 106 Chapter 10 file (flight.ch10, "
                   "its TMATS flight.tmats and import-map.toml); the lasers' rate is the PCM "
                   "frame rate (docs/simulator.md).")
@click.option("--pcm-mode", default="packed", show_default=True,
              type=click.Choice(["packed", "unpacked", "throughput"]),
              help="ch10: the PCM packets' data mode.")
@click.option("--recorder-fault", "recorder_faults", multiple=True,
              type=click.Choice(["checksum", "cut", "lock", "gap", "time"]),
              help="ch10: a recorder's fault (repeatable): a checksum error, a packet cut "
                   "short, minor frames without lock, a packet missing, the IRIG time "
                   "source lost for 3 s.")
@click.option("--analog-azimuth", is_flag=True,
              help="ch10: record the azimuth as an analog channel (Analog Format 1, a "
                   "resolver digitised at twice the frame rate) instead of PCM words.")
@click.option("--no-recording-date", is_flag=True,
              help="ch10: leave the recording date (R-1\\RI4) out of the TMATS, so that the "
                   "day-of-year time needs --date to import.")
@click.option("--laser-toggle", is_flag=True,
              help="Blade 1's d2 loses its reflection over a quarter of every revolution "
                   "(an obstruction): the lasers' availability changes at 1/rev.")
@click.option("--reverse-accel", "reverse_accel", default=None, metavar="BLADE:CHANNEL:S",
              help="An accelerometer turns reversed in flight: that blade's channel (f1, f2, "
                   "l1, l2) reads -k*f + b from S seconds on (a fault of kind reversed).")
@click.option("--laser-noise-um", "laser_noise_um", type=click.FloatRange(0.0, 1000.0),
              default=None, help="The lasers' distance noise in flight, µm (1 σ; default "
                                 "10; 45 gives a1's flap angle noise).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output folder.")
def simulate(out_dir: Path, duration_s: float, seed: int, scenario: str, encoding: str,
             rate_hz: float | None, rates_opt: tuple[str, ...], timing_scatter: float | None,
             config_path: Path | None, fmt: str, pcm_mode: str,
             recorder_faults: tuple[str, ...], analog_azimuth: bool, no_recording_date: bool,
             laser_toggle: bool, reverse_accel: str | None, laser_noise_um: float | None,
             overwrite: bool) -> None:
    """Simulate a flight: flight.mcap, hangar.csv, aircraft.toml, truth.parquet, truth.json
    (with --format ch10, also flight.ch10, flight.tmats and import-map.toml)."""
    from dataclasses import replace

    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import (
        SensorRates,
        SimulationOptions,
        simulate_flight,
        write_simulation,
    )

    cfg = load_config(config_path or shipped_config_path())
    rates = SensorRates() if rate_hz is None else SensorRates.all_at(rate_hz)
    given: set[str] = set()
    for item in rates_opt:
        name, _, value = item.partition("=")
        key = f"{name.strip()}_hz"
        try:
            hz = float(value)
        except ValueError:
            hz = float("nan")
        if key not in rates.__dict__ or not hz > 0:
            raise click.BadParameter(f"{item!r}: expected SENSOR=HZ with SENSOR one of accel, "
                                     "laser, azimuth, hub and HZ a positive number",
                                     param_hint="'--rate'")
        rates = replace(rates, **{key: hz})
        given.add(key)
    if fmt == "mcap" and (pcm_mode != "packed" or recorder_faults or no_recording_date
                          or analog_azimuth):
        raise click.BadParameter("--pcm-mode, --recorder-fault, --analog-azimuth and "
                                 "--no-recording-date are for --format ch10",
                                 param_hint="'--format'")
    if fmt == "ch10" and (rate_hz is not None or given - {"laser_hz"}
                          or timing_scatter is not None):
        raise click.BadParameter("a Chapter 10 flight's PCM frame fixes its sample times: "
                                 "give only --rate laser=HZ (the frame rate; the "
                                 "accelerometers and the azimuth run at twice it, the hub "
                                 "force at a quarter), and no --rate-hz or --timing-scatter",
                                 param_hint="'--format ch10'")
    opt = SimulationOptions(duration_s=duration_s, seed=seed, scenario=scenario, rates=rates,
                            laser_toggle=laser_toggle,
                            reversed_in_flight=_reversed_accel(reverse_accel))
    if timing_scatter is not None:
        opt = replace(opt, timing_scatter=timing_scatter)
    if laser_noise_um is not None:
        opt = replace(opt, laser_noise_m=laser_noise_um * 1e-6)
    from rascal_reduce.core.files import check_output_dir

    check_output_dir(out_dir, overwrite)  # fail before the work, not after
    if fmt == "ch10":
        from rascal_reduce.sim.ch10 import (
            RecordingOptions,
            simulate_recording,
            write_recording_folder,
        )

        ro = RecordingOptions(pcm_mode, tuple(dict.fromkeys(recorder_faults)),
                              not no_recording_date, analog_azimuth=analog_azimuth)
        srec = simulate_recording(cfg, opt, ro)
        write_recording_folder(out_dir, srec, cfg, encoding=encoding, overwrite=overwrite)
        click.echo(f"simulated {scenario} flight ({duration_s:g} s, seed {seed}) written to "
                   f"{out_dir}/: flight.ch10 ({pcm_mode} PCM, "
                   f"{srec.plan.layout.bit_rate_bps:g} b/s), flight.mcap ({encoding})")
        return
    sim = simulate_flight(cfg, opt)
    write_simulation(out_dir, sim, cfg, encoding=encoding, overwrite=overwrite)
    click.echo(f"simulated {scenario} flight ({duration_s:g} s, seed {seed}, {encoding}) "
               f"written to {out_dir}/")


@cli.command()
@click.argument("flight", callback=_existing_file)
@click.option("--config", "config_path", callback=_existing_file, default=None,
              help="Aircraft TOML (default: calibrations/rascal-uh60.toml).")
@click.option("--calibration", "cal_path", callback=_existing_file, default=None,
              help="Laser calibration TOML (default: calibrations/rascal-uh60-lasers.toml).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Output folder (default: reduced/<flight stem>/).")
@click.option("--mode", default="offline", show_default=True,
              type=click.Choice(list(MODES)),
              help="offline: zero-phase prefilter, filter and smoother; causal: the paper's "
                   "causal prefilter and the forward filter only; realtime: strictly causal, "
                   "no prefilter, the elastic errors modelled (docs/estimation.md §13).")
@click.option("--prefilter-order", type=click.IntRange(1, 24), default=None,
              help="Butterworth order (default: 16 offline, 6 causal).")
@click.option("--prefilter-cutoff-hz", type=click.FloatRange(0.5, None), default=None,
              help="Butterworth corner, Hz (default: 2.5/rev offline, 12 Hz causal).")
@click.option("--blade", "figure_blade", type=click.IntRange(1, None), default=1,
              show_default=True, help="Blade of the figure-4 comparison plot.")
@click.option("--no-plots", is_flag=True, help="Do not draw plots.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output folder.")
@click.option("--workers", type=click.IntRange(0, 64), default=0, show_default=True,
              help="Worker processes for this flight's read and reduction (0: one per CPU).")
def run(flight: Path, config_path: Path | None, cal_path: Path | None, out_dir: Path | None,
        mode: str, prefilter_order: int | None, prefilter_cutoff_hz: float | None,
        figure_blade: int, no_plots: bool, overwrite: bool, workers: int) -> None:
    """Reduce a flight: blade states, the tip-path plane, a summary and the figure-4 plot."""
    from rascal_reduce.products.pipeline import run_flight

    out = out_dir or Path("reduced") / flight.stem
    progress = RunProgress()
    try:
        result = run_flight(flight, out, config_path=config_path, calibration_path=cal_path,
                            mode=mode, prefilter_order=prefilter_order,
                            prefilter_cutoff_hz=prefilter_cutoff_hz,
                            figure_blade=figure_blade, plots=not no_plots,
                            overwrite=overwrite, workers=workers, progress=progress)
    finally:
        progress.close()
    click.echo(f"reduced {flight} ({result.duration_s:.1f} s, {result.n_blades} blades, "
               f"{mode}) into {out}/")
    if result.plots:
        click.echo(f"plots: {', '.join(str(out / p) for p in result.plots)}")


def _meta_items(ctx: click.Context, param: click.Parameter, value: tuple[str, ...]
                ) -> dict[str, str]:
    """Callback: ``--meta KEY=VALUE`` options as a dict (else a one-line usage error)."""
    out = {}
    for item in value:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise click.BadParameter(f"{item!r}: expected KEY=VALUE", ctx, param)
        out[key.strip()] = text
    return out


@cli.command("import")
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--out", "out_path", required=True, type=click.Path(path_type=Path),
              help="The flight log to write (.mcap).")
@click.option("--map", "map_path", callback=_existing_file, default=None,
              help="Import map TOML: files and columns to topics and fields, time, units "
                   "(default: SRC is a folder of per-topic files).")
@click.option("--encoding", default="json", show_default=True,
              type=click.Choice(["json", "protobuf"]))
@click.option("--flight-id", default=None, help="rascal.flight 'flight_id' (default: the "
              "output's name).")
@click.option("--aircraft", default=None, help="rascal.flight 'aircraft'.")
@click.option("--date", default=None, help="rascal.flight 'date', ISO 8601 (default: the "
              "first sample's time).")
@click.option("--description", default=None, help="rascal.flight 'description'.")
@click.option("--meta", "meta", multiple=True, metavar="KEY=VALUE", callback=_meta_items,
              help="Any rascal.flight key (repeatable); the options above win.")
@click.option("--tmats", "tmats_path", callback=_existing_file, default=None,
              help="Chapter 10: a TMATS file that takes precedence over the recording's own "
                   "setup record.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
def import_cmd(src: Path, out_path: Path, map_path: Path | None, encoding: str,
               flight_id: str | None, aircraft: str | None, date: str | None,
               description: str | None, meta: dict[str, str], tmats_path: Path | None,
               overwrite: bool) -> None:
    """Import CSV, Parquet or MATLAB files, or an IRIG 106 Chapter 10 recording, into an
    ICD flight log (docs/how-to/import.md, docs/how-to/ch10.md)."""
    from rascal_reduce.flightlog.importer import import_flight

    named = {"flight_id": flight_id, "aircraft": aircraft, "date": date,
             "description": description}
    md = {**meta, **{k: v for k, v in named.items() if v is not None}}
    res = import_flight(src, out_path, map_path=map_path, encoding=encoding, metadata=md,
                        overwrite=overwrite, tmats_path=tmats_path)
    n = sum(res.n_samples.values())
    click.echo(f"imported {len(res.n_samples)} topics ({n} samples, {res.duration_s:.1f} s, "
               f"{encoding}) into {res.path}")
    if res.lost_spans_ns:
        lost = sum(b - a for a, b in res.lost_spans_ns) * 1e-9
        click.echo(f"the recording lost {len(res.lost_spans_ns)} span(s), {lost:.3f} s in all "
                   "(rascal.import lost_spans_ns; see the warnings)")


def _existing_dir(ctx: click.Context, param: click.Parameter, value: Path | None):
    if value is None:
        return None
    p = Path(value)
    if not p.is_dir():
        raise InputError(f"{p}: not a folder of reduced outputs (no such directory)")
    return p


@cli.command()
@click.argument("reduced", type=click.Path(path_type=Path), callback=_existing_dir)
@click.option("--open", "open_browser", is_flag=True, help="Open the page in a browser.")
@click.option("--overwrite", is_flag=True, help="Replace an existing DIR/report/.")
@click.option("--reference", type=click.Path(path_type=Path), default=None,
              help="The frequency response's reference: a truth table (t_ns, beta_k) or "
                   "the offline reduction of the same flight.")
@click.option("--compare", type=click.Path(path_type=Path), multiple=True,
              help="Another reduction of the same flight (its mode's flap in the frequency "
                   "response); repeatable.")
def report(reduced: Path, open_browser: bool, overwrite: bool, reference: Path | None,
           compare: tuple[Path, ...]) -> None:
    """Build REDUCED/report/index.html: the summary table and every plot (docs/report.md)."""
    from rascal_reduce.products.report import build_report

    index = build_report(reduced, overwrite=overwrite, reference=reference, compare=compare)
    click.echo(f"report: {index}")
    if open_browser:
        import webbrowser

        webbrowser.open(index.resolve().as_uri())


@cli.command()
@click.argument("reduced", type=click.Path(path_type=Path), callback=_existing_dir)
@click.option("--format", "fmt", required=True, type=click.Choice(["csv", "mat", "mcap",
                                                                   "parquet"]),
              help="csv: one wide file; mat: MATLAB v5; mcap: for Foxglove; parquet: one "
                   "wide file.")
@click.option("--start", "start_s", type=float, default=None,
              help="Start of the window, s from the first row.")
@click.option("--end", "end_s", type=float, default=None,
              help="End of the window, s from the first row.")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.001), default=None,
              help="Resample to this rate, Hz (anti-aliased). For mcap, the rate of the "
                   "scalar plot topics (default 100 Hz).")
@click.option("--out", "out_path", type=click.Path(path_type=Path), default=None,
              help="Output file (default: REDUCED/export/<stem>.<ext>).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
def export(reduced: Path, fmt: str, start_s: float | None, end_s: float | None,
           rate_hz: float | None, out_path: Path | None, overwrite: bool) -> None:
    """Export the reduced time histories to CSV, MATLAB, MCAP or Parquet (docs/export.md)."""
    from rascal_reduce.products.export import export_reduction, layout_output

    path = export_reduction(reduced, fmt, start_s=start_s, end_s=end_s, rate_hz=rate_hz,
                            out=out_path, overwrite=overwrite)
    click.echo(f"exported {fmt}: {path}")
    if fmt == "mcap":
        click.echo(f"Foxglove layout: {layout_output(path)} (Layouts → Import from file)")


@cli.command()
@click.argument("campaign", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Campaign output folder: OUT/<flight id>/ and the campaign table.")
@click.option("--config", "config_path", callback=_existing_file, default=None,
              help="Aircraft TOML for flights the manifest does not assign one.")
@click.option("--calibration", "cal_path", callback=_existing_file, default=None,
              help="Laser calibration for flights the manifest does not assign one.")
@click.option("--workers", type=click.IntRange(0, 256), default=0, show_default=True,
              help="Local worker processes (0: one per CPU).")
@click.option("--scheduler", default=None,
              help="An existing Dask scheduler, tcp://HOST:PORT, instead of local workers.")
@click.option("--no-plots", is_flag=True, help="Do not draw each flight's plots.")
@click.option("--force", is_flag=True, help="Reduce again the flights that are up to date.")
@click.option("--mode", default=None, type=click.Choice(list(MODES)),
              help="Reduction mode (default: the manifest's, else offline).")
@click.option("--timeout", "timeout_s", type=click.FloatRange(min=1.0), default=None,
              help="Give up on a flight after this many seconds.")
@click.option("--map", "map_path", callback=_existing_file, default=None,
              help="Import map for Chapter 10 flights the manifest does not assign one.")
@click.option("--tmats", "tmats_path", callback=_existing_file, default=None,
              help="TMATS file for Chapter 10 flights the manifest does not assign one.")
def batch(campaign: Path, out_dir: Path, config_path: Path | None, cal_path: Path | None,
          workers: int, scheduler: str | None, no_plots: bool, force: bool, mode: str | None,
          timeout_s: float | None, map_path: Path | None, tmats_path: Path | None) -> None:
    """Reduce a campaign: a folder of .mcap flights and Chapter 10 recordings, or a
    campaign.toml (docs/campaign.md)."""
    from rascal_reduce.campaign.batch import BatchOptions, batch_lock, run_batch
    from rascal_reduce.campaign.manifest import load_campaign
    from rascal_reduce.campaign.table import write_campaign

    if workers and scheduler:
        raise InputError("--workers and --scheduler exclude each other")
    c = load_campaign(campaign)
    opts = BatchOptions(mode=mode or c.mode, plots=not no_plots, force=force,
                        timeout_s=timeout_s)
    progress = _Progress(len(c.flights), sys.stderr.isatty())
    rows = []
    with batch_lock(out_dir):
        try:
            for row in run_batch(c, out_dir, opts, workers=workers, scheduler=scheduler,
                                 config=config_path, calibration=cal_path, map_path=map_path,
                                 tmats=tmats_path):
                rows.append(row)
                progress.update(row)
        finally:
            order = {f.id: i for i, f in enumerate(c.flights)}
            rows.sort(key=lambda r: order.get(r["id"], len(order)))
            if rows:
                write_campaign(out_dir, rows)
    progress.close()
    failed = sum(r["status"] == "failed" for r in rows)
    click.echo(f"campaign: {progress.summary()}; table {out_dir / 'campaign.parquet'}, "
               f"page {out_dir / 'campaign.html'}")
    if failed:
        from rascal_reduce.core.errors import ReductionError

        raise ReductionError(f"{failed} of {len(rows)} flights failed; see "
                             f"{out_dir / 'campaign.csv'}")


class RunProgress:
    """``run``'s progress bar (click's), by flight time, with the rate in flight seconds
    per second and the time remaining; on a terminal and for a flight longer than
    ``MIN_S`` only (otherwise nothing: the log lines stay as they are). Called as the
    read's and ``reduce_flight``'s ``progress(stage, flight_s, duration_s)``: the read
    (stage ``"read"``, a parallel read only) fills the first ``READ_SHARE`` of the bar,
    its measured share of a JSON run (2.6 of 9.2 s on the 10-minute flight), the
    reduction the rest."""

    MIN_S = 60.0
    READ_SHARE = 0.3

    def __init__(self, file: Any = None) -> None:
        import time

        self.file = file if file is not None else sys.stderr
        self.bar: Any = None
        self.pos = 0
        self.t0 = time.monotonic()

    def __call__(self, stage: str, flight_s: float, duration_s: float) -> None:
        if duration_s <= self.MIN_S or not self.file.isatty():
            return
        share = self.READ_SHARE
        flight_s = share * flight_s if stage == "read" else \
            share * duration_s + (1.0 - share) * flight_s
        if self.bar is None:
            self.bar = click.progressbar(length=max(1, int(round(duration_s))),
                                         label="reducing", file=self.file, show_eta=True,
                                         show_pos=True, item_show_func=self._item, width=24)
            self.bar.__enter__()
        step = max(0, int(flight_s) - self.pos)
        self.pos += step
        self.bar.update(step, stage)

    def _item(self, stage: str | None) -> str:
        import time

        rate = self.pos / max(time.monotonic() - self.t0, 1e-3)
        return f"{stage or ''}, {rate:.0f} flight-s/s" if stage else ""

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


class _Progress:
    """A progress bar on a TTY (done, failed and skipped counts, ETA); one plain line per
    flight otherwise."""

    def __init__(self, total: int, tty: bool) -> None:
        import time

        self.total, self.tty, self.t0 = total, tty, time.monotonic()
        self.counts = dict.fromkeys(("ok", "partial", "failed", "skipped"), 0)
        self.worked = 0

    def summary(self) -> str:
        return ", ".join(f"{v} {k}" for k, v in self.counts.items()) + f" of {self.total}"

    def update(self, row: dict) -> None:
        import time

        self.counts[row["status"]] = self.counts.get(row["status"], 0) + 1
        done = sum(self.counts.values())
        if row["status"] != "skipped":
            self.worked += 1
        if not self.tty:
            err = f": {row['error']}" if row.get("error") else ""
            click.echo(f"[{done}/{self.total}] {row['id']} {row['status']} "
                       f"{row.get('wall_s', 0):.1f} s{err}", err=True)
            return
        elapsed = time.monotonic() - self.t0
        left = self.total - done
        eta = elapsed / self.worked * left if self.worked else float("nan")
        width = 30
        fill = int(width * done / max(self.total, 1))
        eta_s = f"{eta:5.0f} s" if eta == eta else "    ? s"
        click.echo(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{self.total}  "
                   f"ok {self.counts['ok'] + self.counts['partial']}  failed "
                   f"{self.counts['failed']}  skipped {self.counts['skipped']}  ETA {eta_s}",
                   err=True, nl=False)

    def close(self) -> None:
        if self.tty:
            click.echo("", err=True)


@cli.group()
def calibrate() -> None:
    """Laser calibration equations: fit them, check them, plot them."""


def _parse_blades(ctx: click.Context, param: click.Parameter, value: str | None):
    if value is None:
        return None
    try:
        blades = [int(b) for b in value.split(",") if b.strip()]
    except ValueError:
        raise click.BadParameter(f"expected blade numbers like 1,2,3, got {value!r}", ctx,
                                 param) from None
    if not blades or min(blades) < 1:
        raise click.BadParameter(f"expected blade numbers >= 1, got {value!r}", ctx, param)
    return blades


@calibrate.command("fit")
@click.argument("hangar", callback=_existing_file)
@click.option("--out", "out_path", required=True, type=click.Path(path_type=Path),
              help="Calibration TOML to write.")
@click.option("--order", default="auto", show_default=True,
              type=click.Choice(["2", "3", "4", "auto"]),
              help="Polynomial order; 2 is the paper's quadratic; auto picks by cross-validation.")
@click.option("--blades", callback=_parse_blades, default=None,
              help="Comma-separated blades to fit (default: all in the file).")
@click.option("--overwrite", is_flag=True, help="Replace an existing calibration file.")
def calibrate_fit(hangar: Path, out_path: Path, order: str, blades: list[int] | None,
                  overwrite: bool) -> None:
    """Fit the calibration equations to hangar data (ICD section 4)."""
    from rascal_reduce.core.errors import OutputExistsError
    from rascal_reduce.core.files import atomic_write_bytes
    from rascal_reduce.physics.calibration import fit_calibration, read_hangar_csv, to_toml

    if out_path.exists() and not overwrite:
        raise OutputExistsError(f"{out_path}: exists (use --overwrite to replace it)")
    cal = fit_calibration(read_hangar_csv(hangar), order=order if order == "auto" else int(order),
                          blades=blades)
    atomic_write_bytes(out_path, to_toml(cal).encode())
    deg = 180.0 / 3.141592653589793
    for b, bc in sorted(cal.blades.items()):
        parts = [f"{n} order {f.order} fit {f.fit_rms_rad * deg:.4f} "
                 f"cv {f.cv_rms_rad * deg:.4f} deg"
                 for n, f in bc.angles.items()]
        click.echo(f"blade {b}: " + "; ".join(parts))
    click.echo(f"calibration written to {out_path}")


@calibrate.command("check")
@click.argument("calibration", callback=_existing_file)
@click.argument("hangar", callback=_existing_file)
@click.option("--json", "as_json", is_flag=True, help="Print the residuals as JSON.")
def calibrate_check(calibration: Path, hangar: Path, as_json: bool) -> None:
    """Residuals of a calibration against another hangar run (a pre- or post-flight check)."""
    import orjson

    from rascal_reduce.physics.calibration import (
        check_calibration,
        load_calibration,
        read_hangar_csv,
    )

    res = check_calibration(load_calibration(calibration), read_hangar_csv(hangar))
    if as_json:
        doc = {"blades": {str(b): {n: {"rms_rad": c.rms_rad, "max_rad": c.max_rad, "n": c.n}
                                   for n, c in angles.items()} for b, angles in res.items()}}
        click.echo(orjson.dumps(doc).decode())
    else:
        deg = 180.0 / 3.141592653589793
        click.echo(f"{'blade':>5} {'angle':>6} {'rms deg':>9} {'max deg':>9} {'cv deg':>9} "
                   f"{'n':>5}  verdict")
        for b, angles in res.items():
            for n, c in angles.items():
                verdict = "DRIFTED: residuals exceed the fit's own cross-validated error" \
                    if c.drifted else "ok"
                click.echo(f"{b:>5} {n:>6} {c.rms_rad * deg:9.5f} {c.max_rad * deg:9.5f} "
                           f"{c.cv_rms_rad * deg:9.5f} {c.n:>5}  {verdict}")
    drifted = [(b, n) for b, a in res.items() for n, c in a.items() if c.drifted]
    if drifted:
        log.warning("calibration %s has drifted against %s: %s", calibration, hangar,
                    ", ".join(f"blade {b} {n}" for b, n in drifted))


@calibrate.command("plot")
@click.argument("calibration", callback=_existing_file)
@click.argument("hangar", callback=_existing_file)
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Folder for the PNGs.")
def calibrate_plot(calibration: Path, hangar: Path, out_dir: Path) -> None:
    """Draw each blade's calibration surfaces (the paper's figure 3) with residual histograms."""
    from rascal_reduce.physics.calibration import ANGLES, load_calibration, read_hangar_csv
    from rascal_reduce.plots.calibration import plot_surface

    cal = load_calibration(calibration)
    h = read_hangar_csv(hangar)
    written = []
    for b in h.blades:
        if b not in cal.blades:
            from rascal_reduce.core.errors import CalibrationError

            raise CalibrationError(f"{calibration}: calibration has no blade {b}, which "
                                   f"{hangar} has")
        ang, d = h.select(b)
        for name in ANGLES:
            written.append(plot_surface(cal.blades[b], name, ang, d,
                                        out_dir / f"calibration_blade{b}_{name}.png"))
    click.echo(f"{len(written)} plots written to {out_dir}/")


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point: run the CLI and map every failure to an exit code."""
    signal.signal(signal.SIGTERM, _terminate)
    verbose = sum(a in ("-v", "--verbose") for a in (argv or sys.argv[1:]))
    try:
        return _main(argv, verbose)
    finally:
        _teardown_logging()


def _main(argv: list[str] | None, verbose: int) -> int:
    """:func:`main`'s body: the command, and the one boundary from errors to exit codes."""
    try:
        cli.main(args=argv, prog_name="rascal-reduce", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.ClickException as exc:
        msg = exc.format_message().splitlines()[0] if exc.format_message() else str(exc)
        # the program's name once: "rascal-reduce run: error: …" for a command's usage
        where = "rascal-reduce"
        if isinstance(exc, click.UsageError) and exc.ctx is not None:
            where = exc.ctx.command_path
        click.echo(f"{where}: error: {msg}", err=True)
        return exc.exit_code
    except click.exceptions.Abort as exc:
        # click turns a KeyboardInterrupt (Ctrl-C, or SIGTERM via _terminate) into Abort
        if isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            click.echo("rascal-reduce: interrupted; no partial outputs were left", err=True)
            return 130
        click.echo("rascal-reduce: aborted", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("rascal-reduce: interrupted; no partial outputs were left", err=True)
        return 130
    except RascalError as exc:
        click.echo(f"rascal-reduce: error: {_one_line(exc)}", err=True)
        return exc.exit_code
    except Exception as exc:  # the one boundary: never a traceback unless asked
        if verbose > 1:
            raise
        kind = "bad input" if isinstance(exc, InputError) else "internal error"
        click.echo(f"rascal-reduce: {kind}: {type(exc).__name__}: {_one_line(exc)} "
                   "(run with -v -v for the traceback)", err=True)
        return 1
    return 0


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


def console_main() -> None:
    """``rascal-reduce`` console script.

    When :func:`main` succeeds, every output is on disk: written, flushed to storage and
    renamed into place (core/files.py), and every worker process and thread has been joined.
    What is left of the process is the interpreter's teardown of the imported modules
    (numpy, scipy, pyarrow): 0.2–0.3 s of a 6-s run. So the exit handlers run (logging's
    flush among them), the standard streams are flushed, and the process ends without the
    teardown. Any other ending (an error, an interrupt, a thread or child still alive)
    exits the usual way, which joins what is left in the proper order.
    """
    code = main()
    if code != 0 or threading.active_count() > 1 or multiprocessing.active_children():
        sys.exit(code)
    try:
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    except BaseException:  # a closed pipe, an exit handler's failure: exit the usual way
        sys.exit(code)
    os._exit(code)
