"""The baseline: an LQR per axis on the free-flight linearisation, no notion of contact.

It is the reference the hybrid MPC is compared against: it tracks the position reference (which the
mission puts 5 cm behind the surface when docking) and so presses on the wall only through its
position error, with no force control and no logical rules.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from controllers.base import ControlInput, ControlOutput, rotate_by_yaw
from controllers.model import VehicleModel
from hil.links.contract import ControllerConfig

TILT_LIMIT_RAD = math.radians(30.0)
THRUST_DEV_LIMIT_N = 5.0


def _c2d(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * ts)
    return e[:n, :n], e[:n, n:]


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Discrete LQR gain K (u = -K x)."""
    p = solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


class Baseline:
    """LQR on the free-flight (FF) models of eqs. (3)-(5), discretised at Ts."""

    name = "baseline"

    def __init__(self, model: VehicleModel | None = None) -> None:
        self.model = m = VehicleModel() if model is None else model
        ts = m.Ts
        q4 = 10.0 * np.diag([132.0, 18.5, 1.05, 0.2])  # DESIGN §8 weights
        r1 = np.array([[0.165]])
        b, bd, c = m.attitude("pitch")
        a_lon = np.array([[0, 1, 0, 0], [0, -m.lambda_lon_ff, -m.g, 0], [0, 0, 0, 1], [0, 0, -b, -bd]], float)
        b_lon = np.array([[0], [0], [0], [c]], float)
        self.k_lon = dlqr(*_c2d(a_lon, b_lon, ts), q4, r1)
        b, bd, c = m.attitude("roll")
        a_lat = np.array([[0, 1, 0, 0], [0, -m.lambda_lat_ff, m.g, 0], [0, 0, 0, 1], [0, 0, -b, -bd]], float)
        b_lat = np.array([[0], [0], [0], [c]], float)
        self.k_lat = dlqr(*_c2d(a_lat, b_lat, ts), q4, r1)
        a_alt = np.array([[0, 1], [0, -m.lambda_alt_ff]], float)
        b_alt = np.array([[0], [-1.0 / m.m]])
        self.k_alt = dlqr(*_c2d(a_alt, b_alt, ts), np.diag([400.0, 40.0]), np.array([[0.5]]))

    def reset(self, config: ControllerConfig | None = None) -> None:
        """Nothing to reset: the LQR law is stateless."""

    def step(self, inp: ControlInput) -> ControlOutput:
        r = inp.ref
        e_lon = inp.x_lon - np.array([r.x, r.vx, 0.0, 0.0])
        e_lat = inp.x_lat - np.array([r.y, r.vy, 0.0, 0.0])
        e_alt = inp.x_alt - np.array([r.z, r.vz])
        # Feed-forward the drag of the reference velocity, as the tilt that holds it.
        ff_pitch = -self.model.lambda_lon_ff * r.vx / self.model.g
        ff_roll = self.model.lambda_lat_ff * r.vy / self.model.g
        pitch_w = float(np.clip(ff_pitch - self.k_lon @ e_lon, -TILT_LIMIT_RAD, TILT_LIMIT_RAD)[0])
        roll_w = float(np.clip(ff_roll - self.k_lat @ e_lat, -TILT_LIMIT_RAD, TILT_LIMIT_RAD)[0])
        t_dev = float(np.clip(-self.k_alt @ e_alt, -THRUST_DEV_LIMIT_N, THRUST_DEV_LIMIT_N)[0])
        roll, pitch = rotate_by_yaw(roll_w, pitch_w, inp.psi)
        phi, theta = inp.x_lat[2], inp.x_lon[2]
        thrust = (self.model.hover_thrust + t_dev) / max(0.5, math.cos(phi) * math.cos(theta))
        return ControlOutput(
            roll, pitch, r.yaw, thrust, "PI" if inp.contact else "FF", {"cost": float("nan")}
        )
