"""Truth -> sensor frames, each channel at its own rate with seeded noise.

Frames are plain data in the wire's NED/FRD frame; the fault layer may drop or alter them and the links
encode them (MAVLink or CAN). Schedules are integer microseconds, so they never drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.links.channels import CHANNELS, SensorFrame
from hil.links.frames import euler_to_quat, flu_to_frd, quat_to_euler, quat_world_flu_to_ned_frd, world_to_ned
from hil.plant import Truth


@dataclass(frozen=True)
class SensorNoise:
    """One-sigma white noise per channel (SI: m, rad, rad/s, m/s^2, N)."""

    mocap_pos_m: float = 0.0005
    mocap_att_rad: float = 0.001
    attitude_rad: float = 0.001
    gyro_rad_s: float = 0.005
    accel_m_s2: float = 0.05
    tactile_n: float = 0.01


@dataclass(frozen=True)
class SensorRates:
    """Publication rates (Hz); each must divide 1 MHz into whole multiples of the physics step."""

    attitude_hz: float = 250.0
    imu_hz: float = 250.0
    mocap_hz: float = 100.0
    tactile_hz: float = 100.0


def period_us(rate_hz: float) -> int:
    """The period of ``rate_hz`` in whole microseconds."""
    return int(round(1e6 / rate_hz))


class SensorSuite:
    """Produces the frames due at each physics step from the plant's truth."""

    def __init__(self, rng: np.random.Generator, noise: SensorNoise, rates: SensorRates) -> None:
        self.rng = rng
        self.noise = noise
        self._buf = np.empty(0)
        self._i = 0
        self.periods = {
            "attitude": period_us(rates.attitude_hz),
            "imu": period_us(rates.imu_hz),
            "mocap": period_us(rates.mocap_hz),
            "tactile": period_us(rates.tactile_hz),
        }

    def _normal(self, sigma: float, k: int) -> np.ndarray:
        """``k`` draws of N(0, sigma^2); drawn from the seeded generator in blocks (same sequence, cheaper)."""
        if self._i + k > self._buf.size:
            self._buf = self.rng.standard_normal(8192)
            self._i = 0
        out = self._buf[self._i : self._i + k] * sigma
        self._i += k
        return out

    def due(self, t_us: int) -> list[str]:
        """Channels whose sample is due at ``t_us``."""
        return [c for c in CHANNELS if t_us % self.periods[c] == 0]

    def sample(self, channel: str, truth: Truth) -> SensorFrame:
        """A noisy sample of ``channel`` from ``truth``."""
        n = self.noise
        q = quat_world_flu_to_ned_frd(truth.quat)
        if channel == "attitude":
            rpy = np.array(quat_to_euler(q)) + self._normal(n.attitude_rad, 3)
            rates = flu_to_frd(truth.gyro_body) + self._normal(n.gyro_rad_s, 3)
            return SensorFrame(channel, truth.t_us, {"q": euler_to_quat(*rpy), "rates": rates})
        if channel == "imu":
            acc = flu_to_frd(truth.accel_body) + self._normal(n.accel_m_s2, 3)
            gyro = flu_to_frd(truth.gyro_body) + self._normal(n.gyro_rad_s, 3)
            return SensorFrame(channel, truth.t_us, {"acc": acc, "gyro": gyro})
        if channel == "mocap":
            pos = world_to_ned(truth.pos) + self._normal(n.mocap_pos_m, 3)
            rpy = np.array(quat_to_euler(q)) + self._normal(n.mocap_att_rad, 3)
            return SensorFrame(channel, truth.t_us, {"pos": pos, "q": euler_to_quat(*rpy)})
        if channel == "tactile":
            tn = self._normal(n.tactile_n, 2)
            noisy = [f + e if f > 0 else 0.0 for f, e in zip(truth.touch_n, tn, strict=True)]
            force = np.maximum(np.array(noisy), 0.0)
            return SensorFrame(channel, truth.t_us, {"front": force[0:1], "back": force[1:2]})
        raise ValueError(f"unknown sensor channel {channel!r}; expected one of {', '.join(CHANNELS)}")
