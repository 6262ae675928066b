"""BVHs over the real meshes and point clouds in <repo>/../shared/data:
invariants, Morton codes / order against the numpy reference, the tree
structure against the vectorised top-down reference, thread-count
independence. Skipped cleanly when the data directory is absent."""
from __future__ import annotations

import functools

import numpy as np
import pytest

import zorder
from conftest import DATA_DIR
from reference import (
    assert_identical,
    check_invariants,
    check_morton,
    radix_tree_levels,
    triangle_boxes,
)

FILES = sorted(p.name for p in DATA_DIR.glob("*.npz")) if DATA_DIR.is_dir() else []
NO_DATA = pytest.param(None, marks=pytest.mark.skip(reason=f"real test data not found at {DATA_DIR}"), id="no-data")


def _params(pred):
    names = [f for f in FILES if pred(f)]
    return names or [NO_DATA]


@functools.lru_cache(maxsize=None)
def load(name):
    with np.load(DATA_DIR / name, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def is_mesh(name):
    return "faces" in load(name)


def mesh_files():
    return _params(lambda f: is_mesh(f))


def cloud_files():
    return _params(lambda f: not is_mesh(f))


def check_structure(t):
    ch, par = radix_tree_levels(t.morton, t.morton_bits)
    np.testing.assert_array_equal(t.children, ch)
    np.testing.assert_array_equal(t.parent, par)


def test_data_dir_is_beside_repo(shared_data):
    assert any(shared_data.glob("*.npz"))


@pytest.mark.parametrize("bits", [63, 30], ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("name", mesh_files())
def test_mesh(name, bits):
    d = load(name)
    v, f = d["vertices"], d["faces"]
    assert v.ndim == 2 and v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3
    t = zorder.BVH.from_triangles(v, f, morton_bits=bits)
    assert len(t) == f.shape[0] and t.dtype == v.dtype and t.kind == "triangles"
    lo, hi = triangle_boxes(v, f)
    check_morton(t, lo, hi)
    check_invariants(t, lo, hi)
    check_structure(t)
    # root box = bounding box of the referenced vertices
    used = v[np.unique(f)]
    np.testing.assert_array_equal(t.lower[0], used.min(axis=0))
    np.testing.assert_array_equal(t.upper[0], used.max(axis=0))
    if bits == 63:
        assert_identical(t, zorder.BVH.from_triangles(v, f, morton_bits=bits, threads=1))
        assert_identical(t, zorder.BVH.from_triangles(v, f.astype(np.int64), morton_bits=bits, threads=2))
        # the same boxes given explicitly build the same tree
        assert_identical(t, zorder.BVH.from_boxes(lo, hi, morton_bits=bits))


@pytest.mark.parametrize("name", _params(lambda f: is_mesh(f) and load(f)["faces"].shape[0] < 120_000))
def test_mesh_float64_and_layouts(name):
    d = load(name)
    v, f = d["vertices"].astype(np.float64), d["faces"]
    t = zorder.BVH.from_triangles(v, f)
    lo, hi = triangle_boxes(v, f)
    check_morton(t, lo, hi)
    check_invariants(t, lo, hi)
    check_structure(t)
    fu = f.astype(np.uint32)
    fu.setflags(write=False)
    assert_identical(t, zorder.BVH.from_triangles(np.asfortranarray(v), fu[::-1][::-1]))


@pytest.mark.parametrize("bits", [63, 30], ids=lambda b: f"{b}bit")
@pytest.mark.parametrize("name", cloud_files())
def test_point_cloud(name, bits):
    p = load(name)["points"]
    assert p.ndim == 2 and p.shape[1] == 3
    t = zorder.BVH.from_points(p, morton_bits=bits)
    assert len(t) == p.shape[0] and t.dtype == p.dtype and t.kind == "points"
    check_morton(t, p, p)
    check_invariants(t, p, p)
    check_structure(t)
    np.testing.assert_array_equal(t.lower[0], p.min(axis=0))
    np.testing.assert_array_equal(t.upper[0], p.max(axis=0))
    if bits == 63:
        assert_identical(t, zorder.BVH.from_points(p, morton_bits=bits, threads=1))


@pytest.mark.parametrize("name", _params(lambda f: not is_mesh(f) and load(f)["points"].dtype == np.float64))
def test_lidar_recentred_float32(name):
    # the README's advice: subtract the minimum before going to float32
    p = load(name)["points"]
    q = (p - p.min(axis=0)).astype(np.float32)
    t = zorder.BVH.from_points(q, morton_bits=30)
    check_morton(t, q, q)
    check_invariants(t, q, q)
