// Mesh proximity (query/proximity.hpp) against brute force over every
// triangle: closest points (the same face and distance as the nearest of all
// triangles, ties by lower index), winding numbers (the exact mode equals the
// sum of all solid angles; the fast mode stays near it; a closed mesh gives
// 1 inside and 0 outside), signed distances (both signs agree on a closed
// mesh), and every crossing along a ray (the brute-force list; on a closed
// mesh, rays through its edges and vertices enter and leave alternately).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <stdexcept>
#include <vector>

#include "zorder/query/proximity.hpp"
#include "zorder/zorder.hpp"

using namespace zorder;

namespace {

template <class T>
struct indexed_mesh {
  std::vector<T> v;
  std::vector<index_t> f;
  triangle_source<T> source() const {
    return {v.data(), f.data(), std::int64_t(f.size() / 3), std::int64_t(v.size() / 3)};
  }
  std::int64_t size() const { return std::int64_t(f.size() / 3); }
  vec3<T> vert(std::int64_t face, int k) const {
    const index_t i = f[3 * face + k];
    return {v[3 * i], v[3 * i + 1], v[3 * i + 2]};
  }
};

// The closed cube [0, 1]^3, each side a g x g grid of two-triangle cells with
// shared vertices, outward oriented: rays along grid lines pass exactly
// through its edges and vertices.
template <class T>
indexed_mesh<T> cube_grid(int g) {
  indexed_mesh<T> m;
  std::vector<std::int64_t> ids;
  auto vid = [&](int i, int j, int k) -> index_t {
    const std::int64_t key = (std::int64_t(i) * (g + 1) + j) * (g + 1) + k;
    if (ids.empty()) ids.assign(std::size_t((g + 1) * (g + 1) * (g + 1)), -1);
    if (ids[std::size_t(key)] < 0) {
      ids[std::size_t(key)] = std::int64_t(m.v.size() / 3);
      m.v.insert(m.v.end(), {T(i) / T(g), T(j) / T(g), T(k) / T(g)});
    }
    return index_t(ids[std::size_t(key)]);
  };
  // Side with normal axis `a`, at coordinate `side` (0 or g): cells (s, t).
  for (int a = 0; a < 3; ++a)
    for (int side = 0; side <= g; side += g)
      for (int s = 0; s < g; ++s)
        for (int t = 0; t < g; ++t) {
          auto at = [&](int u, int w) {
            int c[3];
            c[a] = side;
            c[(a + 1) % 3] = u;
            c[(a + 2) % 3] = w;
            return vid(c[0], c[1], c[2]);
          };
          index_t p0 = at(s, t), p1 = at(s + 1, t), p2 = at(s + 1, t + 1), p3 = at(s, t + 1);
          // (a+1, a+2) x is +a: counter-clockwise about +a; flip on the low side.
          if (side == 0) std::swap(p1, p3);
          m.f.insert(m.f.end(), {p0, p1, p2});
          m.f.insert(m.f.end(), {p0, p2, p3});
        }
  return m;
}

// A unit sphere: an octahedron subdivided `levels` times, outward oriented.
template <class T>
indexed_mesh<T> sphere(int levels) {
  std::vector<double> v = {1, 0, 0, -1, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 1, 0, 0, -1};
  std::vector<index_t> f = {0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5};
  for (int l = 0; l < levels; ++l) {
    std::vector<index_t> nf;
    std::vector<std::pair<std::int64_t, index_t>> mids;
    auto mid = [&](index_t a, index_t b) {
      const std::int64_t key = std::int64_t(std::min(a, b)) * 1000000 + std::max(a, b);
      for (auto& p : mids)
        if (p.first == key) return p.second;
      double c[3], len = 0;
      for (int k = 0; k < 3; ++k) c[k] = v[3 * a + k] + v[3 * b + k], len += c[k] * c[k];
      len = std::sqrt(len);
      for (int k = 0; k < 3; ++k) v.push_back(c[k] / len);
      mids.push_back({key, index_t(v.size() / 3 - 1)});
      return index_t(v.size() / 3 - 1);
    };
    for (std::size_t t = 0; t < f.size(); t += 3) {
      const index_t a = f[t], b = f[t + 1], c = f[t + 2];
      const index_t ab = mid(a, b), bc = mid(b, c), ca = mid(c, a);
      nf.insert(nf.end(), {a, ab, ca, ab, b, bc, ca, bc, c, ab, bc, ca});
    }
    f = nf;
  }
  indexed_mesh<T> m;
  for (double x : v) m.v.push_back(T(x));
  m.f = f;
  return m;
}

// Random triangles in the unit cube, a few degenerate, some duplicated.
template <class T>
indexed_mesh<T> soup(std::int64_t n, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  indexed_mesh<T> m;
  for (std::int64_t i = 0; i < n; ++i) {
    double p[3][3];
    const double c[3] = {u(rng), u(rng), u(rng)};
    for (auto& q : p)
      for (int a = 0; a < 3; ++a) q[a] = c[a] + 0.2 * (u(rng) - 0.5);
    if (i % 29 == 0)
      for (int a = 0; a < 3; ++a) p[2][a] = p[1][a];
    for (auto& q : p)
      for (int a = 0; a < 3; ++a) m.v.push_back(T(q[a]));
    for (int k = 0; k < 3; ++k) m.f.push_back(index_t(3 * i + k));
  }
  for (std::int64_t i = 0; i < n / 10; ++i)  // duplicated faces: exact ties
    for (int k = 0; k < 3; ++k) m.f.push_back(m.f[std::size_t(3 * (7 * i % n) + k)]);
  return m;
}

// Query points: near the surface (on faces, within 1e-6), on vertices and
// edges, far away, and uniform around the mesh.
template <class T>
std::vector<double> queries(const indexed_mesh<T>& m, std::int64_t count, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<double> x;
  for (std::int64_t i = 0; i < count; ++i) {
    const std::int64_t f = std::int64_t(rng() % std::uint64_t(m.size()));
    const vec3<T> a = m.vert(f, 0), b = m.vert(f, 1), c = m.vert(f, 2);
    double w0 = u(rng), w1 = u(rng);
    if (w0 + w1 > 1) w0 = 1 - w0, w1 = 1 - w1;
    const int kind = int(i % 5);
    if (kind == 1) w0 = 0;          // on an edge
    if (kind == 2) w0 = 1, w1 = 0;  // on a vertex
    const double w2 = 1 - w0 - w1;
    double p[3] = {w2 * a.x + w0 * b.x + w1 * c.x, w2 * a.y + w0 * b.y + w1 * c.y, w2 * a.z + w0 * b.z + w1 * c.z};
    if (kind == 0)
      for (double& s : p) s += 1e-6 * (u(rng) - 0.5);
    if (kind == 3)
      for (double& s : p) s = 4 * u(rng) - 1.5;
    if (kind == 4)
      for (double& s : p) s = 40 * (u(rng) - 0.5);
    x.insert(x.end(), p, p + 3);
  }
  return x;
}

template <class T>
class Proximity : public ::testing::Test {};
using Precisions = ::testing::Types<float, double>;
TYPED_TEST_SUITE(Proximity, Precisions, );

TYPED_TEST(Proximity, ClosestPointEqualsBruteForce) {
  using T = TypeParam;
  for (const indexed_mesh<T>& m : {soup<T>(300, 7), sphere<T>(3), cube_grid<T>(4)}) {
    const auto src = m.source();
    const auto tree = build_bvh(cpu{2}, src);
    const std::vector<double> x = queries(m, 400, 11);
    const std::int64_t nq = std::int64_t(x.size() / 3);
    const closest_points r = closest_point(cpu{2}, tree, src, x.data(), nq);
    for (std::int64_t q = 0; q < nq; ++q) {
      const vec3<double> p{x[3 * q], x[3 * q + 1], x[3 * q + 2]};
      double best = std::numeric_limits<double>::infinity();
      index_t bf = -1;
      for (std::int64_t f = 0; f < m.size(); ++f) {
        const double d = detail::point_triangle_dist2(p, m.vert(f, 0), m.vert(f, 1), m.vert(f, 2));
        if (d < best) best = d, bf = index_t(f);
      }
      ASSERT_EQ(r.faces[q], bf) << "query " << q;
      ASSERT_EQ(r.distances[q], std::sqrt(best)) << "query " << q;
      // The point is on the face, at that distance, and its barycentrics name it.
      double on[3] = {0, 0, 0}, d2 = 0, wsum = 0;
      for (int k = 0; k < 3; ++k) {
        const vec3<T> v = m.vert(bf, k);
        const double w = r.barycentric[3 * q + k];
        EXPECT_GE(w, -1e-12);
        wsum += w;
        on[0] += w * double(v.x), on[1] += w * double(v.y), on[2] += w * double(v.z);
      }
      EXPECT_NEAR(wsum, 1.0, 1e-12);
      const double ps[3] = {p.x, p.y, p.z};
      for (int k = 0; k < 3; ++k) {
        EXPECT_NEAR(on[k], r.points[3 * q + k], 1e-9 * (1 + std::abs(ps[k])));
        d2 += (ps[k] - r.points[3 * q + k]) * (ps[k] - r.points[3 * q + k]);
      }
      EXPECT_NEAR(std::sqrt(d2), r.distances[q], 1e-9 * (1 + r.distances[q]));
    }
  }
}

// Exact winding number: the sum of every triangle's solid angle; 1 inside and
// 0 outside a closed mesh; the fast mode within a few thousandths of it, and
// nearer as accuracy grows.
TYPED_TEST(Proximity, WindingNumbers) {
  using T = TypeParam;
  const indexed_mesh<T> m = sphere<T>(3);
  const auto src = m.source();
  const auto tree = build_bvh(cpu{2}, src);
  const auto wd = make_winding_data(cpu{2}, tree, src);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-2.0, 2.0);
  std::vector<double> x;
  for (int i = 0; i < 300; ++i) {
    double p[3] = {u(rng), u(rng), u(rng)};
    const double len = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (std::abs(len - 1) < 0.05) continue;  // the sphere's facets lie within 0.03 of it
    x.insert(x.end(), p, p + 3);
  }
  const std::int64_t nq = std::int64_t(x.size() / 3);
  const auto exact = winding_number(cpu{2}, tree, src, wd, x.data(), nq, std::numeric_limits<double>::infinity());
  const auto fast = winding_number(cpu{2}, tree, src, wd, x.data(), nq);
  const auto fine = winding_number(cpu{2}, tree, src, wd, x.data(), nq, 8.0);
  double err2 = 0, err8 = 0;
  for (std::int64_t q = 0; q < nq; ++q) {
    double brute = 0;
    const vec3<double> p{x[3 * q], x[3 * q + 1], x[3 * q + 2]};
    for (std::int64_t f = 0; f < m.size(); ++f)
      brute += detail::solid_angle(p, m.vert(f, 0), m.vert(f, 1), m.vert(f, 2));
    brute /= 4 * M_PI;
    EXPECT_NEAR(exact[q], brute, 1e-12);
    const double len = std::sqrt(p.x * p.x + p.y * p.y + p.z * p.z);
    EXPECT_NEAR(exact[q], len < 1 ? 1.0 : 0.0, 1e-9);
    err2 = std::max(err2, std::abs(fast[q] - exact[q]));
    err8 = std::max(err8, std::abs(fine[q] - exact[q]));
  }
  EXPECT_LT(err2, 1e-2);
  EXPECT_LT(err8, 1e-4);
  EXPECT_LE(err8, err2);
  // On an open mesh (the sphere less its faces above z = 0.5) the winding
  // number is fractional; the fast mode still tracks the exact one.
  indexed_mesh<T> open = m;
  open.f.clear();
  for (std::int64_t f = 0; f < m.size(); ++f)
    if (!(m.vert(f, 0).z > 0.5 && m.vert(f, 1).z > 0.5 && m.vert(f, 2).z > 0.5))
      open.f.insert(open.f.end(), {m.f[3 * f], m.f[3 * f + 1], m.f[3 * f + 2]});
  const auto osrc = open.source();
  const auto otree = build_bvh(cpu{1}, osrc);
  const auto owd = make_winding_data(cpu{1}, otree, osrc);
  const auto oex = winding_number(cpu{1}, otree, osrc, owd, x.data(), nq, std::numeric_limits<double>::infinity());
  const auto ofa = winding_number(cpu{1}, otree, osrc, owd, x.data(), nq, 4.0);
  bool fractional = false;
  for (std::int64_t q = 0; q < nq; ++q) {
    EXPECT_NEAR(ofa[q], oex[q], 2e-3);
    fractional = fractional || (oex[q] > 0.1 && oex[q] < 0.9);
  }
  EXPECT_TRUE(fractional);
}

TYPED_TEST(Proximity, SignedDistanceSignsAgreeOnClosedMeshes) {
  using T = TypeParam;
  for (const indexed_mesh<T>& m : {sphere<T>(3), cube_grid<T>(3)}) {
    const auto src = m.source();
    const auto tree = build_bvh(cpu{2}, src);
    const auto wd = make_winding_data(cpu{2}, tree, src);
    const auto pn = make_pseudonormals(cpu{2}, src);
    std::vector<double> x = queries(m, 300, 5);
    std::mt19937_64 rng(8);
    std::uniform_real_distribution<double> u(0.2, 0.8);
    for (int i = 0; i < 100; ++i)  // inside both (the sphere: within its octahedron core)
      for (int k = 0; k < 3; ++k) x.push_back(m.size() == 8 * 64 ? 0.7 * (u(rng) - 0.5) : u(rng));
    // Off the surface only (on it, inside and outside are both right).
    std::vector<double> y;
    const closest_points c = closest_point(cpu{1}, tree, src, x.data(), std::int64_t(x.size() / 3));
    for (std::size_t q = 0; q < x.size() / 3; ++q)
      if (c.distances[q] > 1e-4) y.insert(y.end(), x.begin() + 3 * q, x.begin() + 3 * q + 3);
    const std::int64_t nq = std::int64_t(y.size() / 3);
    ASSERT_GT(nq, 100);
    const auto sw = signed_distance(cpu{2}, tree, src, wd, y.data(), nq);
    const auto sp = signed_distance(cpu{2}, tree, src, pn, y.data(), nq);
    const auto in = contains(cpu{2}, tree, src, wd, y.data(), nq);
    int inside = 0;
    for (std::int64_t q = 0; q < nq; ++q) {
      EXPECT_EQ(sw.distances[q], sp.distances[q]) << "query " << q;
      EXPECT_EQ(in[q] != 0, sw.distances[q] < 0);
      inside += in[q];
    }
    EXPECT_GT(inside, 10);
  }
}

// Every crossing: the brute-force list (each triangle's watertight test and
// the offset rule), sorted by (t, prim).
template <class T>
std::vector<detail::ray_crossing<T>> brute_crossings(const indexed_mesh<T>& m, const T* o, const T* d, T tmin, T tmax) {
  const auto r = detail::make_ray(o, d, tmin);
  std::vector<detail::ray_crossing<T>> out;
  for (std::int64_t f = 0; f < m.size(); ++f) {
    detail::tri_hit<T> h;
    const vec3<T> a = m.vert(f, 0), b = m.vert(f, 1), c = m.vert(f, 2);
    if (detail::ray_triangle(r, a, b, c, tmax, h) && detail::keeps_crossing(r, a, b, c))
      out.push_back({h.t, index_t(f), h.u, h.v});
  }
  std::sort(out.begin(), out.end(), detail::crossing_less<T>);
  return out;
}

TYPED_TEST(Proximity, RaycastAllEqualsBruteForceAndAlternatesOnClosedMeshes) {
  using T = TypeParam;
  const int g = 4;
  for (const indexed_mesh<T>& m : {cube_grid<T>(g), sphere<T>(2)}) {
    const auto src = m.source();
    const auto tree = build_bvh(cpu{2}, src);
    std::vector<T> o, d;
    std::mt19937_64 rng(9);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    // Along grid lines (through the cube's edges and vertices), diagonals
    // through its vertices, and random rays from outside and inside.
    for (int i = 0; i <= g; ++i)
      for (int j = 0; j <= g; ++j)
        for (int a = 0; a < 3; ++a) {
          T p[3];
          p[a] = T(-1);
          p[(a + 1) % 3] = T(i) / T(g);
          p[(a + 2) % 3] = T(j) / T(g);
          o.insert(o.end(), p, p + 3);
          T dir[3] = {0, 0, 0};
          dir[a] = T(1);
          d.insert(d.end(), dir, dir + 3);
          // Diagonal in the plane: through vertices and edges at once.
          o.insert(o.end(), p, p + 3);
          dir[(a + 1) % 3] = T(1) / T(g);
          d.insert(d.end(), dir, dir + 3);
        }
    for (int i = 0; i < 200; ++i) {
      const bool inside = i % 2;
      for (int k = 0; k < 3; ++k) o.push_back(inside ? T(0.1 + 0.8 * u(rng)) : T(3 * u(rng) - 1));
      for (int k = 0; k < 3; ++k) d.push_back(T(u(rng) - 0.5));
    }
    const std::int64_t nr = std::int64_t(o.size() / 3);
    const auto hits = raycast_all(cpu{2}, tree, src, o.data(), d.data(), nr);
    const auto wd = make_winding_data(cpu{2}, tree, src);
    std::vector<double> od(o.begin(), o.end());
    const auto winding = winding_number(cpu{2}, tree, src, wd, od.data(), nr, std::numeric_limits<double>::infinity());
    ASSERT_EQ(hits.offsets[nr], std::int64_t(hits.t.size()));
    for (std::int64_t r = 0; r < nr; ++r) {
      const auto ref = brute_crossings(m, o.data() + 3 * r, d.data() + 3 * r, T(0), T(INFINITY));
      const std::int64_t b = hits.offsets[r], e = hits.offsets[r + 1];
      ASSERT_EQ(e - b, std::int64_t(ref.size())) << "ray " << r;
      for (std::int64_t k = 0; k < e - b; ++k) {
        EXPECT_EQ(hits.t[b + k], ref[k].t);
        EXPECT_EQ(hits.prim[b + k], ref[k].prim);
        EXPECT_EQ(hits.u[b + k], ref[k].u);
        EXPECT_EQ(hits.v[b + k], ref[k].v);
      }
      // Alternation: the faces' normals against the ray flip from each
      // crossing to the next, the first an entry (n . d < 0) exactly where
      // the origin lies outside (exact winding number 0).
      const T* dr = d.data() + 3 * r;
      const bool starts_inside = winding[r] > 0.5;
      int expect = starts_inside ? 1 : -1;
      for (std::int64_t k = b; k < e; ++k) {
        const std::int64_t f = hits.prim[k];
        const vec3<T> A = m.vert(f, 0), B = m.vert(f, 1), C = m.vert(f, 2);
        const double e1[3] = {double(B.x) - A.x, double(B.y) - A.y, double(B.z) - A.z};
        const double e2[3] = {double(C.x) - A.x, double(C.y) - A.y, double(C.z) - A.z};
        const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                             e1[0] * e2[1] - e1[1] * e2[0]};
        const int s = n[0] * dr[0] + n[1] * dr[1] + n[2] * dr[2] < 0 ? -1 : 1;
        ASSERT_EQ(s, expect) << "ray " << r << " crossing " << k - b;
        expect = -expect;
      }
      EXPECT_EQ((e - b) % 2, starts_inside ? 1 : 0) << "ray " << r;
    }
  }
}

TEST(Proximity, SameBytesForEveryThreadCount) {
  // More triangles than the bottom-up pass runs on one thread (2048,
  // exec/cpu.hpp): with fewer, cpu{2} never merged a node on the other side.
  const indexed_mesh<float> m = soup<float>(5000, 4);
  const auto src = m.source();
  const auto tree = build_bvh(cpu{2}, src);
  const std::vector<double> x = queries(m, 6000, 1);  // > query_sort_min: walked in Morton order
  const std::int64_t nq = std::int64_t(x.size() / 3);
  ASSERT_GE(nq, detail::query_sort_min);
  const auto wd1 = make_winding_data(cpu{1}, tree, src);
  for (int rep = 0; rep < 8; ++rep) {  // the bottom-up pass's merges race: repeat it
    const auto wd2 = make_winding_data(cpu{2}, tree, src);
    ASSERT_EQ(0, std::memcmp(wd1.nodes.data(), wd2.nodes.data(), std::size_t(wd1.bytes())));
  }
  const auto wd2 = make_winding_data(cpu{2}, tree, src);
  const auto c1 = closest_point(cpu{1}, tree, src, x.data(), nq);
  const auto c2 = closest_point(cpu{2}, tree, src, x.data(), nq);
  EXPECT_EQ(0, std::memcmp(c1.points.data(), c2.points.data(), c1.points.size() * sizeof(double)));
  EXPECT_EQ(0, std::memcmp(c1.faces.data(), c2.faces.data(), c1.faces.size() * sizeof(index_t)));
  // ... and the same as walking the queries in their input order
  const auto scene = make_proximity_scene(cpu{2}, tree, src);
  const auto c0 = detail::closest_points_walk(cpu{2}, tree, detail::view_of(scene, tree), src, x.data(), nq,
                                              static_cast<const index_t*>(nullptr));
  EXPECT_EQ(0, std::memcmp(c0.points.data(), c2.points.data(), c0.points.size() * sizeof(double)));
  EXPECT_EQ(0, std::memcmp(c0.barycentric.data(), c2.barycentric.data(), c0.barycentric.size() * sizeof(double)));
  const auto w1 = winding_number(cpu{1}, tree, src, wd1, x.data(), nq);
  const auto w2 = winding_number(cpu{2}, tree, src, wd2, x.data(), nq);
  EXPECT_EQ(0, std::memcmp(w1.data(), w2.data(), w1.size() * sizeof(double)));
  const auto p1 = make_pseudonormals(cpu{1}, src);
  const auto p2 = make_pseudonormals(cpu{2}, src);
  EXPECT_EQ(0, std::memcmp(p1.vertex.data(), p2.vertex.data(), p1.vertex.size() * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(p1.edge.data(), p2.edge.data(), p1.edge.size() * sizeof(float)));
}

TEST(Proximity, BadInputIsRefused) {
  const indexed_mesh<double> m = sphere<double>(1);
  const auto src = m.source();
  const auto tree = build_bvh(cpu{1}, src);
  const auto wd = make_winding_data(cpu{1}, tree, src);
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const double bad_nan[3] = {0, nan, 0}, bad_inf[3] = {inf, 0, 0}, ok[3] = {0, 0, 0};
  auto message = [](auto f) {
    try {
      f();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_EQ(message([&] { closest_point(cpu{1}, tree, src, bad_nan, 1); }).rfind("x:", 0), 0u);
  EXPECT_EQ(message([&] { closest_point(cpu{1}, tree, src, bad_inf, 1); }).rfind("x:", 0), 0u);
  EXPECT_EQ(message([&] { winding_number(cpu{1}, tree, src, wd, ok, 1, 0.5); }).rfind("accuracy:", 0), 0u);
  EXPECT_EQ(message([&] { winding_number(cpu{1}, tree, src, wd, ok, 1, nan); }).rfind("accuracy:", 0), 0u);
  triangle_source<double> other = src;
  other.n -= 1;
  EXPECT_EQ(message([&] { closest_point(cpu{1}, tree, other, ok, 1); }).rfind("mesh:", 0), 0u);
  const indexed_mesh<double> small = sphere<double>(0);
  const auto stree = build_bvh(cpu{1}, small.source());
  EXPECT_EQ(message([&] { winding_number(cpu{1}, stree, small.source(), wd, ok, 1); }).rfind("winding data:", 0), 0u);
  const double dz[3] = {0, 0, 0};
  EXPECT_EQ(message([&] { raycast_all(cpu{1}, tree, src, ok, dz, 1); }).rfind("directions:", 0), 0u);
}

}  // namespace
