"""Tests of the MCAP recorder (hil.record.writer) and the read/recover side (hil.record.reader, hil.record.repair)."""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from mcap.records import Chunk, Header
from mcap.stream_reader import CRCValidationError, StreamReader

from hil.record import (
    PROFILE,
    Recorder,
    RecordingError,
    bytes_schema,
    encode_json,
    read_json,
    read_proto,
    recover,
    summary,
)

REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_123_456_789
SCHEMA = {
    "type": "object",
    "properties": {"seq": {"type": "integer"}, "raw": bytes_schema("bytes as sent")},
}


def _pose(i: int) -> PoseInFrame:
    m = PoseInFrame(frame_id="world")
    m.timestamp.FromNanoseconds(i * 1000)
    m.pose.position.x = 0.1 * i
    m.pose.orientation.w = 1.0
    return m


def _tf(i: int) -> FrameTransforms:
    m = FrameTransforms()
    t = m.transforms.add(parent_frame_id="world", child_frame_id="base_link")
    t.translation.x = float(i)
    t.rotation.w = 1.0
    return m


def _record_sample(path: Path, n: int = 50) -> Path:
    with Recorder(path, T0) as rec:
        rec.add_metadata("run", {"scenario": "dock.yaml", "seed": "7", "t0_wall_ns": str(T0)})
        rec.add_attachment("scenario.yaml", "application/yaml", b"duration: 1\n")
        rec.register_json("/sim/truth/state", "hil.TruthState", SCHEMA)
        rec.register_proto("/sim/truth/pose", PoseInFrame)
        rec.register_proto("/tf", FrameTransforms)
        for i in range(n):
            t = i * 1000
            rec.write_json("/sim/truth/state", t, {"seq": i, "raw": bytes([i % 256, 0xFF])})
            rec.write_proto("/sim/truth/pose", t, _pose(i))
            rec.write_proto("/tf", t, _tf(i))
        rec.add_metadata("verdict", {"result": "pass"})
        final = rec.close()
    return final


# ---------- round trip, schemas, finished-file structure ----------


@pytest.mark.timeout(30)
def test_roundtrip_json_and_foxglove_proto(tmp_path: Path) -> None:
    final = _record_sample(tmp_path / "run.mcap")
    assert final == tmp_path / "run.mcap"

    rows = read_json(final, "/sim/truth/state")
    assert [t for t, _ in rows] == [i * 1000 for i in range(50)]
    assert rows[3][1] == {"seq": 3, "raw": "A/8="}  # base64 of b"\x03\xff"
    poses = read_proto(final, "/sim/truth/pose", PoseInFrame)
    assert poses[7][0] == 7000 and poses[7][1] == _pose(7)
    tfs = read_proto(final, "/tf", FrameTransforms)
    assert tfs[-1][1].transforms[0].translation.x == 49.0

    # log_time = publish_time = t0 + sim_us*1000; and the protobuf schema alone is enough to decode:
    # a fresh descriptor pool built from the FileDescriptorSet (deps first, as pool.Add requires).
    with open(final, "rb") as f:
        seen = 0
        for schema, _channel, msg in make_reader(f).iter_messages(topics=["/tf"]):
            assert schema is not None and schema.name == "foxglove.FrameTransforms"
            assert schema.encoding == "protobuf" and _channel.message_encoding == "protobuf"
            pool = descriptor_pool.DescriptorPool()
            for fdp in FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fdp)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            decoded = cls.FromString(msg.data)
            i = int(decoded.transforms[0].translation.x)
            assert msg.log_time == msg.publish_time == T0 + i * 1000 * 1000
            seen += 1
        assert seen == 50


@pytest.mark.timeout(30)
def test_every_channel_has_named_schema_and_summary(tmp_path: Path) -> None:
    final = _record_sample(tmp_path / "run.mcap")
    s = summary(final)
    assert s.finished and s.indexed and not s.truncated and s.profile == PROFILE
    assert {t: (c.schema_name, c.message_count) for t, c in s.channels.items()} == {
        "/sim/truth/state": ("hil.TruthState", 50),
        "/sim/truth/pose": ("foxglove.PoseInFrame", 50),
        "/tf": ("foxglove.FrameTransforms", 50),
    }
    assert s.metadata["run"]["seed"] == "7" and s.metadata["verdict"] == {"result": "pass"}
    assert s.metadata["hil.recording"]["t0_wall_ns"] == str(T0)
    assert s.attachments == ["scenario.yaml"]
    with open(final, "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None
    for ch in summ.channels.values():
        assert ch.schema_id != 0 and summ.schemas[ch.schema_id].name
    js = next(sc for sc in summ.schemas.values() if sc.name == "hil.TruthState")
    assert js.encoding == "jsonschema"
    assert json.loads(js.data)["properties"]["raw"]["contentEncoding"] == "base64"


@pytest.mark.timeout(30)
def test_finished_file_is_indexed_and_chunk_crcs_are_checked(tmp_path: Path) -> None:
    final = _record_sample(tmp_path / "run.mcap")
    with open(final, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summ = reader.get_summary()
        assert summ is not None and summ.chunk_indexes and summ.statistics is not None
        assert all(ci.message_index_offsets for ci in summ.chunk_indexes)
        assert summ.statistics.message_count == 150
        assert sum(1 for _ in reader.iter_messages()) == 150  # via the chunk index (seeking)
    # Flip one bit of the first chunk's uncompressed_crc field: only a CRC check can notice.
    data = bytearray(final.read_bytes())
    off = summ.chunk_indexes[0].chunk_start_offset + 1 + 8 + 8 + 8 + 8  # op, len, start, end, size
    (crc,) = struct.unpack_from("<I", data, off)
    struct.pack_into("<I", data, off, crc ^ 1)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with open(bad, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=False).iter_messages()) == 150
    with open(bad, "rb") as f, pytest.raises(CRCValidationError):
        list(make_reader(f, validate_crcs=True).iter_messages())
    with pytest.raises(RecordingError, match="bad.mcap"):
        read_json(bad, "/sim/truth/state")
    # the data-section CRC is written too, and the stream reader validates it
    with open(final, "rb") as f:
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0


# ---------- JSON helper ----------


def test_encode_json_numpy_bytes_nan() -> None:
    payload = {
        "f32": np.float32(0.5),
        "i64": np.int64(3),
        "b": np.bool_(True),
        "arr": np.arange(3, dtype=np.int16),
        "mat": np.eye(2),
        "raw": b"\x00\x01\x02",
        "ba": bytearray(b"\xff"),
        "nan": float("nan"),
        "inf_arr": np.array([1.0, np.inf]),
    }
    out = json.loads(encode_json(payload))
    assert out == {
        "f32": 0.5,
        "i64": 3,
        "b": True,
        "arr": [0, 1, 2],
        "mat": [[1.0, 0.0], [0.0, 1.0]],
        "raw": "AAEC",
        "ba": "/w==",
        "nan": None,
        "inf_arr": [1.0, None],
    }
    with pytest.raises(TypeError):
        encode_json({"x": object()})


# ---------- caller-side contract ----------


@pytest.mark.timeout(30)
def test_write_contract_errors(tmp_path: Path) -> None:
    with Recorder(tmp_path / "c.mcap", T0) as rec:
        with pytest.raises(ValueError, match="/not/registered"):
            rec.write_json("/not/registered", 0, {})
        rec.register_json("/j", "hil.J", {"type": "object"})
        rec.register_proto("/p", PoseInFrame)
        rec.register_json("/j", "hil.J", {"type": "object"})  # identical again: fine
        with pytest.raises(ValueError, match="/j"):
            rec.register_json("/j", "hil.Other", {"type": "object"})
        with pytest.raises(ValueError, match="hil.J"):
            rec.register_json("/k", "hil.J", {"type": "array"})  # same name, other schema
        with pytest.raises(ValueError, match="/p"):
            rec.write_json("/p", 0, {})
        with pytest.raises(ValueError, match="/j"):
            rec.write_proto("/j", 0, _pose(0))
        with pytest.raises(ValueError, match="FrameTransforms"):
            rec.write_proto("/p", 0, _tf(0))  # type: ignore[arg-type]
        with pytest.raises(TypeError):
            rec.write_json("/j", 1.5, {})  # type: ignore[arg-type]  # sim time is integer us
        with pytest.raises(ValueError):
            rec.write_json("/j", -1, {})
        with pytest.raises(TypeError):
            rec.add_metadata("run", {"seed": 3})  # type: ignore[dict-item]
        rec.write_json("/j", np.int64(5), {"a": 1})  # type: ignore[arg-type]  # numpy ints are fine
    with pytest.raises(RecordingError, match="closed"):
        rec.write_json("/j", 0, {})


@pytest.mark.timeout(30)
def test_partial_during_run_renamed_on_close_idempotent(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "run.mcap"
    rec = Recorder(path, T0)
    rec.register_json("/j", "hil.J", {"type": "object"})
    rec.write_json("/j", 0, {"a": 1})
    assert rec.partial_path == tmp_path / "sub" / "run.mcap.partial"
    assert rec.partial_path.exists() and not path.exists()
    assert rec.close() == path
    assert path.exists() and not rec.partial_path.exists()
    assert rec.close() == path  # idempotent
    assert rec.stats.messages == 1 and rec.stats.dropped == 0 and rec.stats.queued == 0
    with pytest.raises(ValueError, match=r"\.mcap"):
        Recorder(tmp_path / "run.bag", T0)


def _on_disk(partial: Path, n: int) -> Any:
    """The summary of ``partial`` once ``n`` messages are on disk: the writer's flush is waited for, not
    timed, so a loaded machine only makes this slower (the test's timeout bounds it)."""
    while True:
        s = summary(partial)
        if s.message_count >= n:
            return s
        time.sleep(0.01)


@pytest.mark.timeout(30)
def test_first_message_flushes_schemas_and_channels(tmp_path: Path) -> None:
    """With a 60 s flush period, the only flush in the test window is the first-message one."""
    rec = Recorder(tmp_path / "f.mcap", T0, flush_period_s=60.0)
    try:
        # the header is on disk before anything is written
        with open(rec.partial_path, "rb") as f:
            assert isinstance(next(StreamReader(f).records), Header)
        rec.register_json("/a", "hil.A", {"type": "object"})
        rec.register_proto("/b", PoseInFrame)
        rec.write_json("/a", 0, {"x": 1})
        s = _on_disk(rec.partial_path, 1)
        assert not s.finished and s.message_count == 1
        assert {t: c.schema_name for t, c in s.channels.items()} == {
            "/a": "hil.A",
            "/b": "foxglove.PoseInFrame",
        }
        rec.write_json("/a", 1000, {"x": 2})
        time.sleep(0.3)  # no second flush before the period: message 2 is not on disk yet
        assert summary(rec.partial_path).message_count == 1
    finally:
        rec.close()
    assert read_json(tmp_path / "f.mcap", "/a") == [(0, {"x": 1}), (1000, {"x": 2})]


@pytest.mark.timeout(30)
def test_periodic_flush_and_channel_registered_later(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "p.mcap", T0, flush_period_s=0.2)
    try:
        rec.register_json("/a", "hil.A", {"type": "object"})
        for i in range(100):
            rec.write_json("/a", i, {"i": i})
        rec.register_json("/late", "hil.Late", {"type": "object"})
        rec.write_json("/late", 100, {"late": True})
        s = _on_disk(rec.partial_path, 101)  # before close only a periodic flush puts these on disk
        assert s.message_count == 101 and s.channels["/late"].message_count == 1
        assert rec.stats.flushes >= 2
    finally:
        rec.close()


@pytest.mark.timeout(60)
def test_backpressure_never_drops(tmp_path: Path) -> None:
    with Recorder(tmp_path / "bp.mcap", T0, max_queue=16) as rec:
        rec.register_json("/a", "hil.A", {"type": "object"})
        for i in range(5000):
            rec.write_json("/a", i, {"i": i, "pad": "x" * 200})
    st = rec.stats
    assert st.messages == 5000 and st.dropped == 0 and st.backpressure_waits > 0
    assert st.max_queued <= 17
    assert [p["i"] for _, p in read_json(tmp_path / "bp.mcap", "/a")] == list(range(5000))


@pytest.mark.timeout(30)
def test_unencodable_payload_reported_at_close_file_still_finished(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "e.mcap", T0)
    rec.register_json("/a", "hil.A", {"type": "object"})
    rec.write_json("/a", 0, {"ok": 1})
    rec.write_json("/a", 1, {"bad": object()})
    rec.write_json("/a", 2, {"ok": 2})
    with pytest.raises(RecordingError, match="/a"):
        rec.close()
    assert rec.stats.errors == 1
    assert [p for _, p in read_json(tmp_path / "e.mcap", "/a")] == [{"ok": 1}, {"ok": 2}]


# ---------- recover ----------


@pytest.mark.timeout(30)
def test_recover_clean_file_is_equivalent(tmp_path: Path) -> None:
    src = _record_sample(tmp_path / "run.mcap")
    dst = tmp_path / "rec.mcap"
    rep = recover(src, dst)
    assert not rep.truncated and rep.messages == 150 and rep.channels == 3 and rep.schemas == 3
    assert rep.metadata == 3 and rep.attachments == 1
    assert rep.last_log_time_ns == T0 + 49 * 1000 * 1000
    a, b = summary(src), summary(dst)
    assert (a.channels, a.metadata, a.attachments, a.message_count) == (
        b.channels,
        b.metadata,
        b.attachments,
        b.message_count,
    )
    assert b.finished and b.indexed
    for p in (src, dst):
        with open(p, "rb") as f:
            msgs = [
                (c.topic, m.log_time, m.publish_time, m.data) for _, c, m in make_reader(f).iter_messages()
            ]
        if p == src:
            ref = msgs
    assert msgs == ref
    with open(dst, "rb") as f:
        att = list(make_reader(f).iter_attachments())
    assert [(x.name, x.media_type, x.data) for x in att] == [
        ("scenario.yaml", "application/yaml", b"duration: 1\n")
    ]


@pytest.mark.timeout(60)
def test_recover_every_truncation_point(tmp_path: Path) -> None:
    """Cut a multi-chunk file at many offsets: recover never fails and returns a gap-free prefix."""
    src = tmp_path / "src.mcap"
    with Recorder(src, T0, flush_period_s=0.05) as rec:
        rec.register_json("/a", "hil.A", {"type": "object"})
        rec.add_metadata("run", {"seed": "1"})
        for i in range(400):
            rec.write_json("/a", i * 1000, {"i": i})
            if i % 40 == 0:
                time.sleep(0.07)  # let the timer cut a chunk
    data = src.read_bytes()
    with open(src, "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None and len(summ.chunk_indexes) >= 5
    header_end = 8 + 9 + struct.unpack_from("<Q", data, 9)[0]
    for cut in (0, 5, 8, 12, header_end - 1):  # no readable header: nothing to recover
        torn = tmp_path / "torn.mcap.partial"
        torn.write_bytes(data[:cut])
        with pytest.raises(RecordingError, match="torn.mcap.partial"):
            recover(torn, tmp_path / "torn.mcap")
    best = -1
    step = max(1, len(data) // 97)
    cuts = sorted({header_end, *range(header_end, len(data), step), len(data) - 1, len(data) - 9})
    for cut in cuts:
        part = tmp_path / "cut.mcap.partial"
        part.write_bytes(data[:cut])
        dst = tmp_path / "cut.mcap"
        rep = recover(part, dst)
        assert rep.truncated
        got = [p["i"] for _, p in read_json(dst, "/a")] if rep.messages else []
        assert got == list(range(len(got))) and rep.messages == len(got)
        assert summary(dst).finished
        best = max(best, len(got))
    assert best >= 360  # the cut before the last chunk keeps almost everything


@pytest.mark.timeout(30)
def test_recover_bad_input_raises_recording_error(tmp_path: Path) -> None:
    missing = tmp_path / "missing.mcap.partial"
    with pytest.raises(RecordingError, match="missing.mcap.partial") as ei:
        recover(missing, tmp_path / "out.mcap")
    assert "\n" not in str(ei.value)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file, just some text\n" * 10)
    with pytest.raises(RecordingError, match="garbage.mcap.*not an MCAP"):
        recover(garbage, tmp_path / "out.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty.mcap"):
        recover(empty, tmp_path / "out.mcap")
    with pytest.raises(RecordingError, match="garbage.mcap"):
        summary(garbage)
    with pytest.raises(RecordingError, match="missing"):
        read_json(missing, "/a")
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.tmp").exists()


# ---------- processes: SIGKILL and SIGTERM/SIGINT ----------

CHILD = textwrap.dedent(
    """
    import os, sys, time
    from pathlib import Path
    from hil.record import Recorder

    out, progress, mode = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    fd = os.open(progress, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    with Recorder(out, 1_700_000_000_000_000_000, flush_period_s=1.0) as rec:
        if mode == "signals":
            rec.install_signal_handlers()
        rec.add_metadata("run", {"scenario": "child"})
        rec.add_attachment("scenario.yaml", "application/yaml", b"x: 1")
        rec.register_json("/sim/x", "hil.Test", {"type": "object"})
        seq = 0
        while True:
            for _ in range(10):
                rec.write_json("/sim/x", seq * 1000, {"seq": seq, "pad": "p" * 250})
                seq += 1
            # progress marker: (monotonic ns, last sim time handed over); unbuffered write
            os.write(fd, f"{time.monotonic_ns()} {(seq - 1) * 1000}\\n".encode())
            time.sleep(0.01)
    """
)


def _spawn(tmp_path: Path, mode: str) -> tuple[subprocess.Popen[bytes], Path, Path]:
    """Start CHILD in its own session, so that os.killpg reaches it and its writer process."""
    out = tmp_path / "child.mcap"
    progress = tmp_path / "progress.txt"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(out), str(progress), mode],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    return proc, out, progress


def _progress(path: Path) -> list[tuple[int, int]]:
    rows = []
    for line in path.read_text().splitlines():
        mono, sim = line.split()
        rows.append((int(mono), int(sim)))
    return rows


def _wait_for_progress(proc: subprocess.Popen[bytes], progress: Path, seconds: float) -> None:
    deadline = time.monotonic() + 20
    while not (progress.exists() and progress.stat().st_size):
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline, "child never started writing"
        time.sleep(0.02)
    time.sleep(seconds)
    assert proc.poll() is None


def _sample_on_disk(partial: Path, seconds: float) -> list[tuple[int, int]]:
    """(monotonic ns, messages in the .partial) every 0.2 s while the child runs."""
    samples: list[tuple[int, int]] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.2)
        t = time.monotonic_ns()
        samples.append((t, summary(partial).message_count))
    return samples


def _check_samples(samples: list[tuple[int, int]], rows: list[tuple[int, int]]) -> None:
    """At every sampled moment the .partial held all messages handed over ~1.2 s earlier (checks
    the writer's flush timer at every phase, not only at the kill instant)."""
    checked = 0
    for t, on_disk in samples:
        due = [sim for mono, sim in rows if mono <= t - 1_200_000_000]
        if due:
            assert on_disk >= max(due) // 1000 + 1, f"on disk {on_disk} msgs at {t}, due {max(due)} us"
            checked += 1
    assert checked >= 5


def _group_gone(pgid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.02)
    return False


@pytest.mark.timeout(60)
def test_sigkill_of_the_producer_still_yields_a_finished_file(tmp_path: Path) -> None:
    """The writer process sees EOF when the harness dies and finishes the file with everything
    handed over to it: only what was still queued in the harness (< ~50 ms) is lost."""
    proc, out, progress = _spawn(tmp_path, "plain")
    partial = out.with_name(out.name + ".partial")
    _wait_for_progress(proc, progress, 0.0)
    samples = _sample_on_disk(partial, 3.0)
    proc.send_signal(signal.SIGKILL)  # the producer only: its writer process survives it
    t_kill = time.monotonic_ns()
    proc.wait(10)
    assert _group_gone(proc.pid, 20), "the writer process did not exit after the producer's death"
    assert out.exists() and not partial.exists()

    rows = _progress(progress)
    _check_samples(samples, rows)
    s = summary(out)
    assert s.finished and s.indexed and s.attachments == ["scenario.yaml"]
    assert s.metadata["run"] == {"scenario": "child"}
    got = read_json(out, "/sim/x")
    sims = [t for t, _ in got]
    assert sims == [i * 1000 for i in range(len(sims))]  # gap-free prefix
    assert [p["seq"] for _, p in got] == list(range(len(got)))
    # everything handed over 0.5 s before the kill (generous: the sender ships every 50 ms)
    required = max(sim for mono, sim in rows if mono <= t_kill - 500_000_000)
    assert sims[-1] >= required, f"lost too much: have {sims[-1]} us, needed {required} us"
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == len(sims)


@pytest.mark.timeout(60)
def test_sigkill_of_producer_and_writer_leaves_recoverable_partial(tmp_path: Path) -> None:
    proc, out, progress = _spawn(tmp_path, "plain")
    partial = out.with_name(out.name + ".partial")
    _wait_for_progress(proc, progress, 0.0)
    samples = _sample_on_disk(partial, 3.0)
    os.killpg(proc.pid, signal.SIGKILL)  # process-group kill: the producer and its writer process
    t_kill = time.monotonic_ns()
    proc.wait(10)
    assert _group_gone(proc.pid, 10)
    assert partial.exists() and not out.exists()

    rows = _progress(progress)
    _check_samples(samples, rows)
    required = max(sim for mono, sim in rows if mono <= t_kill - 1_200_000_000)
    rep = recover(partial, tmp_path / "recovered.mcap")
    assert rep.truncated and rep.channels == 1 and rep.metadata >= 2 and rep.attachments == 1
    got = read_json(tmp_path / "recovered.mcap", "/sim/x")
    sims = [t for t, _ in got]
    assert sims == [i * 1000 for i in range(len(sims))]  # gap-free prefix
    assert sims[-1] >= required, f"lost more than ~1.2 s: have {sims[-1]} us, needed {required} us"
    assert [p["seq"] for _, p in got] == list(range(len(got)))
    assert rep.last_log_time_ns == 1_700_000_000_000_000_000 + sims[-1] * 1000


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("sig", "code", "group"),
    [
        (signal.SIGTERM, 128 + signal.SIGTERM, False),
        (signal.SIGINT, -2, False),
        # Ctrl-C in a terminal signals the whole foreground process group: the writer ignores it
        (signal.SIGINT, -2, True),
        (signal.SIGTERM, 128 + signal.SIGTERM, True),
    ],
)
def test_signal_finishes_file(tmp_path: Path, sig: int, code: int, group: bool) -> None:
    proc, out, progress = _spawn(tmp_path, "signals")
    _wait_for_progress(proc, progress, 1.0)
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    assert proc.wait(20) == code
    partial = out.with_name(out.name + ".partial")
    assert out.exists() and not partial.exists()  # close() waited for the writer process
    s = summary(out)
    assert s.finished and s.indexed and s.attachments == ["scenario.yaml"]
    assert s.channels["/sim/x"].schema_name == "hil.Test"
    last_marked = _progress(progress)[-1][1]
    sims = [t for t, _ in read_json(out, "/sim/x")]
    assert sims == [i * 1000 for i in range(len(sims))] and sims[-1] >= last_marked
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages()) == len(sims)
    assert _group_gone(proc.pid, 10)


# ---------- writer process failures ----------


@pytest.mark.timeout(30)
def test_writer_cannot_write_is_a_recording_error(tmp_path: Path) -> None:
    """Disk full at start (the .partial is a symlink to /dev/full): the constructor raises."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    (tmp_path / "full.mcap.partial").symlink_to("/dev/full")
    with pytest.raises(RecordingError, match=r"full\.mcap\.partial.*(No space|ENOSPC)"):
        Recorder(tmp_path / "full.mcap", T0)


@pytest.mark.timeout(30)
def test_writer_death_fails_writers_fast_and_close_raises(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "w.mcap", T0, flush_period_s=0.05)
    rec.register_json("/a", "hil.A", {"type": "object"})
    for i in range(10):
        rec.write_json("/a", i, {"i": i})
    assert _on_disk(rec.partial_path, 10).message_count == 10
    os.kill(rec._proc.pid, signal.SIGKILL)  # disk full, OOM kill, ...
    rec._proc.wait(10)
    with pytest.raises(RecordingError, match="writer process"):  # noqa: PT012 - loop until the sender notices
        deadline = time.monotonic() + 10
        i = 10
        while time.monotonic() < deadline:
            rec.write_json("/a", i, {"i": i, "pad": "x" * 1000})
            i += 1
            time.sleep(0.0001)
    with pytest.raises(RecordingError, match="not finished"):
        rec.close()
    assert rec.partial_path.exists() and not rec.path.exists()
    rep = recover(rec.partial_path, tmp_path / "r.mcap")
    assert rep.messages >= 10


@pytest.mark.timeout(30)
def test_bad_record_in_the_writer_is_reported_at_close_file_finished(tmp_path: Path) -> None:
    from hil.record.writer_process import HEADER, MSG

    rec = Recorder(tmp_path / "b.mcap", T0)
    rec.register_json("/a", "hil.A", {"type": "object"})
    rec.write_json("/a", 0, {"ok": 1})
    rec._put(HEADER.pack(MSG, 99, 1, 2) + b"{}")  # a channel id the writer never saw
    rec.write_json("/a", 2, {"ok": 2})
    with pytest.raises(RecordingError, match="unregistered channel id 99"):
        rec.close()
    assert rec.stats.errors == 1
    assert [p for _, p in read_json(tmp_path / "b.mcap", "/a")] == [{"ok": 1}, {"ok": 2}]
    assert summary(tmp_path / "b.mcap").finished


def test_stream_reader_sees_chunks(tmp_path: Path) -> None:
    """The recorder writes zstd chunks (not unchunked messages) with CRCs set."""
    final = _record_sample(tmp_path / "z.mcap", n=5)
    with open(final, "rb") as f:
        chunks = [
            r for r in StreamReader(io.BytesIO(f.read()), emit_chunks=True).records if isinstance(r, Chunk)
        ]
    assert chunks and all(c.compression == "zstd" and c.uncompressed_crc != 0 for c in chunks)


@pytest.mark.timeout(60)
def test_unclosed_recorder_is_finished_at_interpreter_exit(tmp_path: Path) -> None:
    out = tmp_path / "exit.mcap"
    code = (
        "import sys; from pathlib import Path; from hil.record import Recorder\n"
        f"r = Recorder(Path({str(out)!r}), 0)\n"
        "r.register_json('/a', 'hil.A', {'type': 'object'})\n"
        "for i in range(1000): r.write_json('/a', i, {'i': i})\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=30)
    assert not out.with_name("exit.mcap.partial").exists()
    s = summary(out)
    assert s.finished and s.indexed and s.message_count == 1000
