"""Fault declarations: validation (exit 2 naming the valid targets/types), params, YAML quirks."""

from __future__ import annotations

from pathlib import Path

import pytest

from faults.spec import TARGETS, FaultSpec
from hil.scenario import ScenarioError, parse_scenario
from tests.conftest import hil, write_scenario

pytestmark = pytest.mark.timeout(60)

MOCAP_OFF = {"target": "mocap", "type": "off", "trigger": {"kind": "time", "t_s": 1.0}}


def test_unknown_target_exits_2_naming_the_valid_ones(tmp_path: Path) -> None:
    bad = {**MOCAP_OFF, "target": "lidar"}
    path = write_scenario(tmp_path / "bad.yaml", faults=[bad])
    r = hil("run", str(path), "--out", str(tmp_path), "-q")
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1
    assert "faults.0" in err and "'lidar'" in err
    for t in TARGETS:
        assert t in err
    assert not list(tmp_path.glob("*.mcap"))


def test_unknown_type_exits_2_naming_the_valid_ones(tmp_path: Path) -> None:
    bad = {**MOCAP_OFF, "type": "exploded"}
    path = write_scenario(tmp_path / "bad.yaml", faults=[bad])
    r = hil("run", str(path), "--out", str(tmp_path), "-q")
    assert r.returncode == 2
    err = r.stderr
    assert "'exploded'" in err and "target 'mocap'" in err
    for t in ("off", "stuck", "garbage", "wrong", "slow", "delayed", "intermittent", "drift"):
        assert t in err
    # A link type is not a sensor type.
    with pytest.raises(ScenarioError, match="unknown fault type 'loss' for target 'mocap'"):
        parse_scenario(yaml_data([{**MOCAP_OFF, "type": "loss"}]))


def yaml_data(faults: list[dict[str, object]]) -> dict[str, object]:
    return {"name": "x", "duration_s": 1, "mission": {"hover": {}}, "faults": faults}


def test_params_trigger_and_end_are_validated() -> None:
    with pytest.raises(ScenarioError, match="params of corruption"):
        parse_scenario(
            yaml_data([{**MOCAP_OFF, "target": "mavlink", "type": "corruption", "params": {"rate": 1}}])
        )
    with pytest.raises(ScenarioError, match="trigger"):
        parse_scenario(yaml_data([{**MOCAP_OFF, "trigger": {"kind": "sunrise"}}]))
    with pytest.raises(ScenarioError, match="end"):
        parse_scenario(yaml_data([{**MOCAP_OFF, "end": {"kind": "duration"}}]))
    sc = parse_scenario(
        yaml_data([{**MOCAP_OFF, "target": "mavlink", "type": "corruption", "params": {"byte_rate": 0.01}}])
    )
    assert sc.faults[0].parsed_params().byte_rate == 0.01


def test_yaml_bare_off_is_the_off_type(tmp_path: Path) -> None:
    import yaml

    data = yaml.safe_load("target: mocap\ntype: off\ntrigger: {kind: time, t_s: 0}\n")
    assert data["type"] is False  # YAML 1.1
    assert FaultSpec.model_validate(data).type == "off"
