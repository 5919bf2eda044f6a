"""Multiparametric QP: geometric (facet-stepping) exploration of the critical regions, on daqp + HiGHS.

Problem (parameter z in R^d, decision U in R^nu)::

    min_U  1/2 U'HU + (F z + c)'U
    s.t.   A_i U <= b_i + S_i z   (rows with eq[i] False)
           A_i U == b_i + S_i z   (rows with eq[i] True, always active)
           z in Z = {lo <= z <= hi, Az z <= bz}

For an active set A (equalities plus the active inequalities, linearly independent) the KKT system gives
the affine laws U = K z + k, lambda = L z + l on the critical region
{z in Z : A_i (K z + k) <= b_i + S_i z (i inactive), lambda_i(z) >= 0 (i active)}. Because the primal
feasibility rows are part of every region, each region lies inside the feasible parameter set of the QP
(the pitfall of regions covering states where the QP is infeasible does not arise).

Exploration: from seed points (random feasible points of Z) solve the QP with daqp, take its working set,
build the region, reduce it to its facets (one small LP per row: the Chebyshev ball of the row's facet,
solved by daqp's proximal LP mode, HiGHS via scipy when daqp does not converge), step just across every
facet and repeat with the QP solved there. A final sampling pass solves the QP at random points and
seeds the exploration again from any feasible point no region contains, until a pass finds none.

All of it runs in scaled coordinates xi = (z - centre) / half_width, so the box is [-1, 1]^d; results are
mapped back to z. Value function of a region: J(z) = z'Q z + f'z + g (the QP objective at the optimum).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import daqp
import numpy as np

_BIG = 1e30


@dataclass(frozen=True)
class MPQP:
    """The parametric QP above; shapes H (nu, nu), F (nu, d), c (nu), A (m, nu), b (m), S (m, d)."""

    H: np.ndarray
    F: np.ndarray
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    S: np.ndarray
    eq: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    Az: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    bz: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def d(self) -> int:
        """Parameter dimension."""
        return int(self.F.shape[1])

    @property
    def nu(self) -> int:
        """Number of decision variables."""
        return int(self.H.shape[0])


@dataclass(frozen=True)
class CriticalRegion:
    """One region H^r z <= K^r (facets only, rows of unit norm) with U = Fu z + Gu and J = z'Qz + f'z + g."""

    active: tuple[int, ...]
    H: np.ndarray
    K: np.ndarray
    Fu: np.ndarray
    Gu: np.ndarray
    Q: np.ndarray
    f: np.ndarray
    g: float
    centre: np.ndarray
    radius: float

    def contains(self, z: np.ndarray, tol: float = 1e-9) -> bool:
        """True when H^r z <= K^r + tol."""
        return bool(np.all(self.H @ z <= self.K + tol))


@dataclass
class MPQPSolution:
    """Regions found and build statistics (counts, seconds)."""

    regions: list[CriticalRegion]
    stats: dict[str, float]


def _lp_daqp(c: np.ndarray, G: np.ndarray, w: np.ndarray, n_eq_last: int = 0) -> tuple[bool, np.ndarray]:
    """min c'x s.t. G x <= w (last n_eq_last rows as equalities); daqp proximal LP, HiGHS fallback."""
    n = c.size
    sense = np.zeros(G.shape[0], dtype=np.intc)
    if n_eq_last:
        sense[-n_eq_last:] = 5
    lower = np.where(sense == 5, w, -_BIG)
    x, _, flag, _ = daqp.solve(np.zeros((n, n)), c, G, w, lower, sense, eps_prox=1e-2)
    if flag in (1, 2):
        xa = np.asarray(x, dtype=float)
        if np.all(G @ xa <= w + 1e-7) and (
            not n_eq_last or np.all(np.abs(G[-n_eq_last:] @ xa - w[-n_eq_last:]) <= 1e-7)
        ):
            return True, xa
    ub = G[: G.shape[0] - n_eq_last] if n_eq_last else G
    wb = w[: G.shape[0] - n_eq_last] if n_eq_last else w
    from scipy.optimize import linprog  # ~0.5 s of import (with scipy.linalg): only when DAQP failed

    res = linprog(
        c,
        A_ub=ub,
        b_ub=wb,
        A_eq=G[G.shape[0] - n_eq_last :] if n_eq_last else None,
        b_eq=w[G.shape[0] - n_eq_last :] if n_eq_last else None,
        bounds=[(None, None)] * n,
        method="highs",
    )
    if res.status != 0 or res.x is None:
        return False, np.zeros(n)
    return True, np.asarray(res.x, dtype=float)


def chebyshev(G: np.ndarray, w: np.ndarray, r_max: float = 1.0) -> tuple[np.ndarray, float]:
    """Chebyshev centre and radius of {x : G x <= w} (rows of unit norm); radius -1 when empty."""
    d = G.shape[1]
    nrm = np.linalg.norm(G, axis=1)
    Gl = np.vstack([np.hstack([G, nrm[:, None]]), np.eye(1, d + 1, d)])
    wl = np.concatenate([w, [r_max]])
    c = np.zeros(d + 1)
    c[-1] = -1.0
    ok, x = _lp_daqp(c, Gl, wl)
    if not ok:
        return np.zeros(d), -1.0
    return x[:d], float(x[d])


class _Explorer:
    """State of one mp-QP exploration in scaled coordinates."""

    def __init__(self, p: MPQP, tol_radius: float, step: float, max_regions: int) -> None:
        d = p.d
        self.p = p
        self.d = d
        self.mid = 0.5 * (p.lo + p.hi)
        self.half = 0.5 * (p.hi - p.lo)
        if np.any(self.half <= 0):
            raise ValueError("parameter box must have hi > lo in every dimension")
        D = np.diag(self.half)
        # scaled problem in xi
        self.F = p.F @ D
        self.c = p.c + p.F @ self.mid
        # normalise constraint rows by |A_i| (same solution, better conditioned)
        an = np.linalg.norm(p.A, axis=1)
        if np.any(an < 1e-14):
            raise ValueError("constraint rows without decision variables belong in the parameter set")
        self.A = p.A / an[:, None]
        self.b = (p.b + p.S @ self.mid) / an
        self.S = (p.S @ D) / an[:, None]
        self.eq = np.asarray(p.eq, dtype=bool)
        self.ineq_idx = np.flatnonzero(~self.eq)
        self.eq_idx = np.flatnonzero(self.eq)
        self.H = p.H
        self.L = np.linalg.cholesky(p.H)
        self.Hinv = np.linalg.inv(p.H)
        # parameter set rows in xi: box and extra rows
        rows = [np.eye(d), -np.eye(d)]
        rhs = [np.ones(d), np.ones(d)]
        if p.Az.size:
            Az = p.Az @ D
            bz = p.bz - p.Az @ self.mid
            nz = np.linalg.norm(Az, axis=1)
            if np.any(nz < 1e-12):
                raise ValueError("parameter-set rows Az must be nonzero")
            rows.append(Az / nz[:, None])
            rhs.append(bz / nz)
        self.Gz = np.vstack(rows)
        self.wz = np.concatenate(rhs)
        self.tol_radius = tol_radius
        self.step = step
        self.max_regions = max_regions
        self.sense = np.where(self.eq, 5, 0).astype(np.intc)
        self.regions: list[CriticalRegion] = []
        self.seen: set[tuple[int, ...]] = set()
        self.n_qp = 0
        self.n_lp = 0
        self.n_rejected = 0
        self.rng = np.random.default_rng(0)
        self._deep: np.ndarray | None = None
        self.deadline = math.inf

    # --- QP at a point -------------------------------------------------------------------------------
    def qp(self, xi: np.ndarray) -> tuple[int, ...] | None:
        """Working set (active inequality indices) of the QP at xi, or None when infeasible."""
        self.n_qp += 1
        f = self.F @ xi + self.c
        ub = self.b + self.S @ xi
        lb = np.where(self.eq, ub, -_BIG)
        U, _, flag, info = daqp.solve(self.H, f, self.A, ub, lb, self.sense)
        if flag != 1:
            return None
        lam = np.asarray(info["lam"], dtype=float)
        act = tuple(int(i) for i in self.ineq_idx if abs(lam[i]) > 1e-10)
        return act

    # --- region of an active set ---------------------------------------------------------------------
    def region(self, act: tuple[int, ...]) -> CriticalRegion | None:
        """Critical region of ``act`` in xi coordinates, reduced to its facets; None if lower-dimensional."""
        rows = np.concatenate([self.eq_idx, np.array(act, dtype=int)]).astype(int)
        Aa = self.A[rows]
        Hi = self.Hinv
        if rows.size:
            M = Aa @ Hi @ Aa.T
            if np.linalg.cond(M) > 1e12:
                return None
            Mi = np.linalg.inv(M)
            Ll = -Mi @ (self.S[rows] + Aa @ Hi @ self.F)
            ll = -Mi @ (self.b[rows] + Aa @ Hi @ self.c)
            K = -Hi @ (self.F + Aa.T @ Ll)
            k = -Hi @ (self.c + Aa.T @ ll)
        else:
            Ll = np.zeros((0, self.d))
            ll = np.zeros(0)
            K = -Hi @ self.F
            k = -Hi @ self.c
        inactive = np.setdiff1d(self.ineq_idx, np.array(act, dtype=int))
        G_p = self.A[inactive] @ K - self.S[inactive]
        w_p = self.b[inactive] - self.A[inactive] @ k
        n_eq = self.eq_idx.size
        G_d = -Ll[n_eq:]
        w_d = ll[n_eq:]
        G = np.vstack([G_p, G_d, self.Gz])
        w = np.concatenate([w_p, w_d, self.wz])
        nrm = np.linalg.norm(G, axis=1)
        small = nrm < 1e-12
        if np.any(w[small] < -1e-9):
            return None
        G, w, nrm = G[~small], w[~small], nrm[~small]
        G = G / nrm[:, None]
        w = w / nrm
        # rows that cannot bind inside the box [-1, 1]^d
        keep = np.abs(G).sum(axis=1) > w - 1e-12
        G, w = G[keep], w[keep]
        centre, radius = chebyshev(G, w)
        self.n_lp += 1
        if radius < self.tol_radius:
            return None
        Gf, wf = self._facets(G, w)
        Q = 0.5 * K.T @ self.H @ K + 0.5 * (self.F.T @ K + K.T @ self.F)
        fv = K.T @ self.H @ k + self.F.T @ k + K.T @ self.c
        g = float(0.5 * k @ self.H @ k + self.c @ k)
        return CriticalRegion(act, Gf, wf, K, k, Q, fv, g, centre, radius)

    def _facets(self, G: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of {G x <= w} that are facets (the facet's own Chebyshev ball has positive radius)."""
        keep = []
        # drop exact duplicates first
        _, uniq = np.unique(np.round(np.hstack([G, w[:, None]]), 12), axis=0, return_index=True)
        uniq = np.sort(uniq)
        G, w = G[uniq], w[uniq]
        for i in range(G.shape[0]):
            gi = G[i]
            others = np.ones(G.shape[0], dtype=bool)
            others[i] = False
            Go, wo = G[others], w[others]
            proj = np.sqrt(np.maximum(1.0 - (Go @ gi) ** 2, 0.0))
            Gl = np.vstack(
                [np.hstack([Go, proj[:, None]]), np.eye(1, self.d + 1, self.d), np.append(gi, 0.0)]
            )
            wl = np.concatenate([wo, [1.0], [w[i]]])
            c = np.zeros(self.d + 1)
            c[-1] = -1.0
            self.n_lp += 1
            ok, x = _lp_daqp(c, Gl, wl, n_eq_last=1)
            if ok and x[-1] > self.tol_radius:
                keep.append(i)
        return G[keep], w[keep]

    # --- exploration ---------------------------------------------------------------------------------
    def in_z(self, xi: np.ndarray) -> bool:
        return bool(np.all(self.Gz @ xi <= self.wz + 1e-12))

    def covered(self, pts: np.ndarray) -> np.ndarray:
        """For each row of pts (k, d): is it inside some region (tol 1e-9)?"""
        out = np.zeros(pts.shape[0], dtype=bool)
        if not self.regions:
            return out
        Hall = np.vstack([r.H for r in self.regions])
        Kall = np.concatenate([r.K for r in self.regions])
        ids = np.repeat(np.arange(len(self.regions)), [r.H.shape[0] for r in self.regions])
        for j0 in range(0, pts.shape[0], 64):
            P = pts[j0 : j0 + 64]
            viol = (Hall @ P.T > Kall[:, None] + 1e-9).astype(np.int32)
            cnt = np.zeros((len(self.regions), P.shape[0]), dtype=np.int32)
            np.add.at(cnt, ids, viol)
            out[j0 : j0 + 64] = np.any(cnt == 0, axis=0)
        return out

    def explore(self, seed: np.ndarray) -> None:
        """Facet-stepping from ``seed`` (a feasible point of Z)."""
        stack = [seed]
        nudged: set[bytes] = set()

        def depth_ok(x: np.ndarray) -> bool:
            key = np.round(x, 4).tobytes()
            if key in nudged:
                return False
            nudged.add(key)
            return True

        def rng_dir(d: int) -> np.ndarray:
            v = self.rng.normal(size=d)
            return np.asarray(v / np.linalg.norm(v))

        while stack and len(self.regions) < self.max_regions and time.process_time() < self.deadline:
            xi = stack.pop()
            act = self.qp(xi)
            if act is None or act in self.seen:
                continue
            reg = self.region(act)
            self.seen.add(act)
            if reg is None:
                # lower-dimensional (xi on a boundary, or a degenerate active set): nudge xi once
                self.n_rejected += 1
                if depth_ok(xi):
                    stack.append(xi + 1e-6 * rng_dir(self.d))
                continue
            self.regions.append(reg)
            for i in range(reg.H.shape[0]):
                pt = self._facet_point(reg, i)
                if pt is not None:
                    stack.append(pt)

    def _facet_point(self, reg: CriticalRegion, i: int) -> np.ndarray | None:
        """A point just outside facet i of ``reg`` (inside Z), or None when the facet lies on Z's boundary."""
        G, w = reg.H, reg.K
        gi = G[i]
        others = np.ones(G.shape[0], dtype=bool)
        others[i] = False
        Go, wo = G[others], w[others]
        proj = np.sqrt(np.maximum(1.0 - (Go @ gi) ** 2, 0.0))
        Gl = np.vstack([np.hstack([Go, proj[:, None]]), np.eye(1, self.d + 1, self.d), np.append(gi, 0.0)])
        wl = np.concatenate([wo, [1.0], [w[i]]])
        c = np.zeros(self.d + 1)
        c[-1] = -1.0
        self.n_lp += 1
        ok, x = _lp_daqp(c, Gl, wl, n_eq_last=1)
        if not ok:
            return None
        eps = min(self.step, 0.5 * max(x[-1], self.tol_radius))
        pt = x[: self.d] + max(eps, 10 * self.tol_radius) * gi
        if not self.in_z(pt):
            return None  # the facet lies on the boundary of Z
        return pt

    def sample(self, rng: np.random.Generator, n: int) -> list[np.ndarray]:
        """Random points of Z: half uniform (rejection from the box), half inside the QP's feasible set.

        Feasible points: the deepest point of {(xi, U) feasible} moved a random fraction towards a vertex
        of that set in a random direction (one LP each), so thin feasible sets (docking) get samples too.
        """
        out: list[np.ndarray] = []
        for _ in range(50 * n):
            if len(out) >= n // 2:
                break
            xi = rng.uniform(-1.0, 1.0, self.d)
            if self.in_z(xi):
                out.append(xi)
        deep = self.deep_point()
        if deep is None:
            return out
        out.append(deep)
        d, nu = self.d, self.p.nu
        G, w, n_eq = self._joint()
        for _ in range(n - len(out)):
            c = np.zeros(d + nu + 1)
            c[:d] = rng.normal(size=d)
            self.n_lp += 1
            ok, x = _lp_daqp(c, G, w, n_eq_last=n_eq)
            if ok:
                out.append(deep + rng.uniform(0.0, 1.0) * (x[:d] - deep))
        return out

    def _joint(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Rows of the joint set in (xi, U, t): A U - S xi + t <= b, Gz xi + t <= wz, t <= 1, equalities last."""
        d, nu = self.d, self.p.nu
        ineq, eq = self.ineq_idx, self.eq_idx
        G1 = np.hstack([-self.S[ineq], self.A[ineq], np.ones((ineq.size, 1))])
        G2 = np.hstack([self.Gz, np.zeros((self.Gz.shape[0], nu)), np.ones((self.Gz.shape[0], 1))])
        G3 = np.eye(1, d + nu + 1, d + nu)
        G4 = np.hstack([-self.S[eq], self.A[eq], np.zeros((eq.size, 1))])
        G = np.vstack([G1, G2, G3, G4])
        w = np.concatenate([self.b[ineq], self.wz, [1.0], self.b[eq]])
        return G, w, int(eq.size)

    def deep_point(self) -> np.ndarray | None:
        """xi of the point of the joint feasible set with the largest common slack (None if infeasible)."""
        if self._deep is not None:
            return self._deep if self._deep.size else None
        G, w, n_eq = self._joint()
        c = np.zeros(G.shape[1])
        c[-1] = -1.0
        self.n_lp += 1
        ok, x = _lp_daqp(c, G, w, n_eq_last=n_eq)
        self._deep = x[: self.d] if ok and x[-1] > 0 else np.zeros(0)
        return self._deep if self._deep.size else None


def _to_z(ex: _Explorer, r: CriticalRegion) -> CriticalRegion:
    """Map a region from xi back to z = mid + half * xi."""
    Dinv = 1.0 / ex.half
    H = r.H * Dinv[None, :]
    K = r.K + H @ ex.mid
    n = np.linalg.norm(H, axis=1)
    H, K = H / n[:, None], K / n
    Fu = r.Fu * Dinv[None, :]
    Gu = r.Gu - Fu @ ex.mid
    Q = r.Q * np.outer(Dinv, Dinv)
    f = Dinv * r.f - 2.0 * Q @ ex.mid
    g = r.g + float(ex.mid @ Q @ ex.mid) - float((Dinv * r.f) @ ex.mid)
    centre = ex.mid + ex.half * r.centre
    return CriticalRegion(r.active, H, K, Fu, Gu, Q, f, g, centre, r.radius)


def solve_mpqp(
    p: MPQP,
    *,
    seed: int = 0,
    n_seeds: int = 20,
    n_check: int = 2000,
    max_rounds: int = 20,
    tol_radius: float = 1e-7,
    step: float = 1e-5,
    max_regions: int = 200_000,
    max_seconds: float = math.inf,
) -> MPQPSolution:
    """Explore the critical regions of ``p``; regions in z coordinates (radius in scaled units).

    ``n_check`` random points per hole-filling round; the exploration stops when a round finds no
    feasible uncovered point (or after ``max_rounds`` rounds, ``max_regions`` regions or ``max_seconds`` of CPU time).
    Stats: regions, qps, lps, rounds, holes (uncovered feasible points found in the last round),
    complete (1 when the last round found no hole within the limits), seconds.
    """
    t0 = time.perf_counter()
    ex = _Explorer(p, tol_radius, step, max_regions)
    c0 = time.process_time()
    ex.deadline = c0 + max_seconds
    rng = np.random.default_rng(seed)
    for xi in ex.sample(rng, 2 * n_seeds):
        if ex.qp(xi) is not None and not ex.covered(xi[None, :])[0]:
            ex.explore(xi)
    rounds = 0
    holes = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007 - rounds reported
        pts = [xi for xi in ex.sample(rng, n_check) if ex.qp(xi) is not None]
        holes = 0
        if pts:
            P = np.array(pts)
            cov = ex.covered(P)
            for j in np.flatnonzero(~cov):
                if j and ex.covered(P[j : j + 1])[0]:
                    continue  # filled meanwhile
                holes += 1
                ex.explore(P[j])
        if holes == 0 or len(ex.regions) >= max_regions or time.process_time() > ex.deadline:
            break
    regions = [_to_z(ex, r) for r in ex.regions]
    stats = {
        "regions": float(len(regions)),
        "qps": float(ex.n_qp),
        "lps": float(ex.n_lp),
        "rejected": float(ex.n_rejected),
        "rounds": float(rounds),
        "holes_last_round": float(holes),
        "complete": float(
            holes == 0 and time.process_time() <= ex.deadline and len(ex.regions) < max_regions
        ),
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - c0,
    }
    if not math.isfinite(stats["seconds"]):
        stats["seconds"] = -1.0
    return MPQPSolution(regions, stats)
