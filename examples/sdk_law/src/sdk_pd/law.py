"""A cascaded PD law on the SDK: only ``reset(config)`` and ``step(inputs) -> setpoint``.

The runtime (controllers.runtime) does the rest: heartbeats, ticks and stamps, the estimator (mocap + IMU,
tactile), the internals frame, sensor validation and shutdown. Inputs are in the paper's frame: x_lon[0]
is the front pad's distance past the surface (<= 0 in free flight), NED otherwise, SI units.
"""

from __future__ import annotations

import math

from controllers.base import ControlInput, ControlOutput, rotate_by_yaw
from hil.links.contract import GRAVITY_M_S2 as G
from hil.links.contract import NOMINAL_MASS_KG, ControllerConfig

__all__ = ["PDLaw"]

PUSH_N = 0.5  # contact force when the reference asks for none (rule (11) wants > 0.2 N)
MAX_TILT = 0.35  # rad


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class PDLaw:
    """Position -> velocity -> acceleration -> tilt and thrust; presses the wall once touching it."""

    name = "sdk-pd"

    def __init__(self) -> None:
        self.wall = False

    def reset(self, config: ControllerConfig) -> None:
        """A run starts: with a surface, x is the pad-to-surface coordinate and the approach slows down."""
        self.wall = config.surface is not None

    def step(self, inp: ControlInput) -> ControlOutput:
        """One tick's setpoint: Euler references (rad) and total thrust (N)."""
        r = inp.ref
        pos = (inp.x_lon[0], inp.x_lat[0], inp.x_alt[0])
        vel = (inp.x_lon[1], inp.x_lat[1], inp.x_alt[1])
        acc = []
        for i, (p_ref, v_ref, kp, kv, vmax) in enumerate(
            ((r.x, r.vx, 1.2, 2.2, 0.5), (r.y, r.vy, 1.2, 2.2, 0.5), (r.z, r.vz, 2.0, 3.0, 0.6))
        ):
            v_des = _clip(v_ref + kp * (p_ref - pos[i]), -vmax, vmax)
            if i == 0 and self.wall:  # touch at about 0.1 m/s
                v_des = min(v_des, 0.1 + 0.8 * max(0.0, -pos[0]))
            acc.append(kv * (v_des - vel[i]))
        pressing = self.wall and (inp.contact or (-pos[0] < 0.02 and r.x > 0.0))
        if pressing:  # hold the force pitch so the pad touches pushing: F_x = m a_north
            acc[0] = (r.force if r.force is not None else PUSH_N) / NOMINAL_MASS_KG
        pitch_w = _clip(-math.atan2(acc[0], G), -MAX_TILT, MAX_TILT)
        roll_w = _clip(math.atan2(acc[1], G), -MAX_TILT, MAX_TILT)
        roll, pitch = rotate_by_yaw(roll_w, pitch_w, inp.psi)
        thrust = NOMINAL_MASS_KG * (G - acc[2]) / max(0.5, math.cos(roll) * math.cos(pitch))
        return ControlOutput(roll, pitch, r.yaw, thrust, "PI" if pressing else "FF")
