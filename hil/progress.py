"""Progress of many runs (a ``--jobs`` suite, a campaign): done/total, failures, runs per minute, ETA.

On a terminal it is a rich progress bar; otherwise (CI logs, pipes) one plain line per finished run on
stderr, so a log shows how far a long campaign got.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

__all__ = ["RunProgress"]


class RunProgress:
    """Counts finished runs; ``advance(passed, label)`` after each. Use as a context manager."""

    def __init__(self, console: Console, total: int, title: str, *, quiet: bool = False) -> None:
        self.total = total
        self.title = title
        self.done = 0
        self.failures = 0
        self._t0 = time.monotonic()
        self._rich = console.is_terminal and not quiet
        self._plain = not console.is_terminal and not quiet
        self._prog = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[stats]}"),
            TimeElapsedColumn(),
            console=console,
            transient=False,
            disable=not self._rich,
        )
        self._task = self._prog.add_task(title, total=total, stats="")

    def __enter__(self) -> RunProgress:
        self._prog.__enter__()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._prog.__exit__(exc_type, exc, tb)

    @property
    def runs_per_min(self) -> float:
        elapsed = time.monotonic() - self._t0
        return 60.0 * self.done / elapsed if elapsed > 0 else 0.0

    def stats(self) -> str:
        """``failures 3, 11.2 runs/min, ETA 4m10s`` for the runs so far."""
        rate = self.runs_per_min
        left = self.total - self.done
        eta = f"{int(60 * left / rate) // 60}m{int(60 * left / rate) % 60:02d}s" if rate > 0 else "?"
        return f"failures {self.failures}, {rate:.1f} runs/min, ETA {eta}"

    def advance(self, passed: bool, label: str) -> None:
        """One more run finished (``label`` names it in the plain lines)."""
        self.done += 1
        self.failures += 0 if passed else 1
        self._prog.update(self._task, completed=self.done, stats=self.stats())
        if self._plain:
            sys.stderr.write(
                f"[hil] {self.title}: {self.done}/{self.total} {'PASS' if passed else 'FAIL'} {label}; "
                f"{self.stats()}\n"
            )
            sys.stderr.flush()
