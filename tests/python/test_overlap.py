"""The broad phase: BVH.overlap_pairs and BVH.query_boxes against brute force
(n <= 3000) and an independent sort-and-sweep reference (larger n), on boxes,
triangles and points, float32 and float64, with touching and degenerate boxes."""
from __future__ import annotations

import numpy as np
import pytest

import zorder


def brute_pairs(lo, hi):
    ov = ((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :])).all(-1)
    i, j = np.nonzero(np.triu(ov, 1))
    return np.stack([i, j], 1)


def sweep_pairs(lo, hi):
    """Sort and sweep on x, then check y and z: the textbook broad phase."""
    order = np.argsort(lo[:, 0], kind="stable")
    out = []
    start = lo[order, 0]
    for a, i in enumerate(order):
        # candidates: boxes whose x-start lies in [lo_i.x, hi_i.x]
        b = np.searchsorted(start, hi[i, 0], side="right")
        js = order[a + 1:b]
        if len(js):
            keep = ((lo[js, 1:] <= hi[i, 1:]) & (lo[i, 1:] <= hi[js, 1:])).all(1)
            for j in js[keep]:
                out.append((min(i, j), max(i, j)))
    # boxes with equal x-start are both each other's candidates only once: dedupe
    out = np.array(sorted(set(out)), dtype=np.int64).reshape(-1, 2)
    return out


def grid_boxes(n, seed, size, dtype):
    rng = np.random.default_rng(seed)
    c = np.floor(rng.random((n, 3)) * 64) / 64  # coarse grid: many exact touches
    e = np.floor(rng.random((n, 3)) * 4) / 64 * size
    e[::7] = 0  # degenerate boxes
    return c.astype(dtype), (c + e).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 3, 100, 3000])
@pytest.mark.parametrize("size", [0.0, 1.0, 8.0])
def test_pairs_match_brute_force(n, size, dtype):
    lo, hi = grid_boxes(n, n + 3, size, dtype)
    b = zorder.BVH.from_boxes(lo, hi)
    got = b.overlap_pairs()
    assert got.dtype == np.int32 and got.shape[1] == 2
    np.testing.assert_array_equal(got, brute_pairs(lo, hi))
    np.testing.assert_array_equal(got, zorder.BVH.from_boxes(lo, hi, threads=2).overlap_pairs(threads=2))


def test_pairs_match_sort_and_sweep_large():
    lo, hi = grid_boxes(40000, 9, 0.5, np.float64)
    got = zorder.BVH.from_boxes(lo, hi, morton_bits=30).overlap_pairs()
    np.testing.assert_array_equal(got, sweep_pairs(lo, hi))


def test_pairs_on_triangles_and_points():
    rng = np.random.default_rng(4)
    v = rng.random((500, 3)).astype(np.float32)
    f = rng.integers(0, 500, (800, 3))
    tri = v[f]
    np.testing.assert_array_equal(zorder.BVH.from_triangles(v, f).overlap_pairs(),
                                  brute_pairs(tri.min(1), tri.max(1)))
    p = np.round(rng.random((600, 3)) * 8) / 8  # points: pairs are exact duplicates
    np.testing.assert_array_equal(zorder.BVH.from_points(p).overlap_pairs(), brute_pairs(p, p))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_query_boxes_match_brute_force(dtype):
    lo, hi = grid_boxes(2000, 5, 2.0, dtype)
    qlo, qhi = grid_boxes(200, 6, 6.0, np.float64)
    b = zorder.BVH.from_boxes(lo, hi)
    off, idx = b.query_boxes(qlo, qhi)
    assert off.shape == (201,) and off[0] == 0 and off[-1] == len(idx)
    L, H = lo.astype(np.float64), hi.astype(np.float64)
    for q in range(200):
        expect = np.nonzero(((L <= qhi[q]) & (qlo[q] <= H)).all(1))[0]
        np.testing.assert_array_equal(idx[off[q]:off[q + 1]], expect)


def test_query_boxes_float32_tree_rounds_outwards():
    # a float32 box touching a float64 query box exactly at a value float32 cannot hold
    x = np.float64(0.1)  # not representable in float32
    lo = np.array([[np.float32(x), 0, 0]], dtype=np.float32)
    hi = lo + np.float32(1)
    b = zorder.BVH.from_boxes(lo, hi)
    q = np.array([[float(np.float32(x)) - 1.0, 0, 0]])
    off, idx = b.query_boxes(q, np.array([[float(np.float32(x)), 0, 0]]))
    assert list(idx) == [0]


def test_query_boxes_empty_and_single():
    b = zorder.BVH.from_points(np.random.default_rng(1).random((50, 3)))
    off, idx = b.query_boxes(np.zeros((0, 3)), np.zeros((0, 3)))
    assert off.tolist() == [0] and len(idx) == 0
    off, idx = b.query_boxes([0, 0, 0], [1, 1, 1])
    assert sorted(idx.tolist()) == list(range(50))


@pytest.mark.parametrize("lower, upper, exc, name", [
    (np.zeros((2, 2)), np.zeros((2, 2)), ValueError, "lower"),
    (np.zeros((2, 3)), np.zeros((3, 3)), ValueError, "upper"),
    (np.full((1, 3), np.nan), np.zeros((1, 3)), ValueError, "lower"),
    (np.ones((1, 3)), np.zeros((1, 3)), ValueError, "lower/upper"),
    (np.zeros((1, 3), dtype=bool), np.zeros((1, 3)), TypeError, "lower"),
])
def test_query_boxes_bad_input(lower, upper, exc, name):
    b = zorder.BVH.from_points(np.random.default_rng(1).random((10, 3)))
    with pytest.raises(exc) as e:
        b.query_boxes(lower, upper)
    assert name in str(e.value)
