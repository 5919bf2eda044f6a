"""The headline scenario (the paper's Fig. 6): mocap off for the last 0.4 m until contact, read back from
the real recording of ``hil run scenarios/dock_position_loss.yaml``."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.record import read_json
from tests._faultruns import fault_events, mavlink_times
from tests.conftest import SCENARIOS, hil

pytestmark = pytest.mark.timeout(120)


def test_dock_position_loss(tmp_path: Path) -> None:
    r = hil(
        "run", str(SCENARIOS / "dock_position_loss.yaml"), "--out", str(tmp_path), "-q", "--gcs-port", "0"
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (rec,) = sorted(tmp_path.glob("*.mcap"))
    ev = fault_events(rec)
    start = next(d for d in ev if d["event"] == "start" and d["fault"] == "mocap_blackout")
    end = next(d for d in ev if d["event"] == "end" and d["fault"] == "mocap_blackout")
    t1, t2 = start["t_s"], end["t_s"]
    assert end["end_reason"] == "contact detected"
    truth = {round(t / 1e6, 3): d for t, d in read_json(rec, "/sim/truth/state")}
    # The blackout starts when the front pad is 0.4 m from the surface (truth, 100 Hz samples around it).
    before = max(t for t in truth if t < t1)
    after = min(t for t in truth if t >= t1)
    assert -truth[before]["x_surface"] >= 0.4 - 1e-3 and -truth[after]["x_surface"] < 0.4 + 1e-3
    # ... and ends at the first contact. The truth topic is sampled every 10 ms and the pushing touch-down's
    # first contact can release and settle again between two samples (measured: the fault ended on
    # contact at 7.265 s, the 7.27 s sample has no contact, the 7.28 s one has).
    first_touch = min(t for t, d in truth.items() if d["contact"])
    assert t1 < t2 <= first_touch + 1e-9 and first_touch - t2 < 0.021
    moc = mavlink_times(rec, "ATT_POS_MOCAP")
    assert not [t for t in moc if t1 <= t < t2], "mocap frames inside the blackout"
    assert len([t for t in moc if t >= t2]) > 100  # mocap resumes after contact ...
    assert min(t for t in moc if t >= t2) - t2 < 0.0105  # ... at once
    assert end["counters"]["frames_suppressed"] == round((t2 - t1) * 100)
    results = {d["name"]: d for _, d in read_json(rec, "/test/assertions")}
    assert results["estimator_error"]["passed"] and results["estimator_error"]["measured"] <= 0.03
    assert results["no_rebound"]["passed"] and results["fault_took_effect"]["passed"]
