"""The engine as a whole: determinism with faults, a fault that did nothing fails the run with that
reason, actuator and world faults act on the plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

from hil.record import read_json, read_proto
from tests._faultruns import fault_events, run_faults, summary_of

pytestmark = pytest.mark.timeout(120)

NOISY = [
    {
        "target": "mocap",
        "type": "intermittent",
        "params": {"drop_p": 0.5},
        "trigger": {"kind": "time", "t_s": 0.3},
    },
    {
        "target": "mavlink",
        "type": "corruption",
        "params": {"byte_rate": 0.01},
        "trigger": {"kind": "random", "from_s": 0.2, "to_s": 0.6},
        "end": {"kind": "duration", "s": 0.8},
    },
]


def _poses(rec: Path) -> list[bytes]:
    return [m.SerializeToString() for _, m in read_proto(rec, "/sim/truth/pose", PoseInFrame)]


def test_same_seed_same_recording_with_faults(tmp_path: Path) -> None:
    runs = []
    for i, seed in enumerate((5, 5, 6)):
        code, out, rec = run_faults(tmp_path / str(i), NOISY, "--seed", str(seed), duration_s=1.2, checks=[])
        assert code == 0, out
        runs.append(rec)
    a, b, c = (_poses(r) for r in runs)
    assert a == b and a != c
    ev = [[{k: v for k, v in d.items()} for d in fault_events(r)] for r in runs]
    assert ev[0] == ev[1] and ev[0] != ev[2]
    raw = [
        [
            (t, d["data"])
            for t, d in read_json(r, "/bus/mavlink/raw")
            if d["direction"] == "plant->ctrl" and d["msg"] != "SYSTEM_TIME"
        ]  # the tick carries wall time
        for r in runs[:2]
    ]
    assert raw[0] == raw[1]  # byte for byte, corruption included


def test_a_fault_that_did_nothing_fails_the_run(tmp_path: Path) -> None:
    faults = [
        # 'slow' at the channel's own rate suppresses nothing
        {
            "name": "idle",
            "target": "mocap",
            "type": "slow",
            "params": {"rate_hz": 100},
            "trigger": {"kind": "time", "t_s": 0.2},
        },
        # the hover never comes within 5 cm of the wall
        {
            "name": "unreached",
            "target": "mocap",
            "type": "off",
            "trigger": {"kind": "distance", "below_m": 0.05},
        },
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=1.0, checks=[])
    assert code == 1, out
    ((_, v),) = read_json(rec, "/test/verdict")
    reason = str(v["reason"])
    assert reason.startswith("check fault_took_effect failed: measured 2 faults")
    assert "idle: started at 0.200 s but did nothing (frames_suppressed=0)" in reason
    assert "unreached: never triggered (distance < 0.05 m)" in reason


def test_thrust_loss_gust_and_wall_turbulence_act_on_the_plant(tmp_path: Path) -> None:
    faults = [
        {
            "name": "rotor",
            "target": "rotor0",
            "type": "thrust_loss",
            "params": {"fraction": 0.3},
            "trigger": {"kind": "time", "t_s": 0.5},
            "end": {"kind": "duration", "s": 0.5},
        },
        {
            "name": "gust",
            "target": "world",
            "type": "gust",
            "params": {"force_n": [0, 1.0, 0], "rise_s": 0.0},
            "trigger": {"kind": "time", "t_s": 1.0},
            "end": {"kind": "duration", "s": 1.0},
        },
        {
            "name": "turb",
            "target": "world",
            "type": "wall_turbulence",
            "params": {"range_m": 2.0},
            "trigger": {"kind": "time", "t_s": 0.5},
        },
    ]
    code, out, rec = run_faults(
        tmp_path, faults, duration_s=2.2, checks=[{"type": "max_tilt", "bound_deg": 15}]
    )
    assert code == 0, out
    act = {t: d["rotor_thrust_n"] for t, d in read_json(rec, "/sim/actuator_applied")}
    # At the step it starts rotor 0 delivers 70 % of its lag state; then the attitude loop asks it for more.
    assert act[500_000][0] == pytest.approx(0.7 * act[490_000][0], rel=0.02)
    r_in = np.array([act[t][0] for t in act if 0.5e6 <= t < 1.0e6])
    removed = summary_of(rec, "rotor")["counters"]["thrust_removed_ns"]
    assert removed == pytest.approx(0.3 / 0.7 * r_in.mean() * 0.5, rel=0.05)
    assert summary_of(rec, "gust")["counters"]["impulse_ns"] == pytest.approx(1.0, rel=0.01)
    assert summary_of(rec, "turb")["counters"]["impulse_ns"] > 0
    y = {t: d["pos"][1] for t, d in read_json(rec, "/sim/truth/state")}
    assert abs(y[1_000_000]) < 0.01 and y[2_000_000] > y[1_000_000] + 0.005  # pushed along +y
