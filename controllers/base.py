"""The controller interface: what the node hands a control law each tick, and what it gets back.

All quantities are in the paper's frame, which is the wire's NED/FRD frame (x towards the surface,
z down, pitch positive nose-up, so a forward push is theta < 0 and F_x ~= -m g theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from hil.links.contract import ControllerConfig

__all__ = ["ControlInput", "ControlOutput", "Controller", "Reference", "rotate_by_yaw"]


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
    """A control law: what a user writes to put a controller under test (the SDK's one interface).

    The runtime (controllers.runtime) constructs it, with ``model=VehicleModel`` when the constructor takes
    a ``model`` argument and with no argument otherwise, calls ``reset(config)`` once with the run's
    :class:`hil.links.contract.ControllerConfig`, then ``step`` once per control tick. Heartbeats, ticks,
    stamps, the estimator, internals and shutdown are the runtime's. An exception from ``step`` ends the
    run with the verdict "controller error" and the traceback in the controller log.
    """

    name: str

    def reset(self, config: ControllerConfig) -> None:
        """Start of a run: the surface, guards, control period and lockstep flag of this run."""
        ...

    def step(self, inp: ControlInput) -> ControlOutput:
        """The setpoint for one tick: attitude references (rad) and total thrust (N)."""
        ...


def rotate_by_yaw(roll_w: float, pitch_w: float, psi: float) -> tuple[float, float]:
    """Roll/pitch references computed along the world (NED) axes, expressed in the body frame yawed by
    ``psi`` (rad): the rotation of the paper's Sec. III-E. Returns (roll, pitch) in rad."""
    c, s = math.cos(psi), math.sin(psi)
    return s * pitch_w + c * roll_w, c * pitch_w - s * roll_w
