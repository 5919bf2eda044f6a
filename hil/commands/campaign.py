"""``hil campaign``: run a fault campaign, report its failure envelope, shrink a failing run.

- ``hil campaign FILE [--backend local|ray] [--jobs N] [--address ADDR] [--out DIR] [--max-runs N]
  [--keep all|failures|none]``: exit 0 every run passed, 1 some failed, 2 bad input.
- ``hil campaign report DIR [--out FILE]``: one static HTML page and PNGs.
- ``hil campaign shrink DIR RUN_ID [--out FILE]``: the smallest failing scenario as YAML.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from hil.errors import InputError

__all__ = ["register"]


def _run(args: argparse.Namespace, console: Console) -> int:
    from hil.campaign.model import load_campaign

    cfg = load_campaign(args.target)  # bad input is exit 2 before anything heavy is imported
    if args.jobs < 1:
        raise InputError(f"--jobs: expected at least 1 (got {args.jobs})")
    from hil.campaign.execute import run_campaign
    from hil.progress import RunProgress

    out = Path(args.out) if args.out else Path("campaigns-out") / cfg.name
    state: dict[str, RunProgress] = {}

    def planned(total: int, skipped: int) -> None:
        console.print(f"campaign {cfg.name}: {total} runs, {skipped} already done, results in {out}")
        state["p"] = RunProgress(console, total - skipped, cfg.name, quiet=args.quiet).__enter__()

    def done(rec: dict[str, object]) -> None:
        state["p"].advance(bool(rec["passed"]), f"{rec['run_id']} {rec['failed_check'] or ''}".strip())

    try:
        res = run_campaign(
            cfg,
            out,
            backend=args.backend,
            jobs=args.jobs,
            address=args.address,
            max_runs=args.max_runs,
            keep=args.keep,
            on_planned=planned,
            on_done=done,
        )
    finally:
        if "p" in state:
            state["p"].__exit__(None, None, None)
    rate = state["p"].runs_per_min if "p" in state else 0.0
    console.print(
        f"campaign {cfg.name}: {res.planned} runs ({res.skipped} skipped as done, {res.ran} run now, "
        f"{res.failed} of them failed), {rate:.1f} runs/min; results: {res.parquet}"
    )
    return 1 if res.failed else 0


def _report(args: argparse.Namespace, console: Console) -> int:
    from hil.campaign.report import write_report

    page = write_report(Path(args.target), Path(args.out) if args.out else None)
    console.print(f"report: {page}")
    return 0


def _shrink(args: argparse.Namespace, console: Console) -> int:
    from hil.campaign.shrink import shrink

    def step(text: str) -> None:
        console.print(text)

    res = shrink(Path(args.target), args.run_id, Path(args.out) if args.out else None, on_step=step)
    console.print(f"smallest failing scenario ({res.failed_check}): {res.path}")
    return 0


def cmd_campaign(args: argparse.Namespace, console: Console) -> int:
    """Dispatch on the first word: ``report``, ``shrink`` or a campaign file."""
    words = [args.target, *args.rest]
    if words[0] == "report":
        if len(words) != 2:
            raise InputError("hil campaign report: expected one directory (hil campaign report DIR)")
        args.target = words[1]
        return _report(args, console)
    if words[0] == "shrink":
        if len(words) != 3:
            raise InputError(
                "hil campaign shrink: expected a directory and a run id (hil campaign shrink DIR RUN_ID)"
            )
        args.target, args.run_id = words[1], words[2]
        return _shrink(args, console)
    if args.rest:
        raise InputError(f"hil campaign: unexpected argument {args.rest[0]!r} after the campaign file")
    return _run(args, console)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil campaign`` to the CLI."""
    c = sub.add_parser(
        "campaign",
        help="fault campaigns: 'hil campaign FILE', 'hil campaign report DIR', 'hil campaign shrink DIR RUN_ID'",
    )
    c.add_argument("target", help="a campaign YAML file, or 'report' / 'shrink'")
    c.add_argument("rest", nargs="*", help="report: DIR; shrink: DIR RUN_ID")
    c.add_argument("--backend", choices=("local", "ray"), default="local")
    c.add_argument("--jobs", "-j", type=int, default=2, help="runs at once (warm workers / Ray tasks)")
    c.add_argument("--address", help="ray: the cluster's address (default: a local ray.init())")
    c.add_argument(
        "--out", help="campaign: results directory (default campaigns-out/NAME); report/shrink: file"
    )
    c.add_argument("--max-runs", type=int, help="run only the first N points")
    c.add_argument("--keep", choices=("all", "failures", "none"), default="failures", help="recordings kept")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    c.set_defaults(func=cmd_campaign)
