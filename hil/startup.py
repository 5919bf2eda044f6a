"""Start-up figures of a run: how long since the ``hil`` process started, and what a slow controller printed.

``hil run`` reports the controller's time to its first HEARTBEAT and the harness's time to the first
tick (from the process's own start, imports included); a controller that never answers is reported
with how long it had and the last lines of its log.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from types import FrameType

__all__ = ["Interrupt", "SigintLatch", "interrupted", "log_tail", "process_age_s", "sigint_seen"]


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
    numpy) initialises surfaces as ``ImportError: initialization failed`` chained to the interrupt, and
    one inside pybind11's argument conversion (MuJoCo's spec setters) as a TypeError that names nothing
    of it; so any exception once the CLI's :class:`SigintLatch` has seen a Ctrl-C counts too."""
    if sigint_seen():
        return True
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


class Interrupt(KeyboardInterrupt):
    """The Ctrl-C that :class:`SigintLatch` raises: a KeyboardInterrupt to every ``except``, but not the
    class itself. CPython 3.11 marks an exact KeyboardInterrupt leaving code run by ``exec()`` (dataclasses
    and namedtuples build their methods so, at import) as unhandled even when a caller catches it, and
    ``python -m`` then ends by re-raising SIGINT: exit -2 (130 in a shell) after "interrupted"."""


class SigintLatch:
    """The CLI's SIGINT handler: raises :class:`Interrupt` and remembers that it did, because a library
    may swallow the exception (numpy.random's first import, where a Cython module's init calls
    ``abc.register``, loses it); the run's start checks :func:`sigint_seen` before it begins.

    A plain class, not a dataclass: it is imported before the handler exists (a dataclass's ``exec``
    would be the very window it closes)."""

    def __init__(self) -> None:
        self.seen = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.seen = True
        raise Interrupt

    @classmethod
    def install(cls) -> SigintLatch | None:
        """Make a new latch this process's SIGINT handler and return it; None where Python's own
        handler is not the one in place (SIGINT ignored, as under nohup, stays so) or off the main
        thread (signal handlers can be set only there)."""
        if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            return None
        latch = cls()
        try:
            signal.signal(signal.SIGINT, latch)
        except ValueError:  # not the main thread
            return None
        return latch


def sigint_seen(handler: object = None) -> bool:
    """Whether ``handler`` (default: the SIGINT handler installed now) is a :class:`SigintLatch` that
    has fired: a Ctrl-C came, whether or not its exception reached the caller."""
    h = signal.getsignal(signal.SIGINT) if handler is None else handler
    return isinstance(h, SigintLatch) and h.seen
