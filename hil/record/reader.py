"""The one reader of the harness's recordings: review, export, identify, the checks and the tests use it.

- :func:`summary` describes a recording, finished or not, without reading its messages;
- :func:`load` reads every topic (or the ones asked for) into a :class:`Run`, whose methods give the
  typed views of the harness's topics (truth, reference, internals, modes, faults, checks, verdict);
- :func:`read_json` / :func:`read_proto` return one topic's messages with their sim time.

A finished recording is read through its summary and chunk indexes (``make_reader``, CRCs checked). A
``.partial`` left by a crash (or any file without a usable footer) is read in one linear pass, CRCs
checked, over the records :func:`hil.record.repair.kept` keeps, so a reader sees exactly what
``hil recover`` keeps, and the stop reason is reported. Payloads stay as bytes until a topic is asked
for (JSON decoded once, then cached). Unknown topics are still listed with their counts and rates.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as ProtoMessage
from mcap.reader import make_reader
from mcap.records import Attachment as McapAttachment
from mcap.records import Channel, Message, Metadata, Schema

from hil.record import RECORDING_METADATA, RecordingError, topics
from hil.record.repair import RECOVERED_MARK, TORN, TolerantScan, check_file, describe, kept
from hil.scenario import Scenario, ScenarioError, parse_scenario

_P = TypeVar("_P", bound=ProtoMessage)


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
    library: str = ""  # the header's; hil.record.repair.recover appends RECOVERED_MARK


_NEUTRAL_WORDS = {"summary", "status", "report"}
_ACTIVE_WORDS = {"start", "started", "begin", "active", "on", "injected", "true", "1"}
_NAME_KEYS = ("name", "fault", "id", "label")


@dataclass
class Topic:
    """One channel: schema, and its messages' sim times (us) and payload bytes in log-time order."""

    name: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    t_us: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    source: str = ""  # the recording's path, for error messages
    _json: list[dict[str, Any]] | None = None

    @property
    def count(self) -> int:
        return len(self.t_us)

    def rate_hz(self) -> float | None:
        """Mean message rate over the topic's span (None with fewer than 2 messages or no span)."""
        if len(self.t_us) < 2 or self.t_us[-1] == self.t_us[0]:
            return None
        return (len(self.t_us) - 1) / ((self.t_us[-1] - self.t_us[0]) / 1e6)

    def max_gap_s(self) -> float | None:
        """Largest interval between consecutive messages (s); None with fewer than 2 messages."""
        if len(self.t_us) < 2:
            return None
        gaps: np.ndarray = np.diff(np.asarray(self.t_us, dtype=np.int64))
        return int(gaps.max()) / 1e6

    def json(self) -> list[dict[str, Any]]:
        """Payloads decoded as JSON (cached); raises RecordingError on a non-JSON topic."""
        if self._json is None:
            if self.message_encoding != "json":
                raise RecordingError(
                    f"{self.source}: topic {self.name!r} is {self.message_encoding}, not JSON"
                )
            out = []
            for i, d in enumerate(self.data):
                try:
                    m = json.loads(d)
                except ValueError as e:
                    raise RecordingError(
                        f"{self.source}: topic {self.name!r}: message {i} is not JSON ({e})"
                    ) from None
                if not isinstance(m, dict):
                    raise RecordingError(
                        f"{self.source}: topic {self.name!r}: message {i} is not a JSON object"
                    )
                out.append(m)
            self._json = out
        return self._json

    def rows(self) -> list[tuple[int, dict[str, Any]]]:
        """``(sim_time_us, payload)`` pairs of a JSON topic."""
        return list(zip(self.t_us, self.json(), strict=True))


@dataclass(frozen=True)
class Attachment:
    """An attachment of the recording."""

    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class FaultWindow:
    """A fault's active interval in sim seconds; ``end_s`` is None when it never ended in the file;
    ``detail``: its state at the end of the interval (counters, took_effect, end reason)."""

    name: str
    start_s: float
    end_s: float | None
    detail: str = ""


@dataclass
class Run:
    """A loaded recording (see the module docstring)."""

    path: Path
    finished: bool
    indexed: bool
    truncated: bool
    stop_reason: str
    profile: str
    library: str
    t0_wall_ns: int
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, Attachment]
    topics: dict[str, Topic]

    def __post_init__(self) -> None:
        for t in self.topics.values():
            t.source = str(self.path)

    # ---- generic ----
    @property
    def recovered(self) -> bool:
        """True when the file was rebuilt by ``hil recover`` (:func:`hil.record.repair.recover`)."""
        return self.library.endswith(RECOVERED_MARK)

    @property
    def end_s(self) -> float:
        """Sim time of the last message (s), 0 for an empty recording."""
        last = [t.t_us[-1] for t in self.topics.values() if t.t_us]
        return max(last) / 1e6 if last else 0.0

    def has(self, topic: str) -> bool:
        """True when ``topic`` exists and holds at least one message."""
        t = self.topics.get(topic)
        return t is not None and t.count > 0

    def rows(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """``(sim_us, payload)`` of a JSON topic; empty when the topic is absent."""
        t = self.topics.get(topic)
        return t.rows() if t is not None else []

    def scenario(self) -> Scenario | None:
        """The scenario attached to the recording, parsed; None when absent or invalid."""
        att = self.attachments.get("scenario.yaml")
        if att is None:
            return None
        try:
            return parse_scenario(yaml.safe_load(att.data.decode()), "scenario.yaml")
        except (ScenarioError, yaml.YAMLError, UnicodeDecodeError):
            return None

    # ---- views of the harness's topics ----
    def truth(self) -> dict[str, np.ndarray]:
        """Truth at the truth rate: t (s), pos (N,3), rpy (N,3, NED), touch (N,2), x_surface, contact."""
        rows = self.rows(topics.TRUTH_STATE)
        return {
            "t": np.array([t / 1e6 for t, _ in rows], dtype=float),
            "pos": np.array([d["pos"] for _, d in rows], dtype=float).reshape(-1, 3),
            "rpy": np.array([d["rpy_ned"] for _, d in rows], dtype=float).reshape(-1, 3),
            "touch": np.array([_pad(d.get("touch_n"), 2) for _, d in rows], dtype=float).reshape(-1, 2),
            "x_surface": np.array([_num(d.get("x_surface")) for _, d in rows], dtype=float),
            "contact": np.array([bool(d.get("contact")) for _, d in rows], dtype=bool),
        }

    def reference(self) -> dict[str, np.ndarray]:
        """Mission reference at the control rate: t (s), pos (N,3), force_n (NaN when none)."""
        rows = self.rows(topics.REFERENCE)
        return {
            "t": np.array([t / 1e6 for t, _ in rows], dtype=float),
            "pos": np.array([d["pos"] for _, d in rows], dtype=float).reshape(-1, 3),
            "force_n": np.array([_num(d.get("force_n")) for _, d in rows], dtype=float),
        }

    def internal(self) -> dict[str, np.ndarray]:
        """Controller internals: ``t`` (s) and one array per field present (NaN where missing)."""
        rows = self.rows(topics.INTERNAL)
        keys: list[str] = []
        for _, d in rows:
            keys.extend(k for k in d if k not in keys)
        out = {"t": np.array([t / 1e6 for t, _ in rows], dtype=float)}
        for k in keys:
            out[k] = np.array([_num(d.get(k)) for _, d in rows], dtype=float)
        return out

    def modes(self) -> list[tuple[float, str]]:
        """True contact-mode changes from /sim/mode: (t s, "FF" | "PI")."""
        return [(t / 1e6, str(d.get("mode", "?"))) for t, d in self.rows(topics.MODE)]

    def ink(self) -> np.ndarray:
        """Ink points (N,3, world) from /sim/ink when present; accepts ``pos``, ``points`` or ``y``/``z``."""
        pts: list[list[float]] = []
        for _, d in self.rows(topics.INK):
            if isinstance(d.get("points"), list):
                pts.extend(_pad(p, 3) for p in d["points"] if isinstance(p, list))
            elif isinstance(d.get("pos"), list):
                pts.append(_pad(d["pos"], 3))
            elif "y" in d and "z" in d:
                pts.append([_num(d.get("x")), _num(d["y"]), _num(d["z"])])
        return np.array(pts, dtype=float).reshape(-1, 3)

    def fault_events(self) -> list[tuple[float, str, bool | None, str]]:
        """/fault/state messages as (t s, fault name, active, detail), read generically; ``active`` is
        None for a neutral event (``event: summary``: counters at the end of the run)."""
        out = []
        for t, d in self.rows(topics.FAULT_STATE):
            name = next((str(d[k]) for k in _NAME_KEYS if d.get(k) not in (None, "")), "")
            if not name:
                name = (
                    ":".join(str(d[k]) for k in ("target", "type") if d.get(k) not in (None, "")) or "fault"
                )
            out.append((t / 1e6, name, _is_active(d), _detail(d)))
        return out

    def fault_windows(self) -> list[FaultWindow]:
        """Active intervals of each fault, paired start -> next inactive message of the same name. A
        window's detail is the fault's state at its end (the end event's counters, e.g.
        frames_suppressed=163, took_effect=True), or at the run-end summary for a fault still active."""
        open_: dict[str, tuple[float, str]] = {}
        out: list[FaultWindow] = []
        last: dict[str, str] = {}  # latest detail of each fault (the run-end summary when there is one)
        for t, name, active, detail in self.fault_events():
            last[name] = detail
            if active is None:
                continue
            if active and name not in open_:
                open_[name] = (t, detail)
            elif not active and name in open_:
                t0, _ = open_.pop(name)
                out.append(FaultWindow(name, t0, t, detail))
        out.extend(FaultWindow(n, t0, None, last.get(n, det)) for n, (t0, det) in open_.items())
        return sorted(out, key=lambda w: w.start_s)

    def checks(self) -> list[dict[str, Any]]:
        """Check results from /test/assertions, else from the ``verdict`` metadata; [] if neither."""
        rows = [d for _, d in self.rows(topics.ASSERTIONS)]
        if rows:
            return rows
        raw = self.metadata.get("verdict", {}).get("checks")
        if raw:
            try:
                got = json.loads(raw)
            except ValueError:
                return []
            return [c for c in got if isinstance(c, dict)] if isinstance(got, list) else []
        return []

    def verdict(self) -> dict[str, Any] | None:
        """The run's verdict (passed, reason, exit_code) or None when the recording has none."""
        rows = self.rows(topics.VERDICT)
        if rows:
            return dict(rows[-1][1])
        meta = self.metadata.get("verdict")
        if meta and "passed" in meta:
            passed = meta["passed"].lower() == "true"
            return {"passed": passed, "reason": meta.get("reason", ""), "exit_code": 0 if passed else 1}
        return None


def _num(v: Any) -> float:
    if isinstance(v, bool) or v is None:
        return math.nan
    if isinstance(v, int | float):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _pad(v: Any, n: int) -> list[float]:
    vals = [_num(x) for x in v] if isinstance(v, list) else []
    return (vals + [math.nan] * n)[:n]


def _is_active(d: dict[str, Any]) -> bool | None:
    for k in ("active", "on", "enabled"):
        if isinstance(d.get(k), bool):
            return bool(d[k])
    for k in ("state", "event", "phase", "status"):
        v = d.get(k)
        if isinstance(v, str):
            word = v.strip().lower()
            return None if word in _NEUTRAL_WORDS else word in _ACTIVE_WORDS
        if isinstance(v, bool):
            return v
    return True


def _detail(d: dict[str, Any]) -> str:
    skip = {*_NAME_KEYS, "active", "state", "event", "t_s", "started_s", "ended_s"}
    parts: list[str] = []
    for k, v in d.items():
        if k in skip or v in (None, "") or isinstance(v, list):
            continue
        if isinstance(v, dict):
            parts.extend(f"{k2}={v2:g}" if isinstance(v2, float) else f"{k2}={v2}" for k2, v2 in v.items())
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts)


def _finished_reader_summary(path: Path) -> Any | None:
    """The mcap Summary of a finished file, or None when the file has no usable footer/summary."""
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary()
        except (*TORN, OSError):  # OSError: a file shorter than magic + footer makes it seek before 0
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


def summary(path: Path | str) -> RecordingSummary:
    """Describe a recording: channels with schema names and counts, metadata, attachment names,
    and whether it is finished and indexed. A ``.partial`` is scanned up to its torn tail.
    Raises RecordingError (one line naming the file) for anything that is not a readable MCAP."""
    path = Path(path)
    try:
        return _summary(path)
    except RecordingError:
        raise
    except Exception as e:  # untrusted bytes: mcap's reader raises many types on a corrupt summary
        raise RecordingError(f"{path}: unreadable recording ({describe(e)})") from None


def _summary(path: Path) -> RecordingSummary:
    check_file(path)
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
            library=header.library,
        )
    scan = TolerantScan(path)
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
        elif isinstance(record, McapAttachment):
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
        library=scan.header.library if scan.header else "",
    )


def _channel_summary(channel: Channel, schema: Schema | None, count: int) -> ChannelSummary:
    return ChannelSummary(
        topic=channel.topic,
        schema_name=schema.name if schema else "",
        schema_encoding=schema.encoding if schema else "",
        message_encoding=channel.message_encoding,
        message_count=count,
    )


def _read_indexed(
    path: Path, only: set[str] | None
) -> tuple[dict[str, Topic], dict[str, dict[str, str]], dict[str, Attachment]]:
    found: dict[str, Topic] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, Attachment] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summ = reader.get_summary()
        if summ is not None:
            for ch in summ.channels.values():
                if only is not None and ch.topic not in only:
                    continue
                sc = summ.schemas.get(ch.schema_id)
                found[ch.topic] = Topic(
                    ch.topic, sc.name if sc else "", sc.encoding if sc else "", ch.message_encoding
                )
        for m in reader.iter_metadata():
            metadata[m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            attachments[a.name] = Attachment(a.name, a.media_type, bytes(a.data))
        t0 = _t0_from_metadata(path, metadata)
        if only is not None and not found:
            return found, metadata, attachments  # iter_messages(topics=[]) would mean "all"
        for sc, ch, msg in reader.iter_messages(
            topics=None if only is None else list(found), log_time_order=True
        ):
            top = found.get(ch.topic)
            if top is None:
                top = found[ch.topic] = Topic(
                    ch.topic, sc.name if sc else "", sc.encoding if sc else "", ch.message_encoding
                )
            top.t_us.append((msg.log_time - t0) // 1000)
            top.data.append(bytes(msg.data))
    return found, metadata, attachments


def _read_scan(
    path: Path, scan: TolerantScan, only: set[str] | None
) -> tuple[dict[str, Topic], dict[str, dict[str, str]], dict[str, Attachment]]:
    """A ``.partial`` read in one linear pass over the records :func:`hil.record.repair.kept` keeps:
    the same topics, messages, metadata and attachments as the file ``hil recover`` would write."""
    schemas: dict[int, Schema] = {}
    by_channel: dict[int, Topic] = {}
    found: dict[str, Topic] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, Attachment] = {}
    messages: dict[str, list[tuple[int, bytes]]] = {}
    for record in kept(scan):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            if only is not None and record.topic not in only:
                continue
            top = found.get(record.topic)
            if top is None:
                sc = schemas.get(record.schema_id)
                top = found[record.topic] = Topic(
                    record.topic, sc.name if sc else "", sc.encoding if sc else "", record.message_encoding
                )
                messages[record.topic] = []
            by_channel[record.id] = top
        elif isinstance(record, Message):
            top = by_channel.get(record.channel_id)
            if top is not None:
                messages[top.name].append((record.log_time, bytes(record.data)))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, McapAttachment):
            attachments[record.name] = Attachment(record.name, record.media_type, bytes(record.data))
    t0 = _t0_from_metadata(path, metadata)
    for name, rows in messages.items():
        rows.sort(key=lambda r: r[0])  # stable: file order within a log time, as the index gives
        found[name].t_us = [(t - t0) // 1000 for t, _ in rows]
        found[name].data = [d for _, d in rows]
    return found, metadata, attachments


def load(path: Path | str, topics: Iterable[str] | None = None) -> Run:
    """Load a recording, finished or truncated, with every topic or only ``topics``; raises
    RecordingError (one line naming the file) if it is unreadable."""
    path = Path(path)
    try:
        return _load(path, None if topics is None else set(topics))
    except RecordingError:
        raise
    except Exception as e:  # untrusted bytes: mcap raises a variety of errors on corrupt input
        raise RecordingError(f"{path}: unreadable recording ({describe(e)})") from None


def _load(path: Path, only: set[str] | None) -> Run:
    check_file(path)
    if _finished_reader_summary(path) is not None:
        s = _summary(path)
        found, metadata, attachments = _read_indexed(path, only)
        finished, indexed, truncated, stop_reason = True, s.indexed, False, ""
        profile, library = s.profile, s.library
    else:
        scan = TolerantScan(path)
        found, metadata, attachments = _read_scan(path, scan, only)
        finished = indexed = False
        truncated, stop_reason = scan.truncated, scan.stop_reason
        profile = scan.header.profile if scan.header else ""
        library = scan.header.library if scan.header else ""
    return Run(
        path=path,
        finished=finished,
        indexed=indexed,
        truncated=truncated,
        stop_reason=stop_reason,
        profile=profile,
        library=library,
        t0_wall_ns=_t0_from_metadata(path, metadata),
        metadata=metadata,
        attachments=attachments,
        topics=found,
    )


def _topic(path: Path | str, topic: str) -> Topic:
    found = load(path, [topic]).topics.get(topic)
    if found is None:
        raise RecordingError(f"{path}: no channel {topic!r}")
    return found


def read_json(path: Path | str, topic: str) -> list[tuple[int, dict[str, Any]]]:
    """All messages of a JSON topic as ``(sim_time_us, payload)``, in log-time order (see :func:`load`)."""
    return _topic(path, topic).rows()


def read_proto(path: Path | str, topic: str, message_type: type[_P]) -> list[tuple[int, _P]]:
    """All messages of a protobuf topic as ``(sim_time_us, message)``, in log-time order."""
    t = _topic(path, topic)
    out = []
    for i, (us, data) in enumerate(zip(t.t_us, t.data, strict=True)):
        try:
            out.append((us, message_type.FromString(data)))
        except DecodeError as e:
            raise RecordingError(
                f"{path}: topic {topic!r}: message {i} is not a {message_type.__name__} ({e})"
            ) from None
    return out


def trajectory_distance(a: Run, b: Run) -> tuple[np.ndarray, np.ndarray]:
    """(t s, |pos_a - pos_b| m): the truth CoG positions compared on ``a``'s truth samples inside the
    common time span, ``b`` linearly interpolated onto them. Empty arrays when either has no truth."""
    ta, tb = a.truth(), b.truth()
    if len(ta["t"]) == 0 or len(tb["t"]) < 2:
        return np.zeros(0), np.zeros(0)
    keep = (ta["t"] >= tb["t"][0]) & (ta["t"] <= tb["t"][-1])
    t = ta["t"][keep]
    pb = np.column_stack([np.interp(t, tb["t"], tb["pos"][:, i]) for i in range(3)])
    return t, np.linalg.norm(ta["pos"][keep] - pb, axis=1)


__all__ = [
    "Attachment",
    "ChannelSummary",
    "FaultWindow",
    "RecordingSummary",
    "Run",
    "Topic",
    "load",
    "read_json",
    "read_proto",
    "summary",
    "trajectory_distance",
]
