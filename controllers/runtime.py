"""The controller SDK's runtime: everything around a control law that the contract asks for.

A law is a class with ``reset(config)`` and ``step(inputs) -> ControlOutput`` (see
``controllers.base.Controller``). This runtime binds the link, announces itself with HEARTBEATs, validates
every sensor field (non-finite, absurd magnitude, stamp far from the last tick: rejected and counted in the
``rejected_frames`` internal, never an exception), feeds the estimator, answers each tick with the
internals and the setpoint stamped with that tick, and shuts down on SIGTERM/SIGINT, when the harness
process is gone, or after the idle timeout. A law that raises in ``step`` ends the process with
``EXIT_LAW_ERROR`` and its traceback in the log (the harness's verdict: "controller error").
"""

from __future__ import annotations

import inspect
import logging
import math
import os
import signal
import socket
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from controllers.base import ControlInput, Controller, Reference
from controllers.estimator import Estimator
from controllers.model import VehicleModel
from hil.links import contract, protocol
from hil.links.contract import ControllerConfig
from hil.links.link import Link, load_key, signing_timestamp
from hil.links.link import parse_url as parse_link_url
from hil.links.udp import LOOPBACK, MavlinkEndpoint

if TYPE_CHECKING:  # python-can and cantools (~1 s of import) only for a run whose config has a CAN bus
    from controllers.can_input import CanInput

__all__ = ["LawError", "Runtime", "make_law", "open_link", "parse_url", "serve"]

log = logging.getLogger("hil-controller")
_FLOAT32_MAX = 3.4028234663852886e38
_TACTILE_PADS = {v: k for k, v in protocol.TACTILE_NAMES.items()}


class LawError(RuntimeError):
    """The control law raised in ``step``; the cause is chained."""


def make_law(factory: Any, model: VehicleModel) -> Controller:
    """Instantiate a law: with ``model=`` when its constructor takes a model, else with no argument."""
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}  # type: ignore[assignment]
    law = factory(model=model) if "model" in params else factory()
    return law  # type: ignore[no-any-return]


def parse_url(url: str) -> None:
    """Check the harness's link URL (``udp:HOST:PORT`` or ``serial:DEVICE:BAUD``); ValueError (one line)."""
    u = parse_link_url(url)
    if u.scheme not in ("udp", "serial"):
        raise ValueError(f"--mavlink {url!r}: the controller takes udp:HOST:PORT or serial:DEVICE:BAUD")


def open_link(url: str, key_file: str | None = None) -> Link:
    """The controller's end of the harness's link URL (``udp:HOST:PORT`` or ``serial:DEVICE:BAUD``),
    signing with the key in ``key_file`` when given. ValueError (one line) when it cannot be opened."""
    from hil.links.serial import open_serial

    parse_url(url)
    u = parse_link_url(url)
    link: Link
    if u.scheme == "udp":
        bind = "::1" if ":" in u.host else LOOPBACK
        harness = _address(u.host, u.port)
        # Only the harness drives the controller: a stranger's SYSTEM_TIME would make it answer ticks
        # that were never sent, and its sensor frames would steer the estimate (found by hil.fuzz).
        # Pinned: the socket is connected to the harness, so a stranger's flood never fills its queue.
        link = MavlinkEndpoint(
            protocol.PLANT_SYSTEM,
            protocol.CONTROLLER_COMPONENT,
            (bind, 0),
            remote=harness,
            accept=lambda addr: addr == harness,
            pin=True,
        )
    else:
        try:
            link = open_serial(u.device, u.baud, protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT)
        except OSError as exc:
            raise ValueError(f"--mavlink {url}: {exc}") from None
    if key_file:
        link.set_key(load_key(key_file), signing_timestamp(), link_id=1)  # type: ignore[attr-defined]
    return link


def _address(host: str, port: int) -> tuple[str, int]:
    """``host:port`` as a received datagram's source reads (``localhost`` resolved to its address)."""
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except OSError:
        return (host, port)
    return (str(info[0][4][0]), port)


def _f32(v: float) -> float:
    """A value packable as float32: beyond its range is +-inf (struct.pack would raise)."""
    return v if -_FLOAT32_MAX <= v <= _FLOAT32_MAX or not math.isfinite(v) else math.copysign(math.inf, v)


#: message type -> (field, limit) of every checked field, flattened for the common case (all in range)
_LIMITS: dict[str, tuple[tuple[str, float], ...]] = {
    kind: tuple((name, lim.limit) for lim in lims for name in lim.fields)
    for kind, lims in contract.SENSOR_LIMITS.items()
}
_FORCE_SET = mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET


def _within_limits(msg: Any, kind: str) -> bool:
    """True when every checked field of ``msg`` is finite and within its limit (one chained comparison
    per value: NaN and inf fail it); False sends :meth:`Runtime.valid` to its field-by-field checks."""
    for name, limit in _LIMITS.get(kind, ()):
        if name == "afx" and not msg.type_mask & _FORCE_SET:
            continue
        raw = getattr(msg, name)
        if type(raw) is list:
            for v in raw:
                if not -limit <= v <= limit:
                    return False
        elif not -limit <= raw <= limit:
            return False
    return True


@dataclass
class Rejections:
    """Sensor frames the runtime refused, by cause (the sum is the ``rejected_frames`` internal)."""

    non_finite: int = 0
    magnitude: int = 0
    stamp: int = 0
    malformed: int = 0

    @property
    def total(self) -> int:
        """All rejected frames."""
        return self.non_finite + self.magnitude + self.stamp + self.malformed


class Runtime:
    """The link loop around one law: frames in (validated), estimator, law, internals and setpoint out."""

    def __init__(
        self,
        law: Controller,
        estimator: Estimator,
        link: Link,
        config: ControllerConfig,
        can: CanInput | None = None,
    ) -> None:
        self.ctrl = law
        self.est = estimator
        self.link = link
        self.config = config
        self.surface_x = None if config.surface is None else config.surface.x_ned
        self.contact_offset = config.contact_offset_m
        self.ref = Reference(0.0, 0.0, 0.0)
        self.have_ref = False
        self.last_tick_us = -1
        self.rej = Rejections()
        self.can = can  # routed sensor channels over CAN, drained before every tick
        self._logged = 0

    @property
    def rejected(self) -> int:
        """Frames rejected by this runtime's validation."""
        return self.rej.total

    def _reject(self, cause: str, kind: str, detail: str) -> None:
        setattr(self.rej, cause, getattr(self.rej, cause) + 1)
        if self._logged < 20 or self.rej.total % 1000 == 0:  # a flood must not flood the log
            self._logged += 1
            log.warning("%s rejected (%s): %s [%d rejected so far]", kind, cause, detail, self.rej.total)

    def valid(self, msg: Any) -> bool:
        """Whether a sensor or reference frame may reach the estimator; counts and logs when not."""
        kind = msg.get_type()
        try:
            within = _within_limits(msg, kind)
        except TypeError:  # a field of the wrong type: the checks below say which (or raise, "malformed")
            within = False
        for lim in () if within else contract.SENSOR_LIMITS.get(kind, ()):
            for name in lim.fields:
                if name == "afx" and not msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET:
                    continue
                raw = getattr(msg, name)
                for v in raw if isinstance(raw, list | tuple) else (raw,):
                    if not math.isfinite(v):
                        self._reject("non_finite", kind, f"{name} = {v}")
                        return False
                    if abs(v) > lim.limit:
                        self._reject("magnitude", kind, f"{name} = {v:g} (limit {lim.limit:g} {lim.unit})")
                        return False
        stamp = contract.STAMPS.get(kind)
        if stamp is not None:
            t_us = int(getattr(msg, stamp[0])) * stamp[1]
            ref = max(self.last_tick_us, 0)
            t = contract.TIMING
            if t_us > ref + t.stamp_ahead_s * 1e6 or t_us < ref - t.stamp_behind_s * 1e6:
                self._reject("stamp", kind, f"{stamp[0]} = {getattr(msg, stamp[0])} at tick {ref // 1000} ms")
                return False
        return True

    def _reference(self, msg: Any) -> None:
        force = None
        if msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET:
            force = float(msg.afx)
        x = msg.x if self.surface_x is None else msg.x + self.contact_offset - self.surface_x
        self.ref = Reference(x, msg.y, msg.z, msg.yaw, msg.vx, msg.vy, msg.vz, force)
        self.have_ref = True

    def handle(self, msg: Any) -> None:
        """Dispatch one received message; a bad one is counted, never raised (LawError excepted)."""
        kind = msg.get_type()
        try:
            if kind == "SYSTEM_TIME":
                t_us = int(msg.time_boot_ms) * 1000
                if 0 <= t_us <= contract.TIMING.max_sim_time_s * 1e6:
                    self.tick(t_us)
                else:
                    self._reject("stamp", kind, f"time_boot_ms = {msg.time_boot_ms}")
                return
            if kind not in contract.STAMPS or not self.valid(msg):
                return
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
                name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
                pad = _TACTILE_PADS.get(name.rstrip("\x00"))
                if pad is not None:
                    self.est.on_tactile(msg.time_boot_ms * 1000, pad, msg.value)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                self._reference(msg)
        except LawError:
            raise
        except Exception as exc:  # a field the checks above let through must not kill the unit under test
            self._reject("malformed", kind, repr(exc))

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
            dt=self.config.control_period_s,
            tactile_fresh=self.est.tactile_age_s() <= self.est.tactile_timeout_s,
            sigma_x=e.sigma_pos if xs is not None else 0.0,  # no surface: no gap to be unsure of
        )
        t0 = time.perf_counter()
        try:
            out = self.ctrl.step(inp)
        except Exception as exc:
            raise LawError(f"{type(self.ctrl).__name__}.step raised at t={t_us / 1e6:.3f} s") from exc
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
            + self.link.stats.rx_refused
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
        self.link.queue(protocol.internals(t_us, {k: _f32(float(v)) for k, v in internals.items()}))
        self.link.queue(
            protocol.attitude_target(
                t_us // 1000, _f32(out.roll), _f32(out.pitch), _f32(out.yaw), _f32(float(out.thrust))
            )
        )
        self.link.flush()


class _Stopped(Exception):
    """SIGTERM or SIGINT: the run is over (raised by the handler :func:`serve` installs)."""


def serve(
    factory: Any,
    *,
    mavlink_url: str,
    config: ControllerConfig,
    model: VehicleModel,
    tactile_timeout_s: float,
    idle_timeout_s: float = contract.TIMING.idle_timeout_s,
    signing_key: str | None = None,
) -> int:
    """Run one law until SIGTERM/SIGINT, the harness's exit, or ``idle_timeout_s`` without frames.

    Returns the process exit code: 0, or ``EXIT_LAW_ERROR`` when the law raised (traceback logged).
    """
    parse_url(mavlink_url)
    law = make_law(factory, model)
    reset = getattr(law, "reset", None)
    if callable(reset):
        try:
            reset(config)
        except Exception:
            log.exception("the control law raised in reset(config)")
            return contract.EXIT_LAW_ERROR
    if config.guards_ned and getattr(law, "obstacle_avoidance", False):
        # known obstacles: the coupled law (14) near a guard, the decoupled law elsewhere
        from controllers.hybrid.obstacle import ObstacleAvoidance

        law = ObstacleAvoidance.from_config(law, config.model_dump(), model)
    link = open_link(mavlink_url, signing_key)
    sx = None if config.surface is None else config.surface.x_ned
    est = Estimator(model, sx, config.contact_offset_m)
    est.tactile_timeout_s = tactile_timeout_s
    can_in = None
    if config.can is not None:
        from controllers.can_input import CanInput

        can_in = CanInput.from_config(config.can.model_dump(), est)
    rt = Runtime(law, est, link, config, can_in)
    stop = {"flag": False}

    def _stop(_s: int, _f: Any) -> None:
        # Raised, not only flagged: a flag alone waits out the poll's 0.1 s select (PEP 475 retries it),
        # and the harness waits for this exit at the end of every run.
        if not stop["flag"]:
            stop["flag"] = True
            raise _Stopped

    parent = os.getppid()
    name = getattr(law, "name", type(law).__name__)
    log.info("controller %s on %s -> %s", name, link.describe(), mavlink_url)
    connected = False
    last_rx = time.monotonic()
    last_hb = 0.0
    bad_seen = 0
    can_bad_seen = 0
    code = 0
    try:
        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        while not stop["flag"]:
            now = time.monotonic()
            if os.getppid() != parent:  # the harness is gone (even SIGKILLed): nothing will stop us
                log.warning("the harness process (pid %d) is gone; exiting", parent)
                break
            if not connected and now - last_hb > contract.TIMING.heartbeat_period_s:
                link.send(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
                last_hb = now
            frames = link.poll(0.1)
            if frames:
                last_rx = now
            elif now - last_rx > idle_timeout_s:
                log.warning("no frame from the harness for %.0f s; exiting", idle_timeout_s)
                break
            for f in frames:
                if f.msg is None:
                    continue
                connected = True
                rt.handle(f.msg)
            refused_new = getattr(link, "refused_new", None)
            while refused_new:
                log.warning("refusing datagrams from %s (not the harness)", refused_new.pop(0))
            if link.stats.rx_bad > bad_seen:
                log.warning("bad frames received: %d so far", link.stats.rx_bad)
                bad_seen = link.stats.rx_bad
            if can_in is not None and can_in.rejected + can_in.link.error_frames > can_bad_seen:
                can_bad_seen = can_in.rejected + can_in.link.error_frames
                log.warning("CAN frames rejected or error frames: %s", can_in.stats())
    except _Stopped:
        pass
    except LawError as exc:
        log.error("%s", exc, exc_info=exc.__cause__)
        code = contract.EXIT_LAW_ERROR
    log.info("rejected sensor frames at exit: %s", rt.rej)
    count_drops = getattr(link, "count_kernel_drops", None)
    if callable(count_drops):
        count_drops()
        if link.stats.rx_refused:
            log.info(
                "datagrams refused at exit (not the harness): %d read, %d dropped by the kernel, by source %s",
                link.stats.rx_refused,
                link.stats.rx_refused_dropped,
                link.stats.refused_by_source,
            )
    if can_in is not None:
        log.info("CAN counters at exit: %s", can_in.stats())
        can_in.close()
    link.close()
    return code
