"""Search trees over critical regions: every region holding a point is listed by the leaf it reaches."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.hybrid.search_tree import build_search_trees, region_vertices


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
