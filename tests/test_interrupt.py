"""Ctrl-C at any moment of ``hil run``, start-up included (issue #16, #18 item 11).

A terminal's Ctrl-C sends SIGINT to the whole foreground process group: the harness, its controller
process and its recording writer. Whenever it comes, the user sees one "interrupted" line and no
traceback; the exit code is 2 before a run started and 1 once one has; no process of the group is left.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.startup import SigintLatch
from tests.conftest import REPO, sigint_default, write_scenario

pytestmark = pytest.mark.scenario


def _group_members(pgid: int) -> list[str]:
    """Command lines of the live processes in process group ``pgid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                out.append((d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
        except (OSError, ValueError):
            continue
    return out


def _interrupt(scenario: Path, out: Path, after: str, then_s: float) -> tuple[int, str]:
    """Start ``hil run`` in its own process group, SIGINT the group ``then_s`` seconds after the first
    output line containing ``after``, and return (exit code, all output) once nothing of it is left.

    ``-X importtime`` prints a line as each module finishes importing: a deterministic point inside
    the start-up whatever the machine's load (the interpreter's own initialisation, before any line of
    the harness runs, is CPython's and not tested here).
    """
    proc = subprocess.Popen(
        [sys.executable, "-X", "importtime", "-m", "hil.cli", "run", str(scenario), "--out", str(out)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=sigint_default,
        env={**os.environ, "COLUMNS": "200"},
    )
    seen = ""
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            seen += line
            if after in line or line.rsplit("|", 1)[-1].strip() == after:
                break
        time.sleep(then_s)
        os.killpg(proc.pid, signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    left = _group_members(proc.pid)
    for _ in range(100):  # children of the group may outlive the harness by a moment (they were signalled)
        if not left:
            break
        time.sleep(0.05)
        left = _group_members(proc.pid)
    try:
        assert not left, f"left behind: {left}"
    finally:
        if left:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, seen + rest


@pytest.mark.timeout(240)
@pytest.mark.parametrize(
    ("after", "then_s", "rc"),
    [
        ("hil.errors", 0.0, 2),  # importing the scenario model
        ("yaml", 0.0, 2),
        ("mujoco", 0.0, 2),  # validating the mission (the plant's geometry)
        # From here the controller is pre-started (controller_process.prestart) and exits by the same
        # Ctrl-C. The runner's imports exec() the dataclasses' methods: a KeyboardInterrupt leaving
        # exec'd code made `python -m` end by SIGINT (-2) after "interrupted" (startup.Interrupt). A
        # loaded machine delays this reader, not the harness: 2, or 1 once the run has begun.
        ("hil.can_bridge", 0.0, None),  # importing the runner
        # 50 ms on: amid the px4 and mcap dataclasses (the old code: -2 in 3 of 10 runs with 2 CPU hogs)
        ("hil.can_bridge", 0.05, None),
        ("hil.runner", 0.5, None),  # the plant being built (2) or the controller starting (1)
        ("t=1.0/", 0.0, 1),  # in the loop
    ],
    ids=[
        "scenario-import",
        "yaml",
        "mission-check",
        "runner-import",
        "runner-import-50ms",
        "startup",
        "running",
    ],
)
def test_ctrl_c_at_any_moment(tmp_path: Path, after: str, then_s: float, rc: int | None) -> None:
    sc = write_scenario(tmp_path / "hover.yaml", duration_s=30)
    code, output = _interrupt(sc, tmp_path / "out", after, then_s)
    assert "Traceback" not in output, output
    assert "interrupted" in output, output
    assert code == rc if rc is not None else code in (1, 2), output
    recordings = list((tmp_path / "out").glob("*.mcap"))
    if code == 2:  # nothing had started: no run's verdict, no torn recording, no controller files
        assert "FAIL" not in output and not list((tmp_path / "out").glob("*.partial")), output
        assert not list((tmp_path / "out").glob("*.controller.*")), output
    else:  # the run had started: its verdict, and the recording is finished
        assert "FAIL: interrupted by SIGINT" in output, output
        assert recordings, output
        assert not list((tmp_path / "out").glob("*.mcap.partial")), output


@pytest.mark.timeout(120)
def test_a_ctrl_c_a_library_swallowed_still_stops_the_run(tmp_path: Path) -> None:
    """numpy.random's first import (in the runner's set-up) can swallow the KeyboardInterrupt of a
    Ctrl-C, and the run then went on to "controller exited (signal 2)": the CLI's latch remembers the
    signal and the run does not begin (exit 2 in ``hil run``), leaving no file."""
    from hil.runner import run
    from hil.scenario import load_scenario

    sc = load_scenario(write_scenario(tmp_path / "hover.yaml", duration_s=1))
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # SIGINT may be ignored (nohup)
    try:
        latch = SigintLatch.install()
        assert latch is not None
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs here
        except KeyboardInterrupt:
            pass  # what the library did
        assert latch.seen
        with pytest.raises(KeyboardInterrupt):
            run(sc, tmp_path / "out")
    finally:
        signal.signal(signal.SIGINT, before)
    assert not list((tmp_path / "out").glob("*")), list((tmp_path / "out").glob("*"))
