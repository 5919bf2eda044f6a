"""Compiled explicit-law evaluation: parameters, search-tree descent, exact region test, Algorithm 1.

One call per subsystem and control step, from v = [x0; vec(mref)] to u0, so that the per-step time is
the compiled work plus one dispatch, not dozens of numpy calls (a numpy call costs ~1 us, which alone
exceeded the 50 us budget). numba compiles it on first use and caches the machine code beside this file.
The result equals :func:`controllers.hybrid.explicit.table_traversal`'s: the trees only choose which
regions to test, the test and the comparison loop are Algorithm 1's (hits in table order, minimum
cost, tie-break on u' R_p u within TIE_TOL).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

STATUS_OFF_MANIFOLD = -1  # the reference is not on the table's manifold: the table cannot answer
STATUS_NO_REGION = 0
STATUS_OK = 1


@dataclass
class KernelTable:
    """Contiguous arrays of one table in the kernel's layout (see :func:`pack`)."""

    Zv: np.ndarray  # (d, nv): zeta = Zv v
    Tt: np.ndarray  # (t, nv): theta = T' (v - v_c)
    v_c: np.ndarray  # (nv,)
    Hc: np.ndarray  # (rows, d): region r's rows are Hc[ptr[r]:ptr[r + 1]]
    Kc: np.ndarray  # (rows,)
    ptr: np.ndarray  # (n + 1,)
    law: (
        np.ndarray
    )  # (n, 2 + d + d*d): G0, g, F0 (d), f (d), Q (d*d) - u0 = F0 zeta + G0, cost zeta'Q zeta + f'zeta + g
    part: np.ndarray  # (n,) partition of each region
    seq: np.ndarray  # (S, 1 + t + t*t): y0, y (t), Y (t*t) - parameter-only cost per partition
    roots: np.ndarray
    plane: np.ndarray
    child: np.ndarray
    leaf_ptr: np.ndarray
    leaf_ids: np.ndarray
    screen: np.ndarray
    hits: np.ndarray  # (n_partitions * max leaf,) scratch: ids of the regions holding the parameter
    u_max: float
    R_p: float


@numba.njit(cache=True, fastmath=False, boundscheck=False)
def evaluate(  # the table's arrays one by one: a call with plain arrays dispatches fastest
    v: np.ndarray,
    part_sel: int,
    u_prev: float,
    Zv: np.ndarray,
    Tt: np.ndarray,
    v_c: np.ndarray,
    Hc: np.ndarray,
    Kc: np.ndarray,
    ptr: np.ndarray,
    law: np.ndarray,
    part: np.ndarray,
    seq: np.ndarray,
    roots: np.ndarray,
    plane: np.ndarray,
    child: np.ndarray,
    leaf_ptr: np.ndarray,
    leaf_ids: np.ndarray,
    screen: np.ndarray,
    hits: np.ndarray,
    u_max: float,
    R_p: float,
    inside_tol: float,
    tie_tol: float,
    manifold_tol: float,
) -> tuple[float, int, int, int]:
    """(u0, status, region, number of hits); hits[:n] are the regions holding the parameter, in order.

    ``part_sel``: the one partition to search, or -1 for all (the controller's sequence choice)."""
    d = Zv.shape[0]
    t = Tt.shape[0]
    n_screen = screen.shape[0] // max(leaf_ids.shape[0], 1)
    nv = v.shape[0]
    zeta = np.empty(d)
    for i in range(d):
        s = 0.0
        for j in range(nv):
            s += Zv[i, j] * v[j]
        zeta[i] = s
    theta = np.empty(t)
    dd = 0.0
    for j in range(nv):
        dj = v[j] - v_c[j]
        dd += dj * dj
    tt = 0.0
    for i in range(t):
        s = 0.0
        for j in range(nv):
            s += Tt[i, j] * (v[j] - v_c[j])
        theta[i] = s
        tt += s * s
    lim = manifold_tol * (1.0 + dd)
    if dd - tt > lim * lim + 1e-12:  # |d - T theta|^2 = |d|^2 - |theta|^2 (T orthonormal)
        return u_prev, -1, -1, 0
    n_parts = roots.shape[0]
    p0, p1 = (0, n_parts) if part_sel < 0 else (part_sel, part_sel + 1)
    nh = 0
    for p in range(p0, p1):
        c = roots[p]
        while c >= 0:
            s = 0.0
            for i in range(d):
                s += plane[c, i] * zeta[i]
            c = child[c, 0] if s <= plane[c, d] else child[c, 1]
        lf = -c - 1
        for j in range(leaf_ptr[lf], leaf_ptr[lf + 1]):
            inside = True
            for q in range(j * n_screen, (j + 1) * n_screen):
                s = -screen[q, d]
                for i in range(d):
                    s += screen[q, i] * zeta[i]
                if s > inside_tol:
                    inside = False
                    break
            if not inside:
                continue
            r = leaf_ids[j]
            for k in range(ptr[r], ptr[r + 1]):
                s = -Kc[k]
                for i in range(d):
                    s += Hc[k, i] * zeta[i]
                if s > inside_tol:
                    inside = False
                    break
            if inside:
                hits[nh] = r
                nh += 1
    if nh == 0:
        return u_prev, 0, -1, 0
    # Algorithm 1's comparison over the hits in table order (partitions are contiguous id ranges and
    # leaves are sorted, so hits are already in order)
    J_min = np.inf
    u_opt = u_prev
    best = -1
    for h in range(nh):
        r = hits[h]
        s = seq[part[r]]
        J = s[0]
        for i in range(t):
            J += s[1 + i] * theta[i]
            acc = 0.0
            for j in range(t):
                acc += s[1 + t + i * t + j] * theta[j]
            J += theta[i] * acc
        L = law[r]
        u = L[0]
        J += L[1]
        for i in range(d):
            u += L[2 + i] * zeta[i]
            J += L[2 + d + i] * zeta[i]
            acc = 0.0
            for j in range(d):
                acc += L[2 + 2 * d + i * d + j] * zeta[j]
            J += zeta[i] * acc
        tie = tie_tol * (1.0 + abs(J))
        if J < J_min - tie:  # noqa: SIM300, SIM114 - Algorithm 1 as printed
            J_min, u_opt, best = J, u, r
        elif abs(J - J_min) <= tie and u * R_p * u <= u_opt * R_p * u_opt:
            J_min, u_opt, best = J, u, r
    return min(max(u_opt, -u_max), u_max), 1, best, nh


def run(
    k: KernelTable,
    v: np.ndarray,
    part: int,
    u_prev: float,
    inside_tol: float,
    tie_tol: float,
    manifold_tol: float,
) -> tuple[float, int, int, int]:
    """:func:`evaluate` on the arrays of ``k``."""
    return evaluate(  # type: ignore[no-any-return]
        v,
        part,
        u_prev,
        k.Zv,
        k.Tt,
        k.v_c,
        k.Hc,
        k.Kc,
        k.ptr,
        k.law,
        k.part,
        k.seq,
        k.roots,
        k.plane,
        k.child,
        k.leaf_ptr,
        k.leaf_ids,
        k.screen,
        k.hits,
        k.u_max,
        k.R_p,
        inside_tol,
        tie_tol,
        manifold_tol,
    )


def pack(
    Zv: np.ndarray,
    T: np.ndarray,
    v_c: np.ndarray,
    Hc: np.ndarray,
    Kc: np.ndarray,
    ptr: np.ndarray,
    FU0: np.ndarray,
    GU0: np.ndarray,
    Qz: np.ndarray,
    fz: np.ndarray,
    gz: np.ndarray,
    part: np.ndarray,
    Y: np.ndarray,
    y: np.ndarray,
    y0: np.ndarray,
    trees: object,
    u_max: float,
    R_p: float,
) -> KernelTable:
    """The kernel's arrays of one table (padded rows, one law/cost row per region, one cost row per
    partition); ``trees`` is a :class:`controllers.hybrid.search_tree.SearchTrees`."""
    n, d = ptr.size - 1, Hc.shape[1]
    law = np.hstack(
        [GU0.reshape(n, 1), gz.reshape(n, 1), FU0.reshape(n, d), fz.reshape(n, d), Qz.reshape(n, d * d)]
    )
    S, t = Y.shape[0], Y.shape[1]
    seq = np.hstack([y0.reshape(S, 1), y.reshape(S, t), Y.reshape(S, t * t)])
    leaf_ptr = trees.leaf_ptr  # type: ignore[attr-defined]
    leaf_ids = np.asarray(trees.leaf_ids, dtype=np.int64)  # type: ignore[attr-defined]
    rows = (ptr[leaf_ids][:, None] + np.asarray(trees.screen, dtype=np.int64)).ravel()  # type: ignore[attr-defined]
    screen = np.hstack([Hc[rows], Kc[rows, None]]) if rows.size else np.zeros((0, d + 1))
    max_leaf = int(np.diff(leaf_ptr).max()) if leaf_ptr.size > 1 else 0
    return KernelTable(
        Zv=np.ascontiguousarray(Zv, dtype=float),
        Tt=np.ascontiguousarray(T.T, dtype=float),
        v_c=np.ascontiguousarray(v_c, dtype=float),
        Hc=np.ascontiguousarray(Hc, dtype=float),
        Kc=np.ascontiguousarray(Kc, dtype=float),
        ptr=np.ascontiguousarray(ptr, dtype=np.int64),
        law=np.ascontiguousarray(law),
        part=np.ascontiguousarray(part, dtype=np.int64),
        seq=np.ascontiguousarray(seq),
        roots=np.ascontiguousarray(trees.roots, dtype=np.int64),  # type: ignore[attr-defined]
        plane=np.ascontiguousarray(trees.plane, dtype=float),  # type: ignore[attr-defined]
        child=np.ascontiguousarray(trees.child, dtype=np.int64),  # type: ignore[attr-defined]
        leaf_ptr=np.ascontiguousarray(leaf_ptr, dtype=np.int64),
        leaf_ids=leaf_ids,
        screen=np.ascontiguousarray(screen),
        hits=np.zeros(max(1, S * max_leaf), dtype=np.int64),
        u_max=float(u_max),
        R_p=float(R_p),
    )
