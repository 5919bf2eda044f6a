"""Ground-station endpoint (#18 items 7 and 16, #19): hostile COMMAND_LONG fields are DENIED, never a crash;
MAVSDK's own telemetry streams receive what PX4 would send; the endpoint answers during controller start-up."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.record import read_json
from tests.conftest import REPO, write_scenario
from tests.test_faults_gcs import _finish, _recv, _start

pytestmark = pytest.mark.timeout(120)


def _gcs_socket(port: int) -> tuple[socket.socket, mavlink2.MAVLink]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.connect(("127.0.0.1", port))
    return sock, mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)


def _inject(sock: socket.socket, mav: mavlink2.MAVLink, p1: float, p2: float, p3: float) -> int:
    cmd = mavlink2.MAVLink_command_long_message(
        1, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, p1, p2, p3, 0, 0, 0, 0
    )
    sock.send(cmd.pack(mav))
    (ack,) = _recv(sock, mav, "COMMAND_ACK")
    assert ack.command == mavlink2.MAV_CMD_INJECT_FAILURE
    return int(ack.result)


def test_non_finite_and_out_of_range_inject_params_are_denied(tmp_path: Path) -> None:
    proc, port = _start(tmp_path, duration_s=2, gcs={"wait_s": 20})
    sock, mav = _gcs_socket(port)
    try:
        sock.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
        assert _recv(sock, mav, "HEARTBEAT")
        assert _inject(sock, mav, 105, math.nan, 0) == mavlink2.MAV_RESULT_DENIED  # the probe
        for params in ((math.inf, 0, 0), (105, 0, -math.inf), (1e30, 0, 0), (105, 0, -1), (105, 0.5, 0)):
            assert _inject(sock, mav, *params) == mavlink2.MAV_RESULT_DENIED, params
        assert _inject(sock, mav, 77, 1, 0) == mavlink2.MAV_RESULT_UNSUPPORTED  # well-formed, unknown unit
    finally:
        sock.close()
    _, rec = _finish(proc, tmp_path)  # exit 0: the run went on and ended with a verdict
    assert read_json(rec, "/test/verdict")[-1][1]["passed"] is True
    acks = [d["result"] for _, d in read_json(rec, "/bus/mavlink/COMMAND_ACK")]
    assert acks.count(mavlink2.MAV_RESULT_DENIED) == 6


def test_mavsdk_telemetry_streams_receive_attitude_quaternion_position_imu(tmp_path: Path) -> None:
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    proc, port = _start(tmp_path, duration_s=6, gcs={"wait_s": 20, "max_rtf": 1.0})
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    drone = Mavsdk(cfg)
    got: dict[str, list[Any]] = {"quaternion": [], "pos_vel": [], "imu": []}
    lock = threading.Lock()

    def keep(key: str) -> Any:
        def cb(value: Any, _ud: Any) -> None:
            with lock:
                got[key].append(value)

        return cb

    try:
        assert drone.add_any_connection(f"udpout://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        system = drone.first_autopilot(10.0)
        assert system is not None
        tel = Telemetry(system)
        tel.subscribe_attitude_quaternion(keep("quaternion"))
        tel.subscribe_position_velocity_ned(keep("pos_vel"))
        tel.subscribe_imu(keep("imu"))
        limit = time.monotonic() + 15
        while time.monotonic() < limit:
            with lock:
                if all(len(v) >= 3 for v in got.values()):
                    break
            time.sleep(0.1)
        with lock:
            counts = {k: len(v) for k, v in got.items()}
            assert all(n >= 3 for n in counts.values()), counts  # every MAVSDK stream received
            q, pv, imu = got["quaternion"][-1], got["pos_vel"][-1], got["imu"][-1]
        tel.destroy()
    finally:
        drone.destroy()
        cfg.destroy()
    assert math.hypot(q.w, q.x, q.y, q.z) == pytest.approx(1.0, abs=1e-4) and abs(q.w) > 0.99  # ~level
    # hover at world (0.5, 0, 1.0): NED north 0.5, down -1.0
    assert pv.position.north_m == pytest.approx(0.5, abs=0.1) and pv.position.down_m == pytest.approx(
        -1.0, abs=0.1
    )
    assert imu.acceleration_frd.down_m_s2 == pytest.approx(-9.81, abs=1.0)  # specific force in hover
    _, rec = _finish(proc, tmp_path)
    sent = {d["msg"] for _, d in read_json(rec, "/bus/mavlink/raw") if d["direction"] == "plant->gcs"}
    assert {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU", "SYS_STATUS", "ATTITUDE"} <= sent
    (status,) = {
        (d["onboard_control_sensors_health"], d["voltage_battery"])
        for _, d in read_json(rec, "/bus/mavlink/SYS_STATUS")
    }
    assert status[0] & mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO and status[1] == 65535


def test_endpoint_answers_while_the_controller_starts(tmp_path: Path) -> None:
    """A controller still starting (no HEARTBEAT yet): the GCS port answers HEARTBEAT and PARAM_REQUEST_READ."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    slow = tmp_path / "slow.py"
    slow.write_text("import time\ntime.sleep(60)\n")  # never announces itself
    sc = write_scenario(tmp_path / "s.yaml", duration_s=2, clock={"startup_timeout_s": 15})
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", str(sc), "--out", str(tmp_path / "out"), "-q",
         "--gcs-port", str(port), "--gcs-wait", "10", "--controller", f"{sys.executable} {slow}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
    )  # fmt: skip
    sock, mav = _gcs_socket(port)
    try:
        got: list[Any] = []
        limit = time.monotonic() + 12
        while time.monotonic() < limit and not got:  # keep saying hello until the harness has bound
            try:
                sock.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
                sock.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"SYS_FAILURE_EN", -1).pack(mav))
                got = _recv(sock, mav, "PARAM_VALUE", timeout=0.5)
            except ConnectionRefusedError:  # not bound yet
                time.sleep(0.2)
        assert got and got[0].param_id == "SYS_FAILURE_EN"
        assert proc.poll() is None  # still in start-up: the controller has not said a word
    finally:
        sock.close()
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "no HEARTBEAT within 15 s" in out, out


def test_hil_inject_does_not_import_the_harness() -> None:
    """`hil inject` spent seconds importing the scenario models before sending its command (#18 item 16)."""
    code = "import sys, hil.cli, hil.inject; print(sorted(m for m in sys.modules if m in ('hil.scenario', 'hil.gcs', 'mujoco')))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
