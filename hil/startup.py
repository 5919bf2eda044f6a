"""Start-up figures of a run: how long since the ``hil`` process started, and what a slow controller printed.

``hil run`` reports the controller's time to its first HEARTBEAT and the harness's time to the first
tick (from the process's own start, imports included); a controller that never answers is reported
with how long it had and the last lines of its log.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

__all__ = ["interrupted", "log_tail", "process_age_s"]


def process_age_s() -> float:
    """Wall seconds since this process started (Linux /proc), so interpreter start-up and imports count;
    NaN where /proc is not available."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def log_tail(path: Path, lines: int = 5, max_bytes: int = 4096) -> str:
    """The last ``lines`` non-empty lines of a text log, joined with " | " (one line for a message)."""
    try:
        with open(path, "rb") as f:
            f.seek(max(f.seek(0, os.SEEK_END) - max_bytes, 0))
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    return " | ".join([ln.strip() for ln in text.splitlines() if ln.strip()][-lines:])


def interrupted(exc: BaseException) -> bool:
    """True for a KeyboardInterrupt, or an exception it caused: a Ctrl-C while a C extension (MuJoCo,
    numpy) initialises surfaces as ``ImportError: initialization failed`` chained to the interrupt."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
