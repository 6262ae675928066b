"""Shared fixtures and input generators for the zorder Python suite."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # so test modules can `import reference`

REPO = HERE.parent.parent
# shared/ sits beside the repository (the repo may be cloned elsewhere by CI)
DATA_DIR = Path(os.environ.get("ZORDER_TEST_DATA", REPO.parent / "shared" / "data"))


def data_dir() -> Path:
    if not DATA_DIR.is_dir() or not any(DATA_DIR.glob("*.npz")):
        pytest.skip(f"real test data not found at {DATA_DIR}")
    return DATA_DIR


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return data_dir()


# ---------------------------------------------------------------------------
# point distributions (all return float64; callers cast)
# ---------------------------------------------------------------------------
def gen_uniform(rng, n):
    return rng.random((n, 3))


def gen_clustered(rng, n):
    k = max(1, min(8, n // 16 + 1))
    centres = rng.random((k, 3)) * 100.0 - 50.0
    which = rng.integers(0, k, n)
    return centres[which] + rng.normal(scale=rng.choice([1e-4, 1e-2, 1.0]), size=(n, 3))


def gen_duplicate(rng, n):
    return np.broadcast_to(rng.normal(size=(1, 3)) * 10.0, (n, 3)).copy()


def gen_grid(rng, n):
    # coarse grid: many exact duplicates, and also duplicate Morton codes
    return rng.integers(0, 4, size=(n, 3)).astype(np.float64) * 0.25 - 0.3


def gen_collinear(rng, n):
    a = rng.normal(size=3)
    d = rng.normal(size=3)
    t = rng.random(n)[:, None] * 5.0
    return a + t * d


def gen_axis_line(rng, n):
    # collinear along one axis: two axes have zero extent
    p = np.zeros((n, 3))
    p[:, 1] = rng.random(n)
    return p + np.array([3.0, -1.0, 2.0])


def gen_offset(rng, n):
    # far from the origin: lidar-like coordinates
    return rng.random((n, 3)) * np.array([1000.0, 500.0, 100.0]) + np.array([6.4e5, 8.5e5, 400.0])


DISTRIBUTIONS = {
    "uniform": gen_uniform,
    "clustered": gen_clustered,
    "duplicate": gen_duplicate,
    "grid": gen_grid,
    "collinear": gen_collinear,
    "axisline": gen_axis_line,
    "offset": gen_offset,
}


def make_points(dist: str, n: int, seed: int, dtype) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return DISTRIBUTIONS[dist](rng, n).astype(dtype)


def make_boxes(dist: str, n: int, seed: int, dtype):
    """(lower, upper) boxes around points of the distribution (some zero-extent)."""
    rng = np.random.default_rng(seed + 1_000_003)
    c = make_points(dist, n, seed, dtype)
    scale = np.abs(c).max() * 1e-3 + 1e-3 if n else 1.0
    ext = (rng.random((n, 3)) * scale).astype(dtype)
    ext[rng.random(n) < 0.2] = 0  # some degenerate boxes
    lower = (c - ext).astype(dtype)
    upper = (c + rng.random((n, 3)).astype(dtype) * ext).astype(dtype)
    return lower, upper


def make_triangles(dist: str, n: int, seed: int, dtype):
    """(vertices, faces): n triangles around points of the distribution, with
    shared and unreferenced vertices and shuffled faces."""
    rng = np.random.default_rng(seed + 2_000_003)
    c = make_points(dist, n, seed, dtype)
    scale = np.abs(c).max() * 1e-3 + 1e-3 if n else 1.0
    offs = (rng.normal(size=(n, 3, 3)) * scale).astype(dtype)
    if dist == "duplicate":
        offs[:] = offs[:1]
    tri = (c[:, None, :] + offs).astype(dtype)  # (n, 3, 3)
    verts = tri.reshape(-1, 3)
    # add some unreferenced vertices, then shuffle vertex storage
    extra = (rng.random((max(1, n // 10), 3)) * 1e3).astype(dtype)
    verts = np.concatenate([verts, extra])
    perm = rng.permutation(verts.shape[0])
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    verts = verts[perm]
    faces = inv[np.arange(3 * n).reshape(n, 3)].astype(np.int32)
    # rotate some faces' vertex order (box must not depend on it)
    rot = rng.random(n) < 0.5
    faces[rot] = faces[rot][:, [1, 2, 0]]
    return np.ascontiguousarray(verts), faces


def seed_id(seed: int) -> str:
    return f"seed{seed}"


def library_bug(reason, raises=(TypeError, AssertionError)):
    """Marks a test that fails because of a reported library bug. strict: once
    the bug is fixed the XPASS turns into a failure, so then drop the mark."""
    return pytest.mark.xfail(reason="LIBRARY BUG: " + reason, strict=True, raises=raises)
