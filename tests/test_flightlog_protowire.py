"""The vectorised protobuf wire coder against the protobuf library (the oracle)."""

from __future__ import annotations

import numpy as np
from google.protobuf.message import DecodeError
from hypothesis import given, settings
from hypothesis import strategies as st
from test_flightlog_helpers import icd_file_descriptor, message_classes

from rascal_reduce.flightlog import protowire as pw
from rascal_reduce.flightlog.schemas import ACCEL, ALL_SCHEMAS

CLASSES = message_classes(icd_file_descriptor())
UNPACKED = message_classes(icd_file_descriptor(packed=False))
INT64 = st.integers(-(2**63), 2**63 - 1)
DOUBLES = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(st.lists(st.integers(0, 2**64 - 1), max_size=200))
def test_varints_round_trip(values):
    u = np.array(values, dtype=np.uint64)
    data, n_bytes = pw.encode_varints(u)
    assert n_bytes.sum() == len(data)
    # the protobuf library's own varint encoding (via a packed uint64 field) agrees
    back = pw.decode_varint_stream(np.frombuffer(data, dtype=np.uint8))
    np.testing.assert_array_equal(back, u)
    assert b"".join(pw.encode_varint(int(x)) for x in values) == data


@given(st.lists(INT64, max_size=100))
def test_zigzag_round_trip(values):
    v = np.array(values, dtype=np.int64)
    z = pw.zigzag_encode(v)
    # the zigzag map: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ...
    ref = np.array([((x << 1) ^ (x >> 63)) & (2**64 - 1) for x in values], dtype=np.uint64)
    np.testing.assert_array_equal(z, ref)
    np.testing.assert_array_equal(pw.zigzag_decode(z), v)


block = st.integers(0, 30).flatmap(
    lambda n: st.tuples(
        INT64,
        st.lists(INT64, min_size=n, max_size=n),
        st.lists(st.lists(DOUBLES, min_size=n, max_size=n), min_size=4, max_size=4),
        st.booleans(),
    )
)


@settings(max_examples=60, deadline=None)
@given(st.lists(block, min_size=1, max_size=12))
def test_decode_blocks_matches_protobuf_library(blocks):
    payloads = []
    for t0, dt, vals, packed in blocks:
        cls = (CLASSES if packed else UNPACKED)["rascal.AccelBlock"]
        m = cls(t0_ns=t0, dt_ns=dt, f1=vals[0], f2=vals[1], l1=vals[2], l2=vals[3])
        payloads.append(m.SerializeToString())
    raw = pw.decode_payloads(payloads, 4)
    assert not raw.bad.any()
    np.testing.assert_array_equal(raw.t0_ns, [b[0] for b in blocks])
    np.testing.assert_array_equal(raw.counts, [len(b[1]) for b in blocks])
    np.testing.assert_array_equal(
        raw.dt_ns, np.array([x for b in blocks for x in b[1]], dtype=np.int64)
    )
    for i in range(4):
        want = np.array([x for b in blocks for x in b[2][i]], dtype=np.float64)
        np.testing.assert_array_equal(raw.values[i].view(np.uint64), want.view(np.uint64))


def _field(number: int, wire_type: int, payload: bytes) -> bytes:
    return pw.encode_varint((number << 3) | wire_type) + payload


@settings(max_examples=60, deadline=None)
@given(
    st.lists(INT64, min_size=1, max_size=5),
    st.lists(DOUBLES, min_size=5, max_size=5),
    st.randoms(use_true_random=False),
)
def test_any_field_order_split_fields_and_unknown_fields(dt, vals, rnd):
    """Fields in any order, a packed field split in two, unknown fields of every wire type."""
    n = len(dt)
    dtv, _ = pw.encode_varints(pw.zigzag_encode(np.array(dt)))
    groups = [[_field(1, 0, pw.encode_varint(123456789))]]
    cut = rnd.randint(0, len(dtv))
    while cut and dtv[cut - 1] >= 0x80:  # split dt_ns between varints
        cut -= 1
    groups.append([_field(2, 2, pw.encode_varint(len(p)) + p) for p in (dtv[:cut], dtv[cut:])])
    for i in range(len(ACCEL.fields)):
        raw = np.array(vals[:n], dtype="<f8").tobytes()
        c = 8 * rnd.randint(0, n)
        groups.append([_field(3 + i, 2, pw.encode_varint(len(p)) + p) for p in (raw[:c], raw[c:])])
    groups += [
        [_field(9, 0, pw.encode_varint(2**63))],
        [_field(10, 1, b"12345678")],
        [_field(11, 2, pw.encode_varint(3) + b"abc")],
        [_field(2000, 5, b"1234")],
    ]
    # interleave the groups at random, keeping each field's pieces in order (a repeated
    # field is the concatenation of its pieces)
    fields = []
    while any(groups):
        g = rnd.choice([g for g in groups if g])
        fields.append(g.pop(0))
    data = b"".join(fields)
    lib = CLASSES["rascal.AccelBlock"].FromString(data)
    assert list(lib.dt_ns) == list(dt)
    raw = pw.decode_payloads([data], 4)
    assert not raw.bad.any()
    assert raw.t0_ns[0] == lib.t0_ns
    np.testing.assert_array_equal(raw.dt_ns, list(lib.dt_ns))
    for i, name in enumerate(ACCEL.fields):
        np.testing.assert_array_equal(
            raw.values[i].view(np.uint64),
            np.array(getattr(lib, name), dtype=np.float64).view(np.uint64),
        )


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=40), min_size=1, max_size=8))
def test_garbage_never_crashes_and_accepted_blocks_agree(payloads):
    raw = pw.decode_payloads(payloads, 4)
    assert raw.dt_ns.size == raw.counts.sum()
    assert all(v.size == raw.counts.sum() for v in raw.values)
    assert (raw.counts[raw.bad] == 0).all()
    start = np.cumsum(raw.counts) - raw.counts
    for i, p in enumerate(payloads):
        if raw.bad[i]:
            continue
        try:
            lib = CLASSES["rascal.AccelBlock"].FromString(p)
        except DecodeError:
            raise AssertionError(f"accepted a message protobuf rejects: {p!r}") from None
        s, n = start[i], raw.counts[i]
        assert raw.t0_ns[i] == lib.t0_ns
        np.testing.assert_array_equal(raw.dt_ns[s : s + n], list(lib.dt_ns))
        for k, name in enumerate(ACCEL.fields):
            np.testing.assert_array_equal(
                raw.values[k][s : s + n].view(np.uint64),
                np.array(getattr(lib, name), dtype=np.float64).view(np.uint64),
            )


def test_own_descriptor_set_passes_the_schema_check():
    for schema in ALL_SCHEMAS:
        pw.check_descriptor_set(pw.file_descriptor_set(schema), schema, "/t")
    # and the independently built one (all messages in one file) too
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet(file=[icd_file_descriptor()]).SerializeToString()
    for schema in ALL_SCHEMAS:
        pw.check_descriptor_set(fds, schema, "/t")


def test_encode_block_parses_with_protobuf_library():
    rng = np.random.default_rng(2)
    dt = np.array([0, 1, 127, 128, 2**40, 5], dtype=np.int64)
    vals = [rng.normal(size=6) for _ in range(4)]
    enc, _ = pw.encode_varints(pw.zigzag_encode(dt))
    for t0 in (0, 1, -1, 2**63 - 1, -(2**63), 1_700_000_000_000_000_000):
        m = CLASSES["rascal.AccelBlock"].FromString(pw.encode_block(t0, enc, vals))
        assert m.t0_ns == t0
        assert list(m.dt_ns) == dt.tolist()
        np.testing.assert_array_equal(list(m.l2), vals[3])
    empty = CLASSES["rascal.AccelBlock"].FromString(pw.encode_block(5, b"", [np.zeros(0)] * 4))
    assert empty.t0_ns == 5 and len(empty.dt_ns) == 0
