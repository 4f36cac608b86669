"""Round trips through FlightWriter -> read_flight, and FlightWriter's output read by an
independent reader (the ``mcap`` package + ``mcap_protobuf`` / ``json``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from test_flightlog_helpers import (
    T0_NS,
    assert_flight_matches,
    assert_same_values,
    concat_series,
    make_series,
)

from rascal_reduce.core.errors import FlightLogError
from rascal_reduce.flightlog import FlightWriter, read_flight
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC, accel_topic, schema_for_topic


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
@pytest.mark.parametrize("chunked", [True, False])
def test_round_trip(tmp_path, encoding, compression, chunked):
    rng = np.random.default_rng(11)
    # three segments, irregular dt, missing samples, NaNs, four topics at different rates
    segs = [
        make_series(
            rng, 0.7, start_ns=T0_NS + k * 1_100_000_000, nan_fraction=0.05, drop_fraction=0.1
        )
        for k in range(3)
    ]
    path = tmp_path / "f.mcap"
    meta = {"flight_id": "F-17", "aircraft": "UH-60", "description": "unit test ✓"}
    with FlightWriter(
        path,
        encoding=encoding,
        compression=compression,
        chunk_size=8192,
        metadata=meta,
        chunked=chunked,
    ) as w:
        for s in segs:
            w.write_segment(s)
    fl = read_flight(path)
    assert_flight_matches(fl, concat_series(segs))
    assert fl.metadata == meta
    assert not fl.truncated and fl.recovered_until_ns is None
    assert fl.problems == () and fl.lost_spans_ns == () and fl.ignored_topics == ()
    assert fl.file_bytes == path.stat().st_size
    for td in fl.topics.values():
        assert td.message_encoding == encoding
        assert td.schema_name == schema_for_topic(td.topic).name
        assert td.n_bad_blocks == 0
        # blocks: ~50 ms on the writer's grid, block_start indexes t_ns
        np.testing.assert_array_equal(td.t_ns[td.block_start], td.block_t0_ns)
        assert td.n_messages == td.block_t0_ns.size
        cells = td.t_ns // 50_000_000
        assert np.unique(cells).size == td.n_messages


def test_block_boundaries_follow_block_ns(tmp_path):
    t = T0_NS + np.arange(1000, dtype=np.int64) * 1_000_000  # 1 kHz for 1 s
    series = {AZIMUTH_TOPIC: (t, {"psi": np.linspace(0, 6, 1000)})}
    path = tmp_path / "f.mcap"
    with FlightWriter(path, block_ns=20_000_000) as w:
        w.write_segment(series)
    td = read_flight(path).topics[AZIMUTH_TOPIC]
    assert td.n_messages == 50  # 1 s / 20 ms, T0_NS is a multiple of 20 ms
    np.testing.assert_array_equal(np.diff(td.block_start), 20)


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_writer_output_decodes_with_independent_reader(tmp_path, encoding):
    rng = np.random.default_rng(5)
    series = make_series(rng, 0.5, nan_fraction=0.1)
    path = tmp_path / "f.mcap"
    with FlightWriter(path, encoding=encoding, metadata={"flight_id": "x"}) as w:
        w.write_segment(series)
    got: dict[str, dict[str, list]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert {m.name: m.metadata for m in reader.iter_metadata()} == {
            "rascal.flight": {"flight_id": "x"}
        }
        if encoding == "json":
            for schema, channel, message in reader.iter_messages():
                assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
                json.loads(schema.data)  # a JSON document (the JSON Schema)
                doc = json.loads(message.data)
                assert message.log_time == message.publish_time == doc["t0_ns"]
                _collect(got, channel.topic, doc)
        else:
            for schema, channel, message, msg in reader.iter_decoded_messages():
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
                assert schema.name == schema_for_topic(channel.topic).name
                doc = {fd.name: v if isinstance(v, int) else list(v) for fd, v in msg.ListFields()}
                assert message.log_time == message.publish_time == doc["t0_ns"]
                _collect(got, channel.topic, doc)
    assert sorted(got) == sorted(series)
    for topic, (t, fields) in series.items():
        np.testing.assert_array_equal(np.array(got[topic]["t_ns"], dtype=np.int64), t)
        for f, v in fields.items():
            back = np.array([np.nan if x is None else x for x in got[topic][f]], dtype=np.float64)
            assert_same_values(back, v)


def _collect(got: dict, topic: str, doc: dict) -> None:
    g = got.setdefault(topic, {})
    t0 = doc["t0_ns"]
    g.setdefault("t_ns", []).extend(t0 + d for d in doc["dt_ns"])
    for k, v in doc.items():
        if k not in ("t0_ns", "dt_ns"):
            g.setdefault(k, []).extend(v)


def test_writer_is_atomic_and_cleans_up_on_error(tmp_path):
    path = tmp_path / "f.mcap"
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="boom"):
        with FlightWriter(path) as w:
            w.write_segment(make_series(rng, 0.2))
            assert list(tmp_path.iterdir()) != []  # the temporary file exists ...
            assert not path.exists()  # ... but not the destination
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    # an existing file is replaced only on success
    path.write_bytes(b"old")
    with pytest.raises(FlightLogError):
        with FlightWriter(path) as w:
            w.write_segment({"/not/icd": (np.arange(3), {})})
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.mcap"]


def test_writer_rejects_bad_input(tmp_path):
    t = T0_NS + np.arange(5, dtype=np.int64)
    with FlightWriter(tmp_path / "f.mcap") as w:
        with pytest.raises(FlightLogError, match="not an ICD topic"):
            w.write_segment({"/blade/x/accel": (t, {})})
        with pytest.raises(FlightLogError, match="the ICD requires"):
            w.write_segment({AZIMUTH_TOPIC: (t, {"psi": np.ones(5), "extra": np.ones(5)})})
        with pytest.raises(FlightLogError, match="shape"):
            w.write_segment({AZIMUTH_TOPIC: (t, {"psi": np.ones(4)})})
        with pytest.raises(FlightLogError, match="strictly increasing"):
            w.write_segment({AZIMUTH_TOPIC: (t[::-1], {"psi": np.ones(5)})})
        w.write_segment({AZIMUTH_TOPIC: (t, {"psi": np.ones(5)})})
        with pytest.raises(FlightLogError, match="previous segment"):
            w.write_segment({AZIMUTH_TOPIC: (t, {"psi": np.ones(5)})})
    with pytest.raises(FlightLogError, match="encoding"):
        FlightWriter(tmp_path / "g.mcap", encoding="xml")
    with pytest.raises(FlightLogError, match="cannot create"):
        FlightWriter(tmp_path / "missing-dir" / "g.mcap")


def test_values_round_trip_bit_exact(tmp_path):
    # extreme-but-valid doubles and int64 times survive both encodings unchanged
    vals = np.array([0.0, -0.0, 1e-300, -1e15, 1e15, np.pi, 5e-324, -123.456e-7])
    t = T0_NS + np.cumsum(np.array([1, 7, 1_000_000_000, 3, 1, 2, 999, 5], dtype=np.int64))
    series = {
        accel_topic(3): (t, {f: vals * (i + 1) for i, f in enumerate(("f1", "f2", "l1", "l2"))})
    }
    for enc in ("json", "protobuf"):
        path = tmp_path / f"{enc}.mcap"
        with FlightWriter(path, encoding=enc) as w:
            w.write_segment(series)
        td = read_flight(path).topics[accel_topic(3)]
        np.testing.assert_array_equal(td.t_ns, t)
        for i, f in enumerate(("f1", "f2", "l1", "l2")):
            want = vals * (i + 1)
            want[np.abs(want) > 1e15] = np.nan  # absurd values are made NaN
            assert_same_values(td.fields[f], want)
            np.testing.assert_array_equal(np.signbit(td.fields[f][1]), np.signbit(want[1]))
