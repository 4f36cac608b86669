"""read_flight on files written without rascal_reduce: the plain ``mcap.writer.Writer``,
JSON from the standard library, protobuf serialized by classes built independently from
``descriptor_pb2`` + ``message_factory``; and ICD violations on such files."""

from __future__ import annotations

import io
import logging

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.writer import Writer
from test_flightlog_helpers import (
    T0_NS,
    Block,
    assert_flight_matches,
    cut_blocks,
    icd_file_descriptor,
    json_block,
    make_series,
    write_bytes,
    write_plain_mcap,
)

from rascal_reduce.core.errors import FlightLogError
from rascal_reduce.flightlog import read_flight
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC, HUB_FORCE_TOPIC, accel_topic, laser_topic


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
@pytest.mark.parametrize(
    "layout",
    [
        dict(compression="zstd", chunked=True, summary=True),
        dict(compression="lz4", chunked=True, summary=False),
        dict(compression="none", chunked=True, summary=True),
        dict(compression="none", chunked=False, summary=True),
        dict(compression="none", chunked=False, summary=False),
    ],
    ids=["zstd", "lz4-nosummary", "uncompressed", "unchunked", "unchunked-nosummary"],
)
def test_plain_mcap_files_read(tmp_path, encoding, layout):
    rng = np.random.default_rng(3)
    series = make_series(rng, 1.0, nan_fraction=0.03, drop_fraction=0.05)
    data = write_plain_mcap(
        cut_blocks(series, rng),
        encoding=encoding,
        metadata={"flight_id": "P1"},
        extra_topics=["/camera/front", "/blade/1/strain"],
        **layout,
    )
    fl = read_flight(write_bytes(tmp_path, data))
    assert_flight_matches(fl, series)
    assert fl.metadata == {"flight_id": "P1"}
    assert fl.ignored_topics == ("/blade/1/strain", "/camera/front")
    assert not fl.truncated and fl.problems == ()


def test_unpacked_protobuf_repeated_fields(tmp_path):
    # proto3 with [packed = false]: each dt_ns / value is its own tagged field
    rng = np.random.default_rng(4)
    series = make_series(rng, 0.3, topics=[AZIMUTH_TOPIC, accel_topic(1)], nan_fraction=0.1)
    data = write_plain_mcap(cut_blocks(series, rng), encoding="protobuf", packed=False)
    assert_flight_matches(read_flight(write_bytes(tmp_path, data)), series)


def test_protobuf_extra_fields_and_defaults(tmp_path):
    """Unknown fields are skipped; proto3 defaults (t0_ns = 0 left out, empty block) work."""
    fdp = icd_file_descriptor()
    fdp_t = descriptor_pb2.FieldDescriptorProto
    for m in fdp.message_type:  # a newer writer added fields 20 (string) and 21 (fixed32)
        m.field.add(name="note", number=20, type=fdp_t.TYPE_STRING, label=fdp_t.LABEL_OPTIONAL)
        m.field.add(name="seq", number=21, type=fdp_t.TYPE_FIXED32, label=fdp_t.LABEL_OPTIONAL)
    from test_flightlog_helpers import message_classes

    cls = message_classes(fdp)["rascal.AzimuthBlock"]
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    msgs = [
        cls(t0_ns=T0_NS, dt_ns=[0, 5, 9], psi=[0.1, 0.2, 0.3], note="hello", seq=7),
        cls(),  # all defaults: t0_ns = 0, no samples
        cls(t0_ns=T0_NS + 100, dt_ns=[0], psi=[1.5], seq=1, note="x" * 300),
    ]
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("rascal.AzimuthBlock", "protobuf", fds)
    ch = w.register_channel(AZIMUTH_TOPIC, "protobuf", sid)
    for m in msgs:
        w.add_message(ch, log_time=m.t0_ns, data=m.SerializeToString(), publish_time=m.t0_ns)
    w.finish()
    td = read_flight(write_bytes(tmp_path, buf.getvalue())).topics[AZIMUTH_TOPIC]
    np.testing.assert_array_equal(td.t_ns, [T0_NS, T0_NS + 5, T0_NS + 9, T0_NS + 100])
    np.testing.assert_array_equal(td.fields["psi"], [0.1, 0.2, 0.3, 1.5])
    assert td.n_messages == 3 and td.n_bad_blocks == 0
    np.testing.assert_array_equal(td.block_t0_ns, [0, T0_NS, T0_NS + 100])  # sorted by t0
    np.testing.assert_array_equal(td.block_start, [0, 0, 3])


def _one_topic_file(
    topic: str,
    schema_name: str,
    schema_enc: str,
    msg_enc: str,
    schema_data: bytes,
    payloads: list[bytes],
) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(schema_name, schema_enc, schema_data)
    ch = w.register_channel(topic, msg_enc, sid)
    for i, p in enumerate(payloads):
        w.add_message(ch, log_time=T0_NS + i, data=p, publish_time=T0_NS + i)
    w.finish()
    return buf.getvalue()


def test_wrong_schema_name_names_the_topic(tmp_path):
    data = _one_topic_file(
        laser_topic(2), "rascal.AccelBlock", "jsonschema", "json", b"{}", [b"{}"]
    )
    with pytest.raises(
        FlightLogError, match=r"'/blade/2/laser'.*rascal\.AccelBlock.*rascal\.LaserBlock"
    ):
        read_flight(write_bytes(tmp_path, data))


@pytest.mark.parametrize(
    "schema_enc, msg_enc", [("jsonschema", "protobuf"), ("protobuf", "json"), ("ros2msg", "cdr")]
)
def test_wrong_encoding_pair(tmp_path, schema_enc, msg_enc):
    data = _one_topic_file(
        AZIMUTH_TOPIC, "rascal.AzimuthBlock", schema_enc, msg_enc, b"{}", [b"{}"]
    )
    with pytest.raises(FlightLogError, match=rf"'/rotor/azimuth'.*{msg_enc}.*{schema_enc}"):
        read_flight(write_bytes(tmp_path, data))


def test_protobuf_schema_without_icd_fields(tmp_path):
    fdp = icd_file_descriptor(dt_type=descriptor_pb2.FieldDescriptorProto.TYPE_INT64)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    data = _one_topic_file(
        HUB_FORCE_TOPIC, "rascal.HubForceBlock", "protobuf", "protobuf", fds, [b""]
    )
    with pytest.raises(
        FlightLogError, match=r"'/aircraft/hub_force'.*field 2.*int64 dt_ns.*sint64 dt_ns"
    ):
        read_flight(write_bytes(tmp_path, data))
    # a value field out of ICD order
    fdp = icd_file_descriptor()
    acc = next(m for m in fdp.message_type if m.name == "AccelBlock")
    acc.field[2].name, acc.field[3].name = acc.field[3].name, acc.field[2].name
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    data = _one_topic_file(accel_topic(1), "rascal.AccelBlock", "protobuf", "protobuf", fds, [b""])
    with pytest.raises(FlightLogError, match=r"'/blade/1/accel'.*field 3.*f1 = 3"):
        read_flight(write_bytes(tmp_path, data))
    # schema data that is not a FileDescriptorSet / lacks the message
    data = _one_topic_file(
        accel_topic(1), "rascal.AccelBlock", "protobuf", "protobuf", b"\xff\xff", [b""]
    )
    with pytest.raises(FlightLogError, match="not a FileDescriptorSet"):
        read_flight(write_bytes(tmp_path, data))
    fds = descriptor_pb2.FileDescriptorSet(
        file=[descriptor_pb2.FileDescriptorProto(name="x.proto")]
    )
    data = _one_topic_file(
        accel_topic(1), "rascal.AccelBlock", "protobuf", "protobuf", fds.SerializeToString(), [b""]
    )
    with pytest.raises(FlightLogError, match="does not define 'rascal.AccelBlock'"):
        read_flight(write_bytes(tmp_path, data))


def test_json_block_missing_field_names_topic_and_field(tmp_path):
    good = json_block(
        Block(
            laser_topic(1),
            T0_NS,
            np.array([0, 1]),
            {"d1": np.ones(2), "d2": np.ones(2), "d3": np.ones(2)},
        )
    )
    bad = b'{"t0_ns": 1700000000000000005, "dt_ns": [0], "d1": [0.1], "d3": [0.1]}'
    data = _one_topic_file(
        laser_topic(1), "rascal.LaserBlock", "jsonschema", "json", b"{}", [good, bad]
    )
    with pytest.raises(FlightLogError, match=r"f\.mcap.*'/blade/1/laser'.*no field 'd2'"):
        read_flight(write_bytes(tmp_path, data))


def test_malformed_blocks_are_skipped_and_counted(tmp_path, caplog):
    payloads = [
        b'{"t0_ns": 100, "dt_ns": [0, 1, 2], "psi": [1.0, null, 3]}',  # good, one null
        b'{"t0_ns": 200, "dt_ns": [0, 1], "psi": [1.0]}',  # lengths differ
        b'{"t0_ns": 300, "dt_ns": [0, -1], "psi": [1.0, 2.0]}',  # negative dt
        b'{"t0_ns": 400, "dt_ns": [0, 5, 5], "psi": [1.0, 2.0, 3.0]}',  # not increasing
        b'{"t0_ns": "500", "dt_ns": [0], "psi": [1.0]}',  # t0 not an integer
        b'{"t0_ns": 600, "dt_ns": [0, 1.5], "psi": [1.0, 2.0]}',  # fractional dt
        b'{"t0_ns": 700, "dt_ns": [0], "psi": ["x"]}',  # not a number
        b"not json at all",
        b"[1, 2, 3]",  # not an object
        b'{"t0_ns": 800, "dt_ns": [0, 1], "psi": [1e20, Infinity]}',  # invalid JSON (Infinity)
        b'{"t0_ns": 900, "dt_ns": [0, 1], "psi": [1e20, -2.5]}',  # absurd value -> NaN
    ]
    data = _one_topic_file(
        AZIMUTH_TOPIC, "rascal.AzimuthBlock", "jsonschema", "json", b"{}", payloads
    )
    with caplog.at_level(logging.WARNING, logger="rascal_reduce.flightlog.reader"):
        fl = read_flight(write_bytes(tmp_path, data))
    td = fl.topics[AZIMUTH_TOPIC]
    np.testing.assert_array_equal(td.t_ns, [100, 101, 102, 900, 901])
    np.testing.assert_array_equal(td.fields["psi"], [1.0, np.nan, 3.0, np.nan, -2.5])
    assert td.n_nonfinite == {"psi": 2}
    assert td.n_messages == 11 and td.n_bad_blocks == 9
    assert any("9 malformed blocks" in p for p in fl.problems)
    assert "9 malformed blocks" in caplog.text


def test_malformed_protobuf_blocks(tmp_path):
    from test_flightlog_helpers import message_classes

    fdp = icd_file_descriptor()
    cls = message_classes(fdp)["rascal.AzimuthBlock"]
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    good = cls(t0_ns=T0_NS, dt_ns=[0, 10], psi=[1.0, 2.0]).SerializeToString()
    payloads = [
        good,
        cls(t0_ns=T0_NS + 50, dt_ns=[0, 10, 20], psi=[1.0, 2.0]).SerializeToString(),  # lengths
        good[:-3],  # cut inside the packed doubles
        b"\x08" + b"\xff" * 12,  # varint longer than 10 bytes
        b"\x0b\x00",  # wire type 3 (group): not ICD
        b"\x1a\x05" + b"\x00" * 5,  # 5 bytes of doubles
        cls(t0_ns=T0_NS + 100, dt_ns=[0, 3], psi=[np.inf, -7.0]).SerializeToString(),
    ]
    data = _one_topic_file(
        AZIMUTH_TOPIC, "rascal.AzimuthBlock", "protobuf", "protobuf", fds, payloads
    )
    td = read_flight(write_bytes(tmp_path, data)).topics[AZIMUTH_TOPIC]
    np.testing.assert_array_equal(td.t_ns, np.array([0, 10, 100, 103]) + T0_NS)
    np.testing.assert_array_equal(td.fields["psi"], [1.0, 2.0, np.nan, -7.0])
    assert td.n_bad_blocks == 5 and td.n_nonfinite == {"psi": 1}


def test_blocks_out_of_order_are_sorted(tmp_path):
    payloads = [
        b'{"t0_ns": 300, "dt_ns": [0, 1], "psi": [3.0, 3.1]}',
        b'{"t0_ns": 100, "dt_ns": [0, 1], "psi": [1.0, 1.1]}',
        b'{"t0_ns": 200, "dt_ns": [0], "psi": [2.0]}',
    ]
    data = _one_topic_file(
        AZIMUTH_TOPIC, "rascal.AzimuthBlock", "jsonschema", "json", b"{}", payloads
    )
    fl = read_flight(write_bytes(tmp_path, data))
    td = fl.topics[AZIMUTH_TOPIC]
    np.testing.assert_array_equal(td.t_ns, [100, 101, 200, 300, 301])
    np.testing.assert_array_equal(td.fields["psi"], [1.0, 1.1, 2.0, 3.0, 3.1])
    np.testing.assert_array_equal(td.block_start, [0, 2, 3])
    assert any("out of time order" in p for p in fl.problems)


def test_only_unknown_topics_is_an_error(tmp_path):
    data = _one_topic_file("/camera/front", "foo.Image", "jsonschema", "json", b"{}", [b"{}"])
    with pytest.raises(FlightLogError, match=r"no ICD topics.*/camera/front"):
        read_flight(write_bytes(tmp_path, data))
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    w.finish()
    with pytest.raises(FlightLogError, match="no ICD topics"):
        read_flight(write_bytes(tmp_path, buf.getvalue(), "empty.mcap"))


def test_same_topic_on_two_channels_is_merged(tmp_path):
    rng = np.random.default_rng(8)
    series = make_series(rng, 0.4, topics=[AZIMUTH_TOPIC])
    blocks = cut_blocks(series, rng)
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2048)
    w.start()
    sid = w.register_schema("rascal.AzimuthBlock", "jsonschema", b"{}")
    chs = [w.register_channel(AZIMUTH_TOPIC, "json", sid) for _ in range(2)]
    for i, b in enumerate(blocks):
        w.add_message(chs[i % 2], log_time=b.t0_ns, data=json_block(b), publish_time=b.t0_ns)
    w.finish()
    assert_flight_matches(read_flight(write_bytes(tmp_path, buf.getvalue())), series)


def test_channel_without_messages_is_not_a_topic(tmp_path):
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("rascal.AzimuthBlock", "jsonschema", b"{}")
    ch = w.register_channel(AZIMUTH_TOPIC, "json", sid)
    w.register_channel(
        HUB_FORCE_TOPIC, "json", w.register_schema("rascal.HubForceBlock", "jsonschema", b"{}")
    )
    w.add_message(ch, log_time=5, data=b'{"t0_ns": 5, "dt_ns": [0], "psi": [0.5]}', publish_time=5)
    w.finish()
    fl = read_flight(write_bytes(tmp_path, buf.getvalue()))
    assert list(fl.topics) == [AZIMUTH_TOPIC]
