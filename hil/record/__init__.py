"""The harness's MCAP recordings: writing, reading, repairing, and the topics they hold.

- :mod:`hil.record.writer`: :class:`Recorder`, the crash-safe writer the simulated loop calls;
- :mod:`hil.record.writer_process`: the process that owns the mcap Writer of one recording;
- :mod:`hil.record.reader`: the one reader (:func:`load` -> :class:`Run`, :func:`summary`,
  :func:`read_json`, :func:`read_proto`) that review, export, identify, the checks and the tests use;
- :mod:`hil.record.repair`: :func:`recover`, rebuilding an indexed file from a torn ``.partial``;
- :mod:`hil.record.topics`: the topic names and the JSON schemas of the harness's own types.

The names below are imported lazily: ``python -m hil.record.writer_process`` and ``import hil`` must
not pay for numpy, protobuf and mcap's reader.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from hil.errors import InputError

#: The MCAP header's profile of every recording the harness writes.
PROFILE = "aerial-hil"
#: Name of the metadata record the recorder writes first: t0 and the time convention.
RECORDING_METADATA = "hil.recording"


class RecordingError(InputError):
    """A recording could not be written or read; the message is one line naming the file."""


_LAZY = {
    "Recorder": "writer",
    "RecorderStats": "writer",
    "bytes_schema": "topics",
    "encode_json": "writer",
    "file_descriptor_set": "writer",
    "json_default": "writer",
    "Attachment": "reader",
    "ChannelSummary": "reader",
    "FaultWindow": "reader",
    "RecordingSummary": "reader",
    "Run": "reader",
    "Topic": "reader",
    "load": "reader",
    "read_json": "reader",
    "read_proto": "reader",
    "summary": "reader",
    "trajectory_distance": "reader",
    "RecoverReport": "repair",
    "recover": "repair",
}

if TYPE_CHECKING:
    from hil.record.reader import (
        Attachment,
        ChannelSummary,
        FaultWindow,
        RecordingSummary,
        Run,
        Topic,
        load,
        read_json,
        read_proto,
        summary,
        trajectory_distance,
    )
    from hil.record.repair import RecoverReport, recover
    from hil.record.topics import bytes_schema
    from hil.record.writer import Recorder, RecorderStats, encode_json, file_descriptor_set, json_default


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hil.record' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"hil.record.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "PROFILE",
    "RECORDING_METADATA",
    "Attachment",
    "ChannelSummary",
    "FaultWindow",
    "Recorder",
    "RecorderStats",
    "RecordingError",
    "RecordingSummary",
    "RecoverReport",
    "Run",
    "Topic",
    "bytes_schema",
    "encode_json",
    "file_descriptor_set",
    "json_default",
    "load",
    "read_json",
    "read_proto",
    "recover",
    "summary",
    "trajectory_distance",
]
