// zorder — primitive sources: how an element function sees one primitive.
// Each exposes box(i), the axis-aligned box of input primitive i, computed in
// the input precision. The builders are templates over these, so boxes,
// triangles and points share every stage.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/types.hpp"

namespace zorder {

// Prefetch hints (CPU builds only; nothing on the device): prefetch(i, 0)
// asks for what box(i) reads first, prefetch(i, 1) for what that leads to
// (a triangle's vertices, whose indices it reads from the face row: call it
// well after prefetch(i, 0)). Hints change no result.
ZORDER_HD_ALWAYS void prefetch_line(const void* p) {
#if defined(__GNUC__) && !defined(__CUDA_ARCH__)
  __builtin_prefetch(p);
#else
  (void)p;
#endif
}

// n boxes given by their lower and upper corners, each (n, 3) row-major.
template <class T>
struct box_source {
  const T* lower;
  const T* upper;
  std::int64_t n;

  ZORDER_HD std::int64_t size() const { return n; }
  ZORDER_HD aabb<T> box(std::int64_t i) const {
    const T* l = lower + 3 * i;
    const T* u = upper + 3 * i;
    return {{l[0], l[1], l[2]}, {u[0], u[1], u[2]}};
  }
  ZORDER_HD_ALWAYS void prefetch(std::int64_t i, int stage) const {
    if (stage == 0) prefetch_line(lower + 3 * i), prefetch_line(upper + 3 * i);
  }
};

// n triangles: vertices (V, 3) row-major, faces (n, 3) vertex indices.
template <class T>
struct triangle_source {
  const T* vertices;
  const index_t* faces;
  std::int64_t n;
  std::int64_t num_vertices;

  ZORDER_HD std::int64_t size() const { return n; }
  ZORDER_HD vec3<T> vertex(std::int64_t v) const {
    const T* p = vertices + 3 * v;
    return {p[0], p[1], p[2]};
  }
  ZORDER_HD aabb<T> box(std::int64_t i) const {
    const index_t* f = faces + 3 * i;
    const vec3<T> a = vertex(f[0]), b = vertex(f[1]), c = vertex(f[2]);
    return {{min_(a.x, min_(b.x, c.x)), min_(a.y, min_(b.y, c.y)), min_(a.z, min_(b.z, c.z))},
            {max_(a.x, max_(b.x, c.x)), max_(a.y, max_(b.y, c.y)), max_(a.z, max_(b.z, c.z))}};
  }
  ZORDER_HD_ALWAYS void prefetch(std::int64_t i, int stage) const {
    const index_t* f = faces + 3 * i;
    if (stage == 0) {
      prefetch_line(f);
      return;
    }
    prefetch_line(vertices + 3 * std::int64_t(f[0]));
    prefetch_line(vertices + 3 * std::int64_t(f[1]));
    prefetch_line(vertices + 3 * std::int64_t(f[2]));
  }
};

// n points (n, 3) row-major: each is a zero-extent box.
template <class T>
struct point_source {
  const T* points;
  std::int64_t n;

  ZORDER_HD std::int64_t size() const { return n; }
  ZORDER_HD aabb<T> box(std::int64_t i) const {
    const T* p = points + 3 * i;
    return {{p[0], p[1], p[2]}, {p[0], p[1], p[2]}};
  }
  ZORDER_HD_ALWAYS void prefetch(std::int64_t i, int stage) const {
    if (stage == 0) prefetch_line(points + 3 * i);
  }
};

// n boxes stored together, lower and upper corner side by side (24 bytes in
// float32): the CPU builders' copy of a triangle source's boxes, computed once
// by the bounds pass (bvh.hpp, caches_boxes). Reading a leaf's box through the
// sort's permutation is then one scattered read instead of a face row and
// three vertices; the later stages see an ordinary source.
template <class T>
struct box_array_source {
  const aabb<T>* boxes;
  std::int64_t n;

  ZORDER_HD std::int64_t size() const { return n; }
  ZORDER_HD aabb<T> box(std::int64_t i) const { return boxes[i]; }
  ZORDER_HD_ALWAYS void prefetch(std::int64_t i, int stage) const {
    // Both ends: a 24-byte box straddles two cache lines three times in eight.
    if (stage == 0) prefetch_line(boxes + i), prefetch_line(reinterpret_cast<const char*>(boxes + i + 1) - 1);
  }
};

// Prefetch for the CPU's leaf loops (nothing on the device, where many
// threads in flight hide the latency instead). A CPU thread runs its leaves
// in order; ahead of leaf i it asks for what leaf i + D will read, in two
// steps where the first read leads to the next: a triangle's face row at
// i + 2D, its vertices at i + D (the face row has landed by then). Measured
// on the dragon (AMD EPYC, 1 and 2 threads, D from 8 to 64 interleaved in one
// process): the fused Apetrei pass 1.5x faster at D = 8..32, the whole build
// 1.3x. (The loops in input order, bounds and morton, gained nothing
// measurable from the same hint for a triangle's vertices; a refit plan's
// leaf loop, whose faces are in leaf order, uses it: prefetch_input_leaf.)
inline constexpr std::int64_t leaf_prefetch_distance = 16;

// Leaves in sorted order, primitive order[i]: scattered over the input.
template <class Source>
ZORDER_HD_ALWAYS void prefetch_sorted_leaf(const Source& prims, const index_t* order, std::int64_t i, std::int64_t n) {
#ifndef __CUDA_ARCH__
  constexpr std::int64_t D = leaf_prefetch_distance;
  if (i + 2 * D < n) prims.prefetch(order[i + 2 * D], 0);
  if (i + D < n) prims.prefetch(order[i + D], 1);
#else
  (void)prims, (void)order, (void)i, (void)n;
#endif
}

// Leaves already in input order (a refit plan's faces): the rows stream in by
// themselves, a triangle's vertices do not.
template <class Source>
ZORDER_HD_ALWAYS void prefetch_input_leaf(const Source& prims, std::int64_t i, std::int64_t n) {
#ifndef __CUDA_ARCH__
  if (i + leaf_prefetch_distance < n) prims.prefetch(i + leaf_prefetch_distance, 1);
#else
  (void)prims, (void)i, (void)n;
#endif
}

}  // namespace zorder
