"""Binary search trees over the critical regions of each mode-sequence partition (point location).

The regions of one partition do not overlap, so a binary tree of hyperplanes locates a parameter in
O(depth) inner products (Tondel, Johansen and Bemporad, "Evaluation of piecewise affine control via binary
search tree", Automatica 2003). Node n holds a hyperplane a_n' zeta <= b_n: the parameter goes left when
it holds, right otherwise; each leaf lists the regions that may contain a parameter reaching it, and
the lookup tests those exactly. The regions here are thin slanted slabs (the k-d trees over their
bounding boxes did not split them), so the candidate hyperplanes are the regions' own facets, as in
the paper, plus the same directions through the median of the regions' centres.

A region is sent to a side when any of its vertices lies on that side or within SIDE_TOL of the plane,
so a parameter inside a region (within the lookup's own tolerance) always reaches a leaf listing it.
Vertices come from Qhull (scipy's HalfspaceIntersection about the Chebyshev centre); where Qhull
refuses a region (too thin for its precision), the corners of the region's bounding box stand in: a
superset's vertices give the same guarantee, only a less even split.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
from dataclasses import dataclass

import numpy as np

from controllers.hybrid.mpqp import _lp_daqp, chebyshev

SIDE_TOL = 1e-7  # zeta units (unit rows): a region touching a plane within this goes to both sides
LEAF_SIZE = 2  # stop splitting at this many regions
MAX_DEPTH = 48
N_SCREEN = 2  # rows per leaf entry tested before the full region test (a filter: never changes a result)
N_FACETS = 64  # facet hyperplanes tried per node (sampled), each also through the centres' median
MAX_SIDE = 0.9  # a split leaves at most this fraction of the node's regions on either side
MAX_COPIES = 1.5  # and sends at most this multiple of them to the two sides together


@dataclass
class SearchTrees:
    """One hyperplane tree per partition of a table, flattened.

    A *code* c >= 0 is an internal node, c < 0 is leaf -c - 1. ``roots[p]`` is the code of partition
    p's root; node n goes to ``child[n, 0]`` when ``plane[n, :d] @ zeta <= plane[n, d]``, else to
    ``child[n, 1]``; leaf l lists regions ``leaf_ids[leaf_ptr[l]:leaf_ptr[l + 1]]`` (sorted).
    """

    roots: np.ndarray  # (S,) int64
    plane: np.ndarray  # (M, d + 1) float64
    child: np.ndarray  # (M, 2) int64
    leaf_ptr: np.ndarray  # (L + 1,) int64
    leaf_ids: np.ndarray  # int64
    screen: np.ndarray  # (len(leaf_ids), N_SCREEN) uint8: per leaf entry, its region's rows tested first
    n_box_fallback: int = 0  # regions whose bounding-box corners stood in for their vertices

    def depth(self) -> np.ndarray:
        """Depth of every leaf (root = 0), for statistics."""
        out = np.zeros(self.leaf_ptr.size - 1, dtype=np.int64)
        stack = [(int(c), 0) for c in self.roots]
        while stack:
            c, dep = stack.pop()
            if c < 0:
                out[-c - 1] = dep
            else:
                stack += [(int(self.child[c, 0]), dep + 1), (int(self.child[c, 1]), dep + 1)]
        return out

    def locate(self, zeta: np.ndarray, p: int) -> np.ndarray:
        """Candidate regions of partition p for zeta (the kernel's descent, in Python, for tests)."""
        d = self.plane.shape[1] - 1
        c = int(self.roots[p])
        while c >= 0:
            c = int(self.child[c, 0] if self.plane[c, :d] @ zeta <= self.plane[c, d] else self.child[c, 1])
        lf = -c - 1
        return self.leaf_ids[self.leaf_ptr[lf] : self.leaf_ptr[lf + 1]]


def _box(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box of {z : H z <= K} (2 d LPs), widened by 1e-7."""
    d = H.shape[1]
    lo, hi = np.empty(d), np.empty(d)
    for k in range(d):
        e = np.eye(d)[k]
        ok1, x1 = _lp_daqp(e, H, K)
        ok2, x2 = _lp_daqp(-e, H, K)
        lo[k] = x1[k] - 1e-7 if ok1 else -1e6
        hi[k] = x2[k] + 1e-7 if ok2 else 1e6
    return lo, hi


def region_vertices(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, bool]:
    """Vertices of {z : H z <= K} (rows of unit norm), or the corners of its bounding box when Qhull
    cannot compute them; second value True for the fallback."""
    from scipy.spatial import HalfspaceIntersection, QhullError  # ~0.5 s of import: only to build trees

    d = H.shape[1]
    centre, radius = chebyshev(H, K, 1e3)
    if radius > 1e-9:
        try:
            hs = HalfspaceIntersection(np.hstack([H, -K[:, None]]), centre)
            v = np.asarray(hs.intersections, dtype=float)
            if v.shape[0] > d and np.all(np.isfinite(v)):
                return v, False
        except (QhullError, ValueError):
            pass
    lo, hi = _box(H, K)
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)
    return corners.reshape(-1, d), True


def _vertices_of(args: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[tuple[np.ndarray, bool]]:
    Hc, Kc, ptr = args
    return [region_vertices(Hc[ptr[r] : ptr[r + 1]], Kc[ptr[r] : ptr[r + 1]]) for r in range(ptr.size - 1)]


class _Builder:
    """Growing flat arrays of one table's trees."""

    def __init__(self, d: int) -> None:
        self.d = d
        self.plane: list[np.ndarray] = []
        self.child: list[list[int]] = []
        self.leaves: list[np.ndarray] = []

    def leaf(self, ids: np.ndarray) -> int:
        self.leaves.append(np.sort(ids))
        return -len(self.leaves)

    def grow(
        self, ids: np.ndarray, rows: list[np.ndarray], V: list[np.ndarray], rng: np.random.Generator
    ) -> int:
        """Tree over regions ``ids`` (table ids; ``rows``/``V`` indexed by table id); returns its code."""
        work: list[tuple[np.ndarray, int, int, int]] = [(ids, 0, -1, 0)]  # (ids, depth, parent, side)
        root = 0
        while work:
            S, dep, parent, side = work.pop()
            code = self._split(S, dep, rows, V, rng)
            if isinstance(code, int):
                c = code
            else:
                a, b, left, right = code
                c = len(self.plane)
                self.plane.append(np.concatenate([a, [b]]))
                self.child.append([0, 0])
                work.append((left, dep + 1, c, 0))
                work.append((right, dep + 1, c, 1))
            if parent < 0:
                root = c
            else:
                self.child[parent][side] = c
        return root

    def _split(
        self, S: np.ndarray, dep: int, rows: list[np.ndarray], V: list[np.ndarray], rng: np.random.Generator
    ) -> int | tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """A leaf code for S, or the best hyperplane (a, b) and the two region sets."""
        if S.size <= LEAF_SIZE or dep >= MAX_DEPTH:
            return self.leaf(S)
        pick = rng.choice(S, size=min(N_FACETS, S.size), replace=False)
        A = np.array([rows[r][rng.integers(rows[r].shape[0])] for r in pick])  # (k, d + 1): a, b
        lens = np.array([V[r].shape[0] for r in S])
        Vs = np.vstack([V[r] for r in S])
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
        P = Vs @ A[:, : self.d].T  # (n_vertices, k)
        mn = np.minimum.reduceat(P, starts, axis=0)
        mx = np.maximum.reduceat(P, starts, axis=0)
        centre = 0.5 * (mn + mx)
        # the facet planes themselves, and the same normals through the median of the regions' centres
        B = np.concatenate([A[:, self.d], np.median(centre, axis=0)])
        MN = np.hstack([mn, mn])
        MX = np.hstack([mx, mx])
        inL = MN <= B + SIDE_TOL
        inR = MX >= B - SIDE_TOL
        nL, nR = inL.sum(axis=0), inR.sum(axis=0)
        worst = np.maximum(nL, nR)
        # a split must shrink both sides and not copy most regions to both (else the tree doubles per level)
        useful = (worst <= MAX_SIDE * S.size) & (nL + nR <= MAX_COPIES * S.size)
        if not np.any(useful):
            return self.leaf(S)
        k = int(np.lexsort((nL + nR, worst, ~useful))[0])
        a = A[k % A.shape[0], : self.d]
        return a, float(B[k]), S[inL[:, k]], S[inR[:, k]]


_SHARED: dict[str, list[np.ndarray]] = {}  # rows and vertices, inherited by the forked tree workers


def _grow_one(task: tuple[np.ndarray, int]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], int]:
    """One partition's tree in local codes: (plane, child, leaves, root)."""
    ids, seed = task
    rows, V = _SHARED["rows"], _SHARED["V"]
    bld = _Builder(rows[0].shape[1] - 1 if rows else 0)
    root = bld.grow(ids, rows, V, np.random.default_rng(seed))
    d = bld.d
    return (
        np.array(bld.plane, dtype=float).reshape(-1, d + 1),
        np.array(bld.child, dtype=np.int64).reshape(-1, 2),
        bld.leaves,
        root,
    )


def build_search_trees(
    Hc: np.ndarray,
    Kc: np.ndarray,
    ptr: np.ndarray,
    part: np.ndarray,
    workers: int = 2,
    seed: int = 0,
) -> SearchTrees:
    """Trees for the regions rows Hc[ptr[r]:ptr[r+1]] zeta <= Kc[...] of partitions ``part`` (one
    process per core: vertices by chunks of regions, then one tree per partition)."""
    n, d = ptr.size - 1, Hc.shape[1]
    chunks = [ch for ch in np.array_split(np.arange(n), max(1, workers * 8)) if ch.size]
    tasks = []
    for ch in chunks:
        a, b = int(ptr[ch[0]]), int(ptr[ch[-1] + 1])
        tasks.append((Hc[a:b], Kc[a:b], ptr[ch[0] : ch[-1] + 2] - a))
    parallel = workers > 1 and n > 200
    if parallel:
        with mp.get_context("fork").Pool(workers) as pool:
            res = [v for out in pool.map(_vertices_of, tasks) for v in out]
    else:
        res = [v for t in tasks for v in _vertices_of(t)]
    V = [v for v, _ in res]
    rows = [np.hstack([Hc[ptr[r] : ptr[r + 1]], Kc[ptr[r] : ptr[r + 1], None]]) for r in range(n)]
    n_parts = int(part.max()) + 1 if n else 0
    grow = [(np.flatnonzero(part == p), seed + p) for p in range(n_parts)]
    _SHARED["rows"], _SHARED["V"] = rows, V
    try:
        if parallel:
            big_first = sorted(range(n_parts), key=lambda p: -grow[p][0].size)
            with mp.get_context("fork").Pool(workers) as pool:
                done = pool.map(_grow_one, [grow[p] for p in big_first], chunksize=1)
            by_part = dict(zip(big_first, done, strict=True))
            trees = [by_part[p] for p in range(n_parts)]
        else:
            trees = [_grow_one(g) for g in grow]
    finally:
        _SHARED.clear()
    planes, childs, leaves, roots = [], [], [], []
    n_nodes = n_leaves = 0
    for plane, child, lvs, root in trees:

        def shift(c: np.ndarray | int, n0: int = n_nodes, l0: int = n_leaves) -> np.ndarray:
            c = np.asarray(c)
            return np.where(c >= 0, c + n0, c - l0)

        planes.append(plane)
        childs.append(shift(child))
        roots.append(int(shift(root)))
        leaves += lvs
        n_nodes += plane.shape[0]
        n_leaves += len(lvs)
    lens = np.array([lf.size for lf in leaves], dtype=np.int64)
    centres = [v.mean(axis=0) for v in V]
    screen = (
        np.vstack([_screen_rows(lf, rows, centres, d) for lf in leaves])
        if leaves
        else np.zeros((0, N_SCREEN), dtype=np.uint8)
    )
    return SearchTrees(
        roots=np.array(roots, dtype=np.int64),
        plane=np.vstack(planes) if planes else np.zeros((0, d + 1)),
        child=np.vstack(childs).astype(np.int64) if childs else np.zeros((0, 2), dtype=np.int64),
        leaf_ptr=np.concatenate([[0], np.cumsum(lens)]).astype(np.int64),
        leaf_ids=np.concatenate(leaves).astype(np.int64) if leaves else np.zeros(0, dtype=np.int64),
        screen=screen,
        n_box_fallback=int(sum(f for _, f in res)),
    )


def _screen_rows(ids: np.ndarray, rows: list[np.ndarray], centres: list[np.ndarray], d: int) -> np.ndarray:
    """N_SCREEN row numbers per region of a leaf: greedily, its rows that exclude most of the other
    regions' centres (a parameter reaching the leaf lies in one of them), so most entries fail there."""
    out = np.zeros((ids.size, N_SCREEN), dtype=np.uint8)
    C = np.array([centres[r] for r in ids])
    for i, r in enumerate(ids):
        Hk = rows[r]
        viol = Hk[:, :d] @ C.T - Hk[:, d : d + 1] > 0  # (rows, leaf regions)
        alive = np.ones(ids.size, dtype=bool)
        alive[i] = False
        for q in range(N_SCREEN):
            k = int(np.argmax((viol & alive).sum(axis=1)))
            out[i, q] = k
            alive &= ~viol[k]
    return out


# --------------------------------------------------------------------------------------------------
# interval filters: which leaf entries (and which partitions) can hold a parameter at all

FILTER_MARGIN = 1e-7  # zeta units: bounds widened by this (Qhull's precision) beyond the enlarged regions
N_LEAF_DIRS = 3  # directions per leaf: each leaf entry keeps its region's interval along each
N_PART_DIRS = 4  # directions bounding each partition as a whole
_N_CAND = 64  # candidate directions tried per leaf (facet normals of its regions), plus the axes
_N_PROBE = 128  # points (inside the leaf's regions) the candidates are scored on


@dataclass
class LeafFilters:
    """Exact interval filters on top of :class:`SearchTrees` (the lookup's first test, never its result).

    Leaf l has N_LEAF_DIRS directions ``leaf_dir[l, k]``; leaf entry e (the region ``leaf_ids[e]``) has the
    intervals [``lo[e, k]``, ``hi[e, k]``] that ``leaf_dir[l, k] @ zeta`` spans over the region enlarged by
    the lookup's membership tolerance, widened by FILTER_MARGIN and rounded outwards to float32: a
    parameter outside one of them is in no region of that entry, so the entry is skipped without its row
    tests. Likewise partition p spans [``part_lo[p, m]``, ``part_hi[p, m]``] along ``part_dir[p, m]``:
    outside any of them no region of p holds the parameter and p is skipped. The directions are facet
    normals of the leaf's (partition's) regions or axes, chosen greedily to leave the fewest intervals over
    points inside the leaf's regions (to exclude the most of the other partitions' region centres).
    """

    leaf_dir: np.ndarray  # (L, N_LEAF_DIRS, d) float64
    lo: np.ndarray  # (E, N_LEAF_DIRS) float32, E = len(leaf_ids)
    hi: np.ndarray  # (E, N_LEAF_DIRS) float32
    part_dir: np.ndarray  # (S, N_PART_DIRS, d) float64
    part_lo: np.ndarray  # (S, N_PART_DIRS) float64
    part_hi: np.ndarray  # (S, N_PART_DIRS) float64

    @staticmethod
    def open(trees: SearchTrees, d: int) -> LeafFilters:
        """Filters that let everything through (no filter data: the lookup tests every entry)."""
        L, S = trees.leaf_ptr.size - 1, trees.roots.size
        e = trees.leaf_ids.size
        leaf_dir = np.zeros((L, N_LEAF_DIRS, d))
        leaf_dir[:, :, 0] = 1.0
        part_dir = np.zeros((S, N_PART_DIRS, d))
        part_dir[:, :, 0] = 1.0
        inf = np.full((S, N_PART_DIRS), np.inf)
        return LeafFilters(
            leaf_dir,
            np.full((e, N_LEAF_DIRS), -np.inf, dtype=np.float32),
            np.full((e, N_LEAF_DIRS), np.inf, dtype=np.float32),
            part_dir,
            -inf,
            inf,
        )


def _outward(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 bounds that contain [lo - margin, hi + margin]."""
    lw = lo - FILTER_MARGIN * (1.0 + np.abs(lo))
    hw = hi + FILTER_MARGIN * (1.0 + np.abs(hi))
    lo32, hi32 = lw.astype(np.float32), hw.astype(np.float32)
    lo32 = np.where(lo32.astype(float) > lw, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32.astype(float) < hw, np.nextafter(hi32, np.float32(np.inf)), hi32)
    return lo32.astype(np.float32), hi32.astype(np.float32)


def _leaf_filter(
    ids: np.ndarray, rows: list[np.ndarray], V: list[np.ndarray], d: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(directions (K, d), lo (n, K), hi (n, K)) of one leaf's entries."""
    if ids.size == 0:
        return np.eye(d)[np.arange(N_LEAF_DIRS) % d], np.zeros((0, N_LEAF_DIRS)), np.zeros((0, N_LEAF_DIRS))
    allrows = np.vstack([rows[r][:, :d] for r in ids])
    pick = rng.choice(allrows.shape[0], size=min(allrows.shape[0], _N_CAND), replace=False)
    cand = np.vstack([allrows[pick], np.eye(d)])
    mn = np.array([(V[r] @ cand.T).min(axis=0) for r in ids]).reshape(ids.size, -1)  # (n, k)
    mx = np.array([(V[r] @ cand.T).max(axis=0) for r in ids]).reshape(ids.size, -1)
    probe = ids if ids.size <= _N_PROBE else rng.choice(ids, size=_N_PROBE, replace=False)
    pts = np.array([rng.dirichlet(np.full(V[r].shape[0], 0.3)) @ V[r] for r in probe])
    pc = pts @ cand.T  # (m, k)
    inside = (mn[None] <= pc[:, None]) & (mx[None] >= pc[:, None])  # (m, n, k)
    alive = np.ones(inside.shape[:2], dtype=bool)
    chosen = []
    for _ in range(N_LEAF_DIRS):  # greedily: the direction that drops the most (point, entry) pairs left
        k = int(np.argmin((alive[:, :, None] & inside).sum(axis=(0, 1))))
        chosen.append(k)
        alive &= inside[:, :, k]
    return cand[chosen], mn[:, chosen], mx[:, chosen]


def _filters_of(task: tuple[np.ndarray, np.ndarray, int]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Filters of a chunk of leaves (``leaf_ptr`` slice, ``leaf_ids``, seed), from the shared vertices."""
    lp, li, seed = task
    rows, V = _SHARED["rows"], _SHARED["V"]
    d = rows[0].shape[1] - 1
    rng = np.random.default_rng(seed)
    return [_leaf_filter(li[lp[i] : lp[i + 1]], rows, V, d, rng) for i in range(lp.size - 1)]


def build_leaf_filters(
    trees: SearchTrees,
    Hc: np.ndarray,
    Kc: np.ndarray,
    ptr: np.ndarray,
    part: np.ndarray,
    tol: float,
    workers: int = 2,
    seed: int = 0,
) -> LeafFilters:
    """The interval filters of ``trees`` (vertices of every region enlarged by ``tol``, Qhull; one
    process per core)."""
    n, d = ptr.size - 1, Hc.shape[1]
    chunks = [ch for ch in np.array_split(np.arange(n), max(1, workers * 8)) if ch.size]
    tasks = []
    for ch in chunks:
        a, b = int(ptr[ch[0]]), int(ptr[ch[-1] + 1])
        tasks.append((Hc[a:b], Kc[a:b] + tol, ptr[ch[0] : ch[-1] + 2] - a))
    parallel = workers > 1 and n > 200
    if parallel:
        with mp.get_context("fork").Pool(workers) as pool:
            V = [v for out in pool.map(_vertices_of, tasks) for v, _ in out]
    else:
        V = [v for t in tasks for v, _ in _vertices_of(t)]
    rows = [np.hstack([Hc[ptr[r] : ptr[r + 1]], Kc[ptr[r] : ptr[r + 1], None]]) for r in range(n)]
    L = trees.leaf_ptr.size - 1
    bounds = np.linspace(0, L, max(2, workers * 8 + 1)).astype(int)
    ftasks = [
        (
            trees.leaf_ptr[a : b + 1] - trees.leaf_ptr[a],
            trees.leaf_ids[trees.leaf_ptr[a] : trees.leaf_ptr[b]],
            seed + a,
        )
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        if b > a
    ]
    _SHARED["rows"], _SHARED["V"] = rows, V
    try:
        if parallel:
            with mp.get_context("fork").Pool(workers) as pool:
                res = [f for out in pool.map(_filters_of, ftasks) for f in out]
        else:
            res = [f for t in ftasks for f in _filters_of(t)]
    finally:
        _SHARED.clear()
    leaf_dir = np.array([r[0] for r in res]).reshape(L, N_LEAF_DIRS, d)
    lo, hi = _outward(
        np.vstack([r[1] for r in res]) if res else np.zeros((0, N_LEAF_DIRS)),
        np.vstack([r[2] for r in res]) if res else np.zeros((0, N_LEAF_DIRS)),
    )
    # partitions: the directions (facet normals of its regions, axes) that exclude most of the other
    # partitions' region centres, bounds over all its regions' vertices
    S = int(trees.roots.size)
    rng = np.random.default_rng(seed)
    centres = np.array([v.mean(axis=0) for v in V]).reshape(n, d)
    part_dir = np.zeros((S, N_PART_DIRS, d))
    part_lo = np.full((S, N_PART_DIRS), -np.inf)
    part_hi = np.full((S, N_PART_DIRS), np.inf)
    for p in range(S):
        mine = np.flatnonzero(part == p)
        if mine.size == 0:
            part_dir[p, :, 0] = 1.0
            continue
        pick = rng.choice(mine, size=min(mine.size, 16), replace=False)
        cand = np.vstack([rows[r][:, :d] for r in pick] + [np.eye(d), -np.eye(d)])
        Vp = np.vstack([V[r] for r in mine])
        bmin, bmax = (Vp @ cand.T).min(axis=0), (Vp @ cand.T).max(axis=0)
        others = np.flatnonzero(part != p)
        probe = others if others.size <= 4000 else rng.choice(others, size=4000, replace=False)
        pc = centres[probe] @ cand.T
        out = (pc < bmin) | (pc > bmax)  # (probes, k): excluded by that direction
        alive = np.ones(probe.size, dtype=bool)
        for m in range(N_PART_DIRS):
            k = int(np.argmax((out & alive[:, None]).sum(axis=0)))
            alive &= ~out[:, k]
            part_dir[p, m] = cand[k]
            part_lo[p, m], part_hi[p, m] = (
                bmin[k] - FILTER_MARGIN * (1 + abs(bmin[k])),
                bmax[k] + FILTER_MARGIN * (1 + abs(bmax[k])),
            )
    return LeafFilters(leaf_dir, lo, hi, part_dir, part_lo, part_hi)
