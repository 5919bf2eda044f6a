"""``hil bench campaign``: campaign runs per minute on warm workers against ``hil run`` once per scenario.

Both sides run the same N seeds of one scenario with the same concurrency, one after the other in one
process, so the figures are taken under the same machine load; the load average is reported with them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

__all__ = ["bench_campaign"]


def _cold(scenario: Path, seeds: list[int], jobs: int, out: Path) -> tuple[float, int]:
    """``hil run SCENARIO --seed S`` as its own process per seed, ``jobs`` at a time: (wall s, passed)."""
    t0 = time.monotonic()
    todo = list(seeds)
    running: list[subprocess.Popen[bytes]] = []
    passed = 0
    while todo or running:
        while todo and len(running) < jobs:
            s = todo.pop(0)
            argv = [
                sys.executable,
                "-m",
                "hil.cli",
                "run",
                str(scenario),
                "--seed",
                str(s),
                "-q",
                "--out",
                str(out),
            ]
            running.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for p in list(running):
            if p.poll() is not None:
                running.remove(p)
                passed += p.returncode == 0
        time.sleep(0.02)
    return time.monotonic() - t0, passed


def bench_campaign(scenario: Path, runs: int, jobs: int) -> dict[str, Any]:
    """Runs per minute of both ways for ``runs`` seeds of ``scenario``, and their ratio."""
    from hil.campaign.execute import run_campaign
    from hil.campaign.model import load_campaign

    seeds = list(range(1, runs + 1))
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="hil-bench-campaign-") as tmp:
        t = Path(tmp)
        cold_s, cold_pass = _cold(scenario.resolve(), seeds, jobs, t / "cold")
        cf = t / "bench.yaml"
        cf.write_text(
            yaml.safe_dump(
                {
                    "name": "bench",
                    "scenario": str(scenario.resolve()),
                    "parameters": {"seed": {"values": seeds}},
                }
            )
        )
        done: list[float] = []
        t0 = time.monotonic()
        res = run_campaign(
            load_campaign(cf),
            t / "warm",
            jobs=jobs,
            keep="none",
            on_done=lambda _rec: done.append(time.monotonic()),
        )
        warm_s = time.monotonic() - t0
    warm_pass = res.ran - res.failed
    # the pool's start (interpreters, imports, the zygotes) is paid once per campaign: what a long
    # campaign's rate tends to is the rate after the first result
    steady = 60 * (len(done) - 1) / (done[-1] - done[0]) if len(done) > 1 and done[-1] > done[0] else None
    return {
        "scenario": str(scenario),
        "runs": runs,
        "jobs": jobs,
        "hil_run_per_scenario": {"wall_s": cold_s, "runs_per_min": 60 * runs / cold_s, "passed": cold_pass},
        "campaign_warm_workers": {
            "wall_s": warm_s,
            "runs_per_min": 60 * runs / warm_s,
            "passed": warm_pass,
            "first_result_s": done[0] - t0 if done else None,
            "runs_per_min_after_first": steady,
        },
        "ratio": cold_s / warm_s,
        "loadavg_before": list(load0),
        "loadavg_after": list(os.getloadavg()),
    }
