"""Scenario mutants under hypothesis (#19): a few hundred hostile variations of the shipped scenarios load
into a Scenario or raise ScenarioError with one line; nothing else escapes (no traceback, no hang)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.mutants import HOSTILE, leaf_paths, set_at
from hil.scenario import Scenario, ScenarioError, parse_scenario
from tests.conftest import SCENARIOS

pytestmark = pytest.mark.timeout(600)

BASES = {p.stem: yaml.safe_load(p.read_text()) for p in sorted(SCENARIOS.glob("*.yaml"))}

values = st.one_of(
    st.sampled_from(HOSTILE),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=80),
    st.booleans(),
    st.none(),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.dictionaries(st.text(max_size=8), st.integers(), max_size=3),
)


@st.composite
def mutant(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    name = draw(st.sampled_from(sorted(BASES)))
    data = copy.deepcopy(BASES[name])
    for _ in range(draw(st.integers(1, 3))):
        paths = leaf_paths(data)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        if draw(st.integers(0, 9)) == 0:
            set_at(data, path, None, delete=True)
        else:
            set_at(data, path, draw(values))
    return name, data


@settings(
    max_examples=300,
    derandomize=True,  # seeded: the same mutants on every CI run
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mutant())
def test_mutant_loads_or_is_one_line(m: tuple[str, dict[str, Any]]) -> None:
    name, data = m
    try:
        sc = parse_scenario(data, f"{name}.yaml")
    except ScenarioError as exc:
        msg = str(exc)
        assert msg.startswith(f"{name}.yaml: ") and "\n" not in msg and len(msg) < 2000, msg
        return
    assert isinstance(sc, Scenario)


@pytest.mark.scenario  # two runs on the worker pool
def test_a_run_over_its_cpu_bound_is_ended_and_reported_and_the_pool_carries_on(tmp_path: Path) -> None:
    # hil bench mutants runs every loaded mutant for real: one that spins must not stall the bench
    from hil.scenario import load_scenario
    from hil.workers import Job, WorkerPool
    from tests.conftest import write_scenario

    short = load_scenario(write_scenario(tmp_path / "short.yaml", duration_s=0.2, gcs={"port": 0}))
    long = load_scenario(write_scenario(tmp_path / "long.yaml", duration_s=600, gcs={"port": 0}))
    jobs = [Job(long, tmp_path, cpu_limit_s=1), Job(short, tmp_path, cpu_limit_s=60)]
    with WorkerPool(1) as pool:
        got = dict(pool.imap_unordered(jobs))
        assert pool.replaced == 0  # the same worker ran the next job
    assert got[0].reason.startswith("interrupted by SIGXCPU at t="), got[0].reason
    assert got[0].exit_code == 1 and 0 < got[0].sim_time_s < 600
    assert Path(got[0].recording).exists()  # finished, with its verdict
    assert got[1].passed and 0 < got[1].cpu_s < 60, got[1]
