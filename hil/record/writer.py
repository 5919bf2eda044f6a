"""The harness's MCAP recorder: one file per run, written by a separate writer process, crash-safe.

The simulated loop calls :class:`Recorder` from its main thread. A call checks its arguments,
serialises the message right away (orjson for JSON, ``SerializeToString`` for protobuf: ~1 us)
and appends one compact binary record (kind, channel id, sim time, payload; see
:mod:`hil.record.writer_process`) to an in-memory queue. A sender thread ships the queue to the writer
process over a pipe in batches (when ~64 KiB or ~500 records are pending, at least every 50 ms, and
on close): no per-message syscall, pickling or lock. The writer process (``python -m
hil.record.writer_process``, a fresh interpreter) owns the mcap Writer, so chunk building, zstd and I/O
run on another core and do not compete with the loop for the GIL. The caller never reads the wall
clock: a message's ``log_time = publish_time = t0_wall_ns + sim_time_us * 1000`` (DESIGN §2).

Crash safety (DESIGN §6): the file is written as ``NAME.mcap.partial`` and renamed when it is
finished. The header is on disk before the constructor returns; the first message forces a flush,
so the schemas and channels registered before it are on disk right away; after that the writer
finishes the open chunk and flushes the file about once per ``flush_period_s`` of wall time.

- :meth:`Recorder.close` (also at interpreter exit, on SIGINT/SIGTERM with
  :meth:`Recorder.install_signal_handlers`, or when the context manager exits) sends the rest,
  closes the pipe and waits for the writer to finish the file.
- If the harness dies (SIGKILL, segfault), the writer sees EOF and still finishes the file with
  everything handed over to it; only the records still queued in the harness (< ~50 ms) are lost.
- The writer ignores SIGINT/SIGTERM (Ctrl-C signals the whole process group; the harness ends it by
  closing the pipe). If it is SIGKILLed too (process-group kill), the ``.partial`` loses at most
  ~``flush_period_s`` plus what was in flight, and :func:`hil.record.repair.recover` rebuilds an
  indexed file from what is left.

"""

from __future__ import annotations

import _thread
import atexit
import base64
import collections
import contextlib
import json
import logging
import math
import operator
import os
import select
import signal
import subprocess
import sys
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

from hil.record import RecordingError
from hil.record import writer_process as _wire

log = logging.getLogger(__name__)

_PACK = _wire.HEADER.pack
_MSG, _CHANNEL, _METADATA, _ATTACHMENT = _wire.MSG, _wire.CHANNEL, _wire.METADATA, _wire.ATTACHMENT
_BATCH_COST = 64 * 1024  # kick the sender when queued bytes + 128 per record reach this (~500 records)
_RECORD_COST = 128
_SEND_PERIOD_S = 0.05  # the sender ships whatever is queued at least this often
_MAX_WRITE = 1 << 20  # bytes per os.write
_START_TIMEOUT_S = 30.0
_PKG_ROOT = str(Path(__file__).resolve().parents[2])
_STOP = b""  # queue sentinel (a real record is never empty); compared by identity
_F_SETPIPE_SZ = 1031  # Linux fcntl
_dumps = orjson.dumps
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for what the harness puts in payloads: numpy scalars and arrays become
    numbers and lists, ``bytes`` become base64 strings (pair with :func:`hil.record.topics.bytes_schema`)."""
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
    sim second) and it runs on the caller's thread.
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
    """Snapshot of the recorder. ``messages``/``bytes``/``flushes`` are the writer process's counts
    (exact after :meth:`Recorder.close`, as of its last flush before); ``bytes`` counts serialised
    message payloads; ``dropped`` is always 0 (the queue applies backpressure instead); ``errors``
    counts payloads that failed to encode plus records the writer could not apply; ``queued`` and
    ``max_queued`` count records waiting in the harness for the sender thread."""

    messages: int
    bytes: int
    dropped: int
    errors: int
    queued: int
    max_queued: int
    backpressure_waits: int
    flushes: int


class Recorder:
    """MCAP recording of one run (see the module docstring for the process, time and flush contracts).

    Payloads are serialised during ``write_*``: they may be mutated or reused right after the call.
    A payload that cannot be serialised is dropped, counted and reported by :meth:`close`.
    ``max_queue``: queued records at which ``write_*`` waits for the sender (backpressure; nothing
    is ever dropped). ``close_timeout_s``: how long :meth:`close` waits for the writer process.
    Calls may come from several threads; the recorder takes no lock on the write path.
    """

    def __init__(
        self,
        path: Path,
        t0_wall_ns: int,
        *,
        flush_period_s: float = 1.0,
        max_queue: int = 50_000,
        close_timeout_s: float = 60.0,
    ) -> None:
        path = Path(path)
        if path.suffix != ".mcap":
            raise ValueError(f"recording path must end with .mcap: {path}")
        self.path = path
        self.partial_path = path.with_name(path.name + ".partial")
        self.t0_wall_ns = int(t0_wall_ns)
        self._flush_period_s = float(flush_period_s)
        self._max_queue = max(1, int(max_queue))
        self._close_timeout_s = float(close_timeout_s)
        # collections.deque: append/popleft are atomic and take no Python-level lock, so a signal
        # handler calling close() can never deadlock on a lock the interrupted caller holds, and the
        # sender thread (its only consumer) never sees half a record.
        self._queue: collections.deque[bytes] = collections.deque()
        self._pend = _BATCH_COST  # >= threshold: the first record wakes the sender at once
        self._topics: dict[str, tuple[str, type[Message] | None]] = {}
        self._json_ids: dict[str, int] = {}
        self._proto_ids: dict[str, tuple[int, type[Message]]] = {}
        self._schemas_by_name: dict[str, bytes] = {}
        self._blocked = False  # closing or failed: write_* take the slow path and raise
        self._closing = False
        self._fatal: str | None = None
        self._final: Path | None = None
        self._result: dict[str, Any] | None = None  # the writer's DONE/FAIL report
        self._close_error: str | None = None
        self._old_handlers: dict[int, Any] = {}
        self._n_errors = self._max_queued = self._n_waits = 0
        self._first_error = ""
        self._live = (0, 0, 0, 0)  # (messages, bytes, flushes, errors) from the writer's last S line
        self._status = bytearray()
        self._status_eof = False
        self._ready = False

        self.path.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_PKG_ROOT, env.get("PYTHONPATH", "")) if p)
        argv = [
            sys.executable,
            "-m",
            "hil.record.writer_process",
            str(self.partial_path),
            str(self.path),
            str(self.t0_wall_ns),
            repr(self._flush_period_s),
        ]
        try:
            # Same process group as the harness (a group kill takes both); a fresh interpreter, not a
            # fork. The pipe's write end is close-on-exec, so no other child of the harness holds it
            # and the writer sees EOF as soon as the harness is gone.
            # SIGINT blocked while it is spawned: the child inherits the mask through exec, so a Ctrl-C
            # during its interpreter's start-up (before its own SIG_IGN) no longer prints a fatal error
            # on the terminal; the harness gets any Ctrl-C of that instant when the mask is restored.
            old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                self._proc = subprocess.Popen(
                    argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0, env=env
                )
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        except OSError as e:
            raise RecordingError(f"{self.partial_path}: cannot start the writer: {e.strerror or e}") from None
        try:
            assert self._proc.stdin is not None and self._proc.stdout is not None
            self._fd_out = self._proc.stdin.fileno()
            self._fd_status = self._proc.stdout.fileno()
            with contextlib.suppress(OSError):  # 1 MiB of slack for the writer's flush/compress pauses
                import fcntl

                fcntl.fcntl(self._fd_out, _F_SETPIPE_SZ, _MAX_WRITE)
            os.set_blocking(self._fd_status, False)
            self._await_ready()  # the writer's start-up: a Ctrl-C most often lands here
        except BaseException:
            self._end_writer()  # a recorder that failed to start leaves no process and no file
            raise
        self._wake = _thread.allocate_lock()
        self._wake.acquire()  # locked = no wake-up pending; _kick releases it
        self._sender = threading.Thread(target=self._send_loop, name=f"recorder:{path.name}", daemon=True)
        self._sender.start()
        atexit.register(self.close)

    def _end_writer(self) -> None:
        """Kill the writer process, close its pipes and remove its file (nothing is kept)."""
        self._proc.kill()
        self._proc.wait()
        for f in (self._proc.stdin, self._proc.stdout):
            with contextlib.suppress(OSError):
                if f is not None:
                    f.close()
        self.partial_path.unlink(missing_ok=True)
        self.path.unlink(missing_ok=True)

    def discard(self) -> None:
        """Abandon the recording of a run that never began (a Ctrl-C during its set-up): the writer is
        killed and nothing of the file stays; the recorder is closed (idempotent)."""
        if self._closing:
            return
        self._closing = self._blocked = True
        atexit.unregister(self.close)
        self._queue.append(_STOP)
        self._kick()
        self._sender.join(min(5.0, self._close_timeout_s))  # what was queued goes out, then the kill
        self._end_writer()
        self._restore_signal_handlers()

    def _await_ready(self) -> None:
        deadline = time.monotonic() + _START_TIMEOUT_S
        while True:
            self._read_status(deadline, until_ready=True)
            if self._result is not None:  # FAIL before READY
                self._proc.wait()
                raise RecordingError(f"{self.partial_path}: {self._result.get('error', 'writer failed')}")
            if self._ready:
                return
            if self._status_eof or time.monotonic() >= deadline:
                self._proc.kill()
                code = self._proc.wait()
                raise RecordingError(f"{self.partial_path}: the writer process did not start (exit {code})")

    # ---- caller side (simulated loop thread): validate, serialise, enqueue, return ----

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
        cid = len(self._topics)
        head = orjson.dumps(
            {
                "topic": topic,
                "schema_name": schema_name,
                "schema_encoding": schema_encoding,
                "message_encoding": message_encoding,
            }
        )
        payload = head + b"\0" + data
        self._put_control(_PACK(_CHANNEL, cid, 0, len(payload)) + payload)
        if kind[1] is None:
            self._json_ids[topic] = cid
        else:
            self._proto_ids[topic] = (cid, kind[1])

    def write_json(self, topic: str, sim_time_us: int, payload: dict[str, Any]) -> None:
        """Serialise (orjson; numpy, bytes and NaN handled as :func:`encode_json`) and queue a JSON message."""
        cid = self._json_ids.get(topic)
        if cid is None:
            kind = self._topics.get(topic)
            what = "unregistered" if kind is None else "protobuf"
            raise ValueError(f"write_json to {what} topic {topic!r}")
        if type(sim_time_us) is not int or sim_time_us < 0:
            sim_time_us = self._sim_time(sim_time_us)
        if self._blocked:
            self._check_open()
        try:
            data = _dumps(payload, default=json_default, option=_NUMPY)
        except (TypeError, ValueError, RecursionError) as e:  # orjson.JSONEncodeError is a TypeError
            self._encode_failed(topic, e)
            return
        record = _PACK(_MSG, cid, sim_time_us, len(data)) + data
        # inlined _put (the hot path: ~25k calls per 10 s hover)
        q = self._queue
        if len(q) >= self._max_queue:
            self._backpressure()
        q.append(record)
        pend = self._pend + len(record) + _RECORD_COST
        if pend >= _BATCH_COST:
            pend = 0
            self._kick()
        self._pend = pend

    def write_proto(self, topic: str, sim_time_us: int, msg: Message) -> None:
        """Serialise (``SerializeToString``) and queue a protobuf message."""
        entry = self._proto_ids.get(topic)
        if entry is None or type(msg) is not entry[1]:
            kind = self._topics.get(topic)
            if kind is None or kind[0] != "proto":
                what = "unregistered" if kind is None else "JSON"
                raise ValueError(f"write_proto to {what} topic {topic!r}")
            raise ValueError(
                f"topic {topic!r} carries {kind[1].__name__ if kind[1] else '?'}, not {type(msg).__name__}"
            )
        if type(sim_time_us) is not int or sim_time_us < 0:
            sim_time_us = self._sim_time(sim_time_us)
        if self._blocked:
            self._check_open()
        try:
            data = msg.SerializeToString()
        except Exception as e:  # missing required field in proto2, ...
            self._encode_failed(topic, e)
            return
        self._put(_PACK(_MSG, entry[0], sim_time_us, len(data)) + data)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Queue a metadata record (``run``, ``verdict``); keys and values must be strings."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f"metadata {name!r}: keys and values must be str")
        payload = orjson.dumps({"name": str(name), "data": data})
        self._put_control(_PACK(_METADATA, 0, 0, len(payload)) + payload)

    def add_attachment(self, name: str, media_type: str, data: bytes, sim_time_us: int = 0) -> None:
        """Queue an attachment (scenario file, MJCF, DBC) stamped at ``sim_time_us``."""
        t = self._sim_time(sim_time_us)
        payload = orjson.dumps({"name": str(name), "media_type": str(media_type)}) + b"\0" + bytes(data)
        self._put_control(_PACK(_ATTACHMENT, 0, t, len(payload)) + payload)

    @staticmethod
    def _sim_time(sim_time_us: int) -> int:
        t = operator.index(sim_time_us)  # ints and numpy ints; a float sim time is a bug upstream
        if t < 0:
            raise ValueError(f"negative sim time {t} us")
        return t

    def _check_open(self) -> None:
        if self._fatal is not None:
            raise RecordingError(f"{self.partial_path}: writer process failed: {self._fatal}")
        if self._closing:
            raise RecordingError(f"{self.partial_path}: recorder is closed")

    def _encode_failed(self, topic: str, e: Exception) -> None:
        self._n_errors += 1
        if self._n_errors == 1:
            self._first_error = f"{topic}: {e!r}"
            log.error("recorder %s: cannot encode a message on %s: %r", self.partial_path, topic, e)

    def _put(self, record: bytes) -> None:
        """The hot path: one atomic deque append; wake the sender once a batch is pending."""
        if self._blocked:
            self._check_open()
        q = self._queue
        if len(q) >= self._max_queue:
            self._backpressure()
        q.append(record)
        pend = self._pend + len(record) + _RECORD_COST
        if pend >= _BATCH_COST:
            pend = 0
            self._kick()
        self._pend = pend

    def _put_control(self, record: bytes) -> None:
        """Registrations, metadata, attachments: rare, shipped at once (and so is the next record)."""
        self._pend = _BATCH_COST
        self._put(record)
        self._pend = _BATCH_COST

    def _backpressure(self) -> None:
        # wait for the sender (i.e. for the writer process), never drop
        self._n_waits += 1
        q = self._queue
        low = self._max_queue - max(1, self._max_queue // 10)
        while len(q) > low and self._sender.is_alive():
            self._kick()
            time.sleep(0.0005)
        self._check_open()

    def _kick(self) -> None:
        with contextlib.suppress(RuntimeError):  # already released: a wake-up is pending
            self._wake.release()

    # ---- sender thread: queue -> pipe ----

    def _send_loop(self) -> None:
        q = self._queue
        fd = self._fd_out
        wake = self._wake
        stop = False
        try:
            while not stop:
                wake.acquire(timeout=_SEND_PERIOD_S)
                while q and not stop:
                    n = len(q)
                    if n > self._max_queued:
                        self._max_queued = n
                    parts = []
                    size = 0
                    for _ in range(n):
                        item = q.popleft()
                        if not item:
                            stop = True
                            break
                        parts.append(item)
                        size += len(item)
                        if size >= _MAX_WRITE:
                            break
                    if parts:
                        view = memoryview(b"".join(parts))
                        while view:
                            view = view[os.write(fd, view) :]
        except OSError as e:  # EPIPE: the writer died (disk full, killed); fail writers fast
            self._fatal = f"cannot send to the writer process: {e.strerror or e}"
            self._blocked = True
            log.error("recorder %s: %s", self.partial_path, self._fatal)
        finally:
            with contextlib.suppress(OSError):
                assert self._proc.stdin is not None
                self._proc.stdin.close()  # EOF: the writer finishes the file

    # ---- status from the writer process ----

    def _read_status(self, deadline: float | None, *, until_ready: bool = False) -> None:
        """Read the writer's status lines: until EOF or ``deadline`` (monotonic; None: only what is
        there now, without blocking); with ``until_ready``, stop at READY (or a FAIL)."""
        while not self._status_eof:
            if until_ready and (self._ready or self._result is not None):
                return
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                ready, _, _ = select.select([self._fd_status], [], [], left)
                if not ready:
                    return
            try:
                chunk = os.read(self._fd_status, 65536)
            except BlockingIOError:
                return
            except OSError:
                chunk = b""
            if not chunk:
                self._status_eof = True
            self._status += chunk
            while b"\n" in self._status:
                line, _, rest = bytes(self._status).partition(b"\n")
                self._status[:] = rest
                self._status_line(line.decode(errors="replace"))

    def _status_line(self, line: str) -> None:
        word, _, rest = line.partition(" ")
        if word == "READY":
            self._ready = True
        elif word == "S":
            with contextlib.suppress(ValueError):
                m, b, f, e = (int(x) for x in rest.split())
                self._live = (m, b, f, e)
        elif word in ("DONE", "FAIL"):
            try:
                info = orjson.loads(rest)
            except orjson.JSONDecodeError:
                info = {"error": rest}
            info["ok"] = word == "DONE"
            self._result = info
            self._live = (
                int(info.get("messages", 0)),
                int(info.get("bytes", 0)),
                int(info.get("flushes", 0)),
                int(info.get("errors", 0)),
            )

    # ---- lifecycle ----

    @property
    def stats(self) -> RecorderStats:
        """Counters of the recorder (the writer's as of its last flush while it runs)."""
        if not self._status_eof:
            self._read_status(None)
        m, b, f, e = self._live
        return RecorderStats(
            messages=m,
            bytes=b,
            dropped=0,
            errors=self._n_errors + e,
            queued=len(self._queue),
            max_queued=self._max_queued,
            backpressure_waits=self._n_waits,
            flushes=f,
        )

    def close(self) -> Path:
        """Send what is queued, close the pipe, wait for the writer process to finish the file
        (summary, indexes, fsync, ``.partial`` renamed); idempotent and safe to call from a signal
        handler. Raises RecordingError if the writer failed or timed out (the ``.partial`` is left
        for recover) or if some payloads could not be encoded or applied (the file is finished)."""
        if not self._closing:
            self._closing = self._blocked = True
            self._queue.append(_STOP)
            self._kick()
            atexit.unregister(self.close)
        deadline = time.monotonic() + self._close_timeout_s
        if self._result is None and self._close_error is None:
            self._sender.join(max(0.0, deadline - time.monotonic()))
            if self._sender.is_alive():  # writer stuck: the pipe is full and nobody reads it
                self._proc.kill()
                self._sender.join(5.0)
            self._read_status(deadline)
            try:
                code = self._proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._proc.kill()
                code = self._proc.wait()
                self._close_error = f"the writer process did not finish within {self._close_timeout_s:g} s"
            if self._result is None and self._close_error is None:
                if code == 0 and self.path.exists() and not self.partial_path.exists():
                    # finished, but its DONE line was lost (a signal handler's close() interrupted
                    # this one mid-read): the counters are those of its last flush
                    m, b, f, e = self._live
                    self._result = {"ok": True, "messages": m, "bytes": b, "flushes": f, "errors": e}
                else:
                    self._close_error = f"the writer process exited with code {code} without finishing"
            with contextlib.suppress(OSError):
                assert self._proc.stdout is not None
                self._proc.stdout.close()
        self._restore_signal_handlers()
        res = self._result
        if self._close_error is not None or res is None or not res.get("ok"):
            why = self._close_error or (res or {}).get("error") or self._fatal
            raise RecordingError(f"{self.partial_path}: recording not finished: {why}")
        self._final = self.path
        errors = self._n_errors + int(res.get("errors", 0))
        if errors:
            first = self._first_error or str(res.get("first_error", ""))
            raise RecordingError(f"{self._final}: {errors} message(s) could not be encoded, first: {first}")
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


__all__ = ["Recorder", "RecorderStats", "encode_json", "file_descriptor_set", "json_default"]
