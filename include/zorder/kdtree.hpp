// zorder — k-d trees: the binary radix tree over the points' Morton codes,
// read as a k-d tree (Karras 2012, section 4). The tree is the point BVH of
// bvh.hpp (same numbering: internal 0..n-2, leaves n-1..2n-2, `order`), plus
// a split axis and plane per internal node (detail/kdtree.hpp). Node boxes
// (`lower`/`upper`) are the tight bounds of each node's points; the queries of
// query.hpp use them, so they are exact whatever the planes.
#pragma once

#include <chrono>
#include <cstdint>

#include "zorder/buffer.hpp"
#include "zorder/bvh.hpp"
#include "zorder/detail/kdtree.hpp"
#include "zorder/exec/cpu.hpp"

namespace zorder {

struct kdtree_options {
  int morton_bits = 63;
};

template <class T>
struct kdtree {
  bvh<T> tree;                      // structure, boxes, order, codes, stage timings
  buffer<std::int8_t> split_axis;   // (n-1,) 0/1/2, or -1 where the split is by index
  buffer<T> split_value;            // (n-1,) world coordinate of the plane, NaN where axis is -1
  double planes_ms = 0;             // time to read the planes off the tree
  std::int64_t size() const { return tree.n; }
};

template <class T, template <class> class Source>
kdtree<T> build_kdtree(const cpu& exec, const Source<T>& points, const kdtree_options& opt = {}) {
  bvh_options bo;
  bo.morton_bits = opt.morton_bits;
  bo.keep_node_delta = true;
  bo.keep_ranges = true;  // lets queries scan small subtrees as buckets
  kdtree<T> k;
  detail::check_memory(detail::kdtree_bytes(points.size(), opt.morton_bits, sizeof(T)), "points", "a k-d tree", points.size());
  k.tree = build_bvh(exec, points, bo);
  auto clock = std::chrono::steady_clock::now();
  const std::int64_t m = k.tree.n - 1;
  k.split_axis = buffer<std::int8_t>(static_cast<std::size_t>(m));
  k.split_value = buffer<T>(static_cast<std::size_t>(m));
  std::int8_t* ax = k.split_axis.data();
  T* val = k.split_value.data();
  const std::int32_t* nd = k.tree.node_delta.data();
  const morton_domain<T> dom = k.tree.domain;
  if (opt.morton_bits == 30) {
    const std::uint32_t* c = k.tree.morton30.data();
    exec::for_each(exec, m, [=](std::int64_t i) { kd_split<30, T>(i, c, nd, dom, ax, val); });
  } else {
    const std::uint64_t* c = k.tree.morton63.data();
    exec::for_each(exec, m, [=](std::int64_t i) { kd_split<63, T>(i, c, nd, dom, ax, val); });
  }
  k.planes_ms = detail::ms_since(clock);
  k.tree.timings.total += k.planes_ms;
  return k;
}

}  // namespace zorder
