"""What is in a flight log: per-topic rates, spans, gaps and invalid samples.

:func:`inspect_flight` is pure: it works on a decoded
:class:`~rascal_reduce.flightlog.Flight` (the CLI's ``inspect`` command reads the file
with :func:`~rascal_reduce.flightlog.read_flight` and prints
:meth:`FlightInspection.format_text` or :meth:`FlightInspection.to_dict`).

Definitions, per topic, over the sample times ``t_ns``:

- ``rate_hz = 1 / median(interval)``, over the positive intervals between consecutive
  samples;
- a *gap* is an interval longer than ``GAP_FACTOR`` (1.5) times the median interval;
  ``longest_gap_s`` is the longest such interval (``None`` without gaps);
- ``duration_s = (end_ns - start_ns) / 1e9``;
- ``invalid`` counts, per field, the samples the reader made NaN (null, NaN, infinite
  or absurd values).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from rascal_reduce.flightlog.contents import McapContents
from rascal_reduce.flightlog.reader import Flight, TopicData

#: an interval longer than this many median intervals is a gap
GAP_FACTOR = 1.5


@dataclass(frozen=True)
class TopicInspection:
    """Summary of one topic.

    Attributes
    ----------
    topic, schema_name, message_encoding : str
    n_messages : int
        Blocks in the file, malformed ones included.
    n_bad_blocks : int
        Malformed blocks the reader skipped.
    n_samples : int
        Samples (sample times) read.
    rate_hz : float or None
        ``1 / median`` positive sample interval; ``None`` with fewer than two samples.
    start_ns, end_ns : int or None
        First and last sample time, ns since the Unix epoch.
    duration_s : float or None
        ``(end_ns - start_ns) / 1e9``.
    n_gaps : int
        Sample intervals longer than ``GAP_FACTOR`` x the median interval.
    longest_gap_s : float or None
        The longest of those intervals, s; ``None`` without gaps.
    invalid : dict of str to int
        Per field, samples that are NaN (invalid or absurd in the file).
    """

    topic: str
    schema_name: str
    message_encoding: str
    n_messages: int
    n_bad_blocks: int
    n_samples: int
    rate_hz: float | None
    start_ns: int | None
    end_ns: int | None
    duration_s: float | None
    n_gaps: int
    longest_gap_s: float | None
    invalid: dict[str, int]


@dataclass(frozen=True)
class FlightInspection:
    """Summary of a flight log.

    Attributes
    ----------
    path : str
    file_bytes : int
    metadata : dict of str to str
    topics : tuple of TopicInspection
        In topic order.
    start_ns, end_ns : int or None
        Earliest and latest sample over all topics, ns since the Unix epoch.
    duration_s : float or None
    truncated : bool
    recovered_until_ns : int or None
    lost_spans_ns : tuple of (int, int)
    ignored_topics : tuple of str
    problems : tuple of str
    """

    path: str
    file_bytes: int
    metadata: dict[str, str]
    topics: tuple[TopicInspection, ...]
    start_ns: int | None
    end_ns: int | None
    duration_s: float | None
    truncated: bool
    recovered_until_ns: int | None
    lost_spans_ns: tuple[tuple[int, int], ...]
    ignored_topics: tuple[str, ...]
    problems: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (ints, floats, strings, lists, ``None``)."""
        d = asdict(self)
        d["topics"] = [asdict(t) for t in self.topics]
        d["lost_spans_ns"] = [list(s) for s in self.lost_spans_ns]
        d["ignored_topics"] = list(self.ignored_topics)
        d["problems"] = list(self.problems)
        return d

    def format_text(self) -> str:
        """A readable report: header lines, one table row per topic, then problems."""
        lines = [f"{self.path}  ({self.file_bytes / 1e6:.1f} MB)"]
        if self.metadata:
            lines.append("metadata: " + ", ".join(f"{k}={v}" for k, v in self.metadata.items()))
        if self.start_ns is not None and self.end_ns is not None:
            lines.append(
                f"span: {_utc(self.start_ns)} .. {_utc(self.end_ns)}  ({self.duration_s:.3f} s)"
            )
        if self.truncated:
            until = _utc(self.recovered_until_ns) if self.recovered_until_ns is not None else "-"
            lines.append(f"TRUNCATED: recovered until {until}")
        elif self.recovered_until_ns is not None:
            lines.append(f"DAMAGED: last sample recovered {_utc(self.recovered_until_ns)}")
        for s0, s1 in self.lost_spans_ns:
            lines.append(f"lost: {_utc(s0)} .. {_utc(s1)}")
        header = (
            "topic",
            "schema",
            "enc",
            "msgs",
            "bad",
            "samples",
            "rate_hz",
            "duration_s",
            "gaps",
            "longest_gap_s",
            "invalid",
        )
        rows = [header]
        for t in self.topics:
            rows.append(
                (
                    t.topic,
                    t.schema_name,
                    t.message_encoding,
                    str(t.n_messages),
                    str(t.n_bad_blocks),
                    str(t.n_samples),
                    _num(t.rate_hz, ".1f"),
                    _num(t.duration_s, ".3f"),
                    str(t.n_gaps),
                    _num(t.longest_gap_s, ".3f"),
                    " ".join(f"{k}={v}" for k, v in t.invalid.items() if v) or "0",
                )
            )
        widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
        numeric = set(range(3, 10))
        for r in rows:
            cells = [
                c.rjust(w) if i in numeric else c.ljust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            ]
            lines.append("  ".join(cells).rstrip())
        if self.ignored_topics:
            lines.append("ignored topics: " + ", ".join(self.ignored_topics))
        if self.problems:
            lines.append("problems:")
            lines += [f"  - {p}" for p in self.problems]
        return "\n".join(lines)


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def _utc(t_ns: int) -> str:
    dt = datetime.fromtimestamp(t_ns // 1_000_000_000, tz=UTC)
    return dt.strftime("%Y-%m-%dT%H:%M:%S") + f".{t_ns % 1_000_000_000 // 1_000_000:03d}Z"


def inspect_topic(td: TopicData) -> TopicInspection:
    """Summarise one topic (see the module docstring for the definitions)."""
    t = td.t_ns
    n = int(t.size)
    rate_hz = longest = None
    n_gaps = 0
    if n >= 2:
        d = np.diff(t)
        pos = d[d > 0]
        if pos.size:
            median_ns = float(np.median(pos))
            rate_hz = 1e9 / median_ns
            gaps = d[d > GAP_FACTOR * median_ns]
            n_gaps = int(gaps.size)
            longest = float(gaps.max()) / 1e9 if n_gaps else None
    start = int(t.min()) if n else None
    end = int(t.max()) if n else None
    return TopicInspection(
        topic=td.topic,
        schema_name=td.schema_name,
        message_encoding=td.message_encoding,
        n_messages=td.n_messages,
        n_bad_blocks=td.n_bad_blocks,
        n_samples=n,
        rate_hz=rate_hz,
        start_ns=start,
        end_ns=end,
        duration_s=(end - start) / 1e9 if start is not None and end is not None else None,
        n_gaps=n_gaps,
        longest_gap_s=longest,
        invalid=dict(td.n_nonfinite),
    )


def inspect_flight(flight: Flight) -> FlightInspection:
    """Summarise a decoded flight log.

    Parameters
    ----------
    flight : Flight
        From :func:`~rascal_reduce.flightlog.read_flight`.

    Returns
    -------
    FlightInspection
    """
    topics = tuple(inspect_topic(td) for td in flight.topics.values())
    starts = [t.start_ns for t in topics if t.start_ns is not None]
    ends = [t.end_ns for t in topics if t.end_ns is not None]
    start = min(starts) if starts else None
    end = max(ends) if ends else None
    return FlightInspection(
        path=str(flight.path),
        file_bytes=flight.file_bytes,
        metadata=dict(flight.metadata),
        topics=topics,
        start_ns=start,
        end_ns=end,
        duration_s=(end - start) / 1e9 if start is not None and end is not None else None,
        truncated=flight.truncated,
        recovered_until_ns=flight.recovered_until_ns,
        lost_spans_ns=flight.lost_spans_ns,
        ignored_topics=flight.ignored_topics,
        problems=flight.problems,
    )


#: what an MCAP file without ICD topics needs (``format_mcap_contents``)
NO_ICD_HINT = (
    "No ICD topics (../shared/icd.md, section 3) were found, so this file cannot be reduced "
    "as it is. To reduce it, map its topics onto the ICD's: export them to CSV or Parquet "
    "(one file per topic, or any columns with a map TOML) and run `rascal-reduce import` "
    "(docs/how-to/import.md)."
)


def mcap_contents_dict(c: McapContents) -> dict[str, Any]:
    """:class:`~rascal_reduce.flightlog.contents.McapContents` as JSON-ready data."""
    return {
        "path": str(c.path), "icd": False, "profile": c.profile,
        "channels": [{**asdict(ch), "rate_hz": ch.rate_hz} for ch in c.channels],
        "metadata": c.metadata, "hint": NO_ICD_HINT,
    }


def format_mcap_contents(c: McapContents) -> str:
    """The text ``inspect`` prints for an MCAP file without ICD topics: every channel
    (topic, schema and its encoding, message encoding, messages, span, rate), the metadata
    records, and how to map the topics (``mcap info``'s view, and what to do next)."""
    lines = [f"{c.path}: an MCAP file without ICD topics"
             + (f" (profile {c.profile!r})" if c.profile else "")]
    head = ("topic", "schema (encoding)", "message encoding", "messages", "span s", "rate Hz")
    rows = []
    for ch in c.channels:
        span = (None if ch.start_ns is None or ch.end_ns is None
                else (ch.end_ns - ch.start_ns) * 1e-9)
        schema = f"{ch.schema_name} ({ch.schema_encoding})" if ch.schema_name else "(none)"
        rows.append((ch.topic, schema, ch.message_encoding or "(none)", str(ch.n_messages),
                     _num(span, ".3f"), _num(ch.rate_hz, ".1f")))
    if rows:
        widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
        for r in (head, *rows):
            cells = (v.ljust(w) for v, w in zip(r, widths, strict=True))
            lines.append(("  " + "  ".join(cells)).rstrip())
    else:
        lines.append("  no channels")
    for name, meta in sorted(c.metadata.items()):
        pairs = ", ".join(f"{k}={v}" for k, v in sorted(meta.items()))
        lines.append(f"metadata {name}: {pairs or '(empty)'}")
    lines.append(NO_ICD_HINT)
    return "\n".join(lines)
