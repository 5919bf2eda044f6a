"""The README is a reference: its two set-up commands are CI's, and every fenced command in it runs.

Each ```bash block after the two set-up commands is run line by line, as a user would type it, from the
repository root; each must exit 0. The ```python block runs too. Figures are not allowed in the README
(they live in docs/results.md with the command that gives them).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)

pytestmark = pytest.mark.scenario


def _bash_blocks() -> list[str]:
    return [body for lang, body in BLOCKS if lang == "bash"]


def test_readme_opens_with_the_two_set_up_commands_and_ci_runs_the_second() -> None:
    first, second = (b.strip() for b in _bash_blocks()[:2])
    assert first.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install")
    assert first.endswith("hil run scenarios/dock_wall.yaml")
    assert second.endswith("python -m pytest -q")
    ci = (REPO / ".ci" / "run").read_text()
    assert second in ci.splitlines(), ".ci/run must run exactly the README's test command"


def test_readme_is_short() -> None:
    assert len(README.splitlines()) <= 150


def test_readme_states_no_figure_without_its_command() -> None:
    # measured figures (a number with a unit of time, speed or rate) belong in docs/results.md
    prose = re.sub(r"```.*?```", "", README, flags=re.S)
    figures = re.findall(r"\b\d+(?:\.\d+)?\s?(?:x real time|x\b|ms\b|us\b|runs/min|%)", prose)
    assert not figures, f"figures in the README without a command: {figures}"


def _commands() -> list[str]:
    lines: list[str] = []
    for body in _bash_blocks()[2:]:
        lines += [ln.strip() for ln in body.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return lines


def _is_suite(cmd: str) -> bool:
    """The whole suite (``hil run scenarios/ ...``): it reads nothing the quick start writes, so it runs as
    a test of its own, beside the others."""
    return cmd.startswith("hil run scenarios/ ")


def _run(cmd: str) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "COLUMNS": "200",
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
    }
    r = subprocess.run(["bash", "-c", cmd], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{cmd!r} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.mark.timeout(1200)
def test_every_readme_command_runs() -> None:
    """The quick start, in order (later commands read what earlier ones wrote), but for the suite."""
    cmds = [c for c in _commands() if not _is_suite(c)]
    assert cmds, "the README has no quick-start commands"
    for cmd in cmds:
        _run(cmd)


@pytest.mark.timeout(1200)
def test_readme_suite_command_passes_every_scenario() -> None:
    (cmd,) = [c for c in _commands() if _is_suite(c)]
    _run(cmd)
    junit = re.search(r"--junit (\S+)", cmd)
    assert junit, cmd
    suite = ET.parse(REPO / junit.group(1)).getroot()
    n = len(list((REPO / "scenarios").glob("*.yaml")))
    cases = suite.findall(".//testcase")
    assert len(cases) == n and not suite.findall(".//failure") and not suite.findall(".//error")


@pytest.mark.timeout(600)
def test_readme_python_example_runs() -> None:
    code = [body for lang, body in BLOCKS if lang == "python"]
    assert code, "the README has no Python example"
    r = subprocess.run([sys.executable, "-c", code[0]], cwd=REPO, capture_output=True, text=True, timeout=500)
    assert r.returncode == 0, r.stderr[-2000:]
