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

from controllers.hybrid.search_tree import LeafFilters, SearchTrees

STATUS_OFF_MANIFOLD = -1  # the reference is not on the table's manifold: the table cannot answer
STATUS_NO_REGION = 0
STATUS_OK = 1

__all__ = ["KernelTable", "STATUS_NO_REGION", "STATUS_OFF_MANIFOLD", "STATUS_OK", "evaluate", "pack", "run"]

# int header of I: dimensions, then the offset of each array (floats in F, ints in I)
_F_FIELDS = (
    "zval",
    "Tt",
    "v_c",
    "Hc",
    "Kc",
    "law",
    "seq",
    "plane",
    "screen",
    "fdir",
    "flo",
    "fhi",
    "fpm",
    "pdir",
    "plo",
    "phi",
)
_I_FIELDS = ("ptr", "part", "roots", "child", "leaf_ptr", "leaf_ids", "seq_index", "zptr", "zidx")
_N_DIMS = 7  # d, t, nv, n_screen, n_partitions, partition directions, leaf directions
_I_HDR = _N_DIMS + len(_F_FIELDS) + len(_I_FIELDS)
_F_HDR = 5  # u_max, R_p, inside_tol, tie_tol, manifold_tol
_EMPTY3 = np.zeros((0, 0, 0))
_EMPTY2 = np.zeros((0, 0))
_EMPTY1 = np.zeros(0)


@dataclass
class KernelTable:
    """One table in the kernel's layout: the packed buffers and, as views into them, each array."""

    F: np.ndarray  # float64: header (u_max, R_p, tolerances), then the float arrays below
    I: np.ndarray  # int64: header (dimensions, offsets), then the int arrays below
    Zv: np.ndarray  # (d, nv): zeta = Zv v (the kernel uses its nonzeros: zval, zidx, zptr by row)
    zval: np.ndarray
    zidx: np.ndarray
    zptr: np.ndarray
    Tt: np.ndarray  # (t, nv): theta = T' (v - v_c)
    v_c: np.ndarray  # (nv,)
    Hc: np.ndarray  # (rows, d): region r's rows are Hc[ptr[r]:ptr[r + 1]]
    Kc: np.ndarray  # (rows,)
    # (n, 2 + 2d + d(d-1)/2... see pack): G0, g, F0 (d), then per row i f_i and the upper triangle of the
    # symmetric Q (off-diagonals doubled) - u0 = F0 zeta + G0, cost zeta'Q zeta + f'zeta + g
    law: np.ndarray
    seq: (
        np.ndarray
    )  # (S, 1 + t + t(t+1)/2): y0, y (t), Y's upper triangle - parameter-only cost per partition
    plane: np.ndarray  # (nodes, d + 1)
    screen: np.ndarray  # (leaf entries * N_SCREEN, d + 1): the rows tested first, copied for locality
    screen_row: np.ndarray  # (leaf entries, N_SCREEN): those rows' numbers in Hc
    fdir: np.ndarray  # (leaves * K, d): each leaf's K filter directions (search_tree.LeafFilters)
    flo: np.ndarray  # (leaf entries, K): the entry's region's intervals along them; sorted by flo[:, 0]
    fhi: np.ndarray
    fpm: np.ndarray  # running maximum of fhi[:, 0] within the leaf (the backward scan stops below it)
    pdir: np.ndarray  # (S * N_PART_DIRS, d): partition bounds
    plo: np.ndarray
    phi: np.ndarray
    ptr: np.ndarray
    part: np.ndarray  # (n,) partition of each region
    roots: np.ndarray
    child: np.ndarray  # (nodes, 2)
    leaf_ptr: np.ndarray
    leaf_ids: np.ndarray  # the leaf entries' regions, within each leaf in the order of flo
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
    and empty arrays for the rest), in table order.

    ``part_sel``: the one partition to search, or -1 for all (the controller's sequence choice).
    Per partition: its bounds (skip when outside), the tree descent, then the leaf's entries whose
    filter intervals hold the parameter (binary search on the sorted lower ends along the first
    direction, backward scan while the running maximum of the upper ends reaches it, then the other
    directions' intervals), each through its screening rows and its exact region test; a leaf's hits
    are sorted by region, so hits come in table order."""
    d, t, nv, n_screen, n_parts, n_pd, n_fd = I[0], I[1], I[2], I[3], I[4], I[5], I[6]
    ozval, oTt, ovc, oHc, oKc, olaw, oseq, oplane = I[7], I[8], I[9], I[10], I[11], I[12], I[13], I[14]
    oscreen, ofdir, oflo, ofhi, ofpm, opdir, oplo, ophi = (
        I[15],
        I[16],
        I[17],
        I[18],
        I[19],
        I[20],
        I[21],
        I[22],
    )
    optr, opart, oroots, ochild, oleaf_ptr, oleaf_ids, oseq_index, ozptr, ozidx = (
        I[23], I[24], I[25], I[26], I[27], I[28], I[29], I[30], I[31]
    )  # fmt: skip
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
        for q in range(I[ozptr + i], I[ozptr + i + 1]):
            s += F[ozval + q] * v[I[ozidx + q]]
        zeta[i] = s
    dv = np.empty(nv)
    dd = 0.0
    for j in range(nv):
        dj = v[j] - F[ovc + j]
        dv[j] = dj
        dd += dj * dj
    theta = np.empty(t)
    tt = 0.0
    n4 = nv - nv % 4
    for i in range(t):  # four partial sums (the C kernel's order): independent, so they pipeline
        q0 = oTt + i * nv
        s_0 = s_1 = s_2 = s_3 = 0.0
        for j in range(0, n4, 4):
            s_0 += F[q0 + j] * dv[j]
            s_1 += F[q0 + j + 1] * dv[j + 1]
            s_2 += F[q0 + j + 2] * dv[j + 2]
            s_3 += F[q0 + j + 3] * dv[j + 3]
        for j in range(n4, nv):
            s_0 += F[q0 + j] * dv[j]
        s = (s_0 + s_1) + (s_2 + s_3)
        theta[i] = s
        tt += s * s
    lim = manifold_tol * (1.0 + dd)
    # |d - T theta|^2 = |d|^2 - |theta|^2 (T orthonormal); a non-finite v is off the manifold too
    if dd - tt > lim * lim + 1e-12 or not dd < np.inf:
        return u_prev, -1, -1, 0, -1
    p0, p1 = (0, n_parts) if part_sel < 0 else (part_sel, part_sel + 1)
    nh = 0
    fs = np.empty(n_fd)
    for pp in range(p0, p1):
        outside = False
        for m in range(n_pd):
            q0 = opdir + (pp * n_pd + m) * d
            s = 0.0
            for i in range(d):
                s += F[q0 + i] * zeta[i]
            if s < F[oplo + pp * n_pd + m] or s > F[ophi + pp * n_pd + m]:
                outside = True
                break
        if outside:
            continue
        c = I[oroots + pp]
        while c >= 0:
            s = 0.0
            q0 = oplane + c * (d + 1)
            for i in range(d):
                s += F[q0 + i] * zeta[i]
            c = I[ochild + 2 * c] if s <= F[q0 + d] else I[ochild + 2 * c + 1]
        lf = -c - 1
        e0, e1 = I[oleaf_ptr + lf], I[oleaf_ptr + lf + 1]
        for m in range(n_fd):
            s = 0.0
            q0 = ofdir + (lf * n_fd + m) * d
            for i in range(d):
                s += F[q0 + i] * zeta[i]
            fs[m] = s
        s0 = fs[0]
        lo, hi = e0, e1  # first entry whose interval starts above s0
        while lo < hi:
            mid = (lo + hi) // 2
            if F[oflo + mid * n_fd] <= s0:
                lo = mid + 1
            else:
                hi = mid
        h0 = nh
        j = lo - 1
        while j >= e0 and F[ofpm + j] >= s0:
            inside = F[ofhi + j * n_fd] >= s0
            for m in range(1, n_fd):
                if inside and (F[oflo + j * n_fd + m] > fs[m] or F[ofhi + j * n_fd + m] < fs[m]):
                    inside = False
            if inside:
                for q in range(j * n_screen, (j + 1) * n_screen):
                    q0 = oscreen + q * (d + 1)
                    s = -F[q0 + d]
                    for i in range(d):
                        s += F[q0 + i] * zeta[i]
                    if s > inside_tol:
                        inside = False
                        break
                if inside:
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
            j -= 1
        for a in range(h0 + 1, nh):  # insertion sort: the leaf's hits in table order
            r = hits[a]
            b = a - 1
            while b >= h0 and hits[b] > r:
                hits[b + 1] = hits[b]
                b -= 1
            hits[b + 1] = r
    if nh == 0:
        return u_prev, 0, -1, 0, -1
    # Algorithm 1's comparison over the hits in table order (partitions are contiguous id ranges)
    J_min = np.inf
    u_opt = u_prev
    best = -1
    nl = 2 + 2 * d + d * (d + 1) // 2  # law row: G0, g, F0 (d), then per i: f_i, Qu_ii .. Qu_i,d-1
    ns = 1 + t + t * (t + 1) // 2  # y0, y (t), Yu (upper triangle by rows)
    p_cost = -1
    J_seq = 0.0
    for h in range(nh):
        r = hits[h]
        if I[opart + r] != p_cost:  # the partition's parameter-only cost, once per partition
            p_cost = I[opart + r]
            s0 = oseq + p_cost * ns
            J_seq = F[s0]
            q = s0 + 1 + t
            for i in range(t):  # y0 + sum_i theta_i (y_i + sum_{j >= i} Yu_ij theta_j)
                acc = F[s0 + 1 + i]
                for j in range(i, t):
                    acc += F[q] * theta[j]
                    q += 1
                J_seq += theta[i] * acc
        L0 = olaw + r * nl
        u = F[L0]
        J = J_seq + F[L0 + 1]
        for i in range(d):
            u += F[L0 + 2 + i] * zeta[i]
        q = L0 + 2 + d
        for i in range(d):  # + sum_i zeta_i (f_i + sum_{j >= i} Qu_ij zeta_j)
            acc = F[q]
            q += 1
            for j in range(i, d):
                acc += F[q] * zeta[j]
                q += 1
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
    trees: SearchTrees,
    filters: LeafFilters | None,
    u_max: float,
    R_p: float,
    tolerances: tuple[float, float, float],
) -> KernelTable:
    """The kernel's buffers of one table (one law/cost row per region, one cost row per partition);
    ``filters`` the trees' interval filters (None: filters that pass every entry), ``tolerances``
    (inside, tie, manifold) those of explicit.py. Within each leaf the entries are reordered by the
    lower end of their filter interval."""
    n, d = ptr.size - 1, Hc.shape[1]
    flt = LeafFilters.open(trees, d) if filters is None else filters
    # the quadratic forms by their upper triangles (off-diagonal terms doubled: z'Qz = sum_i z_i sum_j>=i
    # Qu_ij z_j); the cost's linear term interleaved, row i: f_i, Qu_ii .. Qu_i,d-1
    iu = np.triu_indices(d)
    Qu = (Qz + np.transpose(Qz, (0, 2, 1)) * (1 - np.eye(d)))[:, iu[0], iu[1]]
    fQ = np.hstack([np.hstack([fz[:, i : i + 1], Qu[:, iu[0] == i]]) for i in range(d)]) if d else fz
    law = np.hstack([GU0.reshape(n, 1), gz.reshape(n, 1), FU0.reshape(n, d), fQ])
    S, t = Y.shape[0], Y.shape[1]
    it = np.triu_indices(t)
    Yu = (Y + np.transpose(Y, (0, 2, 1)) * (1 - np.eye(t)))[:, it[0], it[1]]
    seq = np.hstack([y0.reshape(S, 1), y.reshape(S, t), Yu.reshape(S, -1)])
    leaf_ptr = np.asarray(trees.leaf_ptr, dtype=np.int64)
    n_leaves = leaf_ptr.size - 1
    leaf_of = np.repeat(np.arange(n_leaves), np.diff(leaf_ptr))
    n_fd = flt.leaf_dir.shape[1]
    flo = np.asarray(flt.lo, dtype=np.float64).reshape(-1, n_fd)
    fhi = np.asarray(flt.hi, dtype=np.float64).reshape(-1, n_fd)
    # by leaf, then by the lower end along the leaf's first direction
    order = np.lexsort((np.arange(flo.shape[0]), flo[:, 0], leaf_of))
    flo, fhi = flo[order], fhi[order]
    fpm = fhi[:, 0].copy()
    for lf in range(n_leaves):
        a, b = leaf_ptr[lf], leaf_ptr[lf + 1]
        fpm[a:b] = np.maximum.accumulate(fhi[a:b, 0]) if b > a else fpm[a:b]
    leaf_ids = np.asarray(trees.leaf_ids, dtype=np.int64)[order]
    scr = np.asarray(trees.screen, dtype=np.int64)
    scr = scr[order] if scr.ndim == 2 else np.zeros((leaf_ids.size, 0), dtype=np.int64)
    n_screen = scr.shape[1]
    screen_row = ptr[leaf_ids][:, None] + scr
    rows = screen_row.ravel()
    screen = np.hstack([Hc[rows], Kc[rows, None]]) if rows.size else np.zeros((0, d + 1))
    max_leaf = int(np.diff(leaf_ptr).max()) if leaf_ptr.size > 1 else 0
    nz = [np.flatnonzero(Zv[i]) for i in range(d)]
    zidx = np.concatenate(nz) if nz else np.zeros(0, dtype=np.int64)
    zptr = np.concatenate([[0], np.cumsum([a.size for a in nz])])
    n_pd = flt.part_dir.shape[1]
    farr = {
        "zval": Zv[np.repeat(np.arange(d), [a.size for a in nz]), zidx], "Tt": T.T, "v_c": v_c,
        "Hc": Hc, "Kc": Kc, "law": law, "seq": seq, "plane": trees.plane, "screen": screen,
        "fdir": flt.leaf_dir.reshape(n_leaves * n_fd, d), "flo": flo, "fhi": fhi, "fpm": fpm,
        "pdir": flt.part_dir.reshape(S * n_pd, d), "plo": flt.part_lo.ravel(), "phi": flt.part_hi.ravel(),
    }  # fmt: skip
    iarr = {
        "ptr": ptr, "part": part, "roots": trees.roots, "child": trees.child, "leaf_ptr": leaf_ptr,
        "leaf_ids": leaf_ids, "seq_index": seq_index, "zptr": zptr, "zidx": zidx,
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
    I[:_N_DIMS] = (d, t, Zv.shape[1], n_screen, int(trees.roots.size), n_pd, n_fd)
    I[_N_DIMS : _N_DIMS + len(_F_FIELDS)] = foff
    I[_N_DIMS + len(_F_FIELDS) : _I_HDR] = ioff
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
        Zv=np.asarray(Zv, dtype=float),
        screen_row=screen_row,
        hits=np.zeros(max(1, S * max_leaf), dtype=np.int64),
        u_max=float(u_max),
        R_p=float(R_p),
        **views,
    )
