"""The ground-station endpoint: MAVSDK's Failure plugin injects SENSOR_VIO OFF into a running harness and
the mocap frames stop at that sim time and resume on FAILURE_TYPE OK; unknown units are UNSUPPORTED;
parameters and telemetry are served (real-time mode, raw pymavlink on a real socket)."""

from __future__ import annotations

import os
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.record import read_json
from tests._faultruns import fault_events, mavlink_times
from tests.conftest import REPO, write_scenario

pytestmark = pytest.mark.timeout(90)


def _start(tmp_path: Path, **overrides: Any) -> tuple[subprocess.Popen[str], int]:
    path = write_scenario(
        tmp_path / "gcs.yaml", name="gcs", checks=[{"type": "max_tilt", "bound_deg": 10}], **overrides
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil.cli",
            "run",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "-q",
            "--gcs-port",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=REPO,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert proc.stdout is not None
    seen = []
    for line in proc.stdout:  # the CLI announces the endpoint once the controller is up
        seen.append(line)
        m = re.search(r"ground station: udp 127\.0\.0\.1:(\d+)", line)
        if m:
            return proc, int(m.group(1))
    raise AssertionError("no ground-station line: " + "".join(seen))


def _finish(proc: subprocess.Popen[str], tmp_path: Path) -> tuple[str, Path]:
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    (rec,) = sorted((tmp_path / "out").glob("*.mcap"))
    return out, rec


def test_mavsdk_injects_vio_off_then_ok(tmp_path: Path) -> None:
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.failure import Failure, FailureError, FailureResult, FailureType, FailureUnit

    proc, port = _start(tmp_path, duration_s=5, gcs={"wait_s": 20, "max_rtf": 1.0})
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    drone = Mavsdk(cfg)
    try:
        assert drone.add_any_connection(f"udpout://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        system = drone.first_autopilot(10.0)
        assert system is not None
        failure = Failure(system)
        with pytest.raises(FailureError) as exc:
            failure.inject(FailureUnit.SENSOR_BARO, FailureType.OFF, 0)  # no barometer here
        assert exc.value.result == FailureResult.UNSUPPORTED
        assert failure.inject(FailureUnit.SENSOR_VIO, FailureType.OFF, 0) == FailureResult.SUCCESS
        time.sleep(1.0)
        assert failure.inject(FailureUnit.SENSOR_VIO, FailureType.OK, 0) == FailureResult.SUCCESS
    finally:
        drone.destroy()
        cfg.destroy()
    _, rec = _finish(proc, tmp_path)
    ev = [d for d in fault_events(rec) if d["target"] == "mocap"]
    start = next(d for d in ev if d["event"] == "start")
    end = next(d for d in ev if d["event"] == "end")
    t1, t2 = start["t_s"], end["t_s"]
    assert start["trigger"] == "MAV_CMD_INJECT_FAILURE" and end["end_reason"] == "FAILURE_TYPE_OK"
    # ~1 s of wall time apart, but how much sim time that is depends on the machine's load: at least
    # two mocap periods, so that the suppression counted below is not empty
    assert t2 - t1 >= 0.02
    moc = mavlink_times(rec, "ATT_POS_MOCAP")
    assert not [t for t in moc if t1 <= t < t2]
    assert max(t for t in moc if t < t1) == pytest.approx(t1 - 0.01, abs=0.0105)
    assert min(t for t in moc if t >= t2) == pytest.approx(t2, abs=0.0105)
    assert end["counters"]["frames_suppressed"] == len(
        [1 for k in range(int(t1 * 100), int(t2 * 100) + 1) if t1 <= k / 100 < t2]
    )
    acks = [d for _, d in read_json(rec, "/bus/mavlink/COMMAND_ACK") if d["direction"] == "plant->gcs"]
    injects = [a["result"] for a in acks if a["command"] == mavlink2.MAV_CMD_INJECT_FAILURE]
    assert mavlink2.MAV_RESULT_UNSUPPORTED in injects and injects.count(mavlink2.MAV_RESULT_ACCEPTED) >= 2
    dirs = {d["direction"] for _, d in read_json(rec, "/bus/mavlink/raw")}
    assert {"gcs->plant", "plant->gcs", "plant->ctrl", "ctrl->plant"} <= dirs


def _recv(sock: socket.socket, mav: mavlink2.MAVLink, want: str, timeout: float = 5.0) -> list[Any]:
    """Messages of type ``want`` until the first one arrives (or timeout)."""
    limit = time.monotonic() + timeout
    got: list[Any] = []
    while time.monotonic() < limit and not got:
        sock.settimeout(max(0.01, limit - time.monotonic()))
        try:
            data = sock.recv(65535)
        except TimeoutError:
            break
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == want:
                got.append(m)
    return got


def test_raw_gcs_in_realtime_unknown_unit_params_telemetry(tmp_path: Path) -> None:
    proc, port = _start(tmp_path, duration_s=3, clock={"mode": "realtime"})
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.connect(("127.0.0.1", port))
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        sock.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
        assert _recv(sock, mav, "HEARTBEAT")
        assert _recv(sock, mav, "LOCAL_POSITION_NED") and _recv(sock, mav, "ATTITUDE")
        cmd = mavlink2.MAVLink_command_long_message(
            1, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, 77, 1, 0, 0, 0, 0, 0
        )
        sock.send(cmd.pack(mav))
        (ack,) = _recv(sock, mav, "COMMAND_ACK")
        assert (ack.command, ack.result) == (mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.MAV_RESULT_UNSUPPORTED)
        assert (ack.target_system, ack.target_component) == (255, 190)
        other = mavlink2.MAVLink_command_long_message(
            1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        sock.send(other.pack(mav))
        (ack,) = _recv(sock, mav, "COMMAND_ACK")
        assert ack.result == mavlink2.MAV_RESULT_UNSUPPORTED  # answered, never ignored
        sock.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"SYS_FAILURE_EN", -1).pack(mav))
        (pv,) = _recv(sock, mav, "PARAM_VALUE")
        assert pv.param_id == "SYS_FAILURE_EN" and pv.param_type == mavlink2.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1
        sock.send(mavlink2.MAVLink_param_request_list_message(1, 1).pack(mav))
        (pv,) = _recv(sock, mav, "PARAM_VALUE")
        assert (pv.param_count, pv.param_index) == (1, 0)
    finally:
        sock.close()
    out, rec = _finish(proc, tmp_path)
    acks = [d for _, d in read_json(rec, "/bus/mavlink/COMMAND_ACK")]
    assert [a["result"] for a in acks] == [mavlink2.MAV_RESULT_UNSUPPORTED] * 2
