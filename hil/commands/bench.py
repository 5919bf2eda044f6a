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
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        console.print_json(json.dumps(result))
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil bench`` to the CLI."""
    b = sub.add_parser("bench", help="benchmarks: 'controller' (solve times) or 'run' (one scenario's speed)")
    b.add_argument("what", choices=("controller", "run"))
    b.add_argument("--scenario", default="scenarios/hover.yaml")
    b.add_argument("--controller")
    b.add_argument("--out", default="runs")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--states", type=int, default=500)
    b.add_argument("--verify", type=int, default=0, help="controller: explicit vs online on N random states")
    b.add_argument("--repeat", type=int, default=5, help="run: repeats for the median real-time factor")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
