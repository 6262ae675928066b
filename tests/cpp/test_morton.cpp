// Morton codes: the bit tricks against a per-bit reference, and the
// quantisation contract (clamp, zero-extent domain, precision).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>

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
