"""The emulated PX4 estimator (EKF2 with motion capture as its only position source), as the app sees it.

Not EKF2's filter: a second-order observer on position and velocity (NED), predicted with the IMU's specific
force rotated by the attitude frames, corrected with each mocap sample (gains 2 zeta omega and omega^2,
omega = 10 rad/s, zeta = 0.7). What is emulated is what the application can observe:

| state            | when                                                  | seen on the wire                                   |
|------------------|-------------------------------------------------------|----------------------------------------------------|
| fusing           | a mocap sample within 1.5 mocap periods               | ODOMETRY quality 100, covariance from mocap noise; ESTIMATOR_STATUS POS_HORIZ_REL/ABS, POS_VERT_ABS; SYS_STATUS VISION_POSITION healthy |
| dead reckoning   | no mocap sample for longer than that                  | LOCAL_POSITION_NED / ODOMETRY from IMU prediction, ODOMETRY quality 0 and a growing pose covariance |
| vision timed out | no mocap for EV_TIMEOUT_S (0.2 s)                     | ESTIMATOR_STATUS loses POS_HORIZ_REL/ABS and POS_VERT_ABS (keeps PRED_POS_HORIZ_REL); SYS_STATUS VISION_POSITION unhealthy, so MAVSDK's health().is_local_position_ok is False |
| position invalid | no mocap for EKF2_NOAID_TOUT (5 s)                    | LOCAL_POSITION_NED and ODOMETRY are no longer sent (PX4 streams them only while xy is valid); PRED_POS_HORIZ_REL cleared |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.links.frames import quat_to_euler

__all__ = ["Estimator", "EstimatorStatus", "EV_TIMEOUT_S"]

EV_TIMEOUT_S = 0.2  # external vision older than this: no longer fused (modelled on EKF2's EV check)
_OMEGA = 10.0
_ZETA = 0.7
_G = 9.81


def _rot_ned_frd(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class EstimatorStatus:
    """What the estimator can claim at one instant."""

    fusing: bool  # a mocap sample was fused within 1.5 mocap periods
    vision_ok: bool  # mocap fused within EV_TIMEOUT_S
    xy_valid: bool  # dead reckoning shorter than EKF2_NOAID_TOUT
    sigma_pos_m: float  # 1-sigma position uncertainty (m)


@dataclass
class Estimator:
    """Position/velocity (m, m/s NED), attitude (FRD in NED) and body rates (rad/s FRD) of the vehicle."""

    mocap_period_s: float
    mocap_sigma_m: float
    noaid_timeout_s: float = 5.0
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acc_frd: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -_G]))
    gyro_frd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last_mocap_s: float = -math.inf
    _last_imu_s: float | None = None
    _started: bool = False

    def reset(self, pos_ned: np.ndarray, yaw: float) -> None:
        """Start at rest at ``pos_ned`` (m) with ``yaw`` (rad, NED): the vehicle on its stand."""
        self.pos = np.array(pos_ned, dtype=float)
        self.vel = np.zeros(3)
        self.q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])

    def attitude(self, q: np.ndarray, rates: np.ndarray) -> None:
        """Take the attitude (FRD in NED) and body rates (rad/s FRD) of an attitude frame."""
        self.q = np.asarray(q, dtype=float)
        self.rates = np.asarray(rates, dtype=float)

    def imu(self, t_s: float, acc_frd: np.ndarray, gyro_frd: np.ndarray) -> None:
        """Predict with the specific force (m/s^2 FRD) rotated to NED plus gravity."""
        self.acc_frd = np.asarray(acc_frd, dtype=float)
        self.gyro_frd = np.asarray(gyro_frd, dtype=float)
        if self._last_imu_s is not None:
            dt = t_s - self._last_imu_s
            if 0.0 < dt < 0.1:
                a = _rot_ned_frd(self.q) @ self.acc_frd + np.array([0.0, 0.0, _G])
                self.pos = self.pos + self.vel * dt + 0.5 * a * dt * dt
                self.vel = self.vel + a * dt
        self._last_imu_s = t_s

    def mocap(self, t_s: float, pos_ned: np.ndarray) -> None:
        """Fuse one mocap position (m NED)."""
        dt = self.mocap_period_s
        e = np.asarray(pos_ned, dtype=float) - self.pos
        self.pos = self.pos + 2 * _ZETA * _OMEGA * dt * e
        self.vel = self.vel + _OMEGA * _OMEGA * dt * e
        self.last_mocap_s = t_s

    def status(self, t_s: float) -> EstimatorStatus:
        """The estimator's claims at ``t_s`` (s)."""
        age = t_s - self.last_mocap_s
        fusing = age <= 1.5 * self.mocap_period_s
        # Dead reckoning on an unbiased IMU: uncertainty grows roughly with the square of the gap.
        sigma = self.mocap_sigma_m + (0.0 if fusing else 0.5 * 0.1 * age * age)
        return EstimatorStatus(fusing, age <= EV_TIMEOUT_S, age <= self.noaid_timeout_s, sigma)

    def yaw(self) -> float:
        """Heading (rad, NED)."""
        return float(quat_to_euler(self.q)[2])
