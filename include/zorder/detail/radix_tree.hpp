// zorder — step 3 of the paper: the binary radix tree, one independent task
// per internal node (Karras 2012, section 3 and Figure 4).
//
// Layout (Figure 3): n-1 internal nodes and n leaves in one numbering —
// internal nodes 0..n-2 (root 0), leaf n-1+i for the i-th sorted key. The left
// child of internal node i sits at index gamma (internal if it covers more than
// one key, else leaf gamma), the right child at gamma+1. Every internal node's
// index equals one end of its key range, which is what lets node i find its
// range without knowing any other node (the whole tree is built at once).
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/detail/bits.hpp"
#include "zorder/detail/morton.hpp"

namespace zorder {

// Tuning of the range search of Figure 4, lines 5-8 (the output does not
// depend on it). The paper's pseudocode starts l_max at 2 and doubles it; for
// its GPU it found starting at 128 and growing x4 cheaper, since a warp then
// runs fewer divergent rounds. On a CPU the opposite holds: most internal nodes
// cover a handful of keys, and a large start costs every node log2(128) extra
// binary-search steps. Measured (bench/bench_build, dragon 871K, 1 thread;
// docs/benchmarks.md): start 128 x4 is 1.35-1.5x slower than start 4 x2, which
// is the default here. The CUDA backend picks its own.
struct lmax_search {
  int initial = 4;
  int growth_shift = 1;  // l_max <<= growth_shift each round: 1 means x2, 2 means x4
};

namespace detail {

// delta(i, j): length of the longest common prefix of sorted keys k_i, k_j,
// counted in Morton bits (so delta in [0, Bits] for distinct codes).
// delta = -1 when j is outside [0, n-1] (Figure 4's convention).
//
// Duplicate codes (section 4): the keys are conceptually augmented with their
// index, k'_i = k_i . i, which makes every key unique. The augmented keys are
// never stored: when k_i == k_j we fall back to comparing i and j, and the
// prefix length continues past the Morton bits as Bits + clz(i ^ j) over a
// 32-bit index. This is the only place that knows about duplicates.
template <int Bits>
struct prefix_length {
  using code_t = morton_code_t<Bits>;
  static constexpr int unused = int(sizeof(code_t) * 8) - Bits;  // always-zero top bits

  const code_t* codes;
  std::int64_t n;

  ZORDER_HD int operator()(std::int64_t i, std::int64_t j) const {
    if (static_cast<std::uint64_t>(j) >= static_cast<std::uint64_t>(n)) return -1;  // j < 0 or j >= n
    const code_t a = codes[i], b = codes[j];
    if (a != b) return clz(static_cast<code_t>(a ^ b)) - unused;
    return Bits + clz(static_cast<std::uint32_t>(i ^ j));  // index fallback
  }
};

// The same, with one end fixed at i and k_i held in a register: Figure 4
// evaluates every delta of a node against its own key.
template <int Bits>
struct prefix_length_from {
  using code_t = morton_code_t<Bits>;
  const code_t* codes;
  std::int64_t n, i;
  code_t ki;

  ZORDER_HD int operator()(std::int64_t j) const {
    if (static_cast<std::uint64_t>(j) >= static_cast<std::uint64_t>(n)) return -1;
    const code_t kj = codes[j];
    if (kj != ki) return clz(static_cast<code_t>(ki ^ kj)) - prefix_length<Bits>::unused;
    return Bits + clz(static_cast<std::uint32_t>(i ^ j));  // index fallback (section 4)
  }
};

// Node number of the leaf holding sorted key i.
ZORDER_HD index_t leaf_node(std::int64_t n, std::int64_t i) { return index_t(n - 1 + i); }

}  // namespace detail

// Element function: build internal node i (0 <= i < n-1), Figure 4 line by
// line. Writes children[2i], children[2i+1] and the parent of both children;
// each parent slot has exactly one writer, so no synchronisation is needed.
// Optionally reports the node's key range [first, last] and prefix length
// (the octree and k-d tree read them off the same tree); pass nullptr to skip.
template <int Bits>
ZORDER_HD void build_radix_node(std::int64_t i, const morton_code_t<Bits>* codes, std::int64_t n,
                                index_t* children, index_t* parent, lmax_search search = {},
                                index_t* range_first = nullptr, index_t* range_last = nullptr,
                                std::int32_t* node_delta = nullptr) {
  const detail::prefix_length_from<Bits> delta{codes, n, i, codes[i]};

  // Line 3: direction of the range, towards the neighbour sharing more bits.
  const int d_next = delta(i + 1), d_prev = delta(i - 1);
  const int d = d_next > d_prev ? 1 : -1;

  // Lines 5-8: exponential search for an upper bound on the range length.
  const int delta_min = d > 0 ? d_prev : d_next;  // delta(i, i - d)
  std::int64_t l_max = search.initial;
  while (delta(i + l_max * d) > delta_min) l_max <<= search.growth_shift;

  // Lines 10-13: binary search for the other end, one bit of l at a time.
  std::int64_t l = 0;
  for (std::int64_t t = l_max >> 1; t >= 1; t >>= 1)
    if (delta(i + (l + t) * d) > delta_min) l += t;
  const std::int64_t j = i + l * d;

  // Lines 16-21: binary search for the split position gamma, steps
  // ceil(l/2), ceil(l/4), ..., 1 (shifts: the divisors are powers of two).
  const int delta_node = delta(j);
  std::int64_t s = 0;
  for (int k = 1;; ++k) {
    const std::int64_t t = (l + (std::int64_t(1) << k) - 1) >> k;
    if (delta(i + (s + t) * d) > delta_node) s += t;
    if (t == 1) break;
  }
  const std::int64_t gamma = i + s * d + (d < 0 ? -1 : 0);

  // Lines 23-25: children, leaf where the child's range has one key.
  const std::int64_t lo = d > 0 ? i : j, hi = d > 0 ? j : i;
  const index_t left = lo == gamma ? detail::leaf_node(n, gamma) : index_t(gamma);
  const index_t right = hi == gamma + 1 ? detail::leaf_node(n, gamma + 1) : index_t(gamma + 1);
  children[2 * i] = left;
  children[2 * i + 1] = right;
  parent[left] = index_t(i);
  parent[right] = index_t(i);
  if (range_first) range_first[i] = index_t(lo);
  if (range_last) range_last[i] = index_t(hi);
  if (node_delta) node_delta[i] = delta_node;
}

}  // namespace zorder
