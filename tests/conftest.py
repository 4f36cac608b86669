"""Test configuration: seeded, reproducible property tests.

Hypothesis runs derandomised (a fixed seed per test) so that CI is deterministic; set
``HYPOTHESIS_PROFILE=fuzz`` (``make fuzz``) to search with fresh randomness and many more
examples.
"""

import io
import os
from collections.abc import Callable
from contextlib import redirect_stderr
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from rascal_reduce.cli import main

settings.register_profile("ci", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, max_examples=5000,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def cli_reduce() -> Callable[..., Path]:
    """A flight reduced as a user would, from the CLI: ``calibrate fit`` on the folder's
    ``hangar.csv`` into ``out/cal.toml``, then ``run`` of its ``flight.mcap`` with the
    configuration given into ``out/reduced`` (no plots). Returns ``out/reduced``; a
    non-zero exit fails with what the CLI wrote. ``extra``: more options of ``run``."""

    def run(folder: Path, config: Path, out: Path, *extra: str) -> Path:
        err = io.StringIO()
        with redirect_stderr(err):
            assert main(["-q", "calibrate", "fit", str(folder / "hangar.csv"), "--out",
                         str(out / "cal.toml")]) == 0, err.getvalue()
            assert main(["-q", "run", str(folder / "flight.mcap"), "--config", str(config),
                         "--calibration", str(out / "cal.toml"), "--out",
                         str(out / "reduced"), "--no-plots", *extra]) == 0, err.getvalue()
        return out / "reduced"

    return run


@pytest.fixture(scope="session")
def traced_reduction() -> Callable[..., tuple[int, int, int, int]]:
    """What a simulated ``maneuver`` flight of ``seconds`` (seed 2, protobuf, written
    into ``folder``) costs in one process, measured with tracemalloc, which sees numpy's
    buffers but not mapped files: ``(decoded, held, read_peak, work_peak)``, the bytes
    of the decoded arrays, those the read holds after it ends, its peak, and the
    reduction's peak above what the read holds. With ``spill``, read and reduced into a
    spill folder there (core/spill.py)."""
    import tracemalloc

    from rascal_reduce.core.spill import Spill
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.flightlog.writer import FlightWriter
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight

    cfg = load_config(shipped_config_path())
    cal = load_calibration(shipped_calibration_path())

    def measure(folder: Path, seconds: float, spill: bool) -> tuple[int, int, int, int]:
        s = simulate_flight(cfg, SimulationOptions(duration_s=seconds, seed=2,
                                                   scenario="maneuver"))
        path = folder / f"f{seconds:.0f}.mcap"
        with FlightWriter(path, encoding="protobuf") as w:
            w.write_segment(s.series)
        del s
        sp = Spill(folder / f"s{seconds:.0f}") if spill else None
        tracemalloc.start()
        try:
            fl = read_flight(path, workers=1, spill=sp)
            held, read_peak = tracemalloc.get_traced_memory()
            decoded = sum(td.t_ns.nbytes + sum(v.nbytes for v in td.fields.values())
                          for td in fl.topics.values())
            tracemalloc.reset_peak()
            reduce_flight(fl, cfg, cal, ReduceOptions(workers=1), sink=lambda c: None,
                          spill=sp)
            work_peak = tracemalloc.get_traced_memory()[1] - held
        finally:
            tracemalloc.stop()
        return decoded, held, read_peak, work_peak

    return measure
