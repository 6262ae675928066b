"""The command line: `python -m zorder bench` on the shipped mesh, on .npz /
.ply / .obj files, for both trees, and its errors. Tiny runs, so the main job
and the benchmark drivers never rot."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import zorder
from zorder import io

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "zorder", *args], capture_output=True, text=True, timeout=300)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def test_bench_on_the_shipped_bunny():
    out = run("bench", "--repeats", "1").stdout
    assert "stanford_bunny_69k.npz: BVH, 69,451 triangles, 63-bit" in out
    for stage in ("bounds", "morton", "sort", "build", "boxes", "total", "sort alone"):
        assert stage in out
    assert "Stanford" in out  # the credit


def test_shipped_mesh_is_the_bunny():
    g = io.load(io.shipped_mesh_path())
    assert g.vertices.shape == (35947, 3) and g.faces.shape == (69451, 3)


@pytest.fixture
def mesh_files(tmp_path):
    rng = np.random.default_rng(3)
    v = rng.random((300, 3)).astype(np.float32)
    # every vertex referenced (writers may drop unreferenced ones)
    f = np.concatenate([np.arange(300).reshape(100, 3), rng.integers(0, 300, size=(400, 3))]).astype(np.int32)
    np.savez(tmp_path / "soup.npz", vertices=v, faces=f)
    np.savez(tmp_path / "cloud.npz", points=rng.random((700, 3)))
    import trimesh

    m = trimesh.Trimesh(vertices=v, faces=f, process=False)
    m.export(tmp_path / "soup.ply")
    m.export(tmp_path / "soup.obj")
    return tmp_path, v, f


def test_readers_give_the_same_mesh(mesh_files):
    d, v, f = mesh_files
    for name in ("soup.npz", "soup.ply", "soup.obj"):
        g = io.load(str(d / name))
        np.testing.assert_allclose(g.vertices, v, rtol=1e-6, atol=1e-7)  # OBJ is text: ~8 digits
        np.testing.assert_array_equal(g.faces, f)
    assert io.load(str(d / "cloud.npz")).kind == "points"


@pytest.mark.parametrize("tree", ["bvh", "octree"])
@pytest.mark.parametrize("bits", ["30", "63"])
def test_bench_on_files(mesh_files, tree, bits):
    d, _, _ = mesh_files
    out = run("bench", str(d / "soup.ply"), str(d / "cloud.npz"), "--threads", "1,2", "--bits", bits,
              "--repeats", "1", "--tree", tree).stdout
    assert "soup.ply" in out and "cloud.npz" in out and "speed-up 1 -> 2 threads" in out
    assert ("dedup" in out) == (tree == "octree")


@pytest.mark.parametrize("args, message", [
    (["bench", "--threads", "0"], "--threads"),
    (["bench", "--threads", "x"], "--threads"),
    (["bench", "--bits", "32"], "--bits"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["bench", "/no/such/file.npz"], "FILE"),
])
def test_bench_errors(args, message):
    r = run(*args, check=False)
    assert r.returncode != 0
    assert message in r.stderr


def test_bench_kdtree_driver(tmp_path):
    np.savez(tmp_path / "pts.npz", points=np.random.default_rng(1).random((2000, 3)))
    r = subprocess.run([sys.executable, os.path.join(REPO, "bench", "bench_kdtree.py"), str(tmp_path / "pts.npz"),
                        "--repeats", "1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "zorder" in r.stdout
