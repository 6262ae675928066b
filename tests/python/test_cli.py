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


def _read_png(path):
    """Decode an 8-bit RGB PNG written by zorder.render (filter type 0)."""
    import struct
    import zlib

    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w, h = 8, b"", 0, 0
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        crc = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])[0]
        assert crc == zlib.crc32(tag + body) & 0xFFFFFFFF
        if tag == b"IHDR":
            w, h, depth, colour = struct.unpack(">IIBB", body[:10])
            assert (depth, colour) == (8, 2)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + length
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + 3 * w)
    assert (raw[:, 0] == 0).all()
    return raw[:, 1:].reshape(h, w, 3)


@pytest.mark.parametrize("shade", ["normal", "depth"])
def test_render_the_shipped_bunny(tmp_path, shade):
    out = tmp_path / "bunny.png"
    text = run("render", "--size", "64x48", "--shade", shade, "--out", str(out), "--threads", "2").stdout
    assert "69,451 triangles" in text and "Mrays/s" in text and "BVH built in" in text
    img = _read_png(out)
    assert img.shape == (48, 64, 3)
    background = (img == 40).all(axis=2)
    # the bunny fills part of the frame, not all of it; the corners are empty
    assert 0.05 < (~background).mean() < 0.8
    assert background[0, 0] and background[-1, -1]


def test_render_matches_the_library_raycast(tmp_path):
    from zorder import render

    g = io.load(io.shipped_mesh_path())
    img, rep = render.render(g.vertices, g.faces, 40, 30)
    o, d = render.camera_rays(g.vertices.min(0).astype(float), g.vertices.max(0).astype(float), 40, 30)
    hits = zorder.BVH.from_triangles(g.vertices, g.faces).raycast(o, d)
    assert ((hits.prim >= 0).reshape(30, 40) == ~(img == 40).all(axis=2)).all()
    assert rep["rays"] == 1200 and rep["hit_fraction"] == pytest.approx((hits.prim >= 0).mean())


def test_render_errors(tmp_path):
    r = run("render", "--size", "axb", check=False)
    assert r.returncode != 0 and "--size" in r.stderr
    pts = tmp_path / "cloud.npz"
    np.savez(pts, points=np.random.default_rng(0).random((10, 3)))
    r = run("render", str(pts), check=False)
    assert r.returncode != 0 and "point cloud" in r.stderr
