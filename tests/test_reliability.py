"""Damaged, hostile and interrupted inputs and outputs (``docs/reliability.md``).

One test (or one parametrized test) per row of the table in ``docs/reliability.md``
that no other file covers; the table names the tests of the other rows, in
``test_flightlog_damage.py``, ``test_flightlog_conformance.py``, ``test_config.py``,
``test_calibration.py`` and ``test_run_cli.py``. Then the fuzzing of the flight-log
reader (hypothesis; ``make fuzz`` searches longer), the replay of its corpus
(``tests/data/fuzz/``), and the kill test.

Oracles: the clean run of the same flight (a damaged copy must reduce to the same
numbers where the damage is undone, or be reported where it is not), the plain ``mcap``
package's chunk index of the intact file, the samples the simulator wrote, and ICD
section 6 / ``docs/outputs.md`` for what a complete output folder holds.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import io
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import types
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import lz4.frame
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rascal_reduce.cli import main
from rascal_reduce.core.errors import CalibrationError, ConfigError, RascalError
from rascal_reduce.core.files import atomic_output_dir
from rascal_reduce.estimation import faults
from rascal_reduce.flightlog import Flight, FlightWriter, read_flight
from rascal_reduce.flightlog import reader as reader_mod
from rascal_reduce.physics.calibration import (
    parse_calibration,
    shipped_calibration_path,
)
from rascal_reduce.physics.config import load_config, parse_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulatedFlight, SimulationOptions, simulate_flight

CFG = load_config(shipped_config_path())
MAGIC = b"\x89MCAP0\r\n"
#: what ``run --no-plots`` writes (docs/outputs.md)
OUTPUT_FILES = ("blades.parquet", "consistency.parquet", "evidence.parquet", "health.parquet",
                "summary.json", "tpp.parquet")
FUZZ_DIR = Path(__file__).parent / "data" / "fuzz"
PY = sys.executable


# --------------------------------------------------------------------------- helpers


def _examples(n: int) -> int:
    """``n`` examples in CI; the ``fuzz`` profile's many more under ``make fuzz``."""
    return settings.default.max_examples if os.environ.get("HYPOTHESIS_PROFILE") == "fuzz" \
        else n


def _run(*args: object) -> int:
    return main(["run", *(str(a) for a in args)])


def _err_lines(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir()) if folder.parent.exists() else []


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


@contextlib.contextmanager
def _quiet() -> Iterator[io.StringIO]:
    """What ``main`` writes to stderr, for module-scoped runs (no ``capsys`` there)."""
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(io.StringIO()):
        yield buf


def _messages(path: Path) -> tuple[dict[str, tuple[str, str, bytes]], dict[str, str],
                                   list[tuple[str, int, bytes]], dict[str, str]]:
    """Everything of a flight log, with the plain ``mcap`` reader: per topic (schema name,
    schema encoding, schema data), per topic the message encoding, the messages in file
    order as (topic, log_time, payload), and the metadata."""
    with open(path, "rb") as f:
        r = make_reader(f)
        schemas: dict[str, tuple[str, str, bytes]] = {}
        encodings: dict[str, str] = {}
        msgs = []
        for schema, channel, message in r.iter_messages(log_time_order=False):
            schemas[channel.topic] = (schema.name, schema.encoding, schema.data)
            encodings[channel.topic] = channel.message_encoding
            msgs.append((channel.topic, message.log_time, message.data))
        f.seek(0)
        meta = {}
        for m in make_reader(f).iter_metadata():
            meta.update(m.metadata)
    return schemas, encodings, msgs, meta


def _rewrite(src: Path, dst: Path, *,
             edit: Callable[[list[tuple[str, int, bytes]]], list[tuple[str, int, bytes]]]
             = lambda m: m, schema_names: dict[str, str] | None = None,
             chunk_size: int = 256 * 1024) -> Path:
    """A copy of flight ``src`` with its messages edited (dropped, duplicated, moved,
    rewritten) and topics' schema names replaced, written with the plain ``mcap`` writer."""
    schemas, encodings, msgs, meta = _messages(src)
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        if meta:
            w.add_metadata("rascal.flight", meta)
        channels = {}
        for topic, (name, enc, data) in sorted(schemas.items()):
            sid = w.register_schema((schema_names or {}).get(topic, name), enc, data)
            channels[topic] = w.register_channel(topic, encodings[topic], sid)
        for topic, t, data in edit(msgs):
            w.add_message(channels[topic], log_time=t, data=data, publish_time=t)
        w.finish()
    return dst


def _json_edit(payload: bytes, fn: Callable[[dict], None]) -> bytes:
    doc = json.loads(payload)
    fn(doc)
    return json.dumps(doc).encode()


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def sim() -> SimulatedFlight:
    return simulate_flight(CFG, SimulationOptions(duration_s=8.0, seed=5, scenario="maneuver"))


@pytest.fixture(scope="module")
def base(sim: SimulatedFlight, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The clean 8-s flight (JSON, zstd, 256-KiB chunks: about ten of them)."""
    path = tmp_path_factory.mktemp("base") / "flight.mcap"
    with FlightWriter(path, metadata=sim.metadata, chunk_size=256 * 1024) as w:
        w.write_segment(sim.series)
    return path


@pytest.fixture(scope="module")
def clean(base: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference reduction of the clean flight."""
    out = tmp_path_factory.mktemp("clean") / "out"
    with _quiet() as err:
        assert _run(base, "--out", out, "--no-plots") == 0, err.getvalue()
    return out


def _assert_same_reduction(out: Path, ref: Path) -> None:
    for name in ("blades.parquet", "tpp.parquet", "health.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(ref / name))
    a, b = _summary(out), _summary(ref)
    for key in ("accelerometers", "faults", "noise", "lasers"):
        assert a[key] == b[key], key


# ======================================================================= row: bad chunk CRC


def test_bad_chunk_crc_mid_file_is_skipped_and_its_span_reported(
        sim: SimulatedFlight, base: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(base.read_bytes())
    with open(base, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    c = chunks[len(chunks) // 2]
    data[c.chunk_start_offset + c.chunk_length - 100] ^= 0x5A  # inside its records
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(data))
    out = tmp_path / "out"
    assert _run(path, "--out", out, "--no-plots") == 0
    err = _err_lines(capsys)
    warn = [ln for ln in err if "warning" in ln and f"chunk at byte {c.chunk_start_offset}" in ln]
    assert len(warn) == 1 and str(path) in warn[0], err
    assert f"t={c.message_start_time} ns to t={c.message_end_time} ns" in warn[0]
    inp = _summary(out)["input"]
    assert inp["truncated"] is False
    assert inp["lost_spans_ns"] == [[c.message_start_time, c.message_end_time]]
    assert isinstance(inp["recovered_until_ns"], int)
    assert any(f"chunk at byte {c.chunk_start_offset}" in p for p in inp["problems"])
    # not silently bridged: each blade's accelerometers report a dropout over the samples
    # that were lost (those the simulator wrote and the read does not have)
    doc = _summary(out)
    fl = read_flight(path)
    for k in range(1, CFG.n_blades + 1):
        topic = f"/blade/{k}/accel"
        lost = np.setdiff1d(sim.series[topic][0], fl.topics[topic].t_ns)
        assert lost.size and c.message_start_time <= lost[0] <= lost[-1] <= c.message_end_time \
            + 50_000_000
        for ch in ("f1", "f2", "l1", "l2"):
            assert any((f["blade"], f["sensor"], f["channel"], f["kind"]) ==
                       (k, "accel", ch, "dropout") and f["start_ns"] < lost[0]
                       and f["end_ns"] > lost[-1] for f in doc["faults"]), (k, ch)


# ======================================================================= row: not a flight log


@pytest.mark.parametrize("kind", ["wrong-magic", "random", "directory", "missing",
                                  "unreadable"])
def test_not_a_flight_log_exits_2_naming_the_path(kind: str, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "flight.mcap"
    why = {"wrong-magic": "not an MCAP file", "random": "not an MCAP file",
           "directory": "is a directory", "missing": "no such file",
           "unreadable": "cannot open"}[kind]
    if kind == "wrong-magic":
        path.write_bytes(b"\x89MCAP1\r\n" + bytes(500))
    elif kind == "random":
        path.write_bytes(np.random.default_rng(3).bytes(5000))
    elif kind == "directory":
        path.mkdir()
    elif kind == "unreadable":
        path.write_bytes(MAGIC + bytes(100))
        if os.geteuid() == 0:  # root reads anything: refuse the open instead
            real = io.FileIO

            def file_io(p: object, mode: str = "r", *a: object) -> io.FileIO:
                if Path(os.fsdecode(p)) == path:  # type: ignore[arg-type]
                    raise PermissionError(errno.EACCES, "Permission denied", str(p))
                return real(p, mode, *a)  # type: ignore[arg-type]

            monkeypatch.setattr(reader_mod, "io", types.SimpleNamespace(
                FileIO=file_io, BufferedReader=io.BufferedReader))
        else:
            path.chmod(0)
    out = tmp_path / "out"
    assert _run(path, "--out", out) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and ": error: " in err[0], err
    assert str(path) in err[0] and why in err[0], err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


# ======================================================================= row: ICD topic broken


@pytest.mark.parametrize("case", ["wrong-schema", "missing-field"])
def test_icd_topic_breaking_its_schema_exits_2_naming_topic_and_field(
        case: str, base: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.mcap"
    if case == "wrong-schema":
        _rewrite(base, path, schema_names={"/blade/2/accel": "rascal.LaserBlock"})
        want = ["'/blade/2/accel'", "rascal.LaserBlock", "rascal.AccelBlock"]
    else:
        def edit(msgs: list) -> list:
            out, done = [], False
            for topic, t, data in msgs:
                if topic == "/blade/3/laser" and not done:
                    data = _json_edit(data, lambda d: d.pop("d2"))
                    done = True
                out.append((topic, t, data))
            return out

        _rewrite(base, path, edit=edit)
        want = ["'/blade/3/laser'", "'d2'"]
    out = tmp_path / "out"
    assert _run(path, "--out", out, "--no-plots") == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and str(path) in err[0], err
    assert all(w in err[0] for w in want), err[0]
    assert not out.exists()


def test_isolated_malformed_block_is_skipped_and_counted(
        base: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Arrays of different lengths in one block: that block is skipped (a dropout on its
    channels), counted in ``input.problems``; the run succeeds."""
    hit: list[int] = []

    def edit(msgs: list) -> list:
        out = []
        for i, (topic, t, data) in enumerate(msgs):
            if topic == "/blade/2/accel" and not hit and i > len(msgs) // 2:
                data = _json_edit(data, lambda d: d["f2"].pop())
                hit.append(t)
            out.append((topic, t, data))
        return out

    path = _rewrite(base, tmp_path / "bad.mcap", edit=edit)
    out = tmp_path / "out"
    assert _run(path, "--out", out, "--no-plots") == 0
    doc = _summary(out)
    assert "topic /blade/2/accel: 1 malformed blocks skipped" in doc["input"]["problems"]
    t0 = hit[0]
    assert any(f["blade"] == 2 and f["sensor"] == "accel" and f["kind"] == "dropout"
               and f["start_ns"] < t0 < f["end_ns"] for f in doc["faults"])
    assert any("malformed" in ln for ln in _err_lines(capsys))


# ======================================================================= row: time order


def _azimuth_file(tmp_path: Path, blocks: list[tuple[int, list[int], list[float]]]) -> Path:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("rascal.AzimuthBlock", "jsonschema", b"{}")
    ch = w.register_channel("/rotor/azimuth", "json", sid)
    for t0, dt, psi in blocks:
        w.add_message(ch, log_time=t0, data=json.dumps(
            {"t0_ns": t0, "dt_ns": dt, "psi": psi}).encode(), publish_time=t0)
    w.finish()
    path = tmp_path / "order.mcap"
    path.write_bytes(buf.getvalue())
    return path


def test_out_of_order_duplicate_and_overlapping_blocks_follow_the_rule(tmp_path: Path) -> None:
    """docs/reliability.md "Time order": blocks are put in t0_ns order (whole), exact
    copies dropped, samples that do not come after the ones before dropped, the earlier
    block kept; each with one problem line giving its count and first position."""
    blocks = [
        (100, [0, 1, 2], [1.0, 1.1, 1.2]),  # block 0
        (300, [0, 1], [3.0, 3.1]),  # 1
        (200, [0, 1], [2.0, 2.1]),  # 2: out of order
        (100, [0, 1, 2], [1.0, 1.1, 1.2]),  # 3: a copy of block 0 (and out of order)
        (300, [0, 5], [9.0, 9.5]),  # 4: same t0 as block 1, other content: overlaps at 300
        (400, [0, 1, 2], [4.0, 4.1, 4.2]),  # 5
        (401, [0, 10], [7.0, 7.1]),  # 6: overlaps block 5 at 401
    ]
    fl = read_flight(_azimuth_file(tmp_path, blocks))
    td = fl.topics["/rotor/azimuth"]
    np.testing.assert_array_equal(td.t_ns, [100, 101, 102, 200, 201, 300, 301, 305, 400, 401,
                                            402, 411])
    np.testing.assert_array_equal(td.fields["psi"], [1.0, 1.1, 1.2, 2.0, 2.1, 3.0, 3.1, 9.5,
                                                     4.0, 4.1, 4.2, 7.1])
    assert np.all(np.diff(td.t_ns) > 0)
    np.testing.assert_array_equal(td.block_t0_ns, [100, 200, 300, 300, 400, 401])
    np.testing.assert_array_equal(td.block_start, [0, 3, 5, 7, 8, 11])
    assert (td.n_out_of_order_blocks, td.n_duplicate_blocks, td.n_overlap_samples) == (2, 1, 2)
    assert td.n_messages == 7 and td.n_bad_blocks == 0
    p = "\n".join(fl.problems)
    assert ("2 of 7 blocks were out of time order (first: block 2 in file order, t0_ns=200, "
            "after a block with t0_ns=300)") in p
    assert "1 duplicate blocks dropped" in p and "block 3 in file order, t0_ns=100" in p
    assert "2 samples in 2 blocks" in p and "block 4 in file order, t0_ns=300" in p
    assert "sample t_ns=300 <= 301" in p
    assert len(fl.problems) == 3 and all("\n" not in x for x in fl.problems)
    # an intact, ordered file: none of it
    fl = read_flight(_azimuth_file(tmp_path, [blocks[0], blocks[2], blocks[1], blocks[5]]))
    assert fl.problems == () and fl.topics["/rotor/azimuth"].n_overlap_samples == 0


@pytest.mark.slow
def test_duplicated_and_reordered_blocks_reduce_as_the_clean_flight(
        base: Path, clean: Path, tmp_path: Path) -> None:
    """A recorder that re-sends blocks and writes some late: reported per topic with
    counts and positions, and the reduction is that of the clean flight, bit for bit."""
    def edit(msgs: list) -> list:
        out = list(msgs)
        for i in range(len(msgs) - 1, 0, -97):  # every 97th block twice
            out.insert(i + 1, msgs[i])
        late = [m for m in out[300:400] if m[0] == "/blade/1/laser"][:3]
        for m in late:  # three blocks written much later
            out.remove(m)
        out[-50:-50] = late
        return out

    path = _rewrite(base, tmp_path / "dup.mcap", edit=edit)
    out = tmp_path / "out"
    with _quiet():
        assert _run(path, "--out", out, "--no-plots") == 0
    problems = _summary(out)["input"]["problems"]
    assert any(p.startswith("topic /blade/1/laser: 3 of ") and "out of time order" in p
               and "first: block" in p for p in problems), problems
    assert any("duplicate blocks dropped" in p and "first: block" in p and "t0_ns=" in p
               for p in problems), problems
    _assert_same_reduction(out, clean)


# ======================================================================= row: absurd values


def test_absurd_accelerometer_values_are_invalid_and_clipping_is_saturated() -> None:
    fs, n = 1000.0, 20000
    t = (np.arange(n) * 1e6).astype(np.int64)
    x = 200.0 * np.sin(2 * np.pi * 4.3 * np.arange(n) / fs) + np.random.default_rng(1).normal(
        0, 0.5, n)
    x[3000:3040] = 500.0  # clipped at the range: saturated
    for i, v in ((8000, 1e300), (9000, -np.inf), (10000, 2e3), (11000, -1e6), (12000, np.nan)):
        x[i] = v
    h = faults.channel_health(1, "accel", "f1", t, x, 1e6, range_abs=500.0)
    inv = [(f.start_ns, f.end_ns) for f in h.faults if f.kind == "invalid"]
    assert inv == [(int(t[i]), int(t[i])) for i in (8000, 9000, 10000, 11000, 12000)]
    sat = [f for f in h.faults if f.kind == "saturated"]
    assert len(sat) == 1 and sat[0].start_ns <= t[3000] and sat[0].end_ns >= t[3039]
    assert h.exclude[[8000, 9000, 10000, 11000, 12000]].all() and h.exclude[3000:3040].all()
    assert not faults.absurd(np.array([500.0, -999.0, 1000.0]), 500.0).any()
    assert faults.absurd(np.array([1000.1, np.inf, np.nan]), 500.0).all()


@pytest.mark.slow
def test_absurd_values_are_counted_and_excluded_end_to_end(
        sim: SimulatedFlight, clean: Path, tmp_path: Path) -> None:
    series = {t: (tt, {f: v.copy() for f, v in fields.items()})
              for t, (tt, fields) in sim.series.items()}
    injected = []  # (blade, sensor, channel, t_ns)
    n = series["/blade/1/accel"][0].size
    for topic, ch, i, v in (("/blade/1/accel", "f1", n // 3, 1e300),
                            ("/blade/1/accel", "l2", n // 2, -np.inf),
                            ("/blade/2/accel", "f2", n // 2 + 7, 1e6),  # 2000 x the range
                            ("/blade/3/accel", "l1", 2 * n // 3, -1e300),
                            ("/blade/4/laser", "d2", n // 5, 1e300)):
        tt, fields = series[topic]
        fields[ch][i] = v
        k = int(topic.split("/")[2])
        injected.append((k, topic.rsplit("/", 1)[1], ch, int(tt[i])))
    path = tmp_path / "absurd.mcap"
    with FlightWriter(path, metadata=sim.metadata, chunk_size=256 * 1024) as w:
        w.write_segment(series)
    # the reader makes the absurd ones NaN and counts them per field
    fl = read_flight(path)
    assert fl.topics["/blade/1/accel"].n_nonfinite == {"f1": 1, "f2": 0, "l1": 0, "l2": 1}
    assert fl.topics["/blade/2/accel"].n_nonfinite["f2"] == 0  # 1e6 is a number: faults.py
    out = tmp_path / "out"
    with _quiet():
        assert _run(path, "--out", out, "--no-plots") == 0
    doc = _summary(out)
    for k, sensor, ch, t in injected:
        hits = [f for f in doc["faults"] if (f["blade"], f["sensor"], f["channel"]) ==
                (k, sensor, ch) and f["start_ns"] <= t <= f["end_ns"]]
        assert [f["kind"] for f in hits] == ["invalid"], (k, ch, hits)
    assert not any(f["kind"] == "saturated" for f in doc["faults"])
    assert doc["lasers"]["4"]["laser_invalid"] >= 1
    # excluded, not used: the estimates stay those of the clean flight, to a hair
    b, ref = pd.read_parquet(out / "blades.parquet"), pd.read_parquet(clean / "blades.parquet")
    for k in range(1, CFG.n_blades + 1):
        for c in ("beta", "zeta", "theta"):
            col = f"{c}_{k}"
            assert np.isfinite(b[col]).sum() == np.isfinite(ref[col]).sum(), col
            d = (b[col] - ref[col]).abs().max() * 180 / np.pi
            assert d < 0.01, (col, d)


# ======================================================================= row: configuration


@pytest.mark.parametrize(("which", "edit", "message"), [
    ("config", ("[lasers]", "[lasers]\ncolour = 1"), "unknown key 'lasers.colour'"),
    ("config", ("radius_m = 8.178\n", ""), "missing key 'rotor.radius_m'"),
    ("config", ("blades = 4", "blades = '4'"), "'rotor.blades' must be an integer"),
    ("config", ("r_l2_m = 1.05", "r_l2_m = 9.0"), "'accelerometers.r_l2_m' = 9.0 m must lie"),
    ("config", ("laser_min_m = 0.03", "laser_min_m = nan"), "'lasers.laser_min_m' must be"),
    ("config", ("blades = 4", "blades = 400"), "'rotor.blades' = 400 is not a rotor"),
    ("config", ("[lasers]", "[blade.2]\n\n[lasers]"), "missing key 'blade.2.accelerometers'"),
    ("calibration", ("format = 1", "format = 7"), "unknown calibration format 7"),
    ("calibration", ("coefficients = [", "coefficients = [nan, "), "'blade.1.beta.coefficients'"),
    ("calibration", ("mean_m = [", "mean_m = [0.1, "), "'blade.1.mean_m' has the wrong shape"),
    ("calibration", ("angle_max_rad = 0.2", "angle_max_rad = nan"), "angle_max_rad' must be"),
    ("calibration", ("order = 4", "order = 4.0"), "'blade.1.beta.order' must be an integer"),
])
def test_bad_configuration_or_calibration_exits_2_naming_the_key(
        which: str, edit: tuple[str, str], message: str, base: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    src = shipped_config_path() if which == "config" else shipped_calibration_path()
    text = src.read_text()
    assert edit[0] in text
    bad = tmp_path / f"bad-{which}.toml"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    out = tmp_path / "out"
    opt = "--config" if which == "config" else "--calibration"
    assert _run(base, opt, bad, "--out", out) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and str(bad) in err[0] and message in err[0], err
    assert not out.exists()


_ODD = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
                 st.lists(st.floats(), max_size=3), st.lists(st.lists(st.integers(), max_size=2),
                                                             max_size=2),
                 st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def _paths(d: object, pre: tuple = ()) -> list[tuple]:
    out = [pre]
    if isinstance(d, dict):
        for k, v in d.items():
            out += _paths(v, (*pre, k))
    elif isinstance(d, list) and len(d) < 8:
        for i, v in enumerate(d):
            out += _paths(v, (*pre, i))
    return out


@functools.cache
def _docs() -> dict[str, dict]:
    import tomllib

    cfg = tomllib.loads(shipped_config_path().read_text())
    cfg["blade"] = {"2": {"accelerometers": {"r_f2_m": 1.1}}}
    return {"config": cfg, "calibration": tomllib.loads(shipped_calibration_path().read_text())}


@pytest.mark.slow
@settings(max_examples=_examples(300), deadline=None)
@given(which=st.sampled_from(["config", "calibration"]), data=st.data())
def test_mutated_configuration_and_calibration_raise_only_their_errors(which: str,
                                                                      data: st.DataObject) -> None:
    """Hand-edited files: any key replaced by a value of any type, deleted, or added; the
    parser raises its own error (one line) or accepts the file, never anything else."""
    import copy

    doc = copy.deepcopy(_docs()[which])
    paths = _paths(doc)[1:]
    for _ in range(data.draw(st.integers(1, 3))):
        p = data.draw(st.sampled_from(paths))
        parent = doc
        with contextlib.suppress(KeyError, IndexError, TypeError):
            for k in p[:-1]:
                parent = parent[k]
            op = data.draw(st.sampled_from(["set", "delete", "add"]))
            if op == "set":
                parent[p[-1]] = data.draw(_ODD)
            elif op == "delete":
                del parent[p[-1]]
            elif isinstance(parent, dict):
                parent[data.draw(st.text(min_size=1, max_size=3))] = data.draw(_ODD)
    parse, error = (parse_config, ConfigError) if which == "config" else (parse_calibration,
                                                                           CalibrationError)
    try:
        parse(doc)
    except error as exc:
        assert "\n" not in str(exc)


# ======================================================================= row: --out exists


def test_overwrite_replaces_the_folder_in_one_step(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``--overwrite`` the old folder stays complete until the new one replaces it in
    one rename (an exchange); a failed commit leaves the old one as it was."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with atomic_output_dir(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
        assert sorted(p.name for p in out.iterdir()) == ["old.txt"]  # untouched meanwhile
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert _siblings(out) == ["out"]
    # the commit fails: the old folder survives whole, nothing else is left
    from rascal_reduce.core import files as outputs

    def refuse(a: Path, b: Path) -> bool:
        raise OSError(errno.EIO, "I/O error", str(b))

    monkeypatch.setattr(outputs, "_exchange", refuse)
    with pytest.raises(outputs.OutputWriteError, match=rf"{out}: cannot write"):
        with atomic_output_dir(out, overwrite=True) as tmp:
            (tmp / "newer.txt").write_text("newer")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert _siblings(out) == ["out"]
    # no atomic exchange on this system: two renames, and the old folder is put back if
    # the second one fails
    monkeypatch.setattr(outputs, "_exchange", lambda a, b: False)
    real = os.replace
    calls = []

    def replace(a: object, b: object) -> None:
        calls.append((Path(a).name, Path(b).name))  # type: ignore[arg-type]
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(b))
        real(a, b)  # type: ignore[arg-type]

    monkeypatch.setattr(outputs.os, "replace", replace)
    with pytest.raises(outputs.OutputWriteError, match="No space left"):
        with atomic_output_dir(out, overwrite=True) as tmp:
            (tmp / "newest.txt").write_text("newest")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert _siblings(out) == ["out"]


# ======================================================================= row: unwritable out


@pytest.mark.parametrize("where", ["parquet", "summary", "commit", "mkdtemp", "parent"])
def test_unwritable_out_or_full_disk_exits_1_and_leaves_nothing(
        where: str, base: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Tests run as root here, so the write path is made to fail (ENOSPC, EACCES, EROFS)
    where it would on a full disk or a read-only folder."""
    from rascal_reduce.core import files as outputs
    from rascal_reduce.products import tables as products

    out = tmp_path / "deep" / "red" / "out"
    if where == "parquet":  # the disk fills up after the first row groups
        real_writer = products.pq.ParquetWriter

        class Full(real_writer):  # type: ignore[misc, valid-type]
            n = 0

            def write_table(self, *a: object, **kw: object) -> None:
                Full.n += 1
                if Full.n > 2:
                    raise OSError(errno.ENOSPC, "No space left on device")
                super().write_table(*a, **kw)

        monkeypatch.setattr(products.pq, "ParquetWriter", Full)
    elif where == "summary":
        real_write = Path.write_bytes

        def write_bytes(self: Path, data: bytes) -> int:
            if self.name == "summary.json":
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
            return real_write(self, data)

        monkeypatch.setattr(Path, "write_bytes", write_bytes)
    elif where == "commit":
        def replace(a: object, b: object) -> None:
            raise OSError(errno.EROFS, "Read-only file system", str(b))

        monkeypatch.setattr(outputs.os, "replace", replace)
    elif where == "mkdtemp":
        def mkdtemp(*a: object, **kw: object) -> str:
            raise PermissionError(errno.EACCES, "Permission denied", str(out.parent))

        monkeypatch.setattr(outputs.tempfile, "mkdtemp", mkdtemp)
    else:  # a parent of --out is a file
        (tmp_path / "deep").write_text("not a folder")
    assert _run(base, "--out", out, "--no-plots") == 1
    err = [ln for ln in _err_lines(capsys) if ": error: " in ln]
    assert len(err) == 1, err
    assert str(out) in err[0] and "nothing was written" in err[0], err
    assert not out.exists()
    if where == "parent":
        assert sorted(p.name for p in tmp_path.iterdir()) == ["deep"]
    else:  # neither partial files, nor temporary folders, nor the parents it made
        assert list(tmp_path.iterdir()) == []


def test_unwritable_calibration_output_exits_1(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from rascal_reduce.core import files as outputs
    from rascal_reduce.sim.hangar import write_hangar_csv

    write_hangar_csv(simulate_flight(CFG, SimulationOptions(duration_s=5.0, seed=1)).hangar,
                     tmp_path / "hangar.csv")
    (tmp_path / "cal").mkdir()
    real_fsync = outputs.os.fsync

    def fsync(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "fsync", fsync)
    target = tmp_path / "cal" / "cal.toml"
    assert main(["calibrate", "fit", str(tmp_path / "hangar.csv"), "--out", str(target),
                 "--order", "2"]) == 1
    monkeypatch.setattr(outputs.os, "fsync", real_fsync)
    err = [ln for ln in _err_lines(capsys) if ": error: " in ln]
    assert len(err) == 1 and str(target) in err[0] and "No space left" in err[0], err
    assert list((tmp_path / "cal").iterdir()) == []


# ======================================================================= row: memory


@pytest.mark.slow
def test_memory_is_the_decoded_flight_plus_a_bounded_working_set(
        tmp_path: Path, traced_reduction) -> None:
    """What a long flight costs (docs/reliability.md, "Long flights"): the read holds the
    decoded arrays (plus their reserve while reading), and the reduction's memory above
    them is a bounded chunk working set plus per-sample state that grows a little slower
    than the decoded arrays (measured: 0.87 times their growth from 40 to 80 s). Keeping
    the output tables in memory instead of writing them chunk by chunk would add 1.6
    times more. Measured with tracemalloc, which sees numpy's buffers."""
    res = {}
    for seconds in (40.0, 80.0):
        decoded, _, read_peak, work_peak = traced_reduction(tmp_path, seconds, spill=False)
        assert read_peak < 2.5 * decoded + 8 * 2**20, (seconds, read_peak, decoded)
        res[seconds] = (decoded, work_peak)
    (d1, w1), (d2, w2) = res[40.0], res[80.0]
    assert w2 - w1 < 1.5 * (d2 - d1), res


# ======================================================================= row: Ctrl-C, SIGTERM


def _children(pid: int) -> list[int]:
    """The process tree under ``pid`` (from /proc: no psutil)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return out
    for t in tasks:
        try:
            kids = Path(f"/proc/{pid}/task/{t}/children").read_text().split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        for c in map(int, kids):
            out += [c, *_children(c)]
    return out


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            continue
        if state != "Z":
            alive.add(p)
    return alive


def _wait_gone(pids: set[int], timeout: float = 5.0) -> set[int]:
    end = time.monotonic() + timeout
    while _alive(pids) and time.monotonic() < end:
        time.sleep(0.05)
    left = _alive(pids)
    for p in left:  # do not leave them to the next test
        with contextlib.suppress(ProcessLookupError):
            os.kill(p, signal.SIGKILL)
    return left


@pytest.fixture(scope="module")
def long_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60-s flight: its run takes a few seconds, long enough to interrupt."""
    s = simulate_flight(CFG, SimulationOptions(duration_s=60.0, seed=8, scenario="maneuver"))
    path = tmp_path_factory.mktemp("long") / "flight.mcap"
    with FlightWriter(path, metadata=s.metadata) as w:
        w.write_segment(s.series)
    return path


def _as_a_terminal_job() -> None:
    """SIGINT as a terminal's foreground job has it: a suite started in the background of
    a non-interactive shell passes SIGINT down ignored (POSIX), and Python keeps it so."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_run(flight: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen([PY, "-m", "rascal_reduce", "run", str(flight), "--out", str(out),
                             "--no-plots", "--workers", "2", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_as_a_terminal_job)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "phase"), [("SIGINT", "read"), ("SIGINT", "reduce"),
                                            ("SIGTERM", "read"), ("SIGTERM", "reduce")])
def test_interrupt_exits_promptly_leaving_nothing(sig: str, phase: str, long_flight: Path,
                                                  tmp_path: Path) -> None:
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) or SIGTERM (to
    the process, as ``kill`` sends it), while the flight is read (its worker processes
    decode) or while it is reduced (the output folder is being written)."""
    out = tmp_path / "out"
    proc = _start_run(long_flight, out)
    seen: set[int] = set()
    end = time.monotonic() + 30
    while time.monotonic() < end and proc.poll() is None:
        seen |= set(_children(proc.pid))
        writing = any(".tmp-" in p.name for p in tmp_path.iterdir())
        if (phase == "read" and seen) or (phase == "reduce" and writing):
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    if phase == "reduce":
        time.sleep(0.3)
        seen |= set(_children(proc.pid))
    t = time.monotonic()
    if sig == "SIGINT":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    took = time.monotonic() - t
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert took < 5.0, (took, lines)
    assert not out.exists(), lines
    assert list(tmp_path.iterdir()) == [], lines  # no .out.tmp-* either
    assert not _wait_gone(seen), "worker processes left behind"
    assert len(lines) == 1, lines
    # 130; under ``python -m`` CPython may end an interrupted run by re-raising SIGINT
    # on itself (a shell reports that as 130 as well)
    assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, lines)
    assert lines == ["rascal-reduce: interrupted; no partial outputs were left"], lines


# ======================================================================= the kill test


def _assert_complete(out: Path) -> None:
    """A complete output folder (docs/outputs.md): every file, each readable."""
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(OUTPUT_FILES), names
    doc = _summary(out)
    assert sorted(doc["outputs"]) == sorted(OUTPUT_FILES)
    n = None
    for name in ("blades.parquet", "tpp.parquet", "health.parquet"):
        t = pq.read_table(out / name)
        assert n is None or t.num_rows == n
        n = t.num_rows
    for name in ("evidence.parquet", "consistency.parquet"):
        pq.read_table(out / name)
    assert n and n >= (doc["input"]["end_ns"] - doc["input"]["start_ns"]) * 1e-9 * 999


@pytest.mark.slow
def test_sigkill_at_random_points_leaves_nothing_or_a_complete_folder(
        long_flight: Path, tmp_path: Path) -> None:
    """SIGKILL to the process at seeded random moments of its run (with ``--overwrite``,
    so the earlier, complete folder is being replaced): the folder is absent or complete,
    no worker process survives its parent, and the next run clears what the killed ones
    left behind."""
    out = tmp_path / "out"
    t = time.monotonic()
    proc = _start_run(long_flight, out)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    full_s = time.monotonic() - t
    _assert_complete(out)
    shutil.rmtree(out)
    rng = random.Random(20250101)
    for i in range(5):
        delay = rng.uniform(0.1, full_s)
        proc = _start_run(long_flight, out, "--overwrite")
        seen: set[int] = set()
        end = time.monotonic() + delay
        while time.monotonic() < end and proc.poll() is None:
            seen |= set(_children(proc.pid))
            time.sleep(0.01)
        proc.kill()
        proc.communicate()
        assert not _wait_gone(seen), (i, delay, "worker processes outlived their parent")
        if out.exists():
            _assert_complete(out)
    proc = _start_run(long_flight, out, "--overwrite")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    _assert_complete(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # stale siblings cleared


# ======================================================================= fuzzing the reader


#: the fuzzer's seeds: (encoding, compression, chunked)
SEEDS = {"json-zstd": ("json", "zstd", True), "protobuf-lz4": ("protobuf", "lz4", True),
         "protobuf-zstd": ("protobuf", "zstd", True), "json-unchunked": ("json", "none", False)}


@functools.cache
def _fuzz_seeds() -> dict[str, bytes]:
    """Real ICD flights, 5 s: both encodings, chunked (zstd, lz4, 64-KiB chunks) and one
    unchunked."""
    s = simulate_flight(CFG, SimulationOptions(duration_s=5.0, seed=11, scenario="maneuver"))
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for name, (enc, comp, chunked) in SEEDS.items():
            path = Path(d) / "f.mcap"
            with FlightWriter(path, encoding=enc, compression=comp, chunked=chunked,
                              chunk_size=64 * 1024, metadata=s.metadata) as w:
                w.write_segment(s.series)
            out[name] = path.read_bytes()
    return out


def _records(data: bytes | bytearray) -> list[tuple[int, int, int]]:
    """The top-level records (opcode, offset, end), as far as the framing holds (an
    independent walker, not the reader's)."""
    out = []
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + n
        if end > len(data):
            break
        out.append((op, pos, end))
        pos = end
    return out


def _reseal(data: bytearray, off: int, end: int, mutate: Callable[[bytearray], None]) -> None:
    """Mutate a chunk's decompressed records, then compress and frame them again with the
    right sizes and CRC: damage the CRC cannot catch."""
    body = bytes(data[off + 9:end])
    t0, t1, size, _, n = struct.unpack_from("<QQQII", body, 0)
    comp = body[32:32 + n]
    (m,) = struct.unpack_from("<Q", body, 32 + n)
    recs = body[40 + n:40 + n + m]
    if comp == b"zstd":
        recs = zstandard.ZstdDecompressor().decompress(recs, max_output_size=size)
    elif comp == b"lz4":
        recs = lz4.frame.decompress(recs)
    elif comp:
        return
    inner = bytearray(recs)
    mutate(inner)
    raw = bytes(inner)
    packed = zstandard.compress(raw) if comp == b"zstd" else \
        lz4.frame.compress(raw) if comp == b"lz4" else raw
    new = struct.pack("<QQQII", t0, t1, len(raw), zlib.crc32(raw), n) + comp + \
        struct.pack("<Q", len(packed)) + packed
    data[off:end] = struct.pack("<BQ", 6, len(new)) + new


_U64S = st.sampled_from([0, 1, 2**31, 2**32, 2**40, 2**62, 2**63, 2**64 - 1])
_POS = st.integers(0, 2**31)
_MUTATION = st.one_of(
    st.tuples(st.just("flip"), _POS, st.integers(0, 7)),
    st.tuples(st.just("cut"), _POS),
    st.tuples(st.just("insert"), _POS, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), _POS, st.integers(1, 64)),
    st.tuples(st.just("u64"), _POS, _U64S),
    st.tuples(st.just("header"), _POS, st.integers(0, 4), _U64S),  # a record's fields
    st.tuples(st.just("splice"), _POS, _POS),  # a copy of one record before another
    st.tuples(st.just("swap"), _POS, _POS),  # two records change places
    st.tuples(st.just("deep"), _POS, st.lists(st.tuples(_POS, st.sampled_from(
        ["flip", "delete", "insert", "u64"]), _U64S), min_size=1, max_size=3)),
)


def _mutate(data: bytes, mutations: list[tuple]) -> bytes:
    buf = bytearray(data)
    for m in mutations:
        if not buf:
            break
        kind, pos = m[0], m[1] % len(buf)
        recs = _records(buf)
        if kind == "flip":
            buf[pos] ^= 1 << m[2]
        elif kind == "cut":
            del buf[pos:]
        elif kind == "insert":
            buf[pos:pos] = m[2]
        elif kind == "delete":
            del buf[pos:pos + m[2]]
        elif kind == "u64":
            buf[pos:pos + 8] = struct.pack("<Q", m[2])[:len(buf) - pos]
        elif recs and kind == "header":
            _, off, end = recs[pos % len(recs)]
            at = off + 1 + (0 if m[2] == 0 else 8 + 8 * (m[2] - 1))  # length, then fields
            if at + 8 <= end:
                buf[at:at + 8] = struct.pack("<Q", m[3])
        elif recs and kind in ("splice", "swap"):
            _, a, a_end = recs[pos % len(recs)]
            _, b, b_end = recs[m[2] % len(recs)]
            ra, rb = bytes(buf[a:a_end]), bytes(buf[b:b_end])
            if kind == "splice":
                buf[b:b] = ra
            elif a < b:
                buf[a:b_end] = rb + buf[a_end:b] + ra
            elif b < a:
                buf[b:a_end] = ra + buf[b_end:a] + rb
        elif kind == "deep":
            chunks = [r for r in recs if r[0] == 0x06]
            if chunks:
                _, off, end = chunks[pos % len(chunks)]

                def inner(r: bytearray, edits: list = m[2]) -> None:
                    for p, how, v in edits:
                        if not r:
                            return
                        p %= len(r)
                        if how == "flip":
                            r[p] ^= 0xFF
                        elif how == "delete":
                            del r[p:p + 1 + v % 16]
                        elif how == "insert":
                            r[p:p] = struct.pack("<Q", v)[: 1 + v % 8]
                        else:
                            r[p:p + 8] = struct.pack("<Q", v)[:len(r) - p]

                with contextlib.suppress(Exception):  # a chunk the mutations broke earlier
                    _reseal(buf, off, end, inner)
    return bytes(buf)


class _Hang(Exception):
    pass


def _on_alarm(signum: int, frame: object) -> None:
    raise _Hang


def _check_read(path: Path, timeout_s: int = 20) -> Flight | RascalError:
    """``read_flight`` returns a sound Flight or raises one of the project's errors (one
    line, naming the file); anything else, or a hang, fails."""
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.alarm(timeout_s)
    try:
        fl = read_flight(path, workers=1)
    except RascalError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), str(exc)
        return exc
    except _Hang:
        raise AssertionError(f"read_flight did not return within {timeout_s} s") from None
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    ends = []
    for name, td in fl.topics.items():
        n = td.t_ns.size
        assert td.t_ns.dtype == np.int64 and bool(np.all(np.diff(td.t_ns) > 0)), name
        for v in td.fields.values():
            assert v.dtype == np.float64 and v.size == n
            assert not bool(np.any(np.abs(v) > reader_mod.ABSURD_ABS_VALUE)), name
        assert td.block_start.size == td.block_t0_ns.size <= td.n_messages, name
        assert bool(np.all(np.diff(td.block_start) >= 0)), name
        assert td.block_start.size == 0 or 0 <= td.block_start[-1] <= n, name
        if n:
            ends.append(int(td.t_ns[-1]))
    assert fl.recovered_until_ns is None or fl.recovered_until_ns == max(ends)
    assert all("\n" not in p for p in fl.problems)
    return fl


def _shrink(data: bytes, fails: Callable[[bytes], bool]) -> bytes:
    """The shortest prefix of ``data`` that still fails (bisection, for the corpus)."""
    lo, hi = 0, len(data)
    while hi - lo > 64:
        mid = (lo + hi) // 2
        if fails(data[:mid]):
            hi = mid
        else:
            lo = mid
    return data[:hi]


@pytest.fixture(scope="module")
def fuzz_dir() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="rascal-fuzz-"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.slow
@settings(max_examples=_examples(250), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(seed=st.sampled_from(sorted(SEEDS)),
       mutations=st.lists(_MUTATION, min_size=1, max_size=4))
def test_fuzzed_flights_are_recovered_or_refused(fuzz_dir: Path, seed: str,
                                                  mutations: list[tuple]) -> None:
    """Bit flips, cuts, insertions, deletions, absurd lengths and sizes, spliced and
    swapped records, and damage inside chunks re-sealed with a good CRC: the reader
    returns a sound Flight or raises a RascalError. A failing case is saved to
    ``$RASCAL_FUZZ_CORPUS`` (``make fuzz``: ``tests/data/fuzz/``), shortened."""
    data = _mutate(_fuzz_seeds()[seed], mutations)
    path = fuzz_dir / "case.mcap"
    path.write_bytes(data)
    try:
        _check_read(path)
    except BaseException:
        corpus = os.environ.get("RASCAL_FUZZ_CORPUS")
        if corpus:
            def fails(d: bytes) -> bool:
                path.write_bytes(d)
                try:
                    _check_read(path)
                except (AssertionError, Exception):
                    return True
                return False

            small = _shrink(data, fails)
            name = f"found-{hashlib.sha256(small).hexdigest()[:12]}.mcap"
            Path(corpus).mkdir(parents=True, exist_ok=True)
            (Path(corpus) / name).write_bytes(small)
        raise


def _corpus() -> list[Path]:
    return sorted(FUZZ_DIR.glob("*.mcap"))


@pytest.mark.parametrize("case", _corpus(), ids=lambda p: p.name)
def test_fuzz_corpus_replays(case: Path, tmp_path: Path) -> None:
    """Every case the fuzzer (or a hand) found, with its expected outcome from
    ``tests/data/fuzz/index.json``."""
    index = json.loads((FUZZ_DIR / "index.json").read_text())
    want = index[case.name]
    path = tmp_path / case.name
    path.write_bytes(case.read_bytes())
    got = _check_read(path)
    if want["outcome"] == "flight":
        assert isinstance(got, Flight), got
        assert [p for p in want.get("problems", []) if not any(p in q for q in got.problems)
                ] == [], got.problems
    else:
        assert type(got).__name__ == want["outcome"] and want["message"] in str(got), got


def test_fuzz_corpus_index_lists_every_case() -> None:
    index = json.loads((FUZZ_DIR / "index.json").read_text())
    assert sorted(index) == [p.name for p in _corpus()]
    assert all(p.stat().st_size < 64 * 1024 for p in _corpus())  # small files
