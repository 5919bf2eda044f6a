"""Compiled explicit-law evaluation: parameters, search-tree descent, exact region test, Algorithm 1.

One call per subsystem and control step, from (x0, mref) to u0, so that the per-step time is the
compiled work plus one dispatch, not dozens of numpy calls (a numpy call costs ~1 us). numba compiles
it on first use and caches the machine code on disk beside this file (``cache=True``), so a controller
process loads it instead of compiling it per run.

Why the table is two flat buffers: numba's dispatch unboxes and type-checks every argument, and the
kernel's 24 arguments (one per array) cost ~2 us of a 6 us lat/alt step. The arrays now live in one
float64 and one int64 buffer (``KernelTable.F``, ``KernelTable.I``; offsets in their first words, see
:func:`pack`) and the reference arrays go in as they are (no concatenation into v): 10 arguments.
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

__all__ = ["KernelTable", "STATUS_NO_REGION", "STATUS_OFF_MANIFOLD", "STATUS_OK", "evaluate", "pack", "run"]

# int header of I: dimensions, then the offset of each array (floats in F, ints in I)
_I_D, _I_T, _I_NV, _I_NSCREEN, _I_NPARTS = 0, 1, 2, 3, 4
_F_FIELDS = ("Zv", "Tt", "v_c", "Hc", "Kc", "law", "seq", "plane", "screen")
_I_FIELDS = ("ptr", "part", "roots", "child", "leaf_ptr", "leaf_ids", "seq_index")
_I_HDR = 5 + len(_F_FIELDS) + len(_I_FIELDS)
_F_HDR = 5  # u_max, R_p, inside_tol, tie_tol, manifold_tol
_EMPTY3 = np.zeros((0, 0, 0))
_EMPTY2 = np.zeros((0, 0))
_EMPTY1 = np.zeros(0)


@dataclass
class KernelTable:
    """One table in the kernel's layout: the packed buffers and, as views into them, each array."""

    F: np.ndarray  # float64: header (u_max, R_p, tolerances), then the float arrays below
    I: np.ndarray  # int64: header (dimensions, offsets), then the int arrays below
    Zv: np.ndarray  # (d, nv): zeta = Zv v
    Tt: np.ndarray  # (t, nv): theta = T' (v - v_c)
    v_c: np.ndarray  # (nv,)
    Hc: np.ndarray  # (rows, d): region r's rows are Hc[ptr[r]:ptr[r + 1]]
    Kc: np.ndarray  # (rows,)
    # (n, 2 + d + d*d): G0, g, F0 (d), f (d), Q (d*d) - u0 = F0 zeta + G0, cost zeta'Q zeta + f'zeta + g
    law: np.ndarray
    seq: np.ndarray  # (S, 1 + t + t*t): y0, y (t), Y (t*t) - parameter-only cost per partition
    plane: np.ndarray  # (nodes, d + 1)
    screen: np.ndarray  # (leaf entries * N_SCREEN, d + 1): the rows tested first, copied for locality
    ptr: np.ndarray
    part: np.ndarray  # (n,) partition of each region
    roots: np.ndarray
    child: np.ndarray  # (nodes, 2)
    leaf_ptr: np.ndarray
    leaf_ids: np.ndarray
    seq_index: np.ndarray  # (S,) mode-sequence index of each partition
    hits: np.ndarray  # (n_partitions * max leaf,) scratch: ids of the regions holding the parameter
    u_max: float
    R_p: float


@numba.njit(cache=True, fastmath=False, boundscheck=False)
def evaluate(
    x0: np.ndarray,
    y_ref: np.ndarray,
    u_ref: np.ndarray,
    x_term: np.ndarray,
    p: np.ndarray,
    part_sel: int,
    u_prev: float,
    F: np.ndarray,
    I: np.ndarray,
    hits: np.ndarray,
) -> tuple[float, int, int, int, int]:
    """(u0, status, region, number of hits, sequence index); hits[:n] are the regions holding the
    parameter v = [x0; y_ref; u_ref; x_term; p] (each flattened; a caller with v in hand passes it as x0
    and empty arrays for the rest), in order.

    ``part_sel``: the one partition to search, or -1 for all (the controller's sequence choice)."""
    d, t, nv, n_screen, n_parts = I[0], I[1], I[2], I[3], I[4]
    oZv, oTt, ovc, oHc, oKc, olaw, oseq, oplane, oscreen = (
        I[5],
        I[6],
        I[7],
        I[8],
        I[9],
        I[10],
        I[11],
        I[12],
        I[13],
    )
    optr, opart, oroots, ochild, oleaf_ptr, oleaf_ids, oseq_index = (
        I[14],
        I[15],
        I[16],
        I[17],
        I[18],
        I[19],
        I[20],
    )
    u_max, R_p, inside_tol, tie_tol, manifold_tol = F[0], F[1], F[2], F[3], F[4]
    v = np.empty(nv)
    k = 0
    for i in range(x0.shape[0]):
        v[k] = x0[i]
        k += 1
    for a in range(y_ref.shape[0]):
        for b in range(y_ref.shape[1]):
            for c in range(y_ref.shape[2]):
                v[k] = y_ref[a, b, c]
                k += 1
    for a in range(u_ref.shape[0]):
        for b in range(u_ref.shape[1]):
            v[k] = u_ref[a, b]
            k += 1
    for a in range(x_term.shape[0]):
        for b in range(x_term.shape[1]):
            v[k] = x_term[a, b]
            k += 1
    for i in range(p.shape[0]):
        v[k] = p[i]
        k += 1
    zeta = np.empty(d)
    for i in range(d):
        s = 0.0
        for j in range(nv):
            s += F[oZv + i * nv + j] * v[j]
        zeta[i] = s
    theta = np.empty(t)
    dd = 0.0
    for j in range(nv):
        dj = v[j] - F[ovc + j]
        dd += dj * dj
    tt = 0.0
    for i in range(t):
        s = 0.0
        for j in range(nv):
            s += F[oTt + i * nv + j] * (v[j] - F[ovc + j])
        theta[i] = s
        tt += s * s
    lim = manifold_tol * (1.0 + dd)
    if dd - tt > lim * lim + 1e-12:  # |d - T theta|^2 = |d|^2 - |theta|^2 (T orthonormal)
        return u_prev, -1, -1, 0, -1
    p0, p1 = (0, n_parts) if part_sel < 0 else (part_sel, part_sel + 1)
    nh = 0
    for pp in range(p0, p1):
        c = I[oroots + pp]
        while c >= 0:
            s = 0.0
            q0 = oplane + c * (d + 1)
            for i in range(d):
                s += F[q0 + i] * zeta[i]
            c = I[ochild + 2 * c] if s <= F[q0 + d] else I[ochild + 2 * c + 1]
        lf = -c - 1
        for j in range(I[oleaf_ptr + lf], I[oleaf_ptr + lf + 1]):
            inside = True
            for q in range(j * n_screen, (j + 1) * n_screen):
                q0 = oscreen + q * (d + 1)
                s = -F[q0 + d]
                for i in range(d):
                    s += F[q0 + i] * zeta[i]
                if s > inside_tol:
                    inside = False
                    break
            if not inside:
                continue
            r = I[oleaf_ids + j]
            for kk in range(I[optr + r], I[optr + r + 1]):
                s = -F[oKc + kk]
                q0 = oHc + kk * d
                for i in range(d):
                    s += F[q0 + i] * zeta[i]
                if s > inside_tol:
                    inside = False
                    break
            if inside:
                hits[nh] = r
                nh += 1
    if nh == 0:
        return u_prev, 0, -1, 0, -1
    # Algorithm 1's comparison over the hits in table order (partitions are contiguous id ranges and
    # leaves are sorted, so hits are already in order)
    J_min = np.inf
    u_opt = u_prev
    best = -1
    nl = 2 + 2 * d + d * d  # law row: G0, g, F0 (d), f (d), Q (d*d)
    ns = 1 + t + t * t
    for h in range(nh):
        r = hits[h]
        s0 = oseq + I[opart + r] * ns
        J = F[s0]
        for i in range(t):
            J += F[s0 + 1 + i] * theta[i]
            acc = 0.0
            for j in range(t):
                acc += F[s0 + 1 + t + i * t + j] * theta[j]
            J += theta[i] * acc
        L0 = olaw + r * nl
        u = F[L0]
        J += F[L0 + 1]
        for i in range(d):
            u += F[L0 + 2 + i] * zeta[i]
            J += F[L0 + 2 + d + i] * zeta[i]
            acc = 0.0
            for j in range(d):
                acc += F[L0 + 2 + 2 * d + i * d + j] * zeta[j]
            J += zeta[i] * acc
        tie = tie_tol * (1.0 + abs(J))
        if J < J_min - tie:  # noqa: SIM300, SIM114 - Algorithm 1 as printed
            J_min, u_opt, best = J, u, r
        elif abs(J - J_min) <= tie and u * R_p * u <= u_opt * R_p * u_opt:
            J_min, u_opt, best = J, u, r
    return min(max(u_opt, -u_max), u_max), 1, best, nh, I[oseq_index + I[opart + best]]


def run(k: KernelTable, v: np.ndarray, part: int, u_prev: float) -> tuple[float, int, int, int, int]:
    """:func:`evaluate` at the raw parameter v = [x0; vec(mref)]."""
    return evaluate(v, _EMPTY3, _EMPTY2, _EMPTY2, _EMPTY1, part, u_prev, k.F, k.I, k.hits)  # type: ignore[no-any-return]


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
    seq_index: np.ndarray,
    trees: object,
    u_max: float,
    R_p: float,
    tolerances: tuple[float, float, float],
) -> KernelTable:
    """The kernel's buffers of one table (one law/cost row per region, one cost row per partition);
    ``trees`` is a :class:`controllers.hybrid.search_tree.SearchTrees`, ``tolerances`` (inside, tie,
    manifold) those of explicit.py."""
    n, d = ptr.size - 1, Hc.shape[1]
    law = np.hstack(
        [GU0.reshape(n, 1), gz.reshape(n, 1), FU0.reshape(n, d), fz.reshape(n, d), Qz.reshape(n, d * d)]
    )
    S, t = Y.shape[0], Y.shape[1]
    seq = np.hstack([y0.reshape(S, 1), y.reshape(S, t), Y.reshape(S, t * t)])
    leaf_ptr = np.asarray(trees.leaf_ptr, dtype=np.int64)  # type: ignore[attr-defined]
    leaf_ids = np.asarray(trees.leaf_ids, dtype=np.int64)  # type: ignore[attr-defined]
    scr = np.asarray(trees.screen, dtype=np.int64)  # type: ignore[attr-defined]
    n_screen = scr.shape[1] if scr.ndim == 2 else 0
    rows = (ptr[leaf_ids][:, None] + scr).ravel()
    screen = np.hstack([Hc[rows], Kc[rows, None]]) if rows.size else np.zeros((0, d + 1))
    max_leaf = int(np.diff(leaf_ptr).max()) if leaf_ptr.size > 1 else 0
    farr = {
        "Zv": Zv, "Tt": T.T, "v_c": v_c, "Hc": Hc, "Kc": Kc, "law": law, "seq": seq,
        "plane": trees.plane, "screen": screen,  # type: ignore[attr-defined]
    }  # fmt: skip
    iarr = {
        "ptr": ptr, "part": part, "roots": trees.roots, "child": trees.child,  # type: ignore[attr-defined]
        "leaf_ptr": leaf_ptr, "leaf_ids": leaf_ids, "seq_index": seq_index,
    }  # fmt: skip
    foff, ioff = [], []
    nf, ni = _F_HDR, _I_HDR
    for name in _F_FIELDS:
        foff.append(nf)
        nf += np.asarray(farr[name]).size
    for name in _I_FIELDS:
        ioff.append(ni)
        ni += np.asarray(iarr[name]).size
    F = np.empty(nf)
    I = np.empty(ni, dtype=np.int64)
    F[:_F_HDR] = (u_max, R_p, *tolerances)
    I[:5] = (d, t, Zv.shape[1], n_screen, int(np.asarray(trees.roots).size))  # type: ignore[attr-defined]
    I[5 : 5 + len(_F_FIELDS)] = foff
    I[5 + len(_F_FIELDS) : _I_HDR] = ioff
    views: dict[str, np.ndarray] = {}
    for name, o in zip(_F_FIELDS, foff, strict=True):
        a = np.asarray(farr[name], dtype=float)
        F[o : o + a.size] = a.ravel()
        views[name] = F[o : o + a.size].reshape(a.shape)
    for name, o in zip(_I_FIELDS, ioff, strict=True):
        a = np.asarray(iarr[name], dtype=np.int64)
        I[o : o + a.size] = a.ravel()
        views[name] = I[o : o + a.size].reshape(a.shape)
    return KernelTable(
        F=F,
        I=I,
        hits=np.zeros(max(1, S * max_leaf), dtype=np.int64),
        u_max=float(u_max),
        R_p=float(R_p),
        **views,
    )
