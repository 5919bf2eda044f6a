"""``hil bench``: controller solve times (``controller``), one scenario's speed (``run``), scenario mutants
(``mutants``: tracebacks, hangs, false PASSes of hostile scenario variations), live runs under a datagram
attack (``fuzz``, see hil.fuzz), as JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

__all__ = ["register"]


def cmd_bench(args: argparse.Namespace, console: Console) -> int:
    """Run the chosen benchmark and print its figures (``--json``: plain JSON on stdout)."""
    if args.what == "controller":
        # in the controller's own process: the harness never imports controllers (tests/test_imports.py)
        import subprocess

        argv = ["--states", str(args.states), "--seed", str(args.seed), "--verify", str(args.verify)]
        argv += (["--c"] if args.c else []) + (["--float32"] if args.float32 else [])
        done = subprocess.run(
            [sys.executable, "-m", "controllers.hybrid.bench", *argv], stdout=subprocess.PIPE, text=True
        )
        if done.returncode != 0:
            return 1
        result = json.loads(done.stdout)
    elif args.what == "campaign":
        from hil.campaign.bench import bench_campaign

        result = bench_campaign(Path(args.scenario), args.runs, args.jobs)
    elif args.what == "mutants":
        from hil.errors import InputError
        from hil.mutants import bench_mutants

        if args.max_runs is not None and args.max_runs < 0:
            raise InputError(f"--max-runs: must be 0 or more (got {args.max_runs})")
        paths = sorted(Path(args.scenarios).glob("*.yaml"))
        result = bench_mutants(
            paths,
            args.n,
            args.seed,
            args.run,
            args.run_s,
            Path(args.out) / "mutants",
            jobs=args.jobs,
            run_cpu_s=args.run_cpu_s,
            max_runs=args.max_runs,
            keep=args.keep,
        )
        t = result["total"]
        bad = (
            t["tracebacks"]
            + t["hangs"]
            + t["multi_line_errors"]
            + t["run_errors"]
            + t["false_passes"]
            + t["run_hangs"]
        )
        _emit(args, console, result)
        return 1 if bad else 0
    elif args.what == "fuzz":
        from hil.fuzz import bench_fuzz

        paths = [Path(p) for p in args.fuzz_scenarios]
        result = bench_fuzz(
            paths,
            args.datagrams,
            Path(args.out) / "fuzz",
            args.seed,
            duration_s=args.duration_s,
            max_rtf=args.max_rtf,
        )
        _emit(args, console, result)
        return 0 if result["ok"] else 1
    else:
        from hil.bench_run import bench_run, summary_rows

        result = bench_run(
            Path(args.scenario),
            Path(args.out),
            repeats=args.repeat,
            seed=args.seed,
            controller=args.controller,
        )
        if not args.json:
            from rich.table import Table

            t = Table(title=f"{args.scenario}: wall time per control tick by stage (one instrumented run)")
            for col in ("stage", "ms/tick", "share"):
                t.add_column(col)
            for row in summary_rows(result):
                t.add_row(*row)
            console.print(t)
            ref = result["machine_reference"]
            console.print(
                f"real-time factor, median of {args.repeat}: loop {result['loop_realtime_factor_median']:.1f}x, "
                f"whole run {result['command_realtime_factor_median']:.1f}x; reference: python loop "
                f"{ref['python_loop_s']:.3f} s, MuJoCo 5000 steps {ref['mujoco_5000_steps_s']:.3f} s, "
                f"load {ref['loadavg_1min']:.1f}\n"
                f"start-up (first run): controller HEARTBEAT {result['startup_heartbeat_s']:.2f} s after its "
                f"start, first tick {result['startup_first_tick_s']:.2f} s after hil started"
            )
            return 0 if result["passed"] else 1
    _emit(args, console, result)
    return 0


def _emit(args: argparse.Namespace, console: Console, result: dict[str, Any]) -> None:
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        console.print_json(json.dumps(result))


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil bench`` to the CLI."""
    b = sub.add_parser(
        "bench",
        help="benchmarks: 'controller' (solve times), 'run' (one scenario's speed), 'mutants', "
        "'campaign' (warm vs cold runs/min), 'fuzz' (live runs under a datagram attack)",
    )
    b.add_argument("what", choices=("controller", "run", "mutants", "campaign", "fuzz"))
    b.add_argument("--scenario", default="scenarios/hover.yaml")
    b.add_argument("--controller")
    b.add_argument("--out", default="runs")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--states", type=int, default=500)
    b.add_argument("--verify", type=int, default=0, help="controller: explicit vs online on N random states")
    b.add_argument("--c", action="store_true", help="controller: the exported C library, times and agreement")
    b.add_argument("--float32", action="store_true", help="with --c: the library with float32 tables")
    b.add_argument("--runs", type=int, default=6, help="campaign: seeds run each way")
    b.add_argument(
        "--jobs", type=int, default=1, help="campaign: runs at once, each way; mutants: worker processes"
    )
    b.add_argument("--repeat", type=int, default=5, help="run: repeats for the median real-time factor")
    b.add_argument("--scenarios", default="scenarios", help="mutants: the directory of scenarios to mutate")
    b.add_argument("--n", type=int, default=5000, help="mutants: mutants per scenario (loaded)")
    b.add_argument(
        "--run", type=int, default=20, help="mutants: how many that load are also run (-1: all of them)"
    )
    b.add_argument(
        "--run-s", type=float, help="mutants: cut each run to this many sim seconds (default: its duration_s)"
    )
    b.add_argument(
        "--run-cpu-s", type=float, default=600.0, help="mutants: CPU seconds a run may take (more: a hang)"
    )
    b.add_argument(
        "--max-runs",
        type=int,
        help="mutants: run at most N of the planned runs not yet in OUT/mutants/runs.jsonl (a slice; "
        "0: only the totals of the file)",
    )
    b.add_argument(
        "--keep",
        choices=("all", "failures", "none"),
        default="failures",
        help="mutants: recordings kept in OUT/mutants/recordings (failures: all but clean PASSes)",
    )
    b.add_argument("--datagrams", type=int, default=10_000, help="fuzz: datagrams to each of the three ports")
    b.add_argument(
        "--fuzz-scenarios",
        nargs="+",
        default=["scenarios/hover.yaml", "scenarios/dock_wall.yaml"],
        help="fuzz: the scenarios run under attack",
    )
    b.add_argument("--duration-s", type=float, help="fuzz: override the scenarios' duration_s (s)")
    b.add_argument(
        "--max-rtf",
        type=float,
        help="fuzz: pace the runs to this real-time factor (gcs.max_rtf) so the datagrams fit in a run",
    )
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
