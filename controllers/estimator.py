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


Vec3 = np.ndarray | list[float] | tuple[float, ...]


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
        self.lam = (model.lambda_lon_ff, model.lambda_lat_ff, model.lambda_alt_ff)
        # The state as plain floats (a numpy op on 2- and 3-vectors costs more than the arithmetic):
        # position, velocity, and per axis the 2x2 covariance as [P00, P01, P10, P11].
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._P = [[1.0, 0.0, 0.0, 1.0] for _ in range(3)]
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._rates = (0.0, 0.0, 0.0)
        self.thrust = model.hover_thrust
        self._acc: tuple[float, float, float] | None = None
        self.imu_us: int | None = None
        self.t_us: int | None = None
        self.last_mocap_us: int | None = None
        self.initialised = False
        self.touch = {"front": 0.0, "back": 0.0}
        self.touch_t: dict[str, int | None] = {"front": None, "back": None}  # sim us of each pad reading
        self.tactile_timeout_s = TACTILE_TIMEOUT_S  # math.inf: hold the last reading forever
        self.rejected = 0

    # -- views of the state (numpy, copies) -----------------------------------------------------------
    @property
    def p(self) -> np.ndarray:
        """Position (m, NED)."""
        return np.array(self._p)

    @property
    def v(self) -> np.ndarray:
        """Velocity (m/s, NED)."""
        return np.array(self._v)

    @property
    def P(self) -> np.ndarray:
        """Per-axis [position, velocity] covariance, shape (3, 2, 2)."""
        return np.array(self._P).reshape(3, 2, 2)

    @property
    def q(self) -> np.ndarray:
        """Attitude quaternion (w, x, y, z), FRD in NED."""
        return np.array(self._q)

    @property
    def rates(self) -> np.ndarray:
        """Body rates (rad/s, FRD)."""
        return np.array(self._rates)

    @property
    def acc_frd(self) -> np.ndarray | None:
        """The last IMU specific force (m/s^2, FRD), None before the first."""
        return None if self._acc is None else np.array(self._acc)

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

    def on_attitude(self, t_us: int, q: Vec3, rates: Vec3) -> None:
        """Attitude quaternion (FRD in NED) and body rates (rad/s); advances the prediction to ``t_us``.

        ``q`` and ``rates`` may be numpy arrays, lists or tuples."""
        if not self._finite(q, rates):
            return
        w, x, y, z = (float(c) for c in q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n < 1e-6:
            return
        self._q = (w / n, x / n, y / n, z / n)
        r0, r1, r2 = rates
        self._rates = (float(r0), float(r1), float(r2))
        self.predict(t_us)

    def on_imu(self, t_us: int, acc_frd: Vec3) -> None:
        """IMU specific force (m/s^2, FRD): drives the prediction from now on (to ``t_us`` first)."""
        if not self._finite(acc_frd):
            return
        self.predict(t_us)
        a0, a1, a2 = acc_frd
        self._acc = (float(a0), float(a1), float(a2))
        self.imu_us = t_us

    def on_mocap(self, t_us: int, pos: Vec3) -> None:
        """Mocap position (m, NED): the measurement update."""
        if not self._finite(pos):
            return
        meas = [float(c) for c in pos]
        if not self.initialised:
            self._p = meas
            self._v = [0.0, 0.0, 0.0]
            self._P = [[self.rm, 0.0, 0.0, 0.01] for _ in range(3)]
            self.initialised = True
            self.t_us = t_us
        else:
            self.predict(t_us)
            p, v, rm = self._p, self._v, self.rm
            for i in range(3):
                P00, P01, P10, P11 = self._P[i]
                s = P00 + rm
                k0 = P00 / s
                k1 = P10 / s
                innov = meas[i] - p[i]
                p[i] += k0 * innov
                v[i] += k1 * innov
                self._P[i] = [P00 - k0 * P00, P01 - k0 * P01, P10 - k1 * P00, P11 - k1 * P01]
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
        w, x, y, z = self._q
        # the rotation FRD -> NED of the measured attitude, as in _rotation
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        p, v = self._p, self._v
        if self._acc is not None and self.imu_us is not None and t_us - self.imu_us <= IMU_MAX_AGE_US:
            a0, a1, a2 = self._acc
            ax = r00 * a0 + r01 * a1 + r02 * a2
            ay = r10 * a0 + r11 * a1 + r12 * a2
            az = r20 * a0 + r21 * a1 + r22 * a2 + m.g
        else:
            f = -self.thrust / m.m
            lam = self.lam
            ax = r02 * f - lam[0] * v[0]
            ay = r12 * f - lam[1] * v[1]
            az = r22 * f + m.g - lam[2] * v[2]
        if self.surface_x is not None and self.contact:
            ax = 0.0
        hdt2 = 0.5 * dt * dt  # G[0]; the position step keeps the original 0.5 * a * dt * dt order
        p[0] += v[0] * dt + 0.5 * ax * dt * dt
        p[1] += v[1] * dt + 0.5 * ay * dt * dt
        p[2] += v[2] * dt + 0.5 * az * dt * dt
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        # P <- F P F^T + G G^T qa with F = [[1, dt], [0, 1]], G = [dt^2/2, dt], per axis
        qa = self.qa
        g0g0, g0g1, g1g1 = hdt2 * hdt2 * qa, hdt2 * dt * qa, dt * dt * qa
        for i, (P00, P01, P10, P11) in enumerate(self._P):
            a00 = P00 + dt * P10
            a01 = P01 + dt * P11
            self._P[i] = [a00 + a01 * dt + g0g0, a01 + g0g1, P10 + P11 * dt + g0g1, P11 + g1g1]
        self._clamp_to_surface()

    def _clamp_to_surface(self, reset: bool = False) -> None:
        if self.surface_x is None:
            return
        wall = self.surface_x - self.contact_offset
        p = self._p
        if reset or (self.contact and p[0] != wall):
            p[0] = wall
            self._v[0] = 0.0
            self._P[0] = [1e-6, 0.0, 0.0, 1e-4]
        elif p[0] > wall:
            # The pad cannot be inside the wall: project the estimate back onto the feasible side.
            p[0] = wall
            self._v[0] = min(self._v[0], 0.0)

    def estimate(self) -> Estimate:
        """The current estimate."""
        roll, pitch, yaw = quat_to_euler(self._q)
        p, q, r = self._rates
        sr, cr = math.sin(roll), math.cos(roll)
        tp, cp = math.tan(pitch), math.cos(pitch)
        euler_rates = np.array([p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp])
        t = self.t_us or 0
        age = math.inf if self.last_mocap_us is None else (t - self.last_mocap_us) * 1e-6
        sigma = float(math.sqrt(max(P[0] for P in self._P)))
        return Estimate(
            t,
            np.array(self._p),
            np.array(self._v),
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
        return float(self._p[0] + self.contact_offset - self.surface_x)
