"""State estimator of the controller: mocap + IMU fusion, forward simulation through position blackouts.

Per axis of NED a Kalman filter on [position, velocity]. Its prediction integrates the IMU's specific
force (HIGHRES_IMU, rotated to NED by the measured attitude, plus gravity) when a fresh IMU sample is
there; without one it falls back to the identified model driven by the measured attitude
(ATTITUDE_QUATERNION), the thrust it commanded and the linear drag of flow maps (3)-(5). Mocap positions correct it when they come; while they do not, the
prediction runs alone (the paper's forward simulation, Fig. 6) and its covariance grows honestly. When
the tactile sensors report contact, the longitudinal position is reset to the surface and its velocity
to zero: the guard map's x = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.model import VehicleModel
from hil.links.frames import quat_to_euler

CONTACT_FORCE_N = 0.05  # a pad force above this is contact (the sensor reads 0 in free air)
IMU_MAX_AGE_US = 20_000  # an IMU sample older than this is not used; the model takes over
# A pad reading older than this (sim s) is stale: contact unknown, which counts as no contact.
TACTILE_TIMEOUT_S = 0.05


@dataclass(frozen=True)
class Estimate:
    """The estimate at one instant (NED, SI): position, velocity, Euler angles, Euler rates, contact."""

    t_us: int
    pos: np.ndarray
    vel: np.ndarray
    rpy: np.ndarray
    rates: np.ndarray
    contact: bool
    sigma_pos: float  # 1-sigma position uncertainty (m), largest axis
    mocap_age_s: float  # time since the last mocap frame (s); inf before the first


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class Estimator:
    """Fuses the frames the controller receives into a state estimate.

    ``surface_x`` is the NED x (m) of the surface the scenario names, ``contact_offset`` the body-x
    distance from CoG to the front contact point (m); both are a-priori geometry.
    """

    def __init__(
        self,
        model: VehicleModel,
        surface_x: float | None,
        contact_offset: float,
        accel_sigma: float = 0.3,
        mocap_sigma: float = 0.001,
    ) -> None:
        self.model = model
        self.surface_x = surface_x
        self.contact_offset = contact_offset
        self.qa = accel_sigma**2
        self.rm = mocap_sigma**2
        self.lam = np.array([model.lambda_lon_ff, model.lambda_lat_ff, model.lambda_alt_ff])
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.P = np.tile(np.diag([1.0, 1.0]), (3, 1, 1))
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.rates = np.zeros(3)
        self.thrust = model.hover_thrust
        self.acc_frd: np.ndarray | None = None
        self.imu_us: int | None = None
        self.t_us: int | None = None
        self.last_mocap_us: int | None = None
        self.initialised = False
        self.touch = {"front": 0.0, "back": 0.0}
        self.touch_t: dict[str, int | None] = {"front": None, "back": None}  # sim us of each pad reading
        self.tactile_timeout_s = TACTILE_TIMEOUT_S  # math.inf: hold the last reading forever
        self.rejected = 0

    # -- inputs --------------------------------------------------------------------------------
    def _finite(self, *arrays: object) -> bool:
        # Plain math.isfinite over the few values of a frame: a numpy call per array cost more than the rest.
        ok = all(
            all(map(math.isfinite, a)) if isinstance(a, np.ndarray | list | tuple) else math.isfinite(a)  # type: ignore[arg-type]
            for a in arrays
        )
        if not ok:
            self.rejected += 1
        return ok

    def on_command(self, thrust_n: float) -> None:
        """The total thrust (N) the controller commanded: the model's input."""
        if self._finite(thrust_n):
            self.thrust = float(thrust_n)

    def on_attitude(self, t_us: int, q: np.ndarray, rates: np.ndarray) -> None:
        """Attitude quaternion (FRD in NED) and body rates (rad/s); advances the prediction to ``t_us``."""
        if not self._finite(q, rates) or np.linalg.norm(q) < 1e-6:
            return
        self.q = np.asarray(q, dtype=float) / np.linalg.norm(q)
        self.rates = np.asarray(rates, dtype=float)
        self.predict(t_us)

    def on_imu(self, t_us: int, acc_frd: np.ndarray) -> None:
        """IMU specific force (m/s^2, FRD): drives the prediction from now on (to ``t_us`` first)."""
        if not self._finite(acc_frd):
            return
        self.predict(t_us)
        self.acc_frd = np.asarray(acc_frd, dtype=float)
        self.imu_us = t_us

    def on_mocap(self, t_us: int, pos: np.ndarray) -> None:
        """Mocap position (m, NED): the measurement update."""
        if not self._finite(pos):
            return
        pos = np.asarray(pos, dtype=float)
        if not self.initialised:
            self.p = pos.copy()
            self.v = np.zeros(3)
            self.P = np.tile(np.diag([self.rm, 0.01]), (3, 1, 1))
            self.initialised = True
            self.t_us = t_us
        else:
            self.predict(t_us)
            for i in range(3):
                P = self.P[i]
                s = P[0, 0] + self.rm
                k = P[:, 0] / s
                innov = pos[i] - self.p[i]
                self.p[i] += k[0] * innov
                self.v[i] += k[1] * innov
                self.P[i] = P - np.outer(k, P[0, :])
        self.last_mocap_us = t_us
        self._clamp_to_surface()

    def on_tactile(self, t_us: int, pad: str, force_n: float) -> None:
        """A pad's normal force (N); contact resets x to the surface (the guard map's x = 0)."""
        if not self._finite(force_n):
            return
        self.touch[pad] = float(force_n)
        self.touch_t[pad] = t_us
        if self.contact:
            self._clamp_to_surface(reset=True)

    @property
    def contact(self) -> bool:
        """A pad with a fresh reading (<= tactile_timeout_s old at the estimate's time) above CONTACT_FORCE_N."""
        now = self.t_us or 0
        for pad, f in self.touch.items():
            t = self.touch_t[pad]
            if f > CONTACT_FORCE_N and t is not None and (now - t) * 1e-6 <= self.tactile_timeout_s:
                return True
        return False

    def tactile_age_s(self) -> float:
        """Age (sim s) of the newest pad reading at the estimate's time; inf before the first."""
        ts = [t for t in self.touch_t.values() if t is not None]
        return math.inf if not ts else max(((self.t_us or 0) - max(ts)) * 1e-6, 0.0)

    def invalidate_tactile(self, pad: str) -> None:
        """Forget ``pad``'s reading (a conflicting or frozen source): contact unknown = no contact."""
        self.touch[pad] = 0.0
        self.touch_t[pad] = None

    # -- the model -------------------------------------------------------------------------------
    def predict(self, t_us: int) -> None:
        """Forward-simulate the model from the last estimate to ``t_us``."""
        if not self.initialised or self.t_us is None:
            self.t_us = t_us
            return
        dt = (t_us - self.t_us) * 1e-6
        if dt <= 0:
            return
        self.t_us = t_us
        m = self.model
        if self.acc_frd is not None and self.imu_us is not None and t_us - self.imu_us <= IMU_MAX_AGE_US:
            acc = _rotation(self.q) @ self.acc_frd + np.array([0.0, 0.0, m.g])
        else:
            acc = _rotation(self.q) @ np.array([0.0, 0.0, -self.thrust / m.m]) + np.array([0.0, 0.0, m.g])
            acc = acc - self.lam * self.v
        if self.contact and self.surface_x is not None:
            acc[0] = 0.0
        self.p += self.v * dt + 0.5 * acc * dt * dt
        self.v += acc * dt
        F = np.array([[1.0, dt], [0.0, 1.0]])
        G = np.array([0.5 * dt * dt, dt])
        self.P = F @ self.P @ F.T + np.outer(G, G) * self.qa  # all three axes at once
        self._clamp_to_surface()

    def _clamp_to_surface(self, reset: bool = False) -> None:
        if self.surface_x is None:
            return
        wall = self.surface_x - self.contact_offset
        if reset or (self.contact and self.p[0] != wall):
            self.p[0] = wall
            self.v[0] = 0.0
            self.P[0] = np.diag([1e-6, 1e-4])
        elif self.p[0] > wall:
            # The pad cannot be inside the wall: project the estimate back onto the feasible side.
            self.p[0] = wall
            self.v[0] = min(self.v[0], 0.0)

    def estimate(self) -> Estimate:
        """The current estimate."""
        roll, pitch, yaw = quat_to_euler(self.q)
        p, q, r = self.rates
        sr, cr = math.sin(roll), math.cos(roll)
        tp, cp = math.tan(pitch), math.cos(pitch)
        euler_rates = np.array([p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp])
        t = self.t_us or 0
        age = math.inf if self.last_mocap_us is None else (t - self.last_mocap_us) * 1e-6
        sigma = float(math.sqrt(max(P[0, 0] for P in self.P)))
        return Estimate(
            t,
            self.p.copy(),
            self.v.copy(),
            np.array([roll, pitch, yaw]),
            euler_rates,
            self.contact,
            sigma,
            age,
        )

    def x_surface(self) -> float | None:
        """The paper's longitudinal x (m): CoG-to-surface distance minus CoG-to-contact-point, <= 0."""
        if self.surface_x is None:
            return None
        return float(self.p[0] + self.contact_offset - self.surface_x)
