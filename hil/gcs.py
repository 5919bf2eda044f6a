"""The ground-station MAVLink endpoint of a run: runtime fault injection, telemetry, parameters.

A UDP socket bound on 127.0.0.1 (default port 14550; 0 picks a free one; when the default is taken the
endpoint falls back to a free port and says so on /log). It speaks as the vehicle (system 1, component
1) to whoever last sent it a valid frame, so a GCS connects with ``udpout://127.0.0.1:PORT`` (MAVSDK)
or a UDP link to 127.0.0.1:PORT (QGroundControl). Served from the runner's hooks in both clock modes,
and while lockstep waits for the controller:

| direction   | message                         | when                                                |
|-------------|---------------------------------|-----------------------------------------------------|
| plant->gcs  | HEARTBEAT                       | 1 Hz sim, and at once on a new peer's first HEARTBEAT |
| plant->gcs  | ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, HIGHRES_IMU | 10 Hz sim: truth attitude (rad, NED/FRD), CoG position/velocity (m, m/s, NED), specific force and rates (FRD) |
| plant->gcs  | SYS_STATUS                      | 1 Hz sim: sensors present/healthy, battery unknown  |
| gcs->plant  | COMMAND_LONG / COMMAND_INT      | MAV_CMD_INJECT_FAILURE (420): COMMAND_ACK ACCEPTED or UNSUPPORTED; DENIED for a non-finite or out-of-range param; any other command: UNSUPPORTED |
| gcs->plant  | PARAM_REQUEST_LIST / _READ / PARAM_SET | PARAM_VALUE (SYS_FAILURE_EN = 1, int32 bytewise; read-only) |

What crosses this socket is recorded on /bus/mavlink/raw as ``gcs->plant`` / ``plant->gcs``, bounded:
the port is open to anyone, so of each source's frames of one kind (message type, or "bad") the first
100 (``RECORD_FIRST``) are recorded, then one per sim second (a GCS's 1 Hz HEARTBEAT stays whole); the
rest, and the answers to them, are only counted (``gcs_unrecorded`` in the verdict record, by kind on
/log). At most 256 sources (``RECORD_SOURCES``) are told apart; later ones share one count. Telemetry to the GCS is
sim-time driven and recorded whole.
MAVSDK needs wall time to connect: ``gcs.wait_s`` holds the run at sim time 0 (up to that many wall
seconds) until a GCS HEARTBEAT arrives, and ``gcs.max_rtf`` caps a lockstep run's speed (1 = real time).
"""

from __future__ import annotations

import errno
import math
import struct
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from faults.base import RunView
from hil.inject import DEFAULT_PORT  # defined in the light module hil inject imports
from hil.links import protocol
from hil.links.frames import flu_to_frd, quat_world_flu_to_ned_frd, world_to_ned
from hil.links.link import signing_timestamp
from hil.links.udp import LOOPBACK, MavlinkEndpoint
from hil.scenario import ScenarioError

POLL_PERIOD_US = 10_000  # poll the socket every 10 ms of sim time (and while waiting for the controller)
TELEMETRY_PERIOD_US = 100_000  # 10 Hz
PARAMS: dict[str, tuple[int, int]] = {"SYS_FAILURE_EN": (1, mavlink2.MAV_PARAM_TYPE_INT32)}
#: frames of one source and kind recorded before the bound (then one per sim second)
RECORD_FIRST = 100
#: sources told apart by the recording bound; the rest share one key
RECORD_SOURCES = 256


#: SYS_STATUS sensor bits of what the plant emulates: gyro, accelerometer, attitude loop, motion capture
SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)


def _sys_status() -> Any:
    """SYS_STATUS, 1 Hz: sensors present, enabled and healthy; no battery model (voltage UINT16_MAX and
    remaining -1 are MAVLink's "unknown")."""
    return mavlink2.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)


def _bytewise(value: int) -> float:
    """An int32 parameter carried bytewise in PARAM_VALUE's float (PX4's convention)."""
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


class GroundStation:
    """The run's GCS endpoint; ``on_inject(unit, type, instance) -> MAV_RESULT`` is set by the runner (the
    fault engine's). The runner calls :meth:`step` every physics step, :meth:`serve` while lockstep waits
    and :meth:`end` once. With ``key``, frames not signed with it are refused and counted (link stats)."""

    def __init__(
        self,
        runner: RunView,
        port: int,
        wait_s: float = 0.0,
        max_rtf: float | None = None,
        key: bytes | None = None,
    ) -> None:
        self.runner = runner
        self.wait_s = wait_s
        self.max_rtf = max_rtf
        self.on_inject: Callable[[int, int, int], int] | None = None
        self.note = ""
        try:
            self.link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, port))
        except OSError as exc:
            if port != DEFAULT_PORT or exc.errno != errno.EADDRINUSE:
                raise ScenarioError(f"gcs.port: cannot bind udp {LOOPBACK}:{port} ({exc.strerror})") from None
            self.link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
            self.note = f"udp {LOOPBACK}:{port} is in use; "
        self.link.follow_peer = True  # a new GCS replaces the old one
        if key is not None:  # only a ground station that signs with the run's key may command the plant
            self.link.set_key(key, signing_timestamp())
        self.peers_seen: set[tuple[int, int]] = set()
        self.commands = 0
        self.link.frame_sources = []
        # (source, kind) -> [frames seen, sim second of the last one recorded after the first RECORD_FIRST]
        self._seen: dict[tuple[str, str], list[int]] = {}
        self._sources: set[str] = set()
        self.unrecorded: dict[str, int] = {}  # frames not recorded (and answers to them), by kind
        self._quiet = False  # handling an unrecorded frame: its answers are not recorded either
        self._wall0: float | None = None
        self._hb_wall = 0.0  # wall time of the last HEARTBEAT sent before sim time started
        self._closed = False

    @property
    def port(self) -> int:
        """The UDP port the endpoint is bound to."""
        return self.link.port

    # -- hooks ---------------------------------------------------------------------------------------
    def quiet_between_polls(self) -> bool:
        """True when :meth:`step` does nothing between multiples of ``POLL_PERIOD_US`` (no ``max_rtf``
        pacing, and sim time has started): the runner may then run those steps back to back."""
        return not self.max_rtf and self._wall0 is not None

    def step(self, runner: RunView) -> None:
        t = runner.plant.t_us
        if t % POLL_PERIOD_US and not self.max_rtf and self._wall0 is not None:
            return  # nothing is due on this physics step
        if self._wall0 is None:
            self._begin(runner)
        if t % POLL_PERIOD_US == 0:
            self.serve(runner)
        if self.link.remote is not None:
            if t % 1_000_000 == 0:
                self._send(protocol.heartbeat(protocol.PLANT_COMPONENT))
            if t % TELEMETRY_PERIOD_US == 0:
                self._telemetry(runner)
            self.link.flush()
        if self.max_rtf and self._wall0 is not None:
            ahead = self._wall0 + t * 1e-6 / self.max_rtf - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)

    def _begin(self, runner: RunView) -> None:
        runner.log(
            "info",
            f"ground station: {self.note}udp {LOOPBACK}:{self.port} (MAVSDK: udpout://{LOOPBACK}:{self.port})",
        )
        if self.wait_s > 0:
            limit = time.monotonic() + self.wait_s
            last_hb = 0.0
            while not self.peers_seen and time.monotonic() < limit:
                if time.monotonic() - last_hb >= 1.0 and runner.link is not None:
                    # Keep the controller from timing out while sim time stands at 0.
                    runner.send(protocol.heartbeat(protocol.PLANT_COMPONENT))
                    runner.link.flush()
                    last_hb = time.monotonic()
                self.serve(runner, 0.05)
            runner.log(
                "info" if self.peers_seen else "warning",
                f"ground station: {'connected' if self.peers_seen else 'none came'} after waiting "
                f"up to {self.wait_s:g} s",
            )
        self._wall0 = time.monotonic()

    def serve(self, runner: RunView, timeout_s: float = 0.0) -> None:
        """Read and answer everything waiting on the socket (also before sim time starts: the controller's
        start-up and the ``wait_s`` hold, when a HEARTBEAT a wall second keeps MAVSDK connected)."""
        if self._closed:
            return
        frames = self.link.poll(timeout_s)
        sources = self.link.frame_sources or []
        for i, f in enumerate(frames):
            src = sources[i] if i < len(sources) else ("?", 0)
            kind = f.msg.get_type() if f.msg is not None else "bad"
            self._quiet = not self._record(src, kind, runner.plant.t_us)
            if not self._quiet:
                runner.record_raw("gcs->plant", f.data, f.msg, f.error)
            if f.msg is not None:
                self._handle(runner, f.msg)
            self._quiet = False
        if self._wall0 is None and self.link.remote is not None and time.monotonic() - self._hb_wall >= 1.0:
            self._hb_wall = time.monotonic()
            self._send(protocol.heartbeat(protocol.PLANT_COMPONENT))
        self.link.flush()

    def _record(self, src: tuple[str, int], kind: str, t_us: int) -> bool:
        """Whether this frame of ``kind`` from ``src`` is recorded (the bound in the module docstring);
        counted in ``unrecorded`` when not."""
        key = f"{src[0]}:{src[1]}"
        if key not in self._sources:
            if len(self._sources) >= RECORD_SOURCES:
                key = "others"
            else:
                self._sources.add(key)
        seen = self._seen.setdefault((key, kind), [0, -1])
        seen[0] += 1
        if seen[0] <= RECORD_FIRST:
            return True
        second = t_us // 1_000_000
        if second > seen[1]:
            seen[1] = second
            return True
        self.unrecorded[kind] = self.unrecorded.get(kind, 0) + 1
        return False

    def end(self, runner: RunView) -> None:
        if not self._closed:
            self.serve(runner)
            self._closed = True
            self.link.close()
            if self.unrecorded:
                runner.log(
                    "warning",
                    f"ground station: {sum(self.unrecorded.values())} frames not recorded (bound: the first "
                    f"{RECORD_FIRST} per source and kind, then 1 per sim s), by kind: {self.unrecorded}",
                )

    # -- protocol --------------------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        data = self.link.pack(msg)
        if self.link.send_bytes(data):
            if self._quiet:  # the answer to an unrecorded frame
                kind = "answer " + msg.get_type()
                self.unrecorded[kind] = self.unrecorded.get(kind, 0) + 1
            else:
                self.runner.record_raw("plant->gcs", data, msg)

    def _telemetry(self, runner: RunView) -> None:
        """What PX4 streams for MAVSDK's telemetry plugin, from truth (no noise: the sensor RNG is the
        controller's, and a GCS must not change a run's recording)."""
        tr = runner.plant.truth()
        ms = tr.t_us // 1000
        roll, pitch, yaw = tr.rpy_ned
        rates = flu_to_frd(tr.angvel_body)
        self._send(
            mavlink2.MAVLink_attitude_message(
                ms, roll, pitch, yaw, float(rates[0]), float(rates[1]), float(rates[2])
            )
        )
        self._send(protocol.attitude(tr.t_us, quat_world_flu_to_ned_frd(tr.quat), rates))
        p, v = world_to_ned(tr.pos), world_to_ned(tr.vel)
        self._send(
            mavlink2.MAVLink_local_position_ned_message(
                ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])
            )
        )
        self._send(protocol.imu(tr.t_us, flu_to_frd(tr.accel_body), flu_to_frd(tr.gyro_body)))
        if tr.t_us % 1_000_000 == 0:
            self._send(_sys_status())

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, protocol.PLANT_SYSTEM) and msg.target_component in (
            0,
            protocol.PLANT_COMPONENT,
        )

    def _handle(self, runner: RunView, msg: Any) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            if src not in self.peers_seen:
                self.peers_seen.add(src)
                runner.log("info", f"ground station: HEARTBEAT from system {src[0]} component {src[1]}")
                self._send(protocol.heartbeat(protocol.PLANT_COMPONENT))
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and self._for_us(msg):
            self.commands += 1
            result = self._command(runner, msg)
            self._send(mavlink2.MAVLink_command_ack_message(msg.command, result, 0, 0, src[0], src[1]))
        elif kind == "PARAM_REQUEST_LIST" and self._for_us(msg):
            for i, name in enumerate(PARAMS):
                self._param(name, i)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET") and self._for_us(msg):
            pid = msg.param_id
            name = (pid if isinstance(pid, str) else pid.decode(errors="replace")).rstrip("\x00")
            index = getattr(msg, "param_index", -1)
            names = list(PARAMS)
            if 0 <= index < len(names):
                self._param(names[index], index)
            elif name in PARAMS:
                self._param(name, names.index(name))
        self.link.flush()

    def _command(self, runner: RunView, msg: Any) -> int:
        """The MAV_RESULT for a COMMAND_LONG / COMMAND_INT. Every field is hostile until checked: a NaN,
        an infinity or an out-of-range value is DENIED, and the fault engine's own refusal is FAILED;
        nothing a GCS sends may raise here (an exception would end the run without a verdict)."""
        if msg.command != mavlink2.MAV_CMD_INJECT_FAILURE or self.on_inject is None:
            return int(mavlink2.MAV_RESULT_UNSUPPORTED)
        params = (msg.param1, msg.param2, msg.param3)
        # MAV_CMD_INJECT_FAILURE: param1 FAILURE_UNIT (0..255), param2 FAILURE_TYPE, param3 instance (0: all)
        if not all(
            isinstance(p, float | int) and math.isfinite(p) and p == int(p) and 0 <= p <= 255 for p in params
        ):
            if not self._quiet:
                runner.log(
                    "warning", f"ground station: MAV_CMD_INJECT_FAILURE with bad params {params!r} denied"
                )
            return int(mavlink2.MAV_RESULT_DENIED)
        try:
            return int(self.on_inject(int(params[0]), int(params[1]), int(params[2])))
        except (ValueError, KeyError, OverflowError) as exc:
            if not self._quiet:
                runner.log("warning", f"ground station: MAV_CMD_INJECT_FAILURE {params!r} failed: {exc}")
            return int(mavlink2.MAV_RESULT_FAILED)

    def _param(self, name: str, index: int) -> None:
        value, ptype = PARAMS[name]
        self._send(
            mavlink2.MAVLink_param_value_message(name.encode(), _bytewise(value), ptype, len(PARAMS), index)
        )
