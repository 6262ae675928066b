// zorder — refit and tree quality.
//
// refit: recompute every node box bottom-up for moved primitives, keeping the
// topology, order, codes and domain of the build — a physics time step. The
// very pass of the build's "boxes" stage (one task per leaf, visit counters,
// detail/boxes.hpp) run over the new primitive boxes, so it is O(n), parallel
// and bit-identical to what a build with this topology would compute.
// Not thread-safe with concurrent queries of the same tree: it rewrites the
// boxes in place.
//
// sah_cost: the surface area heuristic cost of the tree with the standard
// constants C_trav = 1 (per internal node visited) and C_isect = 1 (per
// primitive tested), leaves holding one primitive:
//   cost = sum_internal SA(node) / SA(root) + sum_leaves SA(leaf) / SA(root)
// SA = 2 (dx dy + dy dz + dz dx). Comparing a refitted tree's cost with a
// fresh build's says when to rebuild. A root of zero area (all boxes flat
// in the same plane or point-like) gives the cost of visiting every node:
// 2n - 1.
#pragma once

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "zorder/buffer.hpp"
#include "zorder/bvh.hpp"
#include "zorder/detail/boxes.hpp"
#include "zorder/exec/cpu.hpp"

namespace zorder {

template <class T, template <class> class Source>
void refit(const cpu& exec, bvh<T>& tree, const Source<T>& prims) {
  detail::check_options(exec, tree.morton_bits);
  const std::int64_t n = tree.n;
  if (n <= 0) throw std::invalid_argument("tree: is empty or not built");
  if (prims.size() != n)
    throw std::invalid_argument("primitives: the tree was built over " + std::to_string(n) + ", got " +
                                std::to_string(prims.size()));
  // The same validation as a build (NaN/inf, lower > upper, face indices).
  const std::uint32_t flags = exec::reduce(
      exec, n, std::uint32_t(0),
      [&](std::int64_t i) {
        std::uint32_t f;
        detail::checked_box(prims, i, f);
        return f;
      },
      [](std::uint32_t a, std::uint32_t b) { return a | b; });
  if (flags) detail::throw_first_bad(prims);
  tree.point_leaves = std::is_same_v<Source<T>, point_source<T>>;
  buffer<std::uint32_t> visits(static_cast<std::size_t>(n - 1));
  std::uint32_t* vis = visits.data();
  T* lo = tree.lower.data();
  T* hi = tree.upper.data();
  const index_t* ord = tree.order.data();
  const index_t* ch = tree.children.data();
  const index_t* par = tree.parent.data();
  exec::for_each_bottom_up(exec, n, par, vis, [=](std::int64_t i, auto visit) {
    propagate_boxes<T>(i, prims, n, ord, ch, par, vis, lo, hi, visit);
  });
}

template <class T>
double sah_cost(const cpu& exec, const bvh<T>& tree) {
  const std::int64_t nodes = 2 * tree.n - 1;
  if (tree.n <= 0) throw std::invalid_argument("tree: is empty or not built");
  const T* lo = tree.lower.data();
  const T* hi = tree.upper.data();
  auto area = [=](std::int64_t v) {
    const double dx = double(hi[3 * v]) - double(lo[3 * v]);
    const double dy = double(hi[3 * v + 1]) - double(lo[3 * v + 1]);
    const double dz = double(hi[3 * v + 2]) - double(lo[3 * v + 2]);
    return 2.0 * (dx * dy + dy * dz + dz * dx);
  };
  const double root = area(0);
  if (!(root > 0.0)) return double(nodes);
  // Every node counts once with weight 1 (C_trav for internal nodes, C_isect
  // for the one primitive of a leaf). Summed in fixed blocks of 4096 nodes,
  // then the blocks in order, so the value is the same for every thread count.
  constexpr std::int64_t block = 4096;
  const std::int64_t nb = (nodes + block - 1) / block;
  buffer<double> part(static_cast<std::size_t>(nb));
  double* pp = part.data();
  exec::for_each(exec, nb, [=](std::int64_t b) {
    double s = 0;
    for (std::int64_t v = b * block; v < std::min(nodes, (b + 1) * block); ++v) s += area(v);
    pp[b] = s;
  });
  double sum = 0;
  for (std::int64_t b = 0; b < nb; ++b) sum += pp[b];
  return sum / root;
}

}  // namespace zorder
