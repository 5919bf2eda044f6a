"""One recording loaded for review: every topic's messages with sim times, metadata, attachments.

:func:`load` reads a finished recording through its index (CRCs checked). A ``.partial`` left by a
crash (or any file without a usable footer) is first rebuilt with :func:`hil.recording.recover` into
a temporary file, so the review sees exactly what ``hil recover`` would keep, and the stop reason
is reported. Payloads stay as bytes until a topic is asked for (JSON decoded once, then cached).

Topic-specific views (truth, reference, internals, modes, faults, checks, verdict) are methods of
:class:`Run`; unknown topics are still listed with their counts and rates.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.reader import make_reader

from hil import topics
from hil.recording import RECORDING_METADATA, RecordingError, recover, summary
from hil.scenario import Scenario, ScenarioError, parse_scenario

FAULT_STATE = "/fault/state"
CAN_RAW = "/bus/can/raw"
INK = "/sim/ink"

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
        return float(np.max(np.diff(np.asarray(self.t_us, dtype=np.int64)))) / 1e6

    def json(self) -> list[dict[str, Any]]:
        """Payloads decoded as JSON (cached); raises RecordingError on a non-JSON topic."""
        if self._json is None:
            if self.message_encoding != "json":
                raise RecordingError(f"topic {self.name!r} is {self.message_encoding}, not JSON")
            try:
                self._json = [json.loads(d) for d in self.data]
            except ValueError as e:
                raise RecordingError(f"topic {self.name!r} holds a message that is not JSON ({e})") from None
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
    """A fault's active interval in sim seconds; ``end_s`` is None when it never ended in the file."""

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
    t0_wall_ns: int
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, Attachment]
    topics: dict[str, Topic]

    # ---- generic ----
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
        for _, d in self.rows(INK):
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
        for t, d in self.rows(FAULT_STATE):
            name = next((str(d[k]) for k in _NAME_KEYS if d.get(k) not in (None, "")), "")
            if not name:
                name = (
                    ":".join(str(d[k]) for k in ("target", "type") if d.get(k) not in (None, "")) or "fault"
                )
            out.append((t / 1e6, name, _is_active(d), _detail(d)))
        return out

    def fault_windows(self) -> list[FaultWindow]:
        """Active intervals of each fault, paired start -> next inactive message of the same name."""
        open_: dict[str, tuple[float, str]] = {}
        out: list[FaultWindow] = []
        for t, name, active, detail in self.fault_events():
            if active is None:
                continue
            if active and name not in open_:
                open_[name] = (t, detail)
            elif not active and name in open_:
                t0, det = open_.pop(name)
                out.append(FaultWindow(name, t0, t, det))
        out.extend(FaultWindow(n, t0, None, det) for n, (t0, det) in open_.items())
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
    return ", ".join(parts)[:160]


def _read_indexed(path: Path) -> tuple[dict[str, Topic], dict[str, dict[str, str]], dict[str, Attachment]]:
    found: dict[str, Topic] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, Attachment] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summ = reader.get_summary()
        if summ is not None:
            for ch in summ.channels.values():
                sc = summ.schemas.get(ch.schema_id)
                found[ch.topic] = Topic(
                    ch.topic, sc.name if sc else "", sc.encoding if sc else "", ch.message_encoding
                )
        for m in reader.iter_metadata():
            metadata[m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            attachments[a.name] = Attachment(a.name, a.media_type, bytes(a.data))
        t0 = _t0(path, metadata)
        for sc, ch, msg in reader.iter_messages(log_time_order=True):
            top = found.get(ch.topic)
            if top is None:
                top = found[ch.topic] = Topic(
                    ch.topic, sc.name if sc else "", sc.encoding if sc else "", ch.message_encoding
                )
            top.t_us.append((msg.log_time - t0) // 1000)
            top.data.append(bytes(msg.data))
    return found, metadata, attachments


def _t0(path: Path, metadata: dict[str, dict[str, str]]) -> int:
    for name in (RECORDING_METADATA, "run"):
        v = metadata.get(name, {}).get("t0_wall_ns")
        if v is not None:
            try:
                return int(v)
            except ValueError:
                break
    raise RecordingError(f"{path}: no usable t0_wall_ns in metadata {RECORDING_METADATA!r} or 'run'")


def load(path: Path | str) -> Run:
    """Load a recording, finished or truncated; raises RecordingError (one line) if unreadable."""
    path = Path(path)
    s = summary(path)
    stop_reason = ""
    truncated = s.truncated
    try:
        if s.finished:
            found, metadata, attachments = _read_indexed(path)
        else:
            with tempfile.TemporaryDirectory(prefix="hil-review-") as tmp:
                fixed = Path(tmp) / "recovered.mcap"
                rep = recover(path, fixed)
                stop_reason = rep.stop_reason or ("no footer" if rep.truncated else "")
                truncated = truncated or rep.truncated
                found, metadata, attachments = _read_indexed(fixed)
    except RecordingError:
        raise
    except Exception as e:  # mcap raises a variety of errors on corrupt input
        raise RecordingError(f"{path}: unreadable recording ({type(e).__name__}: {e})") from None
    return Run(
        path=path,
        finished=s.finished,
        indexed=s.indexed,
        truncated=truncated,
        stop_reason=stop_reason,
        profile=s.profile,
        t0_wall_ns=_t0(path, metadata),
        metadata=metadata,
        attachments=attachments,
        topics=found,
    )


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
