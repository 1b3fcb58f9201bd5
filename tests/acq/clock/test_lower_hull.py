"""The lower hull under the clock discipline's LP line (acq.clock.discipline._LowerHull).

Truth: the definition of a lower convex hull — its vertices are points of the set, its edge
slopes increase, and no point lies below it — and scipy's Qhull for the vertex set.
"""

import numpy as np
from scipy.spatial import ConvexHull

from acq.clock.discipline import _BlockHulls, _LowerHull


def _lower_vertices_qhull(x: np.ndarray, y: np.ndarray) -> set[int]:
    hull = ConvexHull(np.stack([x, y], axis=1))
    lower = set()
    for (i, j), eq in zip(hull.simplices, hull.equations, strict=True):
        if eq[1] < 0:  # outward normal points down: a lower facet
            lower.update((int(i), int(j)))
    return lower


def test_points_added_in_blocks_give_the_lower_hull():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.uniform(0.005, 0.015, 5000))
    y = 1e-5 * x + rng.exponential(2e-3, x.size)  # a skewed clock offset with latency above a floor
    hull = _LowerHull()
    for a in range(0, x.size, 37):  # blocks of any size, as the discipline adds them
        hull.add_points(x[a:a + 37].tolist(), y[a:a + 37].tolist())
    hx, hy = np.array(hull.xs), np.array(hull.ys)
    assert hull.x_first == x[0] and hull.x_last == x[-1]
    assert np.all(np.diff(hx) > 0) and np.all(np.diff(np.diff(hy) / np.diff(hx)) > 0)  # convex
    assert np.all(y >= np.interp(x, hx, hy) - 1e-15)  # nothing below it
    index = {v: i for i, v in enumerate(x.tolist())}
    assert {index[v] for v in hull.xs} == _lower_vertices_qhull(x, y)


def test_one_point_at_a_time_is_the_same_hull():
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.uniform(0.01, 0.02, 800))
    y = rng.exponential(1e-3, x.size)
    one, block = _LowerHull(), _LowerHull()
    for xi, yi in zip(x.tolist(), y.tolist(), strict=True):
        one.add_point(xi, yi)
    block.add_points(x.tolist(), y.tolist())
    assert (one.xs, one.ys, one.x_first, one.x_last) == (block.xs, block.ys, block.x_first, block.x_last)


def test_the_hull_of_any_run_built_from_block_hulls_is_the_runs_own():
    """The offline fit's knots build their hull from the hulls of the blocks they cover whole
    (acq.clock.discipline._BlockHulls): for runs starting and ending anywhere — inside a block, on a
    block edge, within one block — its vertices are Qhull's lower vertices of that run."""
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.uniform(0.2, 0.3, 1200))
    y = -3e-5 * x + rng.exponential(1e-3, x.size)
    edges = sorted({0, x.size, *rng.choice(np.arange(1, x.size), 15, replace=False).tolist()})
    blocks = _BlockHulls(x.tolist(), y.tolist(), edges)
    index = {v: i for i, v in enumerate(x.tolist())}
    runs = [(0, x.size), (edges[3], edges[7]), (edges[3] + 1, edges[7] - 1), (edges[5] + 1, edges[6] - 1),
            *(sorted(rng.choice(x.size + 1, 2, replace=False).tolist()) for _ in range(20))]
    for i0, i1 in runs:
        if i1 - i0 < 3:
            continue
        hull = blocks.hull(i0, i1)
        assert {index[v] for v in hull.xs} == {i0 + i for i in _lower_vertices_qhull(x[i0:i1], y[i0:i1])}, (i0, i1)
