"""The controller interface: what the node hands a control law each tick, and what it gets back.

All quantities are in the paper's frame, which is the wire's NED/FRD frame (x towards the surface,
z down, pitch positive nose-up, so a forward push is theta < 0 and F_x ~= -m g theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Reference:
    """The mission reference for one tick (NED, metres, radians, newtons).

    ``x`` is the paper's longitudinal coordinate (pad-to-surface, <= 0 in free flight); ``force`` is the
    desired contact force F_x along +x in N, or None when the mission asks for none.
    """

    x: float
    y: float
    z: float
    yaw: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    force: float | None = None


@dataclass(frozen=True)
class ControlInput:
    """The estimated state for one control tick.

    x_lon = [x, xdot, theta, thetadot] (m, m/s, rad, rad/s), x the paper's pad-to-surface coordinate;
    x_lat = [y, ydot, phi, phidot]; x_alt = [z, zdot] (NED, z down); psi yaw in rad;
    contact is the tactile flag (either pad touching), tactile_fresh whether it is backed by a recent
    reading; t is sim time in s.
    """

    t: float
    x_lon: np.ndarray
    x_lat: np.ndarray
    x_alt: np.ndarray
    psi: float
    contact: bool
    ref: Reference
    dt: float = 0.02
    tactile_fresh: bool = True  # False: no recent tactile reading, contact is unknown (not "no contact")


@dataclass
class ControlOutput:
    """Attitude references (rad, FRD/NED Euler ZYX) and total thrust (N), plus internals to report."""

    roll: float
    pitch: float
    yaw: float
    thrust: float
    mode: str = "FF"
    internals: dict[str, float] = field(default_factory=dict)


class Controller(Protocol):
    """A control law run by ``controllers.node`` once per tick."""

    name: str

    def step(self, inp: ControlInput) -> ControlOutput:
        """Compute the setpoint for one tick."""
        ...


def rotate_by_yaw(roll_w: float, pitch_w: float, psi: float) -> tuple[float, float]:
    """Roll/pitch references computed along the world (NED) axes, expressed in the body frame yawed by
    ``psi`` (rad): the rotation of the paper's Sec. III-E. Returns (roll, pitch) in rad."""
    c, s = math.cos(psi), math.sin(psi)
    return s * pitch_w + c * roll_w, c * pitch_w - s * roll_w
