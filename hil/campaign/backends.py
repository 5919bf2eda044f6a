"""Where a campaign's runs execute: ``local`` (warm worker processes, hil.workers) or ``ray``.

Both run :func:`hil.workers.execute` on a :class:`~hil.workers.Job`, whose result depends only on the
resolved scenario and its seed, so a run's verdict and measured values are the same on either backend.
The Ray backend needs the ``aerial-hil[ray]`` extra and a file system the Ray workers share with the
driver (every path in a Job is absolute).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import Any, Protocol

from hil.errors import InputError
from hil.suite import SuiteEntry
from hil.workers import Job, WorkerPool, execute

__all__ = ["Backend", "LocalBackend", "RayBackend", "make_backend"]


class Backend(Protocol):
    """Runs jobs; yields (index, outcome) as each finishes."""

    def __enter__(self) -> Backend: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...

    def imap_unordered(self, jobs: Iterable[Job]) -> Iterator[tuple[int, SuiteEntry]]: ...


class LocalBackend:
    """``jobs`` warm worker processes on this machine."""

    def __init__(self, jobs: int) -> None:
        self.pool = WorkerPool(jobs)

    def __enter__(self) -> LocalBackend:
        self.pool.__enter__()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.pool.__exit__(exc_type, exc, tb)

    def imap_unordered(self, jobs: Iterable[Job]) -> Iterator[tuple[int, SuiteEntry]]:
        return self.pool.imap_unordered(jobs)


class RayBackend:
    """Ray tasks, at most ``jobs`` in flight: ``ray.init()`` locally, or a cluster at ``address``."""

    def __init__(self, jobs: int, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise InputError("--backend ray: ray is not installed (pip install 'aerial-hil[ray]')") from None
        self.ray = ray
        self.jobs = jobs
        self.address = address
        self._started = False

    def __enter__(self) -> RayBackend:
        ray = self.ray
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address:
                kw["address"] = self.address
            else:
                kw["num_cpus"] = self.jobs
            ray.init(**kw)
            self._started = True
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._started:
            self.ray.shutdown()

    def imap_unordered(self, jobs: Iterable[Job]) -> Iterator[tuple[int, SuiteEntry]]:
        ray = self.ray
        task = ray.remote(num_cpus=1, max_retries=0)(execute)
        pending = list(enumerate(jobs))
        pending.reverse()
        running: dict[Any, tuple[int, Job]] = {}
        while pending or running:
            while pending and len(running) < self.jobs:
                i, job = pending.pop()
                running[task.remote(job)] = (i, job)
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                i, job = running.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died: report the run, go on
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    out = SuiteEntry(job.label, job.scenario.name, 1, False, f"ray task failed: {first}")
                yield i, out


def make_backend(name: str, jobs: int, address: str | None = None) -> LocalBackend | RayBackend:
    """The backend called ``name`` (``local`` or ``ray``)."""
    if name == "local":
        if address:
            raise InputError("--address: only the ray backend connects to an address")
        return LocalBackend(jobs)
    if name == "ray":
        return RayBackend(jobs, address)
    raise InputError(f"--backend: unknown backend {name!r} (expected local or ray)")
