"""``hil bench run --json``: the stage split and the machine reference of a real (short) run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.bench_run import STAGES
from tests.conftest import hil, write_scenario

pytestmark = pytest.mark.scenario


@pytest.mark.timeout(300)
def test_bench_run_json_splits_the_loop_by_stage(tmp_path: Path) -> None:
    sc = write_scenario(tmp_path / "hover1.yaml", duration_s=1)
    r = hil(
        "bench",
        "run",
        "--scenario",
        str(sc),
        "--repeat",
        "1",
        "--json",
        "--out",
        str(tmp_path / "o"),
        timeout=280,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout)
    assert res["passed"] and res["sim_time_s"] == 1.0 and len(res["runs"]) == 1
    split = res["stage_split"]
    assert split["unmeasured"] == [], "a stage's function moved: update hil.bench_run.STAGES"
    assert set(split["ms_per_tick"]) == {*STAGES, "other"}
    assert split["ticks"] == 50  # 1 s at 50 Hz
    assert all(v >= 0 for v in split["ms_per_tick"].values())
    # exclusive times: the stages and "other" add up to the loop's wall time
    total = sum(split["ms_per_tick"].values()) * split["ticks"] / 1e3
    assert total == pytest.approx(split["loop_wall_s"], rel=0.02)
    # quiet steps run back to back (Plant.advance): a physics call per event, not per step
    assert 50 <= split["calls"]["physics"] < 1000
    cpu = res["runs"][0]["loop_cpu_s"]
    assert set(cpu) == {"harness", "controller", "recorder"}
    assert cpu["harness"] > 0 and cpu["controller"] > 0 and cpu["recorder"] >= 0
    assert res["loop_cpu_per_sim_s_median"]["harness"] == pytest.approx(cpu["harness"])  # 1 run of 1 s
    ref = res["machine_reference"]
    assert ref["python_loop_s"] > 0 and ref["mujoco_5000_steps_s"] > 0 and ref["cpus"] >= 1
    assert res["loop_realtime_factor_median"] > 0 and res["command_realtime_factor_median"] > 0
    assert res["loop_realtime_factor_median"] >= res["command_realtime_factor_median"]
