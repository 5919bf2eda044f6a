"""Reading and repairing the harness's MCAP recordings.

The writer lives in :mod:`hil.record`; this module is the read side the rest of the project uses
(tests, checks, review) and the logic behind ``hil recover``:

- :func:`summary` describes a recording, finished or not;
- :func:`read_json` / :func:`read_proto` return a topic's messages with their sim time;
- :func:`recover` rebuilds a proper indexed MCAP from a truncated ``.partial``.

Finished files are read through their summary and chunk indexes (``make_reader``, seeking); files
without a footer (a ``.partial`` left by a crash) are read linearly with mcap's ``StreamReader``,
which tolerates nothing, so :class:`_TolerantScan` stops at the first record that does not parse,
does not fit in the file or fails its CRC, and reports the rest as truncated.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import zstandard
from google.protobuf.message import Message as ProtoMessage
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hil.errors import InputError

#: Name of the metadata record the recorder writes first: t0 and the time convention.
RECORDING_METADATA = "hil.recording"

_P = TypeVar("_P", bound=ProtoMessage)


class RecordingError(InputError):
    """A recording could not be written or read; the message is one line naming the file."""


@dataclass(frozen=True)
class ChannelSummary:
    """One channel of a recording: topic, schema and message count."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording holds. ``finished``: footer and closing magic present; ``indexed``: the
    summary section has chunk indexes and statistics (readable by seeking, as Foxglove does)."""

    path: Path
    finished: bool
    indexed: bool
    channels: dict[str, ChannelSummary]
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    message_count: int
    start_log_time_ns: int | None
    end_log_time_ns: int | None
    profile: str = ""
    truncated: bool = False


@dataclass(frozen=True)
class RecoverReport:
    """What :func:`recover` got back. ``truncated``: the source ended before its footer or had a
    bad record, so its tail was dropped."""

    messages: int
    channels: int
    schemas: int
    last_log_time_ns: int | None
    truncated: bool
    metadata: int = 0
    attachments: int = 0
    stop_reason: str = ""


# Everything a torn or corrupt tail can raise inside mcap's stream reader: EndOfFile,
# InvalidMagic, RecordLengthLimitExceeded (McapError); CRCValidationError, bad UTF-8 (ValueError);
# short struct reads (struct.error); a torn zstd frame (ZstdError); lz4 (RuntimeError).
_TORN = (McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError, EOFError)


def _check_file(path: Path) -> int:
    """Return the size of ``path`` or raise RecordingError if it is not a readable file."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e.strerror or e}") from None
    if not path.is_file():
        raise RecordingError(f"{path}: not a regular file")
    return st.st_size


class _TolerantScan:
    """Linear read of an MCAP, stopping quietly at a torn or corrupt tail.

    Iterate to get records in file order (chunk contents expanded; a chunk is yielded whole or
    not at all, after its CRC is checked). Afterwards ``truncated`` and ``stop_reason`` say why
    the scan ended. Raises RecordingError if the file is missing, not an MCAP, or has no header.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = _check_file(path)
        self.truncated = False
        self.stop_reason = ""
        self.header: Header | None = None

    def __iter__(self) -> Iterator[McapRecord]:
        with open(self.path, "rb") as f:
            # validate_crcs: chunk CRCs (and the data-section CRC when the writer set one).
            # record_size_limit: a garbage length in a torn tail must not make us allocate GiBs.
            reader = StreamReader(f, validate_crcs=True, record_size_limit=max(self.size, 1))
            records = reader.records
            try:
                first = next(records)
            except StopIteration:
                raise RecordingError(f"{self.path}: empty MCAP (no header)") from None
            except _TORN as e:
                what = "not an MCAP file" if self.size < 8 or "magic" in str(e) else "unreadable header"
                raise RecordingError(f"{self.path}: {what} ({_describe(e)})") from None
            if not isinstance(first, Header):
                raise RecordingError(f"{self.path}: first record is {type(first).__name__}, not Header")
            self.header = first
            yield first
            footer_seen = False
            try:
                for record in records:
                    if isinstance(record, Footer):
                        footer_seen = True
                    yield record
            except _TORN as e:
                self.truncated = True
                self.stop_reason = f"stopped at byte ~{f.tell()}: {_describe(e)}"
                return
            if not footer_seen:  # pragma: no cover - StreamReader only returns after a footer
                self.truncated = True
                self.stop_reason = "no footer"


def _describe(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _finished_reader_summary(path: Path) -> Any | None:
    """The mcap Summary of a finished file, or None when the file has no usable footer/summary."""
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary()
        except _TORN:
            return None


def _t0_from_metadata(path: Path, metadata: dict[str, dict[str, str]]) -> int:
    for name in (RECORDING_METADATA, "run"):
        value = metadata.get(name, {}).get("t0_wall_ns")
        if value is not None:
            try:
                return int(value)
            except ValueError:
                raise RecordingError(f"{path}: metadata {name!r} has a bad t0_wall_ns {value!r}") from None
    raise RecordingError(f"{path}: no t0_wall_ns in metadata {RECORDING_METADATA!r} or 'run'")


def _iter_topic(path: Path, topic: str) -> tuple[int, list[tuple[int, bytes]]]:
    """(t0_wall_ns, [(log_time_ns, data)]) for one topic, from the index when the file is finished,
    else from a tolerant linear scan; raises RecordingError for an unknown topic."""
    _check_file(path)
    summ = _finished_reader_summary(path)
    if summ is not None:
        if topic not in {c.topic for c in summ.channels.values()}:
            raise RecordingError(f"{path}: no channel {topic!r}")
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            try:
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                out = [(m.log_time, m.data) for _, _, m in reader.iter_messages(topics=[topic])]
            except _TORN as e:
                raise RecordingError(f"{path}: corrupt recording ({_describe(e)})") from None
        return _t0_from_metadata(path, metadata), out
    scan = _TolerantScan(path)
    channel_ids: set[int] = set()
    metadata = {}
    out = []
    for record in scan:
        if isinstance(record, Channel) and record.topic == topic:
            channel_ids.add(record.id)
        elif isinstance(record, Message) and record.channel_id in channel_ids:
            out.append((record.log_time, record.data))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
    if not channel_ids:
        raise RecordingError(f"{path}: no channel {topic!r}")
    out.sort(key=lambda x: x[0])
    return _t0_from_metadata(path, metadata), out


def _sim_us(log_time_ns: int, t0_wall_ns: int) -> int:
    return (log_time_ns - t0_wall_ns) // 1000


def read_json(path: Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    """All messages of a JSON topic as ``(sim_time_us, payload)``, in log-time order.

    Works on finished files (through the index, CRCs checked) and on ``.partial`` files (linear
    scan up to the torn tail)."""
    t0, rows = _iter_topic(Path(path), topic)
    try:
        return [(_sim_us(t, t0), json.loads(data)) for t, data in rows]
    except ValueError as e:
        raise RecordingError(f"{path}: topic {topic!r} holds a message that is not JSON ({e})") from None


def read_proto(path: Path, topic: str, message_type: type[_P]) -> list[tuple[int, _P]]:
    """All messages of a protobuf topic as ``(sim_time_us, message)``, in log-time order."""
    t0, rows = _iter_topic(Path(path), topic)
    return [(_sim_us(t, t0), message_type.FromString(data)) for t, data in rows]


def summary(path: Path) -> RecordingSummary:
    """Describe a recording: channels with schema names and counts, metadata, attachment names,
    and whether it is finished and indexed. A ``.partial`` is scanned up to its torn tail."""
    path = Path(path)
    _check_file(path)
    summ = _finished_reader_summary(path)
    if summ is not None:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        stats = summ.statistics
        counts: dict[int, int] = dict(stats.channel_message_counts) if stats else {}
        channels = {
            c.topic: _channel_summary(c, summ.schemas.get(c.schema_id), counts.get(c.id, 0))
            for c in summ.channels.values()
        }
        total = stats.message_count if stats else sum(counts.values())
        return RecordingSummary(
            path=path,
            finished=True,
            indexed=bool(summ.chunk_indexes) and stats is not None,
            channels=channels,
            metadata=metadata,
            attachments=[a.name for a in summ.attachment_indexes],
            message_count=total,
            start_log_time_ns=stats.message_start_time if stats and total else None,
            end_log_time_ns=stats.message_end_time if stats and total else None,
            profile=header.profile,
        )
    scan = _TolerantScan(path)
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    n_by_channel: dict[int, int] = {}
    metadata = {}
    attachments: list[str] = []
    start: int | None = None
    end: int | None = None
    for record in scan:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            chans[record.id] = record
        elif isinstance(record, Message):
            n_by_channel[record.channel_id] = n_by_channel.get(record.channel_id, 0) + 1
            start = record.log_time if start is None else min(start, record.log_time)
            end = record.log_time if end is None else max(end, record.log_time)
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            attachments.append(record.name)
    return RecordingSummary(
        path=path,
        finished=False,
        indexed=False,
        channels={
            c.topic: _channel_summary(c, schemas.get(c.schema_id), n_by_channel.get(c.id, 0))
            for c in chans.values()
        },
        metadata=metadata,
        attachments=attachments,
        message_count=sum(n_by_channel.values()),
        start_log_time_ns=start,
        end_log_time_ns=end,
        profile=scan.header.profile if scan.header else "",
        truncated=scan.truncated,
    )


def _channel_summary(channel: Channel, schema: Schema | None, count: int) -> ChannelSummary:
    return ChannelSummary(
        topic=channel.topic,
        schema_name=schema.name if schema else "",
        schema_encoding=schema.encoding if schema else "",
        message_encoding=channel.message_encoding,
        message_count=count,
    )


@dataclass
class _Remap:
    """Source ids -> ids in the rebuilt file (the mcap Writer numbers schemas/channels itself)."""

    schemas: dict[int, int] = field(default_factory=dict)
    channels: dict[int, int] = field(default_factory=dict)


def recover(src: Path, dst: Path) -> RecoverReport:
    """Rebuild an indexed MCAP at ``dst`` from everything readable in ``src``.

    ``src`` is typically the ``.partial`` a SIGKILL left behind: it is read linearly with mcap's
    stream reader, CRCs checked, and the scan stops at the first torn or bad record. Schemas,
    channels (including those only listed in a clean file's summary), messages, metadata and
    attachments are rewritten, in order, with a fresh summary and indexes. A clean file recovers to
    an equivalent file. ``dst`` is written to ``dst.tmp`` and renamed, so it never exists half-done.
    Raises RecordingError if ``src`` is missing, not an MCAP, or has no readable header.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"{src}: recover needs a destination other than the source")
    scan = _TolerantScan(src)
    tmp = dst.with_name(dst.name + ".tmp")
    remap = _Remap()
    messages = metadata = attachments = 0
    last: int | None = None
    try:
        with open(tmp, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD, enable_data_crcs=True)
            for record in scan:
                if isinstance(record, Header):
                    writer.start(profile=record.profile, library=f"{record.library} (recovered)")
                elif isinstance(record, Schema):
                    if record.id not in remap.schemas:
                        remap.schemas[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                elif isinstance(record, Channel):
                    if record.id not in remap.channels:
                        if record.schema_id != 0 and record.schema_id not in remap.schemas:
                            scan.truncated = True
                            scan.stop_reason = f"channel {record.topic!r} before its schema"
                            break
                        remap.channels[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            remap.schemas.get(record.schema_id, 0),
                            dict(record.metadata),
                        )
                elif isinstance(record, Message):
                    cid = remap.channels.get(record.channel_id)
                    if cid is None:
                        scan.truncated = True
                        scan.stop_reason = f"message on unknown channel id {record.channel_id}"
                        break
                    writer.add_message(
                        cid, record.log_time, record.data, record.publish_time, record.sequence
                    )
                    messages += 1
                    last = record.log_time if last is None else max(last, record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    metadata += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type, record.data
                    )
                    attachments += 1
            writer.finish()
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, dst)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{dst}: cannot write recovered file: {e.strerror or e}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return RecoverReport(
        messages=messages,
        channels=len(remap.channels),
        schemas=len(remap.schemas),
        last_log_time_ns=last,
        truncated=scan.truncated,
        metadata=metadata,
        attachments=attachments,
        stop_reason=scan.stop_reason,
    )


__all__ = [
    "RECORDING_METADATA",
    "ChannelSummary",
    "RecordingError",
    "RecordingSummary",
    "RecoverReport",
    "read_json",
    "read_proto",
    "recover",
    "summary",
]
