"""hil.suite and hil.pytest_plugin: many scenarios, parallel jobs, JUnit, pytest collection."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.conftest import REPO, hil, write_scenario

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def suite_dir(tmp_path: Path) -> Path:
    d = tmp_path / "scenarios"
    d.mkdir()
    write_scenario(d / "a_hover.yaml", name="a_hover", duration_s=2)
    write_scenario(
        d / "b_strict.yaml",
        name="b_strict",
        duration_s=2,
        checks=[{"type": "max_tilt", "bound_deg": 0.001}, {"type": "deadline_misses", "max": 0}],
    )
    return d


def test_suite_with_two_jobs_reports_each_failing_check(tmp_path: Path, suite_dir: Path) -> None:
    junit = tmp_path / "junit.xml"
    r = hil("run", str(suite_dir), "--out", str(tmp_path / "out"), "--jobs", "2", "--junit", str(junit))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "check max_tilt failed: measured" in r.stdout and "bound 0.001" in r.stdout
    assert "suite: 2 scenarios, 1 passed" in r.stdout
    assert len(list((tmp_path / "out").glob("*.mcap"))) == 2
    root = ET.parse(junit).getroot()
    assert root.get("tests") == "2" and root.get("failures") == "1"
    cases = {c.get("name"): c for c in root.iter("testcase")}
    assert cases["a_hover"].find("failure") is None
    failure = cases["b_strict"].find("failure")
    assert failure is not None and "max_tilt" in (failure.get("message") or "")


def test_pytest_collects_scenarios_as_items(tmp_path: Path, suite_dir: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            str(suite_dir),
            "-q",
            "-p",
            "no:cacheprovider",
            "--hil-out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=170,
    )
    assert "1 failed, 1 passed" in r.stdout, r.stdout
    assert "b_strict.yaml: check max_tilt failed" in r.stdout
    assert r.returncode == 1
