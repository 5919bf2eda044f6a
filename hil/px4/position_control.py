"""The emulated PX4 multicopter position/velocity controller (mc_pos_control's structure, PX4's gains).

Position error -> velocity setpoint (P: MPC_XY_P, MPC_Z_P) plus the velocity feed-forward -> acceleration
setpoint (PID: MPC_XY_VEL_P/I/D_ACC, MPC_Z_VEL_P/I/D_ACC) plus the acceleration feed-forward -> a thrust
vector, tilt limited to MPC_TILTMAX_AIR -> roll, pitch (rad, NED/FRD), the yaw setpoint, and thrust
normalised so that MPC_THR_HOVER hovers. The output goes to the plant's emulated attitude loop of eq. (1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil.px4.params import Params

__all__ = ["PositionController", "Target"]

_G = 9.81


@dataclass(frozen=True)
class Target:
    """A setpoint in NED: any of position (m), velocity (m/s), acceleration (m/s^2) may be None; yaw (rad)."""

    pos: np.ndarray | None
    vel: np.ndarray | None
    acc: np.ndarray | None
    yaw: float


@dataclass
class PositionController:
    """One controller instance; ``reset`` clears the integrators (on a mode change)."""

    params: Params
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _last_vel_err: np.ndarray | None = None

    def reset(self) -> None:
        self._integral = np.zeros(3)
        self._last_vel_err = None

    def update(
        self, target: Target, pos: np.ndarray, vel: np.ndarray, dt: float
    ) -> tuple[float, float, float, float]:
        """Attitude (roll, pitch, yaw rad NED/FRD) and normalised thrust (0..1) for ``target``."""
        p = self.params
        kp = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
        kv = np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]])
        ki = np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]])
        kd = np.array([p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]])
        vel_sp = np.zeros(3) if target.vel is None else np.array(target.vel, dtype=float)
        if target.pos is not None:
            vel_sp = vel_sp + kp * (np.asarray(target.pos) - pos)
        vxy = float(np.hypot(vel_sp[0], vel_sp[1]))
        vmax = p["MPC_XY_VEL_MAX"]
        if vxy > vmax:
            vel_sp[:2] *= vmax / vxy
        vel_sp[2] = min(max(vel_sp[2], -p["MPC_Z_VEL_MAX_UP"]), p["MPC_Z_VEL_MAX_DN"])
        err = vel_sp - vel
        deriv = np.zeros(3) if self._last_vel_err is None or dt <= 0 else (err - self._last_vel_err) / dt
        self._last_vel_err = err
        self._integral = np.clip(self._integral + ki * err * dt, -_G / 2, _G / 2)
        acc = kv * err + self._integral + kd * deriv
        if target.acc is not None:
            acc = acc + np.asarray(target.acc)
        return self._attitude(acc, target.yaw)

    def _attitude(self, acc: np.ndarray, yaw: float) -> tuple[float, float, float, float]:
        p = self.params
        up = _G - float(acc[2])  # NED: the thrust has to supply g minus the asked downward acceleration
        up = max(up, 0.1 * _G)
        cy, sy = math.cos(yaw), math.sin(yaw)
        ax = cy * float(acc[0]) + sy * float(acc[1])  # body-yaw frame: forward, right
        ay = -sy * float(acc[0]) + cy * float(acc[1])
        tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        horiz = math.hypot(ax, ay)
        if horiz > up * math.tan(tilt_max):
            scale = up * math.tan(tilt_max) / horiz
            ax, ay = ax * scale, ay * scale
        pitch = math.atan2(-ax, up)
        mag = math.sqrt(ax * ax + ay * ay + up * up)
        roll = math.asin(max(-1.0, min(1.0, ay / mag)))
        thrust = mag / _G * p["MPC_THR_HOVER"]
        return roll, pitch, yaw, min(1.0, thrust)
