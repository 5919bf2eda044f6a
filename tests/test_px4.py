"""The px4-offboard profile: PX4's rules on the emulated autopilot, and real MAVSDK apps docking through it.

The first tests drive ``hil.px4.Px4Autopilot`` with real MAVLink frames (packed and parsed by pymavlink)
and sim time; the rest run ``hil run`` with the examples of examples/mavsdk_offboard (the real ``mavsdk``
package, real UDP, real MuJoCo) in real time and read the recordings back.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from hil.px4 import Px4Autopilot
from hil.px4.telemetry import DEFAULT_RATES_HZ
from hil.record import load
from tests.conftest import SCENARIOS, hil

pytest.importorskip("mavsdk", reason="the examples need the real mavsdk package")

ATTITUDE_APP = f"{sys.executable} examples/mavsdk_offboard/attitude_dock.py --connect {{mavlink_url}} --config {{config}}"
POSITION_APP = f"{sys.executable} examples/mavsdk_offboard/position_dock.py --connect {{mavlink_url}} --config {{config}}"
_APP = mavlink2.MAVLink(None, srcSystem=1, srcComponent=mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER)
_RX = mavlink2.MAVLink(None)


def _wire(msg: Any) -> Any:
    """``msg`` as the autopilot receives it: packed by the app's encoder, parsed from the bytes."""
    return _RX.parse_buffer(msg.pack(_APP))[0]


def _autopilot() -> Px4Autopilot:
    ap = Px4Autopilot(np.array([0.5, 0.0, -1.0]), 0.0, 0.01, 0.0005, 0.2857)
    for t in range(0, 50_000, 10_000):  # mocap at 100 Hz: the estimator has a position
        ap.step(t)
        ap.sensor("mocap", t, {"pos": np.array([0.5, 0.0, -1.0]), "q": np.array([1.0, 0, 0, 0])})
    return ap


def _command(ap: Px4Autopilot, command: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    msg = mavlink2.MAVLink_command_long_message(1, 1, command, 0, *p)
    acks = [m for m in ap.receive(_wire(msg)) if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    return acks[0]


def _attitude_setpoint(ap: Px4Autopilot) -> None:
    msg = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.2857)
    ap.receive(_wire(msg))


def _stream(ap: Px4Autopilot, t0: int, t1: int, period_us: int = 50_000) -> int:
    """Setpoints at 20 Hz (MAVSDK's rate) from t0 to t1 (sim us); returns the time of the last one."""
    t = t0
    last = t0
    while t <= t1:
        ap.step(t)
        if (t - t0) % period_us == 0:
            _attitude_setpoint(ap)
            last = t
        t += 1000
    return last


def test_offboard_before_any_setpoint_is_refused_with_px4s_result_code() -> None:
    ap = _autopilot()
    assert _command(ap, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink2.MAV_RESULT_ACCEPTED
    ack = _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6)
    assert ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED  # PX4 Commander: mode change denied
    assert ap.nav == "HOLD"
    # half a second of stream is not yet PX4's "> 2 Hz for over a second"
    _stream(ap, 100_000, 600_000)
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    _stream(ap, 601_000, 1_200_000)
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink2.MAV_RESULT_ACCEPTED
    hb = ap.heartbeat()
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and hb.custom_mode == 6 << 16
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize(("action", "fallback"), [(0, "LAND"), (1, "HOLD"), (2, "RTL")])
def test_setpoint_stream_that_stops_engages_the_failsafe_after_com_of_loss_t(
    action: int, fallback: str
) -> None:
    ap = _autopilot()
    set_action = mavlink2.MAVLink_param_set_message(
        1, 1, b"COM_OBL_ACT", float(np.int32(action).view(np.float32)), mavlink2.MAV_PARAM_TYPE_INT32
    )
    (value,) = ap.receive(_wire(set_action))
    assert value.get_type() == "PARAM_VALUE" and value.param_id == "COM_OBL_ACT"
    _command(ap, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _stream(ap, 100_000, 1_300_000)
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink2.MAV_RESULT_ACCEPTED
    last = _stream(ap, 1_301_000, 3_000_000)
    t = 3_001_000
    while ap.failsafe_at_us is None and t < 6_000_000:
        ap.step(t)
        t += 1000
    assert ap.failsafe_at_us is not None
    timeout_us = ap.params["COM_OF_LOSS_T"] * 1e6
    assert timeout_us < ap.failsafe_at_us - last <= timeout_us + 1000  # the first step past the timeout
    assert ap.nav == fallback
    assert ap.stream_gaps == 1  # the stream's stop is one deadline miss of the real-time app
    kinds = [k for k, _, _ in ap.events]
    assert "failsafe" in kinds


def test_parameters_read_as_mavsdk_reads_them() -> None:
    ap = _autopilot()
    read = mavlink2.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1)
    (v,) = ap.receive(_wire(read))
    assert v.param_id == "COM_OF_LOSS_T" and v.param_value == pytest.approx(1.0)
    listing = ap.receive(_wire(mavlink2.MAVLink_param_request_list_message(1, 1)))
    names = {m.param_id for m in listing}
    assert {"COM_OF_LOSS_T", "COM_OBL_ACT", "MPC_THR_HOVER", "EKF2_NOAID_TOUT"} <= names
    assert all(m.param_count == len(listing) for m in listing)


def test_mocap_loss_dead_reckons_then_flags_then_invalidates_local_position() -> None:
    ap = _autopilot()
    flags: dict[str, Any] = {}
    t = 50_000
    while t <= 6_000_000:  # no mocap after 50 ms; IMU and attitude keep coming
        ap.sensor("attitude", t, {"q": np.array([1.0, 0, 0, 0]), "rates": np.zeros(3)})
        ap.sensor("imu", t, {"acc": np.array([0.0, 0.0, -9.81]), "gyro": np.zeros(3)})
        sent = {m.get_type(): m for m in ap.step(t)}
        for name in ("ODOMETRY", "LOCAL_POSITION_NED", "SYS_STATUS"):
            if name in sent:
                flags.setdefault(name, []).append((t, sent[name]))
        t += 4000
    odo = flags["ODOMETRY"]
    assert all(m.quality == 0 for t, m in odo)  # dead reckoning from the first missed sample
    vision = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    health = [(t, bool(m.onboard_control_sensors_health & vision)) for t, m in flags["SYS_STATUS"]]
    assert all(ok == (t <= 40_000 + 200_000) for t, ok in health)  # vision timeout 0.2 s
    last_lpos = flags["LOCAL_POSITION_NED"][-1][0]
    assert 40_000 + 4_900_000 < last_lpos <= 40_000 + 5_000_000  # EKF2_NOAID_TOUT: position invalid


# -- real MAVSDK apps through the profile ----------------------------------------------------------------
_RUNS: dict[str, tuple[Path, Any]] = {}


def _run(tmp: Path, key: str, scenario: Path, controller: str, *extra: str) -> tuple[Path, Any]:
    if key not in _RUNS:
        out = tmp / key
        res = hil(
            "run", str(scenario), "--out", str(out), "--controller", controller, "-q", *extra, timeout=400
        )
        assert res.returncode in (0, 1), res.stdout + res.stderr
        (rec,) = sorted(out.glob("*.mcap"))
        _RUNS[key] = (rec, res)
    return _RUNS[key]


def _from_ctrl(run: Any, name: str) -> list[tuple[float, dict[str, Any]]]:
    return [(t / 1e6, d) for t, d in run.rows(f"/bus/mavlink/{name}") if d["direction"] == "ctrl->plant"]


def _to_ctrl(run: Any, name: str) -> list[tuple[float, dict[str, Any]]]:
    return [(t / 1e6, d) for t, d in run.rows(f"/bus/mavlink/{name}") if d["direction"] == "plant->ctrl"]


@pytest.fixture(scope="module")
def attitude_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    return _run(
        tmp_path_factory.mktemp("px4"), "attitude", SCENARIOS / "dock_wall_offboard.yaml", ATTITUDE_APP
    )


@pytest.mark.timeout(420)
def test_dock_wall_offboard_passes_and_shows_arm_offboard_stream_and_docking(
    attitude_run: tuple[Path, Any],
) -> None:
    rec, res = attitude_run
    assert res.returncode == 0, res.stdout
    run = load(rec)
    checks = {c["name"]: c for c in run.checks()}
    for name in ("contact_established", "no_rebound", "docked_for", "deadline_misses"):
        assert checks[name]["passed"], checks[name]
    acks = _to_ctrl(run, "COMMAND_ACK")
    arm = [t for t, d in acks if d["command"] == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and d["result"] == 0]
    modes = [(t, d["result"]) for t, d in acks if d["command"] == mavlink2.MAV_CMD_DO_SET_MODE]
    assert arm, "no accepted arm command"
    accepted = [t for t, r in modes if r == mavlink2.MAV_RESULT_ACCEPTED]
    assert accepted and accepted[0] >= arm[0]
    # The example asks before its stream has run a second, PX4 refuses, the example streams on and asks again.
    assert modes[0][1] == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    rows = [(t / 1e6, d) for t, d in run.rows("/sim/mode") if "px4_mode" in d]
    assert any(d["px4_mode"] == "OFFBOARD" and d["armed"] for _, d in rows)
    sp = [t for t, _ in _from_ctrl(run, "SET_ATTITUDE_TARGET") if t >= accepted[0]]
    span = run.end_s - accepted[0]
    assert len(sp) / span > 20.0  # the stream: MAVSDK's 20 Hz plus the app's own sends
    assert max(np.diff(sp)) < 0.5  # never below PX4's 2 Hz
    hb = _to_ctrl(run, "HEARTBEAT")
    assert all(d["autopilot"] == mavlink2.MAV_AUTOPILOT_PX4 for _, d in hb)
    asked = [
        t for t, d in _from_ctrl(run, "COMMAND_LONG") if d["command"] == mavlink2.MAV_CMD_REQUEST_MESSAGE
    ]
    (version,) = [d for _, d in _to_ctrl(run, "AUTOPILOT_VERSION")]  # MAVSDK asks once at connect
    assert asked and version["flight_sw_version"] >> 16 == (1 << 8 | 13)
    assert any(d["custom_mode"] == 6 << 16 and d["base_mode"] & 128 for _, d in hb)


@pytest.mark.timeout(420)
def test_every_mavsdk_telemetry_stream_the_examples_use_delivers_at_its_rate(
    attitude_run: tuple[Path, Any],
) -> None:
    rec, _ = attitude_run
    run = load(rec)
    rates = dict(DEFAULT_RATES_HZ)
    for _, d in _from_ctrl(run, "COMMAND_LONG"):  # what MAVSDK asked for (it sets EXTENDED_SYS_STATE to 1 Hz)
        if d["command"] == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and (d["param2"] or 0) > 0:
            name = mavlink2.mavlink_map[int(d["param1"])].msgname
            rates[name] = 1e6 / d["param2"]
    log = rec.with_suffix(".controller.log").read_text()
    last = [json.loads(m) for m in re.findall(r"telemetry (\{.*\})", log)][-1]
    span, counts = last["span_s"], last["counts"]
    assert span > 10.0
    assert rates["EXTENDED_SYS_STATE"] == 1.0 and run.has("/bus/mavlink/EXTENDED_SYS_STATE")
    expected = {  # MAVSDK callback -> its MAVLink stream: PX4's onboard-mode rate or the one MAVSDK set (Hz)
        "position_velocity_ned": rates["LOCAL_POSITION_NED"],
        "odometry": rates["ODOMETRY"],
        "attitude_euler": rates["ATTITUDE"],
        "attitude_quaternion": rates["ATTITUDE_QUATERNION"],
        "imu": rates["HIGHRES_IMU"],
        "named_value_float": 2 * rates["NAMED_VALUE_FLOAT"],  # TAC_FRONT and TAC_BACK
        "landed_state": rates["EXTENDED_SYS_STATE"],
        "health": rates["HEARTBEAT"],  # MAVSDK publishes health, armed and flight mode per HEARTBEAT
        "armed": rates["HEARTBEAT"],
        "flight_mode": rates["HEARTBEAT"],
    }
    for name, hz in expected.items():
        got = counts.get(name, 0) / span
        assert 0.9 * hz <= got <= 1.1 * hz + 0.1, (name, got, hz)


@pytest.mark.timeout(420)
def test_mocap_blackout_app_sees_dead_reckoned_position_from_start_to_contact(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    rec, res = _run(
        tmp_path_factory.mktemp("px4"), "loss", SCENARIOS / "dock_position_loss_offboard.yaml", ATTITUDE_APP
    )
    run = load(rec)
    (w,) = [w for w in run.fault_windows() if w.name == "mocap_blackout"]
    assert w.end_s is not None
    truth = run.truth()
    first_contact = float(truth["t"][np.flatnonzero(truth["contact"])[0]])
    assert abs(w.end_s - first_contact) <= 0.02  # the blackout ends at contact
    odo = _to_ctrl(run, "ODOMETRY")
    mocap_period = 0.01
    inside = [d["quality"] for t, d in odo if w.start_s + 1.5 * mocap_period < t < w.end_s]
    outside = [d["quality"] for t, d in odo if t < w.start_s or t > w.end_s + mocap_period]
    assert inside and all(q == 0 for q in inside)  # dead-reckoned, said so, for the whole blackout
    assert outside and all(q == 100 for q in outside)  # fused before and after
    lpos = [t for t, _ in _to_ctrl(run, "LOCAL_POSITION_NED") if w.start_s < t < w.end_s]
    assert len(lpos) / (w.end_s - w.start_s) > 20  # position keeps coming: dead reckoning, not silence
    est = _to_ctrl(run, "ESTIMATOR_STATUS")
    rel = mavlink2.ESTIMATOR_POS_HORIZ_REL
    assert all(not d["flags"] & rel for t, d in est if w.start_s + 0.2 < t < w.end_s)
    # The verdict is reported with its checks, pass or fail: the app's behaviour under the fault.
    assert res.returncode in (0, 1)
    names = {c["name"] for c in run.checks()}
    assert {"fault_took_effect", "docked_within", "no_rebound", "contact_speed"} <= names
    assert "docked_within" in res.stdout


@pytest.mark.timeout(420)
def test_app_that_stops_streaming_gets_the_failsafe_after_the_timeout(tmp_path: Path) -> None:
    data = yaml.safe_load((SCENARIOS / "dock_wall_offboard.yaml").read_text())
    data.update(name="offboard_loss", duration_s=8, checks=[], mission={"hover": {}})
    sc = tmp_path / "offboard_loss.yaml"
    sc.write_text(yaml.safe_dump(data))
    rec, _ = _run(tmp_path, "stop", sc, ATTITUDE_APP + " --stop-after 2")
    run = load(rec)
    fs = [(t / 1e6, d) for t, d in run.rows("/fault/state") if d.get("fault") == "px4_offboard_loss"]
    assert len(fs) == 1
    t_fs, d = fs[0]
    last_sp = _from_ctrl(run, "SET_ATTITUDE_TARGET")[-1][0]
    assert d["counters"]["last_setpoint_s"] == pytest.approx(last_sp, abs=1e-6)
    gap_us = round((t_fs - last_sp) * 1e6)
    assert 1_000_000 < gap_us <= 1_001_000  # COM_OF_LOSS_T = 1 s, checked every 1 ms physics step
    modes = [(t / 1e6, d["px4_mode"]) for t, d in run.rows("/sim/mode") if "px4_mode" in d]
    assert "LAND" in [m for t, m in modes if t >= t_fs], modes  # COM_OBL_ACT = 0: Land
    hb = [d["custom_mode"] for t, d in _to_ctrl(run, "HEARTBEAT") if t > t_fs]
    assert hb and all(m == (4 << 16 | 6 << 24) for m in hb)  # AUTO.LAND on the wire


@pytest.mark.timeout(420)
def test_position_velocity_example_docks(tmp_path: Path) -> None:
    rec, res = _run(tmp_path, "position", SCENARIOS / "dock_wall_offboard.yaml", POSITION_APP)
    run = load(rec)
    checks = {c["name"]: c for c in run.checks()}
    for name in ("contact_established", "contact_speed", "no_rebound", "docked_for"):
        assert checks[name]["passed"], checks[name]
    targets = _from_ctrl(run, "SET_POSITION_TARGET_LOCAL_NED")
    assert len(targets) > 100 and not _from_ctrl(run, "SET_ATTITUDE_TARGET")


def test_unknown_profile_and_lockstep_px4_are_exit_2_with_one_line(tmp_path: Path) -> None:
    res = hil("run", str(SCENARIOS / "dock_wall.yaml"), "--profile", "px5", "--out", str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown profile 'px5'" in lines[0], res.stderr
    res = hil(
        "run", str(SCENARIOS / "dock_wall_offboard.yaml"), "--clock", "lockstep", "--out", str(tmp_path)
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs --clock realtime" in lines[0] and "own clock" in lines[0], res.stderr
    bad = yaml.safe_load((SCENARIOS / "dock_wall_offboard.yaml").read_text())
    bad["links"]["profile"] = "px4"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    res = hil("run", str(tmp_path / "bad.yaml"), "--out", str(tmp_path))
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "links.profile" in res.stderr and "px4-offboard" in res.stderr
    assert not list(tmp_path.glob("*.mcap"))
    res = hil(
        "run", str(SCENARIOS / "dock_wall_offboard.yaml"), "--controller", "baseline", "--out", str(tmp_path)
    )
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "native protocol" in res.stderr and "offboard application" in res.stderr


def test_docs_telemetry_table_is_the_code_s() -> None:
    doc = (SCENARIOS.parent / "docs" / "px4-offboard.md").read_text()
    table = dict(re.findall(r"^\| ([A-Z_]+) \| ([0-9.]+) \|", doc, flags=re.M))
    assert {k: float(v) for k, v in table.items()} == DEFAULT_RATES_HZ


def test_hostile_frames_get_px4_answers_not_a_crash() -> None:
    ap = _autopilot()
    nan = float("nan")
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, nan, nan, nan).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert (
        _command(ap, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, nan, nan).result
        == mavlink2.MAV_RESULT_UNSUPPORTED
    )
    assert _command(ap, 31999).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert ap.receive(_wire(mavlink2.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))) == []
    assert ap.receive(_wire(mavlink2.MAVLink_param_request_read_message(1, 1, b"", 9999))) == []
    bad_set = mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 1e9, mavlink2.MAV_PARAM_TYPE_REAL32)
    (held,) = ap.receive(_wire(bad_set))
    assert held.param_value == pytest.approx(1.0)  # out of range: the value held is the answer
    target = mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, *([nan] * 11))
    assert ap.receive(_wire(target)) == [] and ap.sp_count == 0  # nothing usable in it
    loud = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 7.0)
    ap.receive(_wire(loud))
    assert ap.sp.attitude is not None and ap.sp.attitude[3] == 1.0  # thrust clamped to full scale


_RAW_APP = """
import sys, time
from pymavlink import mavutil
host, port = sys.argv[1].split("://")[1].split(":")
m = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=1, source_component=191)
deadline = time.monotonic() + 30
while time.monotonic() < deadline:
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    if m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2) is not None:
        break
# offboard before any setpoint: PX4 must refuse
m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
while time.monotonic() < deadline:
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
    if ack is not None and ack.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
        print("ack", ack.result, flush=True)
        break
time.sleep(60)
"""


@pytest.mark.timeout(300)
def test_offboard_before_any_setpoint_refused_over_the_link(tmp_path: Path) -> None:
    app = tmp_path / "raw_app.py"
    app.write_text(_RAW_APP)
    data = yaml.safe_load((SCENARIOS / "dock_wall_offboard.yaml").read_text())
    data.update(name="offboard_refused", duration_s=3, checks=[], mission={"hover": {}})
    sc = tmp_path / "refused.yaml"
    sc.write_text(yaml.safe_dump(data))
    rec, _ = _run(tmp_path, "refused", sc, f"{sys.executable} {app} {{mavlink_url}}")
    run = load(rec)
    assert not _from_ctrl(run, "SET_ATTITUDE_TARGET") and not _from_ctrl(run, "SET_POSITION_TARGET_LOCAL_NED")
    acks = [d for _, d in _to_ctrl(run, "COMMAND_ACK") if d["command"] == mavlink2.MAV_CMD_DO_SET_MODE]
    assert [d["result"] for d in acks] == [mavlink2.MAV_RESULT_TEMPORARILY_REJECTED]
    assert "ack 1" in rec.with_suffix(".controller.log").read_text()
    modes = [d["px4_mode"] for _, d in run.rows("/sim/mode") if "px4_mode" in d]
    assert "OFFBOARD" not in modes


def _closed_loop(ap: Px4Autopilot, plant: Any, sensors: Any, t0: int, t1: int, each: Any = None) -> list[Any]:
    """Step the real MuJoCo plant with the emulated PX4 in the loop from t0 to t1 (sim us)."""
    truths = []
    t = t0
    while t < t1:
        ap.step(t)
        if each is not None:
            each(t)
        cmd = ap.command()
        if cmd is not None:
            plant.set_command(*cmd)
        due = sensors.due(t)
        if due:
            tr = plant.truth()
            for ch in due:
                f = sensors.sample(ch, tr)
                ap.sensor(f.channel, f.t_us, f.data)
        plant.step()
        t = plant.t_us
        if t % 100_000 == 0:
            truths.append(plant.truth())
    return truths


@pytest.mark.timeout(300)
def test_emulated_position_controller_holds_and_steps_on_the_real_plant() -> None:
    from hil.plant import Plant, VehicleParams, World
    from hil.sensors import SensorNoise, SensorRates, SensorSuite

    plant = Plant(World(wall=None), VehicleParams())
    start = np.array([0.0, 0.0, 1.0])
    plant.reset(start)
    sensors = SensorSuite(np.random.default_rng(3), SensorNoise(), SensorRates())
    ap = Px4Autopilot(np.array([0.0, 0.0, -1.0]), 0.0, 0.01, 0.0005, 0.65 * 9.81 / 22.32)
    _closed_loop(ap, plant, sensors, 0, 500_000)
    assert _command(ap, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink2.MAV_RESULT_ACCEPTED
    hold = _closed_loop(ap, plant, sensors, plant.t_us, 3_000_000)
    assert ap.nav == "HOLD"
    assert max(float(np.linalg.norm(tr.pos - start)) for tr in hold) < 0.02  # HOLD holds (m)
    mask = 0b110111111000  # position only, yaw
    target = mavlink2.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, mask, 0.5, 0.0, -1.0, *[0.0] * 8
    )

    def stream(t: int) -> None:
        if t % 50_000 == 0:
            ap.receive(_wire(target))

    _closed_loop(ap, plant, sensors, plant.t_us, 4_200_000, stream)
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink2.MAV_RESULT_ACCEPTED
    step = _closed_loop(ap, plant, sensors, plant.t_us, 12_200_000, stream)
    north = np.array([tr.pos[0] for tr in step])  # world x = north
    assert north.max() < 0.5 * 1.25  # overshoot under 25 % of the 0.5 m step
    assert abs(north[-1] - 0.5) < 0.03 and abs(step[-1].pos[2] - 1.0) < 0.03
    # Land: descends at MPC_LAND_SPEED; Hold again: stops.
    assert _command(ap, mavlink2.MAV_CMD_NAV_LAND).result == mavlink2.MAV_RESULT_ACCEPTED
    land = _closed_loop(ap, plant, sensors, plant.t_us, 13_400_000)
    vz = (land[-1].pos[2] - land[-4].pos[2]) / 0.3
    # about MPC_LAND_SPEED: the velocity integrator is still taking up the plant's drag (1.25 1/s)
    assert ap.nav == "LAND" and vz == pytest.approx(-0.7, abs=0.15)
    assert _command(ap, mavlink2.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == mavlink2.MAV_RESULT_ACCEPTED
    assert ap.nav == "HOLD" and ap.heartbeat().custom_mode == 4 << 16 | 3 << 24
