"""The lower hull under the clock discipline's LP line (acq.clock.discipline._LowerHull).

Truth: the definition of a lower convex hull — its vertices are points of the set, its edge
slopes increase, and no point lies below it — and scipy's Qhull for the vertex set.
"""

import numpy as np
from scipy.spatial import ConvexHull

from acq.clock.discipline import _LowerHull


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
