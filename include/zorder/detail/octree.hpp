// zorder — octrees from the binary radix tree (Karras 2012, section 4).
//
// Every 3k-bit prefix of a Morton code is an octree cell at level k. A radix
// tree edge from a parent with prefix length delta_p to a child with prefix
// length delta_c stands for the prefixes of lengths delta_p+1 .. delta_c, of
// which floor(delta_c/3) - floor(delta_p/3) are multiples of 3: that many
// octree nodes. The paper's seven steps:
//   (1) Morton codes, (2) sort                      -- shared with the BVH
//   (3) flag duplicates: adjacent equal codes        -- flag_unique()
//   (4) compact them with a prefix sum               -- compact_unique()
//   (5) radix tree over the unique codes             -- build_radix_node()
//   (6) count octree nodes per edge, prefix sum      -- count_octree_nodes()
//   (7) link each octree node to its parent          -- emit_octree_nodes()
// Each is an element function over one index, called by a data-parallel pass.
//
// Radix nodes are numbered as in the BVH: internal 0..m-2, leaf m-1+u for
// unique cell u (for m = 1 the single leaf is radix node 0). The octree nodes
// of one edge are numbered consecutively from the shallowest; edges are laid
// out in radix-node order, so the octree root is node 0.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/detail/morton.hpp"
#include "zorder/types.hpp"

namespace zorder {
namespace detail {

// Keep the top 3*max_level bits of a Bits-bit code (the cell at max_level).
template <int Bits>
ZORDER_HD morton_code_t<Bits> truncate_code(morton_code_t<Bits> code, int max_level) {
  using code_t = morton_code_t<Bits>;
  const int drop = Bits - 3 * max_level;
  return drop == 0 ? code : static_cast<code_t>(code & ~((code_t(1) << drop) - 1));
}

// Inverse of spread_bits: gather every third bit (bit 3k moves to bit k).
ZORDER_HD std::uint64_t compact_bits(std::uint64_t v) {
  v &= 0x1249249249249249ull;
  v = (v ^ (v >> 2)) & 0x10c30c30c30c30c3ull;
  v = (v ^ (v >> 4)) & 0x100f00f00f00f00full;
  v = (v ^ (v >> 8)) & 0x001f0000ff0000ffull;
  v = (v ^ (v >> 16)) & 0x001f00000000ffffull;
  v = (v ^ (v >> 32)) & 0x00000000001fffffull;
  return v;
}

}  // namespace detail

// Step 3, element i of the sorted (truncated) codes: 1 if it starts a new cell.
template <int Bits>
ZORDER_HD std::int32_t flag_unique(std::int64_t i, const morton_code_t<Bits>* sorted, int max_level) {
  return i == 0 || detail::truncate_code<Bits>(sorted[i], max_level) !=
                       detail::truncate_code<Bits>(sorted[i - 1], max_level);
}

// Step 4, element i: after an exclusive scan `pos` of the flags, a flagged
// element writes its cell's truncated code and first sorted point.
template <int Bits>
ZORDER_HD void compact_unique(std::int64_t i, const morton_code_t<Bits>* sorted, const std::int32_t* flag,
                              const index_t* pos, int max_level, morton_code_t<Bits>* cell_code,
                              index_t* cell_first) {
  if (flag[i]) {
    cell_code[pos[i]] = detail::truncate_code<Bits>(sorted[i], max_level);
    cell_first[pos[i]] = index_t(i);
  }
}

// Prefix length of radix node r (internal: its delta; leaf: the full cell
// depth 3*max_level), and of the parent edge's upper end (-3 above the root,
// so the root edge also counts level 0).
ZORDER_HD int radix_prefix(std::int64_t r, std::int64_t m, const std::int32_t* node_delta, int max_level) {
  return r < m - 1 ? node_delta[r] : 3 * max_level;
}
ZORDER_HD int parent_prefix(std::int64_t r, std::int64_t m, const index_t* parent, const std::int32_t* node_delta,
                            int max_level) {
  return parent[r] < 0 ? -3 : radix_prefix(parent[r], m, node_delta, max_level);
}

// Step 6, radix node r: the octree nodes its parent edge stands for.
ZORDER_HD index_t count_octree_nodes(std::int64_t r, std::int64_t m, const index_t* parent,
                                     const std::int32_t* node_delta, int max_level) {
  // prefix lengths are >= -3, so floor division by 3 is (x + 3) / 3 - 1
  const int dc = radix_prefix(r, m, node_delta, max_level);
  const int dp = parent_prefix(r, m, parent, node_delta, max_level);
  return index_t((dc + 3) / 3 - (dp + 3) / 3);
}

// Element function: the cell box of the octree node with Morton prefix
// `prefix` at `level`: lo + side * (cell / 2^level) on each axis. The fraction
// is exact (a power-of-two division), so there is a single rounding: no
// overflow for huge domains, no subnormal cell size for tiny ones.
template <class T>
ZORDER_HD void octree_cell_box(std::uint64_t prefix, int level, const morton_domain<T>& dom, T* l, T* u) {
  const T scale = T(std::uint64_t(1) << level);
  const T cx = T(detail::compact_bits(prefix >> 2)), cy = T(detail::compact_bits(prefix >> 1)),
          cz = T(detail::compact_bits(prefix));
  l[0] = dom.lo.x + dom.side * (cx / scale);
  l[1] = dom.lo.y + dom.side * (cy / scale);
  l[2] = dom.lo.z + dom.side * (cz / scale);
  u[0] = dom.lo.x + dom.side * ((cx + T(1)) / scale);
  u[1] = dom.lo.y + dom.side * ((cy + T(1)) / scale);
  u[2] = dom.lo.z + dom.side * ((cz + T(1)) / scale);
}

// Step 7, radix node r: write the octree nodes of its parent edge — level,
// code, point range, cell box — and link each to its parent: the previous node
// of the same edge, or else the deepest octree node of the nearest radix
// ancestor whose edge has any (the paper's "immediate radix-tree ancestors";
// at most two edges up can be empty, since delta grows by >= 1 per edge).
// children must be preset to -1; each (parent, octant) slot has one writer.
template <int Bits, class T>
ZORDER_HD void emit_octree_nodes(std::int64_t r, std::int64_t m, const index_t* parent,
                                 const std::int32_t* node_delta, const index_t* range_first,
                                 const index_t* range_last, const index_t* count, const std::int64_t* offset,
                                 const morton_code_t<Bits>* cell_code, const index_t* cell_first,
                                 morton_domain<T> dom, int max_level, std::int8_t* level_out,
                                 std::uint64_t* code_out, index_t* parent_out, index_t* children_out,
                                 index_t* first_out, index_t* count_out, T* lower, T* upper) {
  const index_t c = count[r];
  if (c == 0) return;
  const std::int64_t lo = r < m - 1 ? range_first[r] : r - (m - 1);
  const std::int64_t hi = r < m - 1 ? range_last[r] : r - (m - 1);
  const index_t pfirst = cell_first[lo];
  const index_t pcount = cell_first[hi + 1] - pfirst;
  const int top_level = (parent_prefix(r, m, parent, node_delta, max_level) + 3) / 3;  // floor(dp/3) + 1
  // parent of the shallowest node: deepest node of the nearest non-empty ancestor edge
  index_t up = -1;
  for (index_t q = parent[r]; q >= 0; q = parent[q])
    if (count[q] > 0) {
      up = index_t(offset[q] + count[q] - 1);
      break;
    }
  const std::uint64_t key = std::uint64_t(cell_code[lo]);
  for (index_t j = 0; j < c; ++j) {
    const index_t o = index_t(offset[r] + j);
    const int level = top_level + j;
    const std::uint64_t prefix = level == 0 ? 0 : key >> (Bits - 3 * level);
    level_out[o] = std::int8_t(level);
    code_out[o] = prefix;
    parent_out[o] = j == 0 ? up : o - 1;
    if (parent_out[o] >= 0) children_out[8 * std::int64_t(parent_out[o]) + (prefix & 7)] = o;
    first_out[o] = pfirst;
    count_out[o] = pcount;
    octree_cell_box(prefix, level, dom, lower + 3 * std::int64_t(o), upper + 3 * std::int64_t(o));
  }
}

}  // namespace zorder
