"""The three hybrid automata of the paper (Sec. II-B): flow maps (3)-(5), guard map (Table I), reset map.

Frame: the paper's = NED/FRD. x is the pad-to-surface coordinate (<= 0, 0 in contact), x towards the
surface; theta positive nose-up, so a forward push is theta < 0 and the thrust's x-component is
F_x = -T sin(theta) ~= -m g theta (> 0 when pushing). The wall reaction is F_E = -F_x = m g theta.

Longitudinal PI contact moment, derived. The wall pushes on the front pad with F_E (along x, < 0 while
pushing), at a point l_E = l_a sin(beta - theta) below the CoG (z down, FRD). The pitch moment of a force
(F_E, 0, 0) applied at r = (r_x, 0, l_E) is M_y = l_E F_E (r x F, y-component = r_z F_x - r_x F_z). The
paper adds it through G = [0, 0, 0, l_E]^T F_E; with F_E = m g theta it is linear in the state:

    thetaddot = -b theta - bd thetadot + c theta_r + (l_E / I) m g theta

i.e. the theta column of the thetaddot row becomes -b + l_E m g / I. The term is destabilising (it pushes
the nose further down when theta < 0): that is the tip-over effect rule (12) guards against. I is
``VehicleModel.pitch_inertia`` (1 by default, which is the paper's G literally).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, StrEnum

import numpy as np

from controllers.model import VehicleModel

SUBSYSTEMS = ("lon", "lat", "alt")


class Mode(StrEnum):
    """Operating modes Q = {FF, PI}: free flight and physical interaction."""

    FF = "FF"
    PI = "PI"


class Edge(Enum):
    """Set of edges E of the automaton (Fig. 2)."""

    REBOUND = (Mode.FF, Mode.FF)
    DOCK = (Mode.FF, Mode.PI)
    UNDOCK = (Mode.PI, Mode.FF)


@dataclass(frozen=True)
class FlowMap:
    """Continuous flow xdot = A x + B u + G F_E + f of one mode, with F_E = FE @ x (SI units).

    ``A`` is the paper's A_i; :attr:`A_closed` substitutes F_E and is what the PWA discretises.
    ``C``, ``D`` give the output y = C x + D u (lon: y = [x, xdot, theta, thetadot, F_x]).
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    FE: np.ndarray
    f: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def A_closed(self) -> np.ndarray:
        """A + G FE: the state matrix once the environment force is written as a function of the state."""
        return self.A + self.G @ self.FE

    def __call__(self, x: np.ndarray, u: float) -> np.ndarray:
        """Evaluate the vector field at state x and input u."""
        return self.A_closed @ x + self.B[:, 0] * u + self.f


def _attitude_rows(b: float, bd: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([[0.0, 1.0], [-b, -bd]]), np.array([0.0, c])


def flow_map(subsystem: str, mode: Mode | str, model: VehicleModel) -> FlowMap:
    """Flow map of ``subsystem`` ('lon', 'lat', 'alt') in ``mode`` (FF/PI), eqs. (3)-(5)."""
    mode = Mode(mode)
    g, m = model.g, model.m
    if subsystem == "lon":
        b, bd, c = model.attitude("pitch")
        lam = model.lambda_lon_ff if mode is Mode.FF else 0.0
        A = np.zeros((4, 4))
        A[0, 1] = 1.0
        if mode is Mode.FF:
            A[1, 1] = -lam
            A[1, 2] = -g  # xddot = -lambda xdot - g theta (forward push is theta < 0)
        # PI: row 2 zero, the surface constrains the forward motion
        A[2:, 2:], brow = _attitude_rows(b, bd, c)
        B = np.zeros((4, 1))
        B[2:, 0] = brow
        G = np.zeros((4, 1))
        FE = np.zeros((1, 4))
        if mode is Mode.PI:
            G[3, 0] = model.l_E / model.pitch_inertia
            FE[0, 2] = m * g  # F_E = -F_x = m g theta
        C = np.vstack([np.eye(4), [[0.0, 0.0, -m * g, 0.0]]])  # F_x ~= -m g theta
        D = np.zeros((5, 1))
        return FlowMap(A, B, G, FE, np.zeros(4), C, D)
    if subsystem == "lat":
        b, bd, c = model.attitude("roll")
        lam = model.lambda_lat_ff if mode is Mode.FF else model.lambda_lat_pi
        A = np.zeros((4, 4))
        A[0, 1] = 1.0
        A[1, 1] = -lam
        A[1, 2] = g  # yddot = -lambda ydot + g phi (roll right -> +y, FRD)
        A[2:, 2:], brow = _attitude_rows(b, bd, c)
        B = np.zeros((4, 1))
        B[2:, 0] = brow
        return FlowMap(A, B, np.zeros((4, 1)), np.zeros((1, 4)), np.zeros(4), np.eye(4), np.zeros((4, 1)))
    if subsystem == "alt":
        lam = model.lambda_alt_ff if mode is Mode.FF else model.lambda_alt_pi
        A = np.array([[0.0, 1.0], [0.0, -lam]])
        B = np.array([[0.0], [-1.0 / m]])  # more thrust -> accelerates up = -z (NED)
        return FlowMap(A, B, np.zeros((2, 1)), np.zeros((1, 2)), np.zeros(2), np.eye(2), np.zeros((2, 1)))
    raise ValueError(f"unknown subsystem {subsystem!r}; expected one of {SUBSYSTEMS}")


def _dead(v: float, dx_min: float) -> float:
    """Velocity with the |v| < dx_min band read as zero (Delta x^min -> 0+ of Table I)."""
    return 0.0 if abs(v) < dx_min else v


def guard_map(mode: Mode | str, s: bool, xdot: float, xdot_prev: float, dx_min: float) -> Edge | None:
    """Table I: which edge leaving ``mode`` is enabled, or None to stay.

    s is the tactile flag; xdot = xdot^+ (this sample) and xdot_prev = xdot^- (previous sample), m/s.
    G(FF,FF) rebound:  xdot+ xdot- < 0 and |xdot+| >= dx_min (s either);
    G(FF,PI) docking:  xdot+ xdot- <= 0 and |xdot+| <= dx_min and s = 1 (=> x = 0);
    G(PI,FF) undocking: |xdot+| >= dx_min and s = 0 (=> x < 0).
    The product test is evaluated with the deadband |v| < dx_min read as zero, which is what
    "Delta x^min -> 0+" means for sampled, noisy velocities (a vehicle resting on the wall passes).
    Non-finite velocities enable no edge.
    """
    mode = Mode(mode)
    if not (np.isfinite(xdot) and np.isfinite(xdot_prev)):
        return None
    vp, vm = _dead(xdot, dx_min), _dead(xdot_prev, dx_min)
    if mode is Mode.FF:
        if vp * vm < 0.0 and abs(xdot) >= dx_min:
            return Edge.REBOUND
        if s and vp * vm <= 0.0 and abs(xdot) <= dx_min:
            return Edge.DOCK
        return None
    if (not s) and abs(xdot) >= dx_min:
        return Edge.UNDOCK
    return None


def next_mode(mode: Mode | str, s: bool, xdot: float, xdot_prev: float, dx_min: float) -> Mode:
    """Mode after applying :func:`guard_map` (rebound keeps FF)."""
    edge = guard_map(mode, s, xdot, xdot_prev, dx_min)
    return Mode(mode) if edge is None else edge.value[1]


def aux_mode(lon_mode: Mode | str) -> Mode:
    """Lateral/altitude mode: the auxiliary boolean that follows the longitudinal guard (Sec. II-B)."""
    return Mode(lon_mode)


def reset_matrix(edge: Edge, model: VehicleModel) -> np.ndarray:
    """Linear reset R_edge of the longitudinal state, x+ = R x- (see :func:`reset_map`)."""
    R = np.eye(4)
    if edge is Edge.UNDOCK:
        return R
    e = model.restitution if edge is Edge.REBOUND else 0.0
    # xdot+ = -e xdot-;  impulse P = m (xdot+ - xdot-) = -m (1 + e) xdot-;  thetadot+ = thetadot- + l_E P / I
    R[1, 1] = -e
    R[3, 1] = -model.l_E * model.m * (1.0 + e) / model.pitch_inertia
    if edge is Edge.DOCK:
        R[0, 0] = 0.0
    return R


def reset_map(edge: Edge, x_lon: np.ndarray, model: VehicleModel) -> np.ndarray:
    """Reset of the longitudinal state [x, xdot, theta, thetadot] across ``edge`` (Sec. II-B, ref. [6]).

    The impact impulse on the vehicle along x is P = m (xdot+ - xdot-); its moment about the CoG is
    l_E P (same lever arm and sign convention as G_lon^PI), so thetadot+ = thetadot- + l_E P / I.
    REBOUND: xdot+ = -e xdot- (e = restitution); DOCK: plastic impact, x+ = 0, xdot+ = 0;
    UNDOCK: identity (detachment is smooth). Lateral/altitude states are not reset.
    """
    return reset_matrix(edge, model) @ np.asarray(x_lon, dtype=float)
