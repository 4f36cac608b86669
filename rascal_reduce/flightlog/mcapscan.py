"""A small, defensive MCAP record scanner (MCAP spec v0).

An MCAP file is ``MAGIC``, a sequence of records, ``MAGIC``. Every record is
``opcode: u8, length: u64 (little-endian), body: length bytes``, so a reader can walk the
file front to back and skip any record it does not need, including opcodes it does not
know. A Chunk record's body holds (possibly compressed) Schema, Channel and Message
records with the same framing.

This module parses the framing and the few record bodies the flight reader needs. It
is deliberately not the ``mcap`` package's reader: that one recovers nothing from a
truncated file when the file is seekable, reports a bad chunk CRC as a plain
``ValueError``, can fail with ``struct.error`` near a cut, and allocates whatever a chunk
header declares. Here every length is checked against the bytes that are really there
*before* anything is read or allocated, and the decompressors are bounded by the chunk's
declared ``uncompressed_size`` (which the caller caps).

Field layouts follow the MCAP specification (https://mcap.dev/spec); the ``mcap``
package's ``records.py`` has the same layouts.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import lz4.frame
import zstandard

#: what the parsers accept
Buffer = bytes | bytearray | memoryview

#: the 8 bytes an MCAP file starts and ends with
MAGIC = b"\x89MCAP0\r\n"

#: bytes of a record's framing: opcode u8 + body length u64
RECORD_HEAD = 9

#: a Message record's body starts with channel_id u16, sequence u32, log_time u64,
#: publish_time u64; the payload follows
MESSAGE_HEAD = 22

#: the summary section is only read ahead for channel definitions when it is this small
_MAX_SUMMARY_PEEK = 64 * 2**20


class Op(IntEnum):
    """MCAP record opcodes."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


class RecordError(Exception):
    """A record body that does not parse (internal; the reader turns it into a problem)."""


class ChunkError(Exception):
    """A chunk that cannot be used: bad CRC, failed or oversized decompression, ..."""


@dataclass(frozen=True)
class SchemaRecord:
    """MCAP Schema record: ``id u16, name str, encoding str, data bytes (u32 length)``."""

    id: int
    name: str
    encoding: str
    data: bytes = field(repr=False)


@dataclass(frozen=True)
class ChannelRecord:
    """MCAP Channel record: ``id u16, schema_id u16, topic str, message_encoding str,
    metadata map<str, str>``."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class MetadataRecord:
    """MCAP Metadata record: ``name str, metadata map<str, str>``."""

    name: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class ChunkHeader:
    """The fixed part of an MCAP Chunk record body.

    Layout: ``message_start_time u64, message_end_time u64, uncompressed_size u64,
    uncompressed_crc u32, compression str, records_length u64, records``.

    Attributes
    ----------
    message_start_time_ns, message_end_time_ns : int
        log_time range of the chunk's messages, ns.
    uncompressed_size : int
        Declared size of the records once decompressed, bytes.
    uncompressed_crc : int
        CRC-32 of the decompressed records; 0 means "not computed".
    compression : str
        ``""`` (none), ``"lz4"`` or ``"zstd"``.
    data_offset : int
        Offset of the (compressed) records from the start of the body, bytes.
    data_length : int
        Length of the (compressed) records, bytes.
    """

    message_start_time_ns: int
    message_end_time_ns: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_offset: int
    data_length: int


@dataclass(frozen=True)
class FooterRecord:
    """MCAP Footer record: ``summary_start u64, summary_offset_start u64, summary_crc u32``."""

    summary_start: int
    summary_offset_start: int
    summary_crc: int


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_HEAD = struct.Struct("<BQ")
_CHUNK_FIXED = struct.Struct("<QQQII")
_FOOTER = struct.Struct("<QQI")
_CHANNEL_IDS = struct.Struct("<HH")


def _string(buf: Buffer, pos: int, end: int) -> tuple[str, int]:
    """A ``u32``-length-prefixed UTF-8 string at ``pos``; returns it and the next offset."""
    if pos + 4 > end:
        raise RecordError(f"string length at offset {pos} runs past the record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise RecordError(f"string of {n} bytes at offset {pos} runs past the record")
    try:
        return bytes(buf[pos : pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError as exc:
        raise RecordError(f"string at offset {pos} is not UTF-8 ({exc.reason})") from None


def _string_map(buf: Buffer, pos: int, end: int) -> tuple[dict[str, str], int]:
    """A ``u32``-byte-length-prefixed ``map<string, string>`` at ``pos``."""
    if pos + 4 > end:
        raise RecordError(f"map length at offset {pos} runs past the record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    map_end = pos + n
    if map_end > end:
        raise RecordError(f"map of {n} bytes at offset {pos} runs past the record")
    out: dict[str, str] = {}
    while pos < map_end:
        key, pos = _string(buf, pos, map_end)
        value, pos = _string(buf, pos, map_end)
        out[key] = value
    return out, pos


def parse_schema(buf: Buffer, start: int, end: int) -> SchemaRecord:
    """Parse a Schema record body ``buf[start:end]``."""
    if start + 2 > end:
        raise RecordError("schema record shorter than its id")
    (schema_id,) = _U16.unpack_from(buf, start)
    name, pos = _string(buf, start + 2, end)
    encoding, pos = _string(buf, pos, end)
    if pos + 4 > end:
        raise RecordError("schema data length runs past the record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise RecordError(f"schema data of {n} bytes runs past the record")
    return SchemaRecord(schema_id, name, encoding, bytes(buf[pos : pos + n]))


def parse_channel(buf: Buffer, start: int, end: int) -> ChannelRecord:
    """Parse a Channel record body ``buf[start:end]``."""
    if start + 4 > end:
        raise RecordError("channel record shorter than its ids")
    channel_id, schema_id = _CHANNEL_IDS.unpack_from(buf, start)
    topic, pos = _string(buf, start + 4, end)
    encoding, pos = _string(buf, pos, end)
    metadata, pos = _string_map(buf, pos, end)
    return ChannelRecord(channel_id, schema_id, topic, encoding, metadata)


def parse_metadata(buf: Buffer, start: int, end: int) -> MetadataRecord:
    """Parse a Metadata record body ``buf[start:end]``."""
    name, pos = _string(buf, start, end)
    metadata, pos = _string_map(buf, pos, end)
    return MetadataRecord(name, metadata)


def parse_footer(buf: Buffer, start: int, end: int) -> FooterRecord:
    """Parse a Footer record body ``buf[start:end]``."""
    if start + _FOOTER.size > end:
        raise RecordError("footer record shorter than 20 bytes")
    return FooterRecord(*_FOOTER.unpack_from(buf, start))


def parse_chunk_header(buf: Buffer, start: int, end: int) -> ChunkHeader:
    """Parse the fixed part of a Chunk record body; ``end`` is where the body ends.

    Only the header bytes need to be present in ``buf``; the records themselves are
    located by ``data_offset`` / ``data_length`` (relative to ``start``).
    """
    if start + _CHUNK_FIXED.size > min(end, len(buf)):
        raise RecordError("chunk header shorter than 32 bytes")
    t_start, t_end, usize, crc, n = _CHUNK_FIXED.unpack_from(buf, start)
    pos = start + _CHUNK_FIXED.size
    if pos + n + 8 > end or pos + n + 8 > len(buf):
        raise RecordError(f"chunk compression name of {n} bytes runs past the record")
    compression = bytes(buf[pos : pos + n]).decode("utf-8", errors="replace")
    pos += n
    (data_length,) = _U64.unpack_from(buf, pos)
    pos += 8
    if pos + data_length > end:
        raise RecordError(
            f"chunk records of {data_length} bytes run past the chunk record "
            f"({end - pos} bytes left)"
        )
    return ChunkHeader(t_start, t_end, usize, crc, compression, pos - start, data_length)


def iter_records(buf: Buffer, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Walk the records of ``buf[start:end]``.

    Yields
    ------
    (opcode, body_start, body_end) : tuple of int
        Offsets into ``buf``.

    Raises
    ------
    RecordError
        When a record header or body runs past ``end``; its ``args[1]`` is the offset
        of that record.
    """
    pos = start
    while pos < end:
        if pos + RECORD_HEAD > end:
            raise RecordError(f"record header at offset {pos} runs past the end", pos)
        op, n = _HEAD.unpack_from(buf, pos)
        body = pos + RECORD_HEAD
        if body + n > end:
            raise RecordError(f"record (opcode {op:#04x}) at offset {pos} runs past the end", pos)
        yield op, body, body + n
        pos = body + n


# --------------------------------------------------------------------------------------
# chunk decompression


def decompress_chunk(header: ChunkHeader, data: Buffer) -> bytes:
    """Decompress a chunk's records and check them against the header.

    The output can never exceed ``header.uncompressed_size`` (the caller caps that before
    calling): zstd is checked against the frame's declared content size and decoded with
    ``max_output_size``, lz4 with ``max_length``.

    Parameters
    ----------
    header : ChunkHeader
    data : bytes-like, shape (header.data_length,)
        The compressed records.

    Returns
    -------
    bytes
        The records, exactly ``uncompressed_size`` bytes, CRC-checked when the CRC is
        nonzero.

    Raises
    ------
    ChunkError
        Unsupported compression, a decompressor error, a size different from the declared
        one, or a CRC mismatch.
    """
    size = header.uncompressed_size
    comp = header.compression
    if comp == "":
        out = bytes(data)
    elif comp == "zstd":
        out = _unzstd(data, size)
    elif comp == "lz4":
        out = _unlz4(data, size)
    else:
        raise ChunkError(f"unsupported chunk compression {comp!r}")
    check_records(header, out)
    return out


def check_records(header: ChunkHeader, records: Buffer) -> None:
    """Check decompressed chunk records against the header's size and (nonzero) CRC.

    Raises
    ------
    ChunkError
        On a size or CRC mismatch.
    """
    size = header.uncompressed_size
    if len(records) != size:
        raise ChunkError(f"records are {len(records)} bytes, the chunk declares {size}")
    if header.uncompressed_crc:
        crc = zlib.crc32(records)
        if crc != header.uncompressed_crc:
            raise ChunkError(
                f"uncompressed CRC mismatch (computed {crc:#010x}, "
                f"stored {header.uncompressed_crc:#010x})"
            )


def _unzstd(data: Buffer, size: int) -> bytes:
    try:
        content = zstandard.frame_content_size(data)
    except zstandard.ZstdError as exc:
        raise ChunkError(f"zstd frame header is damaged ({exc})") from None
    if content > size:  # -1: not declared in the frame
        raise ChunkError(f"zstd frame declares {content} bytes, the chunk declares {size}")
    try:
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if len(out) < size:
            # several frames back to back: decode across frames, still bounded by size
            reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
            out = reader.read(size)
    except zstandard.ZstdError as exc:
        raise ChunkError(f"zstd decompression failed ({exc})") from None
    return out


def _unlz4(data: Buffer, size: int) -> bytes:
    dec = lz4.frame.LZ4FrameDecompressor()
    try:
        out = dec.decompress(data, max_length=size)
    except RuntimeError as exc:
        raise ChunkError(f"lz4 decompression failed ({exc})") from None
    if not dec.eof:
        raise ChunkError(f"lz4 frame does not end within the declared {size} bytes")
    return out


def decompress_partial(header: ChunkHeader, data: Buffer) -> bytes:
    """Decompress what can be decompressed of a chunk cut short by the end of the file.

    Parameters
    ----------
    header : ChunkHeader
    data : bytes-like
        The first bytes of the compressed records (fewer than ``header.data_length``).

    Returns
    -------
    bytes
        At most ``header.uncompressed_size`` bytes of records; no CRC can be checked. Empty
        when nothing could be decompressed.
    """
    size = header.uncompressed_size
    try:
        if header.compression == "":
            return bytes(data[:size])
        if header.compression == "zstd":
            reader = zstandard.ZstdDecompressor().stream_reader(bytes(data))
            return reader.read(size) or b""
        if header.compression == "lz4":
            return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
    except (zstandard.ZstdError, RuntimeError, OSError):
        return b""
    return b""


# --------------------------------------------------------------------------------------
# top-level streaming over a file


class RecordHead(NamedTuple):
    """Framing of one top-level record.

    Attributes
    ----------
    opcode : int
    offset : int
        File offset of the record (its opcode byte).
    body_offset : int
        File offset of the body.
    length : int
        Declared body length, bytes.
    complete : bool
        Whether the whole body is in the file (False: the file ends inside it).
    """

    opcode: int
    offset: int
    body_offset: int
    length: int
    complete: bool


class TruncatedRecord(Exception):
    """The file ends inside a record header; ``args[0]`` is the record's offset."""


class RecordStream:
    """Front-to-back reader of top-level records from a binary file of known size.

    Nothing is read that is not asked for: bodies are read with :meth:`read` (only when the
    caller has checked they fit) or skipped with :meth:`skip`, so an Attachment or a record
    with an absurd length costs nothing.

    Parameters
    ----------
    f : binary file
        Positioned just after the leading magic.
    size : int
        File size, bytes.
    """

    def __init__(self, f: io.BufferedIOBase, size: int) -> None:
        self._f = f
        self.size = size
        self.pos = f.tell()

    def next_head(self) -> RecordHead | None:
        """The next record's framing, or ``None`` at the exact end of the file.

        Raises
        ------
        TruncatedRecord
            If fewer than 9 bytes are left.
        """
        if self.pos >= self.size:
            return None
        if self.pos + RECORD_HEAD > self.size:
            raise TruncatedRecord(self.pos)
        raw = self._f.read(RECORD_HEAD)
        if len(raw) < RECORD_HEAD:
            raise TruncatedRecord(self.pos)
        op, n = _HEAD.unpack(raw)
        offset = self.pos
        self.pos += RECORD_HEAD
        return RecordHead(op, offset, self.pos, n, self.pos + n <= self.size)

    def read(self, n: int) -> bytes:
        """Read ``n`` bytes (the caller checked that they are in the file)."""
        out = self._f.read(n)
        self.pos += len(out)
        return out

    def readinto(self, buf: memoryview) -> int:
        """Read ``len(buf)`` bytes into ``buf`` (the caller checked they are in the file)."""
        got = self._f.readinto(buf)
        self.pos += got
        return got

    def skip(self, n: int) -> None:
        """Skip ``n`` bytes without reading them."""
        self._f.seek(n, 1)
        self.pos += n

    def remaining(self) -> int:
        """Bytes from the current position to the end of the file."""
        return self.size - self.pos


def read_summary_definitions(
    f: io.BufferedIOBase, size: int
) -> tuple[list[SchemaRecord], list[ChannelRecord]]:
    """Schemas and channels repeated in the summary section, best effort.

    Reads the footer at the end of the file and, when it points to a summary section of
    sane size, the Schema and Channel records in it. The flight reader registers them
    before its front-to-back scan, so the messages of a chunk survive a damaged earlier
    chunk that carried their channel definitions. Anything unexpected (no footer, a cut
    file, a damaged summary) returns what was found so far, possibly nothing. Leaves the
    file position undefined.
    """
    schemas: list[SchemaRecord] = []
    channels: list[ChannelRecord] = []
    footer_len = RECORD_HEAD + _FOOTER.size
    if size < 2 * len(MAGIC) + footer_len:
        return schemas, channels
    footer_at = size - len(MAGIC) - footer_len
    f.seek(footer_at)
    tail = f.read(footer_len + len(MAGIC))
    if tail[-len(MAGIC) :] != MAGIC or tail[0] != Op.FOOTER:
        return schemas, channels
    try:
        footer = parse_footer(tail, RECORD_HEAD, footer_len)
    except RecordError:
        return schemas, channels
    start = footer.summary_start
    if not (len(MAGIC) <= start < footer_at) or footer_at - start > _MAX_SUMMARY_PEEK:
        return schemas, channels
    f.seek(start)
    summary = f.read(footer_at - start)
    try:
        for op, body, end in iter_records(summary, 0, len(summary)):
            if op == Op.SCHEMA:
                schemas.append(parse_schema(summary, body, end))
            elif op == Op.CHANNEL:
                channels.append(parse_channel(summary, body, end))
    except RecordError:
        pass
    return schemas, channels
