"""hil.scenario: every shipped scenario loads; bad input gives one line naming file, key, expectation."""

from pathlib import Path

import pytest

from hil.scenario import ScenarioError, load_scenario, parse_scenario
from tests.conftest import SCENARIOS, hil

MINIMAL = {"name": "x", "duration_s": 1, "mission": {"hover": {}}}


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path: Path) -> None:
    assert load_scenario(path).name


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (
            {**MINIMAL, "duraton_s": 3},
            "duraton_s: unknown key (did you mean 'duration_s'? expected one of: name, description, seed, duration_s",
        ),
        ({**MINIMAL, "duration_s": "long"}, "duration_s: Input should be a valid number"),
        (
            {**MINIMAL, "mission": {"dock": {"speed": 1}}},
            "mission.dock.speed: unknown key (expected one of: approach_speed_m_s",
        ),
        ({**MINIMAL, "checks": [{"type": "max_tilt", "bound": 3}]}, "checks.0.max_tilt.bound: unknown key"),
        ({**MINIMAL, "checks": [{"type": "nope"}]}, "checks.0: Input tag 'nope'"),
        ({"name": "x", "mission": {"hover": {}}}, "duration_s: required key is missing"),
        ([1, 2], "top level: expected a mapping"),
    ],
)
def test_bad_input_is_one_clear_line(data: object, expected: str) -> None:
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data, "s.yaml")
    msg = str(e.value)
    assert msg.startswith("s.yaml: ") and expected in msg and "\n" not in msg


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("name: x\nduration_s: 1\nmission: {hover: {}}\nseeed: 3\n", "seeed: unknown key"),
        ("name: x\nduration_s: [1]\nmission: {hover: {}}\n", "duration_s: Input should be a valid number"),
        ("name: x\nduration_s: 1\nmission: {hover: {}\n", "not valid YAML"),
        (
            "name: x\nduration_s: 1\nmission: {hover: {}}\ncontroller: no-such-controller-binary\n",
            "controller: 'no-such-controller-binary' is not a registered law nor a program",
        ),
    ],
)
def test_hil_run_exits_2_on_bad_input(tmp_path: Path, content: str, expected: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(content)
    r = hil("run", str(f), "--out", str(tmp_path))
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and expected in lines[0]
    assert not list(tmp_path.glob("*.mcap"))


@pytest.mark.timeout(60)
def test_hil_run_missing_file_exits_2(tmp_path: Path) -> None:
    r = hil("run", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2
    assert "nope.yaml: file not found" in r.stderr
