"""Fault campaigns: the file model and samplers, resume after SIGKILL, the report, mode_transitions
targeting, shrinking, and local-vs-Ray agreement. Real runs of tiny campaigns of short scenarios."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from hil.campaign.model import load_campaign
from hil.campaign.report import envelope, wilson
from hil.campaign.samplers import points
from tests.conftest import HOVER_1S


def _files(tmp: Path, campaign: dict, scenario: dict | None = None) -> Path:
    (tmp / "base.yaml").write_text(yaml.safe_dump(scenario or HOVER_1S))
    f = tmp / "c.yaml"
    f.write_text(yaml.safe_dump({"scenario": "base.yaml", **campaign}))
    return f


def _hil(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout
    )


# -- the file and the samplers (no runs) ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("campaign", "expect"),
    [
        ({"name": "x", "bogus": 1}, "c.yaml: bogus: unknown key"),
        ({"name": "x", "parameters": {"noise.nope_m": {"values": [1]}}}, "parameters.noise.nope_m: "),
        ({"name": "x", "parameters": {"seed": {"low": 3, "high": 1}}}, "parameters.seed: "),
        ({"name": "x", "parameters": {"noise.mocap_pos_m": {"values": [-1]}}}, "noise.mocap_pos_m"),
        ({"name": "x", "sampler": {"kind": "sobol"}}, "sampler: "),
        ({"name": "x", "parameters": {"faults[0].trigger.below_m": {"values": [1]}}}, "faults"),
    ],
)
def test_bad_campaign_is_exit_2_with_one_line(tmp_path: Path, campaign: dict, expect: str) -> None:
    f = _files(tmp_path, campaign)
    cp = _hil("campaign", str(f), "--out", str(tmp_path / "o"))
    assert cp.returncode == 2, cp.stderr
    lines = cp.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], cp.stderr
    assert "Traceback" not in cp.stderr


def test_samplers_grid_random_qmc(tmp_path: Path) -> None:
    params = {
        "noise.mocap_pos_m": {"low": 1.0, "high": 10.0, "relative": True, "n": 3},
        "vehicle.mass_kg": {"low": 0.6, "high": 0.7},
        "seed": {"values": [1, 2]},
    }
    grid = load_campaign(
        _files(tmp_path, {"name": "g", "parameters": {**params, "vehicle.mass_kg": {"values": [0.6, 0.7]}}})
    )
    assert len(points(grid)) == 3 * 2 * 2
    for kind in ("random", "sobol", "halton"):
        c = load_campaign(
            _files(
                tmp_path, {"name": kind, "sampler": {"kind": kind, "n": 16, "seed": 3}, "parameters": params}
            )
        )
        a, b = points(c), points(c)
        assert a == b and len(a) == 16  # seeded: the same points every time
        masses = [p["vehicle.mass_kg"] for p in a]
        assert all(0.6 <= m <= 0.7 for m in masses) and len(set(masses)) == 16
        assert {p["noise.mocap_pos_m"] for p in a} <= {1.0, 5.5, 10.0}
        data, seed = c.resolve(a[0])
        assert data["noise"]["mocap_pos_m"] == pytest.approx(a[0]["noise.mocap_pos_m"] * 0.0005)
        assert seed == a[0]["seed"]
    c2 = load_campaign(
        _files(
            tmp_path, {"name": "s", "sampler": {"kind": "sobol", "n": 16, "seed": 4}, "parameters": params}
        )
    )
    assert points(c2) != points(c)


def test_wilson_and_envelope_boundary() -> None:
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35  # the rule of three's neighbourhood
    lo, hi = wilson(5, 10)
    assert lo < 0.5 < hi and hi - 0.5 == pytest.approx(0.5 - lo)
    rows = [
        {
            "run_id": str(i),
            "passed": x < 0.6,
            "failed_check": "" if x < 0.6 else "estimator_error",
            "param.d": x,
            "passed.estimator_error": x < 0.6,
        }
        for i, x in enumerate([0.1 * k for k in range(10)])
    ]
    env = envelope(rows, bins=5)
    [b] = env["parameters"]["d"]["boundary"]
    assert b["between"][0] < 0.6 < b["between"][1]
    assert env["by_failed_check"]["estimator_error"]["count"] == 4


# -- runs -----------------------------------------------------------------------------------------------
@pytest.mark.timeout(1200)
def test_sigkill_midway_then_rerun_every_run_exactly_once(tmp_path: Path) -> None:
    f = _files(
        tmp_path,
        {"name": "k", "sampler": {"kind": "grid"}, "parameters": {"seed": {"values": list(range(1, 9))}}},
    )
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "hil.cli", "campaign", str(f), "--out", str(out), "--jobs", "2"]
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    kill_after = random.Random().randint(1, 5)  # a random point: after 1..5 finished runs
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "runs").glob("*.json"))) >= kill_after:
            break
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the campaign and everything it started
    proc.wait()
    before = {p.name for p in (out / "runs").glob("*.json")}
    assert 1 <= len(before) < 8
    cp = _hil("campaign", str(f), "--out", str(out), "--jobs", "2", timeout=900)
    assert cp.returncode == 0, cp.stderr
    assert f"{len(before)} already done" in cp.stdout
    after = sorted(p.name for p in (out / "runs").glob("*.json"))
    assert len(after) == 8 and before <= set(after)
    assert not list((out / "runs").glob("*.tmp"))
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted(r["run_id"] for r in rows) == sorted(a.removesuffix(".json") for a in after)
    assert sorted(r["param.seed"] for r in rows) == list(range(1, 9))


@pytest.mark.timeout(600)
def test_bench_campaign_runs_both_ways_and_reports_the_pool_start(tmp_path: Path) -> None:
    """``hil bench campaign``: the same seeds as ``hil run`` processes and on a warm pool, both passing;
    the warm side says when its first result came (the pool's start) and its rate after it."""
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(HOVER_1S))
    cp = _hil("bench", "campaign", "--scenario", str(tmp_path / "base.yaml"), "--runs", "3", "--json")
    assert cp.returncode == 0, cp.stderr
    out = json.loads(cp.stdout)
    cold, warm = out["hil_run_per_scenario"], out["campaign_warm_workers"]
    assert cold["passed"] == warm["passed"] == 3, out
    assert 0 < warm["first_result_s"] < warm["wall_s"], out
    assert warm["runs_per_min_after_first"] > 0, out
    assert out["ratio"] == pytest.approx(cold["wall_s"] / warm["wall_s"]), out


@pytest.mark.timeout(900)
def test_report_writes_page_pngs_and_keeps_failures(tmp_path: Path) -> None:
    f = _files(
        tmp_path,
        {
            "name": "r",
            "parameters": {
                "noise.mocap_pos_m": {"values": [1, 2], "relative": True},
                "vehicle.mass_kg": {"values": [0.65, 0.95]},
            },
        },
    )
    out = tmp_path / "out"
    cp = _hil("campaign", str(f), "--out", str(out))
    assert cp.returncode == 1, cp.stderr  # the heavy vehicle fails
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 4
    for r in rows:
        assert r["passed"] == (r["param.vehicle.mass_kg"] == 0.65), r["reason"]
        assert r["measured.final_position"] > 0 and r["wall_time_s"] > 0
        assert bool(r["recording"]) == (not r["passed"])  # --keep failures (the default)
        if r["recording"]:
            assert Path(r["recording"]).exists()
    assert len(list((out / "recordings").iterdir())) == 2
    cp = _hil("campaign", "report", str(out))
    assert cp.returncode == 0, cp.stderr
    page = out / "report" / "index.html"
    text = page.read_text()
    assert "final_position" in text and "vehicle.mass_kg" in text
    assert (out / "report" / "rate_vehicle_mass_kg.png").stat().st_size > 1000
    assert (out / "report" / "heat_noise_mocap_pos_m__vehicle_mass_kg.png").stat().st_size > 1000
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["runs"] == 4 and summary["failures"] == 2
    assert summary["by_failed_check"]["final_position"]["count"] == 2


@pytest.mark.timeout(1200)
def test_shrink_writes_a_yaml_that_hil_run_fails_with_the_same_check(tmp_path: Path) -> None:
    f = _files(tmp_path, {"name": "s", "parameters": {"vehicle.mass_kg": {"values": [1.0], "nominal": 0.65}}})
    out = tmp_path / "out"
    assert _hil("campaign", str(f), "--out", str(out)).returncode == 1
    [rec] = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert rec["failed_check"] == "final_position"
    cp = _hil("campaign", "shrink", str(out), rec["run_id"], timeout=1100)
    assert cp.returncode == 0, cp.stderr
    shrunk = out / "shrunk" / f"{rec['run_id']}.yaml"
    mass = yaml.safe_load(shrunk.read_text())["vehicle"]["mass_kg"]
    assert 0.65 < mass < 1.0  # moved towards nominal, and still failing
    rj = tmp_path / "r.json"
    cp = _hil("run", str(shrunk), "-q", "--out", str(tmp_path / "rerun"), "--result-json", str(rj))
    assert cp.returncode == 1, cp.stderr
    [entry] = json.loads(rj.read_text())
    failing = [c["name"] for c in entry["checks"] if not c["passed"]]
    assert failing and failing[0] == "final_position"


DOCK_SHORT = {  # dock_position_loss, closer to the wall and faster, so the runs are short
    "overrides": {
        "duration_s": 5.0,
        "start.pos": [1.5, 0.0, 1.0],
        "mission.dock.approach_speed_m_s": 0.4,
        "faults[0].end": {"kind": "duration", "s": 0.5},
    }
}


@pytest.mark.timeout(1200)
def test_mode_transitions_injects_at_the_ff_to_pi_switch(tmp_path: Path) -> None:
    from hil.record import topics
    from hil.record.reader import read_json

    base = Path(__file__).resolve().parents[1] / "scenarios" / "dock_position_loss.yaml"
    shutil.copy(base, tmp_path / "dock.yaml")
    f = tmp_path / "c.yaml"
    offsets = [-0.3, 0.0]
    f.write_text(
        yaml.safe_dump(
            {
                "name": "mt",
                "scenario": "dock.yaml",
                **DOCK_SHORT,
                "sampler": {"kind": "mode_transitions", "fault": 0, "offsets_s": offsets},
            }
        )
    )
    out = tmp_path / "out"
    cp = _hil("campaign", str(f), "--out", str(out), "--keep", "all", "--jobs", "1", timeout=1100)
    assert cp.returncode in (0, 1), cp.stderr
    switches = json.loads((out / "nominal" / "switch_times.json").read_text())
    # the nominal run (no fault) switched lon FF -> PI once, at its first contact
    [nominal_rec] = list((out / "nominal").glob("*.mcap"))
    modes = read_json(nominal_rec, topics.MODE)
    first_contact = next(t for t, d in modes if d["mode"] == "PI") / 1e6
    assert len(switches) == 1 and abs(switches[0] - first_contact) <= 0.1
    recs = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert len(recs) == len(offsets)
    starts = []
    for r in recs:
        events = [d for _, d in read_json(Path(r["recording"]), topics.FAULT_STATE) if d["event"] == "start"]
        assert len(events) == 1
        starts.append(events[0]["t_s"])
    assert sorted(starts) == pytest.approx(sorted(switches[0] + o for o in offsets), abs=0.0011)


def _ray_available() -> str:
    try:
        import ray  # noqa: F401
    except ImportError:
        return "ray is not installed (pip install 'aerial-hil[ray]')"
    if shutil.which("unshare") is None:
        return "unshare is not available: Ray must run in a loopback-only network namespace"
    cp = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True, text=True)
    if cp.returncode != 0:
        return f"cannot create a loopback-only network namespace: {cp.stderr.strip()}"
    return ""


@pytest.mark.timeout(1800)
def test_local_and_ray_give_identical_results_per_run(tmp_path: Path) -> None:
    why = _ray_available()
    if why:
        pytest.skip(why)
    f = _files(
        tmp_path,
        {
            "name": "lr",
            "sampler": {"kind": "random", "n": 50, "seed": 7},
            "parameters": {
                "seed": {"low": 1, "high": 10000, "integer": True},
                "noise.mocap_pos_m": {"low": 1.0, "high": 20.0, "relative": True},
            },
        },
        {**HOVER_1S, "duration_s": 0.5},
    )
    results = {}
    for backend in ("local", "ray"):
        out = tmp_path / backend
        cmd = [
            sys.executable,
            "-m",
            "hil.cli",
            "campaign",
            str(f),
            "--out",
            str(out),
            "--backend",
            backend,
            "--jobs",
            "2",
            "--keep",
            "none",
            "-q",
        ]
        if backend == "ray":  # Ray listens on every address otherwise: loopback-only namespace
            inner = " ".join(f"'{a}'" for a in cmd)
            cmd = ["unshare", "-n", "sh", "-c", f"ip link set lo up; exec {inner}"]
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=1700)
        assert cp.returncode in (0, 1), cp.stderr[-2000:]
        results[backend] = {r["run_id"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    assert len(results["local"]) == 50
    assert results["local"].keys() == results["ray"].keys()
    keys = [
        k for k in next(iter(results["local"].values())) if k.startswith(("measured.", "passed.", "param."))
    ]
    keys += ["passed", "failed_check", "sim_time_s"]
    for rid, a in results["local"].items():
        b = results["ray"][rid]
        assert {k: a[k] for k in keys} == {k: b[k] for k in keys}, rid
