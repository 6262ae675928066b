// Octree: the node set, links, boxes and point ranges against an independent
// reference (the set of distinct code prefixes per level), for every
// max_level, on random, clustered and duplicate-heavy inputs.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <map>
#include <set>
#include <stdexcept>
#include <tuple>
#include <vector>

#include "reference.hpp"
#include "zorder/octree.hpp"

using namespace zorder;

namespace {

template <class T, int Bits>
void check_octree(const std::vector<T>& pts, int max_level, int threads) {
  const std::int64_t n = std::int64_t(pts.size() / 3);
  octree_options opt;
  opt.morton_bits = Bits;
  opt.max_level = max_level;
  const auto o = build_octree(cpu{threads}, point_source<T>{pts.data(), n}, opt);
  const int L = max_level < 0 ? Bits / 3 : max_level;
  ASSERT_EQ(o.max_level, L);

  // Reference codes from the BVH pipeline's sorted codes (tested elsewhere against a per-bit encoder).
  bvh_options bo;
  bo.morton_bits = Bits;
  const auto b = build_bvh(cpu{1}, point_source<T>{pts.data(), n}, bo);
  std::vector<std::uint64_t> codes(static_cast<std::size_t>(n));
  for (std::int64_t i = 0; i < n; ++i)
    codes[std::size_t(i)] = Bits == 30 ? std::uint64_t(b.morton30[i]) : std::uint64_t(b.morton63[i]);

  // Expected node set: every distinct (level, prefix) of the codes for levels 0..L.
  std::set<std::pair<int, std::uint64_t>> expect;
  std::map<std::pair<int, std::uint64_t>, std::pair<std::int64_t, std::int64_t>> range;  // first, count
  for (std::int64_t i = 0; i < n; ++i)
    for (int l = 0; l <= L; ++l) {
      const std::uint64_t pre = l == 0 ? 0 : codes[std::size_t(i)] >> (Bits - 3 * l);
      auto key = std::make_pair(l, pre);
      if (expect.insert(key).second) range[key] = {i, 0};
      range[key].second++;
    }
  ASSERT_EQ(o.num_nodes, std::int64_t(expect.size()));
  std::set<std::pair<int, std::uint64_t>> got;
  for (std::int64_t v = 0; v < o.num_nodes; ++v) got.insert({o.level[v], o.code[v]});
  ASSERT_EQ(got, expect);
  ASSERT_EQ(o.level[0], 0);
  ASSERT_EQ(o.parent[0], -1);

  const T side = o.domain.side;
  for (std::int64_t v = 0; v < o.num_nodes; ++v) {
    const int l = o.level[v];
    const auto key = std::make_pair(l, o.code[v]);
    ASSERT_EQ(o.first[v], range[key].first);
    ASSERT_EQ(o.count[v], range[key].second);
    ASSERT_EQ(bool(o.is_leaf[v]), l == L);
    if (v > 0) {
      const index_t p = o.parent[v];
      ASSERT_GE(p, 0);
      ASSERT_EQ(o.level[p], l - 1);
      ASSERT_EQ(o.code[p], o.code[v] >> 3);
      ASSERT_EQ(o.children[8 * std::int64_t(p) + (o.code[v] & 7)], v);
    }
    int kids = 0;
    for (int c = 0; c < 8; ++c) {
      const index_t ch = o.children[8 * v + c];
      if (ch < 0) continue;
      ++kids;
      ASSERT_EQ(o.parent[ch], v);
      ASSERT_EQ(o.code[ch] & 7, std::uint64_t(c));
    }
    ASSERT_EQ(kids == 0, l == L);
    // Cell box: a cube of side side/2^l at the decoded cell coordinates.
    const T cells = T(std::uint64_t(1) << l);
    const T lo[3] = {o.domain.lo.x, o.domain.lo.y, o.domain.lo.z};
    for (int a = 0; a < 3; ++a) {
      std::uint64_t q = 0;
      for (int k = 0; k < l; ++k) q |= ((o.code[v] >> (3 * k + (2 - a))) & 1) << k;
      ASSERT_EQ(o.lower[3 * v + a], lo[a] + side * (T(q) / cells));
      ASSERT_EQ(o.upper[3 * v + a], lo[a] + side * (T(q + 1) / cells));
    }
  }
  // Every point's leaf holds it.
  std::vector<std::int64_t> rank(static_cast<std::size_t>(n));
  for (std::int64_t i = 0; i < n; ++i) rank[std::size_t(o.order[i])] = i;
  for (std::int64_t p = 0; p < n; ++p) {
    const index_t leaf = o.point_leaf[p];
    ASSERT_TRUE(o.is_leaf[leaf]);
    ASSERT_GE(rank[std::size_t(p)], o.first[leaf]);
    ASSERT_LT(rank[std::size_t(p)], o.first[leaf] + o.count[leaf]);
  }
}

}  // namespace

class OctreeOracle : public ::testing::TestWithParam<std::tuple<ref::dist, std::int64_t>> {};

TEST_P(OctreeOracle, NodeSetLinksBoxesRangesForEveryMaxLevel) {
  const auto [d, n] = GetParam();
  const auto pf = ref::make_points<float>(d, n, 3);
  const auto pd = ref::make_points<double>(d, n, 4);
  for (int L : {-1, 0, 1, 2, 5, 10}) {
    SCOPED_TRACE("max_level " + std::to_string(L));
    check_octree<float, 30>(pf, L, 2);
    check_octree<double, 30>(pd, L, 1);
  }
  for (int L : {-1, 0, 3, 7, 14, 21}) {
    SCOPED_TRACE("max_level " + std::to_string(L));
    check_octree<float, 63>(pf, L, 1);
    check_octree<double, 63>(pd, L, 2);
  }
}

INSTANTIATE_TEST_SUITE_P(Inputs, OctreeOracle,
                         ::testing::Combine(::testing::Values(ref::dist::uniform, ref::dist::clustered,
                                                              ref::dist::all_equal, ref::dist::collinear,
                                                              ref::dist::grid),
                                            ::testing::Values<std::int64_t>(1, 2, 3, 100, 4097)));

TEST(Octree, IdenticalForEveryThreadCount) {
  // The bottom-up radix pass shares counters between threads only along flagged
  // paths, and the emit pass writes parents across blocks: every array must
  // come out the same for any thread count, at full depth and with many
  // points per cell (max_level 6), with 30- and 63-bit codes.
  const auto p = ref::make_points<float>(ref::dist::clustered, 100000, 8);
  const point_source<float> src{p.data(), 100000};
  for (int bits : {30, 63})
    for (int max_level : {-1, 6}) {
      octree_options o;
      o.morton_bits = bits;
      o.max_level = max_level;
      const auto a = build_octree(cpu{1}, src, o);
      for (int threads : {2, 3, 4}) {
        const auto b = build_octree(cpu{threads}, src, o);
        ASSERT_EQ(a.num_nodes, b.num_nodes);
        auto same = [](const auto& x, const auto& y) {
          return x.size() == y.size() && std::equal(x.begin(), x.end(), y.begin());
        };
        EXPECT_TRUE(same(a.children, b.children)) << bits << " " << max_level << " " << threads;
        EXPECT_TRUE(same(a.parent, b.parent));
        EXPECT_TRUE(same(a.code, b.code));
        EXPECT_TRUE(same(a.level, b.level));
        EXPECT_TRUE(same(a.first, b.first));
        EXPECT_TRUE(same(a.count, b.count));
        EXPECT_TRUE(same(a.is_leaf, b.is_leaf));
        EXPECT_TRUE(same(a.point_leaf, b.point_leaf));
        EXPECT_TRUE(same(a.lower, b.lower));
        EXPECT_TRUE(same(a.upper, b.upper));
      }
    }
}

TEST(Octree, BadMaxLevel) {
  const float p[3] = {0, 0, 0};
  for (auto [bits, level] : {std::pair{30, 11}, std::pair{63, 22}, std::pair{63, -2}}) {
    octree_options o;
    o.morton_bits = bits;
    o.max_level = level;
    try {
      build_octree(cpu{}, point_source<float>{p, 1}, o);
      FAIL() << "accepted max_level " << level;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("max_level"), std::string::npos);
    }
  }
}
