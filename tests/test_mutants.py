"""``hil bench mutants`` resumes (#19): a bench killed midway loses only its runs in flight, a rerun runs the
rest once each, a torn last line of runs.jsonl is cut off, a changed code version runs again."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hil.mutants import bench_mutants, read_runs
from tests.conftest import REPO, SCENARIOS

pytestmark = pytest.mark.timeout(600)

#: a plan of 6 real runs cut to 0.3 s of sim: 30 mutants of hover and of write_asl, seed 0 (6 and 1 load,
#: two of hover's alike)
N, SEED, RUN_S, PLANNED = 30, 0, 0.3, 6


def _argv(scenarios: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "hil.cli",
        "bench",
        "mutants",
        "--scenarios",
        str(scenarios),
        "--n",
        str(N),
        "--seed",
        str(SEED),
        "--run",
        "-1",
        "--run-s",
        str(RUN_S),
        "--jobs",
        "1",
        "--run-cpu-s",
        "120",
        "--out",
        str(out),
        "--json",
        *extra,
    ]


def _bench(scenarios: Path, out: Path, *extra: str) -> dict[str, Any]:
    done = subprocess.run(
        _argv(scenarios, out, *extra), cwd=REPO, capture_output=True, text=True, timeout=500
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return dict(json.loads(done.stdout))


def _lines(out: Path) -> list[dict[str, Any]]:
    return [json.loads(t) for t in (out / "mutants" / "runs.jsonl").read_text().splitlines()]


def _outcome(line: dict[str, Any]) -> tuple[Any, ...]:
    return (
        line["exit_code"],
        line["passed"],
        line["sim_time_s"],
        tuple((c["name"], c["passed"], c.get("evaluated")) for c in line["checks"]),
    )


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("scenarios")
    for name in ("hover.yaml", "write_asl.yaml"):
        shutil.copy(SCENARIOS / name, d / name)
    return d


@pytest.fixture(scope="module")
def reference(scenarios: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The plan run whole, in this process, without a kill."""
    out = tmp_path_factory.mktemp("reference")
    res = bench_mutants(
        sorted(scenarios.glob("*.yaml")), N, SEED, run=-1, run_s=RUN_S, out=out / "mutants", run_cpu_s=120
    )
    return out, res


@pytest.mark.scenario
def test_the_bench_counts_what_escapes_loads_and_runs(reference: tuple[Path, dict[str, Any]]) -> None:
    _, res = reference
    t = res["total"]
    assert t["mutants"] == 2 * N and t["refused"] + t["loaded"] == 2 * N and t["refused"] > 0
    assert (t["tracebacks"], t["hangs"], t["multi_line_errors"]) == (0, 0, 0), t["examples"]
    assert res["per_scenario"]["write_asl"]["loaded"] > 0  # runs drawn from both scenarios
    assert res["planned"] == PLANNED and res["duplicates"] == t["loaded"] - PLANNED
    assert (res["ran"], res["resumed"], res["remaining"]) == (PLANNED, 0, 0)
    assert t["runs"] == PLANNED and (t["run_errors"], t["run_hangs"], t["false_passes"]) == (0, 0, 0), t
    assert t["run_passed"] + t["run_failed"] + t["run_refused"] == PLANNED
    assert sum(t["run_exit_codes"].values()) == PLANNED
    assert len(t["run_cpu_s"]) == PLANNED and all(c > 0 for c in t["run_cpu_s"])
    assert res["run_cpu"]["runs"] == PLANNED and res["run_cpu"]["max_s"] < 120


@pytest.mark.scenario
def test_a_killed_bench_resumes_and_runs_every_planned_run_once(
    scenarios: Path, reference: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    ref_out, ref = reference
    out = tmp_path / "out"
    progress = out / "mutants" / "runs.jsonl"
    # SIGKILL the bench (its workers, zygotes and controllers with it) once its first run is in the file
    proc = subprocess.Popen(
        _argv(scenarios, out),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 400
        while not (progress.exists() and progress.read_bytes().count(b"\n") >= 1):
            assert proc.poll() is None and time.monotonic() < deadline, "the bench ended before its first run"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    before = _lines(out)
    assert 1 <= len(before) < PLANNED, len(before)  # killed midway
    # a kill while a line was being written leaves it torn: the next bench cuts it off
    with open(progress, "a") as f:
        f.write(json.dumps(before[0])[:40])
    k = len(before)
    first = _bench(scenarios, out, "--max-runs", "2")  # a bounded slice
    sliced = min(2, PLANNED - k)
    assert (first["resumed"], first["ran"], first["remaining"]) == (k, sliced, PLANNED - k - sliced)
    assert first["total"]["runs"] == k + sliced
    rest = _bench(scenarios, out)
    assert (rest["resumed"], rest["ran"], rest["remaining"]) == (k + sliced, PLANNED - k - sliced, 0)
    lines = _lines(out)  # every line whole: the torn one is gone
    assert lines[: len(before)] == before  # what was done is kept as it was
    keys = [line["key"] for line in lines]
    ref_lines = {line["key"]: line for line in _lines(ref_out)}
    assert sorted(keys) == sorted(ref_lines) and len(set(keys)) == PLANNED  # each planned run exactly once
    assert {k: _outcome(line) for k, line in zip(keys, lines, strict=True)} == {
        k: _outcome(line) for k, line in ref_lines.items()
    }
    # the totals cover the whole file, resumed or run now, and equal the uninterrupted bench's
    for name in (
        "runs",
        "run_passed",
        "run_failed",
        "run_errors",
        "false_passes",
        "run_refused",
        "run_hangs",
    ):
        assert rest["total"][name] == ref["total"][name], name
    assert rest["total"]["run_exit_codes"] == ref["total"]["run_exit_codes"]
    assert sum(rest["total"]["run_exit_codes"].values()) == PLANNED
    again = _bench(scenarios, out, "--max-runs", "0")  # nothing left: the totals alone
    assert (again["resumed"], again["ran"], again["remaining"]) == (PLANNED, 0, 0)


@pytest.mark.scenario
def test_a_changed_code_version_runs_again(
    scenarios: Path, reference: tuple[Path, dict[str, Any]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hil.campaign.store as store
    import hil.mutants as mutants

    ref_out, ref = reference
    out = tmp_path / "mutants"
    out.mkdir()
    shutil.copy(ref_out / "mutants" / "runs.jsonl", out / "runs.jsonl")
    paths = sorted(scenarios.glob("*.yaml"))
    done = bench_mutants(paths, N, SEED, run=-1, run_s=RUN_S, out=out, run_cpu_s=120, max_runs=0)
    assert (done["resumed"], done["ran"], done["remaining"]) == (PLANNED, 0, 0)
    monkeypatch.setattr(store, "code_version", lambda: "0123456789abcdef")
    monkeypatch.setattr(mutants, "code_version", lambda: "0123456789abcdef")
    res = bench_mutants(paths, N, SEED, run=-1, run_s=RUN_S, out=out, run_cpu_s=120, max_runs=1)
    assert (res["resumed"], res["ran"], res["remaining"], res["other_lines"]) == (0, 1, PLANNED - 1, PLANNED)
    assert res["total"]["runs"] == 1  # the old version's runs are not counted
    new = _lines(out.parent)[-1]
    assert new["code_version"] == "0123456789abcdef" and new["key"] not in {
        line["key"] for line in _lines(ref_out)
    }


@pytest.mark.unit
def test_a_torn_last_line_is_cut_off_and_the_next_line_starts_clean(tmp_path: Path) -> None:
    path = tmp_path / "runs.jsonl"
    path.write_bytes(b'{"key": "a", "exit_code": 0}\n{"key": "b", "exit_code": 1}\n{"key": "c", "exi')
    with open(path, "a+b") as f:
        assert [line["key"] for line in read_runs(f)] == ["a", "b"]
        f.write(b'{"key": "c", "exit_code": 2}\n')
    with open(path, "a+b") as f:
        assert [line["key"] for line in read_runs(f)] == ["a", "b", "c"]
    assert path.read_bytes().count(b"\n") == 3


@pytest.mark.unit
def test_a_second_bench_on_the_same_file_or_a_negative_slice_is_refused_with_one_line(
    scenarios: Path, tmp_path: Path
) -> None:
    import fcntl

    out = tmp_path / "out"
    (out / "mutants").mkdir(parents=True)
    with open(out / "mutants" / "runs.jsonl", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        done = subprocess.run(
            _argv(scenarios, out, "--max-runs", "0"),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert done.returncode == 2
    err = done.stderr.strip()
    assert "\n" not in err and err.endswith("runs.jsonl: another hil bench mutants is writing it"), err
    bad = subprocess.run(
        _argv(scenarios, out, "--max-runs", "-1"), cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert bad.returncode == 2 and bad.stderr.strip() == "error: --max-runs: must be 0 or more (got -1)"
