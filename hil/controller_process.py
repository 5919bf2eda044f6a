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
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.errors import InputError
from hil.links import contract
from hil.links.contract import ControllerConfig, Guard, Surface

if TYPE_CHECKING:
    from hil.scenario import Scenario

__all__ = [
    "config_for",
    "controller_command",
    "describe_exit",
    "is_runtime",
    "is_law_spec",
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
