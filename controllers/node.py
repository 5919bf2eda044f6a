"""``hil-controller``: the controller process, the unit under test, speaking only the documented link.

It runs one control law, found by name in the ``aerial_hil.controllers`` entry points or given as
``module:Class`` (controllers.registry), inside the SDK's runtime (controllers.runtime): HEARTBEATs, sensor
frames validated into the estimator, each tick marker (SYSTEM_TIME) answered with the internals
(DEBUG_FLOAT_ARRAY "CTRL") and the setpoint (SET_ATTITUDE_TARGET, stamped with the tick it answers). It
never sees the plant, the truth or the faults. The contract: docs/controller-contract.md.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

from hil.links import contract

log = logging.getLogger("hil-controller")


def exit_with_parent() -> None:
    """Ask Linux for SIGTERM when the harness (the parent) dies, even by SIGKILL: nothing lingers.

    Called first thing, so it covers the law's import and construction too (they can take seconds);
    the serve loop also watches the parent pid, which covers other systems and the race with fork.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def build_parser() -> argparse.ArgumentParser:
    """The options of ``hil-controller`` (one place, so link options can be added alongside)."""
    p = argparse.ArgumentParser(prog="hil-controller", description=__doc__.splitlines()[0])
    p.add_argument(
        "--controller",
        default="baseline",
        help="a registered law (python -m controllers.registry --list) or module:Class",
    )
    p.add_argument(
        "--mavlink",
        default=os.environ.get(contract.URL_ENV),
        help=f"the harness's link: udp:127.0.0.1:PORT or serial:DEVICE:BAUD (default ${contract.URL_ENV})",
    )
    p.add_argument("--signing-key", help="MAVLink 2 signing key file (64 hex digits or a passphrase)")
    p.add_argument(
        "--config",
        default=os.environ.get(contract.CONFIG_ENV),
        help=f"the run's controller config, JSON (hil.links.contract.ControllerConfig; default ${contract.CONFIG_ENV})",
    )
    p.add_argument("--model", help="VehicleModel overrides (YAML), e.g. identified attitude parameters")
    p.add_argument(
        "--tactile-timeout-s",
        type=float,
        default=None,
        help="tactile older than this (sim s) is contact unknown = no contact; inf holds the last reading",
    )
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=contract.TIMING.idle_timeout_s,
        help="exit after this long without frames (s)",
    )
    return p


def serve(args: argparse.Namespace) -> int:
    """Load the law and the config, then run the runtime; exit 2 on bad input (one line logged)."""
    from controllers.registry import UnknownLaw, load

    try:
        factory = load(args.controller)  # imports only the chosen law
        cfg = contract.ControllerConfig.load(args.config)
        from controllers.estimator import TACTILE_TIMEOUT_S
        from controllers.model import VehicleModel
        from controllers.runtime import parse_url
        from controllers.runtime import serve as run_law

        parse_url(args.mavlink)
        model = VehicleModel.from_yaml(args.model) if args.model else VehicleModel()
    except (UnknownLaw, ValueError) as exc:
        log.error("%s", exc)
        return contract.EXIT_BAD_INPUT
    timeout = TACTILE_TIMEOUT_S if args.tactile_timeout_s is None else args.tactile_timeout_s
    return run_law(
        factory,
        mavlink_url=args.mavlink,
        config=cfg,
        model=model,
        tactile_timeout_s=timeout,
        idle_timeout_s=args.idle_timeout,
        signing_key=args.signing_key,
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil-controller`` (``hil-controller build ...`` builds the explicit tables)."""
    rest = sys.argv[1:] if argv is None else argv
    if rest and rest[0] == "build":
        from controllers.hybrid.tables import build_main

        return build_main(rest[1:])
    if rest and rest[0] == "export-c":
        from controllers.hybrid.export_c import export_main

        return export_main(rest[1:])
    parser = build_parser()
    args = parser.parse_args(rest)
    if not args.mavlink:
        parser.error(f"--mavlink is required (or ${contract.URL_ENV})")
    exit_with_parent()
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr
    )
    return serve(args)


def run() -> None:
    """Console entry point: :func:`main`, then leave at once.

    Why ``os._exit``: the interpreter's teardown of a large law (the explicit tables, numba) took 3.7 s
    at load 18, past the contract's shutdown grace; everything worth keeping (sockets, CAN bus, log) is
    closed and flushed by then.
    """
    code = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
