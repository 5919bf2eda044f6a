"""Search trees over critical regions: every region holding a point is listed by the leaf it reaches."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.hybrid.search_tree import build_leaf_filters, build_search_trees, region_vertices


def _grid_partition(n: int, skew: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n x n slanted cells tiling [0, 1]^2 (rows of unit norm): region (i, j) is
    i/n <= x + skew y <= (i + 1)/n (in units of the slanted axis), j/n <= y <= (j + 1)/n."""
    a = np.array([1.0, skew]) / np.hypot(1.0, skew)
    s = 1.0 / np.hypot(1.0, skew)
    H, K, ptr = [], [], [0]
    for i in range(n):
        for j in range(n):
            H += [a, -a, [0.0, 1.0], [0.0, -1.0]]
            K += [(i + 1) / n * s, -i / n * s, (j + 1) / n, -j / n]
            ptr.append(ptr[-1] + 4)
    return np.array(H), np.array(K), np.array(ptr)


def test_region_vertices_of_a_box() -> None:
    H = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])
    K = np.array([1.0, 0, 2, 0])
    v, fallback = region_vertices(H, K)
    assert not fallback
    assert sorted(map(tuple, np.round(v, 12))) == [(0.0, 0.0), (0.0, 2.0), (1.0, 0.0), (1.0, 2.0)]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("workers", [1, 2])
def test_every_hit_is_listed_and_leaves_are_small(workers: int) -> None:
    H, K, ptr = _grid_partition(12, 3.0)  # thin slanted cells, as the mp-QP regions are
    n = ptr.size - 1
    part = (np.arange(n) >= n // 2).astype(np.int64)  # two partitions (each tiles half the cells)
    tr = build_search_trees(H, K, ptr, part, workers=workers)
    assert tr.n_box_fallback == 0
    rng = np.random.default_rng(3)
    sizes = []
    for z in rng.uniform([-3.0, 0.0], [1.0, 1.0], size=(2000, 2)):
        inside = [r for r in range(n) if np.all(H[ptr[r] : ptr[r + 1]] @ z <= K[ptr[r] : ptr[r + 1]] + 1e-8)]
        for p in (0, 1):
            cand = tr.locate(z, p)
            sizes.append(cand.size)
            assert set(r for r in inside if part[r] == p) <= set(cand.tolist()), (z, p)
            assert np.all(part[cand] == p)
    assert np.median(sizes) <= 8  # 72 regions per partition: the tree does split them
    assert tr.screen.shape == (tr.leaf_ids.size, 2)


@pytest.mark.timeout(120)
def test_interval_filters_pass_every_region_holding_the_point() -> None:
    """The leaf and partition intervals are exact filters: a region holding a point (within the lookup's
    tolerance) is never filtered out, and most of a leaf's other entries are."""
    H, K, ptr = _grid_partition(12, 3.0)
    n = ptr.size - 1
    part = (np.arange(n) >= n // 2).astype(np.int64)
    tr = build_search_trees(H, K, ptr, part, workers=1)
    flt = build_leaf_filters(tr, H, K, ptr, part, tol=1e-8, workers=1)
    assert flt.lo.shape == flt.hi.shape == (tr.leaf_ids.size, flt.leaf_dir.shape[1])
    assert flt.lo.dtype == np.float32
    rng = np.random.default_rng(4)
    kept, listed = 0, 0
    for z in np.vstack([rng.uniform([-3.0, 0.0], [1.0, 1.0], size=(1500, 2)), _grid_vertices(12, 3.0)]):
        for p in (0, 1):
            s = flt.part_dir[p] @ z
            in_part = bool(np.all((s >= flt.part_lo[p]) & (s <= flt.part_hi[p])))
            c = int(tr.roots[p])
            while c >= 0:
                c = int(tr.child[c, 0] if tr.plane[c, :2] @ z <= tr.plane[c, 2] else tr.child[c, 1])
            e = np.arange(tr.leaf_ptr[-c - 1], tr.leaf_ptr[-c])
            sz = flt.leaf_dir[-c - 1] @ z
            passed = in_part & np.all((flt.lo[e] <= sz) & (flt.hi[e] >= sz), axis=1)
            for j, r in zip(e, tr.leaf_ids[e], strict=True):
                if np.all(H[ptr[r] : ptr[r + 1]] @ z <= K[ptr[r] : ptr[r + 1]] + 1e-8):
                    assert passed[j - e[0]], (z, p, r)
            kept += int(passed.sum())
            listed += e.size
    assert kept < 0.5 * listed  # and they do filter


def _grid_vertices(n: int, skew: float) -> np.ndarray:
    """The cells' corners (where several regions meet: the hardest points for a filter)."""
    s = 1.0 / np.hypot(1.0, skew)
    out = []
    for i in range(n + 1):
        for j in range(n + 1):
            y = j / n
            out.append([i / n * s * np.hypot(1.0, skew) - skew * y, y])
    return np.array(out)
