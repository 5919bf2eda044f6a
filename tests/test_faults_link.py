"""Link faults on the real MAVLink/UDP link: corruption (neither process crashes, bad frames counted),
latency (frames sent later, stamps unchanged), loss; the lockstep tick marker is spared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.record import read_json
from tests._faultruns import mavlink_times, run_faults, summary_of

pytestmark = pytest.mark.timeout(120)


def test_corruption_one_percent_for_ten_seconds(tmp_path: Path) -> None:
    faults = [
        {
            "name": "noise",
            "target": "mavlink",
            "type": "corruption",
            "params": {"byte_rate": 0.01},
            "trigger": {"kind": "time", "t_s": 0.5},
            "end": {"kind": "duration", "s": 10.0},
        }
    ]
    checks = [{"type": "max_tilt", "bound_deg": 10}, {"type": "deadline_misses", "max": 0}]
    code, out, rec = run_faults(tmp_path, faults, duration_s=11, checks=checks)
    assert code == 0, out  # the controller answered every tick and never exited
    ((_, v),) = read_json(rec, "/test/verdict")
    assert v["passed"]
    s = summary_of(rec, "noise")
    assert s["started_s"] == 0.5 and s["ended_s"] == pytest.approx(10.5)
    altered = s["counters"]["bytes_altered"]
    frames = s["counters"]["frames_altered"]
    assert altered > 1000 and frames > 300
    raw = [d for _, d in read_json(rec, "/bus/mavlink/raw") if d["direction"] == "plant->ctrl"]
    bad = [d for d in raw if not d["ok"]]
    assert len(bad) == frames and all(d["error"] == "altered by fault" for d in bad)
    # The controller counted what it could not parse (rx_bad) in its internals.
    internal = read_json(rec, "/ctrl/internal")
    rejected = max(d["rejected_frames"] for _, d in internal)
    assert 0.3 * frames < rejected <= frames + 10
    assert internal[-1][0] >= 10.9e6  # it kept answering to the end


def test_latency_delays_frames_and_loss_drops_them(tmp_path: Path) -> None:
    faults = [
        {
            "name": "lag",
            "target": "mavlink",
            "type": "latency",
            "params": {"delay_s": 0.05, "jitter_s": 0.01},
            "trigger": {"kind": "time", "t_s": 0.5},
            "end": {"kind": "duration", "s": 0.5},
        },
        {
            "name": "drop",
            "target": "mavlink",
            "type": "loss",
            "params": {"rate": 0.5},
            "trigger": {"kind": "time", "t_s": 1.5},
            "end": {"kind": "duration", "s": 0.5},
        },
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=2.5, checks=[])
    assert code == 0, out
    moc = [
        (t, d["time_usec"])
        for t, d in read_json(rec, "/bus/mavlink/ATT_POS_MOCAP")
        if d["direction"] == "plant->ctrl"
    ]
    lag = np.array([(t - stamp) / 1e6 for t, stamp in moc if 0.5e6 <= stamp < 1.0e6])
    assert len(lag) == 50 and np.all((lag >= 0.05 - 1e-9) & (lag <= 0.061))
    assert all(t == stamp for t, stamp in moc if stamp < 0.5e6 or stamp >= 1.1e6)
    assert summary_of(rec, "lag")["counters"]["frames_delayed"] > 100
    # Loss: about half of the mocap frames in [1.5, 2.0) are gone; ticks are all there (lockstep).
    kept = [t for t in mavlink_times(rec, "ATT_POS_MOCAP") if 1.5 <= t < 2.0]
    assert 10 < len(kept) < 40
    ticks = mavlink_times(rec, "SYSTEM_TIME")
    assert len(ticks) == 125
