"""CAN link in closed loop: routing, two processes on udp_multicast, can.logger, faults, bus-off, bad input.

Every run is real: the harness and the controller node are separate processes on a python-can
udp_multicast bus (interface-local ff01:: group, a free port per run); recordings are read back from MCAP.
"""

from __future__ import annotations

import base64
import collections
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.logreader
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log

from hil.links.can import (
    DBC_PATH,
    DEFAULT_GROUP,
    LocalUdpMulticastBus,
    encode_tactile,
    free_udp_port,
    multicast_interface,
    open_bus,
)
from hil.record import read_json, read_proto
from hil.runner import Runner, StartInfo
from hil.scenario import ScenarioError, load_scenario, parse_scenario
from tests.conftest import SCENARIOS, hil, sigint_default, write_scenario

pytestmark = [
    pytest.mark.timeout(90),
    pytest.mark.skipif(
        multicast_interface() is None,
        reason="no up, MULTICAST, non-loopback interface with an ff00::/8 route for interface-local multicast",
    ),
]

PY = sys.executable


def _recording(out: Path, stem: str) -> Path:
    found = sorted(out.glob(f"{stem}-*.mcap"))
    assert found, list(out.iterdir())
    return found[-1]


def _logs(path: Path) -> list[str]:
    return [m.message for _, m in read_proto(path, "/log", Log)]


def _raw(path: Path) -> list[tuple[int, dict[str, Any]]]:
    return read_json(path, "/bus/can/raw")


def _decode(db: cantools.database.can.Database, fid: int, data: bytes) -> dict[str, Any]:
    values = db.decode_message(fid, data)
    assert isinstance(values, dict)
    return {str(k): v for k, v in values.items()}


def _node(extra: str = "") -> str:
    return f"{PY} -m controllers.node --controller baseline --mavlink {{mavlink_url}} --config {{config}} {extra}"


# ----------------------------------------------------------------------------------------------------
# scenario validation


def test_links_section_errors_are_one_clear_line() -> None:
    base = {"name": "x", "duration_s": 1, "mission": {"hover": {}}}
    with pytest.raises(ScenarioError, match=r"links\.route\.tactile: .*'mavlink' or 'can'"):
        parse_scenario({**base, "links": {"route": {"tactile": "canbus"}}})
    with pytest.raises(ScenarioError, match=r"links\.can.*ff01"):
        parse_scenario({**base, "links": {"can": {"channel": "ff02::1:aeb1"}}})
    with pytest.raises(ScenarioError, match=r"links\.can\.bitrate: unknown key \(expected one of: interface"):
        parse_scenario({**base, "links": {"can": {"bitrate": 500000}}})
    with pytest.raises(ScenarioError, match=r"faults\.0.*unknown fault type 'bus_of' for target 'can'"):
        parse_scenario(
            {**base, "faults": [{"target": "can", "type": "bus_of", "trigger": {"kind": "time", "t_s": 1}}]}
        )
    sc = parse_scenario({**base, "links": {"route": {"tactile": "can"}}})
    assert sc.links.can_channels() == ("tactile",) and sc.links.can.interface == "udp_multicast"


def test_virtual_bus_cannot_reach_the_controller_process(tmp_path: Path) -> None:
    sc = parse_scenario(
        {
            "name": "v",
            "duration_s": 1,
            "mission": {"hover": {}},
            "links": {"route": {"tactile": "can"}, "can": {"interface": "virtual"}},
        }
    )
    with pytest.raises(ScenarioError, match="virtual is an in-process bus"):
        Runner(sc, tmp_path).run()


# ----------------------------------------------------------------------------------------------------
# closed loop


def test_dock_wall_can_exits_0_and_the_controller_sees_contact_only_through_can(tmp_path: Path) -> None:
    r = hil("run", str(SCENARIOS / "dock_wall_can.yaml"), "--out", str(tmp_path), "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    rec = _recording(tmp_path, "dock_wall_can")
    raw = _raw(rec)
    names = collections.Counter(d["msg"] for _, d in raw if d["direction"] == "plant->ctrl")
    assert names["TACTILE_FRONT"] == names["TACTILE_BACK"] == 1600  # 100 Hz for 16 s
    assert names["HIL_TIME"] == 1600 and set(names) == {"HIL_TIME", "TACTILE_FRONT", "TACTILE_BACK"}
    # no tactile on MAVLink: the NAMED_VALUE_FLOAT tactile frames are gone
    assert not any(d["msg"] == "NAMED_VALUE_FLOAT" for _, d in read_json(rec, "/bus/mavlink/raw"))
    front = read_json(rec, "/bus/can/TACTILE_FRONT")
    assert front[0][1]["contact"] == 0 and front[-1][1]["contact"] == 1 and front[-1][1]["force_n"] > 0.2
    assert all(d["time_us"] == t for t, d in front)
    internal = read_json(rec, "/ctrl/internal")
    claims = [t for t, d in internal if d["mode_lon"] >= 0.5]
    first_touch = next(t for t, d in front if d["contact"])
    assert claims and claims[0] >= first_touch and claims[0] - first_touch <= 20_000
    assert max(d["tactile_age_s"] for t, d in internal if t > 100_000) <= 0.0100001


def test_hover_with_every_sensor_channel_on_can_passes(tmp_path: Path) -> None:
    sc = write_scenario(tmp_path / "hover_all_can.yaml", "hover_all_can.yaml", duration_s=4)
    r = hil("run", str(sc), "--out", str(tmp_path), "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    rec = _recording(tmp_path, "hover_all_can")
    names = collections.Counter(d["msg"] for _, d in _raw(rec))
    for m, n in {
        "ATTITUDE": 1000,
        "ANGULAR_RATE": 1000,
        "ACCEL": 1000,
        "MOCAP_POSITION": 400,
        "MOCAP_POSITION_Z": 400,
        "TACTILE_FRONT": 400,
    }.items():
        assert names[m] == n, names
    mav = collections.Counter(d["msg"] for _, d in read_json(rec, "/bus/mavlink/raw"))
    assert not {"ATTITUDE_QUATERNION", "HIGHRES_IMU", "ATT_POS_MOCAP", "NAMED_VALUE_FLOAT"} & set(mav)
    internal = read_json(rec, "/ctrl/internal")
    truth = dict(read_json(rec, "/sim/truth/state"))
    # the estimate fed only from CAN tracks the truth (NED z = -world z)
    errs = [abs(d["est_z"] + truth[t]["pos"][2]) for t, d in internal if t in truth and t > 500_000]
    assert errs and max(errs) < 0.01
    assert all(d["rejected_frames"] == 0 for _, d in internal)


def test_can_logger_process_records_the_harness_frames_decoded_with_the_dbc(tmp_path: Path) -> None:
    port = free_udp_port()
    sc = write_scenario(
        tmp_path / "hover_short.yaml",
        "hover.yaml",  # a 2 s dock would end before its path: the scenario model refuses it
        duration_s=2,
        checks=[],
        links={
            "route": {"tactile": "can", "mocap": "can"},
            "can": {"interface": "udp_multicast", "port": port},
        },
    )
    log_path = tmp_path / "run.log"
    logger = subprocess.Popen(
        [PY, "-u", "-m", "can.logger", "-i", "udp_multicast", "-c", DEFAULT_GROUP,
         "--bus-kwargs", f"port={port}", "-f", str(log_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, preexec_fn=sigint_default,
    )  # fmt: skip
    try:
        assert logger.stdout is not None
        banner = logger.stdout.readline()
        assert banner.startswith("Connected to UdpMulticastBus"), banner
        r = hil("run", str(sc), "--out", str(tmp_path), "-q")
        assert r.returncode == 0, r.stdout + r.stderr
        time.sleep(0.5)
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=20)
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.wait()
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    with log_path.open() as fh:
        logged = [(f.frame_id, bytes(f.data)) for f in cantools.logreader.Parser(fh)]
    rec = _recording(tmp_path, "hover")
    sent = [(d["id"], base64.b64decode(d["data"])) for _, d in _raw(rec) if d["direction"] == "plant->ctrl"]
    assert len(sent) == 200 * 3 + 200 * 2  # 2 s: HIL_TIME + 2 tactile at 100 Hz, 2 mocap frames at 100 Hz
    assert logged == sent  # every frame, in order, byte for byte
    times = [_decode(db, fid, data)["time_us"] for fid, data in logged if fid == 0xA0]
    assert times == [10_000 * i for i in range(200)]
    mocap_z = [_decode(db, fid, data) for fid, data in logged if fid == 0x111]
    truth = dict(read_json(rec, "/sim/truth/state"))
    assert len(mocap_z) == 200
    assert all(
        abs(v["z_m"] + truth[int(v["time_us"])]["pos"][2]) < 0.003 for v in mocap_z
    )  # NED z = -world z


# ----------------------------------------------------------------------------------------------------
# bus-off during docking: the controller must not claim contact it cannot see


def test_bus_off_while_docked_passes_with_the_stale_rule_and_fails_a_controller_that_holds_contact(
    tmp_path: Path,
) -> None:
    sc = load_scenario(SCENARIOS / "dock_wall_can_busoff.yaml")
    assert (sc.faults[0].target, sc.faults[0].type) == ("can", "bus_off")
    path = write_scenario(tmp_path / "busoff.yaml", "dock_wall_can_busoff.yaml", duration_s=10.5, checks=[
        {"type": "no_stale_contact_claim", "max_age_s": 0.05},
        {"type": "contact_established", "before_s": 9},
        {"type": "deadline_misses", "max": 0},
    ])  # fmt: skip
    cmd = [PY, "-m", "hil.cli", "run", str(path), "-q", "--out"]
    runs = {  # both at once: separate processes, separate free ports
        "good": subprocess.Popen([*cmd, str(tmp_path / "good")], stdout=subprocess.PIPE, text=True),
        "bad": subprocess.Popen(
            [*cmd, str(tmp_path / "bad"), "--controller", _node("--tactile-timeout-s inf")],
            stdout=subprocess.PIPE,
            text=True,
        ),
    }
    out = {k: p.communicate(timeout=80)[0] for k, p in runs.items()}
    assert runs["good"].returncode == 0, out["good"]
    assert runs["bad"].returncode == 1, out["bad"]
    assert "check no_stale_contact_claim failed" in out["bad"]
    for which, stale_claims in (("good", 0), ("bad", 22)):
        rec = _recording(tmp_path / which, "dock_wall_can_busoff")
        raw_t = [t for t, d in _raw(rec) if d["direction"] == "plant->ctrl"]
        assert not [t for t in raw_t if 9_000_000 <= t < 9_500_000]  # nothing at all on the bus
        assert [t for t in raw_t if t >= 9_500_000][0] == 9_500_000
        results = {d["name"]: d for _, d in read_json(rec, "/test/assertions")}
        assert results["no_stale_contact_claim"]["measured"] == stale_claims
        internal = read_json(rec, "/ctrl/internal")
        in_outage = [d for t, d in internal if 9_060_000 <= t < 9_500_000]
        assert len(in_outage) == 22
        if which == "good":
            assert all(d["mode_lon"] == 0.0 for d in in_outage)  # contact unknown = not contact
            assert all(d["mode_lon"] == 1.0 for t, d in internal if 9_520_000 <= t < 10_000_000)
        else:
            assert all(d["mode_lon"] == 1.0 for d in in_outage)
        assert any("fault tactile_bus_off started: can bus_off" in m for m in _logs(rec))


# ----------------------------------------------------------------------------------------------------
# CAN faults


def test_drop_stuck_error_frames_and_babble(tmp_path: Path) -> None:
    faults = [
        {"name": "drop", "target": "can", "type": "drop", "params": {"messages": ["TACTILE_BACK"], "rate": 0.5},
         "trigger": {"kind": "time", "t_s": 0.5}, "end": {"kind": "duration", "s": 1.0}},
        {"name": "stuck", "target": "can", "type": "stuck", "params": {"messages": ["ATTITUDE"]},
         "trigger": {"kind": "time", "t_s": 1.6}, "end": {"kind": "duration", "s": 0.2}},
        {"name": "errors", "target": "can", "type": "error_frames", "params": {"rate_hz": 100},
         "trigger": {"kind": "time", "t_s": 2.0}, "end": {"kind": "duration", "s": 0.5}},
        {"name": "babble", "target": "can", "type": "babble",
         "params": {"message": "TACTILE_FRONT", "contact": True, "force_n": 5.0},
         "trigger": {"kind": "time", "t_s": 2.5}, "end": {"kind": "duration", "s": 1.0}},
    ]  # fmt: skip
    sc = write_scenario(
        tmp_path / "faults.yaml",
        "hover_all_can.yaml",
        duration_s=4,
        checks=[{"type": "max_tilt", "bound_deg": 5}, {"type": "no_stale_contact_claim"}],
        links={"route": {"attitude": "can", "imu": "can", "mocap": "can", "tactile": "can"},
               "can": {"interface": "udp_multicast"}},
        faults=faults,
    )  # fmt: skip
    r = hil("run", str(sc), "--out", str(tmp_path), "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    rec = _recording(tmp_path, "hover_all_can")
    raw = _raw(rec)
    tx = [(t, d) for t, d in raw if d["direction"] == "plant->ctrl"]
    back = [t for t, d in tx if d["msg"] == "TACTILE_BACK" and 500_000 <= t < 1_500_000]
    assert 25 <= len(back) <= 75  # ~50 of 100 dropped (seeded)
    att = {d["data"] for t, d in tx if d["msg"] == "ATTITUDE" and 1_600_000 <= t < 1_800_000}
    assert len(att) == 1  # frozen bytes
    assert len([1 for t, d in tx if d["msg"] == "ATTITUDE" and 1_600_000 <= t < 1_800_000]) == 50
    errs = [t for t, d in raw if d["direction"] == "fault->bus" and d["is_error_frame"]]
    assert len(errs) == 50 and min(errs) == 2_000_000
    babble = [d for t, d in raw if d["direction"] == "fault->bus" and d["msg"] == "TACTILE_FRONT"]
    assert len(babble) == 100
    # the babbler claims 5 N of contact in free air; the node's guard sees two sources on one ID
    internal = read_json(rec, "/ctrl/internal")
    assert all(d["mode_lon"] == 0.0 for _, d in internal)
    node_log = rec.with_suffix(".controller.log").read_text()
    assert "tactile front: frame at" in node_log
    assert "'error_frames': 50" in node_log.split("CAN counters at exit:")[1]
    logs = _logs(rec)
    assert any("fault babble started: can babble" in m for m in logs)
    assert any("fault drop ended" in m and "frames_suppressed=" in m for m in logs)
    state = {(d["fault"], d["event"]): d for _, d in read_json(rec, "/fault/state")}
    for name, key in (("drop", "frames_suppressed"), ("stuck", "frames_altered"),
                      ("errors", "error_frames_sent"), ("babble", "frames_babbled")):  # fmt: skip
        assert state[(name, "start")]["started_s"] is not None
        assert state[(name, "end")]["counters"][key] > 0 and state[(name, "end")]["took_effect"]


# ----------------------------------------------------------------------------------------------------
# bad input


def test_wrong_dlc_unknown_id_and_garbage_are_counted_and_skipped_by_harness_and_node(tmp_path: Path) -> None:
    port = free_udp_port()
    sc = parse_scenario(
        {
            "name": "bad_input",
            "seed": 1,
            "duration_s": 2,
            "mission": {"hover": {}},
            "links": {"route": {"tactile": "can", "mocap": "can"}, "can": {"port": port}},
            "checks": [{"type": "max_tilt", "bound_deg": 5}],
        }
    )
    intruder = open_bus("udp_multicast", DEFAULT_GROUP, port=port)
    assert isinstance(intruder, LocalUdpMulticastBus)
    good = encode_tactile("front", True, 1.0, 0)

    def inject(_info: StartInfo) -> None:
        intruder.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))  # unknown id
        intruder.send(can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data)[:3], dlc=3,
                                  is_extended_id=False))  # fmt: skip
        intruder.send(can.Message(arbitration_id=0x1ABCDE, data=bytes(8), is_extended_id=True))
        intruder._multicast._socket.sendto(b"\xc1not msgpack", intruder._multicast._send_destination)

    try:
        result = Runner(sc, tmp_path, on_start=inject).run()
    finally:
        intruder.shutdown()
    assert result.verdict.passed, result.verdict.reason
    rec = result.recording
    rx = [d for _, d in _raw(rec) if d["direction"] == "bus->plant"]
    assert sorted(d["error"] for d in rx) == ["bad_dlc", "unknown_id", "unknown_id"]
    assert all(not d["ok"] for d in rx)
    logs = _logs(rec)
    assert any("frame id 0x7f0 dlc 8 rejected (unknown_id)" in m for m in logs)
    assert any("dlc 3 rejected (bad_dlc)" in m for m in logs)
    assert any("undecodable datagram" in m for m in logs)
    counters = next(m for m in logs if m.startswith("can counters:"))
    assert "'unknown_id': 2" in counters and "'bad_dlc': 1" in counters and "'rx_errors': 1" in counters
    internal = read_json(rec, "/ctrl/internal")
    assert internal[-1][1]["rejected_frames"] == 4  # node: 2 unknown ids + 1 wrong DLC + 1 garbage datagram
    assert all(d["mode_lon"] == 0.0 for _, d in internal)  # the 3-byte "contact" frame was not believed
