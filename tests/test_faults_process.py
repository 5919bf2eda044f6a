"""Controller-process faults: hang (SIGSTOP) and crash (SIGKILL) end in their verdicts, the MCAP finished."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.record import read_json, summary
from tests._faultruns import run_faults, summary_of

pytestmark = pytest.mark.timeout(90)
CLOCK = {"mode": "lockstep", "deadline_s": 1.0}


def _verdict(rec: Path) -> dict[str, object]:
    s = summary(rec)
    assert s.finished and s.indexed and rec.suffix == ".mcap"
    ((_, v),) = read_json(rec, "/test/verdict")
    return v


def test_hang_ends_as_controller_unresponsive(tmp_path: Path) -> None:
    faults = [
        {"name": "hang", "target": "controller", "type": "hang", "trigger": {"kind": "time", "t_s": 0.5}}
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=3, clock=CLOCK)
    assert code == 1, out
    v = _verdict(rec)
    assert str(v["reason"]).startswith("controller unresponsive") and "t=0.5" in str(v["reason"])
    s = summary_of(rec, "hang")
    assert s["counters"]["signals_sent"] >= 1 and s["end_reason"] == "run ended"


def test_short_hang_is_absorbed_by_lockstep(tmp_path: Path) -> None:
    faults = [
        {
            "name": "blip",
            "target": "controller",
            "type": "hang",
            "trigger": {"kind": "time", "t_s": 0.5},
            "end": {"kind": "duration", "s": 0.3},
        }
    ]  # wall seconds, below the 1 s deadline
    code, out, rec = run_faults(tmp_path, faults, duration_s=1.5, clock=CLOCK, checks=[])
    assert code == 0, out
    s = summary_of(rec, "blip")
    assert s["counters"]["signals_sent"] == 2 and 0.3 <= s["counters"]["stopped_wall_s"] < 1.0
    assert s["end_reason"] == "duration (wall clock)"


def test_crash_ends_as_controller_exited(tmp_path: Path) -> None:
    faults = [
        {"name": "kill", "target": "controller", "type": "crash", "trigger": {"kind": "time", "t_s": 0.5}}
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=3, clock=CLOCK)
    assert code == 1, out
    v = _verdict(rec)
    assert str(v["reason"]).startswith("controller exited (signal 9)"), v
    assert summary_of(rec, "kill")["counters"]["signals_sent"] == 1
