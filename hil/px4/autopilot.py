"""The emulated PX4 autopilot: identity, commands, offboard rules, failsafe, setpoints, telemetry.

The runner calls, per physics step, :meth:`Px4Autopilot.sensor` with every sensor frame that survived the
faults, :meth:`Px4Autopilot.receive` with every frame from the application, and :meth:`Px4Autopilot.step`,
which returns the messages due now; :meth:`Px4Autopilot.command` is the attitude/thrust command for the
plant's emulated attitude loop of eq. (1). Events to record (mode changes, arming, failsafes) collect in
``events`` as (topic kind, sim us, payload) for the runner to write. Sim time only; no wall clock.

PX4 rules emulated (documented in docs/px4-offboard.md):
- Offboard is accepted only after setpoints (SET_ATTITUDE_TARGET or SET_POSITION_TARGET_LOCAL_NED) have
  streamed for OFFBOARD_WARMUP_S with no gap over 0.5 s (> 2 Hz) and the newest is younger than
  COM_OF_LOSS_T; otherwise DO_SET_MODE OFFBOARD is answered MAV_RESULT_TEMPORARILY_REJECTED (Commander's
  result for a denied mode change).
- In OFFBOARD, a setpoint older than COM_OF_LOSS_T is offboard loss: the COM_OBL_ACT action (0 Land,
  1 Hold, 2 Return, -1 none) applies and is recorded as a failsafe.
- Until armed the vehicle rests on its launch stand at the start pose (the plant keeps its initial hover
  command; EXTENDED_SYS_STATE says ON_GROUND). Armed, it holds position (HOLD) until told otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hil.links import protocol
from hil.px4 import modes, telemetry
from hil.px4.estimator import Estimator
from hil.px4.params import Params
from hil.px4.position_control import PositionController, Target
from hil.px4.profile import PROFILE_NAME, PROFILES, check_profile

__all__ = ["PROFILES", "PROFILE_NAME", "Px4Autopilot", "check_profile", "OFFBOARD_WARMUP_S"]

OFFBOARD_WARMUP_S = 1.0  # PX4 user guide: the setpoint stream must run > 2 Hz for over a second
MAX_GAP_S = 0.5  # 2 Hz
POS_CONTROL_PERIOD_US = 4000  # the emulated position controller runs at 250 Hz
FORCE_DISARM_MAGIC = 21196
PX4_VERSION = (1 << 24) | (13 << 16) | (3 << 8) | 255  # v1.13.3, FIRMWARE_VERSION_TYPE_OFFICIAL
_R = mavlink2
_CAPS = (
    _R.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _R.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _R.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _R.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)


@dataclass
class _Setpoint:
    """The newest offboard setpoint: an attitude command or a position/velocity/acceleration target."""

    attitude: tuple[float, float, float, float] | None = None  # roll, pitch, yaw rad, thrust 0..1
    target: Target | None = None


@dataclass
class Px4Autopilot:
    """The PX4 side of the px4-offboard profile for one run."""

    start_ned: np.ndarray
    start_yaw: float  # rad, NED
    mocap_period_s: float
    mocap_sigma_m: float
    hover_thrust: float  # normalised thrust that hovers (MPC_THR_HOVER)
    params: Params = field(default_factory=Params)
    events: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)
    armed: bool = False
    nav: str = "HOLD"
    t_us: int = 0

    def __post_init__(self) -> None:
        self.params.values["MPC_THR_HOVER"] = self.hover_thrust
        self.est = Estimator(self.mocap_period_s, self.mocap_sigma_m)
        self.est.reset(self.start_ned, self.start_yaw)
        self.pos_ctrl = PositionController(self.params)
        self.streams = {n: telemetry.Stream(1e6 / hz) for n, hz in telemetry.DEFAULT_RATES_HZ.items()}
        self.pads = (0.0, 0.0)
        self.sp = _Setpoint()
        self.sp_last_us: int | None = None
        self.sp_stream_start_us: int | None = None
        self.sp_count = 0
        self.hold_target: Target | None = None
        self.failsafe_at_us: int | None = None
        self._cmd: tuple[float, float, float, float] | None = None
        self._last_pos_us = -POS_CONTROL_PERIOD_US
        self._lost = False
        self.stream_gaps = 0  # offboard setpoint gaps over MAX_GAP_S: the real-time app's deadline misses
        self._gap_open = False

    @staticmethod
    def url(link_url: str) -> str:
        """The harness's link URL (``udp:HOST:PORT``, ``serial:DEVICE:BAUD``) in MAVSDK's format, handed to
        the application as {mavlink_url}: ``udpout://HOST:PORT`` (it sends first), ``serial://DEVICE:BAUD``."""
        scheme, _, rest = link_url.partition(":")
        return f"udpout://{rest}" if scheme == "udp" else f"{scheme}://{rest}"

    # -- inputs -------------------------------------------------------------------------------------
    def sensor(self, channel: str, t_us: int, data: dict[str, Any]) -> None:
        """A sensor frame (after faults): attitude, imu, mocap, tactile, as hil.sensors makes them."""
        t = t_us / 1e6
        if channel == "attitude":
            self.est.attitude(data["q"], data["rates"])
        elif channel == "imu":
            self.est.imu(t, data["acc"], data["gyro"])
        elif channel == "mocap":
            self.est.mocap(t, data["pos"])
        elif channel == "tactile":
            self.pads = (float(data["front"][0]), float(data["back"][0]))

    def receive(self, msg: Any) -> list[Any]:
        """Handle one message from the application; returns the answers (COMMAND_ACK, PARAM_VALUE ...)."""
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            sp = protocol.decode_attitude_target(msg)
            if sp is not None:
                thrust = min(1.0, max(0.0, float(msg.thrust)))
                self._setpoint(_Setpoint(attitude=(sp.roll, sp.pitch, sp.yaw, thrust)))
            return []
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            target = _decode_target(msg, self.est.yaw())
            if target is not None:
                self._setpoint(_Setpoint(target=target))
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg)
        if kind.startswith("PARAM_"):
            out = self.params.handle(msg)
            for name, value in self.params.changed:
                self.events.append(("mode", self.t_us, self._state(f"param {name} = {value:g}")))
            self.params.changed.clear()
            return out
        if kind == "TIMESYNC" and msg.tc1 == 0:
            return [mavlink2.MAVLink_timesync_message(self.t_us * 1000, msg.ts1)]
        return []

    def _setpoint(self, sp: _Setpoint) -> None:
        t = self.t_us
        if self.sp_last_us is None or t - self.sp_last_us > MAX_GAP_S * 1e6:
            self.sp_stream_start_us = t
        self.sp_last_us = t
        self._gap_open = False
        self.sp_count += 1
        kind = "attitude" if sp.attitude is not None else "position"
        old = "attitude" if self.sp.attitude is not None else ("position" if self.sp.target else None)
        if kind != old:
            self.pos_ctrl.reset()
        self.sp = sp

    def offboard_available(self) -> bool:
        """PX4's condition for entering (and staying in) offboard, at the current sim time."""
        if self.sp_last_us is None or self.sp_stream_start_us is None:
            return False
        recent = self.t_us - self.sp_last_us <= self.params["COM_OF_LOSS_T"] * 1e6
        return recent and self.t_us - self.sp_stream_start_us >= OFFBOARD_WARMUP_S * 1e6

    # -- commands -----------------------------------------------------------------------------------
    def _ack(self, msg: Any, result: int) -> Any:
        return mavlink2.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _command(self, msg: Any) -> list[Any]:
        c = int(msg.command)
        p1, p2, p3 = (float(v) if math.isfinite(v) else -1.0 for v in (msg.param1, msg.param2, msg.param3))
        ok, rejected, denied = (
            _R.MAV_RESULT_ACCEPTED,
            _R.MAV_RESULT_TEMPORARILY_REJECTED,
            _R.MAV_RESULT_DENIED,
        )
        if c == _R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 >= 0.5:
                if not self.est.status(self.t_us / 1e6).xy_valid:
                    return [self._ack(msg, denied)]
                if not self.armed:
                    self.armed = True
                    self._enter("HOLD" if self.nav != "OFFBOARD" else "OFFBOARD", "armed")
                return [self._ack(msg, ok)]
            if self.armed and int(round(p2)) != FORCE_DISARM_MAGIC:
                return [self._ack(msg, denied)]  # in the air: PX4 disarms only when forced
            self.armed = False
            self.events.append(("mode", self.t_us, self._state("disarmed")))
            return [self._ack(msg, ok)]
        if c == _R.MAV_CMD_DO_SET_MODE:
            nav = modes.nav_state_of(int(round(p2)), int(round(p3)))
            if nav is None:
                return [self._ack(msg, _R.MAV_RESULT_UNSUPPORTED)]
            if nav == "OFFBOARD" and not self.offboard_available():
                self.events.append(("mode", self.t_us, self._state("offboard rejected: no setpoint stream")))
                return [self._ack(msg, rejected)]
            self._enter(nav, "mode command")
            return [self._ack(msg, ok)]
        if c == _R.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return [self._ack(msg, denied)]
            self._enter("TAKEOFF", "takeoff command")
            return [self._ack(msg, ok)]
        if c == _R.MAV_CMD_NAV_LAND:
            self._enter("LAND", "land command")
            return [self._ack(msg, ok)]
        if c == _R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._enter("RTL", "return command")
            return [self._ack(msg, ok)]
        if c == _R.MAV_CMD_REQUEST_MESSAGE:
            out = self._message(int(round(p1)))
            return [self._ack(msg, ok if out else _R.MAV_RESULT_UNSUPPORTED), *out]
        if c == _R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [self._ack(msg, ok), *self._message(_R.MAVLINK_MSG_ID_AUTOPILOT_VERSION)]
        if c == _R.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = next((n for n, i in telemetry.MSG_IDS.items() if i == int(round(p1))), None)
            if name is None:
                return [self._ack(msg, _R.MAV_RESULT_UNSUPPORTED)]
            s = self.streams[name]
            if p2 < 0:
                s.interval_us = 0.0
            else:
                s.interval_us = 1e6 / telemetry.DEFAULT_RATES_HZ[name] if p2 == 0 else p2
                s.next_us = self.t_us
            return [self._ack(msg, ok)]
        return [self._ack(msg, _R.MAV_RESULT_UNSUPPORTED)]

    def _message(self, msg_id: int) -> list[Any]:
        """A message sent once on request (MAV_CMD_REQUEST_MESSAGE)."""
        if msg_id == _R.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [
                mavlink2.MAVLink_autopilot_version_message(
                    _CAPS, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18
                )
            ]
        if msg_id == _R.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat()]
        name = next((n for n, i in telemetry.MSG_IDS.items() if i == msg_id), None)
        if name is None:
            return []
        return telemetry.build(name, self.t_us, self.est, self.est.status(self.t_us / 1e6), self._extra())

    # -- modes --------------------------------------------------------------------------------------
    def _enter(self, nav: str, why: str) -> None:
        if nav != self.nav or why == "armed":
            self.pos_ctrl.reset()
        self.nav = nav
        p = self.est.pos.copy()
        yaw = self.est.yaw()
        if nav in ("HOLD", "POSCTL"):
            self.hold_target = Target(p, None, None, yaw)
        elif nav == "TAKEOFF":
            z = float(self.start_ned[2]) - self.params["MIS_TAKEOFF_ALT"]
            self.hold_target = Target(np.array([p[0], p[1], z]), None, None, yaw)
        elif nav == "LAND":
            self.hold_target = Target(None, np.array([0.0, 0.0, self.params["MPC_LAND_SPEED"]]), None, yaw)
        elif nav == "RTL":
            self.hold_target = Target(np.array(self.start_ned, dtype=float), None, None, self.start_yaw)
        self.events.append(("mode", self.t_us, self._state(why)))

    def _state(self, event: str) -> dict[str, Any]:
        return {"px4_mode": self.nav, "armed": self.armed, "event": event}

    def heartbeat(self) -> Any:
        """PX4's HEARTBEAT: quadrotor, MAV_AUTOPILOT_PX4, custom mode, armed flag."""
        base = _R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= _R.MAV_MODE_FLAG_SAFETY_ARMED
        state = _R.MAV_STATE_ACTIVE if self.armed else _R.MAV_STATE_STANDBY
        return mavlink2.MAVLink_heartbeat_message(
            _R.MAV_TYPE_QUADROTOR, _R.MAV_AUTOPILOT_PX4, base, modes.custom_mode(self.nav), state, 3
        )

    def _extra(self) -> dict[str, Any]:
        return {
            "armed": self.armed,
            "home_ned": self.start_ned,
            "home_yaw": self.start_yaw,
            "pads": self.pads,
            "reset_counter": 0,
        }

    # -- the step -----------------------------------------------------------------------------------
    def step(self, t_us: int) -> list[Any]:
        """Advance to ``t_us``: offboard-loss check, control, and the telemetry due now."""
        self.t_us = t_us
        if self.nav == "OFFBOARD" and self.armed:
            last = self.sp_last_us if self.sp_last_us is not None else t_us
            if not self._gap_open and t_us - last > MAX_GAP_S * 1e6:
                self._gap_open = True
                self.stream_gaps += 1
            if not self.offboard_available():
                if not self._lost:
                    self._lost = True
                    self._failsafe()
            else:
                self._lost = False
        if self.armed and t_us - self._last_pos_us >= POS_CONTROL_PERIOD_US:
            dt = (t_us - self._last_pos_us) / 1e6
            self._last_pos_us = t_us
            self._control(min(dt, 0.02))
        out: list[Any] = []
        st = None
        extra = None
        for name, s in self.streams.items():
            if not s.due(t_us):
                continue
            if name == "HEARTBEAT":
                out.append(self.heartbeat())
                continue
            if st is None:
                st = self.est.status(t_us / 1e6)
                extra = self._extra()
            assert extra is not None
            out.extend(telemetry.build(name, t_us, self.est, st, extra))
        return out

    def _failsafe(self) -> None:
        act = int(self.params["COM_OBL_ACT"])
        last = self.sp_last_us if self.sp_last_us is not None else self.t_us
        nav = {0: "LAND", 1: "HOLD", 2: "RTL"}.get(act)
        self.failsafe_at_us = self.t_us
        self.events.append(
            (
                "failsafe",
                self.t_us,
                {
                    "last_setpoint_s": last / 1e6,
                    "timeout_s": self.params["COM_OF_LOSS_T"],
                    "action": f"COM_OBL_ACT={act} ({nav or 'none'})",
                },
            )
        )
        if nav is not None:
            self._enter(
                nav,
                f"failsafe: offboard lost (no setpoint for COM_OF_LOSS_T = {self.params['COM_OF_LOSS_T']:g} s)",
            )

    def _control(self, dt: float) -> None:
        if self.nav == "OFFBOARD":
            if self.sp.attitude is not None:
                roll, pitch, yaw, thrust = self.sp.attitude
                self._cmd = (roll, pitch, yaw, thrust)
                return
            target = self.sp.target
        else:
            target = self.hold_target
            climbed = (
                target is not None and target.pos is not None and abs(self.est.pos[2] - target.pos[2]) < 0.1
            )
            if self.nav == "TAKEOFF" and climbed:
                self._enter("HOLD", "takeoff done")
                target = self.hold_target
        if target is None:
            return
        self._cmd = self.pos_ctrl.update(target, self.est.pos, self.est.vel, dt)

    def command(self) -> tuple[float, float, float, float] | None:
        """Attitude references (rad, NED/FRD) and thrust (N) for the plant; None: leave the plant's as it is."""
        if not self.armed:
            return None if self._cmd is None else (0.0, 0.0, self.start_yaw, 0.0)
        if self._cmd is None:
            return None
        roll, pitch, yaw, thrust = self._cmd
        return roll, pitch, yaw, thrust * protocol.THRUST_FULL_SCALE_N


def _decode_target(msg: Any, yaw_now: float) -> Target | None:
    """A SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED) as a Target; None when not usable."""
    if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
        return None
    m = int(msg.type_mask)

    def part(bits: int, vals: tuple[float, float, float]) -> np.ndarray | None:
        if m & bits == bits:
            return None
        v = np.array(vals, dtype=float)
        return v if np.all(np.isfinite(v)) else None

    pos = part(0b111, (msg.x, msg.y, msg.z))
    vel = part(0b111000, (msg.vx, msg.vy, msg.vz))
    acc = part(0b111000000, (msg.afx, msg.afy, msg.afz))
    if pos is None and vel is None and acc is None:
        return None
    yaw = (
        yaw_now if m & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(msg.yaw) else msg.yaw
    )
    return Target(pos, vel, acc, float(yaw))
