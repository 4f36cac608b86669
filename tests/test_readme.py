"""The README's tour, run as a new user would: every line, in order, from a clean folder
(issue 26). Only the flights' durations are shortened (the tour's 60 s to 12 s) to keep
``make test`` within its budget; everything else is the README's own text."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHORT_S = "12"


def tour_commands(readme: str) -> list[list[str]]:
    """The tour block's ``rascal-reduce`` commands, continuation lines joined and comments
    dropped, each as its arguments."""
    block = readme.split("## A short tour", 1)[1].split("```", 2)[1]
    text = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in text.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line.startswith("rascal-reduce "):
            out.append(shlex.split(line)[1:])
    return out


def _shortened(args: list[str]) -> list[str]:
    if args[0] != "simulate":
        return args
    if "--duration" in args:
        i = args.index("--duration")
        return [*args[:i + 1], SHORT_S, *args[i + 2:]]
    return [*args, "--duration", SHORT_S]


def test_the_tour_lines_are_parsed() -> None:
    cmds = tour_commands((ROOT / "README.md").read_text())
    names = [c[0] for c in cmds]
    for want in ("simulate", "import", "inspect", "calibrate", "run", "report", "export",
                 "batch"):
        assert want in names, want
    run = [c for c in cmds if c[0] == "run"]
    assert all("--config" in c and "--calibration" in c for c in run), run
    assert any("hov/flight.mcap" in c for c in run)  # the separate-stations flight too


@pytest.mark.slow
def test_the_readme_tour_runs_as_written(tmp_path: Path) -> None:
    """Each line exits 0 in a clean folder holding only the clone's ``calibrations/`` and
    ``examples/``; the steps connect (the fitted calibration is the one the runs use, the
    imports give flights that inspect reads, the separate-stations flight is reduced)."""
    for name in ("calibrations", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    exe = Path(sys.executable).with_name("rascal-reduce")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    for args in tour_commands((ROOT / "README.md").read_text()):
        args = _shortened(args)
        proc = subprocess.run([str(exe), *args], cwd=tmp_path, capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode == 0, (args, proc.stderr[-2000:])
    for p in ("f412.mcap", "f412-map.mcap", "rec.mcap", "cal.toml", "calplots",
              "reduced/demo/summary.json", "reduced/causal/plots/figure4.png",
              "reduced/hov/summary.json", "reduced/demo/report/index.html",
              "out/campaign.csv"):
        assert (tmp_path / p).exists(), p
    doc = json.loads((tmp_path / "reduced/demo/summary.json").read_text())
    assert doc["provenance"]["calibration"]["path"].endswith("cal.toml")
    assert not any("no --config" in w or "no --calibration" in w for w in doc["warnings"])
    hov = json.loads((tmp_path / "reduced/hov/summary.json").read_text())
    assert hov["provenance"]["configuration"]["path"].endswith("hov/aircraft.toml")
    assert list((tmp_path / "reduced/demo/export").glob("*.mat"))
