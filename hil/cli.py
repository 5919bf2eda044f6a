"""``hil``: run scenarios, recover recordings, benchmark.

Exit codes: 0 every check passed, 1 a check failed (or the run ended in an error verdict), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from hil.recording import RecordingError, recover
from hil.runner import RunResult, check_table, run
from hil.scenario import ScenarioError, load_scenario

EXIT_PASS, EXIT_FAIL, EXIT_INPUT = 0, 1, 2


def _print_result(console: Console, res: RunResult) -> None:
    table = Table(title=f"{res.scenario} (seed {res.seed})", show_lines=False)
    for col in ("check", "measured", "bound", "result"):
        table.add_column(col)
    for name, measured, bound, ok in check_table(res.verdict.checks):
        table.add_row(name, measured, bound, f"[green]{ok}[/]" if ok == "PASS" else f"[red]{ok}[/]")
    console.print(table)
    colour = "green" if res.verdict.passed else "red"
    console.print(
        f"[{colour}]{'PASS' if res.verdict.passed else 'FAIL'}[/]: {res.verdict.reason}\n"
        f"sim {res.sim_time_s:.2f} s, loop wall {res.loop_wall_s:.2f} s, real-time factor {res.realtime_factor:.1f}x "
        f"(total wall with start-up {res.wall_time_s:.2f} s)\n"
        f"recording: {res.recording}"
    )


def cmd_run(args: argparse.Namespace, console: Console) -> int:
    paths: list[Path] = []
    for p in args.scenarios:
        path = Path(p)
        paths.extend(sorted(path.glob("*.yaml")) if path.is_dir() else [path])
    scenarios = []
    for path in paths:
        scenarios.append((path, load_scenario(path)))  # every file is validated before anything runs
    worst = EXIT_PASS
    rows = []
    wall0 = time.monotonic()
    for path, sc in scenarios:
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"),
            TimeElapsedColumn(),
            console=console,
            transient=True,
            disable=args.quiet,
        ) as prog:
            task = prog.add_task(sc.name, total=sc.duration_s)

            plain = not console.is_terminal and not args.quiet
            wall_start = time.monotonic()

            def progress(
                t: float,
                total: float,
                task: int = task,
                name: str = sc.name,
                plain: bool = plain,
                wall_start: float = wall_start,
            ) -> None:
                prog.update(task, completed=t)
                if plain and abs(t - round(t)) < 1e-9:
                    # Without a terminal (CI logs, pipes), a plain line per sim second instead of the bar.
                    sys.stderr.write(
                        f"[hil] {name}: t={t:.1f}/{total:.1f} s sim, wall {time.monotonic() - wall_start:.2f} s\n"
                    )
                    sys.stderr.flush()

            res = run(
                sc,
                Path(args.out),
                seed=args.seed,
                clock_mode=args.clock,
                controller=args.controller,
                scenario_path=path,
                on_progress=progress,
            )
        _print_result(console, res)
        rows.append(res)
        worst = max(worst, res.verdict.exit_code)
    if len(rows) > 1:
        t = Table(title="summary")
        for col in ("scenario", "verdict", "reason", "sim s", "wall s", "RTF"):
            t.add_column(col)
        for r in rows:
            t.add_row(
                r.scenario,
                "PASS" if r.verdict.passed else "FAIL",
                r.verdict.reason,
                f"{r.sim_time_s:.1f}",
                f"{r.wall_time_s:.1f}",
                f"{r.realtime_factor:.1f}",
            )
        console.print(t)
        sim = sum(r.sim_time_s for r in rows)
        wall = time.monotonic() - wall0
        console.print(
            f"suite: {len(rows)} scenarios, sim {sim:.1f} s, wall {wall:.1f} s, real-time factor {sim / wall:.1f}x"
        )
    return worst


def cmd_recover(args: argparse.Namespace, console: Console) -> int:
    rep = recover(Path(args.src), Path(args.dst))
    console.print(
        f"recovered {rep.messages} messages on {rep.channels} channels into {args.dst}"
        + (" (input was truncated)" if rep.truncated else "")
    )
    return EXIT_PASS


def cmd_bench(args: argparse.Namespace, console: Console) -> int:
    if args.what == "controller":
        from controllers.hybrid.bench import bench_online

        result = bench_online(args.states, args.seed)
    else:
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
    return EXIT_PASS


# Modules that add their own subcommand: each has ``register(subparsers)`` setting ``func(args, console)``.
_COMMAND_MODULES: tuple[str, ...] = ()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil", description="aerial-hil: HIL test harness for contact-inspection aerial robots"
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run scenarios (files or directories)")
    r.add_argument("scenarios", nargs="+")
    r.add_argument("--out", default="runs", help="directory for recordings (default: runs/)")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--clock", choices=("lockstep", "realtime"))
    r.add_argument(
        "--controller", help="built-in name (baseline, hybrid-online, hybrid-explicit) or a command line"
    )
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    c = sub.add_parser("recover", help="rebuild an indexed MCAP file from a truncated one")
    c.add_argument("src")
    c.add_argument("dst")
    c.set_defaults(func=cmd_recover)
    b = sub.add_parser("bench", help="benchmarks: 'controller' (solve times) or 'run' (one scenario's speed)")
    b.add_argument("what", choices=("controller", "run"))
    b.add_argument("--scenario", default="scenarios/hover.yaml")
    b.add_argument("--controller")
    b.add_argument("--out", default="runs")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--states", type=int, default=500)
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil``."""
    args = build_parser().parse_args(argv)
    console = Console(stderr=False)
    try:
        return int(args.func(args, console))
    except (ScenarioError, RecordingError) as exc:
        sys.stderr.write(f"error: {exc}\n")
        return EXIT_INPUT
    except KeyboardInterrupt:
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
