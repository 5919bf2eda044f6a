"""hil export: tlog read back by pymavlink's mavlogdump.py, CAN .asc/.blf by python-can, CSV, the layout;
and the Foxglove scene the runner writes."""

from __future__ import annotations

import base64
import csv
import json
import math
import re
import struct
import subprocess
import sys
from pathlib import Path

import can
import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from pymavlink import mavutil

from hil.record import Recorder, read_json, read_proto, topics
from hil.scene import SCENE_PATH, SCENE_STATIC
from tests._hilruns import Recordings, get, hil

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


@pytest.fixture(scope="module")
def recs(tmp_path_factory: pytest.TempPathFactory) -> Recordings:
    return get(tmp_path_factory)


def _raw_ok(path: Path) -> list[tuple[int, dict]]:
    return [(t, d) for t, d in read_json(path, topics.MAVLINK_RAW) if d["ok"]]


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_tlog_decodes_with_mavlogdump(recs: Recordings, tmp_path: Path) -> None:
    tlog = tmp_path / "dock.tlog"
    res = hil("export", str(recs.dock), "--tlog", str(tlog))
    assert res.returncode == 0, res.stderr
    frames = _raw_ok(recs.dock)
    assert f"tlog: {len(frames)} MAVLink frames" in res.stdout
    assert MAVLOGDUMP.exists(), "pymavlink's mavlogdump.py must be installed in the venv"
    dump = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), str(tlog)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert dump.returncode == 0, dump.stderr
    lines = [ln for ln in dump.stdout.splitlines() if ln.strip()]
    assert len(lines) == len(frames)
    kinds = [m.group(1) for ln in lines if (m := re.match(r"^[\d-]+ [\d:.]+: ([A-Z0-9_]+) \{", ln))]
    assert len(kinds) == len(lines)
    for want in ("SET_ATTITUDE_TARGET", "ATT_POS_MOCAP", "HIGHRES_IMU", "HEARTBEAT", "DEBUG_FLOAT_ARRAY"):
        n = kinds.count(want)
        assert n == sum(1 for _, d in frames if d["msg"] == want) > 0, want
    # stamps: t0 + sim time, in order; and the payloads are the recorded ones
    meta_t0_us = _t0(recs.dock) // 1000
    conn = mavutil.mavlink_connection(str(tlog))
    got = []
    while (m := conn.recv_match()) is not None:
        got.append((round(m._timestamp * 1e6), m.get_type()))
    assert [g[1] for g in got] == [d["msg"] for _, d in frames]
    for (ts, _), (sim_us, _) in zip(got[::997], frames[::997], strict=True):
        assert abs(ts - (meta_t0_us + sim_us)) <= 1
    raw = tlog.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == meta_t0_us + frames[0][0]


def _t0(path: Path) -> int:
    from hil.record import summary

    return int(summary(path).metadata["hil.recording"]["t0_wall_ns"])


def _synthetic(tmp_path: Path) -> Path:
    """A recording with CAN frames on /bus/can/raw and one bad MAVLink frame, written with the Recorder."""
    from pymavlink.dialects.v20 import common

    t0 = 1_700_000_000_000_000_000
    rec = Recorder(tmp_path / "can.mcap", t0)
    rec.register_json(topics.CAN_RAW, "hil.CanRaw", {"type": "object"})
    name, schema = topics.JSON_TOPICS[topics.MAVLINK_RAW]
    rec.register_json(topics.MAVLINK_RAW, name, schema)
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav)
    rec.write_json(
        topics.MAVLINK_RAW,
        0,
        {"direction": "plant->ctrl", "ok": True, "msg": "HEARTBEAT", "len": len(hb), "data": hb},
    )
    rec.write_json(
        topics.MAVLINK_RAW,
        500,
        {
            "direction": "plant->ctrl",
            "ok": False,
            "msg": "",
            "error": "crc",
            "len": 5,
            "data": b"\xfd\x01\x02\x03\x04",
        },
    )
    rec.write_json(
        topics.MAVLINK_RAW,
        1000,
        {"direction": "ctrl->plant", "ok": True, "msg": "HEARTBEAT", "len": len(hb), "data": hb},
    )
    for i in range(50):
        rec.write_json(
            topics.CAN_RAW,
            i * 10_000,
            {
                "id": 0x120 + (i % 2),
                "dlc": 8,
                "data": bytes([i, 255 - i, 0, 1, 2, 3, 4, i % 7]),
                "direction": "plant->ctrl",
            },
        )
    rec.add_metadata("run", {"scenario": "synthetic", "t0_wall_ns": str(t0)})
    return rec.close()


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_can_export_reads_back_with_python_can(tmp_path: Path, suffix: str) -> None:
    src = _synthetic(tmp_path)
    out = tmp_path / f"bus{suffix}"
    res = hil("export", str(src), "--can", str(out))
    assert res.returncode == 0, res.stderr
    assert "can: 50 frames" in res.stdout
    msgs = list(can.LogReader(str(out)))
    assert len(msgs) == 50
    rows = read_json(src, topics.CAN_RAW)
    for m, (_, d) in zip(msgs, rows, strict=True):
        assert m.arbitration_id == d["id"] and m.dlc == 8 and not m.is_extended_id
        assert bytes(m.data) == base64.b64decode(d["data"])
    dt = [b.timestamp - a.timestamp for a, b in zip(msgs, msgs[1:], strict=False)]
    assert all(math.isclose(x, 0.01, abs_tol=1e-5) for x in dt)
    if suffix == ".blf":  # BLF keeps absolute stamps: t0 + sim time
        assert msgs[0].timestamp == pytest.approx(1_700_000_000.0, abs=1e-3)


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_tlog_leaves_out_bad_frames_unless_asked(tmp_path: Path) -> None:
    src = _synthetic(tmp_path)
    a, b = tmp_path / "a.tlog", tmp_path / "b.tlog"
    res = hil("export", str(src), "--tlog", str(a))
    assert res.returncode == 0 and "1 bad frames left out" in res.stdout
    assert hil("export", str(src), "--tlog", str(b), "--tlog-bad").returncode == 0
    assert b.stat().st_size == a.stat().st_size + 8 + 5


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_can_export_without_can_says_so(recs: Recordings, tmp_path: Path) -> None:
    out = tmp_path / "none.asc"
    res = hil("export", str(recs.hover), "--can", str(out))
    assert res.returncode == 2
    assert "no CAN in this recording" in res.stderr and topics.CAN_RAW in res.stderr
    assert not out.exists()


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_csv_one_file_per_json_topic(recs: Recordings, tmp_path: Path) -> None:
    res = hil("export", str(recs.hover), "--csv", str(tmp_path / "csv"))
    assert res.returncode == 0, res.stderr
    files = {p.name for p in (tmp_path / "csv").glob("*.csv")}
    assert {
        "sim__truth__state.csv",
        "bus__mavlink__raw.csv",
        "ctrl__internal.csv",
        "test__assertions.csv",
    } <= files
    with open(tmp_path / "csv/sim__truth__state.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    truth = read_json(recs.hover, topics.TRUTH_STATE)
    assert len(rows) == len(truth)
    for r, (t_us, d) in zip(rows[::250], truth[::250], strict=True):
        assert float(r["t_s"]) == pytest.approx(t_us / 1e6)
        assert [float(r[f"pos[{i}]"]) for i in range(3)] == pytest.approx(d["pos"])
        assert r["contact"] == str(d["contact"])


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_scene_and_layout_for_foxglove(recs: Recordings, tmp_path: Path) -> None:
    import yaml

    sc = yaml.safe_load((Path(__file__).parents[1] / "scenarios/dock_wall.yaml").read_text())
    [(t_s, static)] = read_proto(recs.dock, SCENE_STATIC, SceneUpdate)
    [(t_p, path)] = read_proto(recs.dock, SCENE_PATH, SceneUpdate)
    assert t_s == t_p == 0
    wall = next(e for e in static.entities if e.id == "wall")
    assert wall.frame_id == "world"
    [cube] = wall.cubes
    assert cube.pose.position.x == pytest.approx(sc["world"]["wall"]["x_m"] + 0.05)
    assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx((0.1, 6.0, 4.0))
    assert any(e.frame_id == "base_link" for e in static.entities)
    [line] = path.entities[0].lines
    pts = [(p.x, p.y, p.z) for p in line.points]
    ref = read_json(recs.dock, topics.REFERENCE)
    assert pts[0] == pytest.approx(tuple(ref[0][1]["pos"]))
    assert pts[-1] == pytest.approx(tuple(ref[-1][1]["pos"]), abs=1e-9)
    layout_file = tmp_path / "layout.json"
    assert hil("export", str(recs.dock), "--layout", str(layout_file)).returncode == 0
    layout = json.loads(layout_file.read_text())
    three_d = layout["configById"]["3D!hil"]
    assert {SCENE_STATIC, SCENE_PATH, topics.TRUTH_POSE} <= set(three_d["topics"])
    plotted = [
        p["value"] for k, v in layout["configById"].items() if k.startswith("Plot!") for p in v["paths"]
    ]
    assert "/sim/truth/state.pos[0]" in plotted and "/sim/truth/state.touch_n[0]" in plotted
    assert "/sim/truth/state.rpy_ned[1]" in plotted

    # every panel in the tree is configured, and every plotted topic exists in the recording
    def leaves(node: object) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])  # type: ignore[index]

    assert set(leaves(layout["layout"])) == set(layout["configById"])
    from hil.record import summary

    chans = set(summary(recs.dock).channels)
    assert {v.split(".")[0] for v in plotted} <= chans
