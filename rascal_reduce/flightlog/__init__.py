"""Flight logs: the ICD's MCAP files (ICD section 3), read into arrays and written.

``read_flight`` decodes a flight log (any MCAP layout, JSON or protobuf blocks) into a
:class:`Flight` of per-topic :class:`TopicData` arrays, recovering what it can from
damaged files, in parallel worker processes where it can (:func:`start_read` starts
a read that the caller collects later); :class:`FlightWriter` writes one. See
``docs/flightlog.md``.
"""

from rascal_reduce.flightlog.reader import (
    ABSURD_ABS_VALUE,
    DEFAULT_MAX_CHUNK_BYTES,
    Flight,
    FlightRead,
    TopicData,
    read_flight,
    start_read,
)
from rascal_reduce.flightlog.writer import FlightWriter, Series, json_schema

__all__ = [
    "ABSURD_ABS_VALUE",
    "DEFAULT_MAX_CHUNK_BYTES",
    "Flight",
    "FlightRead",
    "FlightWriter",
    "Series",
    "TopicData",
    "json_schema",
    "read_flight",
    "start_read",
]
