// zorder — step 4 of the paper: bounding boxes bottom-up (Karras 2012,
// section 4). One task per leaf walks up the parent pointers recorded by the
// radix tree; an atomic visit counter per internal node lets the first task to
// arrive stop and the second merge the two children. Each internal node is
// merged by exactly one task, so the pass is O(n) and needs no level order.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/detail/atomic.hpp"
#include "zorder/types.hpp"

namespace zorder {
namespace detail {

template <class T>
ZORDER_HD void store_box(T* lower, T* upper, std::int64_t node, const aabb<T>& b) {
  T* l = lower + 3 * node;
  T* u = upper + 3 * node;
  l[0] = b.lo.x; l[1] = b.lo.y; l[2] = b.lo.z;
  u[0] = b.hi.x; u[1] = b.hi.y; u[2] = b.hi.z;
}

template <class T>
ZORDER_HD aabb<T> load_box(const T* lower, const T* upper, std::int64_t node) {
  const T* l = lower + 3 * node;
  const T* u = upper + 3 * node;
  return {{l[0], l[1], l[2]}, {u[0], u[1], u[2]}};
}

}  // namespace detail

// The visit counter every backend can use: an acquire-release increment.
struct atomic_visit {
  ZORDER_HD std::uint32_t operator()(std::uint32_t* counter) const { return detail::visit_acq_rel(counter); }
};

// Element function for sorted leaf i: store its primitive's box at node n-1+i,
// then walk towards the root. `visits` holds n-1 counters prepared by the
// backend's bottom-up primitive; `visit(counter)` increments one and returns
// its previous value (atomic_visit, or a backend's cheaper equivalent where it
// can prove that no other task touches that counter — exec/cpu.hpp).
template <class T, class Source, class Visit = atomic_visit>
ZORDER_HD void propagate_boxes(std::int64_t i, const Source& prims, std::int64_t n,
                               const index_t* order, const index_t* children,
                               const index_t* parent, std::uint32_t* visits, T* lower, T* upper,
                               Visit visit = {}) {
  std::int64_t node = n - 1 + i;
  aabb<T> box = prims.box(order[i]);
  detail::store_box(lower, upper, node, box);
  for (std::int64_t p = parent[node]; p >= 0; node = p, p = parent[p]) {
    // The synchronisation point of the pass: acquire-release increment (see
    // atomic.hpp). Our box for `node` is published by it; if we are second,
    // the sibling's box stored before the other task's increment is visible
    // to the load below.
    if (visit(&visits[p]) == 0) return;  // first: sibling unfinished
    const index_t l = children[2 * p], r = children[2 * p + 1];
    // Merge in child order (left, right), not arrival order, so the result is
    // bit-identical whichever task arrives second (min/max of -0.0 and +0.0
    // depend on argument order).
    box = l == node ? merge(box, detail::load_box(lower, upper, r))
                    : merge(detail::load_box(lower, upper, l), box);
    detail::store_box(lower, upper, p, box);
  }
}

}  // namespace zorder
