"""``rascal-reduce run`` end to end, through :func:`rascal_reduce.cli.main`.

One short simulated flight (25 s ``maneuver``, seed 7) is reduced once with plots; the
other cases are variants of it, written with :class:`FlightWriter` from the simulator's
own samples (``sim.series``).

Oracles: the simulator's truth (``truth.parquet``, ``truth.json``), ICD section 6 (the
output contract), ``hashlib`` over the input files, the plain ``mcap`` reader's chunk index
of the undamaged file, an independent closed-form solve of the multi-blade equation
(ICD section 6, mbc. 1), and the full run itself (an input-independent blade must not
change when another blade loses a sensor).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import io
import json
import os
import re
import shutil
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from rascal_reduce.cli import main
from rascal_reduce.estimation.align import delay_ms
from rascal_reduce.flightlog.writer import FlightWriter
from rascal_reduce.physics.calibration import shipped_calibration_path
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import (
    SimulatedFlight,
    SimulationOptions,
    simulate_flight,
    write_simulation,
)

CFG = load_config(shipped_config_path())
N_BLADES = 4
DEG = 180.0 / np.pi
CHANNELS = ("f1", "f2", "l1", "l2")
BLADE_COLS = ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot")
TPP_ANGLES = tuple(f"{a}_{s}" for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d"))
#: the writer's block length (FlightWriter default), ns
BLOCK_NS = 50_000_000
#: accuracy the offline smoother must reach against truth on this flight, deg. The
#: simulator's laser calibration residual is ~0.004 deg (``calibrate fit`` cv), so 0.01 deg
#: leaves room for the estimator but not for a wrong sign, frame or scale factor.
ANGLE_TOL_DEG = 0.01


@dataclass(frozen=True)
class Sim:
    sim: SimulatedFlight
    folder: Path
    flight: Path
    config: Path
    calibration: Path
    truth: pd.DataFrame
    truth_json: dict


# --------------------------------------------------------------------------- helpers


def _run(*args: object) -> int:
    return main(["run", *(str(a) for a in args)])


def _err_lines(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _write_flight(path: Path, sim: SimulatedFlight, series: dict) -> Path:
    """A variant flight: ``series`` (topic -> (t_ns, fields)) as one segment."""
    with FlightWriter(path, metadata=sim.metadata) as w:
        w.write_segment(series)
    return path


#: measured on this flight: ψ 8.0e-5 rad and Ω 0.0032 rad/s RMS (the track's, estimation.md §2)
PSI_TOL_RAD = 1.0e-4
OMEGA_TOL_RAD_S = 0.004


def _truth_at(truth: pd.DataFrame, t_ns: np.ndarray, col: str) -> np.ndarray:
    """A truth column at the output times (truth is at the accelerometer clock, 1 kHz)."""
    tt = truth["t_ns"].to_numpy()
    x = truth[col].to_numpy()
    if col == "psi":
        x = np.unwrap(x)
    return np.interp(t_ns.astype(np.float64), tt.astype(np.float64), x)


def _rms_deg(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err**2)) * DEG)


def _tpp_oracle(truth: pd.DataFrame, t_ns: np.ndarray, name: str, blades: tuple[int, ...]
                ) -> np.ndarray:
    """(·_0, ·_1c, ·_1s[, ·_d]) from the truth of ``blades`` by an exact square solve of
    ICD section 6: β_k = β_0 + β_1c cos ψ_k + β_1s sin ψ_k + β_d (−1)^(k−1)."""
    psi = _truth_at(truth, t_ns, "psi")
    with_d = len(blades) == 4
    rows, rhs = [], []
    for k in blades:
        psi_k = psi + (k - 1) * 2 * np.pi / N_BLADES
        r = [np.ones_like(psi_k), np.cos(psi_k), np.sin(psi_k)]
        if with_d:
            r.append(np.full_like(psi_k, (-1.0) ** (k - 1)))
        rows.append(np.stack(r, axis=-1))
        rhs.append(_truth_at(truth, t_ns, f"{name}_{k}"))
    A = np.stack(rows, axis=1)  # (n, m, m)
    b = np.stack(rhs, axis=1)[..., None]
    return np.linalg.solve(A, b)[..., 0]


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir())


@contextlib.contextmanager
def _stderr_to(buf: io.StringIO):
    """Capture what ``main`` writes to stderr (its log handler binds ``sys.stderr`` when
    it is called), for module-scoped runs where ``capsys`` is not available."""
    with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(io.StringIO()):
        yield buf


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Sim:
    sim = simulate_flight(CFG, SimulationOptions(duration_s=25.0, seed=7, scenario="maneuver"))
    folder = write_simulation(tmp_path_factory.mktemp("sim") / "sim", sim, CFG)
    cal = folder / "cal.toml"
    with _stderr_to(io.StringIO()):
        assert main(["calibrate", "fit", str(folder / "hangar.csv"), "--out", str(cal)]) == 0
    return Sim(sim, folder, folder / "flight.mcap", folder / "aircraft.toml", cal,
               pd.read_parquet(folder / "truth.parquet"),
               json.loads((folder / "truth.json").read_text()))


@pytest.fixture(scope="module")
def full(flight: Sim, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference run: explicit configuration and calibration, with plots."""
    out = tmp_path_factory.mktemp("full") / "out"
    with _stderr_to(io.StringIO()):
        rc = _run(flight.flight, "--config", flight.config, "--calibration",
                  flight.calibration, "--out", out)
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def no_laser3(flight: Sim, tmp_path_factory: pytest.TempPathFactory
              ) -> tuple[int, str, Path]:
    """The flight without ``/blade/3/laser``: (exit code, stderr, output folder)."""
    d = tmp_path_factory.mktemp("nolaser3")
    series = {t: v for t, v in flight.sim.series.items() if t != "/blade/3/laser"}
    path = _write_flight(d / "flight.mcap", flight.sim, series)
    out = d / "out"
    with _stderr_to(io.StringIO()) as buf:
        rc = _run(path, "--config", flight.config, "--calibration", flight.calibration,
                  "--out", out, "--no-plots")
    return rc, buf.getvalue(), out


# --------------------------------------------------------------------------- 1. ICD section 6


@pytest.mark.slow
def test_outputs_follow_icd_section_6(flight: Sim, full: Path) -> None:
    # ---- blades.parquet: exact column order and types
    schema = pq.read_schema(full / "blades.parquet")
    expected = ["t_ns"] + [f"{c}_{k}" for k in range(1, N_BLADES + 1) for c in BLADE_COLS] \
        + [f"{c}_sigma_{k}" for k in range(1, N_BLADES + 1) for c in BLADE_COLS] \
        + [f"laser_{c}_{k}" for k in range(1, N_BLADES + 1) for c in ("beta", "zeta")]
    assert schema.names == expected
    assert str(schema.field("t_ns").type) == "int64"
    assert all(str(schema.field(c).type) == "double" for c in expected[1:])
    blades = pd.read_parquet(full / "blades.parquet")
    t_ns = blades["t_ns"].to_numpy()
    assert np.all(np.diff(t_ns) > 0)
    # ns since the Unix epoch: within the simulated span, which starts at the sim's t0
    t0 = flight.sim.options.t_start_ns
    assert t0 <= t_ns[0] < t0 + 10_000_000
    assert t_ns[-1] <= int(flight.truth["t_ns"].iloc[-1]) + 1_000_000
    # no sensor is invalid in this flight, so nothing is NaN
    assert np.isfinite(blades.drop(columns="t_ns").to_numpy()).all()

    # ---- accuracy against truth; one blade carries the 30 %-high accelerometers
    for k in range(1, N_BLADES + 1):
        for c in ("beta", "zeta", "theta"):
            err = blades[f"{c}_{k}"].to_numpy() - _truth_at(flight.truth, t_ns, f"{c}_{k}")
            assert _rms_deg(err) < ANGLE_TOL_DEG, (k, c, _rms_deg(err))

    # ---- tpp.parquet: ICD columns first, then the rates and blades_used
    tschema = pq.read_schema(full / "tpp.parquet")
    assert tschema.names[:9] == ["t_ns", *TPP_ANGLES]
    assert set(tschema.names[9:]) == {f"{c}_dot" for c in TPP_ANGLES} | {
        f"{c}{d}_sigma" for c in TPP_ANGLES for d in ("", "_dot")} | {
        "blades_used", "psi_rad", "omega_rad_s"}
    assert str(tschema.field("t_ns").type) == "int64"
    assert all(str(tschema.field(c).type) == "double" for c in TPP_ANGLES)
    tpp = pd.read_parquet(full / "tpp.parquet")
    np.testing.assert_array_equal(tpp["t_ns"].to_numpy(), t_ns)
    assert (tpp["blades_used"] == 0b1111).all()
    # the rotor state the coefficients were fitted with (docs/outputs.md): ψ wrapped as the
    # encoder gives it, and Ω, against the truth
    psi = tpp["psi_rad"].to_numpy()
    assert ((psi >= 0.0) & (psi < 2 * np.pi)).all()
    psi_err = np.angle(np.exp(1j * (psi - _truth_at(flight.truth, t_ns, "psi"))))
    omega_err = tpp["omega_rad_s"].to_numpy() - _truth_at(flight.truth, t_ns, "omega")
    assert np.sqrt(np.mean(psi_err**2)) < PSI_TOL_RAD
    assert np.sqrt(np.mean(omega_err**2)) < OMEGA_TOL_RAD_S
    mean_beta = np.mean([_truth_at(flight.truth, t_ns, f"beta_{k}")
                         for k in range(1, N_BLADES + 1)], axis=0)
    assert _rms_deg(tpp["beta_0"].to_numpy() - mean_beta) < ANGLE_TOL_DEG
    for name in ("beta", "zeta"):
        coef = _tpp_oracle(flight.truth, t_ns, name, (1, 2, 3, 4))
        for j, s in enumerate(("0", "1c", "1s", "d")):
            err = tpp[f"{name}_{s}"].to_numpy() - coef[:, j]
            assert _rms_deg(err) < ANGLE_TOL_DEG, (name, s, _rms_deg(err))

    # ---- summary.json
    doc = json.loads((full / "summary.json").read_text())
    truth_acc = flight.truth_json["accelerometers"]
    assert set(doc["accelerometers"]) == {str(k) for k in range(1, N_BLADES + 1)}
    for k in map(str, range(1, N_BLADES + 1)):
        assert set(doc["accelerometers"][k]) == set(CHANNELS)
        for c in CHANNELS:
            got = doc["accelerometers"][k][c]
            assert isinstance(got["scale_factor"], float)
            assert isinstance(got["bias_m_s2"], float)
            assert got["scale_factor"] == pytest.approx(truth_acc[k][c]["scale_factor"],
                                                        rel=0.01), (k, c)
            assert got["bias_m_s2"] == pytest.approx(truth_acc[k][c]["bias_m_s2"],
                                                     abs=0.05), (k, c)
    assert max(truth_acc[k][c]["scale_factor"] for k in truth_acc for c in CHANNELS) \
        == pytest.approx(1.30)
    assert doc["faults"] == flight.truth_json["faults"] == []
    assert doc["software_version"] == importlib.metadata.version("rascal-reduce")
    assert doc["mode"] == "offline"
    prov = doc["provenance"]
    assert prov["configuration"]["path"] == str(flight.config)
    assert prov["configuration"]["sha256"] == hashlib.sha256(
        flight.config.read_bytes()).hexdigest()
    assert prov["calibration"]["path"] == str(flight.calibration)
    assert prov["calibration"]["sha256"] == hashlib.sha256(
        flight.calibration.read_bytes()).hexdigest()
    assert prov["calibration"]["hangar_sha256"] == hashlib.sha256(
        (flight.folder / "hangar.csv").read_bytes()).hexdigest()

    # ---- input facts
    inp = doc["input"]
    assert inp["file"] == str(flight.flight)
    assert inp["file_bytes"] == flight.flight.stat().st_size
    assert inp["metadata"] == flight.sim.metadata
    assert (inp["start_ns"], inp["end_ns"]) == (int(t_ns[0]), int(t_ns[-1]))
    assert inp["duration_s"] == pytest.approx((t_ns[-1] - t_ns[0]) * 1e-9, abs=1e-9)
    assert inp["duration_s"] == pytest.approx(25.0, abs=0.01)
    rates = flight.sim.options.rates
    want = {"/rotor/azimuth": rates.azimuth_hz, "/aircraft/hub_force": rates.hub_hz}
    for k in range(1, N_BLADES + 1):
        want[f"/blade/{k}/accel"] = rates.accel_hz
        want[f"/blade/{k}/laser"] = rates.laser_hz
    assert set(inp["rates_hz"]) == set(want)
    for topic, hz in want.items():
        assert inp["rates_hz"][topic] == pytest.approx(hz, rel=1e-4), topic
    assert inp["truncated"] is False and inp["recovered_until_ns"] is None


# --------------------------------------------------------------------------- 2. plots


@pytest.mark.slow
def test_figure4_is_a_real_png(full: Path) -> None:
    png = full / "plots" / "figure4.png"
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 600 and height >= 300, (width, height)
    import matplotlib.image as mpimg

    img = mpimg.imread(png)[..., :3] * 255.0
    assert img.shape[:2] == (height, width)
    # the three traces are drawn: the laser (its colour at alpha 0.35 on white), the causal
    # filter and the smoother, in the house colours of plots/style.py
    laser = 255.0 - 0.35 * (255.0 - np.array([0x1F, 0x77, 0xB4]))
    for rgb in (laser, (0xD6, 0x27, 0x28), (0x2C, 0xA0, 0x2C)):
        n_px = int((np.abs(img - np.asarray(rgb, float)).max(axis=-1) <= 3.0).sum())
        assert n_px > 500, (rgb, n_px)
    doc = json.loads((full / "summary.json").read_text())
    assert "plots/figure4.png" in doc["outputs"]


@pytest.mark.slow
def test_output_files_have_ordinary_permissions(full: Path) -> None:
    """Every output file gets the mode of a plain ``open(..., "w")``: 0666 less the umask
    (the output folder itself is made so by ``atomic_output_dir``)."""
    umask = os.umask(0)
    os.umask(umask)
    want = 0o666 & ~umask
    modes = {str(p.relative_to(full)): stat.S_IMODE(p.stat().st_mode)
             for p in full.rglob("*") if p.is_file()}
    assert "plots/figure4.png" in modes
    assert modes == dict.fromkeys(modes, want), {k: oct(v) for k, v in modes.items()}


# --------------------------------------------------------------------------- 3. default --out


@pytest.mark.slow
def test_default_out_is_reduced_stem_in_cwd(flight: Sim, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "logs").mkdir()
    shutil.copy(flight.flight, tmp_path / "logs" / "F0427.mcap")
    monkeypatch.chdir(tmp_path)
    assert _run("logs/F0427.mcap", "--no-plots") == 0
    out = tmp_path / "reduced" / "F0427"
    assert sorted(p.name for p in out.iterdir()) == ["blades.parquet", "consistency.parquet",
                                                      "evidence.parquet", "health.parquet",
                                                      "summary.json", "tpp.parquet"]
    assert "reduced/F0427" in capsys.readouterr().out
    assert _siblings(out) == ["F0427"]  # no temporary folder left behind
    doc = json.loads((out / "summary.json").read_text())
    assert doc["outputs"] == ["blades.parquet", "tpp.parquet", "health.parquet",
                              "evidence.parquet", "consistency.parquet", "summary.json"]
    # no --config / --calibration: the shipped files, and their hashes
    for key, path in (("configuration", shipped_config_path()),
                      ("calibration", shipped_calibration_path())):
        assert Path(doc["provenance"][key]["path"]).resolve() == Path(path).resolve()
        assert doc["provenance"][key]["sha256"] == hashlib.sha256(
            Path(path).read_bytes()).hexdigest()
    # the shipped calibration is of the same aircraft: still accurate
    b = pd.read_parquet(out / "blades.parquet", columns=["t_ns", "beta_2"])
    err = b["beta_2"].to_numpy() - _truth_at(flight.truth, b["t_ns"].to_numpy(), "beta_2")
    assert _rms_deg(err) < ANGLE_TOL_DEG


# --------------------------------------------------------------------------- 4. --overwrite


@pytest.mark.slow
def test_existing_out_needs_overwrite(flight: Sim, full: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    args = (flight.flight, "--config", flight.config, "--calibration", flight.calibration,
            "--out", out, "--no-plots")
    assert _run(*args) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and str(out) in err[0], err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "precious"

    assert _run(*args, "--overwrite") == 0
    assert sorted(p.name for p in out.iterdir()) == ["blades.parquet", "consistency.parquet",
                                                      "evidence.parquet", "health.parquet",
                                                      "summary.json", "tpp.parquet"]
    assert _siblings(out) == ["out"]  # no .out.tmp-* nor .out.old-* left behind
    # deterministic, and --no-plots changes no number: identical to the reference run
    for name in ("blades.parquet", "tpp.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(full / name))


# --------------------------------------------------------------------------- 5. no azimuth


@pytest.mark.slow
def test_missing_azimuth_is_an_input_error(flight: Sim, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    series = {t: v for t, v in flight.sim.series.items() if t != "/rotor/azimuth"}
    (tmp_path / "in").mkdir()
    path = _write_flight(tmp_path / "in" / "flight.mcap", flight.sim, series)
    out = tmp_path / "red" / "out"
    assert _run(path, "--out", out) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "/rotor/azimuth" in err[0] and str(path) in err[0], err
    assert not out.exists()
    assert not (tmp_path / "red").exists() or list((tmp_path / "red").iterdir()) == []


@pytest.mark.slow
def test_figure_blade_outside_the_rotor_is_an_input_error(flight: Sim, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    out = tmp_path / "out"
    assert _run(flight.flight, "--out", out, "--blade", "9") == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "--blade 9" in err[0] and "1..4" in err[0], err
    assert not out.exists()


# --------------------------------------------------------------------------- 6. no blade laser


@pytest.mark.slow
def test_missing_blade_laser_is_a_fault_not_a_failure(flight: Sim, full: Path,
                                                      no_laser3: tuple[int, str, Path]) -> None:
    rc, err, out = no_laser3
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln and "/blade/3/laser" in ln]
    assert len(warn) == 1, err
    doc = json.loads((out / "summary.json").read_text())
    missing = [f for f in doc["faults"] if f["kind"] == "missing_topic"]
    assert len(missing) == 1
    f = missing[0]
    assert (f["blade"], f["sensor"]) == (3, "laser")
    assert isinstance(f["channel"], str)
    assert f["start_ns"] == doc["input"]["start_ns"] and f["end_ns"] == doc["input"]["end_ns"]
    # the other blades: still accurate, and (nearly) the reference run. They are coupled to
    # blade 3 only through the process-noise fit, which pools the blades' likelihoods.
    b, ref = pd.read_parquet(out / "blades.parquet"), pd.read_parquet(full / "blades.parquet")
    t_ns = b["t_ns"].to_numpy()
    np.testing.assert_array_equal(t_ns, ref["t_ns"].to_numpy())
    for k in (1, 2, 4):
        for c in ("beta", "zeta", "theta"):
            col = f"{c}_{k}"
            np.testing.assert_allclose(b[col], ref[col], rtol=0, atol=5e-5, err_msg=col)
            err_k = b[col].to_numpy() - _truth_at(flight.truth, t_ns, col)
            assert _rms_deg(err_k) < ANGLE_TOL_DEG, col
    # no laser: θ_3 is rebuilt from the other blades' multi-blade fit (without blade 3's own
    # track offset, which needs its lasers), and there is no scale-factor evidence
    err_t = b["theta_3"].to_numpy() - _truth_at(flight.truth, t_ns, "theta_3")
    assert np.isfinite(err_t).all() and _rms_deg(err_t) < 0.2
    for c in CHANNELS:
        assert doc["accelerometers"]["3"][c]["scale_factor"] is None


@pytest.mark.slow
def test_missing_blade_laser_is_not_silently_wrong(flight: Sim,
                                                   no_laser3: tuple[int, str, Path]) -> None:
    rc, err, out = no_laser3
    assert rc == 0, err
    b = pd.read_parquet(out / "blades.parquet")
    tpp = pd.read_parquet(out / "tpp.parquet")
    t_ns = b["t_ns"].to_numpy()
    # ICD section 6: NaN where a value cannot be estimated; a value that is given is right.
    # Blade 3 runs on its accelerometers alone, uncorrected (no laser to find k and b):
    # degraded, but bounded. Its flap sensors read 1.6 and 2.1 % high (seed 7): about 2 %
    # of β, and the checklist's 0.2° per 1 % of the two sensors' difference; measured 0.072°
    for c, tol in zip(BLADE_COLS[:2], (0.1, 10 * ANGLE_TOL_DEG), strict=True):
        v = b[f"{c}_3"].to_numpy()
        ok = np.isfinite(v)
        if ok.any():
            err_3 = v[ok] - _truth_at(flight.truth, t_ns[ok], f"{c}_3")
            assert _rms_deg(err_3) < tol, c
    # the tip-path plane from the blades it says it used, each row against the truth
    used = tpp["blades_used"].to_numpy()
    # blade 3 has neither lasers nor calibrated accelerometers: never in the tip-path plane
    assert set(np.unique(used)) == {0b1011}
    for mask, blades in ((0b1011, (1, 2, 4)), (0b1111, (1, 2, 3, 4))):
        rows = used == mask
        if not rows.any():
            continue
        for name in ("beta", "zeta"):
            coef = _tpp_oracle(flight.truth, t_ns[rows], name, blades)
            for j, s in enumerate(("0", "1c", "1s")):
                e = tpp[f"{name}_{s}"].to_numpy()[rows] - coef[:, j]
                assert _rms_deg(e) < ANGLE_TOL_DEG, (mask, name, s)
            if len(blades) == 3:  # β_d needs all four blades
                assert np.isnan(tpp[f"{name}_d"].to_numpy()[rows]).all()


# --------------------------------------------------------------------------- 7–8. blades


@pytest.mark.slow
def test_more_blades_than_configuration(flight: Sim, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "aircraft-small.toml"
    # the shipped configuration with one blade fewer
    cfg.write_text(shipped_config_path().read_text().replace("blades = 4", "blades = 3"))
    out = tmp_path / "out"
    assert _run(flight.flight, "--config", cfg, "--calibration", flight.calibration,
                "--out", out) == 2
    err = _err_lines(capsys)
    assert len(err) == 1, err
    numbers = re.findall(r"\b\d+\b", err[0].replace(str(flight.flight), "")
                         .replace(str(cfg), ""))
    assert "4" in numbers and "3" in numbers, err[0]
    assert str(cfg) in err[0]
    assert not out.exists() and _siblings(out) == ["aircraft-small.toml"]


@pytest.mark.slow
def test_calibration_lacking_a_blade(flight: Sim, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    cal = tmp_path / "cal12.toml"
    assert main(["calibrate", "fit", str(flight.folder / "hangar.csv"), "--out", str(cal),
                 "--blades", "1,2"]) == 0
    capsys.readouterr()
    out = tmp_path / "out"
    assert _run(flight.flight, "--config", flight.config, "--calibration", cal,
                "--out", out) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and str(cal) in err[0], err
    assert re.search(r"\bblade 3\b", err[0]), err[0]
    assert not out.exists()


# --------------------------------------------------------------------------- 9. truncated


@pytest.mark.slow
def test_truncated_recording_is_reduced_to_the_break(flight: Sim, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    raw = flight.flight.read_bytes()
    cut = int(0.6 * len(raw))
    path = tmp_path / "cut.mcap"
    path.write_bytes(raw[:cut])
    # oracle: the chunk index of the undamaged file. Everything in the chunks that end
    # before the cut is recovered, and perhaps the decodable start of the cut chunk; nothing
    # after that chunk's last block (which starts at its message_end_time).
    with open(flight.flight, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    whole = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    cut_chunk = next(c for c in chunks if c.chunk_start_offset + c.chunk_length > cut)
    assert 0 < len(whole) < len(chunks) and cut_chunk.chunk_start_offset < cut
    lo_ns = max(c.message_end_time for c in whole)
    hi_ns = cut_chunk.message_end_time + BLOCK_NS
    sample_times = np.concatenate([t for t, _ in flight.sim.series.values()])

    out = tmp_path / "out"
    assert _run(path, "--config", flight.config, "--calibration", flight.calibration,
                "--out", out, "--no-plots") == 0
    doc = json.loads((out / "summary.json").read_text())
    inp = doc["input"]
    assert inp["truncated"] is True
    until = inp["recovered_until_ns"]
    assert isinstance(until, int)
    assert lo_ns <= until < hi_ns
    assert until in sample_times  # the time of a real sample: the last one recovered
    warn = [ln for ln in _err_lines(capsys) if "warning" in ln and str(until) in ln]
    assert len(warn) == 1 and str(path) in warn[0]
    b = pd.read_parquet(out / "blades.parquet", columns=["t_ns", "beta_2"])
    t_ns = b["t_ns"].to_numpy()
    assert until - 2 * BLOCK_NS <= t_ns[-1] <= until
    assert inp["end_ns"] == int(t_ns[-1])
    assert (t_ns[-1] - t_ns[0]) * 1e-9 == pytest.approx(0.6 * 25.0, abs=1.5)
    err = b["beta_2"].to_numpy() - _truth_at(flight.truth, t_ns, "beta_2")
    assert _rms_deg(err) < ANGLE_TOL_DEG


# --------------------------------------------------------------------------- 10. causal


@pytest.mark.slow
def test_causal_mode_lags_truth_by_the_prefilter_delay(flight: Sim, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert _run(flight.flight, "--config", flight.config, "--calibration", flight.calibration,
                "--out", out, "--no-plots", "--mode", "causal") == 0
    b = pd.read_parquet(out / "blades.parquet")
    t_ns = b["t_ns"].to_numpy()
    dt_s = float(np.median(np.diff(t_ns))) * 1e-9
    # the paper's 6th-order 12 Hz causal Butterworth delays the 1–2/rev flap by ~50 ms
    for k in range(1, N_BLADES + 1):
        d = delay_ms(_truth_at(flight.truth, t_ns, f"beta_{k}"), b[f"beta_{k}"].to_numpy(),
                     dt_s)
        assert 40.0 <= d <= 65.0, (k, d)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["mode"] == "causal" and doc["options"]["mode"] == "causal"
    assert 40.0 <= doc["causal_delay_ms"] <= 65.0


# --------------------------------------------------------------------------- 11. bad files


@pytest.mark.parametrize("kind", ["garbage", "empty", "magic-only"])
def test_unreadable_flight_is_one_line(kind: str, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(11)
    content = {"garbage": rng.bytes(4096), "empty": b"",
               "magic-only": b"\x89MCAP0\r\n"}[kind]
    path = tmp_path / "flight.mcap"
    path.write_bytes(content)
    out = tmp_path / "out"
    assert _run(path, "--out", out) == 2
    lines = _err_lines(capsys)
    err = [ln for ln in lines if ": error: " in ln]
    assert len(err) == 1 and str(path) in err[0], lines
    if kind != "magic-only":  # that one is a truncated file: its warning comes first
        assert lines == err
    assert not out.exists() and _siblings(out) == ["flight.mcap"]


@pytest.mark.parametrize(("args", "code"), [(["--version"], 0), (["run", "/no/such.mcap"], 2)])
def test_console_script_runs_exit_handlers_and_keeps_the_exit_code(args, code):
    """console_main ends a successful run without the interpreter's teardown; the exit
    handlers still run (logging's flush, a caller's own), and the exit code is kept."""
    import subprocess
    import sys

    script = ("import atexit, sys\n"
              "atexit.register(lambda: sys.stderr.write('EXIT-HANDLER-RAN\\n'))\n"
              "from rascal_reduce.cli import console_main\n"
              f"sys.argv = ['rascal-reduce', *{args!r}]\n"
              "console_main()\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == code
    assert "EXIT-HANDLER-RAN" in proc.stderr


@pytest.mark.parametrize("keep_s", [5.0, 1.5])
def test_a_short_flight_is_reduced(flight: Sim, tmp_path: Path, keep_s: float) -> None:
    """The first seconds of a flight: too short for a consistency window clear of its
    ends (the test has nothing to judge, and used to crash on an empty window list), but
    reduced, with θ near the truth away from the record's ends (with them, 0.008° and
    0.014° RMS: the zero-phase smoothing's edges are a large share of so short a record)."""
    t0 = min(int(t[0]) for t, _ in flight.sim.series.values())
    end = t0 + int(keep_s * 1e9)
    series = {name: (t[t < end], {f: v[t < end] for f, v in fields.items()})
              for name, (t, fields) in flight.sim.series.items()}
    path = _write_flight(tmp_path / "short.mcap", flight.sim, series)
    out = tmp_path / "out"
    with _stderr_to(io.StringIO()):
        rc = _run(path, "--config", flight.config, "--calibration", flight.calibration,
                  "--out", out, "--no-plots")
    assert rc == 0
    b = pd.read_parquet(out / "blades.parquet")
    t_ns = b["t_ns"].to_numpy()
    err = b["theta_1"].to_numpy() - _truth_at(flight.truth, t_ns, "theta_1")
    assert np.isfinite(err).mean() > 0.9
    mid = np.abs((t_ns - t_ns[0]) * 1e-9 - keep_s / 2) < keep_s / 2 - 0.5  # ends left out
    assert _rms_deg(err[mid]) < 0.0015  # measured 0.0007 (5 s) and 0.0009° (1.5 s)


def test_main_leaves_no_handler_behind(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       caplog: pytest.LogCaptureFixture) -> None:
    """``main`` called in-process (a test, a notebook, a Dask worker) leaves no log handler
    bound to its stderr: the library's later warnings reach the caller's own logging, and
    no "Logging error" from a closed stream."""
    import logging

    assert main(["run", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o")]) == 2
    capsys.readouterr()
    lg = logging.getLogger("rascal_reduce")
    assert lg.handlers == [] and lg.propagate
    with caplog.at_level(logging.WARNING, logger="rascal_reduce"):
        logging.getLogger("rascal_reduce.products.export").warning("after the command")
    assert "after the command" in caplog.text
    assert "Logging error" not in capsys.readouterr().err


@pytest.mark.parametrize("argv, want", [
    (["run", "MISSING"], "rascal-reduce run: error: Invalid value for 'FLIGHT': "),
    (["run"], "rascal-reduce run: error: Missing argument 'FLIGHT'."),
    (["nosuch"], "rascal-reduce: error: No such command 'nosuch'."),
])
def test_usage_errors_name_the_program_once(tmp_path: Path, argv: list[str], want: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """A usage error is one line that names the program, and the command, once
    (issue 26: it read "rascal-reduce: error: rascal-reduce run: Invalid value …")."""
    argv = [str(tmp_path / a) if a == "MISSING" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(want), err
    assert err[0].count("rascal-reduce") == 1


def test_a_configuration_taken_by_default_is_a_warning(flight: Sim, full: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """Without ``--config`` (or ``--calibration``) the shipped file is assumed: a warning
    each, and a line each of summary.json's warnings; given, neither (issue 26: a flight
    reduced with another aircraft's stations got a wrong scale factor and exit 0, silent)."""
    out = tmp_path / "out"
    assert _run(flight.flight, "--out", out, "--no-plots") == 0
    err = [ln for ln in _err_lines(capsys) if "warning" in ln]
    assert any("no --config: the shipped aircraft configuration" in ln and
               "rascal-uh60.toml assumed" in ln for ln in err), err
    assert any("no --calibration: the shipped laser calibration" in ln for ln in err), err
    doc = json.loads((out / "summary.json").read_text())
    assert [w.split(":", 1)[0] for w in doc["warnings"][:2]] == ["AssumptionWarning"] * 2
    assert "no --config" in doc["warnings"][0] and "no --calibration" in doc["warnings"][1]
    given = json.loads((full / "summary.json").read_text())["warnings"]
    assert not any("no --config" in w or "no --calibration" in w for w in given)
    # the flight was made with the shipped configuration, which its metadata records
    assert not any(w.startswith("ConfigurationMismatchWarning")
                   for w in doc["warnings"] + given)


def test_tip_path_plane_sigma_values(full: Path) -> None:
    """``tpp.parquet``'s 1-σ columns are (mbc. 2) applied to the blades' own 1-σ
    (blades.parquet), the blades' errors independent: with all four blades,
    ``σ_0 = σ_d = √(Σσ_k²)/4``, ``σ_1c = √(Σ cos²ψ_k σ_k²)/2``, ``σ_1s = √(Σ sin²ψ_k σ_k²)/2``,
    and the rates' ``σ(ẋ_1c)² = σ(fit of the rates)_1c² + Ω² σ(x_1s)²`` (mbc. 3). The values,
    not only the names (issue 26: a planted error in them went unnoticed)."""
    b = pd.read_parquet(full / "blades.parquet")
    t = pd.read_parquet(full / "tpp.parquet")
    all4 = (t["blades_used"] == 15).to_numpy()
    assert all4.mean() > 0.9
    psi_k = t["psi_rad"].to_numpy()[:, None] + np.arange(4) * np.pi / 2
    c2, s2 = np.cos(psi_k) ** 2, np.sin(psi_k) ** 2
    om = t["omega_rad_s"].to_numpy()
    for name in ("beta", "zeta"):
        v = np.column_stack([b[f"{name}_sigma_{k}"] for k in range(1, 5)]) ** 2
        vd = np.column_stack([b[f"{name}_dot_sigma_{k}"] for k in range(1, 5)]) ** 2
        want = {"0": np.sqrt(v.sum(1)) / 4, "d": np.sqrt(v.sum(1)) / 4,
                "1c": np.sqrt((c2 * v).sum(1)) / 2, "1s": np.sqrt((s2 * v).sum(1)) / 2}
        rate = {"0": np.sqrt(vd.sum(1)) / 4, "d": np.sqrt(vd.sum(1)) / 4,
                "1c": np.hypot(np.sqrt((c2 * vd).sum(1)) / 2, om * want["1s"]),
                "1s": np.hypot(np.sqrt((s2 * vd).sum(1)) / 2, om * want["1c"])}
        for s in ("0", "1c", "1s", "d"):
            np.testing.assert_allclose(t[f"{name}_{s}_sigma"].to_numpy()[all4],
                                       want[s][all4], rtol=1e-12, err_msg=f"{name}_{s}")
            np.testing.assert_allclose(t[f"{name}_{s}_dot_sigma"].to_numpy()[all4],
                                       rate[s][all4], rtol=1e-12, err_msg=f"{name}_{s}_dot")
