"""``rascal-reduce export``: CSV, MATLAB, MCAP and wide Parquet (``docs/export.md``).

One real reduction (a 20-s simulated ``maneuver`` flight, seed 1, reduced once per
session) and small synthetic reduced folders with known signals.

Oracles: the reduced Parquet tables themselves (read with pyarrow; every export must give
back their values exactly, or within float32 rounding for CSV), ``summary.json``,
closed-form sines (a resampled sine below the new Nyquist frequency keeps its amplitude
and phase; one above it must not alias), ``numpy.interp`` (resampling without a low-pass
is plain linear interpolation), ``hashlib`` (the MATLAB name rule), ``scipy.io.loadmat``,
the Python ``mcap`` reader, and an independent MCAP implementation: the TypeScript
``@mcap/core`` package under Node (``tools/mcap-js/read_mcap.mjs``).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import shutil
import subprocess
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import scipy.io
from mcap.reader import make_reader
from scipy import signal

from rascal_reduce.cli import main
from rascal_reduce.core.errors import InputError, OutputExistsError
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.products.export import (
    AA_FRACTION,
    MATLAB_NAME_MAX,
    MCAP_BLOCK_NS,
    PLOT_BLADE_COLUMNS,
    csv_column_name,
    export_reduction,
    matlab_names,
)
from rascal_reduce.products.pipeline import run_flight
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

JS_DIR = Path(__file__).parent.parent / "tools" / "mcap-js"
DEG = 180.0 / np.pi
T0_NS = 1_772_445_600_000_000_000  # synthetic folders: 2026-03-02T10:00:00Z
MATLAB_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


# --------------------------------------------------------------------------- helpers


def _stdio(fn: Callable[[], Any]) -> Any:
    """Call ``fn`` with stdout and stderr captured (session fixtures have no capsys)."""
    import contextlib

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return fn()


def _write_reduced(folder: Path, t_ns: np.ndarray, blades: dict[str, np.ndarray],
                   tpp: dict[str, np.ndarray], summary: dict[str, Any]) -> Path:
    """A reduced folder as ``rascal-reduce run`` lays it out (docs/outputs.md)."""
    folder.mkdir(parents=True)
    for name, cols in (("blades.parquet", blades), ("tpp.parquet", tpp)):
        pq.write_table(pa.table({"t_ns": t_ns, **cols}), folder / name)
    (folder / "summary.json").write_bytes(orjson.dumps(summary))
    return folder


def _synthetic_summary() -> dict[str, Any]:
    """A summary with every JSON shape the real one has (and some it may get)."""
    return {
        "accelerometers": {"1": {"f1": {"scale_factor": 1.3, "bias_m_s2": None,
                                        "n_used": 60000}}},
        "faults": [
            {"blade": 3, "sensor": "laser", "channel": "*",
             "start_ns": 1772445600000100006, "end_ns": 1772445624998324988,
             "kind": "missing_topic"},
            {"blade": 1, "sensor": "accel", "channel": "f2", "start_ns": T0_NS + 5,
             "end_ns": T0_NS + 9, "kind": "spike"},
        ],
        "mode": "offline",
        "causal_delay_ms": None,
        "input": {"metadata": {"flight_id": "SYN-1"}, "truncated": False,
                  "lost_spans_ns": [[T0_NS + 1, T0_NS + 2], [T0_NS + 10, T0_NS + 20]],
                  "rates_hz": {"/blade/1/accel": 1000.0}, "problems": []},
        "noise": {"R": [[1.0, 0.5, 0.0], [0.5, 2.0, 0.0], [0.0, 0.0, 3.0]]},
        "warnings": ["one", "two"],
    }


def _blade_table(n: int, rng: np.random.Generator, blades: int = 4) -> dict[str, np.ndarray]:
    cols = {}
    for k in range(1, blades + 1):
        for c in ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot"):
            cols[f"{c}_{k}"] = 0.01 * rng.standard_normal(n)
    return cols


def _tpp_table(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {f"{a}_{s}": 0.01 * rng.standard_normal(n)
                                   for a in ("beta", "zeta") for s in ("0", "1c", "1s", "d")}
    cols["blades_used"] = np.arange(n, dtype=np.int64) % 16
    return cols


def _amplitude(t_s: np.ndarray, y: np.ndarray, f_hz: float) -> tuple[float, float]:
    """Least-squares amplitude and phase (rad) of a sine at ``f_hz`` (with a mean)."""
    A = np.column_stack([np.sin(2 * np.pi * f_hz * t_s), np.cos(2 * np.pi * f_hz * t_s),
                         np.ones_like(t_s)])
    (s, c, _), *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(np.hypot(s, c)), float(np.arctan2(c, s))


def _mcap_messages(path: Path) -> dict[str, list[tuple[int, int, Any]]]:
    """topic -> [(log_time, publish_time, decoded JSON)], through the Python reader."""
    out: dict[str, list[tuple[int, int, Any]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, orjson.loads(message.data)))
    return out


def _nan_to_none(x: np.ndarray) -> list[Any]:
    return [None if v != v else v for v in x.tolist()]


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(autouse=True)
def _restore_logging() -> Any:
    """``cli.main`` binds its log handler to the stderr of the moment (capsys's here) and
    captures warnings; put the loggers back so that no later test logs to a closed
    stream."""
    loggers = [logging.getLogger("rascal_reduce"), logging.getLogger("py.warnings")]
    saved = [(lg, lg.handlers[:], lg.level, lg.propagate) for lg in loggers]
    showwarning = warnings.showwarning
    yield
    for lg, handlers, level, propagate in saved:
        lg.handlers[:] = handlers
        lg.setLevel(level)
        lg.propagate = propagate
    warnings.showwarning = showwarning


@pytest.fixture(scope="session")
def reduced(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real reduced folder: a 20-s ``maneuver`` flight, seed 1, through ``run``."""
    cfg = load_config(shipped_config_path())
    # an ideal clock: the exact oracles below filter the rows as they are
    sim = simulate_flight(cfg, SimulationOptions(duration_s=20.0, seed=1, scenario="maneuver",
                                                 timing_scatter=0.0))
    folder = write_simulation(tmp_path_factory.mktemp("exp-sim") / "sim", sim, cfg)
    out = tmp_path_factory.mktemp("exp-run") / "flight20"
    _stdio(lambda: run_flight(folder / "flight.mcap", out,
                              config_path=folder / "aircraft.toml", plots=False))
    return out


@pytest.fixture(scope="session")
def tables(reduced: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    blades = pq.read_table(reduced / "blades.parquet").to_pandas()
    tpp = pq.read_table(reduced / "tpp.parquet").to_pandas()
    return blades, tpp, json.loads((reduced / "summary.json").read_text())


@pytest.fixture(scope="session")
def node_read_mcap() -> Callable[[Path], dict[str, Any]]:
    """``tools/mcap-js/read_mcap.mjs`` with ``@mcap/core`` from ``tools/mcap-js/node_modules``
    (installed by ``make test-deps``; the tests never install anything)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("the @mcap/core cross-check needs Node.js on PATH: run `make test-deps`")
    needed = [JS_DIR / "node_modules" / p / "package.json"
              for p in ("@mcap/core", "@foxglove/wasm-zstd")]
    if not all(p.is_file() for p in needed):
        pytest.skip("the @mcap/core cross-check needs tools/mcap-js/node_modules: "
                    "run `make test-deps`")

    def read(path: Path) -> dict[str, Any]:
        r = subprocess.run([node, str(JS_DIR / "read_mcap.mjs"), str(path), "3"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    return read


# --------------------------------------------------------------------------- parquet


@pytest.mark.slow
def test_parquet_is_the_joined_tables(reduced: Path, tables) -> None:
    blades, tpp, summary = tables
    path = export_reduction(reduced, "parquet", start_s=None, end_s=None, rate_hz=None,
                            out=None, overwrite=False)
    assert path == reduced / "export" / "flight20.parquet"
    table = pq.read_table(path)
    assert table.column_names == ["t_ns", "time_s", *blades.columns[1:], *tpp.columns[1:]]
    got = table.to_pandas()
    t_ns = blades["t_ns"].to_numpy()
    np.testing.assert_array_equal(got["t_ns"].to_numpy(), t_ns)
    np.testing.assert_array_equal(got["time_s"].to_numpy(), (t_ns - t_ns[0]) * 1e-9)
    for df in (blades, tpp):
        for c in df.columns[1:]:
            np.testing.assert_array_equal(got[c].to_numpy(), df[c].to_numpy(), err_msg=c)
            assert got[c].dtype == df[c].dtype, c
    meta = table.schema.metadata
    assert json.loads(meta[b"rascal.summary"]) == summary
    info = json.loads(meta[b"rascal.export"])
    assert info["rows"] == len(blades) and info["rate_hz"] is None
    assert table.schema.field("beta_dot_2").metadata == {b"unit": b"rad/s"}
    assert table.schema.field("zeta_ddot_4").metadata == {b"unit": b"rad/s^2"}
    assert not [p for p in path.parent.iterdir() if ".tmp-" in p.name]


# --------------------------------------------------------------------------- csv


@pytest.mark.slow
def test_csv_within_float32_rounding(reduced: Path, tables, tmp_path: Path) -> None:
    blades, tpp, _ = tables
    path = export_reduction(reduced, "csv", start_s=None, end_s=None, rate_hz=None,
                            out=tmp_path / "f.csv", overwrite=False)
    header = path.read_text().split("\n", 1)[0].split(",")
    # the units travel in the names (issue 26): by hand, then every column by the rule
    for name, unit in (("beta_1", "beta_1_rad"), ("beta_dot_2", "beta_dot_2_rad_s"),
                       ("zeta_ddot_3", "zeta_ddot_3_rad_s2"), ("laser_zeta_4", "laser_zeta_4_rad"),
                       ("beta_sigma_1", "beta_sigma_1_rad"), ("beta_1c_dot", "beta_1c_dot_rad_s"),
                       ("psi_rad", "psi_rad"), ("omega_rad_s", "omega_rad_s"),
                       ("blades_used", "blades_used")):
        assert csv_column_name(name) == unit
    assert header == ["time_utc", "time_s", "t_ns",
                      *map(csv_column_name, [*blades.columns[1:], *tpp.columns[1:]])]
    got = pd.read_csv(path, dtype={"time_utc": str})
    got = got.rename(columns={csv_column_name(c): c for df in (blades, tpp) for c in df.columns})
    t_ns = blades["t_ns"].to_numpy()
    assert len(got) == len(t_ns)
    np.testing.assert_array_equal(got["t_ns"].to_numpy(), t_ns)
    # ISO 8601 UTC with ns: parses back to the exact row times
    assert got["time_utc"].str.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{9}Z").all()
    parsed = pd.to_datetime(got["time_utc"].str.rstrip("Z")).to_numpy().astype(np.int64)
    np.testing.assert_array_equal(parsed, t_ns)
    np.testing.assert_allclose(got["time_s"].to_numpy(), (t_ns - t_ns[0]) * 1e-9, rtol=0,
                               atol=1e-12)
    for df in (blades, tpp):
        for c in df.columns[1:]:
            x = df[c].to_numpy()
            if x.dtype.kind == "i":
                np.testing.assert_array_equal(got[c].to_numpy(), x, err_msg=c)
            else:  # float32 rounding is the only loss
                np.testing.assert_array_equal(got[c].to_numpy().astype(np.float32),
                                              x.astype(np.float32), err_msg=c)


def test_csv_writes_nan_as_NaN(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    n = 200
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    blades = _blade_table(n, rng, blades=1)
    blades["theta_1"][50:80] = np.nan
    folder = _write_reduced(tmp_path / "syn", t_ns, blades, _tpp_table(n, rng),
                            _synthetic_summary())
    path = export_reduction(folder, "csv", start_s=None, end_s=None, rate_hz=None, out=None,
                            overwrite=False)
    lines = path.read_text().splitlines()
    col = lines[0].split(",").index("theta_1_rad")
    cells = [ln.split(",")[col] for ln in lines[1:]]
    assert [i for i, c in enumerate(cells) if c == "NaN"] == list(range(50, 80))
    assert all(c not in ("", "nan") for c in cells)
    got = pd.read_csv(path)
    np.testing.assert_array_equal(np.isnan(got["theta_1_rad"].to_numpy()),
                                  np.isnan(blades["theta_1"]))


# --------------------------------------------------------------------------- MATLAB


@pytest.mark.slow
def test_mat_columns_and_meta(reduced: Path, tables) -> None:
    blades, tpp, summary = tables
    path = export_reduction(reduced, "mat", start_s=None, end_s=None, rate_hz=None, out=None,
                            overwrite=False)
    m = scipy.io.loadmat(path)
    n = len(blades)
    t_ns = blades["t_ns"].to_numpy()
    assert m["t"].shape == (n, 1) and m["t"].dtype == np.float64
    np.testing.assert_array_equal(m["t"][:, 0], (t_ns - t_ns[0]) * 1e-9)
    assert m["t_ns"].shape == (n, 1) and m["t_ns"].dtype == np.int64
    np.testing.assert_array_equal(m["t_ns"][:, 0], t_ns)
    for df in (blades, tpp):
        for c in df.columns[1:]:
            assert m[c].shape == (n, 1), c
            np.testing.assert_array_equal(m[c][:, 0], df[c].to_numpy(), err_msg=c)
    meta = scipy.io.loadmat(path, simplify_cells=True)["meta"]
    # "1" is not a MATLAB field name: x1 (and the renaming is recorded)
    for k in range(1, 5):
        for ch in ("f1", "f2", "l1", "l2"):
            assert meta["accelerometers"][f"x{k}"][ch]["scale_factor"] == \
                summary["accelerometers"][str(k)][ch]["scale_factor"]
    assert meta["input"]["start_ns"] == summary["input"]["start_ns"]  # int64: exact ns
    assert np.isnan(meta["options"]["prefilter_order"])  # null -> NaN
    assert list(meta["outputs"]) == summary["outputs"]
    assert meta["input"]["metadata"] == summary["input"]["metadata"]
    renamed = {r["name"]: r["matlab"] for r in meta["rascal_export"]["renamed"]}
    assert renamed["accelerometers.1"] == "x1"
    cols = meta["rascal_export"]["columns"]
    assert [c["name"] for c in cols] == ["t", "t_ns", *blades.columns[1:], *tpp.columns[1:]]
    assert {c["name"]: c["unit"] for c in cols}["beta_ddot_1"] == "rad/s^2"
    # MATLAB and Octave: a v5 file, every variable a column, names MATLAB takes, units
    assert path.read_bytes()[:19] == b"MATLAB 5.0 MAT-file"
    assert path.read_bytes()[124:128] == b"\x00\x01IM"  # version 0x0100, little-endian
    variables = scipy.io.whosmat(path)
    for name, shape, cls in variables:
        assert MATLAB_ID.match(name) and len(name) <= MATLAB_NAME_MAX, name
        if name not in ("meta", "units"):
            assert shape == (n, 1), name
            assert cls == ("int64" if name == "t_ns" else "double"), name
    assert m["blades_used"].dtype == np.float64  # exact: small integers
    units = scipy.io.loadmat(path, simplify_cells=True)["units"]
    assert set(units) == {c["matlab"] for c in cols} == {v for v, *_ in variables} - {
        "meta", "units"}
    assert units["beta_1"] == "rad" and units["zeta_dot_3"] == "rad/s"
    assert units["beta_ddot_2"] == "rad/s^2" and units["t_ns"] == "ns since the Unix epoch"
    assert units["omega_rad_s"] == "rad/s" and units["psi_rad"] == "rad"
    # every column's unit, the lasers' and the 1-σ's among them (issue 26)
    for k in range(1, 5):
        assert units[f"laser_beta_{k}"] == units[f"laser_zeta_{k}"] == "rad"
        assert units[f"beta_sigma_{k}"] == "rad" and units[f"beta_dot_sigma_{k}"] == "rad/s"
        assert units[f"zeta_ddot_sigma_{k}"] == "rad/s^2"


def test_mat_meta_shapes_follow_jsondecode(tmp_path: Path) -> None:
    rng = np.random.default_rng(12)
    n = 100
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    summary = _synthetic_summary()
    folder = _write_reduced(tmp_path / "syn", t_ns, _blade_table(n, rng, 1),
                            _tpp_table(n, rng), summary)
    path = export_reduction(folder, "mat", start_s=None, end_s=None, rate_hz=None, out=None,
                            overwrite=False)
    raw = scipy.io.loadmat(path)["meta"][0, 0]
    faults = raw["faults"]
    assert faults.shape == (2, 1)  # a struct array, n x 1
    assert faults[0, 0]["start_ns"][0, 0] == summary["faults"][0]["start_ns"]
    assert faults[0, 0]["start_ns"].dtype == np.int64
    assert str(faults[1, 0]["kind"][0]) == "spike"
    spans = raw["input"][0, 0]["lost_spans_ns"]
    assert spans.dtype == np.int64
    np.testing.assert_array_equal(spans, np.array(summary["input"]["lost_spans_ns"]))
    np.testing.assert_array_equal(raw["noise"][0, 0]["R"], np.array(summary["noise"]["R"]))
    assert raw["warnings"].shape == (2, 1) and raw["warnings"].dtype == object
    assert raw["input"][0, 0]["problems"].shape == (0, 0)
    meta = scipy.io.loadmat(path, simplify_cells=True)["meta"]
    assert np.isnan(meta["causal_delay_ms"])
    assert np.isnan(meta["accelerometers"]["x1"]["f1"]["bias_m_s2"])
    assert meta["input"]["rates_hz"]["x_blade_1_accel"] == 1000.0
    assert meta["input"]["truncated"] == 0
    assert [f["kind"] for f in meta["faults"]] == ["missing_topic", "spike"]


def test_matlab_names_limit_and_clash() -> None:
    long_a = "an_extremely_long_reduced_column_name_that_MATLAB_cannot_hold_" + "a" * 10
    long_b = long_a[:MATLAB_NAME_MAX] + "_and_more"
    names = ["beta_1", "beta-1", long_a, long_b, "1st", "end", "t", "zeta 2"]
    got = matlab_names(names, reserved=("t", "t_ns", "meta"))

    def hashed(original: str, valid: str) -> str:
        return valid[:54] + "_" + hashlib.sha1(original.encode()).hexdigest()[:8]

    assert got["beta_1"] == "beta_1"  # already valid: keeps its name
    assert got["beta-1"] == hashed("beta-1", "beta_1")  # would clash with beta_1
    assert got[long_a] == hashed(long_a, long_a)
    assert got[long_b] == hashed(long_b, long_b)  # same 63-character prefix, another name
    assert got["1st"] == "x1st"
    assert got["end"] == "xEnd"  # a keyword
    assert got["t"] == hashed("t", "t")  # reserved for the time vector
    assert got["zeta 2"] == "zeta_2"
    assert all(MATLAB_ID.match(v) and len(v) <= MATLAB_NAME_MAX for v in got.values())
    assert len(set(got.values())) == len(names)
    # deterministic and independent of order
    assert matlab_names(names[::-1], reserved=("t", "t_ns", "meta")) == got


def test_mat_renames_long_and_clashing_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(13)
    n = 64
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    long_a = "x" * 70
    long_b = "x" * 63 + "y"
    blades = {"beta_1": rng.standard_normal(n), "beta-1": rng.standard_normal(n),
              long_a: rng.standard_normal(n), long_b: rng.standard_normal(n),
              "meta": rng.standard_normal(n)}
    folder = _write_reduced(tmp_path / "syn", t_ns, blades, _tpp_table(n, rng),
                            _synthetic_summary())
    path = export_reduction(folder, "mat", start_s=None, end_s=None, rate_hz=None, out=None,
                            overwrite=False)
    m = scipy.io.loadmat(path)
    meta = scipy.io.loadmat(path, simplify_cells=True)["meta"]
    mapping = {c["name"]: c["matlab"] for c in meta["rascal_export"]["columns"]}
    renamed = {r["name"]: r["matlab"] for r in meta["rascal_export"]["renamed"]}
    assert mapping["beta_1"] == "beta_1"
    for name in ("beta-1", long_a, long_b, "meta"):
        v = mapping[name]
        assert renamed[name] == v and v != name
        assert MATLAB_ID.match(v) and len(v) <= MATLAB_NAME_MAX
        np.testing.assert_array_equal(m[v][:, 0], blades[name], err_msg=name)
    np.testing.assert_array_equal(m["beta_1"][:, 0], blades["beta_1"])
    assert isinstance(meta, dict) and "flight_id" in meta["input"]["metadata"]  # meta kept


# --------------------------------------------------------------------------- MCAP


@pytest.mark.slow
def test_mcap_python_reader(reduced: Path, tables) -> None:
    blades, tpp, summary = tables
    path = export_reduction(reduced, "mcap", start_s=None, end_s=None, rate_hz=None, out=None,
                            overwrite=False)
    with open(path, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        assert len(s.chunk_indexes) > 1
        assert {c.compression for c in s.chunk_indexes} == {"zstd"}
        assert all(c.message_index_length > 0 for c in s.chunk_indexes)  # seekable
        schemas = {sc.name: json.loads(sc.data) for sc in s.schemas.values()}
        assert all(sc.encoding == "jsonschema" for sc in s.schemas.values())
        assert {c.message_encoding for c in s.channels.values()} == {"json"}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert schemas["rascal.reduced.BladeBlock"]["required"][:3] == ["t0_ns", "dt_ns", "beta"]
    msgs = _mcap_messages(path)
    assert set(msgs) == {*(f"/reduced/blade/{k}" for k in range(1, 5)), "/reduced/tpp",
                         *(f"/plot/blade/{k}" for k in range(1, 5)), "/plot/tpp",
                         *(f"/health/blade/{k}" for k in range(1, 5))}
    t_ns = blades["t_ns"].to_numpy()

    # ---- block topics: every row, exactly, in 50-ms blocks on the fixed grid
    n_blocks = np.unique(t_ns // MCAP_BLOCK_NS).size
    for topic, df, cols in [(f"/reduced/blade/{k}", blades,
                             [c for c in blades.columns if c.endswith(f"_{k}")])
                            for k in range(1, 5)] + [("/reduced/tpp", tpp, tpp.columns[1:])]:
        m = msgs[topic]
        assert len(m) == n_blocks
        assert all(lt == pt == d["t0_ns"] for lt, pt, d in m)
        t_back = np.concatenate([d["t0_ns"] + np.array(d["dt_ns"], np.int64) for *_, d in m])
        np.testing.assert_array_equal(t_back, t_ns)
        for *_, d in m:
            assert len({(d["t0_ns"] + dt) // MCAP_BLOCK_NS for dt in d["dt_ns"]}) == 1
        for c in cols:
            field = c if topic == "/reduced/tpp" else c.rsplit("_", 1)[0]
            back = [v for *_, d in m for v in d[field]]
            assert back == _nan_to_none(df[c].to_numpy()), (topic, c)  # exact floats

    # ---- plot topics: 100 Hz on the reduction's grid, deg, anti-aliased. The oracle:
    # scipy's own sosfiltfilt with the documented filter, then numpy.interp
    grid = t_ns[0] + np.rint(np.arange(0, 20 * 100 + 1) * 1e7).astype(np.int64)
    grid = grid[grid <= t_ns[-1]]
    tt = (t_ns - t_ns[0]).astype(np.float64)  # relative: float64 holds ns there
    tg = (grid - t_ns[0]).astype(np.float64)
    fs_hz = 1e9 / np.median(np.diff(t_ns))
    sos = signal.butter(8, AA_FRACTION * 100.0, fs=fs_hz, output="sos")
    inner = (grid > t_ns[0] + 500_000_000) & (grid < t_ns[-1] - 500_000_000)

    # the rows sit on the accelerometers' clock (its 1-µs jitter): resample's step 1 first
    # puts them on a uniform grid at their own rate, with align.interp_gapped
    from rascal_reduce.estimation.align import interp_gapped, nominal_period_ns

    per = nominal_period_ns(t_ns)
    tu = t_ns[0] + np.rint(np.arange(int((t_ns[-1] - t_ns[0]) / per) + 1) * per).astype(np.int64)
    tuf = (tu - t_ns[0]).astype(np.float64)

    def oracle(x: np.ndarray) -> np.ndarray:
        xu = interp_gapped(t_ns, x, tu, 3 * per)
        return np.interp(tg, tuf, signal.sosfiltfilt(sos, xu)) * DEG

    for k in range(1, 5):
        m = msgs[f"/plot/blade/{k}"]
        np.testing.assert_array_equal([lt for lt, *_ in m], grid)
        assert set(m[0][2]) == {f"{c}_deg" for c in PLOT_BLADE_COLUMNS}
        for c in PLOT_BLADE_COLUMNS:
            x = blades[f"{c}_{k}"].to_numpy()
            got = np.array([d[f"{c}_deg"] for *_, d in m])
            np.testing.assert_allclose(got[inner], oracle(x)[inner], rtol=0, atol=1e-9)
            # and the decimated angles are the angles (little is above the corner; the
            # laser angles carry their white noise, which the anti-alias filter removes)
            if c in ("beta", "zeta", "theta"):
                ref = np.interp(tg, tt, x) * DEG
                assert np.max(np.abs(got - ref)[inner]) < 1e-3, (k, c)
    m = msgs["/plot/tpp"]
    np.testing.assert_array_equal([lt for lt, *_ in m], grid)
    got = np.array([d["beta_1c_deg"] for *_, d in m])
    np.testing.assert_allclose(got[inner], oracle(tpp["beta_1c"].to_numpy())[inner], rtol=0,
                               atol=1e-9)
    assert {d["blades_used"] for *_, d in m} == {15}

    # ---- metadata: the summary, string -> string, nested values JSON-encoded
    assert set(metadata) == {"rascal.reduction", "rascal.export", "rascal.flight"}
    red = metadata["rascal.reduction"]
    assert set(red) == set(summary)
    for key, value in summary.items():
        assert (red[key] if isinstance(value, str) else json.loads(red[key])) == value, key
    assert metadata["rascal.flight"] == summary["input"]["metadata"]
    assert json.loads(metadata["rascal.export"]["rate_hz"]) == 100.0


@pytest.mark.slow
def test_mcap_read_by_mcap_core(reduced: Path, tables, node_read_mcap, tmp_path: Path
                                ) -> None:
    """The TypeScript reference reader agrees with what Python wrote (and with Parquet)."""
    blades, tpp, summary = tables
    path = export_reduction(reduced, "mcap", start_s=None, end_s=None, rate_hz=50.0,
                            out=tmp_path / "f.mcap", overwrite=False)
    js = node_read_mcap(path)
    py = _mcap_messages(path)
    t_ns = blades["t_ns"].to_numpy()
    n_blocks = np.unique(t_ns // MCAP_BLOCK_NS).size
    n_plot = int((t_ns[-1] - t_ns[0]) // 20_000_000) + 1
    assert js["compressions"] == ["zstd"] and js["chunkCount"] > 1
    assert js["library"].startswith("rascal-reduce")
    assert set(js["topics"]) == set(py)
    for topic, info in js["topics"].items():
        expected = {"plot": n_plot, "reduced": n_blocks}.get(topic.split("/")[1],
                                                            len(py[topic]))
        assert info["count"] == info["statsCount"] == len(py[topic]) == expected, topic
        assert info["ordered"]
        assert info["messageEncoding"] == "json" and info["schemaEncoding"] == "jsonschema"
        assert info["firstLogTime"] == str(py[topic][0][0])
        assert info["lastLogTime"] == str(py[topic][-1][0])
        for got, (lt, pt, d) in zip(info["first"], py[topic], strict=False):
            assert (got["logTime"], got["publishTime"]) == (str(lt), str(pt))
            if topic.startswith("/reduced/"):
                assert got["t0NsText"] == str(d["t0_ns"])
                got["data"]["t0_ns"] = d["t0_ns"]  # a JS number cannot hold int64 ns
            assert got["data"] == d, topic
    n_health = sum(len(py[f"/health/blade/{k}"]) for k in range(1, 5))
    assert js["messageCount"] == 5 * n_blocks + 5 * n_plot + n_health
    assert js["messageStartTime"] == str(t_ns[0])
    # the first block of blade 2, straight from blades.parquet
    first = js["topics"]["/reduced/blade/2"]["first"][0]
    rows = slice(0, len(first["data"]["dt_ns"]))
    assert first["t0NsText"] == str(t_ns[0])
    assert first["data"]["dt_ns"] == (t_ns[rows] - t_ns[0]).tolist()
    assert first["data"]["beta_ddot"] == blades["beta_ddot_2"].to_numpy()[rows].tolist()
    assert js["topics"]["/reduced/tpp"]["first"][1]["data"]["zeta_1s_dot"] == \
        tpp["zeta_1s_dot"].to_numpy()[np.flatnonzero(
            t_ns // MCAP_BLOCK_NS == t_ns[len(first["data"]["dt_ns"])] // MCAP_BLOCK_NS)
        ].tolist()
    # metadata through the metadata index
    assert js["metadataIndexNames"] == ["rascal.reduction", "rascal.export", "rascal.flight"]
    md = js["metadata"]["rascal.reduction"]
    assert json.loads(md["accelerometers"]) == summary["accelerometers"]
    assert json.loads(md["input"])["start_ns"] == summary["input"]["start_ns"]
    assert md["mode"] == summary["mode"]
    assert json.loads(js["metadata"]["rascal.export"]["rate_hz"]) == 50.0


# --------------------------------------------------------------------------- window


@pytest.mark.slow
def test_window_cuts_rows_in_seconds_from_the_reduction_start(reduced: Path, tables,
                                                              tmp_path: Path) -> None:
    blades, tpp, _ = tables
    t_ns = blades["t_ns"].to_numpy()
    rel = t_ns - t_ns[0]
    keep = (rel >= 5_000_000_000) & (rel <= 12_500_000_000)
    p = export_reduction(reduced, "parquet", start_s=5.0, end_s=12.5, rate_hz=None,
                         out=tmp_path / "w.parquet", overwrite=False)
    got = pq.read_table(p).to_pandas()
    np.testing.assert_array_equal(got["t_ns"].to_numpy(), t_ns[keep])
    assert 5.0 <= got["time_s"].iloc[0] < 5.002 and 12.498 < got["time_s"].iloc[-1] <= 12.5
    np.testing.assert_array_equal(got["zeta_d"].to_numpy(), tpp["zeta_d"].to_numpy()[keep])
    # open-ended windows
    p = export_reduction(reduced, "mat", start_s=None, end_s=3.0, rate_hz=None,
                         out=tmp_path / "w.mat", overwrite=False)
    m = scipy.io.loadmat(p)
    np.testing.assert_array_equal(m["t_ns"][:, 0], t_ns[rel <= 3_000_000_000])
    assert m["t"][0, 0] == 0.0
    # mcap: block and plot topics inside the window
    p = export_reduction(reduced, "mcap", start_s=15.0, end_s=None, rate_hz=None,
                         out=tmp_path / "w.mcap", overwrite=False)
    msgs = _mcap_messages(p)
    back = np.concatenate([d["t0_ns"] + np.array(d["dt_ns"], np.int64)
                           for *_, d in msgs["/reduced/blade/3"]])
    np.testing.assert_array_equal(back, t_ns[rel >= 15_000_000_000])
    plot_t = np.array([lt for lt, *_ in msgs["/plot/blade/3"]])
    assert plot_t[0] == t_ns[0] + 15_000_000_000 and plot_t[-1] <= t_ns[-1]


# --------------------------------------------------------------------------- --rate


@pytest.fixture(scope="module")
def sines(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, dict]:
    """20 s at exactly 1 kHz: beta_1 = sin(2π 4 t) + sin(2π 24 t); theta_1 = sin(2π 3 t)
    with NaN over [8, 8.5) s; the rest seeded noise; blades_used = row mod 16."""
    rng = np.random.default_rng(14)
    n = 20_000
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    t = np.arange(n) * 1e-3
    blades = _blade_table(n, rng, blades=4)
    blades["beta_1"] = np.sin(2 * np.pi * 4 * t) + np.sin(2 * np.pi * 24 * t)
    blades["theta_1"] = np.sin(2 * np.pi * 3 * t)
    blades["theta_1"][(t >= 8.0) & (t < 8.5)] = np.nan
    tpp = _tpp_table(n, rng)
    folder = _write_reduced(tmp_path_factory.mktemp("sines") / "sines", t_ns, blades, tpp,
                            _synthetic_summary())
    return folder, t_ns, {**blades, **tpp}


def test_rate_keeps_the_band_and_rejects_aliases(sines, tmp_path: Path) -> None:
    folder, t_ns, src = sines
    rate = 30.0  # new Nyquist 15 Hz; 24 Hz would alias to 6 Hz
    p = export_reduction(folder, "parquet", start_s=2.0, end_s=18.0, rate_hz=rate,
                         out=tmp_path / "r.parquet", overwrite=False)
    got = pq.read_table(p).to_pandas()
    k = np.arange(60, 18 * 30 + 1)  # the grid k / rate inside [2, 18] s
    np.testing.assert_array_equal(got["t_ns"].to_numpy(),
                                  T0_NS + np.rint(k * 1e9 / rate).astype(np.int64))
    t = got["time_s"].to_numpy()
    y = got["beta_1"].to_numpy()
    assert np.isfinite(y).all()
    amp4, ph4 = _amplitude(t, y, 4.0)
    assert abs(amp4 - 1.0) < 1e-3 and abs(ph4) < 1e-3  # passband: amplitude, zero phase
    amp6, _ = _amplitude(t, y, 6.0)
    assert amp6 < 1e-3  # the 24-Hz line did not alias
    np.testing.assert_allclose(y, np.sin(2 * np.pi * 4 * t), atol=2e-3)
    # the oracle can tell: picking every n-th row without the low-pass aliases fully
    naive = src["beta_1"][np.rint(t * 1e3).astype(int)]
    assert _amplitude(t, naive, 6.0)[0] > 0.9
    # integer columns: the nearest row, unfiltered
    np.testing.assert_array_equal(got["blades_used"].to_numpy(),
                                  src["blades_used"][np.rint(t * 1e3).astype(int)])
    info = json.loads(pq.read_schema(p).metadata[b"rascal.export"])
    assert info["antialias"]["cutoff_hz"] == pytest.approx(AA_FRACTION * rate)


def test_rate_does_not_smear_nan(sines, tmp_path: Path) -> None:
    folder, t_ns, src = sines
    p = export_reduction(folder, "mat", start_s=None, end_s=None, rate_hz=30.0,
                         out=tmp_path / "r.mat", overwrite=False)
    m = scipy.io.loadmat(p)
    t = m["t"][:, 0]
    th = m["theta_1"][:, 0]
    # NaN exactly where a neighbouring source row is NaN: (7.999, 8.5) s
    np.testing.assert_array_equal(np.isnan(th), (t > 7.999) & (t < 8.5))
    ok = np.isfinite(th)
    err = np.abs(th - np.sin(2 * np.pi * 3 * t))
    far = ok & ((t < 7.5) | (t > 9.0)) & (t > 0.5) & (t < 19.5)
    assert err[far].max() < 1e-4
    assert err[ok].max() < 2e-2  # the stretches' own ends: odd extension, no NaN spread


def test_rate_above_the_source_is_plain_interpolation(sines, tmp_path: Path) -> None:
    folder, t_ns, src = sines
    p = export_reduction(folder, "csv", start_s=1.0, end_s=2.0, rate_hz=2500.0,
                         out=tmp_path / "up.csv", overwrite=False)
    got = pd.read_csv(p)
    tt = got["t_ns"].to_numpy()
    assert np.all(np.diff(tt) == 400_000)
    ref = np.interp((tt - T0_NS).astype(np.float64), (t_ns - T0_NS).astype(np.float64),
                    src["zeta_3"])
    np.testing.assert_array_equal(got["zeta_3_rad"].to_numpy().astype(np.float32),
                                  ref.astype(np.float32))


# --------------------------------------------------------------------------- errors, CLI


@pytest.mark.slow
def test_library_logs_and_never_prints(reduced: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    export_reduction(reduced, "parquet", start_s=1.0, end_s=2.0, rate_hz=10.0,
                     out=tmp_path / "q.parquet", overwrite=False)
    assert capsys.readouterr() == ("", "")
    with pytest.raises(OutputExistsError, match="q.parquet: exists"):
        export_reduction(reduced, "parquet", start_s=None, end_s=None, rate_hz=None,
                         out=tmp_path / "q.parquet", overwrite=False)
    with pytest.raises(InputError, match="--start 3 s is not before --end 2 s"):
        export_reduction(reduced, "csv", start_s=3.0, end_s=2.0, rate_hz=None, out=None,
                         overwrite=False)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["missing", "not_reduced", "bad_window", "empty_window",
                                  "exists", "bad_rate", "no_grid_instant"])
def test_cli_exit_2_with_one_line(case: str, reduced: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.csv"
    args = {
        "missing": [tmp_path / "nope", "--format", "csv"],
        "not_reduced": [tmp_path, "--format", "mat"],
        "bad_window": [reduced, "--format", "csv", "--start", "10", "--end", "5",
                       "--out", out],
        "empty_window": [reduced, "--format", "parquet", "--start", "100", "--out", out],
        "exists": [reduced, "--format", "csv", "--out", out],
        "bad_rate": [reduced, "--format", "csv", "--rate", "0", "--out", out],
        "no_grid_instant": [reduced, "--format", "csv", "--start", "1.0", "--end", "1.4",
                            "--rate", "0.5", "--out", out],
    }[case]
    expect = {
        "missing": "nope: not a folder of reduced outputs",
        "not_reduced": "no blades.parquet",
        "bad_window": "--start 10 s is not before --end 5 s",
        "empty_window": "holds no rows",
        "exists": "x.csv: exists (use --overwrite",
        "bad_rate": "--rate",
        "no_grid_instant": "no 0.5-Hz instant",
    }[case]
    if case == "exists":
        out.write_text("keep me")
    assert main(["export", *(str(a) for a in args)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and expect in err[0], err
    if case == "exists":
        assert out.read_text() == "keep me"
    assert not out.exists() or case == "exists"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


@pytest.mark.slow
def test_cli_overwrite_replaces(reduced: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o" / "x.parquet"
    assert main(["export", str(reduced), "--format", "parquet", "--out", str(out),
                 "--end", "1"]) == 0
    assert capsys.readouterr().out.strip() == f"exported parquet: {out}"
    n1 = pq.read_metadata(out).num_rows
    # an MCAP export says where its Foxglove layout went too
    om = tmp_path / "m" / "x.mcap"
    assert main(["export", str(reduced), "--format", "mcap", "--out", str(om), "--end", "1"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"exported mcap: {om}",
        f"Foxglove layout: {tmp_path / 'm' / 'x.layout.json'} (Layouts → Import from file)"]
    assert main(["export", str(reduced), "--format", "parquet", "--out", str(out),
                 "--end", "2", "--overwrite"]) == 0
    assert pq.read_metadata(out).num_rows > n1
    assert sorted(os.listdir(out.parent)) == ["x.parquet"]


def test_resample_of_scattered_rows_uses_their_true_times():
    """Rows on a scattered clock (±15 % of a period, as an output on the accelerometers'
    own clock can be): the resampled values are the signal's at the grid instants. The
    oracle is the closed form: a 1/rev and 2/rev signal, far below the 40-Hz corner,
    passes the anti-alias filter unchanged."""
    from rascal_reduce.products.export import resample

    rng = np.random.default_rng(41)
    n = 20_000
    t = (1_700_000_000_000_000_000 + (np.arange(n) + rng.uniform(-0.15, 0.15, n)) * 1e6
         ).astype(np.int64)

    def f(t_ns: np.ndarray) -> np.ndarray:
        s = (t_ns - t[0]) * 1e-9
        return 0.06 + 0.03 * np.cos(27 * s) + 0.004 * np.sin(54 * s + 0.3)

    rows = resample(t, {"beta": f(t)}, 100.0, int(t[0]), int(t[0]), int(t[-1]))
    inner = slice(100, -100)
    err = rows.columns["beta"][inner] - f(rows.t_ns)[inner]
    # the last step's linear interpolation between 1-ms rows: (Ωh)²/8 of the 1/rev's
    # 0.03 rad is 2.7e-6 rad; scattered rows taken as uniform would give 5e-5
    assert np.max(np.abs(err)) < 3e-6


# --------------------------------------------------------------------------- Foxglove layout

#: Foxglove's message path syntax: a topic (quoted when it holds a dot), then ``.field``
#: parts, each possibly followed by slices ``[...]`` and filters ``{...}``, which name no
#: field
_PATH = re.compile(r'^(?P<topic>"[^"]+"|/[^.\[{"]*)(?P<rest>.*)$')


def _parse_message_path(path: str) -> tuple[str, list[str]]:
    """``/topic.field.sub[0]{a==1}`` -> ``("/topic", ["field", "sub"])``."""
    m = _PATH.match(path)
    assert m is not None, f"not a message path: {path!r}"
    rest = re.sub(r"\[[^\]]*\]|\{[^}]*\}", "", m["rest"])
    assert rest == "" or rest.startswith("."), path
    return m["topic"].strip('"'), [f for f in rest.split(".")[1:]]


def _layout_paths(config: Any) -> list[str]:
    """Every string of the layout's panel configurations that starts with ``/``: the
    message paths (``paths[].value``, ``xAxisPath.value``, ...), wherever they sit."""
    if isinstance(config, dict):
        return [p for v in config.values() for p in _layout_paths(v)]
    if isinstance(config, list):
        return [p for v in config for p in _layout_paths(v)]
    return [config] if isinstance(config, str) and config.startswith("/") else []


def _mosaic_leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) == {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return _mosaic_leaves(node["first"]) + _mosaic_leaves(node["second"])


def _mcap_summary(path: Path) -> dict[str, dict[str, Any]]:
    """topic -> its channel's JSON schema, from the MCAP's summary section alone."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    assert s is not None
    return {c.topic: json.loads(s.schemas[c.schema_id].data) for c in s.channels.values()}


def _check_layout_against(layout: dict[str, Any], channels: dict[str, dict[str, Any]]
                          ) -> dict[str, list[str]]:
    """Every message path of ``layout`` names a topic of the export and a field of that
    topic's schema; returns panel id -> its paths."""
    assert {"configById", "layout", "globalVariables", "userNodes"} <= set(layout)
    leaves = _mosaic_leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"])  # every panel placed, once
    panels = {}
    for pid, cfg in layout["configById"].items():
        assert re.fullmatch(r"(Plot|StateTransitions)![A-Za-z0-9_]+", pid), pid
        paths = _layout_paths(cfg)
        assert paths and [p["value"] for p in cfg["paths"]] == paths, pid
        for p in paths:
            topic, fields = _parse_message_path(p)
            assert topic in channels, (pid, p)
            schema = channels[topic]
            for f in fields:
                assert f in schema.get("properties", {}), (pid, p, f)
                schema = schema["properties"][f]
        panels[pid] = paths
    return panels


@pytest.mark.slow
def test_mcap_layout_names_only_what_the_export_has(reduced: Path, tables,
                                                    tmp_path: Path) -> None:
    blades, tpp, summary = tables
    path = export_reduction(reduced, "mcap", start_s=None, end_s=None, rate_hz=None,
                            out=tmp_path / "x" / "f.mcap", overwrite=False)
    lpath = tmp_path / "x" / "f.layout.json"  # beside the --out file, not in DIR/export
    assert sorted(p.name for p in lpath.parent.iterdir()) == ["f.layout.json", "f.mcap"]
    assert not (reduced / "export" / "f.layout.json").exists()
    layout = json.loads(lpath.read_text())
    channels = _mcap_summary(path)
    panels = _check_layout_against(layout, channels)
    by_paths = {frozenset(p): pid for pid, p in panels.items()}
    k = summary["options"]["figure_blade"]
    # figure 4: one blade's laser-measured flap against the smoother's, and its σ
    assert layout["configById"]["Plot!figure4"]["paths"][0]["value"] == \
        f"/plot/blade/{k}.laser_beta_deg"
    assert by_paths[frozenset(f"/plot/blade/{k}.{a}_deg" for a in ("laser_beta", "beta"))
                    ] == "Plot!figure4"
    # the 1-σ of every blade's β, ζ, θ
    assert by_paths[frozenset(f"/plot/blade/{b}.{a}_sigma_deg" for b in range(1, 5)
                              for a in ("beta", "zeta", "theta"))] == "Plot!sigma"
    assert "Figure 4" in layout["configById"]["Plot!figure4"]["foxglovePanelTitle"]
    # the plot topic's laser flap is blades.parquet's, in degrees
    assert "laser_beta_deg" in channels[f"/plot/blade/{k}"]["properties"]
    # all blades' β, ζ, θ
    for a in ("beta", "zeta", "theta"):
        assert frozenset(f"/plot/blade/{b}.{a}_deg" for b in range(1, 5)) in by_paths, a
    # the tip-path plane
    assert {f"/plot/tpp.beta_{c}_deg" for c in ("0", "1c", "1s", "d")} in \
        [set(p) for p in panels.values()]
    # health: a State Transitions panel over every blade's lasers and accelerometers
    health = [p for pid, p in panels.items() if pid.startswith("StateTransitions!")]
    assert len(health) == 1
    assert {f"/health/blade/{b}.{s}" for b in range(1, 5) for s in ("laser", "accel")} <= \
        set(health[0])
    # the whole layout, path by path: a misspelt or dropped field shows (issue 26)
    B = range(1, 5)
    assert panels == {
        "Plot!figure4": [f"/plot/blade/{k}.laser_beta_deg", f"/plot/blade/{k}.beta_deg"],
        **{f"Plot!{a}": [f"/plot/blade/{b}.{a}_deg" for b in B]
           for a in ("beta", "zeta", "theta")},
        "Plot!sigma": [f"/plot/blade/{b}.{a}_sigma_deg" for a in ("beta", "zeta", "theta")
                       for b in B],
        **{f"Plot!tpp_{a}": [f"/plot/tpp.{a}_{c}_deg" for c in ("0", "1c", "1s", "d")]
           for a in ("beta", "zeta")},
        "StateTransitions!health": [f"/health/blade/{b}.{s}" for b in B
                                    for s in ("laser", "accel", "theta_source")]
        + ["/plot/tpp.blades_used"],
    }
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["rascal.export"]["layout"] == "f.layout.json"
    assert json.loads(meta["rascal.export"]["figure_blade"]) == k


def test_layout_drops_what_the_export_lacks() -> None:
    """A series whose field the channels lack is left out, a panel with none dropped."""
    from rascal_reduce.products.foxglove import foxglove_layout

    channels = {"/plot/blade/1": ["beta_deg"], "/plot/blade/2": ["beta_deg", "zeta_deg"],
                "/plot/tpp": ["beta_1c_deg"], "/health/blade/2": ["laser"]}
    layout = foxglove_layout(channels, [1, 2], 2)
    schemas = {t: {"properties": dict.fromkeys(f, {})} for t, f in channels.items()}
    panels = _check_layout_against(layout, schemas)
    assert panels == {
        "Plot!figure4": ["/plot/blade/2.beta_deg", "/plot/blade/2.zeta_deg"],
        "Plot!beta": ["/plot/blade/1.beta_deg", "/plot/blade/2.beta_deg"],
        "Plot!zeta": ["/plot/blade/2.zeta_deg"],
        "Plot!tpp_beta": ["/plot/tpp.beta_1c_deg"],
        "StateTransitions!health": ["/health/blade/2.laser"]}
    assert _parse_message_path('"/a.b".c[0]{x==1}.d') == ("/a.b", ["c", "d"])


def _write_health(folder: Path, t_ns: np.ndarray, states: dict[str, list[str]]) -> None:
    pq.write_table(pa.table({"t_ns": t_ns, **{c: pa.array(v).dictionary_encode()
                                              for c, v in states.items()}}),
                   folder / "health.parquet")


def _health_folder(tmp_path: Path, summary: dict[str, Any]) -> tuple[Path, np.ndarray, dict]:
    """300 rows at 1 kHz, two blades; blade 1's lasers fail over rows [100, 150) and are
    extrapolated after, its accelerometers fail at row 200 alone; blade 2 stays healthy."""
    rng = np.random.default_rng(21)
    n = 300
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    folder = _write_reduced(tmp_path / "hx", t_ns, _blade_table(n, rng, blades=2),
                            _tpp_table(n, rng), summary)
    states = {
        "laser_1": ["ok"] * 100 + ["failed"] * 50 + ["degraded"] * 150,
        "accel_1": ["ok"] * 200 + ["failed"] + ["ok"] * 99,
        "theta_source_1": ["laser"] * 100 + ["rebuilt"] * 50 + ["extrapolated"] * 150,
        "laser_2": ["ok"] * n, "accel_2": ["ok"] * n, "theta_source_2": ["laser"] * n,
    }
    _write_health(folder, t_ns, states)
    return folder, t_ns, states


def test_health_topics_carry_every_change(tmp_path: Path) -> None:
    folder, t_ns, states = _health_folder(tmp_path, _synthetic_summary())
    path = export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0,
                            out=None, overwrite=False)
    msgs = _mcap_messages(path)
    schema = _mcap_summary(path)["/health/blade/1"]
    order = {s: schema["properties"][s]["enum"] for s in ("laser", "accel", "theta_source")}
    assert order["laser"] == ["ok", "degraded", "failed"]
    rows = {1: [0, 99, 100, 149, 150, 199, 200, 201, 299], 2: [0, 299]}
    for k in (1, 2):
        m = msgs[f"/health/blade/{k}"]
        assert [lt for lt, *_ in m] == t_ns[rows[k]].tolist()
        assert all(lt == pt for lt, pt, _ in m)
        # the messages alone give every row's state (carried forward): the oracle
        at = np.searchsorted([lt for lt, *_ in m], t_ns, side="right") - 1
        for system, names in order.items():
            got = [m[i][2][system] for i in at]
            assert got == states[f"{system}_{k}"], (k, system)
            assert all(d[f"{system}_code"] == names.index(d[system]) for *_, d in m)
    # a window: its first and last rows, and the changes inside it
    p = export_reduction(folder, "mcap", start_s=0.12, end_s=0.25, rate_hz=50.0,
                         out=tmp_path / "w.mcap", overwrite=False)
    m = _mcap_messages(p)["/health/blade/1"]
    assert [lt for lt, *_ in m] == t_ns[[120, 149, 150, 199, 200, 201, 250]].tolist()
    assert [d["accel"] for *_, d in m] == ["ok"] * 4 + ["failed", "ok", "ok"]
    assert json.loads((tmp_path / "w.layout.json").read_text())["configById"][
        "StateTransitions!health"]["paths"][0]["value"] == "/health/blade/1.laser"


def test_layout_follows_the_mcap_overwrite_rule(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    folder, *_ = _health_folder(tmp_path, _synthetic_summary())
    path = export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0,
                            out=None, overwrite=False)
    lpath = folder / "export" / "hx.layout.json"
    assert path == folder / "export" / "hx.mcap" and lpath.is_file()
    assert sorted(p.name for p in lpath.parent.iterdir()) == ["hx.layout.json", "hx.mcap"]
    # a layout alone already refuses the export, and stays as it was
    path.unlink()
    lpath.write_text("my own layout")
    with pytest.raises(OutputExistsError, match="hx.layout.json: exists"):
        export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=None,
                         overwrite=False)
    assert lpath.read_text() == "my own layout" and not path.exists()
    assert main(["export", str(folder), "--format", "mcap", "--rate", "50"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "hx.layout.json: exists (use --overwrite" in err[0]
    # --overwrite replaces both; nothing temporary is left
    assert main(["export", str(folder), "--format", "mcap", "--rate", "50",
                 "--overwrite"]) == 0
    assert json.loads(lpath.read_text())["configById"] and path.is_file()
    assert sorted(p.name for p in lpath.parent.iterdir()) == ["hx.layout.json", "hx.mcap"]
    # a directory in the layout's place is refused before any work
    other = tmp_path / "o" / "g.mcap"
    (tmp_path / "o" / "g.layout.json").mkdir(parents=True)
    with pytest.raises(InputError, match="g.layout.json: is a directory"):
        export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=other,
                         overwrite=True)
    assert sorted(p.name for p in other.parent.iterdir()) == ["g.layout.json"]


def test_layout_figure_blade(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    summary = {**_synthetic_summary(), "options": {"figure_blade": 2}}
    folder, *_ = _health_folder(tmp_path, summary)
    export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=None,
                     overwrite=False)
    layout = json.loads((folder / "export" / "hx.layout.json").read_text())
    assert [p["value"] for p in layout["configById"]["Plot!figure4"]["paths"]] == [
        "/plot/blade/2.beta_deg", "/plot/blade/2.zeta_deg", "/plot/blade/2.theta_deg"]
    # no figure blade recorded: blade 1, with a warning
    folder2, *_ = _health_folder(tmp_path / "b", _synthetic_summary())
    with caplog.at_level(logging.WARNING, logger="rascal_reduce"):
        export_reduction(folder2, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=None,
                         overwrite=False)
    assert "records no figure blade" in caplog.text
    layout = json.loads((folder2 / "export" / "hx.layout.json").read_text())
    assert layout["configById"]["Plot!figure4"]["paths"][0]["value"] == \
        "/plot/blade/1.beta_deg"


# --------------------------------------------------------------------------- GNU Octave

#: the MATLAB lines of docs/export.md §"Figure 4 in MATLAB or Octave", run as they are
_DOCS = Path(__file__).parent.parent / "docs" / "export.md"


@pytest.fixture(scope="session")
def octave() -> Callable[..., subprocess.CompletedProcess[str]]:
    """``octave-cli`` running a script in a folder (installed by ``make test-deps``)."""
    exe = shutil.which("octave-cli")
    if exe is None:
        pytest.skip("the MAT checks in GNU Octave need octave-cli: run `make test-deps`")

    def run(script: str, cwd: Path) -> subprocess.CompletedProcess[str]:
        r = subprocess.run([exe, "--norc", "--quiet", "--no-window-system", "--eval", script],
                           cwd=cwd, capture_output=True, text=True, timeout=120)
        if "ft_text_renderer" in r.stderr:
            pytest.skip("Octave has no font to draw with: run `make test-deps` "
                        "(fonts-freefont-otf)")
        assert r.returncode == 0, r.stderr
        return r

    return run


def _octave_lines(out: str, tag: str) -> list[list[str]]:
    return [ln.split()[1:] for ln in out.splitlines() if ln.startswith(tag + " ")]


@pytest.mark.slow
def test_mat_loads_in_octave(reduced: Path, tables, octave, tmp_path: Path) -> None:
    blades, tpp, summary = tables
    path = export_reduction(reduced, "mat", start_s=None, end_s=None, rate_hz=None,
                            out=tmp_path / "flight20.mat", overwrite=False)
    n = len(blades)
    r = octave("""
S = load('flight20.mat');
names = fieldnames(S);
for i = 1:numel(names)
  x = S.(names{i});
  fprintf('var %s %s %d %d\\n', names{i}, class(x), rows(x), columns(x));
end
fprintf('beta_2 %.17g\\n', S.beta_2(1234));
fprintf('theta_4 %.17g\\n', S.theta_4(end));
fprintf('blades_used %.17g\\n', S.blades_used(10));
fprintf('t_ns %d %d\\n', S.t_ns(1), S.t_ns(end));
fprintf('t %.17g\\n', S.t(777));
fprintf('unit beta_1 %s\\n', S.units.beta_1);
fprintf('unit zeta_ddot_3 %s\\n', S.units.zeta_ddot_3);
fprintf('figure_blade %d %s\\n', S.meta.options.figure_blade, class(S.meta.options.figure_blade));
fprintf('start_ns %d\\n', S.meta.input.start_ns);
fprintf('scale %.17g\\n', S.meta.accelerometers.x2.f1.scale_factor);
""", tmp_path)
    out = r.stdout
    var = {v[0]: (v[1], int(v[2]), int(v[3])) for v in _octave_lines(out, "var")}
    assert set(var) == {"t", "t_ns", "meta", "units", *blades.columns[1:], *tpp.columns[1:]}
    for name, (cls, rows, cols) in var.items():
        if name in ("meta", "units"):
            assert (cls, rows, cols) == ("struct", 1, 1), name
        else:  # every data variable an (n, 1) column, double but the exact ns
            assert (rows, cols) == (n, 1), name
            assert cls == ("int64" if name == "t_ns" else "double"), name
    one = {v[0]: v[1:] for v in (ln.split() for ln in out.splitlines()) if v[0] != "var"}
    assert float(one["beta_2"][0]) == blades["beta_2"].iloc[1233]
    assert float(one["theta_4"][0]) == blades["theta_4"].iloc[-1]
    assert float(one["blades_used"][0]) == tpp["blades_used"].iloc[9]
    t_ns = blades["t_ns"].to_numpy()
    assert [int(x) for x in one["t_ns"]] == [t_ns[0], t_ns[-1]]  # exact int64 ns
    assert float(one["t"][0]) == (t_ns[776] - t_ns[0]) * 1e-9
    assert "unit beta_1 rad" in out and "unit zeta_ddot_3 rad/s^2" in out
    assert one["figure_blade"] == [str(summary["options"]["figure_blade"]), "int64"]
    assert int(one["start_ns"][0]) == summary["input"]["start_ns"]
    assert float(one["scale"][0]) == summary["accelerometers"]["2"]["f1"]["scale_factor"]
    assert path.is_file()


def test_mat_long_names_load_in_octave(tmp_path: Path, octave) -> None:
    """Renamed columns (longer than 63 characters, clashing, reserved) load in Octave
    under the names ``meta.rascal_export.renamed`` gives them."""
    rng = np.random.default_rng(22)
    n = 50
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    blades = {"beta_1": rng.standard_normal(n), "beta-1": rng.standard_normal(n),
              "x" * 70: rng.standard_normal(n), "units": rng.standard_normal(n)}
    folder = _write_reduced(tmp_path / "syn", t_ns, blades, _tpp_table(n, rng),
                            _synthetic_summary())
    path = export_reduction(folder, "mat", start_s=None, end_s=None, rate_hz=None,
                            out=tmp_path / "syn.mat", overwrite=False)
    renamed = {r["name"]: r["matlab"] for r in
               scipy.io.loadmat(path, simplify_cells=True)["meta"]["rascal_export"]["renamed"]}
    assert set(renamed) >= {"beta-1", "x" * 70, "units"}
    r = octave("""
S = load('syn.mat');
R = S.meta.rascal_export.renamed;
for i = 1:numel(R)
  if isfield(S.units, R(i).matlab)  % a variable (not a renamed key of meta)
    fprintf('renamed %s %s %.17g %s\\n', R(i).name, R(i).matlab, S.(R(i).matlab)(7), ...
            class(S.units.(R(i).matlab)));
  end
end
fprintf('units %s\\n', class(S.units));
""", tmp_path)
    got = {v[0]: v[1:] for v in _octave_lines(r.stdout, "renamed")}
    for name in ("beta-1", "x" * 70, "units"):
        matlab, value, unit_class = got[name]
        assert matlab == renamed[name] and len(matlab) <= MATLAB_NAME_MAX
        assert float(value) == blades[name][6] and unit_class == "char"
    assert "units struct" in r.stdout  # the column named "units" did not take its place


def _docs_matlab_figure4() -> str:
    text = _DOCS.read_text()
    sec = text[text.index("### Figure 4 in MATLAB or Octave"):]
    return sec[sec.index("```matlab\n") + 10:sec.index("\n```", sec.index("```matlab"))]


@pytest.mark.slow
def test_docs_figure4_lines_run_in_octave(reduced: Path, tables, octave,
                                          tmp_path: Path) -> None:
    """docs/export.md's MATLAB lines, unchanged, headless: the plotted lines are the figure
    blade's laser-measured flap, the smoother's and its ±2σ, in degrees over four
    revolutions at the middle of the export, straight from the Parquet tables."""
    if shutil.which("gnuplot") is None:
        pytest.skip("Octave plots headless through gnuplot: run `make test-deps`")
    blades, tpp, summary = tables
    export_reduction(reduced, "mat", start_s=None, end_s=None, rate_hz=None,
                     out=tmp_path / "flight20.mat", overwrite=False)
    lines = _docs_matlab_figure4()
    assert "load('flight20.mat')" in lines
    octave("graphics_toolkit('gnuplot'); set(0, 'defaultfigurevisible', 'off');\n" + lines + """
ln = findobj(gca, 'type', 'line');
for i = 1:numel(ln)
  fid = fopen([get(ln(i), 'displayname') '.txt'], 'w');
  fprintf(fid, '%.17g %.17g\\n', [get(ln(i), 'xdata'); get(ln(i), 'ydata')]);
  fclose(fid);
end
fprintf('ylabel %s\\n', get(get(gca, 'ylabel'), 'string'));
print(gcf, '-dpngcairo', 'figure4.png');
""", tmp_path)
    k = summary["options"]["figure_blade"]
    t_ns = blades["t_ns"].to_numpy()
    t = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
    om = tpp["omega_rad_s"].to_numpy()
    omega = np.mean(om[np.isfinite(om)])
    w = np.abs(t - t[-1] / 2) <= 2 * (2 * np.pi / omega)
    assert 3.9 < (t[w][-1] - t[w][0]) * omega / (2 * np.pi) < 4.1  # four revolutions
    deg = 180 / np.pi
    beta, sigma = deg * blades[f"beta_{k}"].to_numpy()[w], deg * blades[f"beta_sigma_{k}"
                                                                      ].to_numpy()[w]
    want = {"laser transducer": deg * blades[f"laser_beta_{k}"].to_numpy()[w],
            "smoother": beta, "smoother +2 sigma": beta + 2 * sigma,
            "smoother -2 sigma": beta - 2 * sigma}
    for name, y in want.items():
        xy = np.loadtxt(tmp_path / f"{name}.txt", ndmin=2)
        np.testing.assert_array_equal(xy[:, 0], t[w], err_msg=name)
        np.testing.assert_array_equal(xy[:, 1], y, err_msg=name)
    # the laser flap is the flap, not a copy of the estimate: within 0.01° of it
    assert 0 < np.nanmax(np.abs(want["laser transducer"] - beta)) < 0.01
    png = (tmp_path / "figure4.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_health_states_are_the_reductions() -> None:
    """The export's own code order (its contract, docs/export.md) names every state the
    reduction writes (estimation: chunks.HEALTH_NAMES, rebuild.SOURCES), and no other."""
    from rascal_reduce.estimation.chunks import HEALTH_NAMES
    from rascal_reduce.estimation.rebuild import SOURCES
    from rascal_reduce.products.export import HEALTH_STATES, THETA_SOURCES

    assert sorted(HEALTH_STATES) == sorted(HEALTH_NAMES)
    assert sorted(THETA_SOURCES) == sorted(SOURCES)


def test_health_parquet_checked_or_absent(tmp_path: Path,
                                          caplog: pytest.LogCaptureFixture) -> None:
    folder, t_ns, states = _health_folder(tmp_path, _synthetic_summary())
    _write_health(folder, t_ns, {**states, "laser_2": ["ok"] * 299 + ["broken"]})
    with pytest.raises(InputError, match="laser_2' holds 'broken', expected one of ok, "
                                         "degraded, failed"):
        export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=None,
                         overwrite=False)
    _write_health(folder, t_ns + 1, states)
    with pytest.raises(InputError, match="health.parquet: t_ns differs from blades.parquet"):
        export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0, out=None,
                         overwrite=False)
    assert not (folder / "export").exists()  # refused before anything was written
    (folder / "health.parquet").unlink()
    with caplog.at_level(logging.WARNING, logger="rascal_reduce"):
        path = export_reduction(folder, "mcap", start_s=None, end_s=None, rate_hz=50.0,
                                out=None, overwrite=False)
    assert "no health.parquet" in caplog.text
    assert not [t for t in _mcap_summary(path) if t.startswith("/health/")]
    layout = json.loads((folder / "export" / "hx.layout.json").read_text())
    assert [p["value"] for p in layout["configById"]["StateTransitions!health"]["paths"]] \
        == ["/plot/tpp.blades_used"]
