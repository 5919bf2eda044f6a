"""``hil run``: run scenario files or directories, one at a time or ``--jobs N`` at once."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from hil.errors import InputError
from hil.precheck import load_checked
from hil.px4.profile import check_profile

if TYPE_CHECKING:  # the runner (MuJoCo, protobuf) is imported only once every file has been validated
    from rich.console import Console

    from hil.controller_process import Prestart
    from hil.runner import RunResult, StartInfo
    from hil.scenario import Scenario
    from hil.suite import SuiteEntry

__all__ = ["register"]

EXIT_PASS = 0


def _rtf(sim_s: float, wall_s: float) -> str:
    """Real-time factor sim/wall as shown; "n/a" when no sim time passed (a run that died at t = 0)."""
    return f"{sim_s / wall_s:.1f}x" if sim_s > 0 and wall_s > 0 else "n/a"


def _seconds(t: float) -> str:
    """``1.23 s``, or ``n/a`` for a moment that never came (a controller silent from the start)."""
    return f"{t:.2f} s" if math.isfinite(t) else "n/a"


def _print_result(console: Console, res: RunResult) -> None:
    from rich.table import Table

    from hil.runner import check_table

    table = Table(title=f"{res.scenario} (seed {res.seed})", show_lines=False)
    for col in ("check", "measured", "bound", "result"):
        table.add_column(col)
    for name, measured, bound, ok in check_table(res.verdict.checks):
        table.add_row(name, measured, bound, f"[green]{ok}[/]" if ok == "PASS" else f"[red]{ok}[/]")
    console.print(table)
    colour = "green" if res.verdict.passed else "red"
    console.print(
        f"[{colour}]{'PASS' if res.verdict.passed else 'FAIL'}[/]: {res.verdict.reason}\n"
        f"sim {res.sim_time_s:.2f} s, loop wall {res.loop_wall_s:.2f} s, "
        f"real-time factor {_rtf(res.sim_time_s, res.loop_wall_s)} "
        f"(total wall with start-up {res.wall_time_s:.2f} s)\n"
        f"start-up: controller HEARTBEAT {_seconds(res.startup_heartbeat_s)} after its start, first tick "
        f"{_seconds(res.startup_first_tick_s)} after hil started\n"
        f"recording: {res.recording}"
    )


def _run_one(args: argparse.Namespace, console: Console, path: Path, sc: Scenario) -> RunResult:

    from hil.controller_process import prestart

    # The controller first: its start-up (interpreter, imports, law) overlaps the harness's (the runner's
    # imports, the plant, the recorder). Until the run adopts it, release() stops it and removes its files.
    pre = prestart(
        sc,
        Path(args.out),
        seed=args.seed,
        controller=args.controller,
        clock_mode=args.clock,
        scenario_path=path,
        link=args.link,
        signing_key=args.signing_key,
        peer=args.peer,
        profile=args.profile,
    )
    try:
        return _run_adopting(args, console, path, sc, pre)
    finally:
        if pre is not None:
            pre.release()


def _run_adopting(
    args: argparse.Namespace, console: Console, path: Path, sc: Scenario, pre: Prestart | None
) -> RunResult:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from hil.runner import run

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

        def progress(t: float, total: float) -> None:
            prog.update(task, completed=t)
            if plain and abs(t - round(t)) < 1e-9:
                # Without a terminal (CI logs, pipes), a plain line per sim second instead of the bar.
                sys.stderr.write(
                    f"[hil] {sc.name}: t={t:.1f}/{total:.1f} s sim, wall {time.monotonic() - wall_start:.2f} s\n"
                )
                sys.stderr.flush()

        return run(
            sc,
            Path(args.out),
            seed=args.seed,
            clock_mode=args.clock,
            controller=args.controller,
            profile=args.profile,
            scenario_path=path,
            on_progress=progress,
            gcs_port=args.gcs_port,
            gcs_wait_s=args.gcs_wait,
            on_start=_announce,
            link=args.link,
            signing_key=args.signing_key,
            peer=args.peer,
            prestart=pre,
        )


def _announce(info: StartInfo) -> None:
    """One line per endpoint a user (or script) may attach to: the ground station, the CAN bus."""
    if info.gcs_port is not None:  # tests pass --gcs-port 0 and read the port from here
        sys.stdout.write(
            f"ground station: udp 127.0.0.1:{info.gcs_port} (udpout://127.0.0.1:{info.gcs_port})\n"
        )
    if info.can is not None:
        c = info.can
        sys.stdout.write(
            f"CAN bus: {c['interface']} channel {c['channel']} port {c['port']} "
            f"(routed: {', '.join(c['route'])})\n"
        )
    sys.stdout.flush()


def _check_flags(args: argparse.Namespace, scenarios: list[tuple[Path, Scenario]]) -> None:
    """Flag values argparse's types let through; InputError (exit 2, one line) for the first bad one."""
    if args.seed is not None and not 0 <= args.seed <= 2**63 - 1:
        raise InputError(f"--seed: {args.seed} is out of range (expected an integer 0 .. 2**63-1)")
    if args.jobs < 1:
        raise InputError(f"--jobs: {args.jobs} (expected a number of parallel runs >= 1)")
    if args.gcs_port is not None and not 0 <= args.gcs_port <= 65535:
        raise InputError(f"--gcs-port: {args.gcs_port} (expected a UDP port 0 .. 65535; 0 picks a free one)")
    if args.gcs_wait is not None and not 0 <= args.gcs_wait <= 3600:
        raise InputError(f"--gcs-wait: {args.gcs_wait} (expected wall seconds 0 .. 3600)")
    if args.jobs > 1 and len(scenarios) > 1 and args.gcs_port:
        raise InputError(
            f"--gcs-port {args.gcs_port}: {len(scenarios)} runs in parallel cannot share one UDP port "
            "(use --gcs-port 0: each run binds a free one and names it on its /log)"
        )
    from hil.controller_process import controller_command

    for path, sc in scenarios:  # the check a run makes, before any run starts or writes a file
        spec = args.controller or sc.controller
        if spec == "external":
            continue
        try:
            controller_command(spec, "udp:127.0.0.1:0", Path("controller.json"))
        except InputError as exc:
            raise InputError(f"--{exc}" if args.controller else f"{path}: {exc}") from None


def validate(args: argparse.Namespace) -> None:
    """Load and check every scenario file and flag (InputError: exit 2, one line) before the CLI builds its
    console or anything heavy is imported; the scenarios go to :func:`cmd_run` as ``args.loaded``."""
    paths: list[Path] = []
    for p in args.scenarios:
        path = Path(p)
        paths.extend(sorted(path.glob("*.yaml")) if path.is_dir() else [path])
    scenarios: list[tuple[Path, Scenario]] = []
    for path in paths:  # validate every file before running any, in order
        data = load_checked(path)  # the common bad file is rejected here, before pydantic is imported
        from hil.scenario import parse_scenario

        scenarios.append((path, parse_scenario(data, str(path))))
    for path, sc in scenarios:
        why = check_profile(args.profile or sc.links.profile, args.clock or sc.clock.mode)
        if why is not None:
            raise InputError(f"{path}: {why}")
    _check_flags(args, scenarios)
    args.loaded = scenarios


def cmd_run(args: argparse.Namespace, console: Console) -> int:
    """Validate every scenario file first, then run them; the exit code is the worst verdict's.

    Ctrl-C: a run under way ends with its "interrupted" verdict (exit 1) and no further scenario starts;
    before any run started (imports, validation, building the plant) it is exit 2 with one line."""
    started: list[bool] = []  # appended to when the first run starts
    from hil.startup import interrupted

    try:
        return _cmd_run(args, console, started)
    except (KeyboardInterrupt, Exception) as exc:
        if not interrupted(exc):
            raise
        sys.stderr.write("interrupted\n")
        return 1 if started else 2


def _cmd_run(args: argparse.Namespace, console: Console, started: list[bool]) -> int:
    if getattr(args, "loaded", None) is None:
        validate(args)
    scenarios: list[tuple[Path, Scenario]] = args.loaded
    wall0 = time.monotonic()
    entries: list[SuiteEntry] = []
    if args.jobs > 1 and len(scenarios) > 1:
        from hil.progress import RunProgress
        from hil.suite import SuiteEntry, run_parallel

        with RunProgress(console, len(scenarios), "suite", quiet=args.quiet) as prog:

            def done(e: SuiteEntry) -> None:
                mark = "[green]PASS[/]" if e.passed else "[red]FAIL[/]"
                console.print(f"{mark} {e.scenario}: {e.reason} (RTF {_rtf(e.sim_time_s, e.wall_time_s)})")
                prog.advance(e.passed, e.scenario)

            started.append(True)
            entries = run_parallel(
                scenarios,
                args.jobs,
                Path(args.out),
                seed=args.seed,
                clock_mode=args.clock,
                controller=args.controller,
                link=args.link,
                signing_key=args.signing_key,
                peer=args.peer,
                profile=args.profile,
                gcs_port=args.gcs_port,
                gcs_wait_s=args.gcs_wait,
                on_done=done,
            )
    else:
        for path, sc in scenarios:
            res = _run_one(args, console, path, sc)  # imports the runner once the controller is started
            started.append(True)
            _print_result(console, res)
            from hil.suite import SuiteEntry

            entries.append(SuiteEntry.from_result(path, res))
            if res.verdict.reason.startswith("interrupted"):
                break  # Ctrl-C stops the whole command, not only the run it came in
    wall = time.monotonic() - wall0
    if len(entries) > 1:
        from rich.table import Table

        t = Table(title="summary")
        for col in ("scenario", "verdict", "reason", "sim s", "wall s", "RTF"):
            t.add_column(col)
        for e in entries:
            t.add_row(
                e.scenario,
                "PASS" if e.passed else "FAIL",
                e.reason,
                f"{e.sim_time_s:.1f}",
                f"{e.wall_time_s:.1f}",
                _rtf(e.sim_time_s, e.wall_time_s),
            )
        console.print(t)
        sim = sum(e.sim_time_s for e in entries)
        console.print(
            f"suite: {len(entries)} scenarios, {sum(e.passed for e in entries)} passed, sim {sim:.1f} s, "
            f"wall {wall:.1f} s, real-time factor {_rtf(sim, wall)} (--jobs {args.jobs})"
        )
    from hil.suite import write_junit, write_results

    if args.junit:
        write_junit(entries, Path(args.junit))
    if args.result_json:
        write_results(entries, Path(args.result_json))
    return max((e.exit_code for e in entries), default=EXIT_PASS)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil run`` to the CLI."""
    r = sub.add_parser("run", help="run scenarios (files or directories)")
    r.add_argument("scenarios", nargs="+")
    r.add_argument("--out", default="runs", help="directory for recordings (default: runs/)")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--clock", choices=("lockstep", "realtime"))
    r.add_argument(
        "--controller",
        help="a registered law (baseline, hybrid-online, hybrid-explicit, or one a package adds), "
        "module:Class, a command line, or external (no process: the unit under test is on the link)",
    )
    r.add_argument(
        "--profile", help="link profile: native (default, lockstep protocol) or px4-offboard (hil.px4)"
    )
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--jobs", "-j", type=int, default=1, help="run N scenarios at once on N warm worker processes"
    )
    r.add_argument(
        "--gcs-port",
        type=int,
        help="ground-station UDP port on 127.0.0.1 (default: the scenario's, 14550; 0: a free one)",
    )
    r.add_argument(
        "--gcs-wait",
        type=float,
        help="hold sim time 0 up to this many wall seconds for a ground station to connect",
    )
    r.add_argument(
        "--link",
        help="the plant's MAVLink link: udp:HOST:PORT (default udp:127.0.0.1:0), serial:DEVICE:BAUD, pty:BAUD",
    )
    r.add_argument(
        "--signing-key",
        help="MAVLink 2 signing key file (64 hex digits or a passphrase): frames not signed with it are refused",
    )
    r.add_argument(
        "--peer", help="with --controller external on UDP: the unit's HOST:PORT, the only source accepted"
    )
    r.add_argument("--junit", help="write a JUnit XML report here")
    r.add_argument("--result-json", help="write the results (verdicts, checks) as JSON here")
    r.set_defaults(func=cmd_run, prepare=validate)
