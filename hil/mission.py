"""The mission reference the harness sends each tick: where the CoG should be, how fast, what force.

Contact missions (dock, scan, write, slide) share one plan: hover ``settle_s``, approach the surface
along +x at ``approach_speed_m_s`` while moving in y/z to the path's first point, dwell in contact, then
follow the path on the surface at the mission's speed, with the CoG reference ``push_past_m`` behind the
surface (the paper: "the x reference is always set 5 cm behind the environmental surface").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.plant import CONTACT_OFFSET_M, PEN_OFFSET_Z_M, VehicleParams
from hil.scenario import DockMission, Scenario


@dataclass(frozen=True)
class MissionRef:
    """Reference at one instant: CoG position (m, world), velocity (m/s, world), yaw (rad, world, about
    +z), contact force F_x (N, along +x) or None."""

    pos: np.ndarray
    vel: np.ndarray
    yaw: float
    force_n: float | None


def text_strokes(text: str, height_m: float, font: str = "futural") -> list[np.ndarray]:
    """Strokes of ``text`` in a Hershey font as (u, v) polylines in m: u along the line, v up, the
    baseline at v = 0, capitals ``height_m`` tall."""
    from HersheyFonts import HersheyFonts

    f = HersheyFonts()
    if font not in f.default_font_names:
        raise ValueError(
            f"mission.write.font: unknown Hershey font {font!r}; expected one of {', '.join(f.default_font_names)}"
        )
    f.load_default_font(font)
    f.normalize_rendering(height_m)
    out = []
    for stroke in f.strokes_for_text(text):
        pts = np.asarray(stroke, dtype=float)
        if len(pts) >= 2:
            out.append(pts)
    if not out:
        raise ValueError(f"mission.write.text: {text!r} has no strokes in font {font!r}")
    v0 = min(float(s[:, 1].min()) for s in out)
    return [s - np.array([0.0, v0]) for s in out]


def _polyline(points: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point at arc length ``s`` along ``points`` (K x d) and the unit tangent there."""
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate(([0.0], np.cumsum(lengths)))
    if len(points) == 1 or s <= 0:
        return points[0].copy(), np.zeros(points.shape[1])
    if s >= cum[-1]:
        return points[-1].copy(), np.zeros(points.shape[1])
    i = int(np.searchsorted(cum, s, side="right") - 1)
    while lengths[i] == 0.0:
        i += 1
    frac = (s - cum[i]) / lengths[i]
    return points[i] + frac * seg[i], seg[i] / lengths[i]


PATH_ACCEL_M_S2 = 0.1  # along-path acceleration limit: the path stops and restarts at sharp corners
CORNER_RAD = np.radians(40.0)  # a turn sharper than this is a corner


def _corner_pieces(points: np.ndarray) -> list[np.ndarray]:
    """``points`` split at its sharp corners (and where the path doubles back), each piece a polyline."""
    pieces, start = [], 0
    for i in range(1, len(points) - 1):
        a, b = points[i] - points[i - 1], points[i + 1] - points[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na < 1e-9 or nb < 1e-9:
            continue
        if np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)) > CORNER_RAD:
            pieces.append(points[start : i + 1])
            start = i
    pieces.append(points[start:])
    return [p for p in pieces if _length(p) > 1e-9]


def _trapezoid(length: float, v: float, a: float, tau: float) -> tuple[float, float]:
    """Arc length and speed at time ``tau`` along a rest-to-rest move of ``length`` (m), cruise speed
    ``v`` (m/s), acceleration ``a`` (m/s^2); a triangle when the move is too short to reach ``v``."""
    v = min(v, float(np.sqrt(a * length)))
    t_acc = v / a
    t_total = length / v + t_acc
    if tau <= 0:
        return 0.0, 0.0
    if tau >= t_total:
        return length, 0.0
    if tau < t_acc:
        return 0.5 * a * tau * tau, a * tau
    if tau > t_total - t_acc:
        r = t_total - tau
        return length - 0.5 * a * r * r, a * r
    return 0.5 * a * t_acc * t_acc + v * (tau - t_acc), v


def _trapezoid_time(length: float, v: float, a: float) -> float:
    v = min(v, float(np.sqrt(a * length)))
    return length / v + v / a


def _length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


class Mission:
    """Reference generator for a scenario's mission; a pure function of sim time."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.start = np.array(scenario.start.pos, dtype=float)
        self.yaw = float(np.deg2rad(scenario.start.yaw_deg))
        w = scenario.world
        self.surface_x = w.wall.x_m if w.wall else (w.pipe_wall.x_m if w.pipe_wall else None)
        m = scenario.mission
        self.dock: DockMission | None = None
        self.path_yz: np.ndarray | None = None  # the in-contact path on the surface (world y, z)
        self.speed = 0.0
        self.force: float | None = None
        self.dwell_s = 0.0
        if m.dock is not None:
            self.dock = m.dock
        elif m.scan is not None:
            c = m.scan
            self.dock, self.speed, self.force, self.dwell_s = c.dock, c.speed_m_s, c.force_n, c.dwell_s
            zs = np.arange(
                c.z_m[0],
                c.z_m[1] - 1e-9 * np.sign(c.z_m[1] - c.z_m[0]),
                np.copysign(c.line_spacing_m, c.z_m[1] - c.z_m[0]),
            )
            zs = np.append(zs, c.z_m[1]) if not np.isclose(zs[-1], c.z_m[1]) else zs
            pts = []
            for k, z in enumerate(zs):
                a, b = (c.y_m[0], c.y_m[1]) if k % 2 == 0 else (c.y_m[1], c.y_m[0])
                pts += [(a, z), (b, z)]
            self.path_yz = np.array(pts)
        elif m.write is not None:
            wr = m.write
            self.dock, self.speed, self.force, self.dwell_s = wr.dock, wr.speed_m_s, wr.force_n, wr.dwell_s
            strokes = text_strokes(wr.text, wr.height_m, wr.font)
            # Text runs towards world -y (left to right as seen from the vehicle facing the wall).
            yz = [np.column_stack((wr.origin[0] - s[:, 0], wr.origin[1] + s[:, 1])) for s in strokes]
            self.path_yz = np.vstack(yz)
        elif m.slide is not None:
            sl = m.slide
            self.dock, self.speed, self.force, self.dwell_s = sl.dock, sl.speed_m_s, sl.force_n, sl.dwell_s
            self.path_yz = np.array(sl.waypoints, dtype=float)
        # The path is where the pen draws; the CoG reference runs the pen's offset above it. Pressing with
        # F_x tilts the vehicle nose-down by alpha = atan(F_x / m g), which lowers the pen (0.31 m ahead
        # of the CoG) further: about 2.4 cm at 0.5 N.
        mass = scenario.vehicle.mass_kg or VehicleParams().mass_kg
        alpha = math.atan((self.force or 0.0) / (mass * 9.81))
        pen_dz = -CONTACT_OFFSET_M * math.sin(alpha) + PEN_OFFSET_Z_M * math.cos(alpha)
        self.cog_path = None if self.path_yz is None else self.path_yz - np.array([0.0, pen_dz])
        self._pieces = [] if self.cog_path is None else _corner_pieces(self.cog_path)
        self._piece_s = [_trapezoid_time(_length(p), self.speed, PATH_ACCEL_M_S2) for p in self._pieces]
        if self.dock is not None and self.surface_x is None:
            raise ValueError("a contact mission needs world.wall or world.pipe_wall")
        # dock.via: waypoints flown before the hover and the approach, which then start from the last one
        self.approach_from = self.start.copy()
        self.via_pts: np.ndarray | None = None
        self.via_s = 0.0
        if self.dock is not None and self.dock.via:
            self.via_pts = np.vstack([self.start, np.array(self.dock.via, dtype=float)])
            self.via_s = _length(self.via_pts) / self.dock.via_speed_m_s
            self.approach_from = self.via_pts[-1].copy()
        if self.dock is not None:
            d = self.dock
            self.target_x = self.surface_x - CONTACT_OFFSET_M + d.push_past_m  # type: ignore[operator]
            self.approach_s = max(0.0, self.target_x - self.approach_from[0]) / d.approach_speed_m_s
            self.path_t0 = self.via_s + d.settle_s + self.approach_s + self.dwell_s
        self.waypoints = (
            None if m.waypoints is None else np.vstack([self.start, np.array(m.waypoints.waypoints)])
        )

    def reference(self, t_s: float) -> MissionRef:
        """The reference at sim time ``t_s`` (s)."""
        m = self.sc.mission
        if m.hover is not None:
            pos = np.array(m.hover.pos, dtype=float) if m.hover.pos is not None else self.start
            return MissionRef(pos.copy(), np.zeros(3), self.yaw, None)
        if self.waypoints is not None:
            assert m.waypoints is not None
            p, tangent = _polyline(self.waypoints, t_s * m.waypoints.speed_m_s)
            return MissionRef(p, tangent * m.waypoints.speed_m_s, self.yaw, None)
        assert self.dock is not None
        d = self.dock
        a0 = self.approach_from
        pos = a0.copy()
        vel = np.zeros(3)
        first = self.cog_path[0] if self.cog_path is not None else a0[1:]
        tau = t_s - self.via_s - d.settle_s
        if self.via_pts is not None and t_s < self.via_s:
            pos, tangent = _polyline(self.via_pts, t_s * d.via_speed_m_s)
            vel = tangent * d.via_speed_m_s
        elif tau > 0 and tau < self.approach_s:
            frac = tau / self.approach_s
            pos[0] = a0[0] + tau * d.approach_speed_m_s
            pos[1:] = a0[1:] + frac * (first - a0[1:])
            vel[0] = d.approach_speed_m_s
            vel[1:] = (first - a0[1:]) / self.approach_s
        elif tau >= self.approach_s:
            pos[0] = self.target_x
            pos[1:] = first
            if self.cog_path is not None and t_s > self.path_t0:
                yz, v = self._on_path(t_s - self.path_t0)
                pos[1:] = yz
                vel[1:] = v

        force = self.force
        for t_from, f in d.force_schedule:
            if t_s >= t_from:
                force = f
        return MissionRef(pos, vel, self.yaw, force)

    def path_world(self) -> np.ndarray | None:
        """The in-contact reference path on the surface (K x 3, world, m), or None."""
        if self.path_yz is None or self.surface_x is None:
            return None
        return np.column_stack((np.full(len(self.path_yz), self.surface_x), self.path_yz))

    def _on_path(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """CoG (y, z) and velocity ``tau`` s into the path: rest-to-rest between corners."""
        for piece, dur in zip(self._pieces, self._piece_s, strict=True):
            if tau <= dur:
                s, speed = _trapezoid(_length(piece), self.speed, PATH_ACCEL_M_S2, tau)
                p, tangent = _polyline(piece, s)
                return p, tangent * speed
            tau -= dur
        return self._pieces[-1][-1].copy(), np.zeros(2)

    def path_end_s(self) -> float | None:
        """Sim time (s) at which the path is finished, or None without a path."""
        if self.path_yz is None:
            return None
        return self.path_t0 + float(sum(self._piece_s))

    def end_s(self) -> float | None:
        """Sim time (s) at which the reference stops moving: the last waypoint reached, the dock's CoG
        reference at the surface, or the in-contact path finished; None for a hover."""
        if self.waypoints is not None:
            assert self.sc.mission.waypoints is not None
            return _length(self.waypoints) / self.sc.mission.waypoints.speed_m_s
        if self.path_yz is not None:
            return self.path_end_s()
        if self.dock is not None:
            return self.via_s + self.dock.settle_s + self.approach_s
        return None

    def final_position(self) -> np.ndarray:
        """The reference position at the end of the run."""
        return self.reference(self.sc.duration_s).pos
