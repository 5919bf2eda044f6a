"""LQR terminal cost and terminal set T_set of the hybrid MPC (13).

The terminal set is the maximal positively invariant (MPI) set of the LQR-controlled error system,
computed with the standard iterative algorithm (Gilbert & Tan 1991): O_0 = {C z <= d},
O_k = O_{k-1} n {C Phi^k z <= d}, stop when every row of step k is redundant (LP), then drop redundant rows.

Reference tracking: z = [e; p] with e = x - x_s(p) the deviation from a steady state that depends
linearly on a constant reference parameter p (x_s = S p, u_s = L p), Phi = blkdiag(A - B K, I). The
set is {(e, p): H_e e + H_p p <= h}, linear in p, so it is a plain linear constraint in the MPC. p is
confined to a box strictly inside the constraints (Gilbert-Tan tightening), which makes the set
finitely determined.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.cache import cached_arrays, digest


def block_diag(*blocks: np.ndarray) -> np.ndarray:
    """The block-diagonal matrix of 2-D ``blocks`` (scipy.linalg.block_diag's result, without importing
    scipy.linalg: ~0.3 s of a controller's start-up)."""
    mats = [np.atleast_2d(np.asarray(b)) for b in blocks]
    out = np.zeros(
        (sum(m.shape[0] for m in mats), sum(m.shape[1] for m in mats)), dtype=np.result_type(*mats)
    )
    r = c = 0
    for m in mats:
        out[r : r + m.shape[0], c : c + m.shape[1]] = m
        r, c = r + m.shape[0], c + m.shape[1]
    return out


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR: returns (K, P) with u = -K x and P the solution of the DARE (solve_discrete_are).

    P is stored in the cache (controllers.cache) by its inputs: a controller start then needs no scipy."""

    def compute() -> dict[str, np.ndarray]:
        import scipy.linalg

        return {"P": scipy.linalg.solve_discrete_are(A, B, Q, R)}

    P = cached_arrays("dare", digest([A, B, Q, R], __file__), compute)["P"]
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, 0.5 * (P + P.T)


_BOX = 1e6  # bound on every coordinate in the LPs: HiGHS may report an unbounded LP as "infeasible"


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
    """max c'z s.t. H z <= h, |z_i| <= 1e6 (HiGHS); a huge value means unbounded; -inf if infeasible."""
    from scipy.optimize import linprog  # ~0.3 s of import; a cached terminal set needs no LP

    res = linprog(-c, A_ub=H, b_ub=h, bounds=[(-_BOX, _BOX)] * H.shape[1], method="highs")
    if res.status == 0:
        return float(-res.fun)
    if res.status == 2:
        return float("-inf")
    raise RuntimeError(f"LP failed in redundancy test: {res.message}")


def _normalise(H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nrm = np.linalg.norm(H, axis=1)
    keep = nrm > 1e-12
    if np.any(~keep & (h < -1e-12)):
        raise ValueError("constraint 0 <= h with h < 0: empty set")
    return H[keep] / nrm[keep, None], h[keep] / nrm[keep]


def remove_redundant(H: np.ndarray, h: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Drop rows of H z <= h implied by the others (one LP per row), after normalising rows."""
    H, h = _normalise(H, h)
    # exact duplicates first (cheap)
    _, idx = np.unique(np.round(np.hstack([H, h[:, None]]), 12), axis=0, return_index=True)
    idx = np.sort(idx)
    H, h = H[idx], h[idx]
    keep = np.ones(len(h), dtype=bool)
    for i in range(len(h)):
        keep[i] = False
        val = _lp_max(H[i], np.vstack([H[keep], H[i]]), np.concatenate([h[keep], [h[i] + 1.0]]))
        if val > h[i] + tol:
            keep[i] = True
    return H[keep], h[keep]


@dataclass(frozen=True)
class Polyhedron:
    """H z <= h."""

    H: np.ndarray
    h: np.ndarray

    def contains(self, z: np.ndarray, tol: float = 1e-9) -> bool:
        """True when z satisfies every row within tol."""
        return bool(np.all(self.H @ z <= self.h + tol))

    def chebyshev_centre(self) -> tuple[np.ndarray, float]:
        """Centre and radius of the largest inscribed ball (LP)."""
        from scipy.optimize import linprog

        nrm = np.linalg.norm(self.H, axis=1)
        n = self.H.shape[1]
        c = np.zeros(n + 1)
        c[-1] = -1.0
        res = linprog(
            c,
            A_ub=np.hstack([self.H, nrm[:, None]]),
            b_ub=self.h,
            bounds=[(None, None)] * n + [(0, None)],
            method="highs",
        )
        if res.status != 0:
            raise ValueError(f"Chebyshev centre LP failed: {res.message}")
        return res.x[:n], float(res.x[-1])


def max_positively_invariant(
    Phi: np.ndarray, C: np.ndarray, d: np.ndarray, max_iter: int = 500, tol: float = 1e-9
) -> Polyhedron:
    """MPI set of z+ = Phi z under C z <= d (iterative algorithm with LP redundancy removal)."""
    H, h = remove_redundant(C, d, tol)
    Ck = C.copy()
    for _ in range(max_iter):
        Ck = Ck @ Phi
        Hn, hn = _normalise(Ck, d)
        added = []
        for i in range(len(hn)):
            if _lp_max(Hn[i], H, h) > hn[i] + tol:
                added.append(i)
        if not added:
            return Polyhedron(*remove_redundant(H, h, tol))
        H = np.vstack([H, Hn[added]])
        h = np.concatenate([h, hn[added]])
    raise RuntimeError(f"MPI set not finitely determined within {max_iter} steps")


@dataclass(frozen=True)
class TerminalSet:
    """LQR terminal ingredients of one mode: u = u_s - K e, V_f = e'Pe, set H_e e + H_p p <= h.

    e = x - x_s is the deviation from the steady state; p the reference parameter (may be empty).
    """

    K: np.ndarray
    P: np.ndarray
    H_e: np.ndarray
    H_p: np.ndarray
    h: np.ndarray

    def contains(self, e: np.ndarray, p: np.ndarray | None = None, tol: float = 1e-9) -> bool:
        """True when (e, p) lies in the terminal set."""
        pv = np.zeros(self.H_p.shape[1]) if p is None else np.asarray(p, dtype=float)
        return bool(np.all(self.H_e @ e + self.H_p @ pv <= self.h + tol))


def lqr_terminal_set(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    Hx: np.ndarray,
    hx: np.ndarray,
    u_max: float,
    S: np.ndarray | None = None,
    L: np.ndarray | None = None,
    Hp: np.ndarray | None = None,
    hp: np.ndarray | None = None,
) -> TerminalSet:
    """LQR law and MPI set for state constraints Hx x <= hx and |u| <= u_max.

    With a reference parameter p: x = e + S p, u = L p - K e, and p constrained by Hp p <= hp (which must
    keep the steady state strictly inside the constraints for finite determination).
    """
    n = A.shape[0]
    K, P = dlqr(A, B, Q, R)
    npar = 0 if S is None else S.shape[1]
    S_ = np.zeros((n, npar)) if S is None else S
    L_ = np.zeros((1, npar)) if L is None else L
    rows = [np.hstack([Hx, Hx @ S_]), np.hstack([-K, L_]), np.hstack([K, -L_])]
    rhs = [hx, [u_max], [u_max]]
    if npar:
        if Hp is None or hp is None:
            raise ValueError("a reference parameter needs its box Hp p <= hp")
        rows.append(np.hstack([np.zeros((Hp.shape[0], n)), Hp]))
        rhs.append(hp)
    C = np.vstack(rows)
    d = np.concatenate([np.asarray(r, dtype=float) for r in rhs])
    Acl = A - B @ K
    Phi = block_diag(Acl, np.eye(npar)) if npar else Acl

    def compute() -> dict[str, np.ndarray]:
        poly = max_positively_invariant(Phi, C, d)
        return {"H": poly.H, "h": poly.h}

    # ~1,500 LPs for a set fixed by (Phi, C, d): computed once per model, then read from disk
    mpi = cached_arrays("mpi", digest([Phi, C, d], __file__), compute)
    H = mpi["H"]
    return TerminalSet(K, P, H[:, :n], H[:, n:], mpi["h"])
