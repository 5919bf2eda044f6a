"""``hil``: run scenarios, review and export recordings, inject faults, benchmark.

Exit codes: 0 every check passed, 1 a check failed (or the run ended in an error verdict), 2 bad input.

Each subcommand lives in its own module with ``register(subparsers)``; only the module of the command
being run is imported, so ``hil --help`` and a bad-input rejection do not pay for MuJoCo, scipy or
matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["COMMANDS", "build_parser", "main"]

EXIT_PASS, EXIT_FAIL, EXIT_INPUT = 0, 1, 2

#: name -> (module with ``register(sub)``, one-line help shown by ``hil --help``)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("hil.commands.run", "run scenarios (files or directories)"),
    "review": ("hil.review", "review a recording: status, topics, faults, checks, verdict (exit = verdict)"),
    "report": ("hil.report", "one static HTML page for a directory of recordings"),
    "export": ("hil.export", "export a recording: MAVLink .tlog, CAN .asc/.blf, CSV, Foxglove layout"),
    "recover": ("hil.commands.recover", "rebuild an indexed MCAP file from a truncated one"),
    "inject": ("hil.inject", "inject a failure into a running harness (MAVSDK Failure plugin)"),
    "identify": ("hil.identify", "grey-box identification of the attitude model (1) from a recording"),
    "campaign": (
        "hil.commands.campaign",
        "fault campaigns: run one, report its envelope, shrink a failing run",
    ),
    "bench": ("hil.commands.bench", "benchmarks: 'controller' (solve times) or 'run' (one scenario's speed)"),
    "check-controller": (
        "hil.commands.check_controller",
        "conformance run of a controller command against the contract (exit 0 = conforms)",
    ),
    "contract": (
        "hil.commands.contract",
        "the controller contract: --json-schema (config) or --markdown (page)",
    ),
}


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option), if any."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in COMMANDS else None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``hil`` parser; the full sub-parser only for the command in ``argv`` (all of them when None)."""
    p = argparse.ArgumentParser(
        prog="hil", description="aerial-hil: HIL test harness for contact-inspection aerial robots"
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    chosen = None if argv is None else _chosen(argv)
    for name, (module, help_) in COMMANDS.items():
        if argv is None or name == chosen:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil``. Ctrl-C prints "interrupted": exit 2 while the command's modules are still
    being imported (nothing has started), 1 once it runs (``hil run`` decides for itself)."""
    import signal

    from hil.startup import SigintLatch  # first: a Ctrl-C from here on raises startup.Interrupt

    latch = SigintLatch.install()
    try:
        return _main(sys.argv[1:] if argv is None else argv)
    finally:
        if latch is not None and signal.getsignal(signal.SIGINT) is latch:
            signal.signal(signal.SIGINT, signal.default_int_handler)  # an in-process caller's own back


def _main(rest: list[str]) -> int:
    from hil.errors import InputError

    try:
        args = build_parser(rest).parse_args(rest)  # --help exits here, before rich is imported
        prepare = getattr(args, "prepare", None)
        if prepare is not None:  # the command's input checks (a bad file: one line, before rich)
            prepare(args)
        from rich.console import Console
    except InputError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return EXIT_INPUT
    except (KeyboardInterrupt, Exception) as exc:
        from hil.startup import interrupted

        if not interrupted(exc):  # a Ctrl-C inside a C extension's import is an ImportError
            raise
        sys.stderr.write("interrupted\n")
        return EXIT_INPUT
    try:
        return int(args.func(args, Console(stderr=False)))
    except InputError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return EXIT_INPUT
    except (KeyboardInterrupt, Exception) as exc:
        from hil.startup import interrupted

        if not interrupted(exc):
            raise
        sys.stderr.write("interrupted\n")
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
