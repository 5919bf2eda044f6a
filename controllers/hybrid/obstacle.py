"""Obstacle avoidance, paper Sec. III-D, eq. (14): the coupled 3D hybrid MPC with [x, y, z] in P_s.

Coupled automaton (sigma). The three automata share one mode (the lateral/altitude modes follow the
longitudinal guard through the auxiliary boolean), so coupling them is the block-diagonal PWA system

    s = [x, xdot, theta, thetadot, y, ydot, phi, phidot, z, zdot],  u = [theta_r, phi_r, T_r],
    s(k+1) = A_i s(k) + B_i u(k) + f_i,  A_i = blkdiag(A_i^lon, A_i^lat, A_i^alt), i in {FF, PI}

(:func:`coupled_pwa`). x is the paper's pad-to-surface coordinate (<= 0), y, z are NED (m). This law
is used in free flight only (docking stays the decoupled law's job), so its MPC predicts FF^N.

Objective: the sum of the three decoupled objectives (13) with their FF weights, tracking the 3D
reference (lon/lat/alt references of ``controllers.hybrid.mpc``), terminal cost blkdiag(P_lon, P_lat,
P_alt) and terminal set T_lon x T_lat x T_alt (invariant for the block-diagonal system since each factor
is invariant for its block). Constraints (8)-(10), the FF guard x <= 0, and the safe set
P_s = P_w minus the guard boxes P_o (obstacle grown by its guard margin; CoG coordinates).

The complement of a box is non-convex. Exactly as a hybrid (MLD) formulation would, position p_k lies in
at least one of the box's 6 outer half-spaces at every predicted step k = 1..N (a disjunction with one
binary per face and step). It is solved here by enumeration, like the mode sequences: a *face sequence*
assigns one face to every step; the QP of a face sequence is convex; the minimum full cost wins.
Sound pruning keeps the enumeration small:

* a box is skipped when some face holds for the whole horizon for every admissible input (the vehicle
  is outside that face by more than the reach r_k = k Ts max(|v_0|, v_max), v_max the bound (8)-(10));
* a face is a candidate at step k only if its half-space is within reach r_k;
* face sequences are a^k b^(N-k) (one switch, a and b adjacent faces: going round one edge of the box
  within 0.2 s) or constant a^N. Opposite faces are never both within reach (guard half sizes exceed
  N Ts v_max = 0.3 m). The one-switch restriction is an inner approximation of the full 6^N disjunction;
  ``tests/test_obstacle.py`` compares it with the full 2^N enumeration over two faces.

Terminal steady state: each face sequence projects the governed terminal target out of the guard across
its last face, so the terminal set is built around an admissible (safe) steady state.

Inside a guard (model mismatch, noise): the faces nearest to the current position get a relaxed
right-hand side that must shrink by ``exit_speed`` Ts per step (the "limited penetration" of Sec. III-D),
so the plan leaves the guard instead of being infeasible. No feasible face sequence (or non-finite
data): the fallback is hover-brake, the decoupled FF LQR laws with the position errors set to zero
(tilt against the velocity, zero vertical velocity at the current altitude), saturated; never an
exception.

Prediction length: N Ts = 0.2 s. At 0.3 m/s that is 6 cm; the MPC only sees a face that close, so the
braking distance beyond what the horizon can stop must be absorbed by the guard margin (the paper's
"last resort" mechanism). :func:`braking_penetration` measures it on the nominal model.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import daqp
import numpy as np
from scipy.linalg import block_diag

from controllers.base import ControlInput, Controller, ControlOutput
from controllers.hybrid.automaton import Mode
from controllers.hybrid.mpc import (
    HybridSpecs,
    MPCConfig,
    MPCReference,
    alt_reference,
    build_specs,
    lat_reference,
    lon_reference,
)
from controllers.hybrid.pwa import PWASystem, pwa_system
from controllers.model import VehicleModel
from hil.links.contract import ControllerConfig

NX = 10  # coupled state dimension
NU = 3  # coupled input dimension: theta_r (rad), phi_r (rad), T_r (N, thrust deviation)
POS = (0, 4, 8)  # indices of x, y, z in the coupled state
VEL = (1, 5, 9)  # indices of xdot, ydot, zdot
SLICES = {"lon": slice(0, 4), "lat": slice(4, 8), "alt": slice(8, 10)}
_INF = 1e30


@dataclass(frozen=True)
class GuardBox:
    """A guard polyhedron P_o: an axis-aligned box, centre and half sizes in m, in the controller's
    coordinates (x = the paper's pad-to-surface coordinate of the CoG, y and z NED)."""

    center: np.ndarray
    half_size: np.ndarray

    @classmethod
    def from_ned(
        cls,
        center_ned: Sequence[float],
        half_size: Sequence[float],
        surface_x: float | None = None,
        contact_offset: float = 0.0,
    ) -> GuardBox:
        """From a NED CoG box; with a surface at NED x = surface_x, x becomes x_ned + offset - surface_x
        (the same map the node applies to the estimate and the reference)."""
        c = np.array(center_ned, dtype=float).reshape(3)
        if surface_x is not None:
            c[0] = c[0] + contact_offset - surface_x
        return cls(c, np.array(half_size, dtype=float).reshape(3))

    def face_violation(self, p: np.ndarray) -> np.ndarray:
        """For the 6 faces (axis a, side sigma) in the order (x-, x+, y-, y+, z-, z+): how far (m) p must
        move to enter the outer half-space sigma (p_a - c_a) >= h_a; <= 0 when it is already there."""
        d = np.asarray(p, dtype=float).reshape(3) - self.center
        return np.array([self.half_size[a] - s * d[a] for a in range(3) for s in (-1.0, 1.0)])

    def distance(self, p: np.ndarray) -> float:
        """Euclidean distance (m) from p to the box, 0 inside."""
        d = np.abs(np.asarray(p, dtype=float).reshape(3) - self.center) - self.half_size
        return float(np.linalg.norm(np.maximum(d, 0.0)))

    def contains(self, p: np.ndarray, tol: float = 0.0) -> bool:
        """True when p is inside the box shrunk by tol (m)."""
        return bool(
            np.all(np.abs(np.asarray(p, dtype=float).reshape(3) - self.center) < self.half_size - tol)
        )


FACES = tuple((a, s) for a in range(3) for s in (-1.0, 1.0))  # face index f -> (axis, side)


def _adjacent(f: int, g: int) -> bool:
    """Faces of different axes share an edge; opposite faces (same axis) do not."""
    return FACES[f][0] != FACES[g][0]


@dataclass(frozen=True)
class CoupledPWA:
    """PWA form (6) of the coupled 3D automaton: per mode A (10x10), B (10x3), f (10)."""

    A: dict[Mode, np.ndarray]
    B: dict[Mode, np.ndarray]
    f: dict[Mode, np.ndarray]
    parts: dict[str, PWASystem]

    def step(self, mode: Mode | str, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One sample of the coupled system (no reset; free flight or persistent contact)."""
        m = Mode(mode)
        return self.A[m] @ s + self.B[m] @ u + self.f[m]


def coupled_pwa(model: VehicleModel) -> CoupledPWA:
    """Couple the lon, lat and alt PWA systems (same mode in all three) into one 10-state system."""
    parts = {name: pwa_system(name, model) for name in SLICES}
    A: dict[Mode, np.ndarray] = {}
    B: dict[Mode, np.ndarray] = {}
    f: dict[Mode, np.ndarray] = {}
    for m in (Mode.FF, Mode.PI):
        A[m] = np.zeros((NX, NX))
        B[m] = np.zeros((NX, NU))
        f[m] = np.zeros(NX)
        for j, (name, sl) in enumerate(SLICES.items()):
            pm = parts[name].modes[m]
            A[m][sl, sl] = pm.A
            B[m][sl, j] = pm.B[:, 0]
            f[m][sl] = pm.f
    return CoupledPWA(A, B, f, parts)


@dataclass
class CoupledSolution:
    """Result of one coupled MPC step: u0 = [theta_r, phi_r, T_r] (rad, rad, N), prediction X (N+1, 10)."""

    u0: np.ndarray
    feasible: bool
    cost: float
    faces: tuple[tuple[int, ...], ...]  # per active box, the face index at steps 1..N
    U: np.ndarray
    X: np.ndarray
    solve_time: float
    n_qp: int
    n_boxes: int
    reason: str = ""
    brake_relaxed: bool = False  # the braking constraint had to be dropped (plain (14) solved)


class CoupledMPC:
    """The obstacle-avoiding hybrid MPC (14) on the coupled automaton, predicting free flight FF^N.

    ``guards``: the P_o boxes (controller coordinates); ``workspace``: P_w as a box (lo, hi) on
    [x, y, z] (m) intersected with the FF guard x <= 0; ``exit_speed``: m/s at which a plan starting
    inside a guard must leave it; ``max_qp``: cap on the face sequences enumerated per step.
    ``brake_constraint``: also require at step N that the closing speed on the last face is at most
    gap / tau_a, tau_a = lag + v_max / (2 a_max,a) (s), so the state the horizon ends in can still
    stop outside the guard (not in the paper's (14); without it the 0.2 s horizon plans into states
    that cannot brake in time, see :func:`braking_penetration`). ``brake_lag`` / ``brake_lag_alt``:
    attitude / thrust lag in s. ``switch_steps``: the k of the one-switch sequences a^k b^(N-k)
    (default 1..N-1, every step; fewer = face assignments fixed over blocks of the horizon).
    """

    def __init__(
        self,
        specs: HybridSpecs,
        guards: Sequence[GuardBox],
        workspace: tuple[Sequence[float], Sequence[float]] | None = None,
        exit_speed: float = 0.2,
        max_qp: int = 96,
        brake_constraint: bool = True,
        brake_lag: float = 0.15,
        brake_lag_alt: float = 0.05,
        switch_steps: Sequence[int] | None = None,
    ) -> None:
        self.specs = specs
        self.model = specs.model
        self.cfg = specs.config
        self.guards = list(guards)
        self.exit_speed = float(exit_speed)
        self.max_qp = int(max_qp)
        self.switch_steps = tuple(range(1, specs.lon.N) if switch_steps is None else switch_steps)
        N = specs.lon.N
        if specs.lat.N != N or specs.alt.N != N:
            raise ValueError("lon, lat and alt horizons differ")
        self.N = N
        self.Ts = self.model.Ts
        self.pwa = coupled_pwa(self.model)
        A, B, f = self.pwa.A[Mode.FF], self.pwa.B[Mode.FF], self.pwa.f[Mode.FF]
        n, nu = NX, NU
        # prediction X = Sx s0 + Su U + sc, X stacked k = 0..N, U = [u_0; ...; u_{N-1}] (3 each)
        Sx = np.zeros(((N + 1) * n, n))
        Su = np.zeros(((N + 1) * n, N * nu))
        sc = np.zeros((N + 1) * n)
        Sx[:n] = np.eye(n)
        for k in range(N):
            r0, r1 = k * n, (k + 1) * n
            Sx[r1 : r1 + n] = A @ Sx[r0:r1]
            Su[r1 : r1 + n] = A @ Su[r0:r1]
            Su[r1 : r1 + n, k * nu : (k + 1) * nu] += B
            sc[r1 : r1 + n] = A @ sc[r0:r1] + f
        self.Sx, self.Su, self.sc = Sx, Su, sc
        # cost: the three FF objectives, stage k = 0..N-1 and terminal e_N' P e_N
        ff = {name: getattr(specs, name).modes[Mode.FF] for name in SLICES}
        Q = block_diag(ff["lon"].Qy[:4, :4], ff["lat"].Qy, ff["alt"].Qy)
        P = block_diag(ff["lon"].terminal.P, ff["lat"].terminal.P, ff["alt"].terminal.P)
        self.Rdiag = np.tile([ff["lon"].R, ff["lat"].R, ff["alt"].R], N)
        W = block_diag(*([Q] * N + [P]))
        self.W = W
        self.Hqp = 2.0 * (Su.T @ W @ Su + np.diag(self.Rdiag))
        self.Hqp = 0.5 * (self.Hqp + self.Hqp.T)
        self.SutW2 = 2.0 * Su.T @ W
        self.u_max = np.tile([specs.lon.u_max, specs.lat.u_max, specs.alt.u_max], N)
        # base state constraints (8)-(10), rate bounds, FF guard x <= 0, workspace, at k = 1..N-1
        rows: list[np.ndarray] = []
        rhs: list[float] = []
        lon_ff = specs.lon.pwa.modes[Mode.FF]
        blocks = [
            ("lon", ff["lon"].Hx, ff["lon"].hx),
            ("lon", lon_ff.H, lon_ff.K),
            ("lat", ff["lat"].Hx, ff["lat"].hx),
            ("alt", ff["alt"].Hx, ff["alt"].hx),
        ]
        ws_rows: list[tuple[int, float, float]] = []  # (axis, sign, bound): sign * p_axis <= bound
        if workspace is not None:
            lo, hi = np.asarray(workspace[0], dtype=float), np.asarray(workspace[1], dtype=float)
            for a in range(3):
                if math.isfinite(hi[a]):
                    ws_rows.append((a, 1.0, float(hi[a])))
                if math.isfinite(lo[a]):
                    ws_rows.append((a, -1.0, float(-lo[a])))
        for k in range(1, N):
            for name, Hs, hs in blocks:
                sl = SLICES[name]
                for i in range(Hs.shape[0]):
                    row = np.zeros((N + 1) * n)
                    row[k * n + sl.start : k * n + sl.stop] = Hs[i]
                    rows.append(row)
                    rhs.append(float(hs[i]))
        for k in range(1, N + 1):
            for a, sgn, bound in ws_rows:
                row = np.zeros((N + 1) * n)
                row[k * n + POS[a]] = sgn
                rows.append(row)
                rhs.append(bound)
        Hb = np.array(rows)
        self.A_base = Hb @ Su
        self.Gx_base = Hb @ Sx
        self.g0_base = np.array(rhs) - Hb @ sc
        # terminal set T_lon x T_lat x T_alt on x_N: H_e x_N <= h + (H_e S - H_p) p per subsystem
        t_rows, t_h, t_P = [], [], []
        for j, name in enumerate(SLICES):
            sl = SLICES[name]
            ms = ff[name]
            t = ms.terminal
            blk = np.zeros((t.H_e.shape[0], (N + 1) * n))
            blk[:, N * n + sl.start : N * n + sl.stop] = t.H_e
            t_rows.append(blk)
            t_h.append(t.h)
            Pk = np.zeros((t.H_e.shape[0], 3))
            Pk[:, j] = t.H_e @ ms.S[:, 0] - t.H_p[:, 0]
            t_P.append(Pk)
        Ht = np.vstack(t_rows)
        self.A_term = Ht @ Su
        self.Gx_term = Ht @ Sx
        self.g0_term = np.concatenate(t_h) - Ht @ sc
        self.P_term = np.vstack(t_P)
        # position rows of the prediction, for the face constraints: pos_a(k) = Sp[k, a] (s0, U)
        self.Su_pos = np.array([[Su[k * n + POS[a]] for a in range(3)] for k in range(N + 1)])
        self.Sx_pos = np.array([[Sx[k * n + POS[a]] for a in range(3)] for k in range(N + 1)])
        self.sc_pos = np.array([[sc[k * n + POS[a]] for a in range(3)] for k in range(N + 1)])
        self.Su_vel = np.array([[Su[k * n + VEL[a]] for a in range(3)] for k in range(N + 1)])
        self.Sx_vel = np.array([[Sx[k * n + VEL[a]] for a in range(3)] for k in range(N + 1)])
        self.sc_vel = np.array([[sc[k * n + VEL[a]] for a in range(3)] for k in range(N + 1)])
        self._face_axis = np.array([a for a, _ in FACES])
        self._face_sign = np.array([sg for _, sg in FACES])
        self._pos_spread = np.abs(self.Su_pos) @ self.u_max  # (N+1, 3): input-bound reach half widths
        # braking time constants per axis (s): lag + v_max / (2 a_max), a_max from the input bounds
        g = self.model.g
        a_max = np.array(
            [g * math.tan(specs.lon.u_max), g * math.tan(specs.lat.u_max), specs.alt.u_max / self.model.m]
        )
        lag = np.array([brake_lag, brake_lag, brake_lag_alt])
        self.tau_brake = lag + self.cfg.v_max / (2.0 * a_max)
        self.brake_constraint = bool(brake_constraint)
        self.x_ff_margin = self.cfg.x_ff_margin
        # hover-brake gains: the FF LQR laws of the terminal sets
        self.K_brake = {name: ff[name].terminal.K[0] for name in SLICES}
        self.n_fallback = 0
        self.n_nonfinite = 0

    # ------------------------------------------------------------------ references

    def references(self, s0: np.ndarray, ref: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Stacked state reference Xr ((N+1)*10: k < N stage references, k = N the terminal x_term),
        input reference Ur (3N), governed terminal parameter p = [x, y, z] target (m) and the three
        subsystem references combined, from the decoupled laws' FF references."""
        N, m, cfg = self.N, self.model, self.cfg
        r_lon: MPCReference = lon_reference(m, cfg, ref, s0[SLICES["lon"]], N)
        r_lat: MPCReference = lat_reference(m, cfg, ref, s0[SLICES["lat"]], N)
        r_alt: MPCReference = alt_reference(m, cfg, ref, s0[SLICES["alt"]], N)
        Xr = np.zeros((N + 1, NX))
        Xr[:N, SLICES["lon"]] = r_lon.y_ref[0, :, :4]
        Xr[:N, SLICES["lat"]] = r_lat.y_ref[0]
        Xr[:N, SLICES["alt"]] = r_alt.y_ref[0]
        Xr[N, SLICES["lon"]] = r_lon.x_term[0]
        Xr[N, SLICES["lat"]] = r_lat.x_term[0]
        Xr[N, SLICES["alt"]] = r_alt.x_term[0]
        Ur = np.column_stack([r_lon.u_ref[0], r_lat.u_ref[0], r_alt.u_ref[0]]).ravel()
        p = np.array([r_lon.p[0], r_lat.p[0], r_alt.p[0]])
        return Xr.ravel(), Ur, p, Xr[N, list(POS)]

    # ------------------------------------------------------------------ face sequences

    def reach(self, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact interval of position a at step k reachable under the input bounds alone (a superset of
        the admissible one): lo[k, a], hi[k, a] in m, k = 0..N."""
        free = np.einsum("kaj,j->ka", self.Sx_pos, s0) + self.sc_pos
        return free - self._pos_spread, free + self._pos_spread

    def face_sequences(
        self, s0: np.ndarray
    ) -> tuple[list[int], list[list[tuple[tuple[int, ...], np.ndarray]]]]:
        """Active boxes and, per active box, the candidate face sequences (face at steps 1..N) with the
        per-step relaxation (m, 0 unless the current position is inside the guard)."""
        N, Ts = self.N, self.Ts
        lo, hi = self.reach(s0)
        p0 = s0[list(POS)]
        active: list[int] = []
        per_box: list[list[tuple[tuple[int, ...], np.ndarray]]] = []
        zero = np.zeros(N)
        for bi, box in enumerate(self.guards):
            lim = np.array([box.center[a] + sg * box.half_size[a] for a, sg in FACES])
            # can[k, f]: face f's half-space reachable at step k; sure[k, f]: it holds whatever the input
            can = np.array(
                [
                    [
                        (hi[k, a] >= lim[f]) if sg > 0 else (lo[k, a] <= lim[f])
                        for f, (a, sg) in enumerate(FACES)
                    ]
                    for k in range(N + 1)
                ]
            )
            # the box is skipped when some face holds over the whole horizon whatever the input; with the
            # braking constraint the face must hold with the braking distance tau_a v_max to spare
            pad = np.array(
                [self.tau_brake[a] * self.cfg.v_max if self.brake_constraint else 0.0 for a, _ in FACES]
            )
            sure = np.array(
                [
                    [
                        (lo[k, a] >= lim[f] + pad[f]) if sg > 0 else (hi[k, a] <= lim[f] - pad[f])
                        for f, (a, sg) in enumerate(FACES)
                    ]
                    for k in range(N + 1)
                ]
            )
            if np.any(np.all(sure[1:], axis=0)):
                continue
            seqs: list[tuple[tuple[int, ...], np.ndarray]] = []
            viol = box.face_violation(p0)
            if np.all(viol > 0):
                # inside the guard: leave through the nearest faces, the relaxation shrinking at exit_speed
                # (and at no more than half what the input bounds can achieve by step k, from rest that
                # is ~0.5 a t^2, so the ramp is feasible whatever the attitude lag)
                near = [f for f in range(6) if viol[f] <= viol.min() + 0.05]
                ks = np.arange(1, N + 1)
                for f in near:
                    a, sg = FACES[f]
                    gain = sg * ((hi[ks, a] if sg > 0 else lo[ks, a]) - p0[a])
                    relax = np.maximum(0.0, viol[f] - np.minimum(ks * Ts * self.exit_speed, 0.5 * gain))
                    seqs.append(((f,) * N, relax))
            else:
                firsts = [f for f in range(6) if can[1, f]]
                for a in firsts:
                    seqs.append(((a,) * N, zero))
                for a in firsts:
                    for b in range(6):
                        if b == a or not _adjacent(a, b):
                            continue
                        # a at steps 1..k, b at steps k+1..N; b must be reachable from step k+1 on
                        for k in self.switch_steps:
                            if 0 < k < N and can[k + 1, b]:
                                seqs.append(((a,) * k + (b,) * (N - k), zero))
            active.append(bi)
            per_box.append(seqs)
        return active, per_box

    # ------------------------------------------------------------------ solve

    def solve(
        self,
        s0: np.ndarray,
        ref: Any,
        sequences: Sequence[tuple[tuple[int, ...], ...]] | None = None,
    ) -> CoupledSolution:
        """Optimal first input from coupled state s0 (free flight) towards ``ref`` (a Reference in the
        controller's coordinates). ``sequences``: evaluate only these face assignments (one tuple of N
        face indices per active box, boxes in :meth:`face_sequences` order), e.g. to compare
        enumerations. Never raises; infeasible or non-finite -> hover-brake, feasible=False."""
        t0 = time.perf_counter()
        s0 = np.asarray(s0, dtype=float).reshape(NX)
        N = self.N
        finite = bool(np.all(np.isfinite(s0))) and all(
            math.isfinite(float(v)) for v in (ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)
        )
        if not finite:
            self.n_nonfinite += 1
            return self._fallback(s0, t0, 0, 0, "non-finite input")
        Xr, Ur, p_gov, _ = self.references(s0, ref)
        active, per_box = self.face_sequences(s0)
        if sequences is not None:
            relax0 = np.zeros(N)
            combos = [tuple((tuple(s), relax0) for s in c) for c in sequences]
        else:
            combos = list(itertools.product(*per_box)) if per_box else [()]
            if len(combos) > self.max_qp:
                # keep constant face assignments only (the switching ones multiply across boxes)
                reduced = [[sq for sq in seqs if len(set(sq[0])) == 1] for seqs in per_box]
                combos = list(itertools.product(*reduced))[: self.max_qp]
        if any(len(seqs) == 0 for seqs in per_box) and sequences is None:
            return self._fallback(s0, t0, 0, len(active), "no reachable face")
        r = self.Sx @ s0 + self.sc - Xr
        fq = self.SutW2 @ r - 2.0 * self.Rdiag * Ur
        const = float(r @ self.W @ r + Ur @ (self.Rdiag * Ur))
        A_b = self.A_base
        b_b = self.g0_base - self.Gx_base @ s0
        best: tuple[float, tuple[tuple[int, ...], ...], np.ndarray] | None = None
        n_qp = 0
        pos_free = np.einsum("kaj,j->ka", self.Sx_pos, s0) + self.sc_pos  # (N+1, 3)
        vel_free = np.einsum("kaj,j->ka", self.Sx_vel, s0) + self.sc_vel
        # first with the braking constraint; if no face sequence is feasible, the plain (14) without it
        passes = (True, False) if self.brake_constraint else (False,)
        brake_used = False
        for with_brake in passes:
            brake_used = with_brake
            for combo in combos:
                rows_A = [A_b, self.A_term]
                impossible = False
                # terminal steady state out of the guard across the last face of each box
                p = p_gov.copy()
                for bi, (faces, relax_b) in zip(active, combo, strict=True):
                    box = self.guards[bi]
                    a, sgn = FACES[faces[-1]]
                    # as far as the (relaxed, when starting inside) face constraint of step N
                    lim = box.center[a] + sgn * (box.half_size[a] - relax_b[-1])
                    p[a] = max(p[a], lim) if sgn > 0 else min(p[a], lim)
                p[0] = min(p[0], -self.x_ff_margin)
                rhs_t = self.g0_term + self.P_term @ p - self.Gx_term @ s0
                rhs = [b_b, rhs_t]
                for bi, (faces, relax) in zip(active, combo, strict=True):
                    box = self.guards[bi]
                    ax = self._face_axis[list(faces)]
                    sg = self._face_sign[list(faces)]
                    ks = np.arange(1, N + 1)
                    # sg (p_a - c_a) >= h_a - relax  <=>  -sg Su_pos U <= -sg c_a - h_a + relax + sg free
                    Fa = -sg[:, None] * self.Su_pos[ks, ax]
                    fb = -sg * box.center[ax] - box.half_size[ax] + relax + sg * pos_free[ks, ax]
                    # rows the input bounds decide: the spread |Fa| u_max is the row's whole range
                    spread = self._pos_spread[ks, ax]
                    if np.any(fb < -spread - 1e-12):
                        impossible = True  # no admissible input meets this step's face
                    keep = fb < spread  # drop rows that hold for every input (ill-conditioned early rows)
                    nrm = np.linalg.norm(Fa[keep], axis=1)  # early rows are ~1e-5: normalise for daqp
                    rows_A.append(Fa[keep] / nrm[:, None])
                    rhs.append(fb[keep] / nrm)
                    if with_brake and relax[-1] <= 0.0:
                        # closing speed at N <= gap_N / tau: -sg v_a - sg p_a / tau <= -(sg c_a + h_a) / tau
                        a, sgn = FACES[faces[-1]]
                        tau = self.tau_brake[a]
                        row = -sgn * self.Su_vel[N, a] - sgn * self.Su_pos[N, a] / tau
                        b = (
                            -(sgn * box.center[a] + box.half_size[a]) / tau
                            + sgn * vel_free[N, a]
                            + sgn * pos_free[N, a] / tau
                        )
                        nb = float(np.linalg.norm(row))
                        rows_A.append(row[None, :] / nb)
                        rhs.append(np.array([b / nb]))
                if impossible:
                    continue
                Aq = np.vstack(rows_A)
                bq = np.concatenate(rhs)
                up = np.concatenate([self.u_max, bq])
                lo = np.concatenate([-self.u_max, np.full(bq.shape[0], -_INF)])
                sense = np.zeros(up.shape[0], dtype=np.intc)
                n_qp += 1
                U, _, flag, _ = daqp.solve(self.Hqp, fq, Aq, up, lo, sense)
                if flag != 1:
                    continue
                U = np.asarray(U, dtype=float)
                cost = float(0.5 * U @ self.Hqp @ U + fq @ U + const)
                tol = 1e-9 * (1.0 + abs(cost))
                if (
                    best is None
                    or cost < best[0] - tol
                    or (abs(cost - best[0]) <= tol and abs(U[0]) < abs(best[2][0]))
                ):
                    best = (cost, tuple(fc for fc, _ in combo), U)
            if best is not None:
                break
        if best is None:
            return self._fallback(s0, t0, n_qp, len(active), "no feasible face sequence")
        cost, faces_best, U = best
        X = (self.Sx @ s0 + self.Su @ U + self.sc).reshape(N + 1, NX)
        u0 = np.clip(U[:NU], -self.u_max[:NU], self.u_max[:NU])
        return CoupledSolution(
            u0,
            True,
            cost,
            faces_best,
            U,
            X,
            time.perf_counter() - t0,
            n_qp,
            len(active),
            brake_relaxed=self.brake_constraint and not brake_used,
        )

    def brake(self, s0: np.ndarray) -> np.ndarray:
        """Hover-brake input [theta_r, phi_r, T_r]: the FF LQR laws with zero position error (tilt
        against the velocity, zero vertical speed), non-finite entries read as 0, saturated."""
        e = np.where(np.isfinite(s0), s0, 0.0).astype(float)
        e[list(POS)] = 0.0
        u = np.array([-float(self.K_brake[name] @ e[sl]) for name, sl in SLICES.items()])
        lim = self.u_max[:NU]
        return np.asarray(np.clip(u, -lim, lim), dtype=float)

    def _fallback(self, s0: np.ndarray, t0: float, n_qp: int, n_boxes: int, reason: str) -> CoupledSolution:
        self.n_fallback += 1
        u = self.brake(s0)
        N = self.N
        return CoupledSolution(
            u,
            False,
            math.inf,
            (),
            np.tile(u, N),
            np.full((N + 1, NX), np.nan),
            time.perf_counter() - t0,
            n_qp,
            n_boxes,
            reason,
        )

    def predicted_guard_depth(self, sol: CoupledSolution) -> float:
        """Deepest predicted position (steps 1..N) inside any guard, m (<= 0: none inside)."""
        if not sol.feasible:
            return math.nan
        worst = -math.inf
        for box in self.guards:
            for k in range(1, self.N + 1):
                worst = max(worst, float(box.face_violation(sol.X[k, list(POS)]).min()))
        return worst


def braking_penetration(
    mpc: CoupledMPC, speed: float, start_gap: float = 0.5, steps: int = 150, axis: int = 0
) -> float:
    """Closed loop on the nominal coupled model: start ``start_gap`` (m) in front of the first guard's
    -axis face, flying at ``speed`` (m/s) towards it, reference 1 m inside the box moving at ``speed``.
    Returns the deepest penetration (m) of the CoG into the guard (0 when it stops outside)."""
    from controllers.base import Reference

    box = mpc.guards[0]
    s = np.zeros(NX)
    p = box.center.copy()
    p[axis] = box.center[axis] - box.half_size[axis] - start_gap
    s[list(POS)] = p
    s[VEL[axis]] = speed
    tilt = -mpc.model.lambda_lon_ff * speed / mpc.model.g
    if axis == 0:
        s[2] = tilt
    worst = 0.0
    for k in range(steps):
        tgt = s[list(POS)].copy()
        tgt[axis] = p[axis] + start_gap + 1.0 + speed * k * mpc.Ts
        ref = Reference(float(tgt[0]), float(tgt[1]), float(tgt[2]), vx=speed if axis == 0 else 0.0)
        sol = mpc.solve(s, ref)
        s = mpc.pwa.step(Mode.FF, s, sol.u0)
        worst = max(worst, float(box.face_violation(s[list(POS)]).min()))
    return max(worst, 0.0)


# ---------------------------------------------------------------------------------------------- wrapper


def guards_from_config(cfg: Mapping[str, Any]) -> list[GuardBox]:
    """The ``guards_ned`` boxes of the controller config, in controller coordinates (see GuardBox)."""
    surface = cfg.get("surface")
    sx = float(surface["x_ned"]) if surface else None
    offset = float(cfg.get("contact_offset_m", 0.312))
    return [GuardBox.from_ned(g["center"], g["half_size"], sx, offset) for g in cfg.get("guards_ned") or []]


@dataclass
class _Stats:
    ticks: int = 0
    coupled_ticks: int = 0
    fallbacks: int = 0
    solve_times: list[float] = field(default_factory=list)


class ObstacleAvoidance:
    """Wrapper Controller: the coupled law (14) in free flight near a guard, the wrapped law otherwise.

    The wrapped (decoupled) controller runs every tick, so its guard map keeps tracking the mode; its
    output is used when it is in contact (PI) or when the CoG is farther than ``d_on`` (m) from every
    guard (hysteresis: the coupled law stays on until ``d_off``). ``name`` is the wrapped law's.
    """

    def __init__(
        self,
        inner: Controller,
        guards: Sequence[GuardBox],
        model: VehicleModel | None = None,
        config: MPCConfig | None = None,
        d_on: float = 1.0,
        d_off: float = 1.1,
        workspace: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> None:
        self.inner = inner
        self.name = inner.name
        self.model = model if model is not None else getattr(inner, "model", VehicleModel())
        cfg = config if config is not None else getattr(inner, "config", None)
        self.config = cfg if isinstance(cfg, MPCConfig) else MPCConfig()
        # the wrapped law's specs when it has them (same weights and sets; building them takes ~1 s)
        specs = getattr(inner, "specs", None)
        if not (isinstance(specs, HybridSpecs) and specs.config == self.config and specs.model == self.model):
            specs = build_specs(self.model, self.config)
        self.mpc = CoupledMPC(specs, guards, workspace)
        self.d_on, self.d_off = float(d_on), float(d_off)
        self.active = False
        self.stats = _Stats()
        self.last: CoupledSolution | None = None

    @classmethod
    def from_config(
        cls, inner: Controller, cfg: Mapping[str, Any], model: VehicleModel | None = None
    ) -> ObstacleAvoidance:
        """Build from the run's controller config (``guards_ned``, ``surface``, ``contact_offset_m``)."""
        return cls(inner, guards_from_config(cfg), model)

    def reset(self, config: ControllerConfig | None = None) -> None:
        """Start of a run: the wrapped law's reset (the guards came with the config already)."""
        self.inner.reset(config)  # type: ignore[arg-type]

    def _distance(self, p: np.ndarray) -> float:
        return min((g.distance(p) for g in self.mpc.guards), default=math.inf)

    def step(self, inp: ControlInput) -> ControlOutput:
        """One tick: the wrapped law's output, replaced by the coupled law's when it is active."""
        from controllers.hybrid.controller import rotate_tilt

        out = self.inner.step(inp)
        self.stats.ticks += 1
        p = np.array([inp.x_lon[0], inp.x_lat[0], inp.x_alt[0]], dtype=float)
        dist = self._distance(p) if np.all(np.isfinite(p)) else 0.0
        free = out.mode != "PI" and not inp.contact
        self.active = free and (dist < (self.d_off if self.active else self.d_on))
        if not self.active:
            return out
        m = self.model
        psi = float(inp.psi) if math.isfinite(inp.psi) else 0.0
        s0 = np.concatenate([inp.x_lon, inp.x_lat, inp.x_alt]).astype(float)
        s0[0] = min(s0[0], 0.0) if math.isfinite(s0[0]) else s0[0]
        s0[2], s0[6] = rotate_tilt(s0[2], s0[6], -psi)
        s0[3], s0[7] = rotate_tilt(s0[3], s0[7], -psi)
        sol = self.mpc.solve(s0, inp.ref)
        self.last = sol
        self.stats.coupled_ticks += 1
        self.stats.solve_times.append(sol.solve_time)
        if not sol.feasible:
            self.stats.fallbacks += 1
        theta_r, phi_r = rotate_tilt(float(sol.u0[0]), float(sol.u0[1]), psi)
        th = float(inp.x_lon[2]) if math.isfinite(inp.x_lon[2]) else 0.0
        ph = float(inp.x_lat[2]) if math.isfinite(inp.x_lat[2]) else 0.0
        tilt = max(math.cos(th) * math.cos(ph), math.cos(math.pi / 4) ** 2)
        thrust = (m.m * m.g + float(sol.u0[2])) / tilt
        internals = dict(out.internals)
        internals.update(
            {
                "obstacle_active": 1.0,
                "obstacle_distance": dist,
                "obstacle_feasible": 1.0 if sol.feasible else 0.0,
                "obstacle_n_qp": float(sol.n_qp),
                "obstacle_solve_time": sol.solve_time,
                "feasible": 1.0 if sol.feasible else 0.0,
                "cost": sol.cost,
                "theta_r": theta_r,
                "phi_r": phi_r,
                "T_r": float(sol.u0[2]),
            }
        )
        return ControlOutput(
            roll=float(phi_r),
            pitch=float(theta_r),
            yaw=out.yaw,
            thrust=float(thrust),
            mode="FF",
            internals=internals,
        )


def explicit_probe(mpc: CoupledMPC, max_seconds: float = 120.0, box: int = 0) -> dict[str, float]:
    """Cost of the explicit table of (14): build the multiparametric QP of ONE face sequence (the
    constant front face x- of guard ``box``, no braking row) with ``controllers.hybrid.mpqp`` for at
    most ``max_seconds`` of CPU. Parameter z = [s0 (10), constant position reference r (3)] over a box
    in front of the face (the terminal target is r, kept outside the guard). Returns the solver's stats
    (regions, complete, seconds, ...) plus the parameter and decision dimensions."""
    from controllers.hybrid.mpqp import MPQP, solve_mpqp

    N, n = mpc.N, NX
    g = mpc.guards[box]
    face_x = float(g.center[0] - g.half_size[0])
    Er = np.zeros(((N + 1) * n, 3))
    for k in range(N + 1):
        for a in range(3):
            Er[k * n + POS[a], a] = 1.0
    F = mpc.SutW2 @ np.hstack([mpc.Sx, -Er])
    c = mpc.SutW2 @ mpc.sc
    nu = N * NU
    rows_A = [np.eye(nu), -np.eye(nu), mpc.A_base, mpc.A_term]
    rows_b = [mpc.u_max, mpc.u_max, mpc.g0_base, mpc.g0_term]
    rows_S = [
        np.zeros((nu, n + 3)),
        np.zeros((nu, n + 3)),
        np.hstack([-mpc.Gx_base, np.zeros((mpc.Gx_base.shape[0], 3))]),
        np.hstack([-mpc.Gx_term, mpc.P_term]),
    ]
    for k in range(2, N + 1):  # face x- at steps 2..N (step 1 is decided by s0 alone)
        row = mpc.Su_pos[k, 0]
        nrm = float(np.linalg.norm(row))
        rows_A.append(row[None, :] / nrm)
        rows_b.append(np.array([(face_x - mpc.sc_pos[k, 0]) / nrm]))
        rows_S.append(np.hstack([-mpc.Sx_pos[k, 0][None, :], np.zeros((1, 3))]) / nrm)
    A = np.vstack(rows_A)
    lo = np.array(
        [face_x - 1.0, -1.0, -0.2, -2.0, g.center[1] - 1.0, -1.0, -0.2, -2.0, g.center[2] - 1.0, -1.0]
    )
    hi = np.array([face_x - 0.01, 1.0, 0.2, 2.0, g.center[1] + 1.0, 1.0, 0.2, 2.0, g.center[2] + 1.0, 1.0])
    lo = np.concatenate([lo, [face_x - 1.0, g.center[1] - 1.0, g.center[2] - 1.0]])
    hi = np.concatenate([hi, [face_x - 0.02, g.center[1] + 1.0, g.center[2] + 1.0]])
    b, S = np.concatenate(rows_b), np.vstack(rows_S)
    u_rows = np.abs(A).max(axis=1) > 1e-9  # rows on the parameter alone go to the parameter set
    p = MPQP(
        mpc.Hqp,
        F,
        c,
        A[u_rows],
        b[u_rows],
        S[u_rows],
        np.zeros(int(u_rows.sum()), dtype=bool),
        lo,
        hi,
        -S[~u_rows],
        b[~u_rows],
    )
    sol = solve_mpqp(p, max_seconds=max_seconds, max_rounds=3, n_check=300)
    stats = dict(sol.stats)
    stats.update({"d": float(p.d), "nu": float(nu), "m": float(u_rows.sum())})
    return stats
