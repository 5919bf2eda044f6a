"""``hil-controller``: the controller process, the unit under test, speaking only the documented link.

It binds its own UDP port on loopback, announces itself with HEARTBEATs to the harness's URL, feeds the
sensor frames into the estimator, and answers every tick marker (SYSTEM_TIME) with the controller's
internals (DEBUG_FLOAT_ARRAY "CTRL") and then the setpoint (SET_ATTITUDE_TARGET, stamped with the tick
it answers). It never sees the plant, the truth or the faults.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from controllers.base import ControlInput, Controller, Reference
from controllers.can_input import CanInput
from controllers.estimator import TACTILE_TIMEOUT_S, Estimator
from controllers.model import VehicleModel
from hil.links import protocol
from hil.links.link import Link, load_key, parse_url, signing_timestamp
from hil.links.serial import open_serial
from hil.links.udp import LOOPBACK, MavlinkEndpoint

log = logging.getLogger("hil-controller")
CONTROLLERS = ("baseline", "hybrid-online", "hybrid-explicit")


def make_controller(name: str, model: VehicleModel) -> Controller:
    """The control law called ``name``."""
    if name == "baseline":
        from controllers.baseline import Baseline

        return Baseline(model)
    if name == "hybrid-online":
        from controllers.hybrid.controller import HybridOnline

        return HybridOnline(model)
    if name == "hybrid-explicit":
        from controllers.hybrid.explicit import HybridExplicit

        return HybridExplicit(model)
    raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")


def open_link(url: str, key_file: str | None = None) -> Link:
    """The controller's end of the harness's link URL (``udp:HOST:PORT`` or ``serial:DEVICE:BAUD``),
    signing with the key in ``key_file`` when given. ValueError (one line) when it cannot be opened."""
    u = parse_url(url)
    link: Link
    if u.scheme == "udp":
        bind = "::1" if ":" in u.host else LOOPBACK
        link = MavlinkEndpoint(
            protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT, (bind, 0), remote=(u.host, u.port)
        )
    elif u.scheme == "serial":
        try:
            link = open_serial(u.device, u.baud, protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT)
        except OSError as exc:
            raise ValueError(f"--mavlink {url}: {exc}") from None
    else:
        raise ValueError(f"--mavlink {url!r}: the controller takes udp:HOST:PORT or serial:DEVICE:BAUD")
    if key_file:
        link.set_key(load_key(key_file), signing_timestamp(), link_id=1)  # type: ignore[attr-defined]
    return link


class Node:
    """The controller's link loop: frames in, estimator, control law, setpoints out."""

    def __init__(
        self,
        controller: Controller,
        estimator: Estimator,
        link: Link,
        surface_x: float | None,
        contact_offset: float,
        can: CanInput | None = None,
    ) -> None:
        self.ctrl = controller
        self.est = estimator
        self.link = link
        self.surface_x = surface_x
        self.contact_offset = contact_offset
        self.ref = Reference(0.0, 0.0, 0.0)
        self.have_ref = False
        self.last_tick_us = -1
        self.rejected = 0
        self.can = can  # routed sensor channels over CAN, drained before every tick

    def _reference(self, msg: Any) -> None:
        vals = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw]
        if not all(math.isfinite(v) for v in vals):
            self.rejected += 1
            return
        force = None
        if msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET and math.isfinite(msg.afx):
            force = float(msg.afx)
        x = msg.x if self.surface_x is None else msg.x + self.contact_offset - self.surface_x
        self.ref = Reference(x, msg.y, msg.z, msg.yaw, msg.vx, msg.vy, msg.vz, force)
        self.have_ref = True

    def handle(self, msg: Any) -> None:
        """Dispatch one received message."""
        kind = msg.get_type()
        if kind == "ATTITUDE_QUATERNION":
            self.est.on_attitude(
                msg.time_boot_ms * 1000,
                (msg.q1, msg.q2, msg.q3, msg.q4),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )
        elif kind == "HIGHRES_IMU":
            self.est.on_imu(msg.time_usec, (msg.xacc, msg.yacc, msg.zacc))
        elif kind == "ATT_POS_MOCAP":
            self.est.on_mocap(msg.time_usec, (msg.x, msg.y, msg.z))
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
            for pad, key in protocol.TACTILE_NAMES.items():
                if name == key:
                    self.est.on_tactile(msg.time_boot_ms * 1000, pad, msg.value)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._reference(msg)
        elif kind == "SYSTEM_TIME":
            self.tick(int(msg.time_boot_ms) * 1000)

    def tick(self, t_us: int) -> None:
        """Answer the tick at sim time ``t_us``: internals first, then the setpoint (which closes it)."""
        self.last_tick_us = t_us
        if self.can is not None:
            self.can.before_tick(t_us)
        self.est.predict(t_us)
        e = self.est.estimate()
        xs = self.est.x_surface()
        x = xs if xs is not None else float(e.pos[0])
        ref = self.ref if self.have_ref else Reference(x, float(e.pos[1]), float(e.pos[2]), float(e.rpy[2]))
        inp = ControlInput(
            t=t_us / 1e6,
            x_lon=np.array([x, e.vel[0], e.rpy[1], e.rates[1]]),
            x_lat=np.array([e.pos[1], e.vel[1], e.rpy[0], e.rates[0]]),
            x_alt=np.array([e.pos[2], e.vel[2]]),
            psi=float(e.rpy[2]),
            contact=e.contact,
            ref=ref,
            tactile_fresh=self.est.tactile_age_s() <= self.est.tactile_timeout_s,
        )
        t0 = time.perf_counter()
        out = self.ctrl.step(inp)
        solve_us = (time.perf_counter() - t0) * 1e6
        self.est.on_command(out.thrust)
        internals = {
            "cost": math.nan,
            **out.internals,
            "solve_time_us": solve_us,
            "est_x": e.pos[0],
            "est_y": e.pos[1],
            "est_z": e.pos[2],
            "est_vx": e.vel[0],
            "est_vy": e.vel[1],
            "est_vz": e.vel[2],
            "est_sigma_pos": e.sigma_pos,
            "mocap_age_s": e.mocap_age_s if math.isfinite(e.mocap_age_s) else -1.0,
            "x_surface": x,
            "rejected_frames": self.rejected
            + self.est.rejected
            + self.link.stats.rx_bad
            + (self.can.rejected if self.can is not None else 0),
            "tactile_age_s": min(self.est.tactile_age_s(), 1e6),
            **{f"tactile_{pad}": force for pad, force in self.est.touch.items()},
            "contact": 1.0 if e.contact else 0.0,
            "force_ref": math.nan if ref.force is None else float(ref.force),
        }
        for key in ("mode_lon", "mode_lat", "mode_alt"):
            internals.setdefault(key, 1.0 if out.mode == "PI" else 0.0)
        if t_us % 1_000_000 == 0:
            self.link.queue(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
        self.link.queue(protocol.internals(t_us, internals))
        self.link.queue(protocol.attitude_target(t_us // 1000, out.roll, out.pitch, out.yaw, out.thrust))
        self.link.flush()


def _load_config(path: str | None) -> dict[str, Any]:
    if not path:
        return {}
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--config {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path}: expected a JSON object")
    return data


def serve(args: argparse.Namespace) -> int:
    """Run the node until the harness goes quiet, or SIGTERM/SIGINT."""
    cfg = _load_config(args.config)
    model = VehicleModel.from_yaml(args.model) if args.model else VehicleModel()
    surface = cfg.get("surface")
    surface_x = float(surface["x_ned"]) if surface else None
    offset = float(cfg.get("contact_offset_m", 0.312))
    link = open_link(args.mavlink, args.signing_key)
    ctrl = make_controller(args.controller, model)
    if cfg.get("guards_ned") and args.controller.startswith("hybrid-"):
        # known obstacles: the coupled law (14) near a guard, the decoupled law elsewhere
        from controllers.hybrid.obstacle import ObstacleAvoidance

        ctrl = ObstacleAvoidance.from_config(ctrl, cfg, model)
    est = Estimator(model, surface_x, offset)
    est.tactile_timeout_s = args.tactile_timeout_s
    can_in = CanInput.from_config(cfg["can"], est) if cfg.get("can") else None
    node = Node(ctrl, est, link, surface_x, offset, can_in)
    stop = {"flag": False}

    def _stop(_s: int, _f: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    log.info("controller %s on %s -> %s", ctrl.name, link.describe(), args.mavlink)
    connected = False
    last_rx = time.monotonic()
    last_hb = 0.0
    bad_seen = 0
    can_bad_seen = 0
    while not stop["flag"]:
        now = time.monotonic()
        if not connected and now - last_hb > 0.5:
            link.send(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
            last_hb = now
        frames = link.poll(0.1)
        if frames:
            last_rx = now
        elif now - last_rx > args.idle_timeout:
            log.warning("no frame from the harness for %.0f s; exiting", args.idle_timeout)
            break
        for f in frames:
            if f.msg is None:
                continue
            connected = True
            try:
                node.handle(f.msg)
            except Exception:  # a malformed field must not kill the unit under test: count and go on
                node.rejected += 1
                log.exception("frame %s rejected", f.msg.get_type())
        if link.stats.rx_bad > bad_seen:
            log.warning("bad frames received: %d so far", link.stats.rx_bad)
            bad_seen = link.stats.rx_bad
        if can_in is not None and can_in.rejected + can_in.link.error_frames > can_bad_seen:
            can_bad_seen = can_in.rejected + can_in.link.error_frames
            log.warning("CAN frames rejected or error frames: %s", can_in.stats())
    if can_in is not None:
        log.info("CAN counters at exit: %s", can_in.stats())
        can_in.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil-controller`` (``hil-controller build ...`` builds the explicit tables)."""
    rest = sys.argv[1:] if argv is None else argv
    if rest and rest[0] == "build":
        from controllers.hybrid.tables import build_main

        return build_main(rest[1:])
    p = argparse.ArgumentParser(prog="hil-controller", description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="baseline", choices=CONTROLLERS)
    p.add_argument(
        "--mavlink", required=True, help="the harness's link: udp:127.0.0.1:PORT or serial:DEVICE:BAUD"
    )
    p.add_argument("--signing-key", help="MAVLink 2 signing key file (64 hex digits or a passphrase)")
    p.add_argument("--config", help="the run's controller config (JSON written by the harness)")
    p.add_argument("--model", help="VehicleModel overrides (YAML), e.g. identified attitude parameters")
    p.add_argument(
        "--tactile-timeout-s",
        type=float,
        default=TACTILE_TIMEOUT_S,
        help="tactile older than this (sim s) is contact unknown = no contact; inf holds the last reading",
    )
    p.add_argument("--idle-timeout", type=float, default=30.0, help="exit after this long without frames (s)")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr
    )
    try:
        return serve(args)
    except ValueError as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    sys.exit(main())
