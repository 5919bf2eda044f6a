"""``hil bench``: controller solve times (``controller``) and one scenario's speed (``run``), as JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console

__all__ = ["register"]


def cmd_bench(args: argparse.Namespace, console: Console) -> int:
    """Run the chosen benchmark and print its figures (``--json``: plain JSON on stdout)."""
    if args.what == "controller":
        # in the controller's own process: the harness never imports controllers (tests/test_imports.py)
        import subprocess

        argv = ["--states", str(args.states), "--seed", str(args.seed), "--verify", str(args.verify)]
        done = subprocess.run(
            [sys.executable, "-m", "controllers.hybrid.bench", *argv], stdout=subprocess.PIPE, text=True
        )
        if done.returncode != 0:
            return 1
        result = json.loads(done.stdout)
    elif args.what == "campaign":
        from hil.campaign.bench import bench_campaign

        result = bench_campaign(Path(args.scenario), args.runs, args.jobs)
    else:
        from hil.runner import run
        from hil.scenario import load_scenario

        sc = load_scenario(args.scenario)
        res = run(
            sc, Path(args.out), seed=args.seed, controller=args.controller, scenario_path=Path(args.scenario)
        )
        result = {
            "scenario": res.scenario,
            "passed": res.verdict.passed,
            "sim_time_s": res.sim_time_s,
            "wall_time_s": res.wall_time_s,
            "loop_wall_s": res.loop_wall_s,
            "realtime_factor": res.realtime_factor,
        }
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        console.print_json(json.dumps(result))
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil bench`` to the CLI."""
    b = sub.add_parser(
        "bench",
        help="benchmarks: 'controller' (solve times), 'run' (one scenario's speed), 'campaign' (warm vs cold runs/min)",
    )
    b.add_argument("what", choices=("controller", "run", "campaign"))
    b.add_argument("--scenario", default="scenarios/hover.yaml")
    b.add_argument("--controller")
    b.add_argument("--out", default="runs")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--states", type=int, default=500)
    b.add_argument("--verify", type=int, default=0, help="controller: explicit vs online on N random states")
    b.add_argument("--runs", type=int, default=6, help="campaign: seeds run each way")
    b.add_argument("--jobs", type=int, default=1, help="campaign: runs at once, each way")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
