"""``hil export RUN.mcap``: the recording in the formats other tools read.

- ``--tlog F``: the MAVLink frames of ``/bus/mavlink/raw`` (both directions, bytes as they crossed the
  wire) in pymavlink's telemetry-log framing: each frame is preceded by its 8-byte big-endian
  timestamp in microseconds. The stamp is wall time on the run's sim clock, ``t0 + sim time``
  (``t0_wall_ns`` of the recording), so the log is as deterministic as the run. Frames recorded as
  bad (``ok`` false: corrupt, or altered by a fault) are left out unless ``--tlog-bad``.
- ``--can F.asc | F.blf``: the frames of ``/bus/can/raw`` through python-can's ASCWriter/BLFWriter,
  stamped the same way; a recording without CAN says so (exit 2) and writes no file.
- ``--csv DIR``: one CSV per JSON topic, nested fields flattened (``pos[0]``, ``a.b``), first column
  ``t_s`` (sim time).
- ``--layout F``: the Foxglove layout attached to the recording (see :mod:`hil.scene`).
"""

from __future__ import annotations

import argparse
import base64
import binascii
import csv
import struct
from pathlib import Path
from typing import Any

import can
from rich.console import Console

from hil.record import RecordingError, topics
from hil.record.reader import Run, load
from hil.scene import LAYOUT_ATTACHMENT

EXIT_OK, EXIT_INPUT = 0, 2


class NoCanError(RecordingError):
    """The recording holds no CAN frames to export."""


def _bytes(v: Any) -> bytes:
    """A payload's bytes field: base64 text (hil.record's encoding), a hex string, or a list of ints."""
    if isinstance(v, list):
        return bytes(int(x) & 0xFF for x in v)
    if isinstance(v, str):
        try:
            return base64.b64decode(v, validate=True)
        except (binascii.Error, ValueError):
            return bytes.fromhex(v.replace(" ", ""))
    return b""


def tlog_bytes(run: Run, include_bad: bool = False) -> tuple[bytes, int, int]:
    """(tlog content, frames written, bad frames skipped)."""
    t0_us = run.t0_wall_ns // 1000
    out = bytearray()
    n = skipped = 0
    for t_us, d in run.rows(topics.MAVLINK_RAW):
        if not d.get("ok", True) and not include_bad:
            skipped += 1
            continue
        data = _bytes(d.get("data"))
        if not data:
            continue
        out += struct.pack(">Q", t0_us + t_us)
        out += data
        n += 1
    return bytes(out), n, skipped


def write_tlog(run: Run, path: Path, include_bad: bool = False) -> tuple[int, int]:
    """Write the tlog; returns (frames written, bad frames skipped)."""
    if not run.has(topics.MAVLINK_RAW):
        raise RecordingError(f"{run.path}: no MAVLink frames to export (no messages on {topics.MAVLINK_RAW})")
    data, n, skipped = tlog_bytes(run, include_bad)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return n, skipped


def can_messages(run: Run) -> list[can.Message]:
    """``/bus/can/raw`` as python-can messages (timestamps in s: t0 + sim time)."""
    t0_s = run.t0_wall_ns / 1e9
    out = []
    for t_us, d in run.rows(topics.CAN_RAW):
        arb = d.get("id", d.get("arbitration_id"))
        if arb is None:
            continue
        arb = int(arb, 0) if isinstance(arb, str) else int(arb)
        data = _bytes(d.get("data"))
        ext = d.get("is_extended_id", d.get("extended"))
        direction = str(d.get("direction", ""))
        out.append(
            can.Message(
                timestamp=t0_s + t_us / 1e6,
                arbitration_id=arb,
                is_extended_id=bool(ext) if ext is not None else arb > 0x7FF,
                is_remote_frame=bool(d.get("is_remote_frame", False)),
                is_error_frame=bool(d.get("is_error_frame", False)),
                is_fd=bool(d.get("is_fd", False)),
                dlc=int(d.get("dlc", len(data))),
                data=data,
                channel=d.get("channel", 0),
                is_rx=not direction.startswith("plant->") if direction else True,
            )
        )
    return out


def write_can(run: Run, path: Path) -> int:
    """Write the CAN frames as .asc or .blf (by suffix); raises NoCanError when there are none."""
    suffix = path.suffix.lower()
    if suffix not in (".asc", ".blf"):
        raise RecordingError(f"{path}: --can expects a .asc or .blf file name")
    if topics.CAN_RAW not in run.topics:
        raise NoCanError(
            f"{run.path}: no CAN in this recording (no {topics.CAN_RAW} topic; the run used no CAN link)"
        )
    msgs = can_messages(run)
    if not msgs:
        raise NoCanError(
            f"{run.path}: no CAN in this recording ({topics.CAN_RAW} holds no frames; the run used no CAN link)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    writer: can.io.generic.MessageWriter = can.ASCWriter(path) if suffix == ".asc" else can.BLFWriter(path)
    try:
        for m in msgs:
            writer.on_message_received(m)
    finally:
        writer.stop()
    return len(msgs)


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts/lists as one level: ``{"pos": [1, 2]} -> {"pos[0]": 1, "pos[1]": 2}``."""
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix or "value"] = obj
    return out


def csv_name(topic: str) -> str:
    """File name of a topic's CSV: ``/sim/truth/state`` -> ``sim__truth__state.csv``."""
    return topic.strip("/").replace("/", "__") + ".csv"


def write_csv(run: Run, out_dir: Path) -> dict[str, Path]:
    """One CSV per JSON topic with messages; returns topic -> path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, top in sorted(run.topics.items()):
        if top.message_encoding != "json" or not top.count:
            continue
        rows = [flatten(d) for d in top.json()]
        cols: dict[str, None] = {}
        for r in rows:
            cols.update(dict.fromkeys(r))
        path = out_dir / csv_name(name)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", *cols])
            for t_us, r in zip(top.t_us, rows, strict=True):
                w.writerow([f"{t_us / 1e6:.6f}", *("" if r.get(c) is None else r[c] for c in cols)])
        written[name] = path
    return written


def cmd_export(args: argparse.Namespace, console: Console) -> int:
    """``hil export``: write the requested formats; exit 2 when one cannot be produced."""
    if not (args.tlog or args.can or args.csv or args.layout):
        raise RecordingError("hil export: nothing to do (give --tlog, --can, --csv and/or --layout)")
    run = load(Path(args.recording))
    code = EXIT_OK
    if args.tlog:
        n, skipped = write_tlog(run, Path(args.tlog), args.tlog_bad)
        extra = f", {skipped} bad frames left out (--tlog-bad keeps them)" if skipped else ""
        console.print(f"tlog: {n} MAVLink frames -> {args.tlog}{extra}", highlight=False, soft_wrap=True)
    if args.csv:
        files = write_csv(run, Path(args.csv))
        console.print(f"csv: {len(files)} topics -> {args.csv}/", highlight=False, soft_wrap=True)
    if args.layout:
        att = run.attachments.get(LAYOUT_ATTACHMENT)
        if att is None:
            Console(stderr=True).print(
                f"error: {run.path}: no {LAYOUT_ATTACHMENT} attachment", markup=False, soft_wrap=True
            )
            code = EXIT_INPUT
        else:
            Path(args.layout).write_bytes(att.data)
            console.print(
                f"layout: {LAYOUT_ATTACHMENT} -> {args.layout} (Foxglove: Layouts > Import)", highlight=False
            )
    if args.can:
        try:
            n = write_can(run, Path(args.can))
        except NoCanError as e:
            Console(stderr=True).print(f"error: {e}", markup=False, highlight=False, soft_wrap=True)
            code = EXIT_INPUT
        else:
            console.print(f"can: {n} frames -> {args.can}", highlight=False, soft_wrap=True)
    return code


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil export`` to the CLI."""
    p = sub.add_parser(
        "export", help="export a recording: MAVLink .tlog, CAN .asc/.blf, CSV, Foxglove layout"
    )
    p.add_argument("recording")
    p.add_argument("--tlog", metavar="F", help="MAVLink telemetry log (pymavlink framing)")
    p.add_argument("--tlog-bad", action="store_true", help="also write frames recorded as bad")
    p.add_argument("--can", metavar="F", help="CAN log, .asc or .blf (python-can)")
    p.add_argument("--csv", metavar="DIR", help="one CSV per JSON topic")
    p.add_argument("--layout", metavar="F", help="the attached Foxglove layout JSON")
    p.set_defaults(func=cmd_export)
