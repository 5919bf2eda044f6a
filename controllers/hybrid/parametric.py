"""Parametric form of mpc.py's per-sequence QPs: H, f(theta), A, b(theta), built from its own matrices.

mpc.py's ``_SequenceQP`` solves, at a state x0 and an ``MPCReference``, the QP
min 1/2 U'HU + f'U + const  s.t.  |u_k| <= u_max, A U <= rhs (some rows equalities), with
f = MtQ2 (E x0 + z0 - zr) - 2 R ur, const = r'Qbar r + ur' R ur, rhs = g0 + Pg p - Gx x0 and parameter-only
rows c_Gx x0 - c_P p <= c_g0. Every piece is affine (const quadratic) in the raw vector
v = [x0; vec(mref)], vec(mref) = [y_ref.ravel(), u_ref.ravel(), x_term.ravel(), p]. ``raw_qp`` reads those
matrices from the QP object (so a re-tune of mpc.py flows in) and returns the data in v; ``check_raw``
compares it with the QP's own solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.hybrid.mpc import _MODE_INDEX, MPCReference, _SequenceQP


@dataclass(frozen=True)
class RefLayout:
    """Shapes of an MPCReference: y_ref (2, N, ny), u_ref (2, N), x_term (2, n), p (2)."""

    N: int
    ny: int
    n: int

    @property
    def size(self) -> int:
        """Length of vec(mref)."""
        return 2 * self.N * self.ny + 2 * self.N + 2 * self.n + 2

    def vec(self, ref: MPCReference) -> np.ndarray:
        """vec(mref) in the layout above."""
        return np.concatenate([ref.y_ref.ravel(), ref.u_ref.ravel(), ref.x_term.ravel(), ref.p])

    def unvec(self, v: np.ndarray) -> MPCReference:
        """Inverse of :meth:`vec`."""
        N, ny, n = self.N, self.ny, self.n
        a = 2 * N * ny
        b = a + 2 * N
        c = b + 2 * n
        return MPCReference(
            v[:a].reshape(2, N, ny).copy(),
            v[a:b].reshape(2, N).copy(),
            v[b:c].reshape(2, n).copy(),
            v[c : c + 2].copy(),
        )

    def index_y(self, mode: int, k: int, j: int) -> int:
        """Position of y_ref[mode, k, j] in vec(mref)."""
        return (mode * self.N + k) * self.ny + j

    def index_u(self, mode: int, k: int) -> int:
        """Position of u_ref[mode, k]."""
        return 2 * self.N * self.ny + mode * self.N + k

    def index_xterm(self, mode: int, j: int) -> int:
        """Position of x_term[mode, j]."""
        return 2 * self.N * self.ny + 2 * self.N + mode * self.n + j

    def index_p(self, mode: int) -> int:
        """Position of p[mode]."""
        return 2 * self.N * self.ny + 2 * self.N + 2 * self.n + mode


@dataclass(frozen=True)
class RawQP:
    """One sequence's QP in the raw parameter v (dim n + layout.size).

    min 1/2 U'HU + (Fv v + c)'U + v'Yv v + yv'v + y0  s.t.  A U <= b + Sv v (eq rows equalities),
    Gp v <= hp (parameter-only inequalities), Gpe v == hpe (parameter-only equalities).
    """

    H: np.ndarray
    Fv: np.ndarray
    c: np.ndarray
    Yv: np.ndarray
    yv: np.ndarray
    y0: float
    A: np.ndarray
    b: np.ndarray
    Sv: np.ndarray
    eq: np.ndarray
    Gp: np.ndarray
    hp: np.ndarray
    Gpe: np.ndarray
    hpe: np.ndarray


def raw_qp(qp: _SequenceQP, layout: RefLayout) -> RawQP:
    """The parametric data of ``qp`` in v = [x0; vec(mref)] (uses mpc.py's matrices, not a copy of them)."""
    N, n = qp.N, qp.n
    nv = n + layout.size
    ny = layout.ny
    last = _MODE_INDEX[qp.last]
    # zr = Zsel vec(mref): y_ref[midx[k], k, :] for k < N, then x_term[last]
    Zsel = np.zeros((N * ny + n, layout.size))
    for k in range(N):
        for j in range(ny):
            Zsel[k * ny + j, layout.index_y(int(qp.midx[k]), k, j)] = 1.0
    for j in range(n):
        Zsel[N * ny + j, layout.index_xterm(last, j)] = 1.0
    Usel = np.zeros((N, layout.size))
    for k in range(N):
        Usel[k, layout.index_u(int(qp.midx[k]), k)] = 1.0
    Psel = np.zeros((2, layout.size))
    Psel[0, layout.index_p(0)] = 1.0
    Psel[1, layout.index_p(1)] = 1.0
    # r = Rv v + z0;  f = MtQ2 r - 2 R ur
    Rv = np.hstack([qp.E, -Zsel])
    Uv = np.hstack([np.zeros((N, n)), Usel])
    Fv = qp.MtQ2 @ Rv - 2.0 * qp.Rvec[:, None] * Uv
    c = qp.MtQ2 @ qp.z0
    Yv = Rv.T @ qp.Qbar @ Rv + Uv.T @ (qp.Rvec[:, None] * Uv)
    yv = 2.0 * Rv.T @ qp.Qbar @ qp.z0
    y0 = float(qp.z0 @ qp.Qbar @ qp.z0)
    # constraints: input bounds, then the QP's rows
    Pv = np.hstack([np.zeros((2, n)), Psel])
    Xv = np.hstack([np.eye(n), np.zeros((n, layout.size))])
    A = np.vstack([np.eye(N), -np.eye(N), qp.A])
    b = np.concatenate([np.full(2 * N, qp.u_max), qp.g0])
    Sv = np.vstack([np.zeros((2 * N, nv)), qp.Pg @ Pv - qp.Gx @ Xv])
    eq = np.concatenate([np.zeros(2 * N, dtype=bool), qp.eq])
    G = qp.c_Gx @ Xv - qp.c_P @ Pv
    ce = np.asarray(qp.c_eq, dtype=bool)
    return RawQP(qp.H, Fv, c, Yv, yv, y0, A, b, Sv, eq, G[~ce], qp.c_g0[~ce], G[ce], qp.c_g0[ce])


def raw_value(raw: RawQP, v: np.ndarray, U: np.ndarray) -> float:
    """Full objective (parameter-only terms included) at decision U and raw parameter v."""
    f = raw.Fv @ v + raw.c
    return float(0.5 * U @ raw.H @ U + f @ U + v @ raw.Yv @ v + raw.yv @ v + raw.y0)


def check_raw(qp: _SequenceQP, raw: RawQP, layout: RefLayout, x0: np.ndarray, ref: MPCReference) -> float:
    """Largest mismatch between mpc.py's solve and the raw data at one point (cost and feasibility).

    Returns 0 when both agree that the point is infeasible; inf when they disagree on feasibility.
    """
    ok, cost, U = qp.solve(x0, ref)
    v = np.concatenate([x0, layout.vec(ref)])
    if not ok:
        return 0.0
    cost_raw = raw_value(raw, v, U)
    viol = float(np.max(raw.A[~raw.eq] @ U - raw.b[~raw.eq] - raw.Sv[~raw.eq] @ v, initial=-math.inf))
    return max(abs(cost_raw - cost) / (1.0 + abs(cost)), viol - 1e-6 if viol > 1e-6 else 0.0)
