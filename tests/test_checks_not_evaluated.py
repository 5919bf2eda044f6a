"""#18 item 8: a run that dies at t = 0, or never starts its loop, shows its checks as "not evaluated"
with their bounds (not PASS with measured 0, not bound nan), and no infinite real-time factor."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from hil.checks import Trace, evaluate, verdict
from hil.scenario import load_scenario
from tests.conftest import SCENARIOS, hil, write_scenario

pytestmark = pytest.mark.timeout(120)

HOVER_BOUNDS = {"final_position": 0.05, "position_rmse": 0.03, "max_tilt": 5.0, "deadline_misses": 0.0}


def _controller(tmp_path: Path, body: str) -> str:
    """A controller that speaks just enough MAVLink: a HEARTBEAT, then ``body``."""
    f = tmp_path / "ctrl.py"
    f.write_text(
        "import os, sys, time\n"
        "from hil.links import protocol\n"
        "from hil.links.udp import MavlinkEndpoint\n"
        "host, port = os.environ['HIL_MAVLINK_URL'].split(':')[1:]\n"
        "ep = MavlinkEndpoint(1, 191, ('127.0.0.1', 0), remote=(host, int(port)))\n"
        "ep.send(protocol.heartbeat(191))\nep.flush()\n" + body
    )
    return f"{sys.executable} {f}"


def _run(tmp_path: Path, cmd: str) -> tuple[str, list[dict[str, object]]]:
    sc = write_scenario(tmp_path / "h.yaml", duration_s=3, clock={"deadline_s": 0.5})
    res = tmp_path / "res.json"
    r = hil("run", str(sc), "--out", str(tmp_path / "out"), "--controller", cmd, "--result-json", str(res))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    (entry,) = json.loads(res.read_text())
    return r.stdout, entry["checks"]


def _assert_not_evaluated(stdout: str, checks: list[dict[str, object]]) -> None:
    assert {c["name"]: float(c["bound"]) for c in checks} == HOVER_BOUNDS  # type: ignore[arg-type]
    assert all(c["evaluated"] is False and c["passed"] is False for c in checks)
    assert all(math.isnan(float(c["measured"])) for c in checks)  # type: ignore[arg-type]
    rows = [ln for ln in stdout.splitlines() if any(n in ln for n in HOVER_BOUNDS)]
    assert len(rows) == 4 and all("not evaluated" in ln and "PASS" not in ln for ln in rows), stdout
    assert "inf" not in stdout and "nan" not in stdout
    assert "real-time factor n/a" in stdout


def test_controller_dead_at_t0(tmp_path: Path) -> None:
    stdout, checks = _run(tmp_path, _controller(tmp_path, "time.sleep(0.1)\nsys.exit(0)\n"))
    assert "at t=0.000 s" in stdout  # exited, or unresponsive when it died inside the wait
    _assert_not_evaluated(stdout, checks)


def test_controller_silent_from_t0(tmp_path: Path) -> None:
    stdout, checks = _run(tmp_path, _controller(tmp_path, "time.sleep(20)\n"))
    assert "controller unresponsive: no answer to the tick at t=0.000 s" in stdout
    _assert_not_evaluated(stdout, checks)


def test_startup_failure_keeps_the_bounds(tmp_path: Path) -> None:
    stdout, checks = _run(tmp_path, f"{sys.executable} -c pass")  # exits before any HEARTBEAT
    assert "at t=0.000 s" in stdout  # exited, or unresponsive when it died inside the wait
    _assert_not_evaluated(stdout, checks)


def test_every_check_type_has_a_bound_when_not_evaluated() -> None:
    sc = load_scenario(SCENARIOS / "wall_scan.yaml")
    results = evaluate(list(sc.checks), Trace(), sc.start.pos)  # type: ignore[arg-type]
    assert all(not r.evaluated and math.isfinite(r.bound) for r in results)
    v = verdict(results, None)
    assert not v.passed and "not evaluated" in v.reason
