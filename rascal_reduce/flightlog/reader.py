"""Read a RASCAL flight log (MCAP, ICD section 3) into arrays.

:func:`read_flight` walks the file once, front to back, with the record scanner of
:mod:`~rascal_reduce.flightlog.mcapscan`, and decodes each ICD topic's blocks in bulk:
one batch per topic per 16 MiB of decompressed records, one numpy array per field per
batch, no Python loop per value (:mod:`~rascal_reduce.flightlog.protowire` for
protobuf, :func:`decode_json_blocks` for JSON).
It accepts every MCAP layout (chunked or not; chunks uncompressed, lz4 or zstd; with or
without a summary section) and both ICD encodings (JSON and protobuf).

Damage is recovered from where the data allow it and reported in the result
(:attr:`Flight.truncated`, :attr:`Flight.lost_spans_ns`, :attr:`Flight.problems`) and in
log warnings; see ``docs/flightlog.md`` for the rules. The library never prints.

With more than one worker (the default: one per CPU), an intact chunked file whose
summary defines its channels is decoded in parallel (:func:`start_read`): this process
walks the top-level records, forked workers decode contiguous groups of chunks with the
same code, and the groups are appended per topic in file order. A file that is damaged
or unusual in any way is read by the serial reader, so both give identical results.
"""

from __future__ import annotations

import hashlib
import io
import logging
import mmap
import os
import stat
import struct
import threading
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from itertools import chain, compress
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import numpy as np
import orjson

from rascal_reduce.core.errors import FlightLogError, NoICDTopicsError
from rascal_reduce.core.processes import (
    InterruptGuard,
    Progress,
    can_fork,
    fork_map,
    forking,
    resolve_workers,
)
from rascal_reduce.core.spill import Appender, Spill, release_mapped
from rascal_reduce.flightlog import mcapscan, protowire
from rascal_reduce.flightlog.mcapscan import (
    MAGIC,
    MESSAGE_HEAD,
    RECORD_HEAD,
    ChannelRecord,
    ChunkError,
    Op,
    RecordError,
    RecordHead,
    RecordStream,
    SchemaRecord,
    TruncatedRecord,
)
from rascal_reduce.flightlog.schemas import (
    FLIGHT_METADATA_NAME,
    IMPORT_METADATA_NAME,
    BlockSchema,
    schema_for_topic,
)

logger = logging.getLogger(__name__)

#: default cap on one chunk's declared uncompressed size (and compressed size), bytes
DEFAULT_MAX_CHUNK_BYTES = 512 * 2**20

#: a value with ``|v|`` above this is not a measurement: it is made NaN and counted
ABSURD_ABS_VALUE = 1e15

#: decompressed records are collected in a window of this size; when it is full, every
#: topic's messages in it are decoded in one batch per topic and the window is reused
_WINDOW_BYTES = 16 * 2**20

#: a parallel read gives each worker task a contiguous group of chunks holding about this
#: many decompressed bytes (about one window); a file with less is read serially
_GROUP_BYTES = 16 * 2**20

#: a parallel read's workers decode JSON in windows of this size: the batches' Python
#: objects then stay in cache (about 15 % faster than 16 MiB, measured); protobuf's
#: vectorised decode prefers the full window
_JSON_WORKER_WINDOW_BYTES = 4 * 2**20

#: cap on the shared memory one task's arrays travel back in (a bigger result is pickled)
_MAX_SLOT_BYTES = 256 * 2**20
#: a spilled column's staging buffer (_SpillColumn)
_STAGE_BYTES = 256 * 2**10
_ALIGN = 64

_INT64_MAX = np.iinfo(np.int64).max
_HEAD = struct.Struct("<BQ")
_HEAD_CH = struct.Struct("<BQH")  # record framing + a Message's channel id
_U16 = struct.Struct("<H")
_CHUNK_FIXED = 32  # times u64 x2, size u64, crc u32, compression-name length u32


@dataclass(frozen=True)
class TopicData:
    """The decoded samples of one ICD topic.

    Attributes
    ----------
    topic : str
        e.g. ``"/blade/1/accel"``.
    schema_name : str
        e.g. ``"rascal.AccelBlock"``.
    message_encoding : str
        ``"json"`` or ``"protobuf"`` (comma-joined if channels of the topic differ).
    t_ns : ndarray of int64, shape (n,)
        Sample times, ns since the Unix epoch: ``t0_ns + dt_ns`` of each sample, blocks
        in ``t0_ns`` order. Strictly increasing: duplicate blocks and samples that
        overlap earlier ones are dropped (see ``n_duplicate_blocks``,
        ``n_overlap_samples``).
    fields : dict of str to ndarray of float64, each shape (n,)
        Value arrays in ICD order (SI units, see the ICD). Invalid samples are NaN.
    n_messages : int
        Blocks read on the topic, including the malformed ones that were skipped.
    block_t0_ns : ndarray of int64, shape (n_blocks,)
        ``t0_ns`` of each kept block (``n_blocks = n_messages - n_bad_blocks``).
    block_start : ndarray of int64, shape (n_blocks,)
        Index into ``t_ns`` of each kept block's first sample.
    n_nonfinite : dict of str to int
        Per field, samples that were null, NaN, infinite or absurd
        (``|v| > 1e15``); all are NaN in ``fields``.
    n_bad_blocks : int
        Blocks skipped as malformed: array lengths that disagree, negative or
        non-increasing ``dt_ns``, wrong value types, broken protobuf wire data.
    n_out_of_order_blocks : int
        Blocks whose ``t0_ns`` is below that of an earlier block of the topic in file
        order; the blocks were put in ``t0_ns`` order (a problem line says so).
    n_duplicate_blocks : int
        Blocks dropped as exact copies (same ``t0_ns``, ``dt_ns`` and values) of an
        earlier block of the topic.
    n_overlap_samples : int
        Samples dropped because their time does not increase on an earlier sample of
        the topic (overlapping blocks, or a block with the same ``t0_ns`` as another but
        other content); the block that comes first in ``t0_ns`` order is kept.
    """

    topic: str
    schema_name: str
    message_encoding: str
    t_ns: np.ndarray = field(repr=False)
    fields: dict[str, np.ndarray] = field(repr=False)
    n_messages: int
    block_t0_ns: np.ndarray = field(repr=False)
    block_start: np.ndarray = field(repr=False)
    n_nonfinite: dict[str, int]
    n_bad_blocks: int
    n_out_of_order_blocks: int = 0
    n_duplicate_blocks: int = 0
    n_overlap_samples: int = 0

    @property
    def n_samples(self) -> int:
        """Number of samples, ``len(t_ns)``."""
        return int(self.t_ns.size)


@dataclass(frozen=True)
class Flight:
    """A flight log, decoded.

    Attributes
    ----------
    path : Path
        The file read.
    topics : dict of str to TopicData
        ICD topics with at least one message, in sorted topic order.
    metadata : dict of str to str
        The ``rascal.flight`` Metadata record (empty if absent).
    truncated : bool
        The file ends early (inside a record, or without footer and closing magic).
    recovered_until_ns : int or None
        Time of the last sample recovered (ns since the Unix epoch) when the file was
        truncated or had damaged chunks; ``None`` for an undamaged file.
    lost_spans_ns : tuple of (int, int)
        ``(message_start_time, message_end_time)`` of each chunk skipped as damaged or
        refused, ns since the Unix epoch.
    ignored_topics : tuple of str
        Topics in the file that the ICD does not define (sorted); their messages are
        not decoded.
    file_bytes : int
        Size of the file.
    problems : tuple of str
        One line per thing recovered or skipped, in file order.
    """

    path: Path
    topics: dict[str, TopicData]
    metadata: dict[str, str]
    truncated: bool
    recovered_until_ns: int | None
    lost_spans_ns: tuple[tuple[int, int], ...]
    ignored_topics: tuple[str, ...]
    file_bytes: int
    problems: tuple[str, ...]


def read_flight(
    path: str | os.PathLike[str],
    *,
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
    workers: int = 0,
    spill: Spill | None = None,
) -> Flight:
    """Read a flight log.

    Parameters
    ----------
    path : str or path-like
        An MCAP file following ICD section 3.
    max_chunk_bytes : int, optional
        Memory cap: a chunk declaring more than this many uncompressed (or compressed)
        bytes is refused without allocating anything for it, and reported like a damaged
        chunk. Default 512 MiB. Peak memory of a read is about the decoded arrays plus
        one chunk plus a few MiB of batches.
    workers : int, optional
        Processes that decode chunks (:func:`start_read`); 0 (default) is one per CPU,
        1 reads serially in this process. The result does not depend on it.
    spill : Spill, optional
        Write the topics' arrays to files in this spill folder as they are decoded, and
        return them memory-mapped read-only (core/spill.py): the flight is never in RAM
        whole. Default: in RAM. The values do not depend on it.

    Returns
    -------
    Flight

    Raises
    ------
    FlightLogError
        The file is missing, unreadable, a directory, empty, not MCAP, holds no
        readable ICD block, or breaks the ICD on an ICD topic (wrong schema name, wrong
        encodings, a protobuf schema without the ICD fields, a JSON block missing a
        field). The message names the file and, where it applies, the topic and field.
    ReductionError
        A worker process died (killed, or out of memory).
    """
    return start_read(path, max_chunk_bytes=max_chunk_bytes, workers=workers,
                      spill=spill).result()


def start_read(
    path: str | os.PathLike[str],
    *,
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
    workers: int = 0,
    spill: Spill | None = None,
    progress: Progress | None = None,
) -> FlightRead:
    """Start reading a flight log; :meth:`FlightRead.result` returns the :class:`Flight`.

    When the file can be read in parallel (more than one worker, ``fork`` available, an
    intact chunked file whose summary defines its channels, more than about 16 MiB of
    decompressed records), this returns as soon as the worker processes are decoding: the
    caller can do other work (imports, say) meanwhile, and this process appends the
    groups' arrays as they arrive, in a background thread. Otherwise the file is read
    here, serially, before this returns. Either way :meth:`FlightRead.result` returns
    exactly what ``read_flight(path, workers=1)`` returns, or raises what it raises.

    Until the read is collected (:meth:`FlightRead.result` or
    :meth:`FlightRead.cancel`; or use the handle as a context manager) it holds the
    process's one running :func:`~rascal_reduce.core.processes.fork_map` stage.

    Parameters
    ----------
    path, max_chunk_bytes, workers, spill
        As for :func:`read_flight`.
    progress : callable, optional
        ``progress("read", flight_s, duration_s)`` after each group of chunks a parallel
        read has appended (from its background thread): the message time its chunks have
        reached, from their headers. A serial read reports nothing.

    Returns
    -------
    FlightRead

    Raises
    ------
    FlightLogError
        As :func:`read_flight`; a file that cannot be opened, or that the serial reader
        reads, fails here, the others' errors come from :meth:`FlightRead.result`.
    ReductionError
        A worker process died (killed, or out of memory).
    """
    p = Path(path)
    n_workers = resolve_workers(workers)
    if n_workers > 1 and can_fork():
        plan, why = _plan(p, max_chunk_bytes, n_workers, spill)
        if plan is not None:
            return FlightRead._parallel(plan, n_workers, progress)
        logger.debug("%s: read serially (%s)", p, why)
    return FlightRead._done(_read_serial(p, max_chunk_bytes, spill))


def _read_serial(p: Path, max_chunk_bytes: int, spill: Spill | None = None) -> Flight:
    """The serial reader, the reference: one front-to-back pass in this process."""
    scan = _FlightScan(p, max_chunk_bytes, spill)
    f, size = _open(p)
    try:
        scan.scan(f, size)
    except OSError as exc:
        raise FlightLogError(f"{p}: read failed ({exc.strerror or exc})") from None
    finally:
        f.close()
    return scan.result(size)


def _open(p: Path) -> tuple[io.BufferedIOBase, int]:
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise FlightLogError(f"{p}: no such file") from None
    except OSError as exc:
        raise FlightLogError(f"{p}: cannot access ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise FlightLogError(f"{p}: is a directory, not an MCAP flight log")
    try:
        f = io.BufferedReader(io.FileIO(p, "r"), buffer_size=256 * 1024)  # read_flight closes it
    except OSError as exc:
        raise FlightLogError(f"{p}: cannot open ({exc.strerror or exc})") from None
    try:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
    except OSError as exc:
        f.close()
        raise FlightLogError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if size == 0 or not head:
        f.close()
        raise FlightLogError(f"{p}: file is empty, expected an MCAP flight log")
    if head != MAGIC:
        f.close()
        if len(head) < len(MAGIC) and MAGIC.startswith(head):
            raise FlightLogError(f"{p}: file is cut inside the MCAP magic ({size} bytes)")
        raise FlightLogError(
            f"{p}: not an MCAP file (starts with {head!r}, expected the MCAP magic {MAGIC!r})"
        )
    return f, size


# --------------------------------------------------------------------------------------
# per-topic accumulation


class _Column:
    """A 1-D array filled batch by batch, without holding a topic twice.

    Capacity is reserved ahead (``np.empty``: pages not written are not resident) from a
    projection of the topic's final size, and the array is shrunk to its length at the
    end (``ndarray.resize``: ``realloc``, no copy). A list of parts concatenated at the
    end would hold every topic twice at the end and leave scattered freed parts behind.
    """

    __slots__ = ("a", "n")

    def __init__(self, dtype: type) -> None:
        self.a: np.ndarray = np.empty(0, dtype=dtype)
        self.n = 0

    def reserve(self, cap: int) -> None:
        """Make room for ``cap`` elements (one copy of what is there)."""
        if cap > self.a.size:
            new = np.empty(cap, dtype=self.a.dtype)
            new[: self.n] = self.a[: self.n]
            self.a = new

    def extend(self, v: np.ndarray) -> np.ndarray:
        """Append ``v``; returns the (writeable) view of the appended part."""
        n0 = self.n
        n1 = n0 + v.size
        if n1 > self.a.size:
            self.reserve(max(n1, self.a.size + self.a.size // 4 + 4096))
        out = self.a[n0:n1]
        out[...] = v
        self.n = n1
        return out

    def put(self, v: np.ndarray) -> None:
        """Append ``v`` (same dtype) by one ``memcpy`` that keeps the GIL.

        A parallel read appends in a background thread while the caller's thread may
        run Python code (imports): a numpy copy would release the GIL and then wait for
        it (up to the 5 ms switch interval) for every array.
        """
        n0 = self.n
        n1 = n0 + v.size
        if n1 > self.a.size:
            self.reserve(max(n1, self.a.size + self.a.size // 4 + 4096))
        assert v.dtype == self.a.dtype
        if v.size:
            self.a[n0:n1].data.cast("B")[:] = v.data.cast("B")
        self.n = n1

    def take(self) -> np.ndarray:
        """The array, shrunk to its length; the column is left empty."""
        a = self.a
        self.a = np.empty(0, dtype=a.dtype)
        if a.size != self.n:
            if a.flags.owndata:
                a.resize(self.n, refcheck=False)  # no view of the buffer is kept anywhere
            else:
                a = a[: self.n].copy()
        self.n = 0
        return a


class _SpillColumn:
    """A :class:`_Column` written to a spill file as it grows (a ``core.spill.Appender``
    behind a staging buffer: the decoded batches can be small): at most ``_STAGE_BYTES`` of
    it in RAM; :meth:`take` maps the file back read-only."""

    __slots__ = ("file", "buf", "bn", "n")

    def __init__(self, spill: Spill, dtype: type) -> None:
        self.file = Appender(spill)
        self.buf: np.ndarray = np.empty(_STAGE_BYTES // np.dtype(dtype).itemsize, dtype=dtype)
        self.bn = 0  # elements staged in buf
        self.n = 0

    def reserve(self, cap: int) -> None:
        """Nothing to reserve: the file grows."""

    def _flush(self) -> None:
        if self.bn:
            self.file.append(self.buf[: self.bn])
            self.bn = 0

    def extend(self, v: np.ndarray) -> np.ndarray:
        """Append ``v``; returns the (writeable) staged copy of the appended part."""
        if self.bn + v.size > self.buf.size:
            self._flush()
            if v.size > self.buf.size:
                self.buf = np.empty(v.size, dtype=self.buf.dtype)
        out = self.buf[self.bn : self.bn + v.size]
        out[...] = v
        self.bn += v.size
        self.n += v.size
        return out

    def put(self, v: np.ndarray) -> None:
        """Append ``v`` (same dtype)."""
        assert v.dtype == self.buf.dtype
        if self.bn + v.size <= self.buf.size:
            if v.size:
                self.buf[self.bn : self.bn + v.size].data.cast("B")[:] = v.data.cast("B")
            self.bn += v.size
        else:
            self._flush()
            self.file.append(v)
        self.n += v.size

    @property
    def a(self) -> np.ndarray:
        """What is written so far, mapped read-only."""
        self._flush()
        return self.file.done(self.buf.dtype.type)

    def take(self) -> np.ndarray:
        """The column, mapped read-only; its file is complete."""
        out = self.a
        self.buf = self.buf[:0]
        return out


class _TopicParts:
    """Decoded batches of one topic, appended to growing columns (spilled to files with a
    spill: core/spill.py)."""

    def __init__(self, topic: str, schema: BlockSchema, spill: Spill | None = None) -> None:
        self.topic = topic
        self.schema = schema
        self.spill = spill
        self.encodings: list[str] = []
        self.t_col: _Column | _SpillColumn = (
            _Column(np.int64) if spill is None else _SpillColumn(spill, np.int64))
        self.v_cols: list[_Column | _SpillColumn] = [
            _Column(np.float64) if spill is None else _SpillColumn(spill, np.float64)
            for _ in schema.fields]
        self.t0_parts: list[np.ndarray] = []
        self.count_parts: list[np.ndarray] = []
        self.n_messages = 0
        self.n_blocks = 0
        self.n_bad = 0
        self.n_nonfinite = np.zeros(len(schema.fields), dtype=np.int64)

    def plan(self, fraction_read: float) -> None:
        """Reserve the columns' projected final size once ``fraction_read`` of the file is read.

        Reserved pages that are never written cost address space, not memory, so the
        projection errs high (+10 %) to make a second copy of the columns rare.
        """
        if self.t_col.n == 0 or fraction_read <= 0 or self.spill is not None:
            return
        projected = int(self.t_col.n / min(fraction_read, 1.0)) + 4096
        if projected > self.t_col.a.size:
            for col in (self.t_col, *self.v_cols):
                col.reserve(int(projected * 1.1))

    def add(self, raw: protowire.RawBlocks) -> None:
        """Check a decoded batch sample by sample (vectorised) and keep its good blocks."""
        m = raw.t0_ns.size
        self.n_messages += m
        t0, counts, dt, values = raw.t0_ns, raw.counts, raw.dt_ns, raw.values
        bad = raw.bad.copy()
        ends = np.cumsum(counts)
        if dt.size:
            # dt_ns must be >= 0 and strictly increasing within a block
            viol = np.flatnonzero(dt < 0)
            d = np.diff(dt)
            inner = np.ones(d.size, dtype=bool)
            inner[ends[:-1][(ends[:-1] > 0) & (ends[:-1] <= d.size)] - 1] = False
            viol2 = np.flatnonzero((d <= 0) & inner) + 1
            for v in (viol, viol2):
                if v.size:
                    bad[np.searchsorted(ends, v, side="right")] = True
            # t0_ns + dt_ns must fit in int64
            if t0.size and int(t0.max()) > _INT64_MAX - max(int(dt.max()), 0):
                t0_rep = np.repeat(t0, counts)
                over = np.flatnonzero(t0_rep > _INT64_MAX - np.maximum(dt, 0))
                bad[np.searchsorted(ends, over, side="right")] = True
        n_bad = int(np.count_nonzero(bad))
        if n_bad:
            keep_s = np.repeat(~bad, counts)
            dt = dt[keep_s]
            values = [v[keep_s] for v in values]
            t0 = t0[~bad]
            counts = counts[~bad]
            self.n_bad += n_bad
        if not t0.size:
            return
        self.n_blocks += t0.size
        self.t0_parts.append(t0)
        self.count_parts.append(counts)
        t_ns = self.t_col.extend(np.repeat(t0, counts))
        t_ns += dt
        for i, v in enumerate(values):
            seg = self.v_cols[i].extend(v)
            invalid = ~(np.abs(seg) <= ABSURD_ABS_VALUE)  # NaN, inf and absurd values
            k = int(np.count_nonzero(invalid))
            if k:
                seg[invalid] = np.nan
                self.n_nonfinite[i] += k

    def share(self) -> _TopicShare:
        """What this topic decoded, in file order, for a parallel read's parent to append.

        The columns are handed over (the parts are left empty of samples).
        """
        out = _TopicShare(
            n_messages=self.n_messages,
            n_blocks=self.n_blocks,
            n_nonfinite=self.n_nonfinite,
            arrays=[
                self.t_col.take(),
                _concat(self.t0_parts, np.int64),
                _concat(self.count_parts, np.int64),
                *(col.take() for col in self.v_cols),
            ],
        )
        self.t0_parts.clear()
        self.count_parts.clear()
        return out

    def append(self, share: _TopicShare) -> None:
        """Append the blocks of the next group of chunks (a worker's :meth:`share`).

        The columns end up as :meth:`add` of the same batches, one after the other,
        would have left them. ``share.arrays`` may be views of memory that is reused
        afterwards: everything is copied.
        """
        t_ns, t0_ns, counts, *values = share.arrays
        self.n_messages += share.n_messages
        self.n_blocks += share.n_blocks
        self.n_nonfinite += share.n_nonfinite
        if t0_ns.size:
            self.t0_parts.append(_copy_with_gil(t0_ns))
            self.count_parts.append(_copy_with_gil(counts))
        self.t_col.put(t_ns)
        for col, v in zip(self.v_cols, values, strict=True):
            col.put(v)

    def _drop_overlaps(self, t_ns: np.ndarray, s_t0: np.ndarray, s_src: np.ndarray,
                       s_counts: np.ndarray, dup: np.ndarray, drop: np.ndarray,
                       order: np.ndarray | None, report: Callable[[str], None]) -> int:
        """The samples of each block (in ``t0_ns`` order) that do not come after the
        samples before them: counted into ``drop`` (leading samples per block, in place)
        and reported once. Returns how many."""
        n_overlap = 0
        nonempty = (s_counts > 0) & ~dup
        if bool(nonempty.any()):
            first = t_ns[np.where(nonempty, s_src, 0)]
            last = t_ns[np.where(nonempty, s_src + s_counts - 1, 0)]
            last = np.where(nonempty, last, np.iinfo(np.int64).min)
            prev = np.empty_like(last)
            prev[0] = np.iinfo(np.int64).min
            np.maximum.accumulate(last[:-1], out=prev[1:])
            hit = np.flatnonzero(nonempty & (first <= prev))
            blocks_hit = 0
            first_hit = None
            for j in hit.tolist():
                a = int(s_src[j])
                k = int(np.searchsorted(t_ns[a : a + int(s_counts[j])], prev[j], side="right"))
                if k:
                    drop[j] = k
                    n_overlap += k
                    blocks_hit += 1
                    if first_hit is None:
                        first_hit = j
            if first_hit is not None:
                j = first_hit
                report(
                    f"topic {self.topic}: {n_overlap} samples in {blocks_hit} blocks do not "
                    f"come after the samples before them (overlapping blocks); dropped, the "
                    f"earlier block kept (first: block {self._file_index(order, j)} in file "
                    f"order, t0_ns={int(s_t0[j])}, sample t_ns="
                    f"{int(t_ns[int(s_src[j])])} <= {int(prev[j])})"
                )
        return n_overlap

    def finish(self, report: Callable[[str], None]) -> TopicData:
        """The topic's arrays (the columns are handed over), blocks in ``t0_ns`` order.

        The ordering rule (``docs/flightlog.md``, "Time order"): blocks out of ``t0_ns``
        order are put in order, whole (a stable sort: samples keep their order within a
        block, and blocks with equal ``t0_ns`` their file order); then a block that is an
        exact copy of an earlier one is dropped, and so is every sample whose time does
        not increase on the samples before it. Each step that changes anything reports
        one problem line with its counts and the first position, so that ``t_ns`` comes
        out strictly increasing and nothing is re-sorted or dropped silently.
        """
        t_ns = self.t_col.take()
        block_t0 = _concat(self.t0_parts, np.int64)
        counts = _concat(self.count_parts, np.int64)
        self.t0_parts.clear()
        self.count_parts.clear()
        block_start = np.cumsum(counts) - counts
        n_blocks = block_t0.size
        order: np.ndarray | None = None  # file index of each block, in t0_ns order
        n_late = 0
        if n_blocks > 1 and bool(np.any(block_t0[1:] < block_t0[:-1])):
            before = np.maximum.accumulate(block_t0)
            late = np.flatnonzero(block_t0[1:] < before[:-1]) + 1
            n_late = int(late.size)
            i = int(late[0])
            report(
                f"topic {self.topic}: {n_late} of {n_blocks} blocks were out of time order "
                f"(first: block {i} in file order, t0_ns={int(block_t0[i])}, after a block "
                f"with t0_ns={int(before[i - 1])}); sorted by t0_ns, whole blocks (samples "
                "keep their order within a block)"
            )
            order = np.argsort(block_t0, kind="stable")
        # samples of the blocks in t0_ns order: sorted position -> file position
        s_counts = counts if order is None else counts[order]
        s_t0 = block_t0 if order is None else block_t0[order]
        s_src = block_start if order is None else block_start[order]
        drop = np.zeros(n_blocks, dtype=np.int64)  # leading samples dropped per block
        dup = self._duplicates(t_ns, s_t0, s_counts, s_src)
        n_dup = int(np.count_nonzero(dup))
        if n_dup:
            j = int(np.flatnonzero(dup)[0])
            report(
                f"topic {self.topic}: {n_dup} duplicate blocks dropped (exact copies of an "
                f"earlier block; first: block {self._file_index(order, j)} in file order, "
                f"t0_ns={int(s_t0[j])})"
            )
            drop[dup] = s_counts[dup]
        n_overlap = self._drop_overlaps(t_ns, s_t0, s_src, s_counts, dup, drop, order, report)
        sample_idx = None
        if order is not None or n_dup or n_overlap:
            keep_counts = s_counts - drop
            # sorted blocks' kept samples: each block's last keep_counts samples
            sample_idx = np.repeat(s_src + drop, keep_counts)
            offs = np.cumsum(keep_counts) - keep_counts
            sample_idx += np.arange(sample_idx.size) - np.repeat(offs, keep_counts)
            keep_block = ~(((keep_counts == 0) & (s_counts > 0)) | dup)
            block_t0 = s_t0[keep_block]
            kc = keep_counts[keep_block]
            block_start = np.cumsum(kc) - kc
            t_ns = self._spilled(t_ns[sample_idx])
        fields: dict[str, np.ndarray] = {}
        for name, col in zip(self.schema.fields, self.v_cols, strict=True):
            v = col.take()
            fields[name] = v if sample_idx is None else self._spilled(v[sample_idx])
            del v
        if self.n_bad:
            report(f"topic {self.topic}: {self.n_bad} malformed blocks skipped")
        return TopicData(
            topic=self.topic,
            schema_name=self.schema.name,
            message_encoding=",".join(self.encodings),
            t_ns=t_ns,
            fields=fields,
            n_messages=self.n_messages,
            block_t0_ns=block_t0,
            block_start=block_start,
            n_nonfinite={
                n: int(k) for n, k in zip(self.schema.fields, self.n_nonfinite, strict=True)
            },
            n_bad_blocks=self.n_bad,
            n_out_of_order_blocks=n_late,
            n_duplicate_blocks=n_dup,
            n_overlap_samples=n_overlap,
        )

    def _spilled(self, a: np.ndarray) -> np.ndarray:
        return a if self.spill is None else self.spill.put(a)

    @staticmethod
    def _file_index(order: np.ndarray | None, j: int) -> int:
        return j if order is None else int(order[j])

    def _duplicates(self, t_ns: np.ndarray, t0: np.ndarray, counts: np.ndarray,
                    src: np.ndarray) -> np.ndarray:
        """Blocks (in ``t0_ns`` order) that are exact copies of an earlier block with the
        same ``t0_ns``: same sample times, same values (NaN equal to NaN). Linear in the
        blocks that share a ``t0_ns`` (a digest per block), however many do."""
        dup = np.zeros(t0.size, dtype=bool)
        if t0.size < 2:
            return dup
        starts = np.flatnonzero(np.r_[True, t0[1:] != t0[:-1]])  # groups of equal t0
        ends = np.r_[starts[1:], t0.size]
        multi = np.flatnonzero(ends - starts > 1)
        if not multi.size:
            return dup
        cols = [c.a for c in self.v_cols]

        def digest(j: int) -> tuple[int, bytes]:
            a, n = int(src[j]), int(counts[j])
            h = hashlib.blake2b(t_ns[a : a + n].tobytes(), digest_size=16)
            for c in cols:
                h.update(c[a : a + n].tobytes())
            return n, h.digest()

        for g in multi.tolist():
            seen: set[tuple[int, bytes]] = set()
            for j in range(int(starts[g]), int(ends[g])):
                key = digest(j)
                if key in seen:
                    dup[j] = True
                else:
                    seen.add(key)
        return dup


class _TopicShare(NamedTuple):
    """One topic's blocks decoded from one group of chunks (a worker's result), as
    :class:`_TopicParts` holds them: good blocks only, samples checked, in file order."""

    n_messages: int
    n_blocks: int
    n_nonfinite: np.ndarray
    #: ``t_ns``, the blocks' ``t0_ns`` and sample counts, then the value fields
    arrays: list[np.ndarray]


def _copy_with_gil(a: np.ndarray) -> np.ndarray:
    """A copy of the contiguous ``a`` by one ``memcpy`` that keeps the GIL (see
    :meth:`_Column.put`)."""
    out = np.empty_like(a)
    if a.size:
        out.data.cast("B")[:] = a.data.cast("B")
    return out


def _concat(parts: list[np.ndarray], dtype: type) -> np.ndarray:
    if not parts:
        return np.zeros(0, dtype=dtype)
    return np.concatenate(parts).astype(dtype, copy=False)


class _Batch:
    """The messages of one channel in the current window, as record offsets."""

    __slots__ = ("parts", "schema", "topic", "protobuf", "offsets")

    def __init__(self, parts: _TopicParts, protobuf: bool, offsets: list[int]) -> None:
        self.parts = parts
        self.schema = parts.schema
        self.topic = parts.topic
        self.protobuf = protobuf
        self.offsets = offsets


# --------------------------------------------------------------------------------------
# JSON blocks


class _NotFast(Exception):
    pass


def decode_json_blocks(
    payloads: Sequence[bytes | memoryview], schema: BlockSchema, topic: str
) -> protowire.RawBlocks:
    """Decode a batch of JSON ICD blocks of one topic in bulk.

    One ``orjson.loads`` of the whole batch as a JSON array, then one ``np.array`` per
    field over the chained lists (``null`` becomes NaN). Only when that fails is the
    batch checked block by block, to find the malformed ones.

    Parameters
    ----------
    payloads : sequence of bytes-like, length n_blocks
    schema : BlockSchema
    topic : str
        For error messages.

    Returns
    -------
    protowire.RawBlocks

    Raises
    ------
    FlightLogError
        A block (a JSON object) lacks ``t0_ns``, ``dt_ns`` or a value field.
    """
    objs: list[object]
    try:
        objs = orjson.loads(b"".join((b"[", b",".join(payloads), b"]")))
        if len(objs) != len(payloads):
            raise ValueError("payload count changed")
    except (orjson.JSONDecodeError, ValueError):
        objs = [_loads_or_none(p) for p in payloads]
    try:
        return _json_fast(objs, schema.fields)
    except (_NotFast, KeyError, TypeError, ValueError, OverflowError):
        return _json_checked(objs, schema, topic)


def _loads_or_none(p: bytes | memoryview) -> object:
    try:
        return orjson.loads(p)
    except orjson.JSONDecodeError:
        return None


def _json_fast(objs: list, names: tuple[str, ...]) -> protowire.RawBlocks:
    """The bulk path: one ``np.fromiter`` per field over the chained block lists.

    Raises (``_NotFast``, ``KeyError``, ``TypeError``, ``ValueError``) on anything
    unusual, for :func:`_json_checked` to sort out block by block.
    """
    m = len(objs)
    t0 = np.array([o["t0_ns"] for o in objs])
    if m and t0.dtype.kind != "i":
        raise _NotFast
    t0 = t0.astype(np.int64, copy=False)
    dts = [o["dt_ns"] for o in objs]
    cols = [[o[name] for o in objs] for name in names]
    for col in (dts, *cols):
        if m and set(map(type, col)) != {list}:
            raise _NotFast
    counts = np.fromiter(map(len, dts), dtype=np.int64, count=m)
    bad = np.zeros(m, dtype=bool)
    for col in cols:
        bad |= np.fromiter(map(len, col), dtype=np.int64, count=m) != counts
    if bad.any():
        good = (~bad).tolist()
        dts = list(compress(dts, good))
        cols = [list(compress(col, good)) for col in cols]
        counts = np.where(bad, 0, counts)
    total = int(counts.sum())
    # dt_ns through float64 (exact below 2**53 ns, 104 days): fromiter is twice as fast
    # as np.array(list); null or a fraction sends the batch to the checked path
    dt_f = np.fromiter(chain.from_iterable(dts), dtype=np.float64, count=total)
    dt = dt_f.astype(np.int64)
    if not bool((dt == dt_f).all()) or (total and float(np.abs(dt_f).max()) >= 2.0**53):
        raise _NotFast
    values = [_floats(col, total) for col in cols]
    return protowire.RawBlocks(t0, counts, dt, values, bad)


def _floats(col: list[list], total: int) -> np.ndarray:
    """One float64 array of the chained lists; ``null`` becomes NaN."""
    try:
        return np.fromiter(chain.from_iterable(col), dtype=np.float64, count=total)
    except TypeError:  # numpy < 2 does not turn None into NaN in fromiter
        return np.array(list(chain.from_iterable(col)), dtype=np.float64)


def _is_int64(x: object) -> bool:
    return type(x) is int and -(2**63) <= x < 2**63


def _is_dt(x: object) -> bool:
    if type(x) is int:
        return abs(x) < 2**53
    return type(x) is float and x.is_integer() and abs(x) < 2**53


def _is_value(x: object) -> bool:
    return x is None or type(x) is float or _is_int64(x)


def _json_checked(objs: list, schema: BlockSchema, topic: str) -> protowire.RawBlocks:
    required = ("t0_ns", "dt_ns", *schema.fields)
    good = np.ones(len(objs), dtype=bool)
    for i, o in enumerate(objs):
        if type(o) is not dict:
            good[i] = False
            continue
        for name in required:
            if name not in o:
                raise FlightLogError(
                    f"topic {topic!r}: block (t0_ns={o.get('t0_ns')!r}) has no field "
                    f"{name!r}; the ICD requires {', '.join(required)}"
                )
        dt = o["dt_ns"]
        ok = _is_int64(o["t0_ns"]) and type(dt) is list and all(map(_is_dt, dt))
        if ok:
            for name in schema.fields:
                v = o[name]
                if type(v) is not list or len(v) != len(dt) or not all(map(_is_value, v)):
                    ok = False
                    break
        good[i] = ok
    kept = list(compress(objs, good.tolist()))
    raw = _json_fast(kept, schema.fields)
    t0 = np.zeros(len(objs), dtype=np.int64)
    t0[good] = raw.t0_ns
    counts = np.zeros(len(objs), dtype=np.int64)
    counts[good] = raw.counts
    return protowire.RawBlocks(t0, counts, raw.dt_ns, raw.values, ~good)


# --------------------------------------------------------------------------------------
# the scan


class _FlightScan:
    """State of one front-to-back scan of a flight log.

    Decompressed chunk records (and, in unchunked files, top-level Message records) are
    copied into one reusable window buffer. The per-record loop (:meth:`scan_records`)
    only notes each message's offset under its channel; when the window is full,
    :meth:`flush_all` decodes every channel's messages in it in one batch per topic.
    """

    def __init__(self, path: Path, max_chunk_bytes: int, spill: Spill | None = None) -> None:
        self.path = path
        self.max_chunk_bytes = int(max_chunk_bytes)
        #: where the topics' columns go (core/spill.py); None: RAM. A worker's scan
        #: (:meth:`fresh`) keeps its group's arrays in RAM and hands them to the parent.
        self.spill = spill
        self.schemas: dict[int, SchemaRecord] = {}
        self.channels: dict[int, ChannelRecord] = {}
        # channel id -> list of Message record offsets in the window (None: a channel on a
        # topic the ICD does not define); bound ICD channels also have a _Batch
        self.offsets: dict[int, list[int] | None] = {}
        self.batches: dict[int, _Batch] = {}
        self.pending: dict[int, ChannelRecord] = {}  # ICD channels waiting for a schema
        self.topics: dict[str, _TopicParts] = {}
        self.ignored_topics: set[str] = set()
        self.metadata: dict[str, str] = {}
        self.problems: list[str] = []
        self.lost_spans: list[tuple[int, int]] = []
        #: spans the recording an imported flight came from lost (``rascal.import``)
        self.recording_spans: list[tuple[int, int]] = []
        self.truncated = False
        self.damaged = False
        self.unbound_messages: dict[int, int] = {}  # channel id -> messages skipped
        self.short_messages = 0
        self.n_unbound = 0
        self.refused_chunks = 0
        self.window = bytearray(0)
        self.wn = 0  # bytes of the window in use
        self.size = 0
        # file bytes this scan covers (the projection of the topics' final sizes uses it)
        self.span = (0, 0)
        self.rs: RecordStream | None = None
        # (schemas, channels) known once the summary's definitions are registered
        self.n_summary_defs = (0, 0)
        # log records held back instead of logged (a parallel read's plan and workers)
        self.held: list[tuple[int, str, tuple[object, ...]]] | None = None

    def import_record(self, md: dict[str, str], offset: int) -> None:
        """The ``rascal.import`` metadata of a flight imported from a recording
        (docs/icd-extensions.md): the spans the recording lost join ``lost_spans_ns``,
        one problem line says how many and how long, and its time events (a jump, the
        time source lost) are problem lines of their own."""
        try:
            spans = orjson.loads(md.get("lost_spans_ns", "[]"))
            got = [(int(a), int(b)) for a, b in spans]
        except (orjson.JSONDecodeError, TypeError, ValueError):
            self.problem(f"record at byte {offset}: the rascal.import metadata's "
                         "lost_spans_ns does not parse; left out")
            return
        self.recording_spans += got
        if got:
            total = sum(b - a for a, b in got) * 1e-9
            self.problem(f"the recording this flight was imported from lost {len(got)} "
                         f"span(s), {total:.3f} s in all (lost_spans_ns)")
        try:  # its time events, which the samples' times depend on
            events = [str(x) for x in orjson.loads(md.get("time_events", "[]"))]
        except (orjson.JSONDecodeError, TypeError):
            self.problem(f"record at byte {offset}: the rascal.import metadata's "
                         "time_events does not parse; left out")
            events = []
        for event in events:
            self.problem(f"the recording: {event}")

    def log(self, level: int, msg: str, *args: object) -> None:
        """Log, or hold the record back while :attr:`held` is a list."""
        if self.held is not None:
            self.held.append((level, msg, args))
        else:
            logger.log(level, msg, *args)

    def release_logs(self) -> None:
        """Log the held records, in order; log directly from now on."""
        held, self.held = self.held or [], None
        for level, msg, args in held:
            logger.log(level, msg, *args)

    # ---- parallel reads

    def fresh(self) -> _FlightScan:
        """A scan with this one's definitions and bound channels, nothing decoded, logs held.

        A worker of a parallel read decodes its group of chunks with one, so that the
        chunks go through exactly the serial reader's code.
        """
        new = _FlightScan(self.path, self.max_chunk_bytes)
        new.held = []
        new.size = self.size
        new.schemas = dict(self.schemas)
        new.channels = dict(self.channels)
        new.pending = dict(self.pending)
        new.ignored_topics = set(self.ignored_topics)
        for ch, offsets in self.offsets.items():
            b = self.batches.get(ch)
            if offsets is None or b is None:
                new.offsets[ch] = None
                continue
            parts = new.topics.get(b.topic)
            if parts is None:
                parts = new.topics[b.topic] = _TopicParts(b.topic, b.schema)
                parts.encodings = list(self.topics[b.topic].encodings)
            lst: list[int] = []
            new.offsets[ch] = lst
            new.batches[ch] = _Batch(parts, b.protobuf, lst)
        return new

    def unusual(self, template: _FlightScan) -> str:
        """Why this worker's scan may differ from the serial read ('' if it cannot).

        Anything but good blocks on the channels that ``template`` (the parent's scan)
        bound: a problem line, damage, a definition that is new or bound here, messages
        on unknown channels, short message records, malformed blocks.
        """
        if self.problems:
            return self.problems[0]
        if self.damaged or self.short_messages:
            return "damaged records"
        if (
            len(self.schemas) != len(template.schemas)
            or len(self.channels) != len(template.channels)
            or len(self.batches) != len(template.batches)
            or self.unbound_messages
        ):
            return "definitions inside chunks that the summary lacks"
        if any(parts.n_bad for parts in self.topics.values()):
            return "malformed blocks"
        return ""

    # ---- definitions

    def add_schema(self, rec: SchemaRecord) -> None:
        old = self.schemas.get(rec.id)
        if old is not None:
            if old != rec:
                self.problem(f"schema id {rec.id} defined twice differently; kept the first")
            return
        self.schemas[rec.id] = rec

    def add_channel(self, rec: ChannelRecord) -> None:
        old = self.channels.get(rec.id)
        if old is not None:
            if old != rec:
                self.problem(
                    f"channel id {rec.id} defined twice differently ({old.topic!r}, "
                    f"{rec.topic!r}); kept the first"
                )
            return
        self.channels[rec.id] = rec
        schema = schema_for_topic(rec.topic)
        if schema is None:
            if rec.topic not in self.ignored_topics:
                self.log(logging.DEBUG, "%s: ignoring topic %r (not in the ICD)", self.path,
                         rec.topic)
            self.ignored_topics.add(rec.topic)
            self.offsets[rec.id] = None
            return
        if rec.schema_id != 0 and rec.schema_id not in self.schemas:
            self.pending[rec.id] = rec  # the schema may still come (e.g. a later chunk)
            return
        self.bind(rec, schema)

    def bind(self, rec: ChannelRecord, schema: BlockSchema) -> None:
        """Check an ICD channel's schema and encodings, and start collecting its messages."""
        topic = rec.topic
        srec = self.schemas.get(rec.schema_id) if rec.schema_id else None
        if srec is None:
            what = (
                "no schema"
                if rec.schema_id == 0
                else f"schema id {rec.schema_id}, which the file does not define"
            )
            raise FlightLogError(
                f"{self.path}: topic {topic!r} has {what}; the ICD requires schema {schema.name!r}"
            )
        if srec.name != schema.name:
            raise FlightLogError(
                f"{self.path}: topic {topic!r} carries schema {srec.name!r}; "
                f"the ICD requires {schema.name!r}"
            )
        pair = (rec.message_encoding, srec.encoding)
        if pair == ("protobuf", "protobuf"):
            try:
                protowire.check_descriptor_set(srec.data, schema, topic)
            except FlightLogError as exc:
                raise FlightLogError(f"{self.path}: {exc}") from None
        elif pair != ("json", "jsonschema"):
            raise FlightLogError(
                f"{self.path}: topic {topic!r} has message encoding {rec.message_encoding!r} "
                f"with schema encoding {srec.encoding!r}; the ICD allows json/jsonschema "
                "or protobuf/protobuf"
            )
        parts = self.topics.get(topic)
        if parts is None:
            parts = self.topics[topic] = _TopicParts(topic, schema, self.spill)
        if rec.message_encoding not in parts.encodings:
            parts.encodings.append(rec.message_encoding)
        offsets: list[int] = []
        self.offsets[rec.id] = offsets
        self.batches[rec.id] = _Batch(parts, rec.message_encoding == "protobuf", offsets)

    def message_on_unbound(self, channel_id: int, offset: int) -> None:
        """A message whose channel has no batch yet: bind a pending channel, or count it."""
        rec = self.pending.get(channel_id)
        if rec is not None and rec.schema_id in self.schemas:
            del self.pending[channel_id]
            schema = schema_for_topic(rec.topic)
            assert schema is not None
            self.bind(rec, schema)
            self.batches[channel_id].offsets.append(offset)
            return
        # an undefined channel, or an ICD channel whose schema is not (yet) known: the
        # definitions were lost (e.g. in a damaged chunk); count and skip
        self.unbound_messages[channel_id] = self.unbound_messages.get(channel_id, 0) + 1

    # ---- the window

    def reserve(self, n: int) -> int:
        """Room for ``n`` more bytes in the window (decoding what it holds if needed)."""
        if self.wn + n > len(self.window):
            self.flush_all()
            if n > len(self.window):
                self.window = bytearray(max(n, min(_WINDOW_BYTES, 4 * len(self.window))))
        return self.wn

    def flush_all(self) -> None:
        """Decode every channel's messages in the window; the window is then empty."""
        if self.wn:
            for b in self.batches.values():
                if b.offsets:
                    self.flush(b)
            start, end = self.span
            if self.rs is not None and end > start:
                fraction = (self.rs.pos - start) / (end - start)
                for parts in self.topics.values():
                    parts.plan(fraction)
        self.wn = 0

    def flush(self, b: _Batch) -> None:
        offs = np.array(b.offsets, dtype=np.int64)
        b.offsets.clear()
        # Message record: opcode, length u64, channel u16, sequence u32, 2 x time u64, data
        length = protowire.unaligned_view(self.window, "<u8")[offs + 1].astype(np.int64)
        short = length < MESSAGE_HEAD
        if short.any():
            self.short_messages += int(np.count_nonzero(short))
            offs, length = offs[~short], length[~short]
        starts = offs + (RECORD_HEAD + MESSAGE_HEAD)
        ends = offs + RECORD_HEAD + length
        if b.protobuf:
            u8 = np.frombuffer(self.window, dtype=np.uint8, count=self.wn)
            raw = protowire.decode_blocks(u8, starts, ends, len(b.schema.fields))
            del u8
        else:
            mv = memoryview(self.window)
            items = [mv[s:e] for s, e in zip(starts.tolist(), ends.tolist(), strict=True)]
            try:
                raw = decode_json_blocks(items, b.schema, b.topic)
            except FlightLogError as exc:
                raise FlightLogError(f"{self.path}: {exc}") from None
            finally:
                del items, mv
        b.parts.add(raw)

    def scan_records(self, start: int, end: int, where: str, complete: bool) -> None:
        """Walk the Schema / Channel / Message records in ``window[start:end]``.

        This is the per-message hot loop: it only notes the offset of each message
        under its channel; decoding happens in bulk in :meth:`flush_all`.
        """
        data = self.window
        offsets = self.offsets
        head_ch = _HEAD_CH.unpack_from
        pos = start
        while pos < end:
            if pos + 11 <= end:
                op, length, ch = head_ch(data, pos)
            elif pos + RECORD_HEAD <= end:
                op, length = _HEAD.unpack_from(data, pos)
                ch = -1
            else:
                break
            nxt = pos + RECORD_HEAD + length
            if nxt > end:
                break
            if op == 5:  # Message
                lst = offsets.get(ch)
                if lst is not None:
                    lst.append(pos)
                elif ch not in offsets:
                    self.message_on_unbound(ch, pos)
            elif op == 3 or op == 4:
                body = pos + RECORD_HEAD
                try:
                    if op == 3:
                        self.add_schema(mcapscan.parse_schema(data, body, nxt))
                    else:
                        self.add_channel(mcapscan.parse_channel(data, body, nxt))
                except RecordError as exc:
                    self.problem(
                        f"{where}: malformed {'schema' if op == 3 else 'channel'} record "
                        f"skipped ({exc})"
                    )
            pos = nxt
        if pos < end and complete:
            self.problem(
                f"{where}: record at offset {pos - start} runs past the chunk's end; "
                "rest of the chunk skipped"
            )
            self.damaged = True

    def top_message(self, rs: RecordStream, h: RecordHead) -> None:
        """A Message record outside any chunk (unchunked files): into the window."""
        n = RECORD_HEAD + h.length
        dst = self.reserve(n)
        self.window[dst : dst + RECORD_HEAD] = _HEAD.pack(h.opcode, h.length)
        self.window[dst + RECORD_HEAD : dst + n] = rs.read(h.length)
        self.wn = dst + n
        self.scan_records(dst, dst + n, f"message at byte {h.offset}", True)

    # ---- chunks

    def chunk(self, rs: RecordStream, h: RecordHead) -> None:
        where = f"chunk at byte {h.offset}"
        header = self.chunk_header(rs, h)
        if header is None:
            return
        used = rs.pos - h.body_offset
        rest = h.length - used - header.data_length
        if not self.chunk_size_ok(header, where):
            rs.skip(h.length - used)
            return
        size = header.uncompressed_size
        if header.compression == "" and header.data_length == size:
            # uncompressed: read straight into the window
            dst = self.reserve(size)
            with memoryview(self.window) as mv, mv[dst : dst + size] as sub:
                rs.readinto(sub)
                try:
                    mcapscan.check_records(header, sub)
                except ChunkError as exc:
                    self.lose_chunk(header, f"{where}: {exc}; skipped")
                    rs.skip(rest)
                    return
        else:
            data = rs.read(header.data_length)
            try:
                records = mcapscan.decompress_chunk(header, data)
            except ChunkError as exc:
                self.lose_chunk(header, f"{where}: {exc}; skipped")
                rs.skip(rest)
                return
            del data
            dst = self.reserve(size)
            self.window[dst : dst + size] = records
            del records
        rs.skip(rest)
        self.wn = dst + size
        self.scan_records(dst, dst + size, where, complete=True)

    def chunk_header(self, rs: RecordStream, h: RecordHead) -> mcapscan.ChunkHeader | None:
        """Read and parse a chunk's fixed header from the stream (None: malformed, skipped)."""
        avail = min(h.length, rs.size - h.body_offset)
        first = rs.read(min(avail, _CHUNK_FIXED))
        header = None
        if len(first) == _CHUNK_FIXED:
            (n_name,) = struct.unpack_from("<I", first, 28)
            if _CHUNK_FIXED + n_name + 8 <= avail:
                rest = rs.read(n_name + 8)
                try:
                    header = mcapscan.parse_chunk_header(first + rest, 0, h.length)
                except RecordError as exc:
                    if h.complete:
                        self.problem(f"chunk at byte {h.offset}: malformed header ({exc}); skipped")
                        self.damaged = True
                        rs.skip(h.length - (rs.pos - h.body_offset))
                    return None
        if header is None and h.complete:
            self.problem(f"chunk at byte {h.offset}: header shorter than its fields; skipped")
            self.damaged = True
            rs.skip(h.length - (rs.pos - h.body_offset))
        return header

    def chunk_size_ok(self, header: mcapscan.ChunkHeader, where: str) -> bool:
        cap = self.max_chunk_bytes
        if header.uncompressed_size > cap or header.data_length > cap:
            self.refused_chunks += 1
            self.lose_chunk(
                header,
                f"{where}: declares {header.uncompressed_size} uncompressed / "
                f"{header.data_length} compressed bytes, over max_chunk_bytes={cap}; refused",
            )
            return False
        return True

    def partial_chunk(self, rs: RecordStream, h: RecordHead) -> None:
        """Recover the complete records at the start of a chunk the file ends inside."""
        where = f"chunk at byte {h.offset} (cut by the end of the file)"
        header = self.chunk_header(rs, h)
        if header is None or not self.chunk_size_ok(header, where):
            return
        data = rs.read(min(header.data_length, rs.remaining()))
        records = mcapscan.decompress_partial(header, data)
        del data
        if records:
            dst = self.reserve(len(records))
            self.window[dst : dst + len(records)] = records
            self.wn = dst + len(records)
            self.scan_records(dst, self.wn, where, complete=False)

    def lose_chunk(self, header: mcapscan.ChunkHeader, why: str) -> None:
        span = (int(header.message_start_time_ns), int(header.message_end_time_ns))
        self.lost_spans.append(span)
        self.damaged = True
        self.problem(f"{why} (lost messages from t={span[0]} ns to t={span[1]} ns)")

    # ---- top level

    def problem(self, line: str) -> None:
        self.log(logging.WARNING, "%s: %s", self.path, line)
        self.problems.append(line)

    def truncate(self, offset: int, size: int, inside: str) -> None:
        self.truncated = True
        self.problem(
            f"file ends at byte {size} inside {inside} at byte {offset}; read everything before it"
        )

    def new_window(self, size: int) -> bytearray:
        """The window for decoding ``size`` bytes of file."""
        return bytearray(min(_WINDOW_BYTES, max(size, 4096)))

    def scan(self, f: io.BufferedIOBase, size: int) -> None:
        self.size = size
        self.span = (0, size)
        schemas, channels = mcapscan.read_summary_definitions(f, size)
        for srec in schemas:
            self.add_schema(srec)
        for crec in channels:
            self.add_channel(crec)
        self.n_summary_defs = (len(self.schemas), len(self.channels))
        f.seek(len(MAGIC))
        rs = self.rs = RecordStream(f, size)
        self.window = self.new_window(size)
        while True:
            try:
                h = rs.next_head()
            except TruncatedRecord as exc:
                self.truncate(exc.args[0], size, "a record header")
                break
            if h is None:
                self.truncated = True
                self.problem(f"file ends at byte {size} without a footer and closing magic")
                break
            op = h.opcode
            if not h.complete:
                name = Op(op).name.lower() if op in Op._value2member_map_ else f"opcode {op:#04x}"
                if op == Op.CHUNK:
                    self.partial_chunk(rs, h)
                self.truncate(h.offset, size, f"a {name} record of {h.length} bytes")
                break
            if op == Op.CHUNK:
                self.chunk(rs, h)
            elif op == Op.MESSAGE:
                self.top_message(rs, h)
            elif op in (Op.SCHEMA, Op.CHANNEL, Op.METADATA):
                body = rs.read(h.length)
                try:
                    if op == Op.SCHEMA:
                        self.add_schema(mcapscan.parse_schema(body, 0, len(body)))
                    elif op == Op.CHANNEL:
                        self.add_channel(mcapscan.parse_channel(body, 0, len(body)))
                    else:
                        md = mcapscan.parse_metadata(body, 0, len(body))
                        if md.name == FLIGHT_METADATA_NAME:
                            self.metadata.update(md.metadata)
                        elif md.name == IMPORT_METADATA_NAME:
                            self.import_record(md.metadata, h.offset)
                        else:
                            self.log(logging.DEBUG, "%s: ignoring metadata record %r",
                                     self.path, md.name)
                except RecordError as exc:
                    self.problem(f"record at byte {h.offset}: malformed, skipped ({exc})")
                    self.damaged = True
            elif op == Op.FOOTER:
                rs.skip(h.length)
                left = rs.remaining()
                if left < len(MAGIC):
                    self.truncated = True
                    self.problem(f"file ends at byte {size} inside the closing magic")
                elif rs.read(len(MAGIC)) != MAGIC:
                    self.problem("closing magic after the footer is damaged")
                elif left > len(MAGIC):
                    self.problem(f"{left - len(MAGIC)} bytes after the closing magic ignored")
                break
            else:
                rs.skip(h.length)
        self.flush_all()
        self.window = bytearray(0)
        self.rs = None

    def result(self, size: int) -> Flight:
        self.n_unbound = sum(self.unbound_messages.values())
        if self.n_unbound or self.short_messages:
            self.damaged = True
        for ch, rec in self.pending.items():
            n = self.unbound_messages.pop(ch, 0)
            self.problem(
                f"topic {rec.topic!r}: channel {ch} references schema id {rec.schema_id}, "
                f"which the file does not define; its {n} messages skipped"
            )
        if self.unbound_messages:
            n = sum(self.unbound_messages.values())
            ids = ", ".join(str(i) for i in sorted(self.unbound_messages))
            self.problem(f"{n} messages on undefined channel ids ({ids}) skipped")
        if self.short_messages:
            self.problem(f"{self.short_messages} message records shorter than their header skipped")
        n_blocks = sum(p.n_blocks for p in self.topics.values())
        if n_blocks == 0:
            # an intact MCAP file of another tool (inspect lists it); damage is damage
            other = not self.topics and not self.truncated and not self.lost_spans
            cls = NoICDTopicsError if other else FlightLogError
            raise cls(f"{self.path}: no ICD topics with readable blocks ({self._why_empty()})")
        topics: dict[str, TopicData] = {}
        for name in sorted(self.topics):
            parts = self.topics.pop(name)
            if parts.n_messages:
                topics[name] = parts.finish(self.problem)
            else:
                self.log(logging.DEBUG, "%s: topic %r has a channel but no messages",
                         self.path, name)
            del parts
        recovered = None
        if self.truncated or self.damaged:
            ends = [int(td.t_ns[-1]) for td in topics.values() if td.t_ns.size]  # sorted
            recovered = max(ends) if ends else None
        if self.spill is not None:
            release_mapped()  # the pages the checks above read
        return Flight(
            path=self.path,
            topics=topics,
            metadata=dict(self.metadata),
            truncated=self.truncated,
            recovered_until_ns=recovered,
            lost_spans_ns=tuple(self.lost_spans) + tuple(sorted(self.recording_spans)),
            ignored_topics=tuple(sorted(self.ignored_topics)),
            file_bytes=size,
            problems=tuple(self.problems),
        )

    def _why_empty(self) -> str:
        why = []
        if not self.topics:
            why.append("no channel on an ICD topic")
        else:
            n_msg = sum(p.n_messages for p in self.topics.values())
            n_bad = sum(p.n_bad for p in self.topics.values())
            why.append(f"{n_msg} ICD messages, {n_bad} malformed")
        if self.ignored_topics:
            why.append("other topics: " + ", ".join(repr(t) for t in sorted(self.ignored_topics)))
        if self.n_unbound:
            why.append(f"{self.n_unbound} messages on channels without a (surviving) definition")
        if self.refused_chunks:
            why.append(
                f"{self.refused_chunks} chunks refused over max_chunk_bytes={self.max_chunk_bytes}"
            )
        if len(self.lost_spans) > self.refused_chunks:
            why.append(f"{len(self.lost_spans) - self.refused_chunks} damaged chunks skipped")
        if self.truncated:
            why.append("file truncated")
        return "; ".join(why)


# --------------------------------------------------------------------------------------
# the parallel read


class _SerialOnly(Exception):
    """The file needs the serial reader; ``args[0]`` says why."""


class _ChunkRef(NamedTuple):
    offset: int  # file offset of the Chunk record
    end: int  # file offset just past it
    size: int  # declared uncompressed size, bytes
    t0_ns: int  # its header's message_start_time and message_end_time (the read's
    t1_ns: int  # progress)


class _PlanScan(_FlightScan):
    """A parallel read's pass in the parent: every top-level record handled exactly as
    the serial read handles it, except that chunks are listed, not decoded.

    Anything the serial read would report (a problem line, a cut chunk) or that it
    handles outside chunks (messages) raises :class:`_SerialOnly` while planning.
    """

    def __init__(self, path: Path, max_chunk_bytes: int, spill: Spill | None = None) -> None:
        super().__init__(path, max_chunk_bytes, spill)
        self.held = []
        self.planning = True
        self.chunk_refs: list[_ChunkRef] = []

    def new_window(self, size: int) -> bytearray:
        return bytearray(0)  # nothing is decoded here

    def problem(self, line: str) -> None:
        if self.planning:
            raise _SerialOnly(line)
        super().problem(line)

    def top_message(self, rs: RecordStream, h: RecordHead) -> None:
        raise _SerialOnly("messages outside chunks")

    def partial_chunk(self, rs: RecordStream, h: RecordHead) -> None:
        raise _SerialOnly("the file ends inside a chunk")

    def chunk(self, rs: RecordStream, h: RecordHead) -> None:
        header = self.chunk_header(rs, h)
        if header is None:
            return
        used = rs.pos - h.body_offset
        if self.chunk_size_ok(header, f"chunk at byte {h.offset}"):
            end = h.body_offset + h.length
            self.chunk_refs.append(_ChunkRef(h.offset, end, header.uncompressed_size,
                                             int(header.message_start_time_ns),
                                             int(header.message_end_time_ns)))
        rs.skip(h.length - used)


class _Plan(NamedTuple):
    scan: _PlanScan  # definitions, metadata, the topics' (empty) parts
    groups: list[list[_ChunkRef]]  # contiguous, in file order
    group_bytes: list[int]  # decompressed bytes of each group
    file_size: int
    window: int  # tasks in flight (fork_map's window)
    window_bytes: int  # of each task's window of decompressed records
    # shared memory (MAP_SHARED, made before the fork) through which the workers hand
    # their arrays over: window + 1 slots, task i writing slot i % (window + 1). The
    # parent is done with that slot's previous task, i - window - 1: fork_map submits
    # task i only when the parent asks for result i - window. None: results are
    # pickled whole.
    arena: mmap.mmap | None
    slot_bytes: int


def _plan(p: Path, max_chunk_bytes: int, n_workers: int, spill: Spill | None = None
          ) -> tuple[_Plan | None, str]:
    """Plan a parallel read of ``p``, or say why it must be read serially.

    Raises
    ------
    FlightLogError
        The file cannot be opened (as the serial reader would say).
    """
    scan = _PlanScan(p, max_chunk_bytes, spill)
    f, size = _open(p)
    try:
        scan.scan(f, size)
    except _SerialOnly as exc:
        return None, str(exc.args[0])
    except (OSError, FlightLogError) as exc:  # the serial reader reports these
        return None, str(exc)
    finally:
        f.close()
    refs = scan.chunk_refs
    why = ""
    if scan.truncated or scan.damaged:
        why = "damaged"
    elif (len(scan.schemas), len(scan.channels)) != scan.n_summary_defs:
        why = "definitions outside the summary"
    elif not scan.batches or scan.pending:
        why = "the summary does not define the ICD channels"
    elif len(scan.batches) != len(scan.topics):
        why = "a topic on several channels"  # their batches interleave by window
    if why:
        return None, why
    total = sum(r.size for r in refs)
    n_groups = min(len(refs), -(-total // _GROUP_BYTES))
    if n_groups < 2:
        return None, f"{total} bytes of chunk records"
    groups: list[list[_ChunkRef]] = [[]]
    group_bytes = [0]
    done = 0
    for r in refs:  # contiguous groups of about total / n_groups bytes each
        if group_bytes[-1] and done >= total * len(groups) / n_groups:
            groups.append([])
            group_bytes.append(0)
        groups[-1].append(r)
        group_bytes[-1] += r.size
        done += r.size
    window = 2 * n_workers
    # decoded arrays are about 0.5x (JSON) to 1.1x (protobuf) the records; a group
    # whose arrays do not fit is pickled whole
    slot = min(2 * max(group_bytes), _MAX_SLOT_BYTES) + 64 * _ALIGN
    slot = -(-slot // mmap.PAGESIZE) * mmap.PAGESIZE
    try:
        arena: mmap.mmap | None = mmap.mmap(-1, (window + 1) * slot, flags=mmap.MAP_SHARED)
    except (OSError, ValueError, AttributeError):  # pragma: no cover - no shared mmap
        arena = None
    logger.debug("%s: %d chunks, %d MiB, in %d groups over %d workers", p, len(refs),
                 total >> 20, len(groups), n_workers)
    json = any(not b.protobuf for b in scan.batches.values())
    window_bytes = _JSON_WORKER_WINDOW_BYTES if json else _WINDOW_BYTES
    return _Plan(scan, groups, group_bytes, size, window, window_bytes, arena, slot), ""


class _GroupResult(NamedTuple):
    why: str  # '' or why the serial reader must read the file instead
    topics: dict[str, _TopicShare]
    # the shares' arrays are in the arena: (dtype, offset, length) of each, per topic
    # (the shares' own lists are then empty); None: they are in the shares
    in_arena: dict[str, list[tuple[str, int, int]]] | None = None


def _decode_group(plan: _Plan, i: int) -> _GroupResult:
    """Task ``i`` of a parallel read, in a worker: decode group ``i - 1``.

    Task 0 is an empty group: its result arrives as soon as the workers run, which is
    when :func:`start_read` returns.
    """
    if i == 0:
        return _GroupResult("", {})
    refs = plan.groups[i - 1]
    scan = plan.scan.fresh()
    try:
        with io.BufferedReader(io.FileIO(plan.scan.path, "r"), buffer_size=256 * 1024) as f:
            if os.fstat(f.fileno()).st_size != plan.file_size:
                return _GroupResult("the file changed size", {})
            scan.span = (refs[0].offset, refs[-1].end)
            scan.window = scan.new_window(min(plan.group_bytes[i - 1], plan.window_bytes))
            for ref in refs:
                f.seek(ref.offset)
                rs = scan.rs = RecordStream(f, plan.file_size)
                h = rs.next_head()
                if h is None or h.opcode != Op.CHUNK or not h.complete:
                    return _GroupResult("the file changed", {})
                scan.chunk(rs, h)
            scan.flush_all()
    except (OSError, TruncatedRecord, FlightLogError) as exc:  # the serial read reports it
        return _GroupResult(str(exc) or type(exc).__name__, {})
    why = scan.unusual(plan.scan)
    if why:
        return _GroupResult(why, {})
    shares = {name: parts.share() for name, parts in scan.topics.items() if parts.n_messages}
    return _stow(plan, i, shares)


def _slot_offset(plan: _Plan, i: int) -> int:
    return (i % (plan.window + 1)) * plan.slot_bytes


def _stow(plan: _Plan, i: int, shares: dict[str, _TopicShare]) -> _GroupResult:
    """Task ``i``'s result, its arrays copied into its arena slot if they fit."""
    arena = plan.arena
    need = sum(a.nbytes + _ALIGN for share in shares.values() for a in share.arrays)
    if arena is None or need > plan.slot_bytes:
        return _GroupResult("", shares)
    at = _slot_offset(plan, i)
    layout: dict[str, list[tuple[str, int, int]]] = {}
    for name, share in shares.items():
        entries = layout[name] = []
        for a in share.arrays:
            n = a.nbytes
            arena[at : at + n] = a.data.cast("B")
            entries.append((a.dtype.str, at, a.size))
            at += -(-n // _ALIGN) * _ALIGN
        share.arrays.clear()
    return _GroupResult("", shares, layout)


def _append_group(plan: _Plan, i: int, res: _GroupResult, fraction_read: float) -> None:
    """Append task ``i``'s topics to the parent's parts, then free its arena slot."""
    topics = plan.scan.topics
    arena = plan.arena
    for name, share in res.topics.items():
        if res.in_arena is not None:
            assert arena is not None
            share.arrays[:] = [
                np.frombuffer(arena, dtype=np.dtype(dt), count=n, offset=at)
                for dt, at, n in res.in_arena[name]
            ]
        topics[name].append(share)
        share.arrays.clear()
    res.topics.clear()
    if res.in_arena is not None and arena is not None:
        # the copy mapped the slot's pages here too: unmap them from this process (its
        # RSS), but keep them in the shared memory, where the next task to use the slot
        # writes without faulting in new pages (MADV_REMOVE would free them: 10-15 %
        # slower reads of protobuf); they are freed when the read ends
        try:
            arena.madvise(mmap.MADV_DONTNEED, _slot_offset(plan, i), plan.slot_bytes)
        except (OSError, AttributeError):  # pragma: no cover - no madvise
            pass
    for parts in topics.values():
        parts.plan(fraction_read)


class FlightRead:
    """A read started by :func:`start_read`.

    Collect it once with :meth:`result`, or drop it with :meth:`cancel`; as a context
    manager it is cancelled on exit unless collected.

    From :func:`start_read` until it is collected, a SIGINT or SIGTERM cannot get lost
    (:class:`~rascal_reduce.core.files.InterruptGuard`): the caller's work meanwhile (the
    reduction's imports, in ``rascal-reduce run``) may swallow a ``KeyboardInterrupt``
    (one raised inside a C extension's import becomes an ``ImportError``, and libraries
    catch those), so :meth:`result` raises it again, and an exception that leaves the
    ``with`` block after an interrupt comes out as ``KeyboardInterrupt``.
    """

    def __init__(self, path: Path, max_chunk_bytes: int, spill: Spill | None = None,
                 progress: Progress | None = None) -> None:
        self._path = path
        self._max_chunk_bytes = max_chunk_bytes
        self._spill = spill
        self._progress = progress
        self._flight: Flight | None = None
        self._plan: _Plan | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._why_serial = ""
        self._collected = False
        self._guard = InterruptGuard().start()
        #: whether worker processes decoded the chunks (False: the serial reader read it)
        self.parallel = False

    @classmethod
    def _done(cls, flight: Flight) -> FlightRead:
        out = cls(flight.path, 0)
        out._flight = flight
        return out

    @classmethod
    def _parallel(cls, plan: _Plan, n_workers: int,
                  progress: Progress | None = None) -> FlightRead:
        out = cls(plan.scan.path, plan.scan.max_chunk_bytes, plan.scan.spill, progress)
        out._plan = plan
        out.parallel = True
        results = fork_map(
            lambda i: _decode_group(plan, i), len(plan.groups) + 1, n_workers, plan.window
        )
        # the empty first group: the workers are forked (from this thread, before any
        # other starts) and decoding once it is back
        try:
            with forking():
                next(results)
        except BaseException:
            close = getattr(results, "close", None)
            if close is not None:
                close()  # stops the workers (a Ctrl-C during the fork, say)
            out._guard.stop()
            raise
        out._thread = threading.Thread(
            target=out._collect, args=(results,), name="rascal-read", daemon=True
        )
        out._thread.start()
        return out

    def _collect(self, results: Generator[_GroupResult, None, None]) -> None:
        """Append the groups' arrays as they arrive (the background thread)."""
        plan = self._plan
        assert plan is not None
        total = sum(plan.group_bytes)
        done = 0
        # the read's progress in flight seconds: the chunks' message times decoded so far
        refs = [r for g in plan.groups for r in g]
        t_lo = min((r.t0_ns for r in refs), default=0)
        span_s = (max((r.t1_ns for r in refs), default=0) - t_lo) * 1e-9
        reached = t_lo
        try:
            for i, res in enumerate(results, start=1):
                if self._stop.is_set():
                    break
                if res.why:
                    self._why_serial = res.why
                    break
                done += plan.group_bytes[i - 1]
                _append_group(plan, i, res, done / total)
                if self._progress is not None and span_s > 0:
                    reached = max(reached, max(r.t1_ns for r in plan.groups[i - 1]))
                    self._progress("read", (reached - t_lo) * 1e-9, span_s)
        except BaseException as exc:  # handed to result()
            self._error = exc
        finally:
            try:
                results.close()  # stops the workers still running, if any
            except BaseException as exc:
                self._error = self._error or exc

    def _wait(self) -> None:
        if self._thread is not None:
            try:
                self._thread.join()
            except BaseException:  # Ctrl-C: stop the workers too
                self.cancel()
                raise
            self._thread = None

    def result(self) -> Flight:
        """Wait for the read; the :class:`Flight` (once: the handle lets go of it).

        Raises
        ------
        FlightLogError, ReductionError
            As :func:`read_flight`.
        KeyboardInterrupt
            A SIGINT or SIGTERM arrived since :func:`start_read`.
        RuntimeError
            Called again, or after :meth:`cancel`.
        """
        if self._collected:
            raise RuntimeError("FlightRead.result: already collected or cancelled")
        guard = self._guard
        try:
            guard.check()
            flight = self._result()
            guard.check()
            return flight
        except BaseException as exc:
            self.cancel()
            out = guard.translate(exc)
            if out is not exc:
                raise out from exc
            raise
        finally:
            guard.stop()

    def _result(self) -> Flight:
        self._wait()
        self._collected = True
        flight, self._flight = self._flight, None
        plan, self._plan = self._plan, None
        if flight is not None:
            return flight
        assert plan is not None
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        if self._why_serial:
            logger.debug("%s: read serially (%s)", self._path, self._why_serial)
            self.parallel = False
            del plan
            return _read_serial(self._path, self._max_chunk_bytes, self._spill)
        scan = plan.scan
        del plan
        scan.planning = False
        scan.release_logs()
        return scan.result(scan.size)

    def cancel(self) -> None:
        """Stop the workers, if they still run, and drop the read. Idempotent."""
        self._stop.set()
        try:
            if self._thread is not None:
                self._thread.join()
                self._thread = None
        finally:
            self._collected = True
            self._flight = None
            self._plan = None
            self._error = None
            self._guard.stop()

    def __enter__(self) -> FlightRead:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.cancel()
        if exc is not None:
            out = self._guard.translate(exc)
            if out is not exc:  # what an interrupt became in the caller's work
                raise out from exc
