"""The scenario pre-check (hil.precheck): its table is current, and whatever it rejects, pydantic's
validation rejects with the identical line ("(+N more)" and did-you-mean included)."""

from __future__ import annotations

import copy
import random
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.mutants import leaf_paths, mutants, set_at
from hil.precheck import TABLE_PATH, ScenarioError, build_table, check_shape, dump_table, precheck
from hil.scenario import parse_scenario
from tests.conftest import SCENARIOS

pytestmark = pytest.mark.unit

BASES: dict[str, dict[str, Any]] = {
    p.stem: yaml.safe_load(p.read_text()) for p in sorted(SCENARIOS.glob("*.yaml"))
}


def _precheck_line(data: Any) -> str | None:
    """The pre-check's line for ``data``, None when it lets the file through."""
    if not isinstance(data, dict) or check_shape(data) is not None:
        return None
    try:
        precheck(data, "s.yaml")
    except ScenarioError as exc:
        return str(exc)
    return None


def _pydantic_line(data: Any) -> str | None:
    try:
        parse_scenario(data, "s.yaml")
    except ScenarioError as exc:
        return str(exc)
    return None


def test_table_is_current() -> None:
    assert TABLE_PATH.read_text() == dump_table(build_table()), "stale: run python -m hil.precheck --write"


@pytest.mark.parametrize(
    ("edit", "line"),
    [
        (
            {"misson": {"hover": {}}},
            "s.yaml: misson: unknown key (did you mean 'mission'? expected one of: name, description, seed, "
            "duration_s, world, vehicle, start, mission, controller, controller_model, clock, rates, noise, "
            "checks, faults, gcs, links, excitation) (+1 more)",
        ),
        (
            {"noise": {"mocap_pos_m": 5}},
            "s.yaml: noise.mocap_pos_m: Input should be less than or equal to 1 (got 5)",
        ),
        ({"mission": {"hover": {}, "dokc": {}}}, "s.yaml: mission.dokc: unknown key (did you mean 'dock'? "),
        ({"duration_s": 0, "start": {"pos": [0, 0, 5000]}}, "s.yaml: duration_s: Input should be greater "),
        (
            {"checks": [{"type": "max_tilt", "bound_dge": 3}]},
            "s.yaml: checks.0.max_tilt.bound_dge: unknown key",
        ),
    ],
)
def test_common_bad_input_is_rejected_by_the_precheck_with_pydantics_line(
    edit: dict[str, Any], line: str
) -> None:
    data = {"name": "x", "seed": 1, "duration_s": 1, "mission": {"hover": {}}}
    if "misson" in edit:
        del data["mission"]
    data.update(edit)
    got = _precheck_line(data)
    assert got is not None and got.startswith(line), got
    assert got == _pydantic_line(data)


def test_a_file_the_precheck_cannot_judge_goes_to_pydantic() -> None:
    # a string failing its pattern, a fault's type (a field validator), a write mission's glyph check
    fault = {"target": "imu", "type": "dropout", "trigger": {"kind": "at_time", "t_s": 1}}
    for data in (
        {"name": "a/b", "duration_s": 1, "mission": {"hover": {}}, "noise": {"tactile_n": -1}},
        {
            "name": "x",
            "duration_s": 1,
            "mission": {"hover": {}},
            "noise": {"tactile_n": -1},
            "faults": [fault],
        },
        {"name": "x", "duration_s": 1, "mission": {"write": {"text": "é"}}, "noise": {"tactile_n": -1}},
    ):
        assert _precheck_line(data) is None
        assert _pydantic_line(data) is not None


def test_every_mutant_the_precheck_rejects_gets_pydantics_line() -> None:
    rejected = 0
    for k, base in enumerate(BASES.values()):
        for data in mutants(base, 60, seed=k):
            got = _precheck_line(data)
            if got is not None:
                rejected += 1
                assert got == _pydantic_line(data), data
    assert rejected >= 30  # the mutants' misspelt and deleted keys and hostile numbers reach it


_NUMBERS = st.one_of(
    st.integers(-(10**9), 10**9),
    st.floats(-1e9, 1e9, allow_nan=False),
    st.sampled_from([0, 0.0, -1, 1e-9, 1.5, 100, 1000.5, 65536, 86400.5]),
)


@st.composite
def _edited(draw: st.DrawFn) -> dict[str, Any]:
    """A shipped scenario with 1-4 edits of the kinds the pre-check judges: a misspelt or deleted key,
    a number (anywhere a number is), an added key."""
    data = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    rng = random.Random(draw(st.integers(0, 2**32)))
    for _ in range(draw(st.integers(1, 4))):
        paths = leaf_paths(data)
        path = rng.choice(paths)
        parent: Any = data
        for key in path[:-1]:
            parent = parent[key]
        op = draw(st.sampled_from(["number", "number", "misspell", "delete", "add"]))
        value = parent[path[-1]]
        if op == "number" and isinstance(value, int | float) and not isinstance(value, bool):
            set_at(data, path, draw(_NUMBERS))
        elif op == "misspell" and isinstance(parent, dict):
            key = str(path[-1])
            i = rng.randrange(len(key))
            parent[key[:i] + key[i + 1 :] if len(key) > 1 else key + "s"] = parent.pop(key)
        elif op == "delete":
            set_at(data, path, None, delete=True)
        elif op == "add" and isinstance(value, dict):
            value[draw(st.sampled_from(["x", "mass", "pos", "tol", "speed"]))] = draw(_NUMBERS)
    return data


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(_edited())
def test_property_precheck_rejections_equal_pydantics(data: dict[str, Any]) -> None:
    got = _precheck_line(data)
    if got is not None:
        assert got == _pydantic_line(data)


def test_precheck_judges_most_shipped_scenarios() -> None:
    """Not vacuous: shipped scenarios with one number pushed out of its range are rejected by the
    pre-check itself, except those with keys it leaves to pydantic (faults, an excitation, a write
    mission's glyphs, a CAN group given)."""
    judged = []
    for name, base in BASES.items():
        data = copy.deepcopy(base)
        data.setdefault("noise", {})["gyro_rad_s"] = 11
        got = _precheck_line(data)
        if got is not None:
            assert got == _pydantic_line(data)
            judged.append(name)
    assert len(judged) >= 8, judged
