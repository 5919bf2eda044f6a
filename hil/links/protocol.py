"""The wire protocol: which MAVLink message carries what, in which frame and unit.

This module and its siblings in ``hil.links`` are the only part of ``hil`` the controller may import.
All quantities on the wire are NED / FRD (see ``hil.links.frames``); every frame carries sim time.

The message table, units, timing and internals layout are the contract's (``hil.links.contract``,
docs/controller-contract.md); this module packs and unpacks those messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hil.links import contract
from hil.links.contract import (
    CONTROLLER_COMPONENT,
    INTERNAL_FIELDS,
    PLANT_COMPONENT,
    PLANT_SYSTEM,
    THRUST_FULL_SCALE_N,
)
from hil.links.frames import euler_to_quat, quat_to_euler

TACTILE_NAMES = {"front": "TAC_FRONT", "back": "TAC_BACK"}
_IGNORE_RATES = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
_POS_VEL_YAW = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def heartbeat(component: int, armed: bool = True) -> Any:
    """HEARTBEAT of the plant (quadrotor) or the controller (onboard computer)."""
    base = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    if component == PLANT_COMPONENT:
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_GENERIC,
            base | 1,
            0,
            mavlink2.MAV_STATE_ACTIVE,
            3,
        )
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        mavlink2.MAV_STATE_ACTIVE,
        3,
    )


def attitude(t_us: int, q_ned_frd: np.ndarray, rates_frd: np.ndarray) -> Any:
    """ATTITUDE_QUATERNION: onboard attitude (FRD in NED) and body rates (rad/s, FRD)."""
    q = [float(c) for c in q_ned_frd]
    return mavlink2.MAVLink_attitude_quaternion_message(
        t_us // 1000, q[0], q[1], q[2], q[3], float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2])
    )


def imu(t_us: int, acc_frd: np.ndarray, gyro_frd: np.ndarray) -> Any:
    """HIGHRES_IMU: specific force (m/s^2, FRD) and angular rate (rad/s, FRD)."""
    return mavlink2.MAVLink_highres_imu_message(
        t_us,
        float(acc_frd[0]),
        float(acc_frd[1]),
        float(acc_frd[2]),
        float(gyro_frd[0]),
        float(gyro_frd[1]),
        float(gyro_frd[2]),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0b111111,
        0,
    )


def mocap(t_us: int, pos_ned: np.ndarray, q_ned_frd: np.ndarray) -> Any:
    """ATT_POS_MOCAP: motion-capture position (m, NED) and attitude."""
    q = [float(c) for c in q_ned_frd]
    return mavlink2.MAVLink_att_pos_mocap_message(
        t_us, q, float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2]), [math.nan] + [0.0] * 20
    )


def tactile(t_us: int, pad: str, force_n: float) -> Any:
    """NAMED_VALUE_FLOAT TAC_FRONT / TAC_BACK: the pad's normal force (N); > 0 means contact."""
    return mavlink2.MAVLink_named_value_float_message(
        t_us // 1000, TACTILE_NAMES[pad].encode(), float(force_n)
    )


def position_target(
    t_us: int, pos_ned: np.ndarray, vel_ned: np.ndarray, yaw: float, force_n: float | None
) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED: the mission reference; with a force, afx is F_x (N) and FORCE_SET is set."""
    mask = _POS_VEL_YAW
    afx = 0.0
    if force_n is not None:
        mask = (
            mask & ~mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
        ) | mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
        afx = float(force_n)
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        t_us // 1000,
        PLANT_SYSTEM,
        CONTROLLER_COMPONENT,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mask,
        float(pos_ned[0]),
        float(pos_ned[1]),
        float(pos_ned[2]),
        float(vel_ned[0]),
        float(vel_ned[1]),
        float(vel_ned[2]),
        afx,
        0.0,
        0.0,
        float(yaw),
        0.0,
    )


def tick(t_us: int, t0_wall_us: int) -> Any:
    """SYSTEM_TIME closing a control tick: the controller answers the tick ``time_boot_ms``."""
    return mavlink2.MAVLink_system_time_message(t0_wall_us + t_us, t_us // 1000)


def attitude_target(t_ms: int, roll: float, pitch: float, yaw: float, thrust_n: float) -> Any:
    """SET_ATTITUDE_TARGET answering tick ``t_ms``: Euler references (rad, NED/FRD) and thrust (N)."""
    q = [float(c) for c in euler_to_quat(roll, pitch, yaw)]
    thrust = min(1.0, max(0.0, thrust_n / THRUST_FULL_SCALE_N))
    return mavlink2.MAVLink_set_attitude_target_message(
        t_ms, PLANT_SYSTEM, PLANT_COMPONENT, _IGNORE_RATES, q, 0.0, 0.0, 0.0, thrust
    )


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A decoded SET_ATTITUDE_TARGET: tick answered (ms), Euler references (rad), thrust (N)."""

    t_ms: int
    roll: float
    pitch: float
    yaw: float
    thrust_n: float


def decode_attitude_target(msg: Any) -> AttitudeSetpoint | None:
    """The setpoint in ``msg``, or None when a field is not finite (a NaN setpoint is rejected)."""
    vals = [*msg.q, msg.thrust]
    if not all(math.isfinite(v) for v in vals):
        return None
    n = math.sqrt(sum(c * c for c in msg.q))
    if n < 1e-6:
        return None
    roll, pitch, yaw = quat_to_euler(np.asarray(msg.q) / n)
    return AttitudeSetpoint(int(msg.time_boot_ms), roll, pitch, yaw, float(msg.thrust) * THRUST_FULL_SCALE_N)


def internals(t_us: int, values: dict[str, float]) -> Any:
    """DEBUG_FLOAT_ARRAY "CTRL" with ``values`` laid out as INTERNAL_FIELDS."""
    data = [float(values.get(k, math.nan)) for k in INTERNAL_FIELDS]
    data += [0.0] * (contract.DEBUG_FLOAT_ARRAY_LEN - len(data))
    return mavlink2.MAVLink_debug_float_array_message(t_us, contract.INTERNALS_NAME.encode(), 0, data)


def decode_internals(msg: Any) -> dict[str, float]:
    """The internals laid out by :func:`internals`."""
    return {k: float(v) for k, v in zip(INTERNAL_FIELDS, msg.data, strict=False)}
