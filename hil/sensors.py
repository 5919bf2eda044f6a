"""Truth -> sensor frames, each channel at its own rate with seeded noise.

Frames are plain data in the wire's NED/FRD frame; the fault layer may drop or alter them and the links
encode them (MAVLink or CAN). Schedules are integer microseconds, so they never drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.links.channels import CHANNELS, SensorFrame
from hil.links.frames import euler_to_quat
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
        self._buf: list[float] = []
        self._i = 0
        self.periods = {
            "attitude": period_us(rates.attitude_hz),
            "imu": period_us(rates.imu_hz),
            "mocap": period_us(rates.mocap_hz),
            "tactile": period_us(rates.tactile_hz),
        }

    def _draw(self, k: int) -> list[float]:
        """``k`` standard normal draws from the seeded generator, drawn in blocks of 8192 (same sequence,
        cheaper); the caller scales them by its sigma."""
        i = self._i
        if i + k > len(self._buf):
            self._buf = self.rng.standard_normal(8192).tolist()
            i = 0
        self._i = i + k
        return self._buf[i : i + k]

    def due(self, t_us: int) -> list[str]:
        """Channels whose sample is due at ``t_us``."""
        return [c for c in CHANNELS if t_us % self.periods[c] == 0]

    def sample(self, channel: str, truth: Truth) -> SensorFrame:
        """A noisy sample of ``channel`` from ``truth``.

        Computed on Python floats, element by element as the numpy expressions it replaces (truth + draw
        * sigma; FLU -> FRD and world -> NED negate y and z): the same doubles, a few microseconds less.
        """
        n = self.noise
        if channel == "attitude":
            r0, r1, r2 = truth.rpy_ned  # quat_to_euler(quat_world_flu_to_ned_frd(truth.quat))
            a = n.attitude_rad
            e0, e1, e2 = self._draw(3)
            gx, gy, gz = truth.gyro_body.tolist()
            g = n.gyro_rad_s
            h0, h1, h2 = self._draw(3)
            q = euler_to_quat(r0 + e0 * a, r1 + e1 * a, r2 + e2 * a)
            rates = np.array((gx + h0 * g, -gy + h1 * g, -gz + h2 * g))
            return SensorFrame(channel, truth.t_us, {"q": q, "rates": rates})
        if channel == "imu":
            ax, ay, az = truth.accel_body.tolist()
            s = n.accel_m_s2
            e0, e1, e2 = self._draw(3)
            gx, gy, gz = truth.gyro_body.tolist()
            g = n.gyro_rad_s
            h0, h1, h2 = self._draw(3)
            acc = np.array((ax + e0 * s, -ay + e1 * s, -az + e2 * s))
            gyro = np.array((gx + h0 * g, -gy + h1 * g, -gz + h2 * g))
            return SensorFrame(channel, truth.t_us, {"acc": acc, "gyro": gyro})
        if channel == "mocap":
            px, py, pz = truth.pos.tolist()
            s = n.mocap_pos_m
            e0, e1, e2 = self._draw(3)
            r0, r1, r2 = truth.rpy_ned
            a = n.mocap_att_rad
            h0, h1, h2 = self._draw(3)
            pos = np.array((px + e0 * s, -py + e1 * s, -pz + e2 * s))
            q = euler_to_quat(r0 + h0 * a, r1 + h1 * a, r2 + h2 * a)
            return SensorFrame(channel, truth.t_us, {"pos": pos, "q": q})
        if channel == "tactile":
            s = n.tactile_n
            tn = [e * s for e in self._draw(2)]
            noisy = [f + e if f > 0 else 0.0 for f, e in zip(truth.touch_n, tn, strict=True)]
            force = np.maximum(np.array(noisy), 0.0)
            return SensorFrame(channel, truth.t_us, {"front": force[0:1], "back": force[1:2]})
        raise ValueError(f"unknown sensor channel {channel!r}; expected one of {', '.join(CHANNELS)}")
