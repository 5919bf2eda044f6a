"""Real recordings for the review/export/report tests, made once per test session.

``get(tmp_path_factory)`` runs ``hil run`` (the real CLI, real controller process) on the hover and
dock_wall scenarios, on a hover variant whose check cannot pass, and kills a dock_wall run with SIGKILL
half way to leave a ``.partial``. The result is memoised in this module, so the three test modules
share one set of runs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Recordings:
    hover: Path
    dock: Path
    failing: Path  # hover, 3 s, with a position bound no real run meets
    partial: Path  # dock_wall killed with SIGKILL at ~2 s wall
    run_rc: dict[str, int]  # exit code of `hil run` per recording name (hover, dock, failing)


_CACHE: dict[str, Recordings] = {}


def hil(*args: str, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    """Run the ``hil`` CLI in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def _one(out: Path, scenario: Path, rcs: dict[str, int], key: str) -> Path:
    """Run one scenario; its exit code (the verdict: the scenarios change with the suite) is kept."""
    res = hil("run", str(scenario), "--out", str(out), "-q")
    assert res.returncode in (0, 1), res.stdout + res.stderr
    rcs[key] = res.returncode
    found = sorted(out.glob("*.mcap"))
    assert len(found) == 1, found
    return found[0]


def _killed(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil.cli",
            "run",
            str(ROOT / "scenarios/dock_wall.yaml"),
            "--out",
            str(out),
            "-q",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the controller child dies with it
    )
    try:
        deadline = time.monotonic() + 120  # start-up alone can take 30-60 s on a loaded machine
        while time.monotonic() < deadline:
            parts = list(out.glob("*.mcap.partial"))
            if parts and parts[0].stat().st_size > 300_000:  # a few flushes past the first second
                break
            time.sleep(0.05)
        else:
            pytest.fail("hil run never wrote a .partial of 300 kB within 120 s")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert not list(out.glob("*.mcap")), "the killed run must not have finished its file"
    return next(out.glob("*.mcap.partial"))


def get(factory: pytest.TempPathFactory) -> Recordings:
    """The session's recordings (made on first use)."""
    if "recs" not in _CACHE:
        base = factory.mktemp("hilruns")
        sc = yaml.safe_load((ROOT / "scenarios/hover.yaml").read_text())
        sc.update(name="hover_failing", duration_s=3, checks=[{"type": "position_rmse", "bound_m": 1e-6}])
        failing_yaml = base / "hover_failing.yaml"
        failing_yaml.write_text(yaml.safe_dump(sc))
        rcs: dict[str, int] = {}
        _CACHE["recs"] = Recordings(
            hover=_one(base / "hover", ROOT / "scenarios/hover.yaml", rcs, "hover"),
            dock=_one(base / "dock", ROOT / "scenarios/dock_wall.yaml", rcs, "dock"),
            failing=_one(base / "failing", failing_yaml, rcs, "failing"),
            partial=_killed(base / "killed"),
            run_rc=rcs,
        )
        assert rcs["failing"] == 1, "a 1e-6 m position bound cannot pass"
    return _CACHE["recs"]


def get_fault_run(factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A real run of scenarios/dock_position_loss.yaml (mocap blackout), made on first use."""
    if "fault" not in _CACHE_FAULT:
        sc = ROOT / "scenarios/dock_position_loss.yaml"
        if not sc.exists():
            pytest.skip("scenarios/dock_position_loss.yaml not in this tree")
        rcs: dict[str, int] = {}
        path = _one(factory.mktemp("faultrun"), sc, rcs, "fault")
        _CACHE_FAULT["fault"] = (path, rcs["fault"])
    return _CACHE_FAULT["fault"]


_CACHE_FAULT: dict[str, tuple[Path, int]] = {}
