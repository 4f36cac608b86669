"""Flight logs: the ICD's MCAP files (ICD section 3), read into arrays and written.

``read_flight`` decodes a flight log (any MCAP layout, JSON or protobuf blocks) into a
:class:`Flight` of per-topic :class:`TopicData` arrays, recovering what it can from
damaged files; :class:`FlightWriter` writes one. See ``docs/flightlog.md``.
"""

from rascal_reduce.flightlog.reader import (
    ABSURD_ABS_VALUE,
    DEFAULT_MAX_CHUNK_BYTES,
    Flight,
    TopicData,
    read_flight,
)
from rascal_reduce.flightlog.writer import FlightWriter, Series, json_schema

__all__ = [
    "ABSURD_ABS_VALUE",
    "DEFAULT_MAX_CHUNK_BYTES",
    "Flight",
    "FlightWriter",
    "Series",
    "TopicData",
    "json_schema",
    "read_flight",
]
