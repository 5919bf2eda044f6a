"""The harness's MCAP recorder: one file per run, written on its own thread, crash-safe.

The simulated loop calls :class:`Recorder` from its main thread. A call only checks its arguments
and appends the object to a queue: serialisation (``json.dumps``, ``SerializeToString``),
compression and I/O happen on the writer thread. The caller never reads the wall clock: a
message's ``log_time = publish_time = t0_wall_ns + sim_time_us * 1000`` (DESIGN §2).

Crash safety (DESIGN §6): the file is written as ``NAME.mcap.partial`` and renamed on
:meth:`Recorder.close`. The header is on disk as soon as the recorder starts; the first message
forces a flush, so the schemas and channels registered before it are on disk right away; after
that the writer thread finishes the open chunk and flushes the file about once per
``flush_period_s`` of wall time. A SIGKILL therefore loses at most ~``flush_period_s`` (plus
whatever backlog the queue held); :func:`hil.recording.recover` rebuilds an indexed file from what
is left. SIGINT/SIGTERM finish the file (:meth:`Recorder.install_signal_handlers`).

Reading helpers (``read_json``, ``summary``, ``recover``) live in :mod:`hil.recording` and are
re-exported here.
"""

from __future__ import annotations

import atexit
import base64
import collections
import json
import logging
import math
import operator
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

import numpy as np
import orjson
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message
from mcap.writer import CompressionType, Writer

from hil.recording import (
    RECORDING_METADATA,
    RecordingError,
    RecordingSummary,
    RecoverReport,
    read_json,
    read_proto,
    recover,
    summary,
)

log = logging.getLogger(__name__)

PROFILE = "aerial-hil"
_CHUNK_SIZE = 4 * 1024 * 1024  # large: chunks are cut by the flush timer, size only caps memory
_POLL_S = 0.002  # writer-thread idle poll; bounds close() latency and adds nothing under load
_STOP = object()


def bytes_schema(description: str = "") -> dict[str, str]:
    """JSON Schema of a bytes field as :func:`json_default` encodes it (Foxglove decodes base64)."""
    s = {"type": "string", "contentEncoding": "base64"}
    if description:
        s["description"] = description
    return s


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for what the harness puts in payloads: numpy scalars and arrays become
    numbers and lists, ``bytes`` become base64 strings (pair with :func:`bytes_schema`)."""
    if isinstance(obj, bytes | bytearray | memoryview):
        return base64.b64encode(obj).decode("ascii")
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _finite(obj: Any) -> Any:
    """Copy of ``obj`` with NaN/inf replaced by None (JSON has no NaN; Foxglove would reject it)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    return obj


def encode_json(payload: Any) -> bytes:
    """Compact UTF-8 JSON of ``payload`` (numpy and bytes handled, NaN/inf written as null).

    orjson, not the standard library: encoding is the recorder's hottest path (thousands of messages per
    sim second) and the standard encoder, holding the GIL on the writer thread, halved the loop's speed.
    """
    return orjson.dumps(payload, default=json_default, option=orjson.OPT_SERIALIZE_NUMPY)


def file_descriptor_set(message_type: type[Message]) -> bytes:
    """Serialised FileDescriptorSet of the message's .proto file and all its dependencies,
    dependencies first: the schema data MCAP's protobuf profile (and Foxglove) expect."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_type.DESCRIPTOR.file)
    return fds.SerializeToString()


@dataclass(frozen=True)
class RecorderStats:
    """Snapshot of the writer: ``bytes`` counts serialised message payloads; ``dropped`` is always
    0 (the queue applies backpressure instead); ``errors`` counts payloads that failed to encode."""

    messages: int
    bytes: int
    dropped: int
    errors: int
    queued: int
    max_queued: int
    backpressure_waits: int
    flushes: int


class Recorder:
    """MCAP writer of one run (see the module docstring for the time and flush contracts).

    Payloads are handed over by reference (a JSON dict is copied shallowly, a protobuf message
    not at all) and serialised later on the writer thread: do not mutate them after ``write_*``.
    ``max_queue``: queued items at which ``write_*`` waits for the writer (backpressure; nothing
    is ever dropped). The backlog is lost on SIGKILL too, so keep it well under a second of writer
    throughput (~70k JSON msg/s here).
    """

    def __init__(
        self, path: Path, t0_wall_ns: int, *, flush_period_s: float = 1.0, max_queue: int = 50_000
    ) -> None:
        path = Path(path)
        if path.suffix != ".mcap":
            raise ValueError(f"recording path must end with .mcap: {path}")
        self.path = path
        self.partial_path = path.with_name(path.name + ".partial")
        self.t0_wall_ns = int(t0_wall_ns)
        self._flush_period_s = float(flush_period_s)
        self._max_queue = int(max_queue)
        # collections.deque: append/popleft are atomic and take no Python-level lock, so a signal
        # handler calling close() can never deadlock on a lock the interrupted caller holds.
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque()
        self._topics: dict[str, tuple[str, type[Message] | None]] = {}
        self._schemas_by_name: dict[str, bytes] = {}
        self._closing = False
        self._fatal: BaseException | None = None
        self._final: Path | None = None
        self._old_handlers: dict[int, Any] = {}
        # writer-thread state (read by `stats` without a lock: int reads are atomic)
        self._n_msgs = self._n_bytes = self._n_errors = self._max_queued = 0
        self._n_waits = self._n_flushes = 0
        self._first_error = ""
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._schema_ids: dict[tuple[str, bytes], int] = {}

        if not callable(getattr(Writer, "flush", None)):
            raise RecordingError(f"{self.partial_path}: mcap>=1.6 needed (Writer.flush)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.partial_path, "wb")  # noqa: SIM115 - closed by the writer thread
        except OSError as e:
            raise RecordingError(f"{self.partial_path}: cannot create: {e.strerror or e}") from None
        self._writer = Writer(
            self._file, chunk_size=_CHUNK_SIZE, compression=CompressionType.ZSTD, enable_data_crcs=True
        )
        self._writer.start(profile=PROFILE, library="aerial-hil hil.record")
        self._writer.add_metadata(
            RECORDING_METADATA,
            {
                "t0_wall_ns": str(self.t0_wall_ns),
                "time": "log_time = publish_time = t0_wall_ns + sim_time_us * 1000 (ns)",
                "flush_period_s": str(self._flush_period_s),
            },
        )
        self._file.flush()  # header on disk: the .partial is a valid (empty) prefix from now on
        self._thread = threading.Thread(target=self._run, name=f"recorder:{path.name}", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # ---- caller side (simulated loop thread): validate, enqueue, return ----

    def register_json(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> None:
        """Register a JSON topic with a JSON Schema under a stable name (e.g. ``hil.TruthState``)."""
        data = json.dumps(json_schema, sort_keys=True, separators=(",", ":")).encode()
        self._register(topic, ("json", None), schema_name, "jsonschema", data, "json")

    def register_proto(self, topic: str, message_type: type[Message]) -> None:
        """Register a protobuf topic; the schema is the message's FileDescriptorSet, named by its
        full name (``foxglove.PoseInFrame``), so Foxglove's panels recognise it."""
        name = message_type.DESCRIPTOR.full_name
        self._register(topic, ("proto", message_type), name, "protobuf", file_descriptor_set(message_type))

    def _register(
        self,
        topic: str,
        kind: tuple[str, type[Message] | None],
        schema_name: str,
        schema_encoding: str,
        data: bytes,
        message_encoding: str = "protobuf",
    ) -> None:
        self._check_open()
        if not topic or not schema_name:
            raise ValueError("topic and schema name must be non-empty")
        known = self._schemas_by_name.get(schema_name)
        if known is not None and known != data:
            raise ValueError(f"schema {schema_name!r} already registered with a different definition")
        if topic in self._topics:
            if self._topics[topic] == kind and known == data:
                return  # same registration again: harmless
            raise ValueError(f"topic {topic!r} already registered differently")
        self._schemas_by_name[schema_name] = data
        self._topics[topic] = kind
        self._put((self._do_register, topic, (schema_name, schema_encoding, data), message_encoding))

    def write_json(self, topic: str, sim_time_us: int, payload: dict[str, Any]) -> None:
        """Queue a JSON message (payload copied shallowly; do not mutate nested objects after)."""
        kind = self._topics.get(topic)
        if kind is None or kind[0] != "json":
            what = "unregistered" if kind is None else "protobuf"
            raise ValueError(f"write_json to {what} topic {topic!r}")
        self._put((self._do_json, topic, self._sim_time(sim_time_us), dict(payload)))

    def write_proto(self, topic: str, sim_time_us: int, msg: Message) -> None:
        """Queue a protobuf message (by reference: do not mutate it after this call)."""
        kind = self._topics.get(topic)
        if kind is None or kind[0] != "proto":
            what = "unregistered" if kind is None else "JSON"
            raise ValueError(f"write_proto to {what} topic {topic!r}")
        if type(msg) is not kind[1]:
            raise ValueError(
                f"topic {topic!r} carries {kind[1].__name__ if kind[1] else '?'}, not {type(msg).__name__}"
            )
        self._put((self._do_proto, topic, self._sim_time(sim_time_us), msg))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Queue a metadata record (``run``, ``verdict``); keys and values must be strings."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f"metadata {name!r}: keys and values must be str")
        self._put((self._do_metadata, name, dict(data), None))

    def add_attachment(self, name: str, media_type: str, data: bytes, sim_time_us: int = 0) -> None:
        """Queue an attachment (scenario file, MJCF, DBC) stamped at ``sim_time_us``."""
        self._put((self._do_attachment, name, (media_type, bytes(data)), self._sim_time(sim_time_us)))

    @staticmethod
    def _sim_time(sim_time_us: int) -> int:
        t = operator.index(sim_time_us)  # ints and numpy ints; a float sim time is a bug upstream
        if t < 0:
            raise ValueError(f"negative sim time {t} us")
        return t

    def _check_open(self) -> None:
        if self._fatal is not None:
            raise RecordingError(f"{self.partial_path}: writer thread failed: {self._fatal!r}")
        if self._closing:
            raise RecordingError(f"{self.partial_path}: recorder is closed")

    def _put(self, item: tuple[Any, ...]) -> None:
        self._check_open()
        q = self._queue
        if len(q) >= self._max_queue:  # backpressure: wait for the writer, never drop
            self._n_waits += 1
            low = self._max_queue - max(1, self._max_queue // 10)
            while len(q) > low and self._thread.is_alive():
                time.sleep(0.0005)
            self._check_open()
        q.append(item)

    # ---- writer thread ----

    def _run(self) -> None:
        """Drain the queue; flush on the first message and then every flush period (wall time)."""
        q = self._queue
        period = self._flush_period_s
        dirty = first_flush_done = False
        n = 0
        next_flush = time.monotonic() + period
        try:
            while True:
                try:
                    item = q.popleft()
                except IndexError:
                    now = time.monotonic()
                    if dirty and now >= next_flush:
                        self._flush()
                        dirty, next_flush = False, now + period
                    time.sleep(_POLL_S)
                    continue
                if item[0] is _STOP:
                    break
                item[0](item[1], item[2], item[3])
                dirty = True
                n += 1
                if not first_flush_done and self._n_msgs:
                    self._flush()  # header + schemas + channels (+ first message) on disk now
                    first_flush_done, dirty = True, False
                    next_flush = time.monotonic() + period
                elif n & 0x3F == 0 and time.monotonic() >= next_flush:
                    self._flush()
                    dirty, next_flush = False, time.monotonic() + period
                if len(q) > self._max_queued:
                    self._max_queued = len(q)
            self._finish()
        except BaseException as e:  # disk full, ...: fail writers fast instead of growing the queue
            self._fatal = e
            log.error("recorder %s: writer thread failed: %r", self.partial_path, e)

    def _flush(self) -> None:
        # mcap>=1.6 has a public Writer.flush(): finish the open chunk (if it holds a message), write
        # it and its message indexes, flush the stream. We call it on a wall-clock timer rather than
        # relying on chunk_size (which bounds bytes, not time, and so would make the loss window
        # depend on the data rate) or on the private name-mangled _Writer__finalize_chunk.
        self._writer.flush()
        self._n_flushes += 1

    def _finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.partial_path, self.path)
        try:  # make the rename durable too
            dfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
        self._final = self.path

    def _do_register(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str) -> None:
        name, encoding, data = schema
        sid = self._schema_ids.get((name, data))
        if sid is None:
            sid = self._schema_ids[(name, data)] = self._writer.register_schema(name, encoding, data)
        self._channel_ids[topic] = self._writer.register_channel(topic, message_encoding, sid)

    def _add(self, topic: str, sim_time_us: int, data: bytes) -> None:
        cid = self._channel_ids[topic]
        seq = self._sequence.get(cid, 0)
        self._sequence[cid] = seq + 1
        t = self.t0_wall_ns + sim_time_us * 1000
        self._writer.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq)
        self._n_msgs += 1
        self._n_bytes += len(data)

    def _encode_failed(self, topic: str, e: Exception) -> None:
        self._n_errors += 1
        if self._n_errors == 1:
            self._first_error = f"{topic}: {e!r}"
            log.error("recorder %s: cannot encode a message on %s: %r", self.partial_path, topic, e)

    def _do_json(self, topic: str, sim_time_us: int, payload: dict[str, Any]) -> None:
        try:
            data = encode_json(payload)
        except (TypeError, ValueError, RecursionError) as e:
            self._encode_failed(topic, e)
            return
        self._add(topic, sim_time_us, data)

    def _do_proto(self, topic: str, sim_time_us: int, msg: Message) -> None:
        try:
            data = msg.SerializeToString()
        except Exception as e:  # missing required field in proto2, ...
            self._encode_failed(topic, e)
            return
        self._add(topic, sim_time_us, data)

    def _do_metadata(self, name: str, data: dict[str, str], _: None) -> None:
        self._writer.add_metadata(name, data)

    def _do_attachment(self, name: str, media_data: tuple[str, bytes], sim_time_us: int) -> None:
        media_type, data = media_data
        t = self.t0_wall_ns + sim_time_us * 1000
        self._writer.add_attachment(create_time=0, log_time=t, name=name, media_type=media_type, data=data)

    # ---- lifecycle ----

    @property
    def stats(self) -> RecorderStats:
        """Counters of the writer thread (approximate while it runs)."""
        return RecorderStats(
            messages=self._n_msgs,
            bytes=self._n_bytes,
            dropped=0,
            errors=self._n_errors,
            queued=len(self._queue),
            max_queued=self._max_queued,
            backpressure_waits=self._n_waits,
            flushes=self._n_flushes,
        )

    def close(self) -> Path:
        """Drain the queue, finish the file (summary, indexes), rename ``.partial`` to the final
        name; idempotent and safe to call from a signal handler. Raises RecordingError if the
        writer thread failed or some payloads could not be encoded (the file is finished anyway)."""
        if not self._closing:
            self._closing = True
            self._queue.append((_STOP, None, None, None))
            atexit.unregister(self.close)
        self._thread.join()
        self._restore_signal_handlers()
        if self._fatal is not None or self._final is None:
            raise RecordingError(f"{self.partial_path}: recording not finished: {self._fatal!r}")
        if self._n_errors:
            raise RecordingError(
                f"{self._final}: {self._n_errors} message(s) could not be encoded, first: {self._first_error}"
            )
        return self._final

    def install_signal_handlers(self) -> None:
        """On SIGINT/SIGTERM finish the file, then behave as by default: KeyboardInterrupt for
        SIGINT, exit status 128+signum for SIGTERM. Call from the main thread."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        try:
            self.close()
        except RecordingError as e:
            log.error("%s", e)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    def _restore_signal_handlers(self) -> None:
        if not self._old_handlers or threading.current_thread() is not threading.main_thread():
            return
        for sig, old in self._old_handlers.items():
            if signal.getsignal(sig) == self._on_signal:
                signal.signal(sig, old)
        self._old_handlers.clear()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            self.close()
        except RecordingError:
            if exc is None:
                raise
            log.exception("recorder close failed while handling %r", exc)


__all__ = [
    "PROFILE",
    "Recorder",
    "RecorderStats",
    "RecordingError",
    "RecordingSummary",
    "RecoverReport",
    "bytes_schema",
    "encode_json",
    "file_descriptor_set",
    "json_default",
    "read_json",
    "read_proto",
    "recover",
    "summary",
]
