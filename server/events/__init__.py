"""Events in the database: insert (the one write path for reports and audio detections), query with
keyset paging, and the live stream (an in-process broadcaster fed after commit, plus a database poll
so events written by other processes, e.g. ``navtiles worker``, reach the stream too).

Writers call :func:`insert_events` inside a :func:`durable_transaction`, then :func:`publish_committed`
after the commit; :func:`store_events` does all three.

The parts, each importable on its own: :mod:`~server.events.rows` (the table's columns and times),
:mod:`~server.events.store` (writing), :mod:`~server.events.writers` (the durable write connection of
each database), :mod:`~server.events.query` (filters and paging), :mod:`~server.events.hub` (fan-out
to open streams) and :mod:`~server.events.sse` (the stream's body).
"""

from server.events.hub import EventHub, has_subscribers, publish_committed, register_hub
from server.events.query import (
    EventFilter,
    decode_cursor,
    encode_cursor,
    events_after,
    last_seq,
    query_events,
)
from server.events.rows import (
    COLUMNS,
    event_from_row,
    events_from_rows,
    format_us,
    position_columns,
    position_from_columns,
    to_us,
)
from server.events.sse import STREAM_PAGE, event_stream, server_exiting, sse_frame
from server.events.store import (
    NewEvent,
    SensorFrame,
    event_id_for_report,
    event_rows,
    insert_events,
    sensor_frames,
    store_events,
    write_rows,
)
from server.events.writers import durable_transaction

__all__ = [
    "COLUMNS", "STREAM_PAGE", "EventFilter", "EventHub", "NewEvent", "SensorFrame", "decode_cursor",
    "durable_transaction", "encode_cursor", "event_from_row", "event_id_for_report", "event_rows",
    "event_stream", "events_after", "events_from_rows", "format_us", "has_subscribers", "insert_events",
    "last_seq", "position_columns", "position_from_columns", "publish_committed", "query_events",
    "register_hub", "sensor_frames", "server_exiting", "sse_frame", "store_events", "to_us", "write_rows",
]
