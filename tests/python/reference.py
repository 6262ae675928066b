"""Independent numpy references for zorder's BVH contract.

Written from the written contract (and Karras 2012, section 4 / Figure 3), not
from the C++ sources:

* Morton quantisation (``morton_reference``): key point = box centre
  ``lo*0.5 + hi*0.5`` in the input dtype; domain lo = min key point per axis,
  side = max over axes of (max - min); q = clamp(floor((c - lo) / side * 2^b),
  0, 2^b - 1) in the input precision (side == 0 -> q = 0); bits interleaved
  with x highest in every triple.
* Radix tree (``radix_tree_recursive`` and the vectorised, level-by-level
  ``radix_tree_levels``): top-down split of the sorted augmented keys
  (code, sorted position) at their first differing bit, nodes numbered as in
  the paper's Figure 3.
* Invariants (``check_invariants``): everything the tree must satisfy on its
  own, checked with vectorised numpy so that it also runs on ~1M primitives.
"""
from __future__ import annotations

import bisect
import sys

import numpy as np

AXIS_BITS = {30: 10, 63: 21}
CODE_DTYPE = {30: np.uint32, 63: np.uint64}


# ---------------------------------------------------------------------------
# primitive boxes
# ---------------------------------------------------------------------------
def triangle_boxes(vertices: np.ndarray, faces: np.ndarray):
    """(lower, upper) of every triangle: min/max of its three vertices."""
    tri = np.asarray(vertices)[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    return tri.min(axis=1), tri.max(axis=1)


def point_boxes(points: np.ndarray):
    p = np.asarray(points)
    return p, p


# ---------------------------------------------------------------------------
# Morton codes
# ---------------------------------------------------------------------------
def key_points(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    dt = lower.dtype
    h = dt.type(0.5)
    return (lower * h + upper * h).astype(dt, copy=False)


def domain_reference(lower: np.ndarray, upper: np.ndarray):
    """(lo (3,), side scalar) of the Morton cube, in the input dtype."""
    c = key_points(lower, upper)
    lo = c.min(axis=0)
    side = (c.max(axis=0) - lo).max()
    return lo, lower.dtype.type(side)


def quantise(lower: np.ndarray, upper: np.ndarray, bits: int) -> np.ndarray:
    """(n, 3) integer cell coordinates, computed in the input precision."""
    dt = lower.dtype
    b = AXIS_BITS[bits]
    c = key_points(lower, upper)
    lo, side = domain_reference(lower, upper)
    n = c.shape[0]
    if side == 0:
        return np.zeros((n, 3), dtype=np.uint64)
    cells = dt.type(2**b)
    with np.errstate(all="ignore"):
        t = ((c - lo) / side) * cells
    assert t.dtype == dt
    t = np.floor(t)
    t = np.clip(t, dt.type(0), dt.type(2**b - 1))
    return t.astype(np.uint64)


def interleave(q: np.ndarray, bits: int) -> np.ndarray:
    """Bit k of qx -> code bit 3k+2, of qy -> 3k+1, of qz -> 3k (plain loop)."""
    b = AXIS_BITS[bits]
    q = q.astype(np.uint64)
    code = np.zeros(q.shape[0], dtype=np.uint64)
    one = np.uint64(1)
    for k in range(b):
        kk = np.uint64(k)
        for axis, off in ((0, 2), (1, 1), (2, 0)):
            bit = (q[:, axis] >> kk) & one
            code |= bit << np.uint64(3 * k + off)
    return code.astype(CODE_DTYPE[bits])


def morton_reference(lower: np.ndarray, upper: np.ndarray, bits: int) -> np.ndarray:
    """Unsorted Morton code of every primitive (input order)."""
    return interleave(quantise(lower, upper, bits), bits)


def sort_reference(codes: np.ndarray):
    """(sorted codes, order): (code, index) ascending, ties by index."""
    order = np.lexsort((np.arange(codes.shape[0]), codes)).astype(np.int32)
    return codes[order], order


def encode_one(qx: int, qy: int, qz: int, bits: int) -> int:
    """Scalar interleave, bit by bit, as a second independent spelling."""
    b = AXIS_BITS[bits]
    code = 0
    for k in range(b):
        code |= ((qx >> k) & 1) << (3 * k + 2)
        code |= ((qy >> k) & 1) << (3 * k + 1)
        code |= ((qz >> k) & 1) << (3 * k)
    return code


# ---------------------------------------------------------------------------
# radix tree: naive recursive reference (small n)
# ---------------------------------------------------------------------------
def radix_tree_recursive(sorted_codes: np.ndarray, bits: int):
    """(children (n-1, 2), parent (2n-1,)) by top-down recursion over the
    augmented keys k'_i = (code_i << 32) | i (Python ints, no overflow)."""
    n = int(sorted_codes.shape[0])
    keys = [(int(c) << 32) | i for i, c in enumerate(sorted_codes.tolist())]
    children = np.full((max(n - 1, 0), 2), -7, dtype=np.int64)
    parent = np.full(2 * n - 1, -7, dtype=np.int64)
    parent[0] = -1
    if n == 1:
        return children.astype(np.int32), parent.astype(np.int32)

    def split(first: int, last: int) -> int:
        diff = keys[first] ^ keys[last]
        assert diff != 0
        bit = diff.bit_length() - 1
        # last position in [first, last] whose key has 0 at `bit`: keys in
        # the range share every bit above `bit`, so those with 0 come first
        threshold = (keys[last] >> bit) << bit
        g = bisect.bisect_left(keys, threshold, first, last + 1) - 1
        assert first <= g < last and (keys[g] >> bit) & 1 == 0 and (keys[g + 1] >> bit) & 1 == 1
        return g

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 10000))
    try:
        def build(node: int, first: int, last: int) -> None:
            g = split(first, last)
            left = n - 1 + g if g == first else g
            right = n - 1 + g + 1 if g + 1 == last else g + 1
            children[node] = (left, right)
            parent[left] = node
            parent[right] = node
            if g != first:
                build(left, first, g)
            if g + 1 != last:
                build(right, g + 1, last)

        build(0, 0, n - 1)
    finally:
        sys.setrecursionlimit(old)
    return children.astype(np.int32), parent.astype(np.int32)


# ---------------------------------------------------------------------------
# radix tree: vectorised level-by-level reference (large n)
# ---------------------------------------------------------------------------
def _highest_bit(x: np.ndarray) -> np.ndarray:
    """Value of the highest set bit of every (nonzero) uint64 in x."""
    x = x.astype(np.uint64)
    for s in (1, 2, 4, 8, 16, 32):
        x |= x >> np.uint64(s)
    return x - (x >> np.uint64(1))


def radix_tree_levels(sorted_codes: np.ndarray, bits: int):
    """Same tree as radix_tree_recursive, one numpy pass per tree level."""
    n = int(sorted_codes.shape[0])
    codes = sorted_codes.astype(np.uint64)
    children = np.full((max(n - 1, 0), 2), -7, dtype=np.int64)
    parent = np.full(2 * n - 1, -7, dtype=np.int64)
    parent[0] = -1
    if n == 1:
        return children.astype(np.int32), parent.astype(np.int32)
    node = np.array([0], dtype=np.int64)
    first = np.array([0], dtype=np.int64)
    last = np.array([n - 1], dtype=np.int64)
    levels = 0
    while node.size:
        levels += 1
        assert levels <= bits + 33, "reference tree deeper than the key length"
        cf, cl = codes[first], codes[last]
        gamma = np.empty_like(first)
        dif = cf != cl
        if dif.any():
            hb = _highest_bit(cf[dif] ^ cl[dif])
            threshold = cl[dif] & ~(hb - np.uint64(1))  # prefix, the bit, then zeros
            gamma[dif] = np.searchsorted(codes, threshold, side="left") - 1
        same = ~dif
        if same.any():
            # all codes equal in the range: split on the sorted position
            f, l = first[same], last[same]
            hb = _highest_bit((f ^ l).astype(np.uint64)).astype(np.int64)
            gamma[same] = (l & ~(hb - 1)) - 1
        assert np.all((gamma >= first) & (gamma < last))
        left = np.where(gamma == first, n - 1 + gamma, gamma)
        right = np.where(gamma + 1 == last, n - 1 + gamma + 1, gamma + 1)
        children[node, 0] = left
        children[node, 1] = right
        parent[left] = node
        parent[right] = node
        li = gamma != first
        ri = gamma + 1 != last
        node = np.concatenate([left[li], right[ri]])
        new_first = np.concatenate([first[li], gamma[ri] + 1])
        new_last = np.concatenate([gamma[li], last[ri]])
        first, last = new_first, new_last
    return children.astype(np.int32), parent.astype(np.int32)


# ---------------------------------------------------------------------------
# invariants
# ---------------------------------------------------------------------------
def check_invariants(bvh, prim_lower: np.ndarray, prim_upper: np.ndarray) -> None:
    """Assert every structural and box invariant of a built tree."""
    n = len(bvh)
    assert n == prim_lower.shape[0]
    ch, par = bvh.children, bvh.parent
    lo, hi, order, morton = bvh.lower, bvh.upper, bvh.order, bvh.morton
    dt = prim_lower.dtype

    assert ch.shape == (n - 1, 2) and ch.dtype == np.int32
    assert par.shape == (2 * n - 1,) and par.dtype == np.int32
    assert lo.shape == (2 * n - 1, 3) and hi.shape == (2 * n - 1, 3)
    assert lo.dtype == dt and hi.dtype == dt
    assert order.shape == (n,) and order.dtype == np.int32
    assert morton.shape == (n,)
    assert morton.dtype == CODE_DTYPE[bvh.morton_bits]

    # order is a permutation; codes sorted; ties by input index
    assert np.array_equal(np.sort(order), np.arange(n))
    assert np.all(morton[1:] >= morton[:-1])
    eq = morton[1:] == morton[:-1]
    assert np.all(order[1:][eq] > order[:-1][eq])

    # leaf boxes are the primitive boxes of `order`
    assert np.array_equal(lo[n - 1:], prim_lower[order])
    assert np.array_equal(hi[n - 1:], prim_upper[order])

    assert par[0] == -1
    if n == 1:
        return

    # children: every node but the root is the child of exactly one node
    flat = ch.ravel().astype(np.int64)
    assert flat.min() >= 1 and flat.max() <= 2 * n - 2
    counts = np.bincount(flat, minlength=2 * n - 1)
    assert counts[0] == 0
    assert np.all(counts[1:] == 1)
    # parent/children agree
    assert np.array_equal(par[ch[:, 0]], np.arange(n - 1))
    assert np.array_equal(par[ch[:, 1]], np.arange(n - 1))
    assert np.all(ch[:, 0] != ch[:, 1])

    # every node reached exactly once from the root (level order)
    visits = np.zeros(2 * n - 1, dtype=np.int64)
    levels = []
    frontier = np.array([0], dtype=np.int64)
    while frontier.size:
        assert len(levels) <= 2 * n, "cycle or runaway depth"
        visits[frontier] += 1
        levels.append(frontier)
        internal = frontier[frontier < n - 1]
        frontier = ch[internal].ravel().astype(np.int64)
    assert np.all(visits == 1), "some node not reached exactly once from the root"

    # leaf ranges, bottom-up: contiguous, and the node index is one end
    first = np.empty(2 * n - 1, dtype=np.int64)
    last = np.empty(2 * n - 1, dtype=np.int64)
    first[n - 1:] = np.arange(n)
    last[n - 1:] = np.arange(n)
    for level in reversed(levels):
        internal = level[level < n - 1]
        if internal.size == 0:
            continue
        l, r = ch[internal, 0], ch[internal, 1]
        assert np.all(last[l] + 1 == first[r]), "children's leaf ranges not adjacent"
        first[internal] = first[l]
        last[internal] = last[r]
    assert first[0] == 0 and last[0] == n - 1
    idx = np.arange(n - 1)
    assert np.all((first[: n - 1] == idx) | (last[: n - 1] == idx)), "node index is not an end of its range"

    # internal boxes: exactly the union of the two children
    l, r = ch[:, 0], ch[:, 1]
    assert np.array_equal(lo[: n - 1], np.minimum(lo[l], lo[r]))
    assert np.array_equal(hi[: n - 1], np.maximum(hi[l], hi[r]))


def check_morton(bvh, prim_lower: np.ndarray, prim_upper: np.ndarray) -> None:
    """Morton codes, order and domain against the numpy reference."""
    bits = bvh.morton_bits
    codes = morton_reference(prim_lower, prim_upper, bits)
    ref_sorted, ref_order = sort_reference(codes)
    assert bvh.morton.dtype == CODE_DTYPE[bits]
    if not np.array_equal(bvh.morton, ref_sorted):
        bad = np.flatnonzero(bvh.morton != ref_sorted)
        raise AssertionError(f"{bad.size} Morton codes differ from the reference, first at sorted position {bad[0]}")
    np.testing.assert_array_equal(bvh.order, ref_order)
    lo_ref, side_ref = domain_reference(prim_lower, prim_upper)
    dlo, dhi = bvh.domain
    assert dlo.dtype == prim_lower.dtype and dhi.dtype == prim_lower.dtype
    np.testing.assert_array_equal(dlo, lo_ref)
    np.testing.assert_array_equal(dhi, (lo_ref + side_ref).astype(prim_lower.dtype))


def arrays(bvh) -> dict:
    lo, hi = bvh.domain
    return {
        "children": bvh.children,
        "parent": bvh.parent,
        "lower": bvh.lower,
        "upper": bvh.upper,
        "order": bvh.order,
        "morton": bvh.morton,
        "domain_lo": lo,
        "domain_hi": hi,
    }


def assert_identical(a, b) -> None:
    """Every array of two trees equal bit for bit (dtype, shape and bytes)."""
    aa, bb = arrays(a), arrays(b)
    for k in aa:
        x, y = aa[k], bb[k]
        assert x.dtype == y.dtype, k
        assert x.shape == y.shape, k
        assert x.tobytes() == y.tobytes(), f"{k} differs bit for bit"
