"""``hil recover``: rebuild an indexed MCAP file from a truncated one."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from hil.record import recover

__all__ = ["register"]


def cmd_recover(args: argparse.Namespace, console: Console) -> int:
    """Recover ``args.src`` into ``args.dst``; a file that cannot be read is a RecordingError (exit 2)."""
    rep = recover(Path(args.src), Path(args.dst))
    console.print(rep.line(args.src, args.dst), highlight=False, soft_wrap=True)
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil recover`` to the CLI."""
    c = sub.add_parser("recover", help="rebuild an indexed MCAP file from a truncated one")
    c.add_argument("src")
    c.add_argument("dst")
    c.set_defaults(func=cmd_recover)
