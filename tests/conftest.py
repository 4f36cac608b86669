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
def cli_reduce() -> Callable[[Path, Path, Path], Path]:
    """A flight reduced as a user would, from the CLI: ``calibrate fit`` on the folder's
    ``hangar.csv`` into ``out/cal.toml``, then ``run`` of its ``flight.mcap`` with the
    configuration given into ``out/reduced`` (no plots). Returns ``out/reduced``; a
    non-zero exit fails with what the CLI wrote."""

    def run(folder: Path, config: Path, out: Path) -> Path:
        err = io.StringIO()
        with redirect_stderr(err):
            assert main(["-q", "calibrate", "fit", str(folder / "hangar.csv"), "--out",
                         str(out / "cal.toml")]) == 0, err.getvalue()
            assert main(["-q", "run", str(folder / "flight.mcap"), "--config", str(config),
                         "--calibration", str(out / "cal.toml"), "--out",
                         str(out / "reduced"), "--no-plots"]) == 0, err.getvalue()
        return out / "reduced"

    return run
