"""Warm worker processes (hil.workers) and ``hil run DIR --jobs N`` on them: real runs, real processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from hil.runner import run
from hil.scenario import parse_scenario
from hil.workers import Job, WorkerPool
from tests.conftest import HOVER_1S, sigint_default


def _measured(checks: list[dict]) -> list[tuple[str, float, bool]]:
    return [(c["name"], c["measured"], c["passed"]) for c in checks]


@pytest.mark.timeout(600)
def test_pool_runs_match_direct_runs_seed_for_seed(tmp_path: Path) -> None:
    sc = parse_scenario(HOVER_1S)
    jobs = [Job(sc, tmp_path / "pool", seed=s) for s in (1, 2, 3)]
    with WorkerPool(2) as pool:
        got = dict(pool.imap_unordered(jobs))
    assert sorted(got) == [0, 1, 2]
    for i, s in enumerate((1, 2, 3)):
        direct = run(sc, tmp_path / "direct", seed=s)
        assert got[i].passed == direct.verdict.passed
        assert _measured(got[i].checks) == _measured([c.as_dict() for c in direct.verdict.checks])
        assert Path(got[i].recording).exists()
    # different seeds, different noise: the runs really were distinct
    assert _measured(got[0].checks) != _measured(got[1].checks)


@pytest.mark.timeout(600)
def test_dead_worker_is_reported_and_replaced(tmp_path: Path) -> None:
    ok = parse_scenario(HOVER_1S)
    # The controller's parent is the worker running the run: killing it is a worker dying mid-run.
    killer = parse_scenario({**HOVER_1S, "controller": ["sh", "-c", "kill -9 $PPID; sleep 5"]})
    jobs = [
        Job(killer, tmp_path),
        Job(ok, tmp_path, seed=1),
        Job(killer, tmp_path),
        Job(ok, tmp_path, seed=2),
    ]
    pool = WorkerPool(1)
    with pool:
        got = dict(pool.imap_unordered(jobs))
    assert sorted(got) == [0, 1, 2, 3]
    for i in (0, 2):
        assert not got[i].passed
        assert got[i].reason == "worker died (signal 9) during the run"
    for i in (1, 3):
        assert got[i].passed, got[i].reason
    assert pool.replaced == 2


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.timeout(600)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_jobs_interrupted_ends_clean(tmp_path: Path, sig: signal.Signals) -> None:
    suite = tmp_path / "suite"
    suite.mkdir()
    for i in range(4):
        (suite / f"h{i}.yaml").write_text(yaml.safe_dump({**HOVER_1S, "name": f"h{i}", "duration_s": 30.0}))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", str(suite), "--jobs", "2", "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=sigint_default,  # as a terminal's foreground job: a background pytest ignores SIGINT
    )
    # wait until both workers are inside a run (each run's recording is open), then signal
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and len(list((tmp_path / "out").glob("*.mcap.partial"))) < 2:
        time.sleep(0.2)
    if len(list((tmp_path / "out").glob("*.mcap.partial"))) < 2:
        proc.kill()
        pytest.fail("the suite's runs never started")
    time.sleep(1.0)
    kids = _descendants(proc.pid)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "interrupted"
    limit = time.monotonic() + 30
    while time.monotonic() < limit and any(_alive(p) for p in kids):
        time.sleep(0.2)
    assert not [p for p in kids if _alive(p)], "processes left behind"
    assert not list((tmp_path / "out").glob("*.partial"))  # the interrupted runs finished their files


@pytest.mark.timeout(900)
def test_run_dir_jobs2_same_verdicts_and_values_as_jobs1(tmp_path: Path) -> None:
    suite = tmp_path / "suite"
    suite.mkdir()
    for i, seed in enumerate((4, 5, 6)):
        (suite / f"h{i}.yaml").write_text(yaml.safe_dump({**HOVER_1S, "name": f"h{i}", "seed": seed}))
    res = {}
    for jobs in (1, 2):
        rj = tmp_path / f"r{jobs}.json"
        cp = subprocess.run(
            [
                sys.executable,
                "-m",
                "hil.cli",
                "run",
                str(suite),
                "--jobs",
                str(jobs),
                "-q",
                "--out",
                str(tmp_path / f"o{jobs}"),
                "--result-json",
                str(rj),
            ],
            capture_output=True,
            text=True,
            env={**os.environ, "COLUMNS": "200"},
        )
        assert cp.returncode == 0, cp.stderr
        import json

        res[jobs] = json.loads(rj.read_text())
    assert [e["scenario"] for e in res[1]] == [e["scenario"] for e in res[2]] == ["h0", "h1", "h2"]
    for a, b in zip(res[1], res[2], strict=True):
        assert a["passed"] == b["passed"]
        assert _measured(a["checks"]) == _measured(b["checks"])


@pytest.mark.timeout(900)
def test_zygote_controller_gives_the_same_run_as_a_fresh_controller_process(tmp_path: Path) -> None:
    from hil.record.reader import load

    # a wide start-up timeout: the fresh process builds the law before its first HEARTBEAT (19 s measured
    # under load), the zygote before the runner starts waiting
    sc = parse_scenario(
        {**HOVER_1S, "controller": "hybrid-online", "duration_s": 1.0, "clock": {"startup_timeout_s": 300}}
    )
    with WorkerPool(1) as pool:
        [(_, warm)] = list(pool.imap_unordered([Job(sc, tmp_path / "warm", seed=3)]))
    cold = run(sc, tmp_path / "cold", seed=3)  # subprocess.Popen of python -m controllers.node
    assert warm.passed == cold.verdict.passed
    assert _measured(warm.checks) == _measured([c.as_dict() for c in cold.verdict.checks])
    meta_w = load(Path(warm.recording)).metadata["run"]
    meta_c = load(cold.recording).metadata["run"]
    # the node's own command line in both (the warm one was forked from the zygote with these arguments)
    assert meta_w["controller_command"].split()[:5] == meta_c["controller_command"].split()[:5]
    assert meta_w["controller_command"].split()[1:3] == ["-m", "controllers.node"]
    log = Path(warm.recording).with_suffix("").with_suffix(".controller.log").read_text()
    assert "controller hybrid-online" in log
