"""The recorder's writer process: owns the mcap Writer of one recording (see :mod:`hil.record.writer`).

Started by :class:`hil.record.writer.Recorder` as ``python -m hil.record.writer_process PARTIAL FINAL
T0_NS FLUSH_PERIOD_S`` (a fresh interpreter, not a fork). It reads length-prefixed records from stdin,
writes them to ``PARTIAL`` as zstd chunks, flushes right after the first message and then about
once per ``FLUSH_PERIOD_S`` of wall time, and on EOF finishes the file (summary, indexes, fsync)
and renames it to ``FINAL``.

EOF is the only way to stop it: SIGINT and SIGTERM are ignored, so a Ctrl-C in a terminal (which
signals the whole process group) cannot truncate the file, and a SIGKILLed harness still leaves a
finished recording (everything the harness had handed over). Only a SIGKILL of this process leaves
a ``.partial``, which :func:`hil.record.repair.recover` repairs.

Wire format (stdin), little endian, one record after another::

    kind:u8  channel:u32  time_us:u64  length:u32  payload[length]

- ``MSG``: payload = serialised message on the caller's ``channel`` id, at sim time ``time_us``;
- ``CHANNEL``: register caller ``channel``: payload = JSON header ``{topic, schema_name,
  schema_encoding, message_encoding}``, a NUL byte, the schema data;
- ``METADATA``: payload = JSON ``{"name": ..., "data": {...}}``;
- ``ATTACHMENT``: at ``time_us``: payload = JSON header ``{name, media_type}``, a NUL, the data.

Status (stdout, text lines): ``READY`` once the header is on disk; ``S <messages> <bytes>
<flushes> <errors>`` after each flush (best effort, dropped if nobody reads); finally ``DONE
<json>`` (file finished) or ``FAIL <json>`` (it could not be written; the ``.partial`` is left).
A record that cannot be applied (unknown channel, bad header) is skipped and counted in
``errors``, and the file is still finished.
"""

from __future__ import annotations

import os
import select
import signal
import struct
import sys
import time
from typing import Any

import orjson
from mcap.writer import CompressionType, Writer

from hil.record import PROFILE, RECORDING_METADATA

HEADER = struct.Struct("<BIQI")
MSG, CHANNEL, METADATA, ATTACHMENT = 0, 1, 2, 3
CHUNK_SIZE = 4 * 1024 * 1024  # large: chunks are cut by the flush timer, size only caps memory
READ_SIZE = 1 << 20


class _Status:
    """Line-oriented status pipe to the harness; never blocks on the periodic lines."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.alive = True

    def line(self, text: str, *, must: bool = False) -> None:
        if not self.alive:
            return
        data = (text + "\n").encode()
        try:
            os.set_blocking(self.fd, must)
            while data:
                n = os.write(self.fd, data)
                data = data[n:]
        except BlockingIOError:
            pass  # nobody is reading right now: the next status line will do
        except OSError:  # EPIPE: the harness is gone; keep writing the file
            self.alive = False


class _Recording:
    def __init__(self, partial: str, t0_wall_ns: int, flush_period_s: float) -> None:
        self.partial = partial
        self.t0 = t0_wall_ns
        self.file = open(partial, "wb")  # noqa: SIM115 - closed in finish()
        self.writer = Writer(
            self.file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_data_crcs=True
        )
        self.writer.start(profile=PROFILE, library="aerial-hil hil.record")
        self.writer.add_metadata(
            RECORDING_METADATA,
            {
                "t0_wall_ns": str(t0_wall_ns),
                "time": "log_time = publish_time = t0_wall_ns + sim_time_us * 1000 (ns)",
                "flush_period_s": str(flush_period_s),
            },
        )
        self.file.flush()  # header on disk: the .partial is a valid (empty) prefix from now on
        self.channels: dict[int, int] = {}  # caller channel id -> mcap channel id
        self.sequence: dict[int, int] = {}
        self.schema_ids: dict[tuple[str, bytes], int] = {}
        self.messages = self.bytes = self.flushes = self.errors = 0
        self.first_error = ""

    def error(self, what: str) -> None:
        self.errors += 1
        if not self.first_error:
            self.first_error = what

    def feed(self, data: bytes, off: int = 0, *, max_messages: int = -1) -> int:
        """Apply the complete records in ``data`` from ``off`` (stopping after ``max_messages``
        messages if >= 0); return the offset of the first record not applied."""
        unpack = HEADER.unpack_from
        hsize = HEADER.size
        add = self.writer.add_message
        channels, sequence, t0 = self.channels, self.sequence, self.t0
        end = len(data)
        n_msgs = n_bytes = 0
        while off + hsize <= end and n_msgs != max_messages:
            kind, chan, t_us, n = unpack(data, off)
            start = off + hsize
            stop = start + n
            if stop > end:
                break
            off = stop
            if kind == MSG:
                cid = channels.get(chan)
                if cid is None:
                    self.error(f"message on unregistered channel id {chan}")
                    continue
                seq = sequence.get(cid, 0)
                sequence[cid] = seq + 1
                t = t0 + t_us * 1000
                add(cid, log_time=t, data=data[start:stop], publish_time=t, sequence=seq)
                n_msgs += 1
                n_bytes += n
            else:
                try:
                    self.control(kind, chan, t_us, data[start:stop])
                except (ValueError, KeyError, TypeError) as e:  # orjson errors are ValueErrors
                    self.error(f"bad record kind {kind}: {e!r}")
        self.messages += n_msgs
        self.bytes += n_bytes
        return off

    def control(self, kind: int, chan: int, t_us: int, payload: bytes) -> None:
        if kind == CHANNEL:
            head, _, schema = payload.partition(b"\0")
            h = orjson.loads(head)
            key = (str(h["schema_name"]), schema)
            sid = self.schema_ids.get(key)
            if sid is None:
                sid = self.schema_ids[key] = self.writer.register_schema(key[0], h["schema_encoding"], schema)
            self.channels[chan] = self.writer.register_channel(h["topic"], h["message_encoding"], sid)
        elif kind == METADATA:
            m = orjson.loads(payload)
            self.writer.add_metadata(str(m["name"]), {str(k): str(v) for k, v in m["data"].items()})
        elif kind == ATTACHMENT:
            head, _, data = payload.partition(b"\0")
            h = orjson.loads(head)
            self.writer.add_attachment(
                create_time=0,
                log_time=self.t0 + t_us * 1000,
                name=str(h["name"]),
                media_type=str(h["media_type"]),
                data=data,
            )
        else:
            raise ValueError(f"unknown record kind {kind}")

    def flush(self) -> None:
        # mcap>=1.6 Writer.flush(): finish the open chunk (if it holds a message), write it and its
        # message indexes, flush the stream. Called on a wall-clock timer rather than relying on
        # chunk_size, which bounds bytes, not time.
        self.writer.flush()
        self.flushes += 1

    def finish(self, final: str) -> None:
        self.writer.finish()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()
        os.replace(self.partial, final)
        try:  # make the rename durable too
            dfd = os.open(os.path.dirname(os.path.abspath(final)), os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass

    def counters(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "bytes": self.bytes,
            "flushes": self.flushes,
            "errors": self.errors,
            "first_error": self.first_error,
        }


def _describe(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        return f"{e.strerror} ({type(e).__name__})"
    return repr(e)


def run(partial: str, final: str, t0_wall_ns: int, flush_period_s: float, fd_in: int = 0) -> int:
    status = _Status(sys.stdout.fileno())
    if not callable(getattr(Writer, "flush", None)):
        status.line("FAIL " + orjson.dumps({"error": "mcap>=1.6 needed (Writer.flush)"}).decode(), must=True)
        return 2
    try:
        rec = _Recording(partial, t0_wall_ns, flush_period_s)
    except OSError as e:
        status.line("FAIL " + orjson.dumps({"error": f"cannot create: {_describe(e)}"}).decode(), must=True)
        return 2
    status.line("READY", must=True)
    torn = 0
    try:
        pending = b""
        dirty = first_flush_done = False
        next_flush = time.monotonic() + flush_period_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic()) if dirty else None
            readable, _, _ = select.select([fd_in], [], [], timeout)
            if readable:
                chunk = os.read(fd_in, READ_SIZE)
                if not chunk:
                    break  # EOF: the harness closed the pipe (close()) or died
                data = pending + chunk if pending else chunk
                off = 0
                if not first_flush_done:
                    off = rec.feed(data, max_messages=1)
                    dirty = True
                    if rec.messages:
                        rec.flush()  # header + schemas + channels + first message on disk now
                        first_flush_done, dirty = True, False
                        next_flush = time.monotonic() + flush_period_s
                        status.line(f"S {rec.messages} {rec.bytes} {rec.flushes} {rec.errors}")
                start = off
                off = rec.feed(data, off)
                dirty = dirty or off > start
                pending = data[off:] if off < len(data) else b""
            if dirty and time.monotonic() >= next_flush:
                rec.flush()
                dirty = False
                next_flush = time.monotonic() + flush_period_s
                status.line(f"S {rec.messages} {rec.bytes} {rec.flushes} {rec.errors}")
        torn = len(pending)  # a record cut by the harness's death: dropped
        rec.finish(final)
    except Exception as e:  # disk full, ...: the .partial stays for `hil recover`
        info = rec.counters() | {"error": _describe(e)}
        status.line("FAIL " + orjson.dumps(info).decode(), must=True)
        return 1
    status.line("DONE " + orjson.dumps(rec.counters() | {"torn_tail_bytes": torn}).decode(), must=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    # The harness ends us by closing the pipe; a terminal's Ctrl-C (sent to the whole process
    # group) or a TERM meant for the harness must not cut the recording short.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 4:
        sys.stderr.write(
            "usage: python -m hil.record.writer_process PARTIAL FINAL T0_WALL_NS FLUSH_PERIOD_S\n"
        )
        return 2
    partial, final, t0, period = args
    return run(partial, final, int(t0), float(period))


__all__ = ["ATTACHMENT", "CHANNEL", "HEADER", "METADATA", "MSG", "main", "run"]


if __name__ == "__main__":
    sys.exit(main())
