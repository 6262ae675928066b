// zorder — exact geometric tests used by the queries, as element functions
// (ZORDER_HD, no allocation, no exceptions): a ray against a box (slabs), a
// ray against a triangle (watertight), and the distance from a point to a
// triangle. traverse.hpp runs them inside the tree walks.
#pragma once

#include <cmath>
#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/types.hpp"

namespace zorder {
namespace detail {

// ---------------------------------------------------------------------------
// Rays. A ray is origin + t * direction for t in [tmin, tmax]; the direction
// need not be unit length (t is in units of it, as in Embree). Everything is
// computed in the tree's precision T.

template <class T>
ZORDER_HD T abs_(T a) { return a < T(0) ? -a : a; }

// Unit roundoff of T and the bound gamma(n) = n u / (1 - n u) of Higham:
// the slab test scales its far distance by 1 + 2 gamma(3) so that rounding in
// (l - o) * inv can never make it reject a box the exact ray meets (Ize,
// "Robust BVH ray traversal", JCGT 2013).
template <class T>
ZORDER_HD T unit_roundoff() { return sizeof(T) == 4 ? T(5.9604644775390625e-08) : T(1.1102230246251565e-16); }
template <class T>
ZORDER_HD T slab_far_scale() {
  const T u = unit_roundoff<T>();
  return T(1) + T(2) * (T(3) * u / (T(1) - T(3) * u));
}

// Per-ray constants, computed once per ray: the slab test's reciprocal
// direction and octant, and the watertight triangle test's shear (Woop,
// Benthin, Wald, "Watertight ray/triangle intersection", JCGT 2013).
template <class T>
struct ray_data {
  T org[3];
  T inv[3];        // 1 / direction (+-inf for a zero component)
  int near_hi[3];  // 1 where the direction's sign bit is set: enter at the upper face
  int kx, ky, kz;  // kz: the axis of the largest |direction| component
  T sx, sy, sz;    // shear constants
  T tmin;
};

template <class T>
ZORDER_HD ray_data<T> make_ray(const T* o, const T* d, T tmin) {
  ray_data<T> r;
  for (int a = 0; a < 3; ++a) {
    r.org[a] = o[a];
    r.inv[a] = T(1) / d[a];
    r.near_hi[a] = std::signbit(d[a]) ? 1 : 0;  // -0 enters at the upper face too (inv = -inf)
  }
  int kz = 0;
  if (abs_(d[1]) > abs_(d[kz])) kz = 1;
  if (abs_(d[2]) > abs_(d[kz])) kz = 2;
  int kx = kz + 1 == 3 ? 0 : kz + 1;
  int ky = kx + 1 == 3 ? 0 : kx + 1;
  if (d[kz] < T(0)) {  // keep the winding, so U, V, W keep their meaning
    const int s = kx;
    kx = ky;
    ky = s;
  }
  r.kx = kx;
  r.ky = ky;
  r.kz = kz;
  r.sx = d[kx] / d[kz];
  r.sy = d[ky] / d[kz];
  r.sz = T(1) / d[kz];
  r.tmin = tmin;
  return r;
}

// Slab test of S boxes at once, boxes given as lo[a][s], hi[a][s]: for each,
// the parameter interval [tnear, tfar] of the ray inside it, clipped to
// [ray.tmin, tmax]; hit[s] says whether it is non-empty and tn[s] is tnear.
// A zero direction component gives inv = +-inf: (l - o) * inv is then +-inf,
// or NaN when the origin lies on that face's plane — and NaN is ignored by the
// selects below (comparisons with NaN are false), which treats a ray lying in
// a face's plane as inside the closed slab, as it is.
template <int S, class T>
ZORDER_HD void ray_slabs(const ray_data<T>& r, const T (&lo)[3][S], const T (&hi)[3][S], T tmax, T tn[S],
                         bool hit[S]) {
  const T scale = slab_far_scale<T>();
  T tnear[S], tfar[S];
  for (int c = 0; c < S; ++c) {
    tnear[c] = r.tmin;
    tfar[c] = tmax;
  }
  for (int a = 0; a < 3; ++a) {
    const T* near_plane = r.near_hi[a] ? hi[a] : lo[a];
    const T* far_plane = r.near_hi[a] ? lo[a] : hi[a];
    for (int c = 0; c < S; ++c) {
      const T t0 = (near_plane[c] - r.org[a]) * r.inv[a];
      const T t1 = (far_plane[c] - r.org[a]) * r.inv[a] * scale;
      tnear[c] = t0 > tnear[c] ? t0 : tnear[c];
      tfar[c] = t1 < tfar[c] ? t1 : tfar[c];
    }
  }
  for (int c = 0; c < S; ++c) {
    tn[c] = tnear[c];
    hit[c] = tnear[c] <= tfar[c];
  }
}

// A ray/triangle hit: t along the ray and Embree's barycentrics: the hit
// point is (1 - u - v) a + u b + v c.
template <class T>
struct tri_hit {
  T t, u, v;
};

// Watertight ray/triangle intersection (Woop, Benthin, Wald 2013): the
// triangle is moved into a ray space where the ray is the +z axis, and the
// three 2D edge functions U, V, W decide the hit. A point on an edge shared by
// two triangles is computed identically for both, so a ray through an edge or
// vertex of a closed mesh never slips between its triangles. Where an edge
// function is exactly zero in float it is recomputed in double (the paper's
// fallback), which decides edge hits exactly. Both faces hit (no culling);
// degenerate (zero-area) triangles never do. Accepts tmin <= t <= tmax.
template <class T>
ZORDER_HD bool ray_triangle(const ray_data<T>& r, const vec3<T>& a, const vec3<T>& b, const vec3<T>& c, T tmax,
                            tri_hit<T>& hit) {
  const T A[3] = {a.x - r.org[0], a.y - r.org[1], a.z - r.org[2]};
  const T B[3] = {b.x - r.org[0], b.y - r.org[1], b.z - r.org[2]};
  const T C[3] = {c.x - r.org[0], c.y - r.org[1], c.z - r.org[2]};
  const T ax = A[r.kx] - r.sx * A[r.kz], ay = A[r.ky] - r.sy * A[r.kz];
  const T bx = B[r.kx] - r.sx * B[r.kz], by = B[r.ky] - r.sy * B[r.kz];
  const T cx = C[r.kx] - r.sx * C[r.kz], cy = C[r.ky] - r.sy * C[r.kz];
  T U = cx * by - cy * bx;
  T V = ax * cy - ay * cx;
  T W = bx * ay - by * ax;
  if (sizeof(T) == 4 && (U == T(0) || V == T(0) || W == T(0))) {
    // Products of two floats are exact in double, and the difference of two
    // doubles is zero only if they are equal, so these signs are exact.
    U = T(double(cx) * double(by) - double(cy) * double(bx));
    V = T(double(ax) * double(cy) - double(ay) * double(cx));
    W = T(double(bx) * double(ay) - double(by) * double(ax));
  }
  if ((U < T(0) || V < T(0) || W < T(0)) && (U > T(0) || V > T(0) || W > T(0))) return false;
  const T det = U + V + W;
  if (det == T(0)) return false;
  const T az = r.sz * A[r.kz], bz = r.sz * B[r.kz], cz = r.sz * C[r.kz];
  const T tt = U * az + V * bz + W * cz;
  const T rcp = T(1) / det;
  const T t = tt * rcp;
  if (!(t >= r.tmin && t <= tmax)) return false;
  hit.t = t;
  hit.u = V * rcp;  // weight of b
  hit.v = W * rcp;  // weight of c
  return true;
}

// ---------------------------------------------------------------------------
// Squared distance from q to the closest point of triangle (a, b, c), in
// double: the Voronoi-region walk of Ericson, "Real-Time Collision Detection"
// section 5.1.5. A degenerate triangle (a segment or a point: zero normal) is
// measured as the closest of its three edges.

ZORDER_HD double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

ZORDER_HD double segment_dist2(const double* p, const double* a, const double* b) {
  const double ab[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  const double ap[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
  const double len2 = dot3(ab, ab);
  double s = len2 > 0 ? dot3(ap, ab) / len2 : 0.0;
  s = s < 0 ? 0.0 : (s > 1 ? 1.0 : s);
  const double d[3] = {ap[0] - s * ab[0], ap[1] - s * ab[1], ap[2] - s * ab[2]};
  return dot3(d, d);
}

template <class T>
ZORDER_HD double point_triangle_dist2(const vec3<double>& q, const vec3<T>& ta, const vec3<T>& tb,
                                      const vec3<T>& tc) {
  const double p[3] = {q.x, q.y, q.z};
  const double a[3] = {double(ta.x), double(ta.y), double(ta.z)};
  const double b[3] = {double(tb.x), double(tb.y), double(tb.z)};
  const double c[3] = {double(tc.x), double(tc.y), double(tc.z)};
  const double ab[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  const double ac[3] = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
  const double nrm[3] = {ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2], ab[0] * ac[1] - ab[1] * ac[0]};
  if (dot3(nrm, nrm) == 0.0) {
    const double d0 = segment_dist2(p, a, b), d1 = segment_dist2(p, b, c), d2 = segment_dist2(p, c, a);
    const double m = d0 < d1 ? d0 : d1;
    return m < d2 ? m : d2;
  }
  auto dist2_to = [&](double x, double y, double z) {
    const double d[3] = {p[0] - x, p[1] - y, p[2] - z};
    return dot3(d, d);
  };
  const double ap[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
  const double d1 = dot3(ab, ap), d2 = dot3(ac, ap);
  if (d1 <= 0 && d2 <= 0) return dist2_to(a[0], a[1], a[2]);  // vertex a
  const double bp[3] = {p[0] - b[0], p[1] - b[1], p[2] - b[2]};
  const double d3 = dot3(ab, bp), d4 = dot3(ac, bp);
  if (d3 >= 0 && d4 <= d3) return dist2_to(b[0], b[1], b[2]);  // vertex b
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return segment_dist2(p, a, b);  // edge ab
  const double cp[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
  const double d5 = dot3(ab, cp), d6 = dot3(ac, cp);
  if (d6 >= 0 && d5 <= d6) return dist2_to(c[0], c[1], c[2]);  // vertex c
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return segment_dist2(p, a, c);  // edge ac
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) return segment_dist2(p, b, c);  // edge bc
  // Inside the face: the distance to the plane.
  const double den = va + vb + vc;
  if (!(den > 0)) {  // rounding at a near-degenerate triangle: its edges decide
    const double e0 = segment_dist2(p, a, b), e1 = segment_dist2(p, b, c), e2 = segment_dist2(p, c, a);
    const double m = e0 < e1 ? e0 : e1;
    return m < e2 ? m : e2;
  }
  const double v = vb / den, w = vc / den;
  return dist2_to(a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w);
}

}  // namespace detail
}  // namespace zorder
