"""method="apetrei" (one fused bottom-up pass, Apetrei 2014) builds exactly the
tree of method="karras" (radix tree, then boxes): every array bit for bit, for
boxes, triangles and points, both code widths, both precisions, any thread
count; on random inputs, the shipped bunny and the real data (skipped cleanly
when /work/shared/data is absent)."""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

import zorder
from conftest import DATA_DIR, make_boxes, make_points, make_triangles

BUNNY = Path(zorder.__file__).resolve().parent / "data" / "stanford_bunny_69k.npz"


def _bytes(a) -> bytes:
    return np.ascontiguousarray(a).tobytes()  # bitwise: -0.0 differs from +0.0


def assert_same_tree(a: zorder.BVH, b: zorder.BVH) -> None:
    for name in ("children", "parent", "lower", "upper", "order", "morton"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert _bytes(x) == _bytes(y), name
    assert all(_bytes(u) == _bytes(v) for u, v in zip(a.domain, b.domain))
    assert (a.kind, a.morton_bits, a.dtype, len(a)) == (b.kind, b.morton_bits, b.dtype, len(b))


def check_all(build, **kw) -> None:
    """Karras on one thread against Apetrei on 1 and 2 threads, both widths."""
    for bits in (30, 63):
        ref = build(morton_bits=bits, threads=1, method="karras", **kw)
        for threads in (1, 2):
            t = build(morton_bits=bits, threads=threads, method="apetrei", **kw)
            assert_same_tree(ref, t)
            assert t.timings["boxes"] == 0.0  # the fused pass is timed as `build`
        assert_same_tree(ref, build(morton_bits=bits, threads=2, **kw))  # the default method


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 3, 33, 1025, 5000])
@pytest.mark.parametrize("dist", ["uniform", "clustered", "duplicate", "grid", "collinear"])
def test_random_inputs(dist, n, dtype):
    seed = 7 * n + 1
    pts = make_points(dist, n, seed, dtype)
    check_all(lambda **kw: zorder.BVH.from_points(pts, **kw))
    lo, hi = make_boxes(dist, n, seed, dtype)
    lo[::3, 0] = -0.0  # signed zeros: the merge order must be (left, right) in both builders
    hi[::3, 0] = np.maximum(hi[::3, 0], 0.0)
    check_all(lambda **kw: zorder.BVH.from_boxes(lo, hi, **kw))
    v, f = make_triangles(dist, n, seed, dtype)
    check_all(lambda **kw: zorder.BVH.from_triangles(v, f, **kw))


def test_shipped_bunny():
    with np.load(BUNNY, allow_pickle=False) as z:
        v, f = z["vertices"], z["faces"]
    check_all(lambda **kw: zorder.BVH.from_triangles(v, f, **kw))
    check_all(lambda **kw: zorder.BVH.from_points(v.astype(np.float64), **kw))


FILES = sorted(p.name for p in DATA_DIR.glob("*.npz")) if DATA_DIR.is_dir() else []


@functools.lru_cache(maxsize=None)
def _load(name):
    with np.load(DATA_DIR / name, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize(
    "name", FILES or [pytest.param(None, marks=pytest.mark.skip(reason=f"real test data not found at {DATA_DIR}"))]
)
def test_real_data(name):
    d = _load(name)
    if "faces" in d:
        check_all(lambda **kw: zorder.BVH.from_triangles(d["vertices"], d["faces"], **kw))
    else:
        check_all(lambda **kw: zorder.BVH.from_points(d["points"], **kw))


@pytest.mark.parametrize("bad", ["Karras", "lbvh", ""])
def test_bad_method_value(bad):
    p = np.zeros((4, 3))
    for build in (
        lambda: zorder.BVH.from_points(p, method=bad),
        lambda: zorder.BVH.from_boxes(p, p, method=bad),
        lambda: zorder.BVH.from_triangles(p, np.zeros((1, 3), np.int32), method=bad),
    ):
        with pytest.raises(ValueError, match="^method"):
            build()


@pytest.mark.parametrize("bad", [1, b"karras", True])
def test_bad_method_type(bad):
    with pytest.raises(TypeError, match="^method"):
        zorder.BVH.from_points(np.zeros((4, 3)), method=bad)
