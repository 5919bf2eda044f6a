"""``hil inject UNIT TYPE``: inject a failure into a running harness over MAVLink, with MAVSDK's Failure plugin.

UNIT and TYPE are MAVSDK's FailureUnit / FailureType names (case-insensitive), e.g.
``hil inject SENSOR_VIO OFF`` (mocap off) and ``hil inject SENSOR_VIO OK`` (restore). The harness's
ground-station endpoint (``hil.gcs``, default udp 127.0.0.1:14550) answers with COMMAND_ACK; MAVSDK's
result is printed. Exit codes: 0 accepted, 1 refused (UNSUPPORTED, DENIED, timeout ...), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from rich.console import Console

EXIT_OK, EXIT_REFUSED, EXIT_INPUT = 0, 1, 2
#: the ground-station endpoint's default UDP port (hil.gcs binds it); here so that ``hil inject`` does not
#: import the harness (scenario models, MuJoCo-side modules: seconds of start-up before the command goes out)
DEFAULT_PORT = 14550


def inject(unit: str, failure_type: str, instance: int = 0, url: str = "", timeout_s: float = 10.0) -> str:
    """Send one INJECT_FAILURE through MAVSDK; returns the FailureResult name (SUCCESS when accepted).

    Raises ValueError for an unknown unit or type name.
    """
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.failure import Failure, FailureError, FailureType, FailureUnit

    try:
        u = FailureUnit[unit.upper()]
    except KeyError:
        raise ValueError(
            f"unknown unit {unit!r} (expected one of: {', '.join(m.name for m in FailureUnit)})"
        ) from None
    try:
        t = FailureType[failure_type.upper()]
    except KeyError:
        raise ValueError(
            f"unknown type {failure_type!r} (expected one of: {', '.join(m.name for m in FailureType)})"
        ) from None
    url = url or f"udpout://127.0.0.1:{DEFAULT_PORT}"
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    drone = Mavsdk(cfg)
    try:
        res = drone.add_any_connection(url)
        if res != ConnectionResult.SUCCESS:
            raise ValueError(f"--connect {url}: {res.name}")
        system = drone.first_autopilot(timeout_s)
        if system is None:
            return "NO_SYSTEM"
        failure = Failure(system)
        try:
            return failure.inject(u, t, instance).name
        except FailureError as exc:
            return str(exc.result.name)
    finally:
        drone.destroy()
        cfg.destroy()


def cmd_inject(args: argparse.Namespace, console: Console) -> int:
    try:
        result = inject(args.unit, args.type, args.instance, args.connect, args.timeout)
    except ValueError as exc:
        Console(stderr=True).print(f"error: {exc}", markup=False, highlight=False)
        return EXIT_INPUT
    sys.stdout.write(f"{args.unit.upper()} {args.type.upper()} instance {args.instance}: {result}\n")
    return EXIT_OK if result == "SUCCESS" else EXIT_REFUSED


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil inject`` to the CLI."""
    p = sub.add_parser("inject", help="inject a failure into a running harness (MAVSDK Failure plugin)")
    p.add_argument("unit", help="MAVSDK FailureUnit, e.g. SENSOR_VIO, SYSTEM_MOTOR, SYSTEM_MAVLINK_SIGNAL")
    p.add_argument(
        "type", help="MAVSDK FailureType: OK, OFF, STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT"
    )
    p.add_argument("--instance", type=int, default=0, help="instance (0: all; motors 1-4)")
    p.add_argument(
        "--connect", default="", help=f"MAVSDK connection URL (default udpout://127.0.0.1:{DEFAULT_PORT})"
    )
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the harness (wall)")
    p.set_defaults(func=cmd_inject)
