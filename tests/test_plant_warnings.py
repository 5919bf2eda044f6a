"""#19 "False PASS": MuJoCo's warnings (an unstable state it silently resets, a full contact buffer) end
the run with "simulation unstable at t=..." (exit 1) and a /log line, instead of a run that passes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log

from hil.plant import Plant, VehicleParams, World
from hil.record import read_json, read_proto
from hil.runner import Runner
from hil.scenario import parse_scenario

pytestmark = pytest.mark.timeout(120)


def test_plant_reports_the_silent_reset_of_an_unstable_state() -> None:
    p = Plant(World(), VehicleParams(), 1000)
    p.reset(np.array([0.5, 0.0, 1.0]))
    for _ in range(50):
        p.step()
        assert p.new_warning() is None  # a sane hover warns nothing
    p.data.qpos[2] = -1e9  # what `start: {pos: [0.5, 0, -1e9]}` did before the scenario bounds
    p.step()
    msg = p.new_warning()
    assert msg is not None and msg.startswith("simulation unstable at t=0.051 s: MuJoCo mjWARN_BADQACC")
    assert abs(p.data.qpos[2]) < 10  # MuJoCo had put the vehicle back at its model pose, silently
    p.step()
    assert p.new_warning() is not None  # and it stays reported: mjData.time no longer follows the plant


def test_unstable_run_ends_with_that_verdict_and_a_log_line(tmp_path: Path) -> None:
    sc = parse_scenario(
        {"name": "unstable", "duration_s": 2, "mission": {"hover": {}}, "gcs": {"port": None}}
    )
    runner = Runner(sc, tmp_path)

    def blow_up(r: Runner) -> None:
        if r.plant.t_us == 500_000:
            r.plant.data.qpos[2] = -1e9

    runner.step_hooks.append(blow_up)
    res = runner.run()
    assert not res.verdict.passed and res.verdict.exit_code == 1
    assert res.verdict.reason.startswith("simulation unstable at t=0.501 s: MuJoCo mjWARN_BADQACC")
    assert res.sim_time_s == pytest.approx(0.501, abs=0.002)  # the run stopped there
    logs = [(m.level, m.message) for _, m in read_proto(res.recording, "/log", Log)]
    assert (Log.ERROR, res.verdict.reason) in logs
    assert read_json(res.recording, "/test/verdict")[-1][1]["reason"] == res.verdict.reason


def test_steps_run_back_to_back_stop_at_the_reset() -> None:
    """Plant.advance(n) (the runner's quiet steps) stops right after the step MuJoCo reset, so the
    warning names the same time as with single steps."""
    p = Plant(World(), VehicleParams(), 1000)
    p.reset(np.array([0.5, 0.0, 1.0]))
    assert p.advance(50) == 50 and p.new_warning() is None
    p.data.qpos[2] = -1e9
    assert p.advance(100) == 1
    msg = p.new_warning()
    assert msg is not None and msg.startswith("simulation unstable at t=0.051 s: MuJoCo mjWARN_BADQACC")
