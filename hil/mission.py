"""The mission reference the harness sends each tick: where the CoG should be, how fast, what force."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.plant import CONTACT_OFFSET_M
from hil.scenario import Scenario


@dataclass(frozen=True)
class MissionRef:
    """Reference at one instant: CoG position (m, world), velocity (m/s, world), yaw (rad, world, about
    +z), contact force F_x (N, along +x) or None."""

    pos: np.ndarray
    vel: np.ndarray
    yaw: float
    force_n: float | None


class Mission:
    """Reference generator for a scenario's mission; a pure function of sim time."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.start = np.array(scenario.start.pos, dtype=float)
        self.yaw = float(np.deg2rad(scenario.start.yaw_deg))
        m = scenario.mission
        self.surface_x = scenario.world.wall.x_m if scenario.world.wall else None
        if m.dock is not None and self.surface_x is None:
            raise ValueError("mission.dock needs world.wall")

    def reference(self, t_s: float) -> MissionRef:
        """The reference at sim time ``t_s`` (s)."""
        m = self.sc.mission
        if m.hover is not None:
            pos = np.array(m.hover.pos, dtype=float) if m.hover.pos is not None else self.start
            return MissionRef(pos.copy(), np.zeros(3), self.yaw, None)
        assert m.dock is not None and self.surface_x is not None
        d = m.dock
        target_x = self.surface_x - CONTACT_OFFSET_M + d.push_past_m
        dist = target_x - self.start[0]
        ramp = max(0.0, t_s - d.settle_s) * d.approach_speed_m_s
        pos = self.start.copy()
        vel = np.zeros(3)
        if ramp < dist:
            pos[0] += ramp
            vel[0] = d.approach_speed_m_s if t_s > d.settle_s else 0.0
        else:
            pos[0] = target_x
        force = None
        for t_from, f in d.force_schedule:
            if t_s >= t_from:
                force = f
        return MissionRef(pos, vel, self.yaw, force)

    def final_position(self) -> np.ndarray:
        """The reference position at the end of the run."""
        return self.reference(self.sc.duration_s).pos
