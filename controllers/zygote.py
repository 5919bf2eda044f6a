"""A controller zygote: ``python -m controllers.zygote FD`` imports the node once and forks controllers.

Starting ``python -m controllers.node`` costs the interpreter, the imports and building the law (the
hybrid MPC's problems, the explicit tables): seconds on a quiet machine, more than the 30 s start-up
timeout on a loaded one. The zygote pays that once. On each request it forks a process that runs
:func:`controllers.node.main` with the request's arguments, environment, working directory and log file,
exactly as the command line would; the laws it has built (registered names only, through
``controllers.registry``) are handed over by the fork, fresh (the zygote never runs them). The fork is separate from the harness, as the node is.

Protocol on the inherited SOCK_SEQPACKET socket FD: a request is one JSON message ``{"args": [...],
"env": {...}, "cwd": "..."}`` carrying the log file's descriptor (SCM_RIGHTS); the answer is ``{"pid": N}``
or ``{"error": "..."}``. The controller is forked twice, so it is re-parented to the requesting
process, which must be a child subreaper (``PR_SET_CHILD_SUBREAPER``) to wait for it. The zygote exits
when the socket closes.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from controllers import node, registry, runtime  # the imports this process exists to pay once
from controllers.model import VehicleModel

__all__ = ["main"]

_MAX_MSG = 1 << 20


class _LawCache:
    """Built laws by (registered name, model file bytes); the runtime's ``make_law`` in the forked
    controller returns the prebuilt one (a fresh copy: the zygote never runs it)."""

    def __init__(self, sock_fd: int) -> None:
        self.built: dict[tuple[str, str], tuple[Any, Any]] = {}  # key -> (factory, law)
        self._make = runtime.make_law
        self.sock_fd = sock_fd  # closed in each controller: only the zygote answers on it

    def prebuild(self, args: list[str]) -> None:
        """Build the law a request names, here in the zygote, if it is a registered one not built yet."""
        name = _opt(args, "--controller", "baseline") or "baseline"
        model = _opt(args, "--model", None)
        key = (name, _digest(model))
        if key in self.built or name not in registry.names():
            return
        try:
            factory = registry.load(name)
            m = VehicleModel.from_yaml(model) if model else VehicleModel()
            self.built[key] = (factory, self._make(factory, m))
        except Exception:  # the forked node loads and builds it itself and reports the error as it would
            return

    def install(self, args: list[str]) -> None:
        """In the forked controller: make_law returns the prebuilt law of this request's factory."""
        key = (_opt(args, "--controller", "baseline") or "baseline", _digest(_opt(args, "--model", None)))
        built = self.built.get(key)
        make = self._make

        def make_law(factory: Any, model: VehicleModel) -> Any:
            if built is not None and factory is built[0]:
                return built[1]
            return make(factory, model)

        runtime.make_law = make_law


def _opt(args: list[str], flag: str, default: str | None) -> str | None:
    for i, a in enumerate(args):
        if a == flag and i + 1 < len(args):
            return args[i + 1]
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
    return default


def _digest(path: str | None) -> str:
    if not path:
        return ""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return f"unreadable:{path}"


def _child(req: dict[str, Any], logfd: int, cache: _LawCache, middle: int) -> None:
    """The controller process: the node's main with the request's stdio, environment and directory."""
    # The node asks for SIGTERM when its parent dies (PR_SET_PDEATHSIG) and watches its parent pid:
    # both must see the requesting worker, so wait until the middle fork is gone and we are re-parented.
    while os.getppid() == middle:
        time.sleep(0.0005)
    try:
        os.close(cache.sock_fd)
        os.dup2(logfd, 1)
        os.dup2(logfd, 2)
        os.close(logfd)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(s, signal.SIG_DFL)
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        args = list(req["args"])
        sys.argv = ["controllers.node", *args]
        cache.install(args)
        code = node.main(args)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code if isinstance(code, int) else 1)


def _spawn(req: dict[str, Any], logfd: int, cache: _LawCache) -> int:
    """Fork twice; return the controller's pid (its parent, the middle fork, has already exited)."""
    r, w = os.pipe()
    mid = os.fork()
    if mid == 0:
        os.close(r)
        middle = os.getpid()
        pid = os.fork()
        if pid == 0:
            os.close(w)
            _child(req, logfd, cache, middle)
        os.write(w, str(pid).encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 64):
        data += chunk
    os.close(r)
    os.waitpid(mid, 0)
    return int(data)


def serve(sock: socket.socket) -> None:
    """Answer spawn requests until the socket closes."""
    cache = _LawCache(sock.fileno())
    while True:
        try:
            msg, fds, _flags, _addr = socket.recv_fds(sock, _MAX_MSG, 1)
        except (OSError, KeyboardInterrupt):
            return
        if not msg:
            return
        try:
            req = json.loads(msg)
            if len(fds) != 1:
                raise ValueError("expected one file descriptor (the log file)")
            cache.prebuild(list(req["args"]))
            pid = _spawn(req, fds[0], cache)
            answer: dict[str, Any] = {"pid": pid}
        except Exception as exc:
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        finally:
            for fd in fds:
                os.close(fd)
        try:
            sock.send(json.dumps(answer).encode())
        except OSError:
            return


def main(argv: list[str] | None = None) -> int:
    """``python -m controllers.zygote FD``: serve on the inherited socket FD."""
    args = sys.argv[1:] if argv is None else argv
    # The worker that started it decides when it ends (Ctrl-C reaches the whole process group; a worker
    # ignores SIGINT, and so, inherited, does this process from its start).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sock = socket.socket(fileno=int(args[0]))
    try:
        sock.send(b'{"ready": true}')
    except OSError:  # the worker ended while this process was still importing
        return 0
    serve(sock)
    return 0


if __name__ == "__main__":
    sys.exit(main())
