"""Flight logs: MCAP files with Foxglove schemas, written during a run, read back for replay."""

from __future__ import annotations

from perch.logs.mcap_log import (
    IMAGE_FORMATS,
    SCHEMAS,
    TOPICS,
    FlightLogError,
    FlightLogReader,
    FlightLogWriter,
    LogEvent,
    LogMessage,
    Truth,
    ns_from_s,
)

__all__ = [
    "IMAGE_FORMATS",
    "SCHEMAS",
    "TOPICS",
    "FlightLogError",
    "FlightLogReader",
    "FlightLogWriter",
    "LogEvent",
    "LogMessage",
    "Truth",
    "ns_from_s",
]
