"""Discrete-time piecewise affine (PWA) form (6)-(7) of the hybrid automata, by exact ZOH.

x(k+1) = A_i x(k) + B_i u(k) + f_i,  y(k) = C_i x(k) + D_i u(k),  mode i active where
H_i x + J_i u <= K_i (closure) and H~_i x + J~_i u < K~_i (strict part of (7)).

Longitudinal guards: FF: x < 0 (closure x <= 0). PI: x = 0 and |xdot| <= dx_min (Table I, G(FF,PI)),
written as four inequalities. Entering PI applies the docking reset x+ = R_DOCK x- (plastic impact:
xdot := 0, with the matching pitch-rate jump); after it the PI flow (x' = xdot, xdot' = 0, no input) keeps
x = 0 and xdot = 0 exactly. The resets are part of the PWA model here (``PWASystem.resets``): the PWA
form (6) itself has none, and without the docking reset a docking plan must arrive with xdot = 0
exactly, which the attitude lag makes infeasible from almost every state within N = 10 samples.
Lateral and altitude modes are selected by the auxiliary boolean of the longitudinal guard, not by their
own state: their H, J, K are empty and their resets the identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.cache import cached_arrays, digest
from controllers.hybrid.automaton import Edge, FlowMap, Mode, flow_map, reset_matrix
from controllers.model import VehicleModel


@dataclass(frozen=True)
class PWAMode:
    """Matrices of one PWA mode i (eqs. (6), (7)); SI units, state/input of the subsystem."""

    A: np.ndarray
    B: np.ndarray
    f: np.ndarray
    C: np.ndarray
    D: np.ndarray
    H: np.ndarray
    J: np.ndarray
    K: np.ndarray
    H_strict: np.ndarray
    J_strict: np.ndarray
    K_strict: np.ndarray

    def step(self, x: np.ndarray, u: float) -> np.ndarray:
        """One sample of (6)."""
        return self.A @ x + self.B[:, 0] * u + self.f

    def output(self, x: np.ndarray, u: float) -> np.ndarray:
        """Output y = C x + D u."""
        return self.C @ x + self.D[:, 0] * u

    def in_guard(self, x: np.ndarray, u: float, tol: float = 1e-9) -> bool:
        """True when (x, u) satisfies the closed guard H x + J u <= K (within tol)."""
        return bool(np.all(self.H @ x + self.J[:, 0] * u <= self.K + tol))


@dataclass(frozen=True)
class PWASystem:
    """PWA model of one subsystem ('lon', 'lat', 'alt') with modes FF and PI, sampled at Ts (s)."""

    subsystem: str
    Ts: float
    modes: dict[Mode, PWAMode]
    resets: dict[Edge, np.ndarray]

    @property
    def n(self) -> int:
        """State dimension."""
        return self.modes[Mode.FF].A.shape[0]

    @property
    def ny(self) -> int:
        """Output dimension."""
        return self.modes[Mode.FF].C.shape[0]

    def step(
        self, mode: Mode | str, x: np.ndarray, u: float, prev_mode: Mode | str | None = None
    ) -> np.ndarray:
        """One sample of (6) in ``mode``; if prev_mode is FF and mode PI the docking reset applies first."""
        mode = Mode(mode)
        if prev_mode is not None and Mode(prev_mode) is Mode.FF and mode is Mode.PI:
            x = self.resets[Edge.DOCK] @ x
        return self.modes[mode].step(x, u)


def zoh(fm: FlowMap, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of xdot = A x + B u + f via expm of the augmented matrix
    (kept in the cache by its input, controllers.cache: a controller start then needs no scipy)."""
    n = fm.A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = fm.A_closed
    M[:n, n] = fm.B[:, 0]
    M[:n, n + 1] = fm.f

    def compute() -> dict[str, np.ndarray]:
        import scipy.linalg

        return {"E": scipy.linalg.expm(M * Ts)}

    E = cached_arrays("zoh", digest([M * Ts], __file__), compute)["E"]
    return E[:n, :n], E[:n, n : n + 1], E[:n, n + 1]


def _guards(subsystem: str, mode: Mode, n: int, dx_min: float) -> tuple[np.ndarray, ...]:
    empty = (np.zeros((0, n)), np.zeros((0, 1)), np.zeros(0))
    if subsystem != "lon":
        return empty + empty
    if mode is Mode.FF:
        H = np.array([[1.0, 0.0, 0.0, 0.0]])
        return (H, np.zeros((1, 1)), np.zeros(1), H.copy(), np.zeros((1, 1)), np.zeros(1))
    H = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -1.0, 0, 0]])
    return (H, np.zeros((4, 1)), np.array([0.0, 0.0, dx_min, dx_min])) + empty


def pwa_system(subsystem: str, model: VehicleModel, Ts: float | None = None) -> PWASystem:
    """Build the PWA system of ``subsystem`` from the flow maps (3)-(5) by exact ZOH at Ts (default model.Ts)."""
    Ts = model.Ts if Ts is None else Ts
    modes: dict[Mode, PWAMode] = {}
    for mode in (Mode.FF, Mode.PI):
        fm = flow_map(subsystem, mode, model)
        A, B, f = zoh(fm, Ts)
        H, J, K, Hs, Js, Ks = _guards(subsystem, mode, A.shape[0], model.dx_min)
        modes[mode] = PWAMode(A, B, f, fm.C.copy(), fm.D.copy(), H, J, K, Hs, Js, Ks)
    n = modes[Mode.FF].A.shape[0]
    resets = {e: (reset_matrix(e, model) if subsystem == "lon" else np.eye(n)) for e in Edge}
    return PWASystem(subsystem, Ts, modes, resets)
