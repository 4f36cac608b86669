"""read_flight on damaged and hostile files: truncation anywhere, bad chunk CRCs, chunk
bombs, files that are not flight logs at all."""

from __future__ import annotations

import io
import logging
import os
import struct
import tracemalloc
import zlib

import lz4.frame
import numpy as np
import pytest
import zstandard
from mcap.reader import breakup_chunk, make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
from test_flightlog_helpers import (
    T0_NS,
    Series,
    assert_same_values,
    cut_blocks,
    make_series,
    write_bytes,
    write_plain_mcap,
)

from rascal_reduce.core.errors import FlightLogError
from rascal_reduce.flightlog import FlightWriter, read_flight
from rascal_reduce.flightlog.mcapscan import MAGIC
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC

SEED = 20


def _flight_bytes(
    tmp_path, encoding: str, *, chunked: bool = True, compression: str = "zstd"
) -> tuple[bytes, Series]:
    rng = np.random.default_rng(SEED)
    series = make_series(rng, 1.5, nan_fraction=0.02)
    path = tmp_path / f"full-{encoding}-{chunked}-{compression}.mcap"
    with FlightWriter(
        path,
        encoding=encoding,
        compression=compression,
        chunk_size=16 * 1024,
        chunked=chunked,
        metadata={"flight_id": "T"},
    ) as w:
        w.write_segment(series)
    return path.read_bytes(), series


def _chunk_indexes(data: bytes):
    return make_reader(io.BytesIO(data)).get_summary().chunk_indexes


def _assert_prefix(fl, series: Series) -> None:
    """Every topic read is a prefix of what was written; recovered_until_ns is its end."""
    last = []
    for topic, td in fl.topics.items():
        t, fields = series[topic]
        n = td.t_ns.size
        np.testing.assert_array_equal(td.t_ns, t[:n])
        for f, v in fields.items():
            assert_same_values(td.fields[f], v[:n])
        if n:
            last.append(int(td.t_ns[-1]))
    assert fl.recovered_until_ns == max(last)


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
@pytest.mark.parametrize(
    "chunked, compression",
    [(True, "zstd"), (True, "none"), (False, "none")],
    ids=["zstd-chunks", "raw-chunks", "unchunked"],
)
def test_truncated_anywhere_recovers_a_prefix(tmp_path, encoding, chunked, compression, caplog):
    data, series = _flight_bytes(tmp_path, encoding, chunked=chunked, compression=compression)
    rng = np.random.default_rng(SEED + 1)
    size = len(data)
    chunks = _chunk_indexes(data) if chunked else []
    data_end = data.rfind(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00")  # DataEnd record
    cuts = sorted(
        {
            *rng.integers(40, size, 25).tolist(),
            100,
            size // 2,
            data_end,
            data_end + 5,
            size - 1,
            size - 8,
            size - 9,
            size - 20,
        }
    )
    if chunks:  # cut inside a chunk's header and right after a chunk
        c = chunks[len(chunks) // 2]
        cuts += [c.chunk_start_offset + 20, c.chunk_start_offset + c.chunk_length]
    for cut in cuts:
        path = write_bytes(tmp_path, data[:cut], "cut.mcap")
        try:
            with caplog.at_level(logging.WARNING, logger="rascal_reduce.flightlog.reader"):
                caplog.clear()
                fl = read_flight(path)
        except FlightLogError as exc:  # nothing readable before the cut
            assert "no ICD topics" in str(exc) and "truncated" in str(exc)
            assert cut < 2000, cut
            continue
        assert fl.truncated, cut
        assert fl.file_bytes == cut
        _assert_prefix(fl, series)
        assert "file ends at byte" in caplog.text
        # everything in chunks that end before the cut is there
        complete = [
            c.message_end_time for c in chunks if c.chunk_start_offset + c.chunk_length <= cut
        ]
        if complete:
            assert fl.recovered_until_ns >= max(complete)
        if cut >= data_end:  # cut in the summary: nothing lost
            for topic, (t, _) in series.items():
                assert fl.topics[topic].t_ns.size == t.size


def test_cut_inside_uncompressed_chunk_keeps_its_complete_messages(tmp_path):
    data, series = _flight_bytes(tmp_path, "protobuf", compression="none")
    chunks = _chunk_indexes(data)
    c = chunks[len(chunks) // 2]
    fl = read_flight(write_bytes(tmp_path, data[: c.chunk_start_offset + c.chunk_length // 2]))
    assert fl.truncated
    _assert_prefix(fl, series)
    # blocks from the first half of the cut chunk were recovered, none of the second half
    before = sum(len(_messages_of_chunk(data, k)) for k in range(len(chunks) // 2))
    in_cut = len(_messages_of_chunk(data, len(chunks) // 2))
    n_read = sum(td.n_messages for td in fl.topics.values())
    assert before < n_read < before + in_cut


@pytest.mark.parametrize("cut", [0, 1, 5, 8, 12])
def test_cut_before_any_data_is_an_error(tmp_path, cut):
    data, _ = _flight_bytes(tmp_path, "json")
    path = write_bytes(tmp_path, data[:cut], "cut.mcap")
    with pytest.raises(FlightLogError, match=str(path)):
        read_flight(path)


def _messages_of_chunk(data: bytes, k: int) -> list[Message]:
    """The Message records of the k-th chunk, via the mcap package."""
    chunks = [
        r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)
    ]
    return [r for r in breakup_chunk(chunks[k]) if isinstance(r, Message)]


def _channel_topics(data: bytes) -> dict[int, str]:
    return {c.id: c.topic for c in make_reader(io.BytesIO(data)).get_summary().channels.values()}


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
@pytest.mark.parametrize("which", ["middle", "first"])
def test_bad_chunk_is_skipped_and_its_span_reported(tmp_path, compression, which):
    data, series = _flight_bytes(tmp_path, "protobuf", compression=compression)
    chunks = _chunk_indexes(data)
    k = len(chunks) // 2 if which == "middle" else 0  # the first chunk holds the channels
    c = chunks[k]
    # flip bytes in the chunk's records (past its 40-odd header bytes)
    damaged = bytearray(data)
    for off in (c.chunk_start_offset + c.chunk_length - 50, c.chunk_start_offset + 200):
        damaged[off] ^= 0x5A
    fl = read_flight(write_bytes(tmp_path, bytes(damaged)))
    assert fl.lost_spans_ns == ((c.message_start_time, c.message_end_time),)
    assert not fl.truncated
    assert any("skipped" in p and f"chunk at byte {c.chunk_start_offset}" in p for p in fl.problems)
    # oracle: every block except those of the damaged chunk
    topics = _channel_topics(data)
    lost = {(topics[m.channel_id], m.log_time) for m in _messages_of_chunk(data, k)}
    last = []
    for topic, (t, fields) in series.items():
        cells = t // 50_000_000  # FlightWriter's blocks
        starts = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
        block_of = np.cumsum(np.isin(np.arange(t.size), starts)) - 1
        keep_block = np.array([(topic, int(t[s])) not in lost for s in starts])
        keep = keep_block[block_of]
        td = fl.topics[topic]
        np.testing.assert_array_equal(td.t_ns, t[keep])
        for f, v in fields.items():
            assert_same_values(td.fields[f], v[keep])
        last.append(int(td.t_ns[-1]))
    assert fl.recovered_until_ns == max(last)


def _splice_chunk(data: bytes, chunk: bytes) -> bytes:
    """Insert a Chunk record right after the Header record (file without summary)."""
    (hlen,) = struct.unpack_from("<Q", data, 9)
    at = 8 + 9 + hlen
    return data[:at] + chunk + data[at:]


def _chunk_record(compression: str, records: bytes, declared: int, crc: int = 0) -> bytes:
    body = struct.pack("<QQQI", T0_NS, T0_NS + 1, declared, crc)
    body += struct.pack("<I", len(compression)) + compression.encode()
    body += struct.pack("<Q", len(records)) + records
    return struct.pack("<BQ", 0x06, len(body)) + body


def _small_plain_file() -> tuple[bytes, Series]:
    rng = np.random.default_rng(SEED + 2)
    series = make_series(rng, 0.3, topics=[AZIMUTH_TOPIC])
    return write_plain_mcap(cut_blocks(series, rng), encoding="json", summary=False), series


@pytest.mark.parametrize(
    "make",
    [
        # declares 1 TiB: refused by max_chunk_bytes before anything is allocated
        lambda: _chunk_record("zstd", zstandard.compress(b"\0" * 1000), 2**40),
        lambda: _chunk_record("", b"\0" * 16, 2**40),
        # declares 1000 bytes, but the zstd frame says 64 MiB (and would inflate to it)
        lambda: _chunk_record("zstd", zstandard.compress(b"\0" * 2**26), 1000),
        # declares 1000 bytes, zstd frame without content size that inflates to 64 MiB
        lambda: _chunk_record(
            "zstd", zstandard.ZstdCompressor(write_content_size=False).compress(b"\0" * 2**26), 1000
        ),
        # declares 1000 bytes, lz4 frame that inflates to 64 MiB
        lambda: _chunk_record("lz4", lz4.frame.compress(b"\0" * 2**26), 1000),
        lambda: _chunk_record("brotli", b"xyz", 3),
    ],
    ids=["zstd-1TiB", "raw-1TiB", "zstd-frame-64MiB", "zstd-nosize-64MiB", "lz4-64MiB", "unknown"],
)
def test_chunk_bombs_are_refused_without_allocating(tmp_path, make):
    data, series = _small_plain_file()
    path = write_bytes(tmp_path, _splice_chunk(data, make()))
    tracemalloc.start()
    try:
        fl = read_flight(path, max_chunk_bytes=2**24)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**24  # well below what any bomb declares or would inflate to
    np.testing.assert_array_equal(fl.topics[AZIMUTH_TOPIC].t_ns, series[AZIMUTH_TOPIC][0])
    assert fl.lost_spans_ns == ((T0_NS, T0_NS + 1),)
    assert len(fl.problems) == 1
    assert "skipped" in fl.problems[0] or "refused" in fl.problems[0]


def test_max_chunk_bytes_refuses_every_chunk(tmp_path):
    data, _ = _flight_bytes(tmp_path, "json")
    path = write_bytes(tmp_path, data)
    with pytest.raises(
        FlightLogError, match=r"no ICD topics.*chunks refused over max_chunk_bytes=1000"
    ):
        read_flight(path, max_chunk_bytes=1000)


def test_record_with_absurd_length_is_a_truncation(tmp_path):
    data, series = _small_plain_file()
    bomb = struct.pack("<BQ", 0x09, 2**62) + b"attachment?"
    fl = read_flight(write_bytes(tmp_path, data[: -8 - 29 - 9 - 4] + bomb))  # before DataEnd
    assert fl.truncated
    assert fl.topics[AZIMUTH_TOPIC].t_ns.size == series[AZIMUTH_TOPIC][0].size


def test_crc_zero_means_unchecked(tmp_path):
    data, _ = _small_plain_file()
    msg_body = struct.pack("<HIQQ", 1, 0, T0_NS, T0_NS)
    rec = struct.pack("<BQ", 5, len(msg_body)) + msg_body  # channel 1, empty payload
    ok = read_flight(
        write_bytes(tmp_path, _splice_chunk(data, _chunk_record("", rec, len(rec), 0)))
    )
    assert ok.lost_spans_ns == ()
    crc = zlib.crc32(rec) ^ 1
    bad = read_flight(
        write_bytes(tmp_path, _splice_chunk(data, _chunk_record("", rec, len(rec), crc)))
    )
    assert bad.lost_spans_ns == ((T0_NS, T0_NS + 1),)
    assert "CRC mismatch" in bad.problems[0]


def test_not_flight_logs(tmp_path):
    cases = {
        "empty.mcap": b"",
        "text.mcap": b"hello, this is not an MCAP file\n" * 10,
        "random.mcap": np.random.default_rng(SEED).integers(0, 256, 5000, dtype=np.uint8).tobytes(),
        "magic-only.mcap": MAGIC,
        "magic-garbage.mcap": MAGIC + os.urandom(64),
    }
    expect = {
        "empty.mcap": "is empty",
        "text.mcap": "not an MCAP file",
        "random.mcap": "not an MCAP file",
        "magic-only.mcap": "no ICD topics",
        "magic-garbage.mcap": "no ICD topics",
    }
    for name, content in cases.items():
        p = write_bytes(tmp_path, content, name)
        with pytest.raises(FlightLogError) as err:
            read_flight(p)
        assert str(p) in str(err.value) and expect[name] in str(err.value), name
    with pytest.raises(FlightLogError, match=rf"{tmp_path}.*is a directory"):
        read_flight(tmp_path)
    with pytest.raises(FlightLogError, match="no such file"):
        read_flight(tmp_path / "missing.mcap")
    assert isinstance(FlightLogError("x"), ValueError)  # callers catching ValueError


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(tmp_path):
    p = write_bytes(tmp_path, MAGIC, "locked.mcap")
    p.chmod(0)
    with pytest.raises(FlightLogError, match="cannot open"):
        read_flight(p)


def test_lost_channel_definitions_without_summary(tmp_path):
    """The first chunk holds the schemas and channels; without a summary to fall back on,
    the later chunks' messages cannot be attributed: skipped, counted, then an error."""
    rng = np.random.default_rng(SEED + 3)
    series = make_series(rng, 1.0, topics=[AZIMUTH_TOPIC])
    data = write_plain_mcap(
        cut_blocks(series, rng), encoding="json", summary=False, compression="none"
    )
    (hlen,) = struct.unpack_from("<Q", data, 9)
    first_chunk = 8 + 9 + hlen
    assert data[first_chunk] == 0x06
    damaged = bytearray(data)
    damaged[first_chunk + 9 + 60] ^= 0xFF  # inside the first chunk's records
    with pytest.raises(FlightLogError, match=r"no ICD topics.*without a \(surviving\) definition"):
        read_flight(write_bytes(tmp_path, bytes(damaged)))
    # with the summary (schemas and channels repeated there) the other chunks are read
    data = write_plain_mcap(cut_blocks(series, rng), encoding="json", compression="none")
    damaged = bytearray(data)
    damaged[first_chunk + 9 + 60] ^= 0xFF
    fl = read_flight(write_bytes(tmp_path, bytes(damaged)))
    assert len(fl.lost_spans_ns) == 1 and fl.recovered_until_ns == series[AZIMUTH_TOPIC][0][-1]
    assert 0 < fl.topics[AZIMUTH_TOPIC].t_ns.size < series[AZIMUTH_TOPIC][0].size
