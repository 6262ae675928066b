"""refit / refit_triangles / refit_points and sah_cost: boxes equal an
independent bottom-up union over the same topology after moving every
primitive; queries on the refitted tree stay exact; bad input is refused."""
from __future__ import annotations

import numpy as np
import pytest

import zorder


def union_reference(tree, leaf_lo, leaf_hi):
    """Node boxes from leaf boxes (in Morton order) by a bottom-up union, level by level."""
    n = len(tree)
    lo = np.empty((2 * n - 1, 3), leaf_lo.dtype)
    hi = np.empty_like(lo)
    lo[n - 1:], hi[n - 1:] = leaf_lo, leaf_hi
    if n == 1:
        return lo, hi
    depth = np.zeros(2 * n - 1, np.int64)
    ch = tree.children
    frontier = np.array([0])
    while len(frontier):
        inner = frontier[frontier < n - 1]
        kids = ch[inner].ravel()
        depth[kids] = np.repeat(depth[inner] + 1, 2)
        frontier = kids
    for d in range(depth.max(), -1, -1):
        v = np.nonzero((depth == d) & (np.arange(2 * n - 1) < n - 1))[0]
        lo[v] = np.minimum(lo[ch[v, 0]], lo[ch[v, 1]])
        hi[v] = np.maximum(hi[ch[v, 0]], hi[ch[v, 1]])
    return lo, hi


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 3, 1000, 30000])
@pytest.mark.parametrize("threads", [1, 2])
def test_refit_boxes(n, dtype, threads):
    rng = np.random.default_rng(n)
    c = rng.random((n, 3)).astype(dtype)
    b = zorder.BVH.from_boxes(c, c + dtype(0.01), threads=threads)
    children = b.children.copy()
    c2 = (c + rng.normal(0, 0.2, c.shape)).astype(dtype)
    lo2, hi2 = c2, (c2 + rng.random(c.shape) * 0.05).astype(dtype)
    b.refit(lo2, hi2, threads=threads)
    np.testing.assert_array_equal(b.children, children)
    rl, rh = union_reference(b, lo2[b.order], hi2[b.order])
    np.testing.assert_array_equal(b.lower, rl)
    np.testing.assert_array_equal(b.upper, rh)
    if n <= 1000:  # queries on the refitted tree stay exact
        ov = ((lo2[:, None] <= hi2[None]) & (lo2[None] <= hi2[:, None])).all(-1)
        i, j = np.nonzero(np.triu(ov, 1))
        np.testing.assert_array_equal(b.overlap_pairs(), np.stack([i, j], 1))


def test_refit_triangles_and_points():
    rng = np.random.default_rng(2)
    v = rng.random((400, 3))
    f = rng.integers(0, 400, (700, 3))
    t = zorder.BVH.from_triangles(v, f)
    v2 = v + rng.normal(0, 0.1, v.shape)
    t.refit_triangles(v2)
    tri = v2[f][t.order]
    rl, rh = union_reference(t, tri.min(1), tri.max(1))
    np.testing.assert_array_equal(t.lower, rl)
    np.testing.assert_array_equal(t.upper, rh)
    p = rng.random((500, 3)).astype(np.float32)
    b = zorder.BVH.from_points(p)
    p2 = (p * 2 - 1).astype(np.float32)
    b.refit_points(p2)
    rl, rh = union_reference(b, p2[b.order], p2[b.order])
    np.testing.assert_array_equal(b.lower, rl)


def test_sah_cost():
    rng = np.random.default_rng(3)
    c = rng.random((20000, 3))
    b = zorder.BVH.from_boxes(c, c + 0.001)
    area = lambda lo, hi: 2 * ((hi - lo)[:, 0] * (hi - lo)[:, 1] + (hi - lo)[:, 1] * (hi - lo)[:, 2]
                               + (hi - lo)[:, 2] * (hi - lo)[:, 0])
    a = area(b.lower, b.upper)
    assert b.sah_cost() == pytest.approx(a.sum() / a[0], rel=1e-12)
    assert b.sah_cost(threads=1) == b.sah_cost(threads=2)
    # a refit after a large random motion is worse than a fresh build
    c2 = c[rng.permutation(len(c))]
    b.refit(c2, c2 + 0.001)
    assert b.sah_cost() > zorder.BVH.from_boxes(c2, c2 + 0.001).sah_cost()
    assert zorder.BVH.from_points([[1.0, 2.0, 3.0]]).sah_cost() == 1.0


def test_refit_bad_input():
    rng = np.random.default_rng(4)
    c = rng.random((50, 3))
    b = zorder.BVH.from_boxes(c, c + 0.1)
    with pytest.raises(ValueError, match="vertices"):
        b.refit_triangles(c)
    with pytest.raises(ValueError, match="points"):
        b.refit_points(c)
    with pytest.raises(TypeError, match="lower"):
        b.refit(c.astype(np.float32), (c + 0.1).astype(np.float32))
    with pytest.raises(ValueError, match="lower/upper"):
        b.refit(c[:10], c[:10] + 0.1)
    bad = c.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="lower"):
        b.refit(bad, c + 0.1)
    with pytest.raises(ValueError, match="lower/upper"):
        b.refit(c + 0.2, c)
    t = zorder.BVH.from_triangles(c, rng.integers(0, 50, (20, 3)))
    with pytest.raises(ValueError, match="^vertices: expected shape"):
        t.refit_triangles(c[:10])  # not the build's vertex count


def test_repeated_refits_reuse_the_plan_and_stay_exact():
    """The first refit makes the BVH's refit plan, later ones reuse it: every
    refit equals the union reference, and a refused one (after the plan
    exists) leaves the tree as it was, for every thread count."""
    rng = np.random.default_rng(8)
    v = rng.random((3000, 3))
    f = rng.integers(0, 3000, (5000, 3))
    t = zorder.BVH.from_triangles(v, f)
    for step in range(3):
        v = v + rng.normal(scale=0.01, size=v.shape)
        t.refit_triangles(v, threads=1 + step % 2)
        lo, hi = v[f].min(axis=1), v[f].max(axis=1)
        rl, rh = union_reference(t, lo[t.order], hi[t.order])
        np.testing.assert_array_equal(t.lower, rl)
        np.testing.assert_array_equal(t.upper, rh)
    before = (t.lower.copy(), t.upper.copy())
    bad = v.copy()
    bad[f[1234, 2], 0] = np.nan
    with pytest.raises(ValueError, match="^vertices: triangle"):
        t.refit_triangles(bad)
    np.testing.assert_array_equal(t.lower, before[0])
    np.testing.assert_array_equal(t.upper, before[1])
    b = zorder.BVH.from_boxes(v, v + 0.01)
    for th in (1, 2, 3):
        c = v + rng.normal(scale=0.05, size=v.shape)
        b.refit(c, c + 0.02, threads=th)
        rl, rh = union_reference(b, c[b.order], (c + 0.02)[b.order])
        np.testing.assert_array_equal(b.lower, rl)
        np.testing.assert_array_equal(b.upper, rh)
