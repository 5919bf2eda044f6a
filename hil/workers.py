"""Warm worker processes: import the harness once, then run scenario after scenario.

A fresh ``hil run`` pays the interpreter and the harness's imports (MuJoCo, protobuf, pymavlink) before its
first tick; a suite or a campaign of short runs spends most of its wall time there. :class:`WorkerPool`
keeps ``jobs`` long-lived processes, each of which imports :mod:`hil.runner` once (beside its controller
zygote's imports), and hands each one :class:`Job` at a time over its own pipe. Each run is still :func:`hil.runner.run` in a
process of its own, with its own ports and controller process, so results are the same as ``hil run``'s,
seed for seed.

Each worker also keeps a controller zygote (:mod:`controllers.zygote`, started as a command: hil does not
import controllers) that has imported the node and built the law once; a built-in controller is forked
from it instead of starting ``python -m controllers.node``. The controller is still its own process,
re-parented to the worker (a child subreaper), and runs the node's ``main`` with the same arguments.

A worker that dies mid-run (SIGKILL, a segfault in a native library) is reported as that run's error
outcome and replaced; the pool never waits on a process that is gone. SIGINT/SIGTERM in the parent end
the pool: idle workers exit, a worker in a run finishes its recording (the runner's own signal handling)
and is then stopped.
"""

from __future__ import annotations

import ctypes
import importlib
import json
import math
import multiprocessing
import multiprocessing.connection as mpc
import os
import resource
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from hil.scenario import Scenario
from hil.suite import SuiteEntry

__all__ = ["ControllerZygote", "ForkedController", "Job", "WorkerPool", "execute"]

# The forkserver imports only this module (the scenario model): each worker starts its controller zygote
# first and then imports the harness, so the two imports run side by side on two cores (a harness
# preload came before the worker, and so before its zygote's imports).
_PRELOAD = ["hil.workers"]
_HARNESS = ("hil.runner", "numpy.random")  # numpy.random: first imported by a run's sensor noise
_STOP_TIMEOUT_S = 10.0  # a worker in a run gets this long to finish its recording after SIGTERM


@dataclass(frozen=True)
class Job:
    """One run: a validated scenario and the ``hil run`` options that apply to it.

    ``scenario_path`` is attached to the recording and anchors a relative ``controller_model``;
    ``seed``, ``controller``, ``clock_mode``, ``link``, ``signing_key``, ``peer``, ``profile``, ``gcs_port``, ``gcs_wait_s`` are ``hil run``'s
    options of those names.
    """

    scenario: Scenario
    out_dir: Path
    scenario_path: Path | None = None
    seed: int | None = None
    controller: str | list[str] | None = None
    clock_mode: str | None = None
    link: str | None = None
    signing_key: str | None = None
    peer: str | None = None
    profile: str | None = None
    gcs_port: int | None = None
    gcs_wait_s: float | None = None
    #: CPU seconds the run may take in the worker (RLIMIT_CPU; None: no bound): beyond it the kernel's
    #: SIGXCPU interrupts the run, which finishes its recording ("interrupted by SIGXCPU at t=...")
    cpu_limit_s: float | None = None

    @property
    def label(self) -> str:
        return str(self.scenario_path) if self.scenario_path is not None else self.scenario.name


class ForkedController:
    """A controller forked by the zygote and re-parented to this process: the part of Popen the runner
    uses (pid, poll, wait, send_signal, terminate, kill, returncode)."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not re-parented to us (cannot happen with the subreaper set)
                try:
                    os.kill(self.pid, 0)
                except ProcessLookupError:
                    self.returncode = -1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        limit = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if limit is not None and time.monotonic() > limit:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            time.sleep(0.01)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _become_subreaper() -> bool:
    """PR_SET_CHILD_SUBREAPER: orphaned descendants (the zygote's controllers) become our children."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(36, 1, 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


class ControllerZygote:
    """``python -m controllers.zygote`` beside this worker; :meth:`spawn` is the runner's ``spawn``.

    A command that is not this interpreter's ``-m controllers.node`` (or a zygote that is gone) falls back
    to :class:`subprocess.Popen`, so every controller the runner accepts still runs.
    """

    REPLY_TIMEOUT_S = 600.0  # the first request builds the law in the zygote (tens of s under load)

    def __init__(self) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.sock = ours
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "controllers.zygote", str(theirs.fileno())],
            pass_fds=[theirs.fileno()],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
        )
        theirs.close()
        self._ready = False
        self.broken = ""

    def _recv(self) -> dict[str, Any]:
        self.sock.settimeout(self.REPLY_TIMEOUT_S)
        data = self.sock.recv(1 << 16)
        if not data:
            raise OSError("controller zygote closed its socket")
        return dict(json.loads(data))

    def spawn(self, argv: list[str], *, stdout: Any, stderr: Any, env: dict[str, str]) -> Any:
        if self.broken or argv[:3] != [sys.executable, "-m", "controllers.node"]:
            return subprocess.Popen(argv, stdout=stdout, stderr=stderr, env=env)
        try:
            if not self._ready:
                self._recv()
                self._ready = True
            req = {"args": argv[3:], "env": env, "cwd": os.getcwd()}
            socket.send_fds(self.sock, [json.dumps(req).encode()], [stdout.fileno()])
            answer = self._recv()
        except (OSError, ValueError) as exc:
            self.broken = str(exc)
            return subprocess.Popen(argv, stdout=stdout, stderr=stderr, env=env)
        if "pid" not in answer:
            self.broken = str(answer.get("error", answer))
            return subprocess.Popen(argv, stdout=stdout, stderr=stderr, env=env)
        return ForkedController(int(answer["pid"]), argv)

    def close(self) -> None:
        self.sock.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)


def execute(job: Job, zygote: ControllerZygote | None = None) -> SuiteEntry:
    """Run ``job`` in this process and return its outcome; bad input is exit 2, never an exception."""
    from hil.errors import InputError
    from hil.runner import run

    try:
        res = run(
            job.scenario,
            job.out_dir,
            seed=job.seed,
            controller=job.controller,
            clock_mode=job.clock_mode,
            scenario_path=job.scenario_path,
            link=job.link,
            signing_key=job.signing_key,
            peer=job.peer,
            profile=job.profile,
            gcs_port=job.gcs_port,
            gcs_wait_s=job.gcs_wait_s,
            spawn=None if zygote is None else zygote.spawn,
        )
    except InputError as exc:
        return SuiteEntry(job.label, job.scenario.name, 2, False, str(exc))
    return SuiteEntry.from_result(Path(job.label), res)


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its reaped children (the controllers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _limit_cpu(extra_s: float | None) -> None:
    """RLIMIT_CPU of this process: ``extra_s`` CPU seconds more than it has used (None: the hard limit)."""
    _soft, hard = resource.getrlimit(resource.RLIMIT_CPU)
    new = hard
    if extra_s is not None:
        me = resource.getrusage(resource.RUSAGE_SELF)
        new = math.ceil(me.ru_utime + me.ru_stime + extra_s)
        if hard != resource.RLIM_INFINITY:
            new = min(new, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (new, hard))


def _over_cpu(_signum: int, _frame: FrameType | None) -> None:
    """SIGXCPU: the run went over its CPU bound; lift the bound (the recording is still to be finished)
    and interrupt the run as a signal would."""
    from hil.runner import RunInterrupted

    _limit_cpu(None)
    raise RunInterrupted("SIGXCPU")


def _serve(conn: mpc.Connection, use_zygote: bool) -> None:
    """A worker's loop: receive (id, Job), send (id, SuiteEntry); exit when the parent hangs up."""
    # Ctrl-C in a terminal reaches every process of the group. Between runs the parent decides; during a
    # run the runner installs its own handler, which finishes the recording and returns "interrupted".
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGXCPU, _over_cpu)
    zygote = ControllerZygote() if use_zygote and _become_subreaper() else None
    for name in _HARNESS:
        importlib.import_module(name)
    from hil.runner import RunInterrupted  # imported just above, beside the zygote's start

    try:
        while True:
            try:
                job_id, job = conn.recv()
            except (EOFError, OSError, KeyboardInterrupt):
                return
            cpu0 = _cpu_s()
            _limit_cpu(job.cpu_limit_s)
            try:
                out = execute(job, zygote)
            except (Exception, RunInterrupted) as exc:  # a harness bug (or SIGXCPU before the run's
                # handler) must not take the pool down; the run reports it
                last = traceback.format_exception_only(exc)[-1].strip()
                out = SuiteEntry(job.label, job.scenario.name, 1, False, f"run error: {last}")
            finally:
                _limit_cpu(None)
            out.cpu_s = _cpu_s() - cpu0
            try:
                conn.send((job_id, out))
            except (BrokenPipeError, OSError):
                return
    finally:
        if zygote is not None:
            zygote.close()


@dataclass
class _Worker:
    proc: BaseProcess
    conn: mpc.Connection
    job: tuple[int, Job] | None = None


class WorkerPool:
    """``jobs`` warm worker processes; :meth:`imap_unordered` runs jobs and yields outcomes as they finish.

    Use as a context manager: leaving it (normally, on an exception or a signal) stops every worker.
    """

    def __init__(self, jobs: int, *, zygote: bool = True) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1 (got {jobs})")
        self.jobs = jobs
        self.zygote = zygote
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(_PRELOAD)
        self._workers: list[_Worker] = []
        self._old_term: Any = None
        self.replaced = 0  # workers that died and were replaced

    def __enter__(self) -> WorkerPool:
        try:
            self._old_term = signal.signal(signal.SIGTERM, _term_as_interrupt)
        except ValueError:  # not the main thread: the caller handles signals
            self._old_term = None
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
        if self._old_term is not None:
            signal.signal(signal.SIGTERM, self._old_term)

    def _spawn(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_serve, args=(child, self.zygote), name="hil-worker", daemon=False)
        proc.start()
        child.close()
        return _Worker(proc, parent)

    def imap_unordered(self, jobs: Iterable[Job]) -> Iterator[tuple[int, SuiteEntry]]:
        """Run every job; yield (index in ``jobs``, outcome) as each finishes, in completion order."""
        pending = list(enumerate(jobs))
        pending.reverse()  # pop() from the end keeps the input order of dispatch
        while len(self._workers) < min(self.jobs, len(pending)):
            self._workers.append(self._spawn())
        busy = 0
        while pending or busy:
            for w in self._workers:
                if w.job is None and pending:
                    w.job = pending.pop()
                    w.conn.send(w.job)
                    busy += 1
            waitables: list[Any] = []
            for w in self._workers:
                if w.job is not None:
                    waitables += [w.conn, w.proc.sentinel]
            ready = set(mpc.wait(waitables))
            for i, w in enumerate(self._workers):
                if w.job is None or not (w.conn in ready or w.proc.sentinel in ready):
                    continue
                job_id, job = w.job
                out: SuiteEntry | None = None
                if w.conn in ready:
                    try:
                        got_id, out = w.conn.recv()
                        assert got_id == job_id
                    except (EOFError, OSError):
                        out = None
                w.job = None
                busy -= 1
                if out is None:  # the process is gone: report the run, put a fresh worker in its place
                    w.proc.join(timeout=5)
                    code = w.proc.exitcode
                    how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                    out = SuiteEntry(
                        job.label, job.scenario.name, 1, False, f"worker died ({how}) during the run"
                    )
                    w.conn.close()
                    self._workers[i] = self._spawn()
                    self.replaced += 1
                yield job_id, out

    def close(self) -> None:
        """Stop every worker: idle ones exit on the closed pipe, busy ones get SIGTERM, then SIGKILL."""
        for w in self._workers:
            if w.job is not None and w.proc.is_alive():
                w.proc.terminate()
            w.conn.close()
        deadline = time.monotonic() + _STOP_TIMEOUT_S
        for w in self._workers:
            w.proc.join(timeout=max(0.1, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(timeout=5)
        self._workers = []


def _term_as_interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)
