"""Morton codes, order, domain and tree structure against independent numpy
references, over many distributions, sizes, precisions, code widths and
thread counts."""
from __future__ import annotations

import numpy as np
import pytest

import zorder
from conftest import DISTRIBUTIONS, make_boxes, make_points, make_triangles
from reference import (
    AXIS_BITS,
    assert_identical,
    check_invariants,
    check_morton,
    encode_one,
    interleave,
    morton_reference,
    radix_tree_levels,
    radix_tree_recursive,
    sort_reference,
    triangle_boxes,
)

SIZES = [1, 2, 3] + sorted({v for k in range(2, 13) for v in (2**k - 1, 2**k, 2**k + 1)} - {1, 2, 3})
RANDOM_SIZES = [int(s) for s in np.random.default_rng(20240607).integers(4, 3000, 6)]
BITS = [30, 63]
DTYPES = [np.float32, np.float64]


def build(kind, data, bits, threads):
    if kind == "points":
        return zorder.BVH.from_points(data[0], morton_bits=bits, threads=threads)
    if kind == "boxes":
        return zorder.BVH.from_boxes(data[0], data[1], morton_bits=bits, threads=threads)
    return zorder.BVH.from_triangles(data[0], data[1], morton_bits=bits, threads=threads)


def make(kind, dist, n, seed, dtype):
    """(input arrays, primitive lower, primitive upper)."""
    if kind == "points":
        p = make_points(dist, n, seed, dtype)
        return (p,), p, p
    if kind == "boxes":
        lo, hi = make_boxes(dist, n, seed, dtype)
        return (lo, hi), lo, hi
    v, f = make_triangles(dist, n, seed, dtype)
    lo, hi = triangle_boxes(v, f)
    return (v, f), lo, hi


def full_check(kind, dist, n, seed, dtype, bits, structure="recursive"):
    data, plo, phi = make(kind, dist, n, seed, dtype)
    t1 = build(kind, data, bits, 1)
    t2 = build(kind, data, bits, 2)
    tall = build(kind, data, bits, None)
    assert_identical(t1, t2)
    assert_identical(t1, tall)
    assert len(t1) == n
    assert t1.kind == kind and t1.morton_bits == bits and t1.dtype == np.dtype(dtype)
    check_morton(t1, plo, phi)
    check_invariants(t1, plo, phi)
    ref = radix_tree_recursive if structure == "recursive" else radix_tree_levels
    ch_ref, par_ref = ref(t1.morton, bits)
    np.testing.assert_array_equal(t1.children, ch_ref)
    np.testing.assert_array_equal(t1.parent, par_ref)
    return t1


# -- the main matrix: points over every distribution and size -----------------
@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("n_seed", [(n, 1000 + n) for n in SIZES], ids=lambda p: f"n{p[0]}-seed{p[1]}")
@pytest.mark.parametrize("dist", list(DISTRIBUTIONS))
def test_points_vs_reference(dist, n_seed, dtype, bits):
    n, seed = n_seed
    full_check("points", dist, n, seed, dtype, bits)


@pytest.mark.parametrize("seed", [11, 12, 13], ids=lambda s: f"seed{s}")
@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("n", RANDOM_SIZES, ids=lambda n: f"n{n}")
@pytest.mark.parametrize("dist", ["uniform", "clustered", "grid"])
def test_points_random_sizes(dist, n, dtype, bits, seed):
    full_check("points", dist, n, seed, dtype, bits)


# -- boxes and triangles over a thinner matrix --------------------------------
KIND_SIZES = [1, 2, 3, 5, 16, 17, 63, 255, 256, 1023, 1025, 2049]


@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("n_seed", [(n, 2100 + n) for n in KIND_SIZES], ids=lambda p: f"n{p[0]}-seed{p[1]}")
@pytest.mark.parametrize("dist", list(DISTRIBUTIONS))
@pytest.mark.parametrize("kind", ["boxes", "triangles"])
def test_boxes_triangles_vs_reference(kind, dist, n_seed, dtype, bits):
    n, seed = n_seed
    full_check(kind, dist, n, seed, dtype, bits)


# -- the vectorised structure reference used for big inputs agrees ----------
@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("dist", list(DISTRIBUTIONS))
@pytest.mark.parametrize("seed", [31, 32], ids=lambda s: f"seed{s}")
def test_levels_reference_matches_recursive(dist, bits, seed):
    rng = np.random.default_rng(seed)
    for n in [1, 2, 3, 4, 7, 100, int(rng.integers(5, 3000))]:
        p = make_points(dist, n, seed, np.float64)
        codes, _ = sort_reference(morton_reference(p, p, bits))
        a = radix_tree_recursive(codes, bits)
        b = radix_tree_levels(codes, bits)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("n, seed, dtype, bits", [
    (50_000, 41, np.float32, 30), (50_000, 42, np.float64, 63), (2**17 + 1, 43, np.float32, 63),
    (2**17 - 1, 44, np.float64, 30)], ids=lambda v: f"{v}" if isinstance(v, int) else None)
@pytest.mark.parametrize("dist", ["uniform", "clustered", "grid", "collinear"])
def test_larger_points_levels_reference(dist, n, seed, dtype, bits):
    full_check("points", dist, n, seed, dtype, bits, structure="levels")


# -- Morton reference sanity, hand-checked cases -------------------------------
def test_interleave_reference_known_values():
    # x takes the highest bit of every triple
    q = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [1023, 1023, 1023]], dtype=np.uint64)
    c = interleave(q, 30)
    assert c.tolist() == [0b100, 0b010, 0b001, 0b100000, 2**30 - 1]
    q63 = np.array([[2**21 - 1] * 3, [2**20, 0, 0]], dtype=np.uint64)
    c63 = interleave(q63, 63)
    assert c63.tolist() == [2**63 - 1, 1 << 62]
    for qx, qy, qz in [(5, 3, 7), (1000, 1, 512), (0, 1023, 0)]:
        assert interleave(np.array([[qx, qy, qz]], dtype=np.uint64), 30)[0] == encode_one(qx, qy, qz, 30)


@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
def test_known_corner_codes(bits):
    # key points at the domain corners: the max corner clamps to 2^b - 1
    p = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    t = zorder.BVH.from_points(p, morton_bits=bits)
    m = (1 << AXIS_BITS[bits]) - 1
    expect = [encode_one(0, 0, 0, bits), encode_one(m, m, m, bits), encode_one(m, 0, 0, bits),
              encode_one(0, m, 0, bits), encode_one(0, 0, m, bits)]
    order = np.lexsort((np.arange(5), expect))
    assert t.morton.tolist() == sorted(expect)
    assert t.order.tolist() == order.tolist()
    lo, hi = t.domain
    assert lo.tolist() == [0, 0, 0] and hi.tolist() == [1, 1, 1]


@pytest.mark.parametrize("bits", BITS, ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_cell_boundaries(bits, dtype):
    # key points exactly on cell boundaries and one ulp either side
    b = AXIS_BITS[bits]
    cells = np.arange(0, 2**b + 1, max(1, 2**b // 64), dtype=np.float64) / 2**b
    x = cells.astype(dtype)
    up = np.nextafter(x, dtype(2)).astype(dtype)
    dn = np.nextafter(x, dtype(-1)).astype(dtype)
    xs = np.clip(np.concatenate([x, up, dn]), 0, 1).astype(dtype)
    p = np.zeros((xs.size + 2, 3), dtype=dtype)
    p[: xs.size, 0] = xs
    p[: xs.size, 1] = xs[::-1]
    p[-2] = 0
    p[-1] = 1  # pins the domain to the unit cube
    t = zorder.BVH.from_points(p, morton_bits=bits)
    check_morton(t, p, p)
    check_invariants(t, p, p)


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_side_zero_all_codes_zero(dtype):
    p = np.full((33, 3), 7.25, dtype=dtype)
    for bits in BITS:
        t = zorder.BVH.from_points(p, morton_bits=bits)
        assert np.all(t.morton == 0)
        assert t.order.tolist() == list(range(33))
        lo, hi = t.domain
        assert lo.tolist() == [7.25] * 3 and hi.tolist() == [7.25] * 3
        check_invariants(t, p, p)


def test_float32_quantisation_in_float32():
    # A case where float32 and float64 arithmetic give different cells:
    # the reference (float32) must match; this guards against the core
    # silently promoting float32 input to double.
    rng = np.random.default_rng(5)
    found = None
    for _ in range(200):
        p = (rng.random((64, 3)) * 3.7 + 1e3).astype(np.float32)
        q32 = morton_reference(p, p, 63)
        q64 = morton_reference(p.astype(np.float64), p.astype(np.float64), 63)
        if not np.array_equal(q32, q64):
            found = p
            break
    assert found is not None, "no distinguishing case found (test generator issue)"
    t = zorder.BVH.from_points(found, morton_bits=63)
    check_morton(t, found, found)


def test_huge_range_does_not_crash():
    # the key span overflows to inf in float32; the contract's formula is
    # undefined there, but the tree must still be valid
    p = np.array([[-3e38, 0, 0], [3e38, 1, 1], [0, 0, 0], [1, 2, 3]], dtype=np.float32)
    t = zorder.BVH.from_points(p)
    check_invariants(t, p, p)


# -- the checkers themselves catch corrupted trees ------------------------------
class FakeTree:
    def __init__(self, t, **override):
        self.morton_bits = t.morton_bits
        self._n = len(t)
        self.domain = t.domain
        for k in ("children", "parent", "lower", "upper", "order", "morton"):
            setattr(self, k, override.get(k, getattr(t, k).copy()))

    def __len__(self):
        return self._n


def _corruptions(t):
    n = len(t)
    ch = t.children.copy()
    ch[[3, 5]] = ch[[5, 3]]  # two nodes swap their children
    yield "swap-children", {"children": ch}
    ch = t.children.copy()
    ch[0] = ch[0, ::-1]
    yield "left-right", {"children": ch}
    par = t.parent.copy()
    par[n + 3] = (par[n + 3] + 1) % (n - 1)
    yield "parent", {"parent": par}
    lo = t.lower.copy()
    lo[2, 1] -= 1e-9
    yield "internal-box", {"lower": lo}
    hi = t.upper.copy()
    hi[n + 1, 0] += 1.0
    yield "leaf-box", {"upper": hi}
    order = t.order.copy()
    order[[0, 1]] = order[[1, 0]]
    yield "order", {"order": order}
    m = t.morton.copy()
    m[-1] ^= 1
    yield "morton", {"morton": m}


def test_checkers_reject_corrupted_trees():
    p = make_points("uniform", 64, 123, np.float64)
    t = zorder.BVH.from_points(p)
    check_invariants(FakeTree(t), p, p)
    check_morton(FakeTree(t), p, p)
    ch_ref, par_ref = radix_tree_recursive(t.morton, 63)
    for name, override in _corruptions(t):
        f = FakeTree(t, **override)
        caught = False
        for check in (lambda: check_invariants(f, p, p), lambda: check_morton(f, p, p),
                      lambda: np.testing.assert_array_equal(f.children, ch_ref),
                      lambda: np.testing.assert_array_equal(f.parent, par_ref)):
            try:
                check()
            except AssertionError:
                caught = True
        assert caught, f"corruption {name!r} went unnoticed"
