"""The public API contract of zorder.BVH: shapes, dtypes, ownership,
read-only outputs, small trees and accepted input layouts."""
from __future__ import annotations

import gc

import numpy as np
import pytest

import zorder
from conftest import make_boxes, make_points, make_triangles
from reference import CODE_DTYPE, assert_identical, check_invariants, check_morton, triangle_boxes

ARRAY_NAMES = ["children", "parent", "lower", "upper", "order", "morton"]


def all_builders(dtype=np.float64, n=100, seed=3, bits=63, threads=None):
    p = make_points("uniform", n, seed, dtype)
    lo, hi = make_boxes("uniform", n, seed, dtype)
    v, f = make_triangles("uniform", n, seed, dtype)
    return {
        "points": zorder.BVH.from_points(p, morton_bits=bits, threads=threads),
        "boxes": zorder.BVH.from_boxes(lo, hi, morton_bits=bits, threads=threads),
        "triangles": zorder.BVH.from_triangles(v, f, morton_bits=bits, threads=threads),
    }


@pytest.mark.parametrize("bits", [30, 63])
@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_shapes_and_dtypes(dtype, bits):
    n = 100
    for kind, t in all_builders(dtype, n, bits=bits).items():
        assert len(t) == n
        assert t.kind == kind
        assert t.dtype == np.dtype(dtype)
        assert t.morton_bits == bits
        assert t.children.shape == (n - 1, 2) and t.children.dtype == np.int32
        assert t.parent.shape == (2 * n - 1,) and t.parent.dtype == np.int32
        assert t.lower.shape == (2 * n - 1, 3) and t.lower.dtype == np.dtype(dtype)
        assert t.upper.shape == (2 * n - 1, 3) and t.upper.dtype == np.dtype(dtype)
        assert t.order.shape == (n,) and t.order.dtype == np.int32
        assert t.morton.shape == (n,) and t.morton.dtype == CODE_DTYPE[bits]
        lo, hi = t.domain
        assert lo.shape == (3,) and hi.shape == (3,)
        assert lo.dtype == np.dtype(dtype) and hi.dtype == np.dtype(dtype)
        assert np.all(hi >= lo)
        # the cube: same side on every axis
        side = hi - lo
        assert np.all(side == side.max()) or np.allclose(side, side.max(), rtol=1e-6)
        assert t.parent[0] == -1
        assert np.count_nonzero(t.parent == -1) == 1
        assert f"{n} {kind}" in repr(t)


def test_default_morton_bits_is_63():
    t = zorder.BVH.from_points(np.random.default_rng(0).random((10, 3)))
    assert t.morton_bits == 63 and t.morton.dtype == np.uint64


def test_timings():
    for t in all_builders(n=1000).values():
        tm = t.timings
        assert set(tm) == {"bounds", "morton", "sort", "build", "boxes", "total"}
        for k, v in tm.items():
            assert isinstance(v, float), k
            assert v >= 0 and np.isfinite(v), k
        parts = sum(tm[k] for k in ("bounds", "morton", "sort", "build", "boxes"))
        assert tm["total"] >= 0.999 * parts - 1e-6


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_outputs_read_only(name):
    t = all_builders(n=20)["points"]
    a = getattr(t, name)
    assert not a.flags.writeable
    with pytest.raises(ValueError):
        a[0] = a[0]
    with pytest.raises(ValueError):
        a[...] = 0
    with pytest.raises(ValueError):
        a.setflags(write=True)
    # in-place ufunc with out= is refused too
    with pytest.raises(ValueError):
        np.add(a, 0, out=a, casting="unsafe")


def test_domain_arrays_do_not_alias_tree():
    t = all_builders(n=20)["points"]
    lo, hi = t.domain
    lo[0] = 123.0  # a fresh array; must not change the tree
    assert t.domain[0][0] != 123.0


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_no_copy_on_access(name):
    t = all_builders(n=50)["boxes"]
    a, b = getattr(t, name), getattr(t, name)
    assert np.shares_memory(a, b)
    assert a.__array_interface__["data"][0] == b.__array_interface__["data"][0]


def test_arrays_outlive_tree():
    n = 3000
    p = make_points("uniform", n, 7, np.float64)
    t = zorder.BVH.from_points(p)
    arrs = {k: getattr(t, k) for k in ARRAY_NAMES}
    copies = {k: v.copy() for k, v in arrs.items()}
    del t
    gc.collect()
    # churn the allocator to make use-after-free visible
    junk = [zorder.BVH.from_points(make_points("uniform", n, s, np.float64)) for s in range(5)]
    junk2 = [np.full(6 * n, 9.0) for _ in range(20)]
    for k in ARRAY_NAMES:
        np.testing.assert_array_equal(arrs[k], copies[k], err_msg=k)
    del junk, junk2


def test_tree_outlives_input():
    p = make_points("clustered", 500, 8, np.float32)
    q = p.copy()
    t = zorder.BVH.from_points(q)
    before = {k: getattr(t, k).copy() for k in ARRAY_NAMES}
    q[:] = 0  # mutating (or deleting) the input must not affect the tree
    del q
    gc.collect()
    for k in ARRAY_NAMES:
        np.testing.assert_array_equal(getattr(t, k), before[k], err_msg=k)
    check_invariants(t, p, p)


def test_direct_construction_refused():
    with pytest.raises(TypeError):
        zorder.BVH(None)


# -- n = 1, 2 -------------------------------------------------------------------
@pytest.mark.parametrize("bits", [30, 63])
@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_single_primitive(dtype, bits):
    p = np.array([[1.5, -2.0, 3.25]], dtype=dtype)
    cases = {
        "points": (zorder.BVH.from_points(p, morton_bits=bits), p, p),
        "boxes": (zorder.BVH.from_boxes(p - 1, p + 2, morton_bits=bits), p - 1, p + 2),
    }
    v = np.array([[0, 0, 0], [1, 2, 3], [-1, 5, 0.5], [9, 9, 9]], dtype=dtype)
    f = np.array([[2, 0, 1]], dtype=np.int32)
    tlo, thi = triangle_boxes(v, f)
    cases["triangles"] = (zorder.BVH.from_triangles(v, f, morton_bits=bits), tlo, thi)
    for kind, (t, lo, hi) in cases.items():
        assert len(t) == 1
        assert t.children.shape == (0, 2) and t.children.dtype == np.int32
        assert t.parent.tolist() == [-1]
        assert t.order.tolist() == [0]
        assert t.morton.tolist() == [0] and t.morton.dtype == CODE_DTYPE[bits]
        np.testing.assert_array_equal(t.lower, lo)
        np.testing.assert_array_equal(t.upper, hi)
        dlo, dhi = t.domain
        c = (lo * lo.dtype.type(0.5) + hi * hi.dtype.type(0.5))[0]
        np.testing.assert_array_equal(dlo, c)
        np.testing.assert_array_equal(dhi, c)
        check_invariants(t, lo, hi)
        check_morton(t, lo, hi)


def test_two_primitives():
    p = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    t = zorder.BVH.from_points(p)
    assert t.order.tolist() == [1, 0]
    assert t.children.tolist() == [[1, 2]]
    assert t.parent.tolist() == [-1, 0, 0]
    np.testing.assert_array_equal(t.lower[0], [0, 0, 0])
    np.testing.assert_array_equal(t.upper[0], [1, 1, 1])
    # duplicates: split on the index
    t = zorder.BVH.from_points(np.zeros((2, 3)))
    assert t.order.tolist() == [0, 1]
    assert t.children.tolist() == [[1, 2]]


def test_three_primitives_layout():
    # sorted codes 0, 0, max: root splits [0,1] | [2]; left internal node is 1
    p = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    t = zorder.BVH.from_points(p)
    assert t.order.tolist() == [1, 2, 0]
    assert t.children.tolist() == [[1, 4], [2, 3]]
    assert t.parent.tolist() == [-1, 0, 1, 1, 0]


def test_threads_none_and_many():
    p = make_points("clustered", 5000, 9, np.float64)
    base = zorder.BVH.from_points(p, threads=1)
    assert isinstance(zorder.max_threads(), int) and zorder.max_threads() >= 1
    for th in [None, 2, 3, 7, 64, zorder.max_threads(), np.int64(2)]:
        assert_identical(base, zorder.BVH.from_points(p, threads=th))


def test_numpy_integer_morton_bits():
    p = make_points("uniform", 64, 1, np.float64)
    assert zorder.BVH.from_points(p, morton_bits=np.int32(30)).morton.dtype == np.uint32
    assert zorder.BVH.from_points(p, morton_bits=np.int64(63)).morton.dtype == np.uint64


def test_repeat_builds_identical():
    p = make_points("grid", 3000, 10, np.float32)
    a = zorder.BVH.from_points(p, threads=2)
    for _ in range(5):
        assert_identical(a, zorder.BVH.from_points(p, threads=2))


# -- accepted input layouts ---------------------------------------------------
def layouts(a: np.ndarray):
    """Same values as `a` in other layouts: strided, Fortran, read-only, lists."""
    big = np.empty((a.shape[0] * 2, a.shape[1]), dtype=a.dtype)
    big[::2] = a
    big[1::2] = -12345  # garbage in between
    out = {
        "strided_rows": big[::2],
        "fortran": np.asfortranarray(a),
        "column_slice": np.concatenate([a, np.zeros_like(a)], axis=1)[:, :3],
        "reversed_cols": np.ascontiguousarray(a[:, ::-1])[:, ::-1],
    }
    ro = a.copy()
    ro.setflags(write=False)
    out["readonly"] = ro
    ro_strided = big[::2]
    ro_strided.setflags(write=False)
    out["readonly_strided"] = ro_strided
    for k, v in out.items():
        assert np.array_equal(v, a), k
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_points_layouts(dtype):
    p = make_points("clustered", 700, 12, dtype)
    ref = zorder.BVH.from_points(p)
    for name, q in layouts(p).items():
        assert_identical(ref, zorder.BVH.from_points(q))
    assert not (ref.lower.base is p)


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_boxes_layouts(dtype):
    lo, hi = make_boxes("uniform", 700, 13, dtype)
    ref = zorder.BVH.from_boxes(lo, hi)
    lay_lo, lay_hi = layouts(lo), layouts(hi)
    for name in lay_lo:
        assert_identical(ref, zorder.BVH.from_boxes(lay_lo[name], hi))
        assert_identical(ref, zorder.BVH.from_boxes(lo, lay_hi[name]))
        assert_identical(ref, zorder.BVH.from_boxes(lay_lo[name], lay_hi[name]))


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_triangles_layouts(dtype):
    v, f = make_triangles("clustered", 700, 14, dtype)
    ref = zorder.BVH.from_triangles(v, f)
    lo, hi = triangle_boxes(v, f)
    check_invariants(ref, lo, hi)
    check_morton(ref, lo, hi)
    for name, vv in layouts(v).items():
        assert_identical(ref, zorder.BVH.from_triangles(vv, f))
    for name, ff in layouts(f).items():
        assert_identical(ref, zorder.BVH.from_triangles(v, ff))


@pytest.mark.parametrize("fdtype", [np.int32, np.int64, np.uint32, np.int16, np.uint16, np.uint64, np.intp])
def test_face_dtypes(fdtype):
    v, f = make_triangles("uniform", 300, 15, np.float64)
    assert v.shape[0] < 2**15
    ref = zorder.BVH.from_triangles(v, f)
    t = zorder.BVH.from_triangles(v, f.astype(fdtype))
    assert_identical(ref, t)
    ff = f.astype(fdtype)
    ff.setflags(write=False)
    assert_identical(ref, zorder.BVH.from_triangles(v, np.asfortranarray(ff)))


def test_list_inputs():
    p = [[0.0, 1.0, 2.0], [3.0, -1.0, 0.5], [1.0, 1.0, 1.0]]
    a = zorder.BVH.from_points(p)
    assert a.dtype == np.float64
    assert_identical(a, zorder.BVH.from_points(np.array(p)))
    lo = [[0, 0, 0], [1, 1, 1]]
    hi = [[1, 1, 1], [2, 3, 4]]
    b = zorder.BVH.from_boxes(lo, hi)
    assert_identical(b, zorder.BVH.from_boxes(np.array(lo, float), np.array(hi, float)))
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    f = [[0, 1, 2], [0, 2, 3], [1, 2, 3]]
    c = zorder.BVH.from_triangles(v, f)
    assert_identical(c, zorder.BVH.from_triangles(np.array(v, float), np.array(f, np.int32)))


def test_triangles_ignore_unreferenced_vertices():
    # far-away unreferenced vertices must not change the domain or codes
    v, f = make_triangles("uniform", 200, 16, np.float64)
    extra = np.concatenate([v, np.full((5, 3), 1e9), np.full((5, 3), -1e9)])
    a = zorder.BVH.from_triangles(v, f)
    b = zorder.BVH.from_triangles(extra, f)
    assert_identical(a, b)


def test_triangle_vertex_order_irrelevant():
    v, f = make_triangles("clustered", 500, 17, np.float32)
    a = zorder.BVH.from_triangles(v, f)
    for perm in ([1, 2, 0], [2, 1, 0], [0, 2, 1]):
        assert_identical(a, zorder.BVH.from_triangles(v, np.ascontiguousarray(f[:, perm])))


def test_points_equal_zero_extent_boxes():
    p = make_points("clustered", 1000, 18, np.float64)
    assert_identical(zorder.BVH.from_points(p), zorder.BVH.from_boxes(p, p.copy()))


def test_degenerate_triangles_equal_points():
    p = make_points("uniform", 400, 19, np.float32)
    f = np.repeat(np.arange(400, dtype=np.int32)[:, None], 3, axis=1)
    assert_identical(zorder.BVH.from_points(p), zorder.BVH.from_triangles(p, f))


def test_signed_zero_and_negative_coordinates():
    p = np.array([[-0.0, 0.0, -0.0], [0.0, -0.0, 0.0], [-1.0, -2.0, -3.0], [-0.5, 0.0, -0.0]])
    t = zorder.BVH.from_points(p)
    check_invariants(t, p, p)
    check_morton(t, p, p)


def test_input_not_modified():
    v, f = make_triangles("uniform", 300, 20, np.float32)
    v0, f0 = v.copy(), f.copy()
    zorder.BVH.from_triangles(v, f, morton_bits=30)
    assert np.array_equal(v, v0) and np.array_equal(f, f0)
    lo, hi = make_boxes("uniform", 300, 20, np.float64)
    lo0, hi0 = lo.copy(), hi.copy()
    zorder.BVH.from_boxes(lo, hi)
    assert np.array_equal(lo, lo0) and np.array_equal(hi, hi0)


# -- determinism across thread counts around the parallel thresholds -----------
@pytest.mark.parametrize("bits", [30, 63])
@pytest.mark.parametrize("dist", ["uniform", "grid", "duplicate", "clustered"])
@pytest.mark.parametrize("n", [2047, 2048, 2049, 4095, 4096, 4097, 20011], ids=lambda n: f"n{n}")
def test_thread_count_sweep_identical(n, dist, bits):
    p = make_points(dist, n, n + 7, np.float64)
    base = zorder.BVH.from_points(p, threads=1, morton_bits=bits)
    for th in [2, 3, 5, 16, 33]:
        assert_identical(base, zorder.BVH.from_points(p, threads=th, morton_bits=bits))
    lo, hi = make_boxes(dist, n, n + 7, np.float32)
    base = zorder.BVH.from_boxes(lo, hi, threads=1, morton_bits=bits)
    for th in [2, 7]:
        assert_identical(base, zorder.BVH.from_boxes(lo, hi, threads=th, morton_bits=bits))


def test_concurrent_builds_from_python_threads():
    # the core drops the GIL: simultaneous builds must not interfere
    from concurrent.futures import ThreadPoolExecutor

    inputs = [make_points(d, 30000, s, np.float64) for s, d in enumerate(["uniform", "grid", "clustered", "collinear"])]
    expected = [zorder.BVH.from_points(p, threads=1) for p in inputs]
    with ThreadPoolExecutor(max_workers=4) as ex:
        got = list(ex.map(lambda p: zorder.BVH.from_points(p, threads=2), inputs * 3))
    for i, t in enumerate(got):
        assert_identical(expected[i % 4], t)


@pytest.mark.parametrize("bits", [30, 63])
@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_subnormal_coordinates(dtype, bits):
    tiny = np.finfo(dtype).smallest_subnormal
    p = (np.random.default_rng(4).integers(0, 1000, (500, 3)) * tiny).astype(dtype)
    t = zorder.BVH.from_points(p, morton_bits=bits)
    check_morton(t, p, p)
    check_invariants(t, p, p)


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=lambda d: np.dtype(d).name)
def test_extreme_finite_coordinates(dtype):
    # centres near the float limits must not overflow (lo*0.5 + hi*0.5)
    big = np.finfo(dtype).max
    lo = np.array([[-big, -big, -big], [big / 2, 0, 0], [0, 0, 0]], dtype=dtype)
    hi = np.array([[-big / 2, big, 0], [big, 1, 1], [0, 0, 0]], dtype=dtype)
    t = zorder.BVH.from_boxes(lo, hi)
    check_invariants(t, lo, hi)
    assert np.all(np.isfinite(t.lower)) and np.all(np.isfinite(t.upper))


@pytest.mark.parametrize("th", [2**31, 2**40])
def test_huge_thread_count(th):
    p = make_points("uniform", 100, 1, np.float64)
    try:
        t = zorder.BVH.from_points(p, threads=th)
    except ValueError as e:  # an explicit, named refusal is acceptable too
        assert "threads" in str(e)
        return
    assert_identical(zorder.BVH.from_points(p, threads=1), t)


@pytest.mark.parametrize("bits", [30, 63])
def test_signed_zeros_bitwise_deterministic(bits):
    # min/max of -0.0 and +0.0 depend on argument order; the tree's boxes and
    # domain must still be identical bit for bit for any thread count
    rng = np.random.default_rng(77)
    n = 50_000
    p = np.where(rng.random((n, 3)) < 0.5, -0.0, 0.0)
    p[::7] += rng.random((p[::7].shape[0], 3))
    a = zorder.BVH.from_points(p, threads=1, morton_bits=bits)
    for th in (2, 3, None):
        assert_identical(a, zorder.BVH.from_points(p, threads=th, morton_bits=bits))
    check_invariants(a, p, p)
    check_morton(a, p, p)


def test_successive_builds_independent():
    # builds reuse scratch memory: a later build (larger, smaller, other
    # dtype/width/kind) must neither change an earlier tree's arrays nor be
    # affected by stale scratch contents
    from reference import radix_tree_levels

    plan = [(5000, np.float64, 63), (100, np.float32, 30), (70001, np.float64, 30), (3000, np.float32, 63),
            (5000, np.float64, 63), (10, np.float64, 30), (20000, np.float32, 63), (1, np.float32, 63)]
    kept = []
    for i, (n, dt, bits) in enumerate(plan):
        dist = ["uniform", "grid", "clustered", "duplicate"][i % 4]
        if i % 3 == 2:
            v, f = make_triangles(dist, n, 300 + i, dt)
            t = zorder.BVH.from_triangles(v, f, morton_bits=bits, threads=2)
            lo, hi = triangle_boxes(v, f)
        else:
            lo = hi = make_points(dist, n, 300 + i, dt)
            t = zorder.BVH.from_points(lo, morton_bits=bits, threads=2)
        check_morton(t, lo, hi)
        check_invariants(t, lo, hi)
        ch, par = radix_tree_levels(t.morton, bits)
        np.testing.assert_array_equal(t.children, ch)
        np.testing.assert_array_equal(t.parent, par)
        kept.append((t, {k: getattr(t, k).copy() for k in ARRAY_NAMES}))
        for old, snap in kept:
            for k in ARRAY_NAMES:
                np.testing.assert_array_equal(getattr(old, k), snap[k], err_msg=f"{k} changed by a later build")
