"""BVH.raycast / occluded / nearest / query_radius against brute force in
numpy (independent formulas: Moller-Trumbore for rays, projection + edge
segments for point-triangle distances), scipy's cKDTree for point BVHs, and
Embree (embreex) on the real meshes. Edge cases: rays parallel to box faces,
rays starting inside the scene, degenerate triangles, n = 1, k > n, empty
query arrays; bad input."""
from __future__ import annotations

import numpy as np
import pytest

import zorder
from conftest import DATA_DIR


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------
def mt_all(v, f, o, d):
    """Moller-Trumbore in float64 of every ray against every triangle:
    t (R, F), inf where missed; and for each ray the smallest t at which it
    grazes a triangle (passes within 1e-6, in barycentric terms, of an edge or
    vertex), where two correct tests may legitimately disagree."""
    a, b, c = (v[f[:, k]].astype(np.float64) for k in range(3))
    e1, e2 = b - a, c - a
    o = o.astype(np.float64)[:, None, :]
    d = d.astype(np.float64)[:, None, :]
    p = np.cross(d, e2[None])
    det = np.einsum("rfk,fk->rf", p, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = o - a[None]
        u = np.einsum("rfk,rfk->rf", s, p) / det
        q = np.cross(s, e1[None])
        w = np.einsum("rfk,rfk->rf", np.broadcast_to(d, q.shape), q) / det
        t = np.einsum("fk,rfk->rf", e2, q) / det
    with np.errstate(invalid="ignore"):
        ok = (det != 0) & (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0)
        eps = 1e-6
        near = (det != 0) & (u > -eps) & (w > -eps) & (u + w < 1 + eps) & (t > -eps)
        edge = (np.abs(u) < eps) | (np.abs(w) < eps) | (np.abs(1 - u - w) < eps)
    graze_t = np.where(near & edge, t, np.inf).min(axis=1)
    return np.where(ok, t, np.inf), graze_t


def segment_d2(p, a, b):
    ab = b - a
    ap = p - a
    l2 = np.einsum("...k,...k->...", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(l2 > 0, np.einsum("...k,...k->...", ap, ab) / l2, 0.0)
    s = np.clip(s, 0.0, 1.0)[..., None]
    x = ap - s * ab
    return np.einsum("...k,...k->...", x, x)


def point_triangle_d2(p, v, f):
    """(m, F) squared distances: to the plane where the projection falls in
    the triangle, else to the nearest edge; degenerate triangles by edges."""
    a, b, c = (v[f[:, k]].astype(np.float64)[None] for k in range(3))
    p = p.astype(np.float64)[:, None, :]
    n = np.cross(b - a, c - a)
    nn = np.einsum("...k,...k->...", n, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.einsum("...k,...k->...", p - a, n) / nn
        proj = p - h[..., None] * n
        # barycentric signs of the projection
        s0 = np.einsum("...k,...k->...", np.cross(b - a, proj - a), n)
        s1 = np.einsum("...k,...k->...", np.cross(c - b, proj - b), n)
        s2 = np.einsum("...k,...k->...", np.cross(a - c, proj - c), n)
    inside = (nn > 0) & (s0 >= 0) & (s1 >= 0) & (s2 >= 0)
    plane = np.where(inside, h * h * nn, np.inf)
    edges = np.minimum(np.minimum(segment_d2(p, a, b), segment_d2(p, b, c)), segment_d2(p, c, a))
    return np.minimum(plane, edges)


def soup(rng, n, dtype=np.float64):
    c = rng.random((n, 1, 3))
    s = np.where(np.arange(n) % 7 == 0, 0.3, 0.05)[:, None, None]
    tri = c + s * (rng.random((n, 3, 3)) - 0.5)
    tri[3::29, 2] = tri[3::29, 1]  # zero-area triangles
    v = tri.reshape(-1, 3).astype(dtype)
    f = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    return v, f


def rays_toward(rng, lo, hi, n):
    c = (lo + hi) / 2
    r = np.linalg.norm(hi - lo)
    s = rng.normal(size=(n, 3))
    s /= np.linalg.norm(s, axis=1)[:, None]
    o = c + 1.5 * r * s
    return o, lo + rng.random((n, 3)) * (hi - lo) - o


def rays_mixed(rng, n):
    """From outside, from inside, axis-aligned (two zero components) and with
    one (signed) zero component."""
    o1, d1 = rays_toward(rng, np.zeros(3), np.ones(3), n)
    o2, d2 = rng.random((n, 3)), rng.normal(size=(n, 3))
    o3 = rng.random((n, 3))
    d3 = np.zeros((n, 3))
    d3[np.arange(n), rng.integers(0, 3, n)] = rng.choice([-1.0, 1.0], n)
    o4, d4 = rng.random((n, 3)) * 1.2 - 0.1, rng.normal(size=(n, 3))
    d4[np.arange(n), rng.integers(0, 3, n)] = rng.choice([0.0, -0.0], n)
    return np.concatenate([o1, o2, o3, o4]), np.concatenate([d1, d2, d3, d4])


def check_against_mt(bvh, v, f, o, d, hits, tmin=0.0, tmax=np.inf):
    t_all, graze_t = mt_all(v, f, o.astype(v.dtype), d.astype(v.dtype))
    t_all = np.where((t_all >= tmin) & (t_all <= tmax), t_all, np.inf)
    best = t_all.min(axis=1)
    arg = np.where(np.isfinite(best), t_all.argmin(axis=1), -1)
    # Unsure: a triangle grazed at an edge could be the closest hit, or two
    # hits nearly tie; then both answers are defensible.
    second = np.sort(t_all, axis=1)[:, 1] if t_all.shape[1] > 1 else np.full(len(o), np.inf)
    tol = 1e-5 * np.maximum(1.0, np.where(np.isfinite(best), best, 1.0))
    with np.errstate(invalid="ignore"):
        unsure = np.isfinite(graze_t) & (graze_t <= best + tol) & (graze_t >= tmin - tol) & (graze_t <= tmax + tol)
        unsure |= np.isfinite(second) & (second - best < tol)
    sure = ~unsure
    assert sure.mean() > 0.5
    np.testing.assert_array_equal(hits.prim[sure], arg[sure])
    h = sure & (arg >= 0)
    np.testing.assert_allclose(hits.t[h], best[h], rtol=1e-5, atol=1e-6)
    assert np.all(np.isinf(hits.t[hits.prim < 0]))
    # barycentrics reproduce the hit point
    hit = hits.prim >= 0
    fa = f[hits.prim[hit]]
    u, w = hits.u[hit].astype(np.float64)[:, None], hits.v[hit].astype(np.float64)[:, None]
    p = (1 - u - w) * v[fa[:, 0]] + u * v[fa[:, 1]] + w * v[fa[:, 2]]
    q = o[hit] + hits.t[hit].astype(np.float64)[:, None] * d[hit]
    np.testing.assert_allclose(p, q, atol=1e-4 * float(np.abs(q).max(initial=1.0)))


# ---------------------------------------------------------------------------
# rays
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 5, 300])
def test_raycast_matches_brute_force(dtype, n):
    rng = np.random.default_rng(n)
    v, f = soup(rng, n, dtype)
    bvh = zorder.BVH.from_triangles(v, f)
    o, d = rays_mixed(rng, 150)
    hits = bvh.raycast(o, d)
    assert hits.t.dtype == dtype and hits.prim.dtype == np.int32 and hits.t.shape == (600,)
    check_against_mt(bvh, v, f, o, d, hits)
    np.testing.assert_array_equal(bvh.occluded(o, d), hits.prim >= 0)
    # a window on t
    hw = bvh.raycast(o, d, tmin=0.2, tmax=0.6)
    check_against_mt(bvh, v, f, o, d, hw, 0.2, 0.6)
    np.testing.assert_array_equal(bvh.occluded(o, d, tmin=0.2, tmax=0.6), hw.prim >= 0)


def test_rays_parallel_to_faces_and_from_inside():
    # the unit cube as 12 triangles
    v = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 7, 5], [4, 6, 7], [0, 5, 1], [0, 4, 5],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int32)
    bvh = zorder.BVH.from_triangles(v, f)
    o = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [-1, 0.5, 0.5], [-1, 0.0, 0.5], [-1, 2, 0.5], [0.5, 0.5, 0.5]])
    d = np.array([[1, 0, 0], [0, 0, -2], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-0.0, 1, 0]])
    h = bvh.raycast(o, d)
    np.testing.assert_allclose(h.t, [0.5, 0.25, 1.0, 1.0, np.inf, 0.5])
    assert (h.prim >= 0).tolist() == [True, True, True, True, False, True]


def test_watertight_closed_sheet():
    g = 12
    xs = np.linspace(0, 1, g + 1)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1).astype(np.float32)
    idx = lambda i, j: j * (g + 1) + i  # noqa: E731
    f = []
    for j in range(g):
        for i in range(g):
            a, b, c, e = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            f += [[a, b, c], [a, c, e]]
    bvh = zorder.BVH.from_triangles(v, np.array(f, dtype=np.int32))
    pts = np.linspace(0, 1, 4 * g + 1)
    P = np.stack(np.meshgrid(pts, pts), axis=-1).reshape(-1, 2)
    o = np.column_stack([P, np.ones(len(P))])
    d = np.tile([0.0, 0.0, -1.0], (len(P), 1))
    h = bvh.raycast(o, d)
    assert (h.prim >= 0).all(), "a ray slipped through a shared edge or vertex"
    np.testing.assert_allclose(h.t, 1.0)


def test_degenerate_triangles_and_single_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=np.float64)
    bvh = zorder.BVH.from_triangles(v, np.array([[0, 1, 2]]))
    h = bvh.raycast([[0.5, 0, 1]], [[0, 0, -1]])
    assert h.prim[0] == -1 and np.isinf(h.t[0])
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    bvh = zorder.BVH.from_triangles(v, np.array([[0, 1, 2]]))
    h = bvh.raycast([[0.25, 0.25, 1]], [[0, 0, -2]])
    assert h.prim[0] == 0 and h.t[0] == pytest.approx(0.5)
    assert h.u[0] == pytest.approx(0.25) and h.v[0] == pytest.approx(0.25)


def test_empty_queries_give_empty_results():
    rng = np.random.default_rng(1)
    v, f = soup(rng, 10)
    bvh = zorder.BVH.from_triangles(v, f)
    e = np.zeros((0, 3))
    h = bvh.raycast(e, e)
    assert h.t.shape == (0,) and h.prim.shape == (0,)
    assert bvh.occluded(e, e).shape == (0,)
    d, i = bvh.nearest(e, k=3)
    assert d.shape == (0, 3) and i.shape == (0, 3)
    off, idx = bvh.query_radius(e, 0.1)
    assert off.tolist() == [0] and idx.shape == (0,)


def test_rays_same_for_every_thread_count():
    rng = np.random.default_rng(2)
    v, f = soup(rng, 2000, np.float32)
    bvh = zorder.BVH.from_triangles(v, f)
    o, d = rays_mixed(rng, 2000)
    a = bvh.raycast(o, d, threads=1)
    for th in (2, 3):
        b = bvh.raycast(o, d, threads=th)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_refit_then_raycast_equals_fresh_build():
    rng = np.random.default_rng(3)
    v, f = soup(rng, 400)
    bvh = zorder.BVH.from_triangles(v, f)
    moved = v + rng.normal(scale=0.05, size=v.shape)
    bvh.refit_triangles(moved)
    o, d = rays_mixed(rng, 200)
    h = bvh.raycast(o, d)
    fresh = zorder.BVH.from_triangles(moved, f).raycast(o, d)
    np.testing.assert_array_equal(h.prim, fresh.prim)
    np.testing.assert_array_equal(h.t, fresh.t)
    q = rng.random((50, 3))
    dn, i_n = bvh.nearest(q, k=2)
    d2 = point_triangle_d2(q, moved, f)
    np.testing.assert_allclose(dn, np.sqrt(np.sort(d2, axis=1)[:, :2]), rtol=1e-9, atol=1e-12)


def _real_meshes():
    names = sorted(p.name for p in DATA_DIR.glob("*.npz")) if DATA_DIR.is_dir() else []
    out = []
    for nm in names:
        with np.load(DATA_DIR / nm) as z:
            if "faces" in z.files:
                out.append(nm)
    return out or [pytest.param(None, marks=pytest.mark.skip(reason="no real meshes"))]


def _load_mesh(name):
    if name == "bunny-shipped":
        from zorder import io
        g = io.load(io.shipped_mesh_path())
        return g.vertices, g.faces
    with np.load(DATA_DIR / name) as z:
        return z["vertices"], z["faces"]


@pytest.mark.parametrize("name", ["bunny-shipped"] + _real_meshes())
def test_raycast_agrees_with_embree(name):
    rtcs = pytest.importorskip("embreex.rtcore_scene")
    mc = pytest.importorskip("embreex.mesh_construction")
    v, f = _load_mesh(name)
    v = np.ascontiguousarray(v, dtype=np.float32)
    f = np.ascontiguousarray(f, dtype=np.int32)
    bvh = zorder.BVH.from_triangles(v, f)
    rng = np.random.default_rng(7)
    o, d = rays_toward(rng, v.min(0).astype(np.float64), v.max(0).astype(np.float64), 20000)
    o, d = o.astype(np.float32), d.astype(np.float32)
    h = bvh.raycast(o, d)
    scene = rtcs.EmbreeScene()
    mc.TriangleMesh(scene, v[f])
    e = scene.run(o, d, output=1)
    eprim = np.where(e["geomID"] >= 0, e["primID"], -1)
    miss_z, miss_e = h.prim < 0, eprim < 0
    # Misses agree, except rays that graze the silhouette (within float rounding).
    assert (miss_z != miss_e).mean() < 2e-4
    both = ~miss_z & ~miss_e
    same = both & (h.prim == eprim)
    np.testing.assert_allclose(h.t[same], e["tfar"][same], rtol=1e-5)
    # Different triangles only where two neighbours (sharing a vertex) are hit
    # at the same t within float rounding: a ray through their common edge.
    diff = both & (h.prim != eprim)
    assert diff.mean() < 1e-2
    np.testing.assert_allclose(h.t[diff], e["tfar"][diff], rtol=1e-5)
    fa, fb = f[h.prim[diff]], f[eprim[diff]]
    assert all(set(a) & set(b) for a, b in zip(fa.tolist(), fb.tolist()))
    assert (bvh.occluded(o, d) == ~miss_z).all()


# ---------------------------------------------------------------------------
# nearest and radius
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_nearest_points_equals_scipy(dtype):
    spatial = pytest.importorskip("scipy.spatial")
    rng = np.random.default_rng(4)
    p = np.concatenate([rng.random((500, 3)), np.repeat(rng.random((5, 3)), 20, axis=0)]).astype(dtype)
    bvh = zorder.BVH.from_points(p)
    q = np.concatenate([rng.random((200, 3)) * 1.4 - 0.2, p[:50].astype(np.float64), [[50.0, -30.0, 9.0]]])
    ref = spatial.cKDTree(p.astype(np.float64))
    for k in (1, 8):
        d, i = bvh.nearest(q, k=k)
        rd, ri = ref.query(q, k=k)
        np.testing.assert_allclose(d, rd, rtol=1e-12, atol=0)
        np.testing.assert_array_equal(np.take(p, i, axis=0) if k == 1 else p[i], p[ri])  # ties: same points
    d, i = bvh.nearest(q, k=len(p) + 3)
    assert np.isinf(d[:, -3:]).all() and (i[:, -3:] == len(p)).all()
    d1, i1 = bvh.nearest(q[0], k=1)
    assert np.ndim(d1) == 0 and np.ndim(i1) == 0


def test_nearest_boxes_equals_brute_force():
    rng = np.random.default_rng(5)
    lo = rng.random((400, 3))
    hi = lo + rng.random((400, 3)) * 0.05
    bvh = zorder.BVH.from_boxes(lo, hi)
    q = rng.random((300, 3)) * 1.2 - 0.1
    gap = np.maximum(np.maximum(lo[None] - q[:, None], q[:, None] - hi[None]), 0.0)
    d2 = np.einsum("qbk,qbk->qb", gap, gap)
    d, i = bvh.nearest(q, k=4)
    order = np.lexsort((np.broadcast_to(np.arange(400), d2.shape), d2), axis=1)[:, :4]
    np.testing.assert_allclose(d, np.sqrt(np.take_along_axis(d2, order, 1)), rtol=1e-12)
    np.testing.assert_array_equal(i, order)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_nearest_and_radius_triangles_equal_brute_force(dtype):
    rng = np.random.default_rng(6)
    v, f = soup(rng, 600, dtype)
    bvh = zorder.BVH.from_triangles(v, f)
    q = rng.random((250, 3)) * 1.4 - 0.2
    d2 = point_triangle_d2(q, v.astype(np.float64), f)
    d, i = bvh.nearest(q, k=3)
    order = np.argsort(d2, axis=1, kind="stable")[:, :3]
    np.testing.assert_allclose(d, np.sqrt(np.take_along_axis(d2, order, 1)), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(i, order)
    r = rng.random(len(q)) * 0.1
    off, idx = bvh.query_radius(q, r)
    for j in range(len(q)):
        want = np.nonzero(d2[j] <= r[j] ** 2)[0]
        np.testing.assert_array_equal(idx[off[j]:off[j + 1]], want)


def test_query_radius_points_and_boxes():
    rng = np.random.default_rng(8)
    p = rng.random((800, 3))
    q = rng.random((100, 3))
    bvh = zorder.BVH.from_points(p)
    off, idx = bvh.query_radius(q, 0.1)
    dd = np.linalg.norm(q[:, None] - p[None], axis=2)
    for j in range(len(q)):
        np.testing.assert_array_equal(idx[off[j]:off[j + 1]], np.nonzero(dd[j] <= 0.1)[0])
    lo, hi = p, p + 0.02
    bb = zorder.BVH.from_boxes(lo, hi)
    gap = np.maximum(np.maximum(lo[None] - q[:, None], q[:, None] - hi[None]), 0.0)
    bd = np.sqrt(np.einsum("qbk,qbk->qb", gap, gap))
    off, idx = bb.query_radius(q, 0.05, return_sorted=True)
    for j in range(len(q)):
        np.testing.assert_array_equal(idx[off[j]:off[j + 1]], np.nonzero(bd[j] <= 0.05)[0])


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------
def _tri_bvh():
    rng = np.random.default_rng(9)
    v, f = soup(rng, 20)
    return zorder.BVH.from_triangles(v, f)


@pytest.mark.parametrize(
    "o, d, kw, err, prefix",
    [
        ([[np.nan, 0, 0]], [[1, 0, 0]], {}, ValueError, "origins:"),
        ([[0, 0, 0]], [[np.inf, 0, 0]], {}, ValueError, "directions:"),
        ([[0, 0, 0]], [[0, 0, 0]], {}, ValueError, "directions:"),
        ([[0, 0, 0]], [[1, 0, 0], [1, 0, 0]], {}, ValueError, "directions:"),
        ([[0, 0]], [[1, 0]], {}, ValueError, "origins:"),
        ([["a", "b", "c"]], [[1, 0, 0]], {}, TypeError, "origins:"),
        ([[0, 0, 0]], [[1, 0, 0]], {"tmin": 2.0, "tmax": 1.0}, ValueError, "tmin:"),
        ([[0, 0, 0]], [[1, 0, 0]], {"tmax": np.nan}, ValueError, "tmax:"),
        ([[0, 0, 0]], [[1, 0, 0]], {"threads": 0}, ValueError, "threads:"),
        ([[0, 0, 0]], [[1, 0, 0]], {"tmin": "a"}, TypeError, "tmin:"),
        ([[0, 0, 0]], [[1, 0, 0]], {"tmax": None}, TypeError, "tmax:"),
    ],
)
def test_bad_rays(o, d, kw, err, prefix):
    bvh = _tri_bvh()
    for fn in (bvh.raycast, bvh.occluded):
        with pytest.raises(err, match="^" + prefix):
            fn(o, d, **kw)


def test_rays_need_a_triangle_bvh():
    bvh = zorder.BVH.from_points(np.random.default_rng(0).random((10, 3)))
    with pytest.raises(ValueError, match="^raycast:"):
        bvh.raycast([[0, 0, 0]], [[1, 0, 0]])
    with pytest.raises(ValueError, match="^occluded:"):
        bvh.occluded([[0, 0, 0]], [[1, 0, 0]])


@pytest.mark.parametrize(
    "args, kw, err, prefix",
    [
        (([[np.nan, 0, 0]],), {"k": 1}, ValueError, "points:"),
        (([[0, 0, 0]],), {"k": 0}, ValueError, "k:"),
        (([[0, 0, 0]],), {"k": 1.5}, TypeError, "k:"),
        (([[0, 0]],), {"k": 1}, ValueError, "points:"),
        (([[0, 0, 0]],), {"k": 1, "distance_upper_bound": np.nan}, ValueError, "distance_upper_bound:"),
        (([[0, 0, 0]],), {"k": 1, "distance_upper_bound": "x"}, TypeError, "distance_upper_bound:"),
        (([[0, 0, 0]],), {"k": 2**63}, ValueError, "k:"),
        (([[0, 0, 0]],), {"k": 2**31}, ValueError, "k:"),
    ],
)
def test_bad_nearest(args, kw, err, prefix):
    with pytest.raises(err, match="^" + prefix):
        _tri_bvh().nearest(*args, **kw)


@pytest.mark.parametrize("r, prefix", [(-1.0, "r:"), (np.nan, "r:"), ([0.1, 0.2], "r:")])
def test_bad_radius(r, prefix):
    with pytest.raises(ValueError, match="^" + prefix):
        _tri_bvh().query_radius([[0, 0, 0], [1, 1, 1], [2, 2, 2]], r)


def test_many_python_threads_cast_on_one_tree():
    """The ray scene is made once, under a lock, by whichever cast comes
    first; every thread's result equals the serial one."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(10)
    v, f = soup(rng, 3000, np.float32)
    o, d = rays_mixed(rng, 500)
    want = zorder.BVH.from_triangles(v, f).raycast(o, d, threads=1)
    bvh = zorder.BVH.from_triangles(v, f)
    with ThreadPoolExecutor(8) as ex:
        got = list(ex.map(lambda _: (bvh.raycast(o, d, threads=1), bvh.occluded(o, d, threads=1)), range(16)))
    for h, occ in got:
        np.testing.assert_array_equal(h.prim, want.prim)
        np.testing.assert_array_equal(h.t, want.t)
        np.testing.assert_array_equal(occ, want.prim >= 0)


# -- found by differential fuzzing (2026-12-17): slivers, zero area, scale ------

def test_distance_to_slivers_and_nearly_collinear_triangles():
    """A triangle 1e-6 wide: the query above its interior is 1e-7 away (the
    region walk used before said 1.1e-4, and query_radius missed it); a nearly
    collinear triangle, checked with exact rational arithmetic."""
    v = np.array([[0, 0, 0], [0, 0, 2], [1e-6, 0, 2]], np.float64)
    f = np.array([[0, 1, 2]])
    q = np.array([1e-7, -1e-7, 1.0000001])
    bvh = zorder.BVH.from_triangles(v, f)
    d, i = bvh.nearest(q)
    assert abs(d - 1e-7) < 1e-15 and i == 0
    _, idx = bvh.query_radius(q[None], 1e-6)
    assert idx.tolist() == [0]
    t = np.array([[0.8990912669233483, 0.28553491643894846, 0.14645871394563378],
                  [0.6920103853799972, 0.6886879913298276, -0.2994158097180857],
                  [0.6449206235978132, 0.7803641620940137, -0.4008067490823932]])
    q2 = np.array([0.7913833116969526, 0.590930844056752, -0.31763702799886395])
    d2, _ = zorder.BVH.from_triangles(t, f).nearest(q2)
    assert abs(d2 - 0.11449327045934335) < 1e-12


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_zero_area_triangle_is_never_hit(dtype):
    """Rays through a collinear triangle's segment from random origins: none
    hits (the rounded edge functions could agree in sign before)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0]], dtype)
    bvh = zorder.BVH.from_triangles(v, np.array([[0, 1, 2]]))
    rng = np.random.default_rng(5)
    x = rng.random(3000)
    o = rng.uniform(-1, 1, (3000, 3)) + np.c_[x, np.zeros(3000), np.zeros(3000)]
    d = np.c_[x, np.zeros(3000), np.zeros(3000)] - o
    o, d = np.vstack([o, [[1.8, 1.32, 0.36]]]).astype(dtype), np.vstack([d, [[-1.44, -1.32, -0.36]]]).astype(dtype)
    assert (bvh.raycast(o, d).prim == -1).all()
    assert not bvh.occluded(o, d).any()


@pytest.mark.parametrize("dtype, scales", [
    (np.float32, [1e-30, 1e-25, 1e-20, 1e13, 1e20, 1e30]),
    (np.float64, [1e-300, 1e-170, 1e103, 1e155, 1e300]),
])
def test_rays_hit_at_every_scale(dtype, scales):
    """The unit triangle scaled by s, hit from straight above (1/4, 1/4): t = 1
    with the direction scaled by s, t = s with a unit one, wherever T
    represents them (the edge functions overflowed or underflowed before)."""
    f = np.array([[0, 1, 2]])
    for s in scales:
        v = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]) * s).astype(dtype)
        bvh = zorder.BVH.from_triangles(v, f)
        o = (np.array([[0.25, 0.25, 1.0]]) * s).astype(dtype)
        for d, want in ((np.array([[0, 0, -s]]), 1.0), (np.array([[0, 0, -1.0]]), s)):
            h = bvh.raycast(o, d.astype(dtype))
            assert h.prim[0] == 0, (dtype, s)
            assert abs(float(h.t[0]) / want - 1) < 1e-6, (dtype, s, h.t[0])
            assert abs(float(h.u[0]) - 0.25) < 1e-6 and abs(float(h.v[0]) - 0.25) < 1e-6


def test_sah_cost_does_not_depend_on_the_scale():
    rng = np.random.default_rng(0)
    lo = rng.random((50, 3))
    hi = lo + rng.random((50, 3)) * 0.1
    base = zorder.BVH.from_boxes(lo, hi).sah_cost()
    for s in (2.0**530, 2.0**-530):
        assert zorder.BVH.from_boxes(lo * s, hi * s).sah_cost() == base
