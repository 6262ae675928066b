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
//   (5) radix tree over the unique codes, bottom-up,
//   (6) with the octree nodes per edge; prefix sum   -- octree_radix_leaf()
//   (7) write and link the nodes of each edge        -- emit_octree_edges(),
//       and each point's leaf                           octree_point_leaf()
// Each is an element function over one index, called by a data-parallel pass.
//
// Radix nodes are numbered as in the BVH: internal 0..m-2, leaf m-1+u for
// unique cell u (for m = 1 the single leaf is radix node 0). The octree nodes
// of one edge are numbered consecutively from the shallowest; edges are laid
// out in radix-node order, so the octree root is node 0.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/detail/boxes.hpp"  // atomic_visit
#include "zorder/detail/morton.hpp"
#include "zorder/detail/radix_tree.hpp"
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

namespace detail {

// floor(x / 3) for prefix lengths x >= -3 (-3 stands above the root, so that
// the root edge also counts level 0).
ZORDER_HD int floor_div3(int x) { return (x + 3) / 3 - 1; }

// The box of cell (cx, cy, cz) at a level, given inv = 1 / 2^level:
// lo + side * (cell / 2^level) on each axis. The fraction is exact (a power of
// two scaling; multiplying by the exact inverse gives the quotient's very
// bits), so there is a single rounding: no overflow for huge domains, no
// subnormal cell size for tiny ones.
template <class T>
ZORDER_HD void cell_box(T cx, T cy, T cz, T inv, const morton_domain<T>& dom, T* l, T* u) {
  l[0] = dom.lo.x + dom.side * (cx * inv);
  l[1] = dom.lo.y + dom.side * (cy * inv);
  l[2] = dom.lo.z + dom.side * (cz * inv);
  u[0] = dom.lo.x + dom.side * ((cx + T(1)) * inv);
  u[1] = dom.lo.y + dom.side * ((cy + T(1)) * inv);
  u[2] = dom.lo.z + dom.side * ((cz + T(1)) * inv);
}

}  // namespace detail

// Element function: the cell box of the octree node with Morton prefix
// `prefix` at `level` (detail::cell_box).
template <class T>
ZORDER_HD void octree_cell_box(std::uint64_t prefix, int level, const morton_domain<T>& dom, T* l, T* u) {
  const T inv = T(1) / T(std::uint64_t(1) << level);
  detail::cell_box(T(detail::compact_bits(prefix >> 2)), T(detail::compact_bits(prefix >> 1)),
                   T(detail::compact_bits(prefix)), inv, dom, l, u);
}

// Steps 5 and 6 bottom-up (Apetrei 2014, detail/agglomerative.hpp): task i of
// m walks from leaf i towards the root and builds every internal node it is
// the second to reach: its range, split and prefix length (Figure 4's, by
// Karras index) and the octree node count of the edge above it, known once
// the node's own direction is (a node's parent prefix length is the larger
// of the two across its range's ends; a leaf's, of its two neighbours').
// `visits` holds m-1 counters (zero, but for a backend's flag bit), `ends`
// 2(m-1) scratch slots, both by split position.
// `adj`, where given (base + adjacent_pad of the adjacent_prefix_byte array
// over the cells), supplies the prefix lengths in place of the codes.
template <int Bits, class Visit = atomic_visit>
ZORDER_HD void octree_radix_leaf(std::int64_t i, const morton_code_t<Bits>* cell_code, std::int64_t m,
                                 int max_level, std::uint32_t* visits, index_t* ends, index_t* range_first,
                                 index_t* range_last, index_t* split, std::int32_t* node_delta, index_t* count,
                                 Visit visit = {}, const std::uint8_t* adj = nullptr) {
  const detail::prefix_length<Bits> delta{cell_code, m};
  // The prefix lengths across a range's first and last key: from the adjacent
  // prefix bytes where the backend builds them (as Apetrei's BVH pass), else
  // from the codes.
  auto across_first = [&](std::int64_t l) { return adj ? int(adj[l - 1]) - 1 : delta(l, l - 1); };
  auto across_last = [&](std::int64_t r) { return adj ? int(adj[r]) - 1 : delta(r, r + 1); };
  std::int64_t l = i, r = i;
  int dl = across_first(l), dr = across_last(r);
  count[m - 1 + i] = index_t(max_level - detail::floor_div3(m == 1 ? -3 : (dr > dl ? dr : dl)));
  while (l > 0 || r < m - 1) {
    const bool left = dr > dl;  // the parent splits at r (we are its left child), else at l-1
    const std::int64_t g = left ? r : l - 1;
    const int dg = left ? dr : dl;  // the parent's prefix length
    ends[2 * g + (left ? 0 : 1)] = index_t(left ? l : r);
    if (visit(&visits[g], left) == 0) return;
    // The sibling's far end, and the prefix length across it (selects, not a
    // branch: the side is a coin toss per step).
    const std::int64_t other = ends[2 * g + (left ? 1 : 0)];
    const int d_other = left ? across_last(other) : across_first(other);
    r = left ? other : r;
    dr = left ? d_other : dr;
    l = left ? l : other;
    dl = left ? dl : d_other;
    const bool pleft = dr > dl;
    const std::int64_t p = pleft ? r : l;  // Karras's index; 0 for the root
    range_first[p] = index_t(l);
    range_last[p] = index_t(r);
    split[p] = index_t(g);
    node_delta[p] = dg;
    const int dp = p == 0 ? -3 : (pleft ? dr : dl);
    count[p] = index_t(detail::floor_div3(dg) - detail::floor_div3(dp));
  }
}

// The radix tree over the unique cells as steps 6-7 read it (radix nodes
// numbered internal 0..m-2, leaf m-1+u), and the node arrays they write.
template <int Bits>
struct octree_radix_view {
  std::int64_t m;
  const morton_code_t<Bits>* cell_code;  // (m,)
  const index_t* cell_first;             // (m+1,) first sorted point of each cell, then n
  const index_t* range_first;            // (m-1,) per internal node
  const index_t* range_last;
  const index_t* split;
  const std::int32_t* node_delta;
  const index_t* count;        // (2m-1,) octree nodes per radix edge
  const std::int64_t* offset;  // (2m-1,) exclusive prefix sum of count
};

template <class T>
struct octree_out {
  std::int8_t* level;
  std::uint64_t* code;
  index_t* parent;
  index_t* children;
  index_t* first;
  index_t* count;
  T* lower;
  T* upper;
  std::uint8_t* is_leaf;
};

namespace detail {

// The c nodes of one radix edge, levels top .. top+c-1, numbered from o0, all
// over the same point range: each is its predecessor's only child (the last
// one's row stays -1 for the caller to fill). The top node's parent is the
// caller's (-1 for the root, node 0).
template <int Bits, class T>
ZORDER_HD void emit_octree_chain(std::int64_t o0, int top, int c, std::uint64_t key, index_t pfirst, index_t pcount,
                                 const morton_domain<T>& dom, int max_level, const octree_out<T>& out) {
  if (o0 == 0) out.parent[0] = -1;
  // The top node's cell coordinates; below it one more bit per axis a level.
  std::uint64_t prefix = top == 0 ? 0 : key >> (Bits - 3 * top);
  std::uint32_t cx = std::uint32_t(compact_bits(prefix >> 2)), cy = std::uint32_t(compact_bits(prefix >> 1)),
                cz = std::uint32_t(compact_bits(prefix));
  T inv = T(1) / T(std::uint64_t(1) << top);
  for (int j = 0; j < c; ++j) {
    const std::int64_t o = o0 + j;
    const int level = top + j;
    out.level[o] = std::int8_t(level);
    out.code[o] = prefix;
    if (j > 0) out.parent[o] = index_t(o - 1);
    out.first[o] = pfirst;
    out.count[o] = pcount;
    out.is_leaf[o] = level == max_level;
    // cell coordinates < 2^21: exact through int32
    cell_box(T(std::int32_t(cx)), T(std::int32_t(cy)), T(std::int32_t(cz)), inv, dom, out.lower + 3 * o,
             out.upper + 3 * o);
    index_t* row = out.children + 8 * o;
    for (int k = 0; k < 8; ++k) row[k] = -1;
    if (j + 1 < c) {
      const std::uint64_t next = key >> (Bits - 3 * (level + 1));
      row[next & 7] = index_t(o + 1);
      cx = 2 * cx + std::uint32_t((next >> 2) & 1);
      cy = 2 * cy + std::uint32_t((next >> 1) & 1);
      cz = 2 * cz + std::uint32_t(next & 1);
      inv *= T(0.5);
      prefix = next;
    }
  }
}

// Attach the radix child covering cells [xl, xh] (radix node x if internal)
// to octree node o at `level`: the top node of its edge if that edge has
// nodes, else (an internal node whose prefix stays in level's bit group) its
// own children, recursively — at most twice, since delta grows by >= 1 per
// edge.
template <int Depth, int Bits, class T>
ZORDER_HD void attach_octree_child(std::int64_t xl, std::int64_t xh, std::int64_t x, std::int64_t o, int shift,
                                   const octree_radix_view<Bits>& v, const octree_out<T>& out) {
  x = xl == xh ? v.m - 1 + xl : x;  // a leaf: its edge always has nodes
  const index_t cx = v.count[x];
  if (Depth == 2 || cx > 0) {
    const std::int64_t ox = v.offset[x];
    out.children[8 * o + ((std::uint64_t(v.cell_code[xl]) >> shift) & 7)] = index_t(ox);
    out.parent[ox] = index_t(o);
    return;
  }
  if constexpr (Depth < 2) {
    const std::int64_t g = v.split[x];
    attach_octree_child<Depth + 1, Bits, T>(xl, g, g, o, shift, v, out);
    attach_octree_child<Depth + 1, Bits, T>(g + 1, xh, g + 1, o, shift, v, out);
  }
}

}  // namespace detail

// Step 7 for internal radix node i (0 <= i < m-1): the octree nodes of its
// parent edge — level, code, point range, cell box, is_leaf — each written
// whole, children included, so nothing needs presetting. Above the edge's
// deepest node each has one child, the next; the deepest gathers its own: the
// top nodes of the nearest non-empty edges below, and writes itself as their
// parent (which is how every edge's top node gets its parent).
template <int Bits, class T>
ZORDER_HD void emit_octree_internal_edge(std::int64_t i, const octree_radix_view<Bits>& v,
                                         const morton_domain<T>& dom, int max_level, const octree_out<T>& out) {
  const int c = v.count[i];
  if (c == 0) return;
  const std::int64_t lo = v.range_first[i], hi = v.range_last[i];
  const index_t pfirst = v.cell_first[lo];
  const int deepest = detail::floor_div3(v.node_delta[i]);
  const std::int64_t o = v.offset[i] + c - 1;  // the deepest node
  detail::emit_octree_chain<Bits, T>(v.offset[i], deepest - c + 1, c, std::uint64_t(v.cell_code[lo]), pfirst,
                                     v.cell_first[hi + 1] - pfirst, dom, max_level, out);
  const int shift = Bits - 3 * (deepest + 1);  // the children's octant bits
  const std::int64_t g = v.split[i];
  detail::attach_octree_child<0, Bits, T>(lo, g, g, o, shift, v, out);
  detail::attach_octree_child<0, Bits, T>(g + 1, hi, g + 1, o, shift, v, out);
}

// Step 7 for the edge above radix leaf u (0 <= u < m): its nodes down to the
// leaf cell at max_level, which has no children.
template <int Bits, class T>
ZORDER_HD void emit_octree_leaf_edge(std::int64_t u, const octree_radix_view<Bits>& v, const morton_domain<T>& dom,
                                     int max_level, const octree_out<T>& out) {
  const std::int64_t r = v.m - 1 + u;
  const int c = v.count[r];
  const index_t pfirst = v.cell_first[u];
  detail::emit_octree_chain<Bits, T>(v.offset[r], max_level - c + 1, c, std::uint64_t(v.cell_code[u]), pfirst,
                                     v.cell_first[u + 1] - pfirst, dom, max_level, out);
}

// Step 7 for the cells [b, e) of a block of at most 64: the edges above
// internal nodes b..min(e, m-1)-1, then above leaves b..e-1. About half the
// internal edges have no nodes, at random, so their tests are gathered into a
// bit mask first and only the set bits visited (a branch per edge cost ~4 ms
// of ~29 on the dragon, 30-bit codes, one thread).
template <int Bits, class T>
ZORDER_HD void emit_octree_edges(std::int64_t b, std::int64_t e, const octree_radix_view<Bits>& v,
                                 const morton_domain<T>& dom, int max_level, const octree_out<T>& out) {
  const std::int64_t ei = e < v.m - 1 ? e : v.m - 1;
  std::uint64_t edges = 0;
  for (std::int64_t i = b; i < ei; ++i) edges |= std::uint64_t(v.count[i] > 0) << (i - b);
  for (; edges; edges &= edges - 1) emit_octree_internal_edge<Bits, T>(b + detail::ctz(edges), v, dom, max_level, out);
  for (std::int64_t u = b; u < e; ++u) emit_octree_leaf_edge<Bits, T>(u, v, dom, max_level, out);
}

// Each point's leaf, by sorted point i: the deepest node of its cell's leaf
// edge (flag and pos: steps 3-4).
ZORDER_HD void octree_point_leaf(std::int64_t i, std::int64_t m, const std::int32_t* flag, const index_t* pos,
                                 const index_t* order, const index_t* count, const std::int64_t* offset,
                                 index_t* point_leaf) {
  const std::int64_t r = m - 1 + pos[i] + flag[i] - 1;  // the radix leaf of sorted point i's cell
  point_leaf[order[i]] = index_t(offset[r] + count[r] - 1);
}

}  // namespace zorder
