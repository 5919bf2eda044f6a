"""The harness's side of starting a controller: which command runs, the config it gets, and how it ended.

The harness never imports a control law: registered names are looked up in the entry-point table
(``importlib.metadata``, no import), and ``module:Class`` is resolved by a child Python process. The
config file is the contract's :class:`~hil.links.contract.ControllerConfig`, built from the scenario.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.errors import InputError
from hil.links import contract
from hil.links.contract import ControllerConfig, Guard, Surface

if TYPE_CHECKING:
    from hil.scenario import Scenario

__all__ = [
    "Prestart",
    "config_for",
    "controller_command",
    "describe_exit",
    "is_runtime",
    "is_law_spec",
    "prestart",
    "registered_names",
    "stop",
    "write_config",
]

_LAW_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def registered_names() -> list[str]:
    """The control laws registered under the contract's entry-point group (sorted; nothing imported)."""
    return sorted(contract.registered_laws())


def is_law_spec(spec: str) -> bool:
    """Whether ``spec`` names a Python law as ``module:Class`` (rather than a command line)."""
    return bool(_LAW_SPEC.match(spec))


def _expected() -> str:
    names = registered_names()
    return f"one of {', '.join(names) if names else '(none registered)'}, module:Class, or a command line"


def _resolve_in_child(spec: str) -> None:
    """Check that ``module:Class`` imports, in a child process (the harness imports no control law)."""
    res = subprocess.run(
        [sys.executable, "-m", "controllers.registry", "--resolve", spec],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    if res.returncode != 0:
        why = (res.stderr.strip().splitlines() or ["cannot be loaded"])[-1]
        raise InputError(f"controller: {why} (expected {_expected()})")


def controller_command(
    spec: str | list[str], mavlink_url: str, config: Path, model: Path | None = None
) -> list[str]:
    """The argv of the controller: a registered name, ``module:Class``, or any command line.

    ``model``: a VehicleModel YAML (e.g. identified attitude parameters) handed to a Python law as
    ``--model``. A command line may use ``{mavlink_url}`` and ``{config}``; both are also in the environment
    (``$HIL_MAVLINK_URL``, ``$HIL_CONFIG``). Raises InputError (exit 2) naming the registered laws when the
    name, module, class or program does not exist.
    """
    if isinstance(spec, str) and (spec in registered_names() or is_law_spec(spec)):
        if spec not in registered_names():
            _resolve_in_child(spec)
        return [
            sys.executable,
            "-m",
            "controllers.node",
            "--controller",
            spec,
            "--mavlink",
            mavlink_url,
            "--config",
            str(config),
        ] + ([] if model is None else ["--model", str(model)])
    argv = shlex.split(spec) if isinstance(spec, str) else list(spec)
    if not argv:
        raise InputError(f"controller: empty command (expected {_expected()})")
    argv = [a.replace("{mavlink_url}", mavlink_url).replace("{config}", str(config)) for a in argv]
    exe = argv[0]
    found = shutil.which(exe) if os.sep not in exe else (exe if os.access(exe, os.X_OK) else None)
    if found is None:
        raise InputError(
            f"controller: {exe!r} is not a registered law nor a program (expected {_expected()})"
        )
    return argv


def config_for(
    sc: Scenario,
    *,
    control_period_s: float,
    lockstep: bool,
    can: dict[str, Any] | None = None,
    contact_offset_m: float | None = None,
) -> ControllerConfig:
    """The controller config of a run of ``sc``: the a-priori geometry and the link's timing, no truth."""
    from hil.links.frames import world_to_ned

    w = sc.world
    surface_x = w.wall.x_m if w.wall is not None else (None if w.pipe_wall is None else w.pipe_wall.x_m)
    guards = [
        Guard(
            center=tuple(float(c) for c in world_to_ned(o.center)),  # type: ignore[arg-type]
            half_size=tuple(float(h) + o.guard_margin_m for h in o.half_size),  # type: ignore[arg-type]
        )
        for o in w.obstacles
    ]
    kw: dict[str, Any] = {} if contact_offset_m is None else {"contact_offset_m": contact_offset_m}
    return ControllerConfig(
        surface=None if surface_x is None else Surface(x_ned=float(surface_x)),
        guards_ned=guards,
        control_period_s=control_period_s,
        lockstep=lockstep,
        can=None if can is None else contract.CanBus.model_validate(can),
        **kw,
    )


def write_config(path: Path, cfg: ControllerConfig) -> Path:
    """Write the config file the controller reads with ``ControllerConfig.load``."""
    path.write_text(cfg.to_json())
    return path


def is_runtime(argv: list[str]) -> bool:
    """Whether ``argv`` runs the shipped runtime (``controllers.node``), whose exit codes the contract defines."""
    return argv[1:3] == ["-m", "controllers.node"]


def describe_exit(code: int, t_s: float, runtime: bool = True) -> str:
    """The verdict reason for a controller that exited with ``code`` at sim ``t_s``.

    ``runtime``: the controller is the shipped runtime, so ``EXIT_LAW_ERROR`` means its law raised; any other
    program's exit codes are its own.
    """
    if runtime and code == contract.EXIT_LAW_ERROR:
        return f"controller error: the control law raised at t={t_s:.3f} s (traceback in the controller log)"
    how = f"signal {-code}" if code < 0 else f"code {code}"
    return f"controller exited ({how}) at t={t_s:.3f} s"


def stop(proc: subprocess.Popen[Any]) -> None:
    """End the controller by the contract's shutdown rule: SIGCONT + SIGTERM, SIGKILL after the grace."""
    if proc.poll() is not None:
        return
    grace = contract.TIMING.shutdown_grace_s
    try:
        proc.send_signal(signal.SIGCONT)  # a hung (SIGSTOPped) controller must be able to see SIGTERM
        proc.send_signal(getattr(signal, contract.TIMING.shutdown_signal))
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=grace)
    except ProcessLookupError:
        pass


@dataclass
class Prestart:
    """A controller started before the harness builds its plant and recorder, so that its interpreter
    start-up, imports and law build (seconds) overlap the harness's own (``hil run``, one run at a time).

    The runner adopts it (:meth:`adopt`): the plant's link takes over ``sock``, which the controller was
    pointed at, and the run's files are the ones named here. Until then :meth:`release` undoes it all: the
    controller is stopped, the socket closed, the config and log files removed (a run that never started
    leaves nothing).
    """

    proc: subprocess.Popen[bytes]
    sock: socket.socket  # the plant's UDP socket on 127.0.0.1, bound before the spawn
    argv: list[str]
    url: str
    recording: Path  # the run's MCAP file name (the config and log are named after it)
    spawned: float  # time.monotonic() at the spawn
    adopted: bool = False

    @property
    def config(self) -> Path:
        """The controller config file the controller was given."""
        return self.recording.with_suffix(".controller.json")

    @property
    def log(self) -> Path:
        """The controller's stdout and stderr."""
        return self.recording.with_suffix(".controller.log")

    def adopt(self) -> socket.socket:
        """The runner takes the controller, the socket and the files over; returns the socket."""
        self.adopted = True
        return self.sock

    def release(self) -> None:
        """Undo the start unless a run adopted it (idempotent)."""
        if self.adopted:
            return
        self.adopted = True
        stop(self.proc)
        self.sock.close()
        for f in (self.config, self.log):
            f.unlink(missing_ok=True)


def recording_path(out_dir: Path, name: str, seed: int) -> Path:
    """The MCAP file of a run started now: ``NAME-sSEED-UTCSTAMP-PID.mcap`` in ``out_dir``."""
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    return Path(out_dir) / f"{name}-s{seed}-{stamp}-{os.getpid()}.mcap"


def prestart(
    sc: Scenario,
    out_dir: Path,
    *,
    seed: int | None = None,
    controller: str | list[str] | None = None,
    clock_mode: str | None = None,
    scenario_path: Path | None = None,
    link: str | None = None,
    signing_key: str | Path | None = None,
    peer: str | None = None,
    profile: str | None = None,
) -> Prestart | None:
    """Start the run's controller now, before the harness is built; None where this run's set-up needs
    the harness first (another link than the default loopback UDP, signing, a fixed peer, the PX4
    profile, channels on CAN, an external unit) or when the controller model file is missing (the
    runner then says so). Call only after the scenario and flags validated (exit 2 starts nothing).
    """
    from hil.plant import CONTACT_OFFSET_M  # already imported by the scenario's mission check
    from hil.sensors import period_us

    spec = controller if controller is not None else sc.controller
    if (
        spec == "external"
        or link is not None
        or sc.links.mavlink != "udp:127.0.0.1:0"
        or signing_key is not None
        or peer is not None
        or (profile or sc.links.profile) != "native"
        or sc.links.can_channels()
    ):
        return None
    model: Path | None = None
    if sc.controller_model is not None:
        model = Path(sc.controller_model)
        if not model.is_absolute() and scenario_path is not None:
            model = Path(scenario_path).parent / model
        if not model.is_file():
            return None
        model = model.resolve()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = recording_path(out_dir, sc.name, sc.seed if seed is None else seed)
    from hil.links.udp import bound_socket

    sock = bound_socket(("127.0.0.1", 0), pin=True)  # as the plant's link would bind it (hil.links.udp)
    try:
        url = f"udp:127.0.0.1:{sock.getsockname()[1]}"
        cfg_path = path.with_suffix(".controller.json")
        argv = controller_command(spec, url, cfg_path, model)
        mode = clock_mode or sc.clock.mode
        cfg = config_for(
            sc,
            control_period_s=period_us(sc.rates.control_hz) / 1e6,
            lockstep=mode == "lockstep",
            contact_offset_m=CONTACT_OFFSET_M,
        )
        write_config(cfg_path, cfg)
        env = {**os.environ, contract.URL_ENV: url, contract.CONFIG_ENV: str(cfg_path)}
        with open(path.with_suffix(".controller.log"), "wb") as logf:
            proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, env=env)
    except BaseException:
        sock.close()
        for f in (path.with_suffix(".controller.json"), path.with_suffix(".controller.log")):
            f.unlink(missing_ok=True)
        raise
    return Prestart(proc, sock, argv, url, path, time.monotonic())
