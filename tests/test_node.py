"""controllers.node over real UDP on 127.0.0.1: a NaN in a sensor frame is rejected and counted
(internals 'rejected_frames'), and the node keeps answering ticks."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.links import protocol
from hil.links.udp import LOOPBACK, MavlinkEndpoint

ROOT = Path(__file__).resolve().parents[1]
NAN = float("nan")


def _wait(link: MavlinkEndpoint, kind: str, t_ms: int | None, timeout_s: float = 10.0) -> list[Any]:
    """Messages until one of ``kind`` (answering tick ``t_ms`` when given) arrives; raises on timeout."""
    got: list[Any] = []
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit:
        for f in link.poll(0.05):
            if f.msg is None:
                continue
            got.append(f.msg)
            if f.msg.get_type() == kind and (t_ms is None or f.msg.time_boot_ms == t_ms):
                return got
    raise AssertionError(f"no {kind} (tick {t_ms}) within {timeout_s} s; got {[m.get_type() for m in got]}")


def _tick(link: MavlinkEndpoint, t_us: int) -> tuple[dict[str, float], Any]:
    """Send the tick marker at ``t_us``; return (internals, setpoint) the node answers it with."""
    link.send(protocol.tick(t_us, 0))
    msgs = _wait(link, "SET_ATTITUDE_TARGET", t_us // 1000)
    internals = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert internals, "internals must come before the setpoint"
    return protocol.decode_internals(internals[-1]), msgs[-1]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("controller", ["baseline", "hybrid-online"])
def test_nan_frames_rejected_and_counted(tmp_path: Path, controller: str) -> None:
    link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
    cfg = tmp_path / "ctrl.json"
    cfg.write_text(json.dumps({"surface": {"type": "plane", "x_ned": 2.312}, "contact_offset_m": 0.312}))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controllers.node",
            "--controller",
            controller,
            "--mavlink",
            f"udp:{LOOPBACK}:{link.port}",
            "--config",
            str(cfg),
            "--idle-timeout",
            "20",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        _wait(
            link, "HEARTBEAT", None, timeout_s=150.0
        )  # also teaches the link the node's port; hybrid-online builds its MPC first (34 s at load 16)
        q = np.array([1.0, 0.0, 0.0, 0.0])
        pos = np.array([0.5, 0.0, -1.0])
        t = 20_000
        link.send(protocol.attitude(t, q, np.zeros(3)))
        link.send(protocol.mocap(t, pos, q))
        base, sp = _tick(link, t)
        assert protocol.decode_attitude_target(sp) is not None
        t += 20_000
        # one NaN mocap position, one NaN attitude quaternion
        link.send(protocol.mocap(t, np.array([NAN, 0.0, -1.0]), q))
        link.send(protocol.attitude(t, np.array([NAN, 0.0, 0.0, 0.0]), np.zeros(3)))
        after, sp = _tick(link, t)
        assert after["rejected_frames"] - base["rejected_frames"] == 2
        assert protocol.decode_attitude_target(sp) is not None, "setpoint must stay finite"
        assert np.isfinite(after["est_x"]) and after["est_x"] == pytest.approx(0.5, abs=0.01)
        # and it keeps answering: good frames again, two more ticks
        for _ in range(2):
            t += 20_000
            link.send(protocol.attitude(t, q, np.zeros(3)))
            link.send(protocol.mocap(t, pos, q))
            later, sp = _tick(link, t)
            assert protocol.decode_attitude_target(sp) is not None
        assert later["rejected_frames"] == after["rejected_frames"]
        assert proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        link.sock.close()
