"""The SDK runtime: sensor validation (issue 19), law errors, harness death (issue 18 item 10)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from pymavlink.dialects.v20 import common as mavlink2

from controllers.baseline import Baseline
from controllers.estimator import Estimator
from controllers.model import VehicleModel
from controllers.runtime import Runtime
from hil.links import contract, protocol
from hil.links.udp import LOOPBACK, MavlinkEndpoint
from hil.record.reader import read_json, read_proto
from tests.conftest import REPO, SCENARIOS, hil

Q = np.array([1.0, 0.0, 0.0, 0.0])
POS = np.array([0.5, 0.0, -1.0])


@pytest.fixture
def pair() -> Any:
    """A plant endpoint and a Runtime (Baseline law, real estimator) wired by real loopback sockets."""
    plant = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
    link = MavlinkEndpoint(
        protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT, (LOOPBACK, 0), remote=(LOOPBACK, plant.port)
    )
    cfg = contract.ControllerConfig(surface=contract.Surface(x_ned=2.0))
    model = VehicleModel()
    rt = Runtime(Baseline(model), Estimator(model, 2.0, cfg.contact_offset_m), link, cfg)
    link.send(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
    assert any(f.msg is not None for f in plant.poll(2.0))  # the plant learns the runtime's port

    def deliver(*msgs: Any) -> None:
        for m in msgs:
            plant.send(m)
        deadline = time.monotonic() + 5
        n = 0
        while n < len(msgs) and time.monotonic() < deadline:
            for f in link.poll(0.05):
                assert f.msg is not None
                rt.handle(f.msg)
                n += 1

    def tick(t_us: int) -> dict[str, float]:
        deliver(protocol.tick(t_us, 0))
        got: dict[str, float] = {}
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            for f in plant.poll(0.05):
                if f.msg is not None and f.msg.get_type() == "DEBUG_FLOAT_ARRAY":
                    got = protocol.decode_internals(f.msg)
                if f.msg is not None and f.msg.get_type() == "SET_ATTITUDE_TARGET":
                    assert protocol.decode_attitude_target(f.msg) is not None
                    return got
        raise AssertionError("no setpoint")

    yield rt, deliver, tick
    plant.close()
    link.close()


def _good(t_us: int) -> list[Any]:
    return [protocol.attitude(t_us, Q, np.zeros(3)), protocol.mocap(t_us, POS, Q)]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("bad", "cause"),
    [
        # issue 19: ATT_POS_MOCAP x = 1e30 raised OverflowError in tick() and flew 46.6 m off
        (lambda t: protocol.mocap(t, np.array([1e30, 0.0, -1.0]), Q), "magnitude"),
        # issue 19: ATTITUDE_QUATERNION time_boot_ms = 4e9 threw it 0.2 m off
        (
            lambda t: mavlink2.MAVLink_attitude_quaternion_message(4_000_000_000, 1, 0, 0, 0, 0.0, 0.0, 0.0),
            "stamp",
        ),
        (lambda t: protocol.mocap(t, np.array([float("nan"), 0.0, -1.0]), Q), "non_finite"),
        (lambda t: protocol.imu(t, np.array([0.0, 0.0, float("inf")]), np.zeros(3)), "non_finite"),
        (lambda t: protocol.tactile(t, "front", 1e9), "magnitude"),
        (
            lambda t: protocol.position_target(t, np.array([0.5, 0.0, -1e6]), np.zeros(3), 0.0, None),
            "magnitude",
        ),
    ],
    ids=["mocap_1e30", "attitude_stamp_4e9", "mocap_nan", "imu_inf", "tactile_1e9", "reference_far"],
)
def test_absurd_sensor_field_rejected_counted_and_estimator_carries_on(
    pair: Any, bad: Any, cause: str
) -> None:
    rt, deliver, tick = pair
    deliver(*_good(20_000))
    before = tick(20_000)
    assert before["est_x"] == pytest.approx(0.5, abs=0.01)
    deliver(bad(40_000))
    after = tick(40_000)  # no exception left tick()/handle()
    assert getattr(rt.rej, cause) == 1
    assert after["rejected_frames"] - before["rejected_frames"] == 1
    assert after["est_x"] == pytest.approx(0.5, abs=0.01) and after["est_z"] == pytest.approx(-1.0, abs=0.01)
    deliver(*_good(60_000))
    later = tick(60_000)
    assert later["rejected_frames"] == after["rejected_frames"]
    assert later["est_x"] == pytest.approx(0.5, abs=0.01)


@pytest.mark.timeout(300)
def test_law_raising_in_step_is_verdict_controller_error_with_traceback(tmp_path: Path) -> None:
    r = hil(
        "run",
        str(SCENARIOS / "hover.yaml"),
        "--controller",
        "tests.data.raising_law:RaisingLaw",
        "--out",
        str(tmp_path),
        timeout=280,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    (rec,) = tmp_path.glob("*.mcap")  # finished (renamed from .partial), not left partial
    verdict = read_json(rec, "/test/verdict")[-1][1]
    assert verdict["passed"] is False
    assert verdict["reason"].startswith("controller error: the control law raised at t=0.3")
    log = next(tmp_path.glob("*.controller.log")).read_text()
    assert "Traceback" in log and "ZeroDivisionError: the law divided by zero on purpose" in log


@pytest.mark.timeout(300)
def test_wrong_stamp_is_named_in_the_verdict_and_log(tmp_path: Path) -> None:
    cmd = f"{sys.executable} tests/data/bad_controller.py wrong_stamp"
    r = hil("run", str(SCENARIOS / "hover.yaml"), "--controller", cmd, "--out", str(tmp_path), timeout=280)
    assert r.returncode == 1, r.stdout + r.stderr
    (rec,) = tmp_path.glob("*.mcap")
    reason = read_json(rec, "/test/verdict")[-1][1]["reason"]
    assert "answered tick 1000 with time_boot_ms 1007" in reason, reason
    logs = [m.message for _, m in read_proto(rec, "/log", Log)]
    assert any("setpoint ignored: answered tick 1000 with time_boot_ms 1007" in m for m in logs), logs[-5:]


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has exited; only its parent's reaping is left


@pytest.mark.timeout(300)
def test_sigkill_of_the_harness_ends_the_controller(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", str(SCENARIOS / "hover.yaml"), "--out", str(tmp_path), "-q"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        ctrl = None
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and ctrl is None:  # the controller is up and serving
            logs = list(tmp_path.glob("*.controller.log"))
            kids = [
                c for c in _children(proc.pid) if "controllers.node" in Path(f"/proc/{c}/cmdline").read_text()
            ]
            if kids and logs and "controller baseline on udp" in logs[0].read_text():
                ctrl = kids[0]
            time.sleep(0.1)
        assert ctrl is not None, "controller never started"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = (
            time.monotonic() + 15
        )  # generous (the contract says 1 s; the machine is loaded), under the old 30 s idle exit
        while time.monotonic() < deadline and _alive(ctrl):
            time.sleep(0.1)
        assert not _alive(ctrl), f"controller pid {ctrl} still running after the harness was SIGKILLed"
    finally:
        if proc.poll() is None:
            proc.kill()
