"""Protobuf layout of the ICD blocks: schema building, schema checks, fast wire coding.

The ICD (section 3) fixes the protobuf layout of every block message::

    message AccelBlock {            // package rascal, proto3
      int64  t0_ns = 1;             // ns since the Unix epoch
      repeated sint64 dt_ns = 2;    // ns from t0_ns, zigzag varints
      repeated double f1 = 3;       // value fields in ICD order: 3, 4, ...
      repeated double f2 = 4;
      ...
    }

Because the layout is fixed, the reader does not go through the generic protobuf runtime
(one Python object per message and per value). :func:`decode_blocks` parses the wire format
of a whole batch of messages at once in numpy: it steps through the fields of all messages
"in lockstep" (one numpy pass per field position, about six per batch), gathers the byte
ranges of each field with one join, reads packed doubles with ``np.frombuffer`` and decodes
all zigzag varints of ``dt_ns`` vectorised. Packed and unpacked repeated encodings are both
accepted (unpacked ones take more lockstep passes), unknown fields are skipped, a proto3
field left out decodes to its default (``t0_ns = 0``, empty arrays).

The writer side (:func:`encode_varints`, :func:`encode_block`) hand-encodes the same layout,
and :func:`file_descriptor_set` builds the schema data the MCAP file embeds, which the
standard protobuf machinery decodes messages with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.message import DecodeError
from numpy.lib.stride_tricks import as_strided

from rascal_reduce.core.errors import FlightLogError
from rascal_reduce.flightlog.schemas import BlockSchema

_FDP = descriptor_pb2.FieldDescriptorProto

#: field number of ``t0_ns`` and of ``dt_ns``; value fields start at ``FIRST_VALUE_FIELD``
T0_FIELD = 1
DT_FIELD = 2
FIRST_VALUE_FIELD = 3

_WT_VARINT = 0
_WT_I64 = 1
_WT_LEN = 2
_WT_I32 = 5

_AR10 = np.arange(10, dtype=np.int64)
_SHIFT7 = (7 * np.arange(10)).astype(np.uint64)
_U1 = np.uint64(1)
_U7F = np.uint64(0x7F)


# --------------------------------------------------------------------------------------
# schema data


def proto_file_name(schema: BlockSchema) -> str:
    """Name of the ``.proto`` file that defines ``schema`` in the embedded descriptor set."""
    return f"rascal/{schema.short_name}.proto"


def file_descriptor_set(schema: BlockSchema) -> bytes:
    """Serialized ``FileDescriptorSet`` defining one ICD block message.

    Parameters
    ----------
    schema : BlockSchema
        The ICD schema, e.g. :data:`~rascal_reduce.flightlog.schemas.ACCEL`.

    Returns
    -------
    bytes
        A ``google.protobuf.FileDescriptorSet`` with one proto3 file in package ``rascal``
        holding the message ``schema.name``: ``int64 t0_ns = 1``,
        ``repeated sint64 dt_ns = 2`` and one ``repeated double`` per value field, numbered
        3, 4, ... in ICD order. This is the MCAP schema data of a protobuf channel.
    """
    package, short = schema.name.split(".", 1)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=proto_file_name(schema), package=package, syntax="proto3"
    )
    msg = fdp.message_type.add(name=short)
    msg.field.add(name="t0_ns", number=T0_FIELD, type=_FDP.TYPE_INT64, label=_FDP.LABEL_OPTIONAL)
    msg.field.add(name="dt_ns", number=DT_FIELD, type=_FDP.TYPE_SINT64, label=_FDP.LABEL_REPEATED)
    for i, name in enumerate(schema.fields):
        msg.field.add(
            name=name,
            number=FIRST_VALUE_FIELD + i,
            type=_FDP.TYPE_DOUBLE,
            label=_FDP.LABEL_REPEATED,
        )
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


def _find_message(
    fds: descriptor_pb2.FileDescriptorSet, full_name: str
) -> descriptor_pb2.DescriptorProto | None:
    for fd in fds.file:
        prefix = f"{fd.package}." if fd.package else ""
        stack = [(prefix + m.name, m) for m in fd.message_type]
        while stack:
            name, m = stack.pop()
            if name == full_name:
                return m
            stack.extend((f"{name}.{n.name}", n) for n in m.nested_type)
    return None


def check_descriptor_set(data: bytes, schema: BlockSchema, topic: str) -> None:
    """Check that embedded protobuf schema data carries the ICD layout of ``schema``.

    Parameters
    ----------
    data : bytes
        The MCAP schema data: a serialized ``FileDescriptorSet``.
    schema : BlockSchema
        The ICD schema the topic must carry.
    topic : str
        Topic name, for the error message.

    Raises
    ------
    FlightLogError
        If the data does not parse, lacks the message, or one of the ICD fields has the
        wrong number, type or label. Extra fields are allowed (the reader skips them).
    """
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(data))
    except (DecodeError, ValueError) as exc:
        raise FlightLogError(
            f"topic {topic!r}: protobuf schema data is not a FileDescriptorSet ({exc})"
        ) from None
    msg = _find_message(fds, schema.name)
    if msg is None:
        raise FlightLogError(
            f"topic {topic!r}: protobuf FileDescriptorSet does not define {schema.name!r}"
        )
    by_number = {f.number: f for f in msg.field}
    expected = [
        ("t0_ns", T0_FIELD, _FDP.TYPE_INT64, False),
        ("dt_ns", DT_FIELD, _FDP.TYPE_SINT64, True),
    ]
    expected += [
        (name, FIRST_VALUE_FIELD + i, _FDP.TYPE_DOUBLE, True)
        for i, name in enumerate(schema.fields)
    ]
    for name, number, ftype, repeated in expected:
        want = f"{'repeated ' if repeated else ''}{_type_name(ftype)} {name} = {number}"
        got = by_number.get(number)
        if got is None:
            raise FlightLogError(
                f"topic {topic!r}: protobuf message {schema.name} has no field {number}; "
                f"expected '{want}'"
            )
        is_repeated = got.label == _FDP.LABEL_REPEATED
        if got.name != name or got.type != ftype or is_repeated != repeated:
            shown = repr(got.name)[1:-1]  # from the file: no control characters in a message
            have = f"{'repeated ' if is_repeated else ''}{_type_name(got.type)} {shown}"
            raise FlightLogError(
                f"topic {topic!r}: protobuf field {number} of {schema.name} is '{have}'; "
                f"expected '{want}'"
            )


def _type_name(ftype: int) -> str:
    name = _FDP.Type.Name(ftype) if ftype in _FDP.Type.values() else str(ftype)
    return name.removeprefix("TYPE_").lower()


# --------------------------------------------------------------------------------------
# encoding (writer side)


def zigzag_encode(v: np.ndarray) -> np.ndarray:
    """Zigzag-map signed integers to unsigned (protobuf ``sint64``).

    Parameters
    ----------
    v : ndarray of int64, shape (n,)

    Returns
    -------
    ndarray of uint64, shape (n,)
        ``(v << 1) ^ (v >> 63)``.
    """
    v = np.asarray(v, dtype=np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def zigzag_decode(z: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zigzag_encode`: uint64 (n,) to int64 (n,)."""
    z = np.asarray(z, dtype=np.uint64)
    return ((z >> _U1) ^ (np.uint64(0) - (z & _U1))).view(np.int64)


def encode_varints(u: np.ndarray) -> tuple[bytes, np.ndarray]:
    """Encode unsigned integers as consecutive protobuf varints, vectorised.

    Parameters
    ----------
    u : ndarray of uint64, shape (n,)

    Returns
    -------
    data : bytes
        The ``n`` varints back to back.
    n_bytes : ndarray of int64, shape (n,)
        Length of each varint (1..10), so ``np.cumsum`` gives the boundaries.
    """
    u = np.asarray(u, dtype=np.uint64)
    n_bytes = np.ones(u.size, dtype=np.int64)
    for k in range(1, 10):
        n_bytes += u >= (np.uint64(1) << np.uint64(7 * k))
    start = np.cumsum(n_bytes) - n_bytes
    out = np.empty(int(n_bytes.sum()), dtype=np.uint8)
    for j in range(int(n_bytes.max(initial=0))):
        sel = np.flatnonzero(n_bytes > j)
        group = ((u[sel] >> np.uint64(7 * j)) & _U7F).astype(np.uint8)
        group[n_bytes[sel] > j + 1] |= 0x80
        out[start[sel] + j] = group
    return out.tobytes(), n_bytes


def encode_varint(value: int) -> bytes:
    """One protobuf varint; negative ``int64`` values take ten bytes (two's complement)."""
    if value < 0:
        value += 1 << 64
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def encode_block(t0_ns: int, dt_varints: bytes, values: Sequence[np.ndarray]) -> bytes:
    """Hand-encode one ICD block message.

    Parameters
    ----------
    t0_ns : int
        Time of the first sample, ns since the Unix epoch (field 1, varint).
    dt_varints : bytes
        The block's ``dt_ns`` already zigzag-varint encoded (see :func:`encode_varints`),
        written as packed field 2.
    values : sequence of ndarray of float64, each shape (n,)
        Value fields in ICD order, written as packed doubles, fields 3, 4, ...

    Returns
    -------
    bytes
        The serialized message. Empty packed fields are left out, as proto3 does.
    """
    parts = [b"\x08", encode_varint(int(t0_ns))]
    if dt_varints:
        parts += [b"\x12", encode_varint(len(dt_varints)), dt_varints]
    for i, v in enumerate(values):
        if len(v):
            raw = np.ascontiguousarray(v, dtype="<f8").tobytes()
            parts += [
                encode_varint(((FIRST_VALUE_FIELD + i) << 3) | _WT_LEN),
                encode_varint(len(raw)),
                raw,
            ]
    return b"".join(parts)


# --------------------------------------------------------------------------------------
# decoding (reader side)


@dataclass(frozen=True)
class RawBlocks:
    """A batch of decoded blocks, before the reader's sample checks.

    Attributes
    ----------
    t0_ns : ndarray of int64, shape (n_blocks,)
        Each block's ``t0_ns``.
    counts : ndarray of int64, shape (n_blocks,)
        Samples per block; 0 for a malformed block.
    dt_ns : ndarray of int64, shape (counts.sum(),)
        All blocks' ``dt_ns`` back to back.
    values : list of ndarray of float64, each shape (counts.sum(),)
        Value fields in ICD order, back to back like ``dt_ns``.
    bad : ndarray of bool, shape (n_blocks,)
        Blocks that are malformed (wire errors, array lengths that disagree); their
        samples are not in ``dt_ns`` / ``values``.
    """

    t0_ns: np.ndarray
    counts: np.ndarray
    dt_ns: np.ndarray
    values: list[np.ndarray]
    bad: np.ndarray


def _varints_at(
    u8: np.ndarray, p: np.ndarray, lim: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode one varint at each position ``p`` (int64 (k,)), none reaching ``lim``.

    Returns ``(value uint64 (k,), n_bytes int64 (k,), ok bool (k,))``. Requires
    ``p < lim <= u8.size``.
    """
    b0 = u8[p]
    if not (b0 & 0x80).any():
        return b0.astype(np.uint64), np.ones(p.size, dtype=np.int64), np.ones(p.size, dtype=bool)
    b = _rows(u8, p, 10)
    cont = b >= 0x80
    term = np.argmin(cont, axis=1)
    ok = ~cont[np.arange(p.size), term]
    n = term + 1
    ok &= (p + n) <= lim
    keep = _AR10[None, :] <= term[:, None]
    v = (((b & 0x7F).astype(np.uint64) << _SHIFT7) * keep).sum(axis=1, dtype=np.uint64)
    return v, n, ok


def decode_varint_stream(u8: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
    """Decode a byte string of back-to-back varints, vectorised.

    Parameters
    ----------
    u8 : ndarray of uint8, shape (n_bytes,)
        Varints back to back; the last byte must end a varint (high bit clear) and no
        varint may be longer than 10 bytes (the caller checks both).
    last : ndarray of int64, shape (n_varints,), optional
        Index of each varint's last byte (``np.flatnonzero(u8 < 0x80)``), if known.

    Returns
    -------
    ndarray of uint64, shape (n_varints,)
    """
    if last is None:
        last = np.flatnonzero(u8 < 0x80)
    if last.size == u8.size:  # all one-byte varints
        return u8.astype(np.uint64)
    first = np.empty_like(last)
    if last.size:
        first[0] = 0
        first[1:] = last[:-1] + 1
    n = last - first + 1
    out = np.empty(last.size, dtype=np.uint64)
    low = (u8 & 0x7F).astype(np.uint64)
    # group varints by length; per length present, one gather per byte position
    for L in range(1, int(n.max(initial=0)) + 1):
        sel = np.flatnonzero(n == L)
        if not sel.size:
            continue
        f = first[sel]
        acc = low[f]
        for j in range(1, L):
            acc |= low[f + j] << _SHIFT7[j]
        out[sel] = acc
    return out


def unaligned_view(buf: Any, dtype: str) -> np.ndarray:
    """A view of ``buf`` with one 8-byte ``dtype`` element starting at *every* byte.

    ``unaligned_view(buf, "<f8")[i]`` is the little-endian double in bytes ``i .. i+7``,
    so a fancy index gathers values at arbitrary byte offsets in one numpy call.
    """
    n = len(buf) if not isinstance(buf, np.ndarray) else buf.size
    return np.ndarray((max(n - 7, 0),), dtype=dtype, buffer=buf, offset=0, strides=(1,))


def _rows(u8: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """The ``width`` bytes from each offset in ``starts``: uint8 (k, width), zero past the end.

    One fancy index over a (n_bytes, width) strided view of ``u8``, which copies whole
    rows (several times faster than gathering byte by byte).
    """
    n = u8.size
    k = starts.size
    if n >= width:
        view = as_strided(u8, shape=(n - width + 1, width), strides=(1, 1), writeable=False)
        inside = starts <= n - width
        if bool(inside.all()):
            return view[starts]
        out = np.zeros((k, width), dtype=np.uint8)
        out[inside] = view[starts[inside]]
    else:
        inside = np.zeros(k, dtype=bool)
        out = np.zeros((k, width), dtype=np.uint8)
    if not inside.all():
        idx = starts[~inside, None] + np.arange(width)
        out[~inside] = np.where(idx < n, u8[np.minimum(idx, n - 1)], 0)
    return out


def _gather(u8: np.ndarray, starts: np.ndarray, counts: np.ndarray, itemsize: int) -> np.ndarray:
    """The byte ranges ``[starts, starts + itemsize * counts)`` of ``u8``, back to back.

    Returns uint8 (itemsize * counts.sum(),). Rows of the longest range are gathered
    and the unused tail of each row masked off; when the ranges differ too much in
    length for that to pay, byte offsets are built and gathered one by one.
    """
    if not counts.size:
        return np.zeros(0, dtype=np.uint8)
    c_max = int(counts.max())
    c_min = int(counts.min())
    if c_max == 0:
        return np.zeros(0, dtype=np.uint8)
    if c_max == c_min:
        return _rows(u8, starts, itemsize * c_max).ravel()
    if c_max <= 2 * c_min + 8:
        m = _rows(u8, starts, itemsize * c_max)
        keep = np.arange(itemsize * c_max) < (itemsize * counts)[:, None]
        return m[keep]
    lens = itemsize * counts
    before = np.cumsum(lens) - lens
    idx = np.repeat(starts - before, lens)
    idx += np.arange(idx.size, dtype=np.int64)
    return u8[idx]


def decode_payloads(payloads: Sequence[bytes | memoryview], n_values: int) -> RawBlocks:
    """:func:`decode_blocks` over separate payloads (joins them first)."""
    blob = b"".join(payloads)
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    ends = np.cumsum(lengths)
    return decode_blocks(np.frombuffer(blob, dtype=np.uint8), ends - lengths, ends, n_values)


def decode_blocks(u8: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_values: int) -> RawBlocks:
    """Decode a batch of protobuf ICD block messages in bulk.

    Parameters
    ----------
    u8 : ndarray of uint8, shape (n_bytes,)
        A buffer holding the serialized messages (e.g. decompressed chunks).
    starts, ends : ndarray of int64, shape (n_blocks,)
        Byte range of each message of one topic in ``u8``, in file order.
    n_values : int
        Number of value fields of the topic's schema (fields 3 .. 2 + n_values).

    Returns
    -------
    RawBlocks
        ``t0_ns``, per-block sample counts, the concatenated ``dt_ns`` and value arrays
        (copies: nothing refers to ``u8`` afterwards), and which blocks were malformed
        (wrong wire types, fields running past the message, a varint over 10 bytes, a
        value array whose length differs from ``dt_ns``).
    """
    m = starts.size
    bad = np.zeros(m, dtype=bool)
    msg, fld, wts, f_starts, lens, vals = _lockstep_fields(u8, starts, ends, bad, 2 + n_values)

    # field 1: t0_ns, an int64 varint; the last occurrence wins (protobuf rule)
    t0 = np.zeros(m, dtype=np.int64)
    s1 = fld == T0_FIELD
    bad[msg[s1 & (wts != _WT_VARINT)]] = True
    s1 &= wts == _WT_VARINT
    t0[msg[s1]] = vals[s1].view(np.int64)

    # field 2: dt_ns, zigzag varints, packed (wire type 2) or not (wire type 0: the range
    # kept for it is the varint itself, so both kinds gather into one varint stream)
    s2 = fld == DT_FIELD
    wrong = s2 & (wts != _WT_VARINT) & (wts != _WT_LEN)
    bad[msg[wrong]] = True
    s2 &= ~wrong
    # fields 3..: doubles, packed (wire type 2, length a multiple of 8) or not (type 1)
    s_val = []
    for i in range(n_values):
        sf = fld == FIRST_VALUE_FIELD + i
        wrong = sf & ~((wts == _WT_I64) | ((wts == _WT_LEN) & (lens % 8 == 0)))
        bad[msg[wrong]] = True
        s_val.append(sf & ~wrong)

    dt_u8, dt_last, counts = _dt_stream(u8, msg, f_starts, lens, s2, m, bad)
    for sf in s_val:
        n_f = np.bincount(msg[sf], weights=lens[sf] // 8, minlength=m).astype(np.int64)
        bad |= n_f != counts
    if bad.any():
        good = ~bad[msg]
        s2 &= good
        s_val = [sf & good for sf in s_val]
        dt_u8, dt_last, counts = _dt_stream(u8, msg, f_starts, lens, s2, m, None)
    dt = zigzag_decode(decode_varint_stream(dt_u8, dt_last))
    values = [
        _gather(u8, f_starts[sf], lens[sf] // 8, 8).view("<f8").astype(np.float64, copy=False)
        for sf in s_val
    ]
    return RawBlocks(t0, counts, dt, values, bad)


def _lockstep_fields(
    u8: np.ndarray, pos: np.ndarray, ends: np.ndarray, bad: np.ndarray, max_field: int
) -> tuple[np.ndarray, ...]:
    """Split every message into fields, one numpy pass per field position.

    ``pos`` / ``ends`` (int64 (m,)) bound each message in ``u8``; messages with wire
    errors are flagged in ``bad`` (in place). Returns, for each field occurrence with a
    number in ``1..max_field``, sorted message-major in occurrence order:
    ``(msg, field, wire_type, start, length, varint_value)``. For wire type 0 the range
    ``[start, start + length)`` is the varint itself.
    """
    pos = pos.copy()
    e_parts: list[tuple[np.ndarray, ...]] = []
    act = np.flatnonzero(pos < ends)
    while act.size:
        p = pos[act]
        lim = ends[act]
        tag, tag_n, ok = _varints_at(u8, p, lim)
        ok &= (tag_n <= 5) & (tag < np.uint64(1 << 32))  # a tag is a 32-bit varint
        p = p + tag_n
        field = (tag >> np.uint64(3)).astype(np.int64)
        wt = (tag & np.uint64(7)).astype(np.int64)
        inside = p < lim  # every wire type needs at least one byte of value
        ok &= inside & (field > 0)
        ok &= (wt == _WT_VARINT) | (wt == _WT_I64) | (wt == _WT_LEN) | (wt == _WT_I32)
        start = p.copy()
        length = np.zeros(act.size, dtype=np.int64)
        val = np.zeros(act.size, dtype=np.uint64)
        sel = np.flatnonzero((wt == _WT_VARINT) & inside)
        if sel.size:
            v, n, okv = _varints_at(u8, p[sel], lim[sel])
            val[sel] = v
            length[sel] = n
            ok[sel] &= okv
        length[wt == _WT_I64] = 8
        length[wt == _WT_I32] = 4
        sel = np.flatnonzero((wt == _WT_LEN) & inside)
        if sel.size:
            L, n, okl = _varints_at(u8, p[sel], lim[sel])
            room = np.maximum(lim[sel] - p[sel] - n, 0).astype(np.uint64)
            okl &= L <= room
            start[sel] += n
            length[sel] = np.where(okl, L, 0).astype(np.int64)
            ok[sel] &= okl
        new_pos = start + length
        ok &= new_pos <= lim
        keep = ok & (field <= max_field)
        if keep.any():
            e_parts.append((act[keep], field[keep], wt[keep], start[keep], length[keep], val[keep]))
        if not ok.all():
            bad[act[~ok]] = True
            new_pos[~ok] = lim[~ok]
        pos[act] = new_pos
        act = act[new_pos < lim]
    if not e_parts:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z, z, z, np.zeros(0, dtype=np.uint64)
    cols = [np.concatenate(c) for c in zip(*e_parts, strict=True)]
    order = np.argsort(cols[0], kind="stable")
    return tuple(c[order] for c in cols)


def _dt_stream(
    u8: np.ndarray,
    msg: np.ndarray,
    starts: np.ndarray,
    lens: np.ndarray,
    sel: np.ndarray,
    m: int,
    bad: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gather the selected ``dt_ns`` ranges into one varint stream and count per message.

    Returns ``(stream uint8, index of each varint's last byte, counts int64 (m,))``. With
    ``bad`` given, flags messages whose ranges do not end a varint or hold one over 10
    bytes (the count of such a message is then meaningless, the caller gathers again).
    """
    d_msg = msg[sel]
    d_len = lens[sel]
    if not d_msg.size:
        z = np.zeros(0, dtype=np.int64)
        return np.zeros(0, dtype=np.uint8), z, np.zeros(m, dtype=np.int64)
    stream = _gather(u8, starts[sel], d_len, 1)
    last = np.flatnonzero(stream < 0x80)
    e_end = np.cumsum(d_len)
    # varints completed inside each range: terminators before its end minus before its start
    n_in = np.searchsorted(last, e_end, side="left") - np.searchsorted(
        last, e_end - d_len, side="left"
    )
    counts = np.bincount(d_msg, weights=n_in, minlength=m).astype(np.int64)
    if bad is not None and stream.size:
        unterminated = (d_len > 0) & (stream[np.maximum(e_end - 1, 0)] >= 0x80)
        bad[d_msg[unterminated]] = True
        v_len = np.diff(last, prepend=-1)
        if v_len.size and v_len.max() > 10:
            where = last[v_len > 10]
            bad[d_msg[np.searchsorted(e_end, where, side="right")]] = True
    return stream, last, counts
