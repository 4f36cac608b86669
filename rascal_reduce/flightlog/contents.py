"""What any MCAP file holds, ICD or not: its channels (topic, schema, encodings, message
count, time span, rate) and its metadata records, as ``mcap info`` lists them.

``rascal-reduce inspect`` shows this for an MCAP file without ICD topics (the file a user
inspects to write an import map, ``docs/how-to/import.md``). Every message is read
for its channel and log time (its chunk decompressed, its data never decoded); the
summary adds the channels and schemas that have no messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from rascal_reduce.core.errors import FlightLogError


@dataclass(frozen=True)
class ChannelContents:
    """One channel of an MCAP file: its topic, schema name and encoding, message encoding,
    message count, first and last log time (ns; ``None`` without messages) and mean
    message rate (Hz; ``None`` with fewer than two messages)."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    n_messages: int
    start_ns: int | None
    end_ns: int | None

    @property
    def rate_hz(self) -> float | None:
        if self.n_messages < 2 or self.start_ns is None or self.end_ns is None \
                or self.end_ns <= self.start_ns:
            return None
        return (self.n_messages - 1) / ((self.end_ns - self.start_ns) * 1e-9)


@dataclass(frozen=True)
class McapContents:
    """An MCAP file's channels (in topic order) and metadata records (name to their
    string map), and its profile (``""`` if none)."""

    path: Path
    profile: str
    channels: tuple[ChannelContents, ...]
    metadata: dict[str, dict[str, str]]


def mcap_contents(path: str | Path) -> McapContents:
    """Read what ``path`` holds (its records' headers only).

    Raises
    ------
    FlightLogError
        Not a readable MCAP file.
    """
    p = Path(path)
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            counts: dict[int, int] = {}
            first: dict[int, int] = {}
            last: dict[int, int] = {}
            schemas: dict[int, tuple[str, str]] = {}
            channels: dict[int, tuple[str, str, int]] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                cid = channel.id
                if cid not in channels:
                    channels[cid] = (channel.topic, channel.message_encoding, channel.schema_id)
                    if schema is not None:
                        schemas[channel.schema_id] = (schema.name, schema.encoding)
                counts[cid] = counts.get(cid, 0) + 1
                t = int(message.log_time)
                first[cid] = min(first.get(cid, t), t)
                last[cid] = max(last.get(cid, t), t)
            summary = reader.get_summary()
            if summary is not None:  # channels without messages are listed too
                for cid, ch in summary.channels.items():
                    channels.setdefault(cid, (ch.topic, ch.message_encoding, ch.schema_id))
                for sid, sc in summary.schemas.items():
                    schemas.setdefault(sid, (sc.name, sc.encoding))
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except (OSError, McapError, ValueError, EOFError) as exc:
        raise FlightLogError(f"{p}: not a readable MCAP file ({exc})") from None
    out = []
    for cid, (topic, enc, sid) in channels.items():
        sname, senc = schemas.get(sid, ("", ""))
        out.append(ChannelContents(topic, sname, senc, enc, counts.get(cid, 0),
                                   first.get(cid), last.get(cid)))
    out.sort(key=lambda c: c.topic)
    return McapContents(p, header.profile, tuple(out), metadata)
