// Benchmark-side: our own stages (zorder's BVH radix tree and box pass, and
// the octree's dedup / radix / conv steps) written against a Runner
// (runner.hpp), so the paper's simulated-N-cores method can time them exactly
// as it times the baselines. Same element functions, same passes in the same
// order as include/zorder/bvh.hpp and include/zorder/octree.hpp; with a
// real_runner the output equals the library's (tests/cpp/test_baselines.cpp
// checks it). Real-thread timings in bench_paper come from the library's own
// builders, not from here. Not part of the library's public API.
#pragma once

#include <cstdint>

#include "runner.hpp"
#include "zorder/buffer.hpp"
#include "zorder/detail/boxes.hpp"
#include "zorder/detail/octree.hpp"
#include "zorder/detail/radix_tree.hpp"
#include "zorder/exec/cpu.hpp"
#include "zorder/octree.hpp"

namespace baselines::ours {

using zorder::index_t;

// The BVH's "build" stage: one task per internal node (Figure 4).
template <int Bits, class Runner>
void radix_tree(Runner& run, const zorder::morton_code_t<Bits>* codes, std::int64_t n, index_t* children,
                index_t* parent) {
  parent[0] = -1;
  run.kernel(n - 1, [=](std::int64_t i) { zorder::build_radix_node<Bits>(i, codes, n, children, parent); });
}

// The BVH's "boxes" stage as zorder::exec::for_each_bottom_up runs it on N
// threads: reset the counters, flag the root paths shared by adjacent groups
// (serial, as the library does it), then one task per leaf with the cheap
// visit counter where a node is private to one group.
template <class T, class Source>
void boxes(simulated_cores& sim, const Source& prims, std::int64_t n, const index_t* order, const index_t* children,
           const index_t* parent, std::uint32_t* visits, T* lower, T* upper) {
  sim.kernel(n - 1, [=](std::int64_t i) { visits[i] = 0; });
  const int p = sim.groups();
  sim.serial([&] {
    for (int t = 1; t < p; ++t) {
      std::int64_t b, e;
      zorder::exec::chunk(n, p, t, b, e);
      if (b > 0 && b < n) zorder::exec::detail::flag_shared_path(parent, n, b, visits);
    }
  });
  sim.kernel(n, [=](std::int64_t i) {
    zorder::propagate_boxes<T>(i, prims, n, order, children, parent, visits, lower, upper, zorder::exec::cpu_visit{});
  });
}

// The octree after the sort: dedup (steps 3-4) through dedup_run, then radix
// (step 5) and conv (steps 6-7) through run, as in build_octree_bits.
template <int Bits, class T, class DedupRunner, class Runner>
zorder::octree<T> octree(DedupRunner& dedup_run, Runner& run, const zorder::morton_code_t<Bits>* k,
                         const index_t* ord, std::int64_t n, zorder::morton_domain<T> dom, int L) {
  using code_t = zorder::morton_code_t<Bits>;
  using zorder::buffer;
  zorder::octree<T> t;
  t.n = n;
  t.morton_bits = Bits;
  t.max_level = L;
  t.domain = dom;
  buffer<std::int32_t> flag(static_cast<std::size_t>(n));
  buffer<index_t> pos(static_cast<std::size_t>(n));
  std::int32_t* fl = flag.data();
  index_t* ps = pos.data();
  dedup_run.kernel(n, [=](std::int64_t i) { fl[i] = zorder::flag_unique<Bits>(i, k, L); });
  const std::int64_t m = dedup_run.scan(fl, ps, n);
  buffer<code_t> cell_code(static_cast<std::size_t>(m));
  buffer<index_t> cell_first(static_cast<std::size_t>(m + 1));
  code_t* cc = cell_code.data();
  index_t* cf = cell_first.data();
  dedup_run.kernel(n, [=](std::int64_t i) { zorder::compact_unique<Bits>(i, k, fl, ps, L, cc, cf); });
  cf[m] = index_t(n);

  const std::int64_t nr = 2 * m - 1;
  buffer<index_t> rchildren(static_cast<std::size_t>(2 * (m - 1)));
  buffer<index_t> rparent(static_cast<std::size_t>(nr));
  buffer<index_t> rfirst(static_cast<std::size_t>(m - 1)), rlast(static_cast<std::size_t>(m - 1));
  buffer<std::int32_t> rdelta(static_cast<std::size_t>(m - 1));
  index_t* rch = rchildren.data();
  index_t* rpar = rparent.data();
  index_t* rf = rfirst.data();
  index_t* rl = rlast.data();
  std::int32_t* rd = rdelta.data();
  rpar[0] = -1;
  run.kernel(m - 1, [=](std::int64_t i) { zorder::build_radix_node<Bits>(i, cc, m, rch, rpar, {}, rf, rl, rd); });

  buffer<index_t> cnt(static_cast<std::size_t>(nr));
  buffer<std::int64_t> off(static_cast<std::size_t>(nr));
  index_t* cn = cnt.data();
  std::int64_t* of = off.data();
  run.kernel(nr, [=](std::int64_t r) { cn[r] = zorder::count_octree_nodes(r, m, rpar, rd, L); });
  const std::int64_t M = run.scan(cn, of, nr);
  t.allocate_nodes(M);
  index_t* och = t.children.data();
  run.kernel(8 * M, [=](std::int64_t i) { och[i] = -1; });
  std::int8_t* olev = t.level.data();
  std::uint64_t* ocode = t.code.data();
  index_t* opar = t.parent.data();
  index_t* ofirst = t.first.data();
  index_t* ocount = t.count.data();
  T* olo = t.lower.data();
  T* ohi = t.upper.data();
  run.kernel(nr, [=](std::int64_t r) {
    zorder::emit_octree_nodes<Bits, T>(r, m, rpar, rd, rf, rl, cn, of, cc, cf, dom, L, olev, ocode, opar, och, ofirst,
                                       ocount, olo, ohi);
  });
  std::uint8_t* leaf = t.is_leaf.data();
  run.kernel(M, [=](std::int64_t o) { leaf[o] = olev[o] == L; });
  t.point_leaf = buffer<index_t>(static_cast<std::size_t>(n));
  index_t* pl = t.point_leaf.data();
  run.kernel(n, [=](std::int64_t i) {
    const std::int64_t u = ps[i] + fl[i] - 1;
    const std::int64_t r = m - 1 + u;
    pl[ord[i]] = index_t(of[r] + cn[r] - 1);
  });
  return t;
}

}  // namespace baselines::ours
