// Refit: after moving every primitive, the boxes equal a fresh bottom-up union
// over the same topology (and equal a build's boxes where the order is kept),
// for every thread count; sah_cost against a direct sum.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <random>
#include <vector>

#include "reference.hpp"
#include "zorder/zorder.hpp"

using namespace zorder;

TEST(Refit, BoxesAreTheUnionOverTheSameTopology) {
  for (int threads : {1, 2, 3}) {
    const std::int64_t n = 20000;
    auto p = ref::make_points<float>(ref::dist::clustered, n, 3);
    std::vector<float> lo(p), hi(p);
    for (auto& x : hi) x += 0.01f;
    auto t = build_bvh(cpu{threads}, box_source<float>{lo.data(), hi.data(), n});
    const auto children = std::vector<index_t>(t.children.begin(), t.children.end());
    // move everything
    std::mt19937 rng(7);
    std::normal_distribution<float> g(0.0f, 0.05f);
    for (std::size_t i = 0; i < lo.size(); ++i) {
      const float d = g(rng);
      lo[i] += d;
      hi[i] += d + std::abs(g(rng));
    }
    refit(cpu{threads}, t, box_source<float>{lo.data(), hi.data(), n});
    ASSERT_TRUE(std::equal(children.begin(), children.end(), t.children.begin()));  // topology kept
    // leaves: the new boxes in Morton order of the build
    for (std::int64_t i = 0; i < n; ++i)
      for (int a = 0; a < 3; ++a) {
        ASSERT_EQ(t.lower[3 * (n - 1 + i) + a], lo[3 * t.order[i] + a]);
        ASSERT_EQ(t.upper[3 * (n - 1 + i) + a], hi[3 * t.order[i] + a]);
      }
    // internal nodes: exactly the union of the children (recursive reference)
    std::function<void(std::int64_t, float*, float*)> uni = [&](std::int64_t v, float* l, float* u) {
      if (v >= n - 1) {
        for (int a = 0; a < 3; ++a) l[a] = t.lower[3 * v + a], u[a] = t.upper[3 * v + a];
        return;
      }
      float l1[3], u1[3], l2[3], u2[3];
      uni(t.children[2 * v], l1, u1);
      uni(t.children[2 * v + 1], l2, u2);
      for (int a = 0; a < 3; ++a) {
        l[a] = std::min(l1[a], l2[a]);
        u[a] = std::max(u1[a], u2[a]);
        ASSERT_EQ(t.lower[3 * v + a], l[a]);
        ASSERT_EQ(t.upper[3 * v + a], u[a]);
      }
    };
    float l[3], u[3];
    uni(0, l, u);
  }
}

TEST(Refit, QueriesStayExactAndBadInputIsRejected) {
  const std::int64_t n = 3000;
  auto p = ref::make_points<double>(ref::dist::uniform, n, 5);
  auto t = build_bvh(cpu{2}, point_source<double>{p.data(), n});
  for (auto& x : p) x = x * 0.5 + 0.1;  // move every point
  refit(cpu{2}, t, point_source<double>{p.data(), n});
  const auto pairs = pairs_within(cpu{2}, t, 0.02);
  std::size_t expect = 0;
  for (std::int64_t i = 0; i < n; ++i)
    for (std::int64_t j = i + 1; j < n; ++j) {
      double d2 = 0;
      for (int a = 0; a < 3; ++a) d2 += (p[3 * i + a] - p[3 * j + a]) * (p[3 * i + a] - p[3 * j + a]);
      expect += d2 <= 0.02 * 0.02;
    }
  EXPECT_EQ(pairs.size(), 2 * expect);
  EXPECT_THROW(refit(cpu{}, t, point_source<double>{p.data(), n - 1}), std::invalid_argument);
  p[7] = std::nan("");
  EXPECT_THROW(refit(cpu{}, t, point_source<double>{p.data(), n}), std::invalid_argument);
}

TEST(Sah, CostIsTheAreaSumOverTheRootAndDeterministic) {
  const std::int64_t n = 50000;
  auto p = ref::make_points<double>(ref::dist::clustered, n, 9);
  std::vector<double> lo(p), hi(p);
  for (auto& x : hi) x += 0.001;
  const auto t = build_bvh(cpu{1}, box_source<double>{lo.data(), hi.data(), n});
  auto area = [&](std::int64_t v) {
    const double dx = t.upper[3 * v] - t.lower[3 * v], dy = t.upper[3 * v + 1] - t.lower[3 * v + 1],
                 dz = t.upper[3 * v + 2] - t.lower[3 * v + 2];
    return 2 * (dx * dy + dy * dz + dz * dx);
  };
  double s = 0;
  for (std::int64_t v = 0; v < 2 * n - 1; ++v) s += area(v);
  const double c1 = sah_cost(cpu{1}, t);
  EXPECT_NEAR(c1, s / area(0), 1e-9 * c1);
  EXPECT_EQ(c1, sah_cost(cpu{2}, t));
  EXPECT_EQ(c1, sah_cost(cpu{3}, t));
  const float pt[3] = {1, 2, 3};
  EXPECT_EQ(sah_cost(cpu{}, build_bvh(cpu{}, point_source<float>{pt, 1})), 1.0);  // zero-area root
}
