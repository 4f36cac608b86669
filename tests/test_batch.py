"""``rascal-reduce batch``: a campaign of simulated flights (good, truncated, garbage) on a
real local Dask cluster and through a scheduler on loopback; incremental reruns, the
lock, killing midway, and the manifest's rules.

Oracles: the flights' own `run` outputs (ICD section 6), the statuses each input must get
(a garbage file fails, a truncated one is partial), file hashes, and the simulator's
truth scale factors.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import orjson
import pandas as pd
import pytest

from rascal_reduce.campaign.batch import FINGERPRINT_NAME, BatchOptions, batch_lock, plan
from rascal_reduce.campaign.manifest import load_campaign, resolve
from rascal_reduce.cli import main
from rascal_reduce.core.errors import ConfigError, InputError
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

CFG = load_config(shipped_config_path())


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, Path]:
    """Two good 15-s flights, a truncated one and a garbage file, with the simulator's
    aircraft file and hangar data."""
    root = tmp_path_factory.mktemp("campaign")
    sims = {}
    for seed in (1, 2):
        d = root / f"sim{seed}"
        write_simulation(d, simulate_flight(CFG, SimulationOptions(
            duration_s=15.0, seed=seed, scenario="maneuver")), CFG)
        sims[seed] = d
    camp = root / "flights"
    camp.mkdir()
    shutil.copy(sims[1] / "flight.mcap", camp / "F001.mcap")
    shutil.copy(sims[2] / "flight.mcap", camp / "F002.mcap")
    data = (sims[2] / "flight.mcap").read_bytes()
    (camp / "F003.mcap").write_bytes(data[: len(data) * 2 // 3])  # cut mid-chunk
    (camp / "F004.mcap").write_bytes(os.urandom(4096))
    return {"campaign": camp, "aircraft": sims[1] / "aircraft.toml", "sim1": sims[1]}


def _table(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "campaign.parquet").set_index("id")


@pytest.mark.slow
def test_local_cluster_campaign_statuses_and_rerun(flights, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["batch", str(flights["campaign"]), "--out", str(out), "--config",
            str(flights["aircraft"]), "--no-plots", "--workers", "2"]
    assert main(args) == 1  # one flight failed: exit 1, the others done
    err = capsys.readouterr().err
    t = _table(out)
    assert t.loc["F001", "status"] == "ok" and t.loc["F002", "status"] == "ok"
    assert t.loc["F003", "status"] == "partial" and bool(t.loc["F003", "truncated"])
    assert t.loc["F004", "status"] == "failed"
    assert "not an MCAP file" in t.loc["F004", "error"] and "\n" not in t.loc["F004", "error"]
    assert not (out / "F004").exists()  # nothing half-written for the failed flight
    # non-TTY progress: one plain line per flight, and the last line says it all
    assert sum(line.startswith("[") and "/4]" in line for line in err.splitlines()) == 4
    assert "1 of 4 flights failed" in err
    # each good flight's folder is a complete `run` output with its fingerprint
    for fid in ("F001", "F002", "F003"):
        assert (out / fid / "summary.json").is_file() and (out / fid / "blades.parquet").is_file()
        fp = orjson.loads((out / fid / FINGERPRINT_NAME).read_bytes())
        assert fp["sha256"] == t.loc[fid, "fingerprint"]
    truth = orjson.loads((flights["sim1"] / "truth.json").read_bytes())["accelerometers"]
    assert t.loc["F001", "scale_factor_4_f1"] == pytest.approx(
        truth["4"]["f1"]["scale_factor"], rel=0.01)  # the 30 % blade, found
    assert 0 < t.loc["F001", "peak_rss_mb"] < 2000
    assert (out / "campaign.csv").is_file() and (out / "campaign.html").is_file()
    html = (out / "campaign.html").read_text()
    for png in ("scale-factors.png", "residuals.png", "faults.png"):
        assert f"campaign-plots/{png}" in html
        assert (out / "campaign-plots" / png).stat().st_size > 5000

    # everything up to date: skipped, quickly, and the table still whole; a skipped
    # flight keeps the time and memory of the run that made its outputs (issue 26)
    made = t.loc[["F001", "F002", "F003"], ["wall_s", "peak_rss_mb"]].copy()
    assert (made > 0).all().all()
    t0 = time.perf_counter()
    assert main([*args[:-2], "--workers", "1"]) == 1  # the garbage flight fails again
    t = _table(out)
    assert list(t["status"]) == ["skipped", "skipped", "skipped", "failed"]
    pd.testing.assert_frame_equal(t.loc[made.index, made.columns], made)
    assert orjson.loads((out / "F001" / FINGERPRINT_NAME).read_bytes())["run"] == {
        "status": "ok", "wall_s": made.loc["F001", "wall_s"],
        "peak_rss_mb": made.loc["F001", "peak_rss_mb"]}
    assert t.loc["F001", "scale_factor_4_f1"] == pytest.approx(
        truth["4"]["f1"]["scale_factor"], rel=0.01)
    assert time.perf_counter() - t0 < 15


@pytest.mark.slow
def test_force_and_a_changed_calibration_redo(flights, tmp_path):
    camp = tmp_path / "c"
    camp.mkdir()
    shutil.copy(flights["campaign"] / "F001.mcap", camp / "F001.mcap")
    out = tmp_path / "out"
    base = ["batch", str(camp), "--out", str(out), "--config", str(flights["aircraft"]),
            "--no-plots", "--workers", "1"]
    assert main(base) == 0
    first = orjson.loads((out / "F001" / FINGERPRINT_NAME).read_bytes())
    assert main(base) == 0 and _table(out).loc["F001", "status"] == "skipped"
    assert main([*base, "--force"]) == 0 and _table(out).loc["F001", "status"] == "ok"
    # a recalibration: same equations file content changed (a comment) -> new hash -> redo
    cal = tmp_path / "cal.toml"
    from rascal_reduce.physics.calibration import shipped_calibration_path

    cal.write_text(shipped_calibration_path().read_text() + "\n# recalibrated\n")
    assert main([*base, "--calibration", str(cal)]) == 0
    t = _table(out)
    assert t.loc["F001", "status"] == "ok"
    second = orjson.loads((out / "F001" / FINGERPRINT_NAME).read_bytes())
    assert second["input_sha256"] == first["input_sha256"]
    assert second["calibration_sha256"] != first["calibration_sha256"]
    # a changed aircraft configuration (another station) is not up to date either
    cfg = tmp_path / "aircraft.toml"
    cfg.write_text(flights["aircraft"].read_text().replace("r_f2_m = 1.05", "r_f2_m = 1.1"))
    assert cfg.read_text() != flights["aircraft"].read_text()
    again = ["batch", str(camp), "--out", str(out), "--config", str(cfg), "--no-plots",
             "--workers", "1", "--calibration", str(cal)]
    assert main(again) == 0 and _table(out).loc["F001", "status"] == "ok"
    third = orjson.loads((out / "F001" / FINGERPRINT_NAME).read_bytes())
    assert third["config_sha256"] != second["config_sha256"]
    assert third["calibration_sha256"] == second["calibration_sha256"]
    assert main(again) == 0 and _table(out).loc["F001", "status"] == "skipped"


@pytest.mark.slow
def test_scheduler_on_loopback(flights, tmp_path):
    from dask.distributed import LocalCluster

    camp = tmp_path / "c"
    camp.mkdir()
    shutil.copy(flights["campaign"] / "F002.mcap", camp / "F002.mcap")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert main(["batch", str(camp), "--out", str(tmp_path / "out"), "--config",
                     str(flights["aircraft"]), "--no-plots", "--scheduler",
                     cluster.scheduler_address]) == 0
    assert _table(tmp_path / "out").loc["F002", "status"] == "ok"
    assert main(["batch", str(camp), "--out", str(tmp_path / "o2"), "--scheduler",
                 "tcp://127.0.0.1:9", "--no-plots"]) == 2  # nobody there: a clear error


@pytest.mark.slow
def test_local_cluster_starts_with_dasks_default_port_taken(tmp_path):
    """Another Dask cluster on this machine holds port 8787 (the dashboard's default): the
    batch's own cluster still starts and runs a task, with no warning."""
    import socket
    import warnings

    from rascal_reduce.campaign.batch import dask_client

    holder = socket.socket()
    try:
        holder.bind(("", 8787))
        holder.listen()
    except OSError:
        pass  # already taken by someone else: the case under test all the same
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with dask_client(1, None) as client:
                assert client.submit(sum, [1, 2, 3]).result() == 6
    finally:
        holder.close()


def test_timeout_fails_only_that_flight(flights, tmp_path):
    camp = tmp_path / "c"
    camp.mkdir()
    shutil.copy(flights["campaign"] / "F001.mcap", camp / "F001.mcap")
    out = tmp_path / "out"
    assert main(["batch", str(camp), "--out", str(out), "--no-plots", "--workers", "1",
                 "--timeout", "1"]) == 1
    t = _table(out)
    assert t.loc["F001", "status"] == "failed" and "timed out after 1 s" in t.loc["F001", "error"]
    assert not (out / "F001").exists()


@pytest.mark.slow
def test_the_lock_keeps_a_second_batch_out(flights, tmp_path, capsys):
    out = tmp_path / "out"
    with batch_lock(out):
        code = main(["batch", str(flights["campaign"]), "--out", str(out), "--no-plots"])
    assert code == 2
    assert "another batch is writing here (pid" in capsys.readouterr().err
    assert not (out / "campaign.parquet").exists()


@pytest.mark.slow
def test_killed_midway_then_rerun(flights, tmp_path):
    camp = tmp_path / "c"
    camp.mkdir()
    for i in range(4):
        shutil.copy(flights["campaign"] / f"F00{1 + i % 2}.mcap", camp / f"K{i}.mcap")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rascal_reduce", "batch", str(camp), "--out", str(out),
           "--no-plots", "--workers", "1", "--config", str(flights["aircraft"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not any((out / f"K{i}" / FINGERPRINT_NAME).exists() for i in range(4)):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the batch, its Dask workers and their children
    proc.wait()
    done = [i for i in range(4) if (out / f"K{i}" / FINGERPRINT_NAME).exists()]
    assert 1 <= len(done) < 4
    for i in range(4):  # each flight's folder is absent or complete; no temporary left
        d = out / f"K{i}"
        assert not d.exists() or (d / "summary.json").is_file()
    time.sleep(0.5)
    assert main(cmd[3:]) == 0  # the lock died with its holder
    t = _table(out)
    assert all(t.loc[f"K{i}", "status"] == "skipped" for i in done)
    assert all(t.loc[f"K{i}", "status"] == "ok" for i in range(4) if i not in done)
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != ".batch.lock"]


# --------------------------------------------------------------------------- manifest


def _manifest(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "campaign.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_manifest_date_ranged_calibrations(flights, tmp_path):
    for name in ("a.toml", "b.toml", "c.toml"):
        (tmp_path / name).write_text("# a calibration stand-in\n")
    shutil.copy(flights["campaign"] / "F001.mcap", tmp_path / "F001.mcap")
    shutil.copy(flights["campaign"] / "F002.mcap", tmp_path / "F002.mcap")
    p = _manifest(tmp_path, """
[defaults]
calibration = "a.toml"
mode = "causal"

[[calibration_set]]
from = 2026-03-02
calibration = "b.toml"

[[flight]]
path = "F001.mcap"
id = "early"
date = 2026-03-01

[[flight]]
path = "F002.mcap"
date = 2026-03-05
tags = ["hover"]

[[flight]]
path = "F001.mcap"
id = "own"
date = 2026-03-09
calibration = "c.toml"
""")
    c = load_campaign(p)
    assert c.mode == "causal" and [f.id for f in c.flights] == ["early", "F002", "own"]
    cals = [resolve(c, f, None, None, None)[1].name for f in c.flights]
    assert cals == ["a.toml", "b.toml", "c.toml"]
    assert c.flights[1].tags == ("hover",)
    # the command line fills in below the manifest's own choices
    cli_cal = tmp_path / "cli.toml"
    assert resolve(c, c.flights[0], None, None, cli_cal)[1] == cli_cal
    assert resolve(c, c.flights[0], dt.date(2026, 3, 3), None, None)[1].name == "a.toml"


@pytest.mark.parametrize("body, words", [
    ('[[flight]]\npath = "x.mcap"\nid = "../up"\n', "not safe as a folder name"),
    ('[[flight]]\npath = "x.mcap"\nid = "A"\n[[flight]]\npath = "y.mcap"\nid = "A"\n',
     "used twice"),
    ('[defaults]\ncalibrashun = "a.toml"\n[[flight]]\npath = "x.mcap"\n',
     "unknown key defaults.calibrashun"),
    ('[[calibration_set]]\nfrom = "March"\ncalibration = "a.toml"\n[[flight]]\npath = "x"\n',
     "calibration_set[0].from must be a TOML date"),
    ('[defaults]\nmode = "fast"\n[[flight]]\npath = "x.mcap"\n', "defaults.mode"),
    ("", "no [[flight]] entry"),
])
def test_manifest_errors_name_the_key(tmp_path, body, words):
    (tmp_path / "a.toml").write_text("")
    with pytest.raises(ConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
        load_campaign(_manifest(tmp_path, body))


def test_folder_campaign_and_missing_inputs(tmp_path):
    with pytest.raises(InputError, match="no .mcap flight"):
        load_campaign(tmp_path)
    with pytest.raises(InputError, match="no such campaign"):
        load_campaign(tmp_path / "nope")
    (tmp_path / "F1.mcap").write_bytes(b"")
    jobs, skipped = plan(load_campaign(tmp_path), tmp_path / "out", BatchOptions(), None, None)
    assert [j.id for j in jobs] == ["F1"] and skipped == []


def test_campaign_plots_tell_the_series_apart(tmp_path, monkeypatch):
    """The 16 scale-factor series: the colour is the blade's, the line style and marker the
    channel's, so no two look alike; a campaign without faults says so on faults.png, and
    the first and last flights' ticks sit off the axis edges (issue 26)."""
    import matplotlib.figure

    from rascal_reduce.campaign.table import trend_plots

    figs = []
    real = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda self, *a, **k: (figs.append(self), real(self, *a, **k))[1])
    rng = np.random.default_rng(2)
    df = pd.DataFrame({"id": [f"F{i}" for i in range(5)],
                       **{f"scale_factor_{k}_{c}": 1 + rng.normal(0, 0.01, 5)
                          for k in range(1, 5) for c in ("f1", "f2", "l1", "l2")},
                       "faults_spike": np.zeros(5)})
    got = trend_plots(df, tmp_path)
    assert [p.name for p, _ in got] == ["scale-factors.png", "faults.png"]
    sf, faults = figs
    lines = sf.axes[0].get_lines()
    looks = {(ln.get_color(), ln.get_linestyle(), ln.get_marker()) for ln in lines}
    assert len(lines) == 16 and len(looks) == 16
    by_blade = {ln.get_label().split()[1]: ln.get_color() for ln in lines}
    assert len(set(by_blade.values())) == 4
    assert all(t.get_fontsize() >= 8 for t in sf.axes[0].get_legend().get_texts())
    ax = faults.axes[0]
    assert any(t.get_text() == "no faults in any of the 5 flights" for t in ax.texts)
    assert ax.get_xlim() == (-0.5, 4.5)
