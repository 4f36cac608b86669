"""The parallel read (workers > 1) against the serial reader, the reference: identical
results, problem lines, log warnings and errors on every kind of file the other
flight-log tests use; intact chunked files with a summary really decoded in parallel."""

from __future__ import annotations

import io
import logging
import struct
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from test_flightlog_helpers import (
    T0_NS,
    Block,
    assert_flight_matches,
    assert_identical_flights,
    cut_blocks,
    json_block,
    make_series,
    write_bytes,
    write_plain_mcap,
)

from rascal_reduce.core.errors import FlightLogError
from rascal_reduce.core.processes import can_fork
from rascal_reduce.flightlog import FlightWriter, read_flight, reader, start_read
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC, laser_topic

SEED = 40

pytestmark = pytest.mark.skipif(not can_fork(), reason="parallel reads need fork")


@pytest.fixture(autouse=True)
def small_groups(monkeypatch):
    """Groups of a few chunks and tiny worker windows, so that the small test files are
    split into several tasks and batched quite differently from the serial read."""
    monkeypatch.setattr(reader, "_GROUP_BYTES", 20_000)
    monkeypatch.setattr(reader, "_JSON_WORKER_WINDOW_BYTES", 4096)


def _writer_file(tmp_path: Path, encoding: str, compression: str, chunked: bool = True,
                 seconds: float = 1.5) -> Path:
    rng = np.random.default_rng(SEED)
    series = make_series(rng, seconds, nan_fraction=0.03, drop_fraction=0.05)
    series[AZIMUTH_TOPIC][1]["psi"][::97] = 3e15  # absurd values: NaN and counted
    path = tmp_path / f"w-{encoding}-{compression}-{chunked}.mcap"
    with FlightWriter(path, encoding=encoding, compression=compression, chunk_size=8192,
                      chunked=chunked, metadata={"flight_id": "P"}) as w:
        w.write_segment(series)
    return path


def _plain_file(tmp_path: Path, encoding: str, **layout) -> Path:
    rng = np.random.default_rng(SEED + 1)
    series = make_series(rng, 1.0, nan_fraction=0.03, drop_fraction=0.05)
    data = write_plain_mcap(cut_blocks(series, rng), encoding=encoding,
                            metadata={"flight_id": "P1"},
                            extra_topics=["/camera/front"], **layout)
    return write_bytes(tmp_path, data, f"plain-{encoding}.mcap")


def _chunk_indexes(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def _damaged(tmp_path: Path, compression: str, which: str) -> Path:
    path = _writer_file(tmp_path, "protobuf", compression)
    chunks = _chunk_indexes(path)
    c = chunks[len(chunks) // 2] if which == "middle" else chunks[0]
    data = bytearray(path.read_bytes())
    for off in (c.chunk_start_offset + c.chunk_length - 50, c.chunk_start_offset + 200):
        data[off] ^= 0x5A
    return write_bytes(tmp_path, bytes(data), "damaged.mcap")


def _cut(tmp_path: Path, encoding: str, where: float) -> Path:
    data = _writer_file(tmp_path, encoding, "zstd").read_bytes()
    return write_bytes(tmp_path, data[: int(len(data) * where)], "cut.mcap")


def _cut_in_summary(tmp_path: Path) -> Path:
    data = _writer_file(tmp_path, "json", "zstd").read_bytes()
    data_end = data.rfind(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00")  # DataEnd record
    return write_bytes(tmp_path, data[: data_end + 30], "cut.mcap")


def _bomb(tmp_path: Path) -> Path:
    """A chunk declaring 1 TiB spliced in after the header (a file with a summary)."""
    data = _writer_file(tmp_path, "json", "zstd").read_bytes()
    body = struct.pack("<QQQI", T0_NS, T0_NS + 1, 2**40, 0) + struct.pack("<I", 4) + b"zstd"
    body += struct.pack("<Q", 16) + b"\0" * 16
    (hlen,) = struct.unpack_from("<Q", data, 9)
    at = 8 + 9 + hlen
    return write_bytes(tmp_path, data[:at] + struct.pack("<BQ", 6, len(body)) + body + data[at:])


def _shuffled(tmp_path: Path, encoding: str) -> Path:
    """Blocks out of t0 order across chunks: sorted by the reader, with a problem line."""
    rng = np.random.default_rng(SEED + 2)
    blocks = cut_blocks(make_series(rng, 1.0), rng)
    k = len(blocks) // 3
    blocks = blocks[k : 2 * k] + blocks[:k] + blocks[2 * k :]
    return write_bytes(tmp_path, write_plain_mcap(blocks, encoding=encoding), "shuffled.mcap")


def _one_topic(tmp_path: Path, payloads: list[bytes], *, channels: int = 1) -> Path:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2048)
    w.start()
    sid = w.register_schema("rascal.AzimuthBlock", "jsonschema", b"{}")
    chs = [w.register_channel(AZIMUTH_TOPIC, "json", sid) for _ in range(channels)]
    for i, p in enumerate(payloads):
        w.add_message(chs[i % channels], log_time=T0_NS + i, data=p, publish_time=T0_NS + i)
    w.finish()
    return write_bytes(tmp_path, buf.getvalue(), "one.mcap")


def _good_payloads(n: int) -> list[bytes]:
    return [b'{"t0_ns": %d, "dt_ns": [0, 1, 2], "psi": [1.0, null, %d.5]}' % (T0_NS + 10 * i, i)
            for i in range(n)]


def _malformed_late(tmp_path: Path) -> Path:
    """Malformed blocks (lengths differ, negative dt, not JSON) in a late chunk."""
    payloads = _good_payloads(400)
    payloads[350] = b'{"t0_ns": 5, "dt_ns": [0, 1], "psi": [1.0]}'
    payloads[360] = b'{"t0_ns": 6, "dt_ns": [0, -1], "psi": [1.0, 2.0]}'
    payloads[370] = b"not json"
    return _one_topic(tmp_path, payloads)


def _missing_field_late(tmp_path: Path) -> Path:
    payloads = _good_payloads(400)
    payloads[390] = b'{"t0_ns": 5, "dt_ns": [0]}'
    return _one_topic(tmp_path, payloads)


#: name -> (builder, whether the workers decode it)
CASES: dict[str, tuple[Callable[[Path], Path], bool]] = {
    **{
        f"writer-{enc}-{comp}": (lambda t, e=enc, c=comp: _writer_file(t, e, c), True)
        for enc in ("json", "protobuf")
        for comp in ("zstd", "lz4", "none")
    },
    **{
        f"writer-{enc}-unchunked": (lambda t, e=enc: _writer_file(t, e, "none", False), False)
        for enc in ("json", "protobuf")
    },
    **{
        f"plain-{enc}-{name}": (lambda t, e=enc, lay=layout: _plain_file(t, e, **lay), par)
        for enc in ("json", "protobuf")
        for name, layout, par in [
            ("zstd", dict(compression="zstd"), True),
            ("lz4-nosummary", dict(compression="lz4", summary=False), False),
            ("uncompressed", dict(compression="none"), True),
            ("unpacked", dict(compression="zstd", packed=False), True),
            ("unchunked", dict(compression="none", chunked=False), False),
            ("unchunked-nosummary", dict(compression="none", chunked=False, summary=False),
             False),
        ]
        if not (name == "unpacked" and enc == "json")
    },
    **{
        f"damaged-{comp}-{which}": (lambda t, c=comp, w=which: _damaged(t, c, w), False)
        for comp in ("none", "zstd", "lz4")
        for which in ("first", "middle")
    },
    **{
        f"cut-{enc}-{where}": (lambda t, e=enc, w=where: _cut(t, e, w), False)
        for enc in ("json", "protobuf")
        for where in (0.3, 0.77)
    },
    "cut-in-summary": (_cut_in_summary, False),
    "chunk-bomb": (_bomb, False),
    "shuffled-json": (lambda t: _shuffled(t, "json"), True),
    "shuffled-protobuf": (lambda t: _shuffled(t, "protobuf"), True),
    "two-channels": (lambda t: _one_topic(t, _good_payloads(300), channels=2), False),
    "malformed-late": (_malformed_late, False),
}


def _read(path: Path, workers: int, caplog, **kw):
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="rascal_reduce.flightlog.reader"):
        handle = start_read(path, workers=workers, **kw)
        flight = handle.result()
    return flight, handle.parallel, [r.getMessage() for r in caplog.records]


@pytest.fixture()
def threads_before() -> set[threading.Thread]:
    """The threads alive before the test (others' tests may leave some, e.g. Dask's)."""
    return set(threading.enumerate())


def _left(before: set[threading.Thread]) -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t not in before and t.is_alive()}


@pytest.mark.parametrize("name", sorted(CASES))
def test_parallel_read_is_identical_to_serial(tmp_path, caplog, name, threads_before):
    build, parallel = CASES[name]
    path = build(tmp_path)
    want, was_parallel, want_log = _read(path, 1, caplog)
    assert not was_parallel
    got, was_parallel, got_log = _read(path, 2, caplog)
    assert was_parallel == parallel
    assert_identical_flights(got, want)
    assert got_log == want_log  # the same warnings, once each
    assert not _left(threads_before)  # the read's threads are gone


def test_parallel_read_round_trips(tmp_path):
    rng = np.random.default_rng(SEED + 3)
    series = make_series(rng, 2.0, nan_fraction=0.05)
    path = tmp_path / "f.mcap"
    with FlightWriter(path, chunk_size=4096) as w:
        w.write_segment(series)
    with start_read(path, workers=3) as handle:
        fl = handle.result()
    assert handle.parallel
    assert_flight_matches(fl, series)


@pytest.mark.parametrize(
    "make, kw, match",
    [
        (_missing_field_late, {}, r"'/rotor/azimuth'.*no field 'psi'"),
        (lambda t: _writer_file(t, "json", "zstd"), {"max_chunk_bytes": 1000},
         "chunks refused over max_chunk_bytes=1000"),
    ],
    ids=["json-missing-field", "all-chunks-refused"],
)
def test_parallel_read_raises_like_serial(tmp_path, make, kw, match):
    path = make(tmp_path)
    with pytest.raises(FlightLogError, match=match) as serial:
        read_flight(path, workers=1, **kw)
    with pytest.raises(FlightLogError) as parallel:
        read_flight(path, workers=2, **kw)
    assert str(parallel.value) == str(serial.value)


def test_wrong_schema_fails_before_any_worker_starts(tmp_path, threads_before):
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2048)
    w.start()
    sid = w.register_schema("rascal.AccelBlock", "jsonschema", b"{}")
    ch = w.register_channel(laser_topic(2), "json", sid)
    one = np.ones(2)
    for i in range(300):
        b = Block(laser_topic(2), T0_NS + i, np.array([0, 1]), {"d1": one, "d2": one, "d3": one})
        w.add_message(ch, log_time=T0_NS + i, data=json_block(b), publish_time=T0_NS + i)
    w.finish()
    path = write_bytes(tmp_path, buf.getvalue())
    with pytest.raises(FlightLogError, match=r"'/blade/2/laser'.*rascal\.LaserBlock"):
        start_read(path, workers=2)
    assert not _left(threads_before)


def test_handle_collects_once_and_cancels(tmp_path, threads_before):
    path = _writer_file(tmp_path, "json", "zstd")
    handle = start_read(path, workers=2)
    assert handle.parallel
    handle.cancel()  # the workers are stopped, nothing is kept
    handle.cancel()
    with pytest.raises(RuntimeError, match="already collected"):
        handle.result()
    with start_read(path, workers=2):
        pass  # left without collecting: cancelled on exit
    handle = start_read(path, workers=2)
    handle.result()
    with pytest.raises(RuntimeError, match="already collected"):
        handle.result()
    assert not _left(threads_before)
    # the process can run another parallel stage afterwards
    assert_identical_flights(read_flight(path, workers=2), read_flight(path, workers=1))


def test_small_files_and_one_worker_read_serially(tmp_path, monkeypatch):
    path = _writer_file(tmp_path, "json", "zstd")
    assert not start_read(path, workers=1).parallel
    monkeypatch.setattr(reader, "_GROUP_BYTES", reader._WINDOW_BYTES)  # one group
    handle = start_read(path, workers=2)
    assert not handle.parallel
    handle.result()


def test_groups_too_big_for_the_arena_are_pickled(tmp_path, monkeypatch):
    monkeypatch.setattr(reader, "_MAX_SLOT_BYTES", 0)
    path = _writer_file(tmp_path, "protobuf", "zstd")
    handle = start_read(path, workers=2)
    assert handle.parallel
    assert_identical_flights(handle.result(), read_flight(path, workers=1))
