"""``hil check-controller CMD``: a conformance run of any controller command (hil.conformance)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from rich.console import Console
from rich.table import Table

__all__ = ["register"]


def cmd_check_controller(args: argparse.Namespace, console: Console) -> int:
    """Run the scripted session; exit 0 when every required rule holds, 1 otherwise (2: bad command)."""
    from hil.conformance import Session, check

    spec: str | list[str] = args.command[0] if len(args.command) == 1 else list(args.command)
    report = check(
        spec,
        Session(
            duration_s=args.duration,
            deadline_s=args.deadline,
            startup_timeout_s=args.startup_timeout,
            seed=args.seed,
        ),
    )
    if args.json:
        sys.stdout.write(json.dumps(report.as_dict(), indent=1) + "\n")
        return 0 if report.passed else 1
    table = Table(title=f"check-controller: {shlex.join(report.command)}")
    for col in ("rule", "required", "result", "evidence"):
        table.add_column(col, overflow="fold")
    for r in report.rules:
        res = "skip" if r.passed is None else ("PASS" if r.passed else "FAIL")
        colour = "green" if r.passed else ("yellow" if r.passed is None or not r.required else "red")
        table.add_row(r.name, "yes" if r.required else "no", f"[{colour}]{res}[/]", r.evidence)
    console.print(table)
    failed = [r.name for r in report.rules if not r.ok]
    if failed:
        console.print(f"[red]FAIL[/]: {', '.join(failed)}")
        if report.log_tail:
            console.print("controller log (last lines):", markup=False)
            console.print(report.log_tail, markup=False, highlight=False)
        return 1
    console.print("[green]PASS[/]: every required rule holds")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil check-controller`` to the CLI."""
    from hil.links.contract import TIMING

    c = sub.add_parser(
        "check-controller",
        help="conformance run of a controller command against the contract (exit 0 = conforms)",
        description="CMD is a registered law name, module:Class, or a command line (one quoted argument "
        "or the words after --); {mavlink_url} and {config} are substituted.",
    )
    c.add_argument("command", nargs="+", metavar="CMD")
    c.add_argument("--duration", type=float, default=4.0, help="scripted session length (sim s, real time)")
    c.add_argument("--deadline", type=float, default=TIMING.deadline_s, help="answer deadline (wall s)")
    c.add_argument(
        "--startup-timeout", type=float, default=TIMING.startup_timeout_s, help="HEARTBEAT wait (wall s)"
    )
    c.add_argument("--seed", type=int, default=0, help="seed of the garbage datagrams")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=cmd_check_controller)
