"""Hostile scenario input (issues #18, #19): every probe is exit 2 with one line naming the key, never a
traceback, a hang or a run; misspelt keys are named with the closest valid key; missions fit their duration."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.scenario import ScenarioError, load_scenario, parse_scenario
from tests.conftest import SCENARIOS, hil

pytestmark = pytest.mark.timeout(120)

M: dict[str, Any] = {"name": "x", "duration_s": 1, "mission": {"hover": {}}}


def _fault(trigger: dict[str, Any]) -> dict[str, Any]:
    return {**M, "faults": [{"target": "mocap", "type": "off", "trigger": trigger}]}


PROBES: list[tuple[str, dict[str, Any], str]] = [
    ("physics_hz 1e7", {**M, "rates": {"physics_hz": 1e7}}, "rates.physics_hz"),
    ("physics_hz 3 us", {**M, "rates": {"physics_hz": 300_000 / 1.0}}, "rates.physics_hz"),
    ("rate not a multiple", {**M, "rates": {"mocap_hz": 300}}, "mocap_hz: 300 Hz is not a whole multiple"),
    ("duration_s .inf", {**M, "duration_s": math.inf}, "duration_s: inf is not a finite number"),
    ("duration_s 2 days", {**M, "duration_s": 172_800}, "duration_s: Input should be less than or equal to 86400"),
    ("write.text 名前", {**M, "duration_s": 200, "mission": {"write": {"text": "名前"}}}, "'名前' not in the glyph set"),
    ("font nofont", {**M, "duration_s": 200, "mission": {"write": {"text": "A", "font": "nofont"}}}, "mission.write.font"),
    ("gcs.wait_s .inf", {**M, "gcs": {"wait_s": math.inf}}, "gcs.wait_s: inf is not a finite number"),
    ("gcs.max_rtf 1e-300", {**M, "gcs": {"max_rtf": 1e-300}}, "gcs.max_rtf: Input should be greater than or equal to 0.01"),
    ("trigger t_s .inf", _fault({"kind": "time", "t_s": math.inf}), "faults.0.trigger.t_s: inf is not a finite number"),
    ("random to_s .inf", _fault({"kind": "random", "to_s": math.inf}), "faults.0.trigger.to_s: inf is not a finite number"),
    ("random to_s 2 days", _fault({"kind": "random", "to_s": 172_800}), "faults.0.trigger.to_s: 172800 s is longer than a day"),
    ("start z 1e300", {**M, "start": {"pos": [0.5, 0, 1e300]}}, "start.pos.2: 1e+300 is out of range"),
    ("start z 1e5", {**M, "start": {"pos": [0.5, 0, 1e5]}}, "start.pos.2: Input should be less than or equal to 1000"),
    ("NaN slide waypoint", {**M, "duration_s": 100, "mission": {"slide": {"waypoints": [[0, math.nan]]}}}, "mission.slide.waypoints.0.1: nan is not a finite number"),
    ("name with NUL", {**M, "name": "a\x00b"}, "name: expected a name"),
    ("300-char name", {**M, "name": "n" * 300}, "name: expected a name"),
    ("../.. name", {**M, "name": "../.."}, "name: expected a name"),
    ("check name with /", {**M, "checks": [{"type": "max_tilt", "name": "a/b"}]}, "checks.0.max_tilt.name: expected a name"),
    ("controller with NUL", {**M, "controller": "a\x00b"}, "controller"),
    ("seed -1", {**M, "seed": -1}, "seed: Input should be greater than or equal to 0"),
    ("seed 2**64", {**M, "seed": 2**64}, "seed"),
    ("scan of 1e6 lines", {**M, "duration_s": 100, "mission": {"scan": {"line_spacing_m": 0.005, "z_m": [-900, 900]}}}, "scan lines (expected at most 1000)"),
    ("100k-entry list", {**M, "checks": [{"type": "max_tilt"}] * 100_001}, "checks: 100001 entries"),
    ("huge string", {**M, "description": "d" * 100_000}, "description: a string of 100000 characters"),
    ("huge fault param", {**M, "faults": [{"target": "mocap", "type": "off", "trigger": {"kind": "time", "t_s": 1}, "params": {"x": 1e300}}]}, "faults.0.params.x: 1e+300 is out of range"),
    ("misspelt key", {"name": "x", "duration_s": 1, "misson": {"hover": {}}}, "misson: unknown key (did you mean 'mission'?"),
]  # fmt: skip


@pytest.mark.parametrize(("data", "expected"), [p[1:] for p in PROBES], ids=[p[0] for p in PROBES])
def test_probe_is_one_line_naming_the_key(data: dict[str, Any], expected: str) -> None:
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data, "s.yaml")
    msg = str(e.value)
    assert msg.startswith("s.yaml: ") and expected in msg and "\n" not in msg, msg


def test_misspelt_key_is_named_first() -> None:
    with pytest.raises(ScenarioError) as e:
        parse_scenario({"name": "x", "duration_s": 1, "misson": {"hover": {}}}, "s.yaml")
    assert str(e.value).startswith("s.yaml: misson: unknown key (did you mean 'mission'?")


def test_3000_deep_list_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "deep.yaml"
    f.write_text(
        "name: x\nduration_s: 1\nmission: {hover: {}}\ndescription: " + "[" * 3000 + "]" * 3000 + "\n"
    )
    with pytest.raises(ScenarioError, match=r"deep\.yaml: nested deeper than 16 levels"):
        load_scenario(f)
    shallow = {**M, "description": [[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]}
    with pytest.raises(ScenarioError, match="nested deeper than 16 levels"):
        parse_scenario(shallow, "s.yaml")


def test_font_list_is_the_librarys() -> None:
    from HersheyFonts import HersheyFonts

    from hil.scenario import HERSHEY_FONTS

    assert tuple(HersheyFonts().default_font_names) == HERSHEY_FONTS


@pytest.mark.parametrize(
    ("mission", "ends_at"),
    [
        ({"dock": {"settle_s": 1.0, "approach_speed_m_s": 0.25}}, 7.2),
        ({"waypoints": {"waypoints": [[0.5, 0.0, 2.0]], "speed_m_s": 0.25}}, 4.0),
        ({"slide": {"waypoints": [[0.0, 1.0], [0.0, 0.5]]}}, None),
        ({"scan": {}}, None),
        ({"write": {"text": "HI"}}, None),
    ],
    ids=lambda v: next(iter(v)) if isinstance(v, dict) else str(v),
)
def test_mission_path_must_fit_its_duration(mission: dict[str, Any], ends_at: float | None) -> None:
    """Every mission kind with a moving reference: a duration shorter than its path is refused."""
    data = {"name": "x", "duration_s": 3.0, "mission": mission, "world": {"wall": {"x_m": 2.312}}}
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data, "s.yaml")
    msg = str(e.value)
    assert msg.startswith("s.yaml: duration_s: 3 s ends before the") and "expected duration_s >=" in msg
    need = float(msg.rsplit(">= ", 1)[1].rstrip(")"))
    if ends_at is not None:
        assert need == pytest.approx(ends_at, abs=0.1)
    assert parse_scenario({**data, "duration_s": need}, "s.yaml").duration_s == need


def test_shipped_wall_scan_draws_its_whole_path() -> None:
    from hil.mission import Mission

    sc = load_scenario(SCENARIOS / "wall_scan.yaml")
    end = Mission(sc).end_s()
    assert end is not None and end <= sc.duration_s


def test_hover_with_a_short_duration_still_loads() -> None:
    assert parse_scenario(M, "s.yaml").duration_s == 1


def _one_line_exit_2(r: Any, expected: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and expected in lines[0], r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--seed", "-1"], "--seed: -1 is out of range"),
        (["--jobs", "0"], "--jobs: 0"),
        (["--jobs", "-3"], "--jobs: -3"),
        (["--jobs", "2", "--gcs-port", "14551"], "--gcs-port 14551: 2 runs in parallel cannot share"),
    ],
)
def test_bad_flags_exit_2_one_line(tmp_path: Path, flags: list[str], expected: str) -> None:
    hover = str(SCENARIOS / "hover.yaml")
    r = hil("run", hover, hover, "--out", str(tmp_path / "out"), *flags)
    _one_line_exit_2(r, expected)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_seed_minus_one_in_yaml_exits_2(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    data = yaml.safe_load((SCENARIOS / "hover.yaml").read_text())
    f.write_text(yaml.safe_dump({**data, "seed": -1}))
    _one_line_exit_2(
        hil("run", str(f), "--out", str(tmp_path)), "seed: Input should be greater than or equal to 0"
    )


def test_missing_controller_leaves_no_file_in_out(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = hil("run", str(SCENARIOS / "hover.yaml"), "--controller", "does-not-exist", "--out", str(out))
    _one_line_exit_2(r, "--controller: 'does-not-exist' is not a registered law nor a program")
    assert not out.exists() or not list(out.iterdir())
