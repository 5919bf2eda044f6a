"""The harness's CAN node: routed sensor frames onto the bus, CAN recorded, CAN faults, the stale-contact check.

Created by the runner for every run (passive when nothing is routed over CAN); it sees the run through
:class:`faults.base.RunView`. Its frames pass the CAN faults (:class:`faults.can.CanFaultSet`, started
and ended by the fault engine) on their way to the bus. Per physics step (:meth:`CanBridge.step`) it lets
the second node of a fault (babbler, error frames) send, and drains
the harness's own receive queue: frames from other nodes are decoded and recorded (``bus->plant``), bad
ones counted and logged, never raised. Its own frames (python-can's udp_multicast loops them back) are
recognised and skipped.

Recorded: ``/bus/can/raw`` (every frame: id, dlc, data base64, direction, ok, error, msg) and decoded
``/bus/can/<MSG>`` (the DBC signals in SI units, NED/FRD, plus direction and sim time_us).
Directions: ``plant->ctrl`` (the harness's node), ``fault->bus`` (the second node of a fault),
``bus->plant`` (anything else the harness received).
"""

from __future__ import annotations

import collections
import math
from typing import TYPE_CHECKING, Any

import can

from faults.base import RunView
from faults.can import CanFaultSet
from hil.checks import CheckResult
from hil.links import protocol
from hil.links.can import (
    CanLink,
    encode_accel,
    encode_angular_rate,
    encode_attitude,
    encode_hil_time,
    encode_mocap_position,
    encode_tactile,
    load_database,
    open_bus,
)
from hil.links.can_route import LinksCfg, NoStaleContactClaim
from hil.links.frames import quat_to_euler
from hil.record import topics
from hil.scenario import ScenarioError

if TYPE_CHECKING:
    from hil.links.channels import SensorFrame
    from hil.links.udp import Received

_ECHO_LIMIT = 100_000  # frames awaiting their loop-back before the echo table is reset


def _key(msg: can.Message) -> tuple[int, bool, bytes]:
    return (msg.arbitration_id, bool(msg.is_error_frame), bytes(msg.data))


class CanBridge:
    """The harness side of the CAN link for one run (see the module docstring)."""

    def __init__(self, runner: RunView, links: LinksCfg, faults: CanFaultSet) -> None:
        self.runner = runner
        self.cfg = links
        self.routed = set(self.cfg.can_channels())
        self.db = load_database()
        self.link: CanLink | None = None
        self.second: can.BusABC | None = None
        self.faults = faults
        if faults.faults and not self.routed:
            raise ScenarioError(
                "faults: a fault targets can, but no channel is routed over CAN (links.route)"
            )
        self._echo: collections.Counter[tuple[int, bool, bytes]] = collections.Counter()
        self._time_sent_us = -1
        self.stats: dict[str, int] = {"tx_suppressed": 0, "foreign_on_own_id": 0, "rx_bad": 0}
        # the stale-contact check: when tactile last reached the controller, and its contact claims
        self.tactile_delivered_us: list[int] = []
        self.claims: list[tuple[int, float, float]] = []  # (sim us, mode_lon, tactile age s at that tick)
        runner.trace.extra_checks[NoStaleContactClaim] = self.check_stale_claim

    # -- lifecycle -----------------------------------------------------------------------------------
    def open(self) -> dict[str, Any] | None:
        """Open the bus when a channel is routed over CAN; the bus parameters for the controller config."""
        if not self.routed:
            return None
        c = self.cfg.can
        if c.interface == "virtual":
            raise ScenarioError(
                "links.can.interface: virtual is an in-process bus and the controller is a separate "
                "process; use udp_multicast (or socketcan)"
            )
        channel = c.resolved_channel()
        kw: dict[str, Any] = {"port": c.port} if c.interface == "udp_multicast" else {}
        try:
            bus = open_bus(c.interface, channel, **kw)
        except (OSError, can.CanError) as exc:
            raise ScenarioError(f"links.can: cannot open {c.interface} bus {channel}: {exc}") from None
        port = int(getattr(bus, "port", 0))
        self.link = CanLink(bus, self.db)
        if self.faults.needs_second_node:
            self.second = open_bus(c.interface, channel, **({"port": port} if port else {}))
        return {
            "interface": c.interface,
            "channel": channel,
            "port": port,
            "route": sorted(self.routed),
        }

    def close(self, log: bool = True) -> None:
        """Log the counters and fault states to /log (``log``: a recording to log to), then shut the
        buses down."""
        r = self.runner
        if self.link is not None and log:
            counters = {**self.link.stats(), **self.stats, "echo_pending": sum(self._echo.values())}
            r.log("info", f"can counters: {counters}")
        for bus in (self.link.bus if self.link else None, self.second):
            if bus is not None:
                bus.shutdown()
        self.link = None
        self.second = None

    # -- recording -----------------------------------------------------------------------------------
    def _record(self, direction: str, msg: can.Message, name: str, ok: bool, error: str = "") -> None:
        t = self.runner.plant.t_us
        self.runner.record(
            topics.CAN_RAW,
            t,
            {
                "direction": direction,
                "id": int(msg.arbitration_id),
                "is_extended_id": bool(msg.is_extended_id),
                "is_error_frame": bool(msg.is_error_frame),
                "dlc": int(msg.dlc),
                "data": bytes(msg.data),
                "ok": ok,
                "msg": name,
                "error": error,
            },
        )
        if not ok or not name:
            return
        try:
            signals = self.db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
        except Exception:  # our record of a frame must never crash the run
            return
        if not isinstance(signals, dict):
            return
        row: dict[str, Any] = {str(k): v for k, v in signals.items() if isinstance(v, int | float)}
        row["direction"] = direction
        self.runner.record(topics.can_topic(name), t, row, topics.can_schema(name))

    def _send(self, msg: can.Message, name: str) -> None:
        assert self.link is not None
        out = self.faults.filter(msg, name)
        if out is None:
            self.stats["tx_suppressed"] += 1
            return
        self._echo[_key(out)] += 1
        if len(self._echo) > _ECHO_LIMIT:
            self._echo.clear()
        try:
            self.link.send_message(out)
        except can.CanError as exc:
            self.runner.log("warning", f"can send {name} failed: {exc}")
            return
        self._record("plant->ctrl", out, name, True)
        if name.startswith("TACTILE_"):
            self.tactile_delivered_us.append(self.runner.plant.t_us)

    # -- tx ------------------------------------------------------------------------------------------
    def publish(self, frame: SensorFrame) -> bool:
        """Send ``frame`` over CAN when its channel is routed there (True), else leave it to MAVLink (False)."""
        if frame.channel not in self.routed:
            if frame.channel == "tactile":
                self.tactile_delivered_us.append(frame.t_us)
            return False
        if self.link is None:
            return True
        t = frame.t_us
        if self._time_sent_us != t:
            self._time_sent_us = t
            self._send(encode_hil_time(t, counter=(t // self.runner.dt_us) % 16), "HIL_TIME")
        d = frame.data
        if frame.channel == "attitude":
            roll, pitch, yaw = quat_to_euler(d["q"])
            r = [float(v) for v in d["rates"]]
            self._send(encode_angular_rate(r[0], r[1], r[2], t), "ANGULAR_RATE")
            self._send(encode_attitude(roll, pitch, yaw, t), "ATTITUDE")
        elif frame.channel == "imu":
            a = [float(v) for v in d["acc"]]
            if "attitude" not in self.routed:
                g = [float(v) for v in d["gyro"]]
                self._send(encode_angular_rate(g[0], g[1], g[2], t), "ANGULAR_RATE")
            self._send(encode_accel(a[0], a[1], a[2], t), "ACCEL")
        elif frame.channel == "mocap":
            p = [float(v) for v in d["pos"]]
            xy, z = encode_mocap_position(p[0], p[1], p[2], t)
            self._send(xy, "MOCAP_POSITION")
            self._send(z, "MOCAP_POSITION_Z")
        elif frame.channel == "tactile":
            for pad in ("front", "back"):
                force = float(d[pad][0])
                name = "TACTILE_FRONT" if pad == "front" else "TACTILE_BACK"
                counter = self.link._next_counter(name)
                self._send(encode_tactile(pad, force > 0.0, force, t, counter=counter), name)
        return True

    # -- per step ------------------------------------------------------------------------------------
    def step(self, runner: RunView) -> None:
        """RunView step hook: CAN faults, the second node's frames, and the harness's receive queue."""
        if self.link is None:
            return
        if self.second is not None:
            for msg in self.faults.disturb(runner.plant.t_us):
                self._echo[_key(msg)] += 1
                try:
                    self.second.send(msg)
                except can.CanError as exc:
                    runner.log("warning", f"can fault node send failed: {exc}")
                    continue
                name = "" if msg.is_error_frame else self._name(msg.arbitration_id)
                self._record(
                    "fault->bus",
                    msg,
                    name,
                    not msg.is_error_frame,
                    "error frame" if msg.is_error_frame else "",
                )
            self._discard(self.second)
        self._drain()

    @staticmethod
    def _discard(bus: can.BusABC) -> None:
        """Empty ``bus``'s receive queue (the second node only talks), bad datagrams included."""
        for _ in range(10_000):
            try:
                if bus.recv(0.0) is None:
                    return
            except can.CanError:
                continue

    def _name(self, frame_id: int) -> str:
        try:
            return str(self.db.get_message_by_frame_id(frame_id).name)
        except KeyError:
            return ""

    def _drain(self) -> None:
        assert self.link is not None
        for _ in range(1000):
            try:
                msg = self.link.bus.recv(0.0)
            except can.CanError:
                self.link.rx_errors += 1
                self.stats["rx_bad"] += 1
                self.runner.log("warning", "can: undecodable datagram on the bus (counted, skipped)")
                continue
            if msg is None:
                return
            k = _key(msg)
            if self._echo.get(k, 0) > 0:  # our own frame (or the fault node's), looped back
                self._echo[k] -= 1
                if self._echo[k] == 0:
                    del self._echo[k]
                continue
            before = self.link.stats()
            decoded = self.link.decode(msg)
            if decoded is None:
                after = self.link.stats()
                why = next((k2 for k2 in after if after[k2] > before[k2] and k2 != "frames_rx"), "skipped")
                self.stats["rx_bad"] += 1
                self._record("bus->plant", msg, self._name(msg.arbitration_id), False, why)
                self.runner.log(
                    "warning", f"can: frame id 0x{msg.arbitration_id:x} dlc {msg.dlc} rejected ({why})"
                )
                continue
            self._record("bus->plant", msg, decoded.name, True)
            if decoded.name in self._own_messages():
                self.stats["foreign_on_own_id"] += 1
                if self.stats["foreign_on_own_id"] == 1:
                    self.runner.log(
                        "warning", f"can: another node sends {decoded.name}, an ID this node owns"
                    )

    def _own_messages(self) -> set[str]:
        names = {"HIL_TIME"}
        for ch in self.routed:
            names |= {
                "attitude": {"ATTITUDE", "ANGULAR_RATE"},
                "imu": {"ACCEL", "ANGULAR_RATE"},
                "mocap": {"MOCAP_POSITION", "MOCAP_POSITION_Z"},
                "tactile": {"TACTILE_FRONT", "TACTILE_BACK"},
            }[ch]
        return names

    # -- the stale-contact check ---------------------------------------------------------------------
    def rx(self, runner: RunView, f: Received) -> None:
        """RunView rx hook: the controller's internals (DEBUG_FLOAT_ARRAY "CTRL") feed the stale-contact check."""
        m = f.msg
        if m is not None and m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "CTRL":
            self.on_internals(runner.plant.t_us, protocol.decode_internals(m))

    def on_internals(self, t_us: int, internals: dict[str, float]) -> None:
        """A controller internals sample at sim ``t_us``: remember its contact claim and the tactile age."""
        mode = internals.get("mode_lon", math.nan)
        last = self.tactile_delivered_us[-1] if self.tactile_delivered_us else None
        age = math.inf if last is None else (t_us - last) / 1e6
        self.claims.append((t_us, float(mode), age))

    def check_stale_claim(self, c: NoStaleContactClaim) -> CheckResult:
        """Ticks at which the controller reported contact while its tactile input was older than max_age_s."""
        bad = [(t, age) for t, mode, age in self.claims if mode >= 0.5 and age > c.max_age_s + 1e-9]
        detail = (
            f"first at t={bad[0][0] / 1e6:.3f} s (tactile {bad[0][1] * 1e3:.0f} ms old)"
            if bad
            else f"{sum(1 for _, m, _ in self.claims if m >= 0.5)} contact ticks, all with fresh tactile"
        )
        if not self.claims:
            return CheckResult(c.name or c.type, math.nan, c.max, False, "ticks", "no controller internals")
        return CheckResult(
            c.name or c.type, float(len(bad)), float(c.max), len(bad) <= c.max, "ticks", detail
        )
