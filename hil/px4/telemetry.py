"""Telemetry of the emulated PX4: the streams, their default rates, and the message builders.

Default rates are PX4's for a MAVLink instance in onboard mode (``mavlink_main.cpp``,
MAVLINK_MODE_ONBOARD, the mode PX4 SITL uses on the offboard API port 14540), in Hz of sim time. An app
changes them with MAV_CMD_SET_MESSAGE_INTERVAL (MAVSDK's ``Telemetry.set_rate_*``) and asks for one with
MAV_CMD_REQUEST_MESSAGE. The tactile pads go out as NAMED_VALUE_FLOAT ``TAC_FRONT`` / ``TAC_BACK`` (N, > 0
is contact), PX4's NAMED_VALUE_FLOAT stream rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from hil.links.frames import quat_to_euler
from hil.px4.estimator import Estimator, EstimatorStatus

__all__ = ["DEFAULT_RATES_HZ", "Stream", "estimator_flags", "sensors_bits"]

#: message name -> default rate (Hz, sim time)
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ESTIMATOR_STATUS": 1.0,
    "HOME_POSITION": 0.5,
    "NAMED_VALUE_FLOAT": 10.0,
}
MSG_IDS = {name: getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}


@dataclass
class Stream:
    """One periodic stream: its interval (us; 0 = off) and when it is next due (sim us)."""

    interval_us: float
    next_us: float = 0.0

    def due(self, t_us: int) -> bool:
        if self.interval_us <= 0 or t_us < self.next_us:
            return False
        self.next_us += self.interval_us
        if self.next_us <= t_us:  # after a rate change or a stall: no burst of catch-up messages
            self.next_us = t_us + self.interval_us
        return True


_S = mavlink2
SENSORS_PRESENT = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _S.MAV_SYS_STATUS_AHRS
    | _S.MAV_SYS_STATUS_PREARM_CHECK
)


def sensors_bits(st: EstimatorStatus) -> int:
    """SYS_STATUS health bits: vision position healthy while fused; pre-arm OK while xy is valid.

    MAVSDK's health().is_local_position_ok is VISION_POSITION present and healthy (no GPS here)."""
    health = SENSORS_PRESENT
    if not st.vision_ok:
        health &= ~_S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    if not st.xy_valid:
        health &= ~(_S.MAV_SYS_STATUS_PREARM_CHECK | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
    return health


def estimator_flags(st: EstimatorStatus) -> int:
    """ESTIMATOR_STATUS.flags for the estimator state (see hil.px4.estimator)."""
    f = _S.ESTIMATOR_ATTITUDE | _S.ESTIMATOR_VELOCITY_VERT
    if st.xy_valid:
        f |= _S.ESTIMATOR_VELOCITY_HORIZ | _S.ESTIMATOR_PRED_POS_HORIZ_REL | _S.ESTIMATOR_PRED_POS_HORIZ_ABS
    if st.vision_ok:
        f |= _S.ESTIMATOR_POS_HORIZ_REL | _S.ESTIMATOR_POS_HORIZ_ABS | _S.ESTIMATOR_POS_VERT_ABS
    return f


def build(name: str, t_us: int, est: Estimator, st: EstimatorStatus, extra: dict[str, Any]) -> list[Any]:
    """The message(s) of stream ``name`` at ``t_us`` (empty when PX4 would not send it now)."""
    ms = t_us // 1000
    q = [float(c) for c in est.q]
    if name == "ATTITUDE_QUATERNION":
        r = est.rates
        return [mavlink2.MAVLink_attitude_quaternion_message(ms, *q, float(r[0]), float(r[1]), float(r[2]))]
    if name == "ATTITUDE":
        roll, pitch, yaw = quat_to_euler(est.q)
        r = est.rates
        return [
            mavlink2.MAVLink_attitude_message(ms, roll, pitch, yaw, float(r[0]), float(r[1]), float(r[2]))
        ]
    if name == "HIGHRES_IMU":
        a, g = est.acc_frd, est.gyro_frd
        return [
            mavlink2.MAVLink_highres_imu_message(
                t_us, *(float(v) for v in a), *(float(v) for v in g), 0, 0, 0, 1013.25, 0, 0, 20.0, 0x3F, 0
            )
        ]
    if name == "LOCAL_POSITION_NED":
        if not st.xy_valid:
            return []
        p, v = est.pos, est.vel
        return [
            mavlink2.MAVLink_local_position_ned_message(ms, *(float(c) for c in p), *(float(c) for c in v))
        ]
    if name == "ODOMETRY":
        if not st.xy_valid:
            return []
        rot = _rot(est.q)
        vb = rot.T @ est.vel  # PX4 sends the velocity in the body frame (child_frame_id BODY_FRD)
        cov = [math.nan] * 21
        var = st.sigma_pos_m**2
        cov[0], cov[6], cov[11] = var, var, var  # x, y, z variances of the upper-triangle layout
        vcov = [math.nan] * 21
        r = est.rates
        return [
            mavlink2.MAVLink_odometry_message(
                t_us,
                mavlink2.MAV_FRAME_LOCAL_NED,
                mavlink2.MAV_FRAME_BODY_FRD,
                *(float(c) for c in est.pos),
                q,
                *(float(c) for c in vb),
                float(r[0]),
                float(r[1]),
                float(r[2]),
                cov,
                vcov,
                extra["reset_counter"],
                mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                100 if st.fusing else 0,
            )
        ]
    if name == "SYS_STATUS":
        h = sensors_bits(st)
        return [
            mavlink2.MAVLink_sys_status_message(
                SENSORS_PRESENT, SENSORS_PRESENT, h, 200, 16000, -1, 100, 0, 0, 0, 0, 0, 0
            )
        ]
    if name == "EXTENDED_SYS_STATE":
        landed = mavlink2.MAV_LANDED_STATE_IN_AIR if extra["armed"] else mavlink2.MAV_LANDED_STATE_ON_GROUND
        return [mavlink2.MAVLink_extended_sys_state_message(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed)]
    if name == "ESTIMATOR_STATUS":
        acc = st.sigma_pos_m
        return [
            mavlink2.MAVLink_estimator_status_message(
                t_us, estimator_flags(st), 0.1, 0.1, 0.1, 0.1, 0, 0, acc, acc
            )
        ]
    if name == "HOME_POSITION":
        h = extra["home_ned"]
        yaw = extra["home_yaw"]
        hq = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        return [
            mavlink2.MAVLink_home_position_message(
                0, 0, 0, float(h[0]), float(h[1]), float(h[2]), hq, 0.0, 0.0, 0.0, t_us
            )
        ]
    if name == "NAMED_VALUE_FLOAT":
        pads = extra["pads"]
        return [
            mavlink2.MAVLink_named_value_float_message(ms, b"TAC_FRONT", float(pads[0])),
            mavlink2.MAVLink_named_value_float_message(ms, b"TAC_BACK", float(pads[1])),
        ]
    return []


def _rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
