"""The one place where the simulator's world frame meets the wire's NED/FRD frame.

World (MuJoCo): z up, x towards the inspected surface, y left; body frame FLU (x forward, y left, z up).
Wire (MAVLink): NED with north along world x (towards the surface), east = -y_world, down = -z_world;
body frame FRD. Both changes are a rotation of pi about x, so one matrix serves positions, velocities,
accelerations, forces and body rates, and attitude is conjugated by the same rotation.
"""

from __future__ import annotations

import math

import numpy as np

# diag(1, -1, -1): a rotation of pi about x; it is its own inverse.
_FLIP = np.array([1.0, -1.0, -1.0])


def world_to_ned(v_world: np.ndarray) -> np.ndarray:
    """A vector in the world frame (m, m/s, N, ...) expressed in NED."""
    return np.asarray(v_world, dtype=float) * _FLIP


def ned_to_world(v_ned: np.ndarray) -> np.ndarray:
    """A vector in NED expressed in the world frame."""
    return np.asarray(v_ned, dtype=float) * _FLIP


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """A body vector (rates rad/s, accelerations m/s^2) from FLU to FRD."""
    return np.asarray(v_flu, dtype=float) * _FLIP


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """A body vector from FRD to FLU."""
    return np.asarray(v_frd, dtype=float) * _FLIP


def quat_world_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """Attitude quaternion (w, x, y, z) of FLU body in world -> of FRD body in NED.

    q' = q_x(pi) * q * q_x(pi)^-1, which flips the sign of the y and z components.
    """
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array([w, x, -y, -z])


def quat_ned_frd_to_world_flu(q_wxyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_world_flu_to_ned_frd` (the map is an involution)."""
    return quat_world_flu_to_ned_frd(q_wxyz)


def quat_to_euler(q_wxyz: np.ndarray | tuple[float, ...]) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles in rad."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
