"""Repairing a recording: a tolerant linear scan of an MCAP file, and :func:`recover`.

A ``.partial`` left by a crash has no footer. mcap's ``StreamReader`` reads it linearly but tolerates
nothing, so :class:`TolerantScan` stops at the first record that does not parse, does not fit in the
file or fails its CRC, and reports the rest as truncated. :func:`recover` (``hil recover``) rewrites
everything before that point (:func:`kept`) as a proper indexed file; :func:`hil.record.reader.load`
reads a ``.partial`` through the same :func:`kept`, so a review sees exactly what ``hil recover`` keeps.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hil.record import RecordingError

#: Appended to the header's library string by :func:`recover`, so a reader can tell a rebuilt file.
RECOVERED_MARK = " (recovered)"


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

    def line(self, src: Path | str, dst: Path | str) -> str:
        """What ``hil recover`` prints: whether ``src`` was truncated (its run never finished) or
        already finished, and what ``dst`` now holds."""
        held = f"{self.messages} messages on {self.channels} channels"
        if self.truncated:
            why = f" ({self.stop_reason})" if self.stop_reason else ""
            return f"{src}: truncated{why}, the run never finished; recovered {held} into {dst} (indexed)"
        return f"{src}: already finished; rewrote {held} into {dst} (indexed)"


# Everything a torn or corrupt tail can raise inside mcap's stream reader: EndOfFile,
# InvalidMagic, RecordLengthLimitExceeded (McapError); CRCValidationError, bad UTF-8 (ValueError);
# short struct reads (struct.error); a torn zstd frame (ZstdError); lz4 (RuntimeError).
TORN = (McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError, EOFError)


def check_file(path: Path) -> int:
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


class TolerantScan:
    """Linear read of an MCAP, stopping quietly at a torn or corrupt tail.

    Iterate to get records in file order (chunk contents expanded; a chunk is yielded whole or
    not at all, after its CRC is checked). Afterwards ``truncated`` and ``stop_reason`` say why
    the scan ended. Raises RecordingError if the file is missing, not an MCAP, or has no header.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = check_file(path)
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
            except TORN as e:
                what = "not an MCAP file" if self.size < 8 or "magic" in str(e) else "unreadable header"
                raise RecordingError(f"{self.path}: {what} ({describe(e)})") from None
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
            except TORN as e:
                self.truncated = True
                self.stop_reason = f"stopped at byte ~{f.tell()}: {describe(e)}"
                return
            if not footer_seen:  # pragma: no cover - StreamReader only returns after a footer
                self.truncated = True
                self.stop_reason = "no footer"


def describe(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def kept(scan: TolerantScan) -> Iterator[McapRecord]:
    """The records of ``scan`` that make a consistent file: what :func:`recover` rewrites and
    :func:`hil.record.reader.load` reads from a ``.partial``. Repeated schemas and channels are
    yielded once; the scan ends (``truncated``, with a stop reason) at a channel before its schema
    or a message on a channel not yet seen, as a torn tail would."""
    schemas: set[int] = set()
    channels: set[int] = set()
    for record in scan:
        if isinstance(record, Schema):
            if record.id in schemas:
                continue
            schemas.add(record.id)
        elif isinstance(record, Channel):
            if record.id in channels:
                continue
            if record.schema_id != 0 and record.schema_id not in schemas:
                scan.truncated = True
                scan.stop_reason = f"channel {record.topic!r} before its schema"
                return
            channels.add(record.id)
        elif isinstance(record, Message) and record.channel_id not in channels:
            scan.truncated = True
            scan.stop_reason = f"message on unknown channel id {record.channel_id}"
            return
        yield record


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
    scan = TolerantScan(src)
    tmp = dst.with_name(dst.name + ".tmp")
    remap = _Remap()
    messages = metadata = attachments = 0
    last: int | None = None
    try:
        with open(tmp, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD, enable_data_crcs=True)
            for record in kept(scan):
                if isinstance(record, Header):
                    writer.start(profile=record.profile, library=record.library + RECOVERED_MARK)
                elif isinstance(record, Schema):
                    remap.schemas[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel):
                    remap.channels[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        remap.schemas.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                elif isinstance(record, Message):
                    cid = remap.channels[record.channel_id]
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
    except RecordingError:
        tmp.unlink(missing_ok=True)
        raise
    except Exception as e:  # untrusted bytes that parse but cannot be rewritten (bad ids, ...)
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{src}: cannot recover ({describe(e)})") from None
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
    "RECOVERED_MARK",
    "TORN",
    "RecoverReport",
    "TolerantScan",
    "check_file",
    "describe",
    "kept",
    "recover",
]
