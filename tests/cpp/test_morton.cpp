// Morton codes: the bit tricks against a per-bit reference, and the
// quantisation contract (clamp, zero-extent domain, precision).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "reference.hpp"
#include "zorder/detail/morton.hpp"

using namespace zorder;

TEST(Morton, SpreadBits30MatchesPerBitReference) {
  std::mt19937 rng(1);
  for (int r = 0; r < 20000; ++r) {
    const std::uint32_t x = rng() & 1023u, y = rng() & 1023u, z = rng() & 1023u;
    EXPECT_EQ(detail::interleave<std::uint32_t>(x, y, z), ref::interleave<std::uint32_t>(x, y, z, 10));
  }
  EXPECT_EQ(detail::interleave<std::uint32_t>(1023, 1023, 1023), (1u << 30) - 1);
}

TEST(Morton, SpreadBits63MatchesPerBitReference) {
  std::mt19937_64 rng(2);
  const std::uint64_t m = (1ull << 21) - 1;
  for (int r = 0; r < 20000; ++r) {
    const std::uint64_t x = rng() & m, y = rng() & m, z = rng() & m;
    EXPECT_EQ(detail::interleave<std::uint64_t>(x, y, z), ref::interleave<std::uint64_t>(x, y, z, 21));
  }
  EXPECT_EQ(detail::interleave<std::uint64_t>(m, m, m), (1ull << 63) - 1);
}

TEST(Morton, XTakesTheHighestBitOfEachTriple) {
  // x = 0.1 (binary) -> X0 = 1 is the top bit of the code.
  const morton_domain<double> d{{0, 0, 0}, 1.0};
  EXPECT_EQ(morton_encode<30>(vec3<double>{0.5, 0, 0}, d), 1u << 29);
  EXPECT_EQ(morton_encode<30>(vec3<double>{0, 0.5, 0}, d), 1u << 28);
  EXPECT_EQ(morton_encode<30>(vec3<double>{0, 0, 0.5}, d), 1u << 27);
  EXPECT_EQ(morton_encode<63>(vec3<double>{0.5, 0, 0}, d), 1ull << 62);
}

TEST(Morton, QuantiseClampsAndFloors) {
  using C = std::uint32_t;
  EXPECT_EQ((detail::quantize<C, double>(0.0, 0.0, 1.0, 10)), 0u);
  EXPECT_EQ((detail::quantize<C, double>(1.0, 0.0, 1.0, 10)), 1023u);  // the upper face clamps
  EXPECT_EQ((detail::quantize<C, double>(2.0, 0.0, 1.0, 10)), 1023u);
  EXPECT_EQ((detail::quantize<C, double>(-1.0, 0.0, 1.0, 10)), 0u);
  EXPECT_EQ((detail::quantize<C, double>(0.5, 0.0, 1.0, 10)), 512u);
  EXPECT_EQ((detail::quantize<C, double>(std::nextafter(0.5, 0.0), 0.0, 1.0, 10)), 511u);
  EXPECT_EQ((detail::quantize<C, float>(0.75f, 0.0f, 1.0f, 10)), 768u);
}

TEST(Morton, ZeroExtentDomainGivesCodeZero) {
  const morton_domain<float> d = make_domain(aabb<float>{{3, 3, 3}, {3, 3, 3}});
  EXPECT_EQ(d.side, 0.0f);
  EXPECT_EQ(morton_encode<30>(vec3<float>{3, 3, 3}, d), 0u);
  EXPECT_EQ(morton_encode<63>(vec3<float>{3, 3, 3}, d), 0u);
}

TEST(Morton, DomainIsACubeAnchoredAtTheMinimumCorner) {
  const morton_domain<double> d = make_domain(aabb<double>{{-1, 0, 2}, {3, 1, 2.5}});
  EXPECT_EQ(d.lo.x, -1);
  EXPECT_EQ(d.lo.y, 0);
  EXPECT_EQ(d.lo.z, 2);
  EXPECT_EQ(d.side, 4);
}

TEST(Morton, CentreCannotOverflow) {
  const float big = std::numeric_limits<float>::max();
  const vec3<float> c = centre(aabb<float>{{big, big, -big}, {big, big, big}});
  EXPECT_EQ(c.x, big);
  EXPECT_EQ(c.z, 0.0f);
}

#if ZORDER_CPU_SSE2
// The CPU's vector morton pass (four boxes per SSE2 step) must give the
// element function's bits: random boxes, boxes on and past the domain's faces,
// just below a cell boundary, degenerate and huge boxes, a zero-extent domain,
// and every start/end alignment of the scalar head and tail.
template <int Bits>
void expect_vector_morton_equals_scalar(const std::vector<aabb<float>>& boxes, const morton_domain<float>& d) {
  const std::int64_t n = std::int64_t(boxes.size());
  for (std::int64_t b : {std::int64_t(0), std::int64_t(1), std::int64_t(3)})
    for (std::int64_t e : {n, n - 1, n - 2, n - 5}) {
      if (e < b) continue;
      std::vector<morton_code_t<Bits>> got(std::size_t(n), 7), want(std::size_t(n), 7);
      detail::morton_encode_boxes<Bits>(boxes.data(), n, b, e, d, got.data());
      for (std::int64_t i = b; i < e; ++i) want[std::size_t(i)] = morton_encode<Bits>(centre(boxes[std::size_t(i)]), d);
      for (std::int64_t i = 0; i < n; ++i) ASSERT_EQ(got[std::size_t(i)], want[std::size_t(i)]) << "box " << i << " of [" << b << ", " << e << ")";
    }
}

TEST(Morton, VectorPassEqualsElementFunction) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.0f, 3.0f), w(0.0f, 0.2f);
  std::vector<aabb<float>> boxes;
  for (int i = 0; i < 4099; ++i) {
    const float x = u(rng), y = u(rng), z = u(rng);
    boxes.push_back({{x, y, z}, {x + w(rng), y + w(rng), z + w(rng)}});
  }
  const morton_domain<float> d{{-1.0f, -1.0f, -1.0f}, 4.0f};
  // Faces, corners, outside the domain, and centres just below cell edges.
  const float lo = -1.0f, hi = 3.0f, cell30 = 4.0f / 1024, cell63 = 4.0f / (1 << 21);
  const float special[] = {lo, hi, lo - 1, hi + 1, std::nextafter(hi, 0.0f), lo + cell30, std::nextafter(lo + cell30, lo),
                           lo + cell63, std::nextafter(lo + cell63, lo), 1e30f, -1e30f, 0.0f, -0.0f};
  for (float a : special)
    for (float b : special) boxes.push_back({{a, b, lo}, {a, b, hi}});
  const float big = std::numeric_limits<float>::max();
  boxes.push_back({{-big, -big, -big}, {big, big, big}});
  expect_vector_morton_equals_scalar<30>(boxes, d);
  expect_vector_morton_equals_scalar<63>(boxes, d);
  // A zero-extent domain (every key point equal): every code is 0.
  const std::vector<aabb<float>> same(11, aabb<float>{{2, 2, 2}, {2, 2, 2}});
  const morton_domain<float> z = make_domain(aabb<float>{{2, 2, 2}, {2, 2, 2}});
  expect_vector_morton_equals_scalar<30>(same, z);
  expect_vector_morton_equals_scalar<63>(same, z);
}
#endif
