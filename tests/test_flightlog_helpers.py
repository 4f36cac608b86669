"""Shared helpers of the flight-log tests (no tests here).

Everything that builds a file "by hand" lives here and is independent of the code under
test: block cutting is a plain Python loop, protobuf messages are serialized by classes
built from ``descriptor_pb2`` + ``message_factory`` (not from
``rascal_reduce.flightlog.protowire``), JSON by the standard library, and files are
written with the plain ``mcap.writer.Writer``.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.writer import CompressionType, IndexType, Writer

from rascal_reduce.flightlog.schemas import (
    ALL_SCHEMAS,
    AZIMUTH_TOPIC,
    HUB_FORCE_TOPIC,
    accel_topic,
    laser_topic,
    schema_for_topic,
)

T0_NS = 1_700_000_000_000_000_000

#: topic -> (t_ns int64 (n,), {field: float64 (n,)})
Series = dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]

RATES_HZ = {"accel": 1000.0, "laser": 500.0, "azimuth": 1000.0, "hub": 200.0}


def icd_topics(n_blades: int = 2, hub: bool = True) -> list[str]:
    out = [AZIMUTH_TOPIC]
    for k in range(1, n_blades + 1):
        out += [accel_topic(k), laser_topic(k)]
    if hub:
        out.append(HUB_FORCE_TOPIC)
    return sorted(out)


def _rate(topic: str) -> float:
    if topic == AZIMUTH_TOPIC:
        return RATES_HZ["azimuth"]
    if topic == HUB_FORCE_TOPIC:
        return RATES_HZ["hub"]
    return RATES_HZ["accel"] if topic.endswith("accel") else RATES_HZ["laser"]


def make_series(
    rng: np.random.Generator,
    seconds: float,
    *,
    start_ns: int = T0_NS,
    topics: Iterable[str] | None = None,
    nan_fraction: float = 0.0,
    drop_fraction: float = 0.0,
) -> Series:
    """Random samples per topic at the topic's rate, with irregular intervals.

    Intervals are uniform in [0.5, 1.5] x the nominal period (clock jitter), a fraction
    of samples is dropped (missing samples) and a fraction of values set to NaN.
    """
    out: Series = {}
    for topic in topics if topics is not None else icd_topics():
        schema = schema_for_topic(topic)
        assert schema is not None
        period_ns = 1e9 / _rate(topic)
        n = int(seconds * _rate(topic))
        steps = rng.uniform(0.5, 1.5, n) * period_ns
        t = start_ns + np.cumsum(np.maximum(steps.astype(np.int64), 1))
        keep = rng.random(n) >= drop_fraction
        t = t[keep]
        fields = {}
        for f in schema.fields:
            v = rng.normal(0.0, 10.0, t.size)
            v[rng.random(t.size) < nan_fraction] = np.nan
            fields[f] = v
        out[topic] = (t.astype(np.int64), fields)
    return out


def concat_series(segments: list[Series]) -> Series:
    out: Series = {}
    for topic in segments[0]:
        t = np.concatenate([s[topic][0] for s in segments])
        fields = {
            f: np.concatenate([s[topic][1][f] for s in segments]) for f in segments[0][topic][1]
        }
        out[topic] = (t, fields)
    return out


@dataclass(frozen=True)
class Block:
    topic: str
    t0_ns: int
    dt_ns: np.ndarray
    values: dict[str, np.ndarray]


def cut_blocks(series: Series, rng: np.random.Generator, max_len: int = 60) -> list[Block]:
    """Cut each topic into blocks of random length (1..max_len), in t0 order overall."""
    blocks = []
    for topic, (t, fields) in series.items():
        i = 0
        while i < t.size:
            j = min(t.size, i + int(rng.integers(1, max_len + 1)))
            t0 = int(t[i])
            blocks.append(Block(topic, t0, t[i:j] - t0, {f: v[i:j] for f, v in fields.items()}))
            i = j
    blocks.sort(key=lambda b: (b.t0_ns, b.topic))
    return blocks


def json_block(b: Block) -> bytes:
    """Hand-made JSON (stdlib ``json``); NaN becomes null."""
    doc: dict = {"t0_ns": b.t0_ns, "dt_ns": [int(x) for x in b.dt_ns]}
    for f, v in b.values.items():
        doc[f] = [None if np.isnan(x) else float(x) for x in v]
    return json.dumps(doc).encode()


def icd_file_descriptor(
    *, packed: bool = True, syntax: str = "proto3", dt_type: int | None = None
) -> descriptor_pb2.FileDescriptorProto:
    """All four ICD messages in one .proto file, built field by field."""
    fdp_t = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(
        name="test/rascal_icd.proto", package="rascal", syntax=syntax
    )
    for schema in ALL_SCHEMAS:
        m = fdp.message_type.add(name=schema.short_name)
        m.field.add(name="t0_ns", number=1, type=fdp_t.TYPE_INT64, label=fdp_t.LABEL_OPTIONAL)
        dt = m.field.add(
            name="dt_ns",
            number=2,
            type=dt_type if dt_type is not None else fdp_t.TYPE_SINT64,
            label=fdp_t.LABEL_REPEATED,
        )
        if not packed:
            dt.options.packed = False
        for i, f in enumerate(schema.fields):
            fd = m.field.add(
                name=f, number=3 + i, type=fdp_t.TYPE_DOUBLE, label=fdp_t.LABEL_REPEATED
            )
            if not packed:
                fd.options.packed = False
    return fdp


def message_classes(fdp: descriptor_pb2.FileDescriptorProto) -> dict[str, type]:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {
        s.name: message_factory.GetMessageClass(pool.FindMessageTypeByName(s.name))
        for s in ALL_SCHEMAS
    }


def protobuf_block(b: Block, classes: Mapping[str, type]) -> bytes:
    schema = schema_for_topic(b.topic)
    assert schema is not None
    msg = classes[schema.name](t0_ns=b.t0_ns, dt_ns=[int(x) for x in b.dt_ns])
    for f, v in b.values.items():
        getattr(msg, f).extend(float(x) for x in v)
    return msg.SerializeToString()


def write_plain_mcap(
    blocks: list[Block],
    *,
    encoding: str,
    compression: str = "zstd",
    chunked: bool = True,
    summary: bool = True,
    chunk_size: int = 16 * 1024,
    metadata: dict[str, str] | None = None,
    extra_topics: Iterable[str] = (),
    packed: bool = True,
) -> bytes:
    """An MCAP file written with the plain ``mcap.writer.Writer`` and hand-built messages."""
    kwargs: dict = {}
    if not summary:
        kwargs = dict(
            index_types=IndexType.NONE,
            repeat_channels=False,
            repeat_schemas=False,
            use_statistics=False,
            use_summary_offsets=False,
        )
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    buf = io.BytesIO()
    w = Writer(
        buf, chunk_size=chunk_size, compression=comp[compression], use_chunking=chunked, **kwargs
    )
    w.start(profile="", library="test")
    if metadata:
        w.add_metadata("rascal.flight", metadata)
    fdp = icd_file_descriptor(packed=packed)
    classes = message_classes(fdp)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    channels: dict[str, int] = {}
    for topic in sorted({b.topic for b in blocks}):
        schema = schema_for_topic(topic)
        assert schema is not None
        if encoding == "json":
            sid = w.register_schema(schema.name, "jsonschema", b'{"type": "object"}')
        else:
            sid = w.register_schema(schema.name, "protobuf", fds)
        channels[topic] = w.register_channel(topic, encoding, sid)
    extra = {}
    for topic in extra_topics:
        sid = w.register_schema("other.Thing", "jsonschema", b"{}")
        extra[topic] = w.register_channel(topic, "json", sid)
    for i, b in enumerate(blocks):
        data = json_block(b) if encoding == "json" else protobuf_block(b, classes)
        w.add_message(channels[b.topic], log_time=b.t0_ns, data=data, publish_time=b.t0_ns)
        for ch in extra.values():
            if i % 7 == 0:
                w.add_message(ch, log_time=b.t0_ns, data=b'{"x": [1, 2]}', publish_time=b.t0_ns)
    w.finish()
    return buf.getvalue()


def write_bytes(tmp_path: Path, data: bytes, name: str = "f.mcap") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def assert_same_values(got: np.ndarray, want: np.ndarray) -> None:
    """Equal, NaN where NaN (bit-exact for finite values)."""
    assert got.shape == want.shape
    assert got.dtype == np.float64
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    np.testing.assert_array_equal(got[ok], want[ok])


def assert_flight_matches(flight, series: Series) -> None:
    """Every topic of ``series`` read back exactly (times, values, NaN positions)."""
    assert sorted(flight.topics) == sorted(series)
    for topic, (t, fields) in series.items():
        td = flight.topics[topic]
        assert td.t_ns.dtype == np.int64
        np.testing.assert_array_equal(td.t_ns, t)
        assert list(td.fields) == list(schema_for_topic(topic).fields)  # ICD order
        for f, v in fields.items():
            assert_same_values(td.fields[f], v)
        assert td.n_nonfinite == {f: int(np.isnan(v).sum()) for f, v in fields.items()}


def assert_identical_flights(got, want) -> None:
    """Two reads of one file agree exactly: every array bit for bit (dtype included),
    every count, problem line, flag and span, and the order of topics and fields."""
    assert list(got.topics) == list(want.topics)
    for name, w in want.topics.items():
        g = got.topics[name]
        for attr in ("topic", "schema_name", "message_encoding", "n_messages",
                     "n_nonfinite", "n_bad_blocks"):
            assert getattr(g, attr) == getattr(w, attr), (name, attr)
        for attr in ("t_ns", "block_t0_ns", "block_start"):
            a, b = getattr(g, attr), getattr(w, attr)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (name, attr)
        assert list(g.fields) == list(w.fields)
        for f, b in w.fields.items():
            a = g.fields[f]
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (name, f)
    for attr in ("path", "metadata", "truncated", "recovered_until_ns", "lost_spans_ns",
                 "ignored_topics", "file_bytes", "problems"):
        assert getattr(got, attr) == getattr(want, attr), attr
