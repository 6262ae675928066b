// Nearest-neighbour, radius and pair queries (query.hpp) against brute force:
// every distance computed in double, neighbours sorted by (distance, input
// index). Point sets with many exact ties (duplicates, coarse grids,
// collinear), float and double, queries inside and far outside the domain,
// thread counts 1 and 2, and bad input.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "zorder/query.hpp"
#include "zorder/zorder.hpp"

using namespace zorder;
using namespace zorder::detail;  // white-box: the element functions and drivers are internal

namespace {

const double inf = std::numeric_limits<double>::infinity();

enum class dist { uniform, clustered, all_duplicate, grid_duplicate, collinear };
const dist all_dists[] = {dist::uniform, dist::clustered, dist::all_duplicate, dist::grid_duplicate, dist::collinear};
const char* name(dist d) {
  switch (d) {
    case dist::uniform:
      return "uniform";
    case dist::clustered:
      return "clustered";
    case dist::all_duplicate:
      return "all_duplicate";
    case dist::grid_duplicate:
      return "grid_duplicate";
    case dist::collinear:
      return "collinear";
  }
  return "?";
}

std::vector<double> make_points(dist d, std::int64_t n, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<double> p(std::size_t(3 * n));
  switch (d) {
    case dist::uniform:
      for (auto& v : p) v = u(rng);
      break;
    case dist::clustered: {
      const double c[4][3] = {{0.1, 0.1, 0.1}, {0.8, 0.2, 0.5}, {0.5, 0.9, 0.3}, {0.3, 0.6, 0.9}};
      std::normal_distribution<double> g(0.0, 1.0);
      for (std::int64_t i = 0; i < n; ++i) {
        const int k = int(rng() % 4);
        const double s = k == 3 ? 1e-6 : 0.02;  // one very tight cluster
        for (int a = 0; a < 3; ++a) p[std::size_t(3 * i + a)] = c[k][a] + s * g(rng);
      }
      break;
    }
    case dist::all_duplicate:
      for (std::int64_t i = 0; i < n; ++i) {
        p[std::size_t(3 * i)] = 0.3;
        p[std::size_t(3 * i + 1)] = -0.2;
        p[std::size_t(3 * i + 2)] = 0.7;
      }
      break;
    case dist::grid_duplicate:  // a 4x4x4 grid of integer points, each many times
      for (auto& v : p) v = double(rng() % 4);
      break;
    case dist::collinear:  // on a line, 50 distinct positions
      for (std::int64_t i = 0; i < n; ++i) {
        const double t = double(rng() % 50) / 50.0;
        p[std::size_t(3 * i)] = t;
        p[std::size_t(3 * i + 1)] = 2 * t;
        p[std::size_t(3 * i + 2)] = -t;
      }
      break;
  }
  return p;
}

// Queries: some of the points themselves (distance-0 ties), points of the
// grid (exact distance ties), uniform in a box around the data, far outside.
std::vector<double> make_queries(const std::vector<double>& pts, std::int64_t nq, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-0.5, 1.5);
  const std::int64_t n = std::int64_t(pts.size() / 3);
  std::vector<double> q(std::size_t(3 * nq));
  for (std::int64_t i = 0; i < nq; ++i) {
    double* x = &q[std::size_t(3 * i)];
    switch (i % 5) {
      case 0: {
        const std::int64_t j = std::int64_t(rng() % std::uint64_t(n));
        for (int a = 0; a < 3; ++a) x[a] = pts[std::size_t(3 * j + a)];
        break;
      }
      case 1:
        for (int a = 0; a < 3; ++a) x[a] = double(rng() % 5) - 0.5 * double(rng() % 2);
        break;
      case 2:
      case 3:
        for (int a = 0; a < 3; ++a) x[a] = u(rng) * 4.0 - 1.0;
        break;
      default:  // far outside the domain
        for (int a = 0; a < 3; ++a) x[a] = (rng() % 2 ? 1e4 : -3e3) + u(rng);
        break;
    }
  }
  return q;
}

// Points of distribution d and queries around them (make_queries), both
// shifted by offset (LiDAR-like coordinates far from the origin).
std::pair<std::vector<double>, std::vector<double>> shifted_points_and_queries(dist d, std::int64_t n, unsigned seed,
                                                                               std::int64_t nq, unsigned qseed,
                                                                               double offset) {
  auto p = make_points(d, n, seed);
  auto q = make_queries(p, nq, qseed);
  for (auto& v : p) v += offset;
  for (auto& v : q) v += offset;
  return {p, q};
}

// The cases of the packed-walk tests: every distribution, sizes around the
// bucket threshold (a root bucket at n <= 16, one record at 17), with and
// without a LiDAR-like offset; f(n, points, nq queries) under a trace.
template <class F>
void for_each_packed_case(unsigned seed, std::int64_t nq, unsigned qseed, F f) {
  for (dist d : all_dists)
    for (std::int64_t n : {1, 2, 15, 16, 17, 18, 33, 1000, 4000})
      for (double offset : {0.0, 6.5e6}) {
        SCOPED_TRACE(std::string(name(d)) + " n=" + std::to_string(n) + " offset=" + std::to_string(offset));
        const auto pq = shifted_points_and_queries(d, n, seed + unsigned(n), nq, qseed, offset);
        f(n, pq.first, pq.second);
      }
}

template <class T>
std::vector<T> cast(const std::vector<double>& v) {
  return std::vector<T>(v.begin(), v.end());
}

template <class T>
double d2_of(const T* p, const T* q) {
  const double dx = double(p[0]) - double(q[0]);
  const double dy = double(p[1]) - double(q[1]);
  const double dz = double(p[2]) - double(q[2]);
  return dx * dx + dy * dy + dz * dz;
}

// Per query: every point as (d2, index), sorted.
template <class T>
std::vector<std::vector<std::pair<double, index_t>>> brute_sorted(const std::vector<T>& pts, const std::vector<T>& qs) {
  const std::size_t n = pts.size() / 3, nq = qs.size() / 3;
  std::vector<std::vector<std::pair<double, index_t>>> all(nq);
  for (std::size_t q = 0; q < nq; ++q) {
    auto& row = all[q];
    row.resize(n);
    for (std::size_t i = 0; i < n; ++i) row[i] = {d2_of(&pts[3 * i], &qs[3 * q]), index_t(i)};
    std::sort(row.begin(), row.end());
  }
  return all;
}

template <class T>
bvh<T> build(const std::vector<T>& pts, int threads = 1, int bits = 63, bool ranges = false) {
  bvh_options opt;
  opt.morton_bits = bits;
  opt.keep_ranges = ranges;  // with ranges, k-NN scans small subtrees as buckets
  return build_bvh(cpu{threads}, point_source<T>{pts.data(), std::int64_t(pts.size() / 3)}, opt);
}

::testing::AssertionResult knn_matches(const knn_result& r,
                                       const std::vector<std::vector<std::pair<double, index_t>>>& brute,
                                       std::int64_t n, std::int64_t k, double ub) {
  const double bound2 = ub > 0 ? ub * ub : 0.0;
  const std::int64_t nq = std::int64_t(brute.size());
  if (r.nq != nq || r.k != k || r.distances.size() != std::size_t(nq * k) || r.indices.size() != std::size_t(nq * k))
    return ::testing::AssertionFailure() << "wrong shape";
  for (std::int64_t q = 0; q < nq; ++q)
    for (std::int64_t j = 0; j < k; ++j) {
      double de = inf;
      index_t ie = index_t(n);
      if (j < n && brute[std::size_t(q)][std::size_t(j)].first < bound2) {
        de = std::sqrt(brute[std::size_t(q)][std::size_t(j)].first);
        ie = brute[std::size_t(q)][std::size_t(j)].second;
      }
      const double dg = r.distances[std::size_t(q * k + j)];
      const index_t ig = r.indices[std::size_t(q * k + j)];
      if (!(dg == de) || ig != ie)
        return ::testing::AssertionFailure() << "query " << q << " neighbour " << j << ": got (" << dg << ", " << ig
                                             << "), expected (" << de << ", " << ie << ")";
    }
  return ::testing::AssertionSuccess();
}

bool same(const knn_result& a, const knn_result& b) {
  return a.nq == b.nq && a.k == b.k && std::equal(a.distances.begin(), a.distances.end(), b.distances.begin()) &&
         std::equal(a.indices.begin(), a.indices.end(), b.indices.begin());
}

bool same(const neighbor_lists& a, const neighbor_lists& b) {
  return a.offsets.size() == b.offsets.size() && a.indices.size() == b.indices.size() &&
         std::equal(a.offsets.begin(), a.offsets.end(), b.offsets.begin()) &&
         std::equal(a.indices.begin(), a.indices.end(), b.indices.begin());
}

template <class T>
std::vector<std::vector<index_t>> brute_ball(const std::vector<T>& pts, const std::vector<T>& qs,
                                             const std::vector<double>& r) {
  const std::size_t n = pts.size() / 3, nq = qs.size() / 3;
  std::vector<std::vector<index_t>> out(nq);
  for (std::size_t q = 0; q < nq; ++q) {
    const double rq = r.size() == 1 ? r[0] : r[q];
    for (std::size_t i = 0; i < n; ++i)
      if (d2_of(&pts[3 * i], &qs[3 * q]) <= rq * rq) out[q].push_back(index_t(i));
  }
  return out;
}

template <class T>
::testing::AssertionResult ball_matches(const cpu& exec, const bvh<T>& tree, const std::vector<T>& pts,
                                        const std::vector<T>& qs, const std::vector<double>& r) {
  const std::int64_t nq = std::int64_t(qs.size() / 3);
  const auto brute = brute_ball(pts, qs, r);
  const auto counts = radius_count(exec, tree, qs.data(), nq, r.data(), std::int64_t(r.size()));
  const auto sorted = radius_fill(exec, tree, qs.data(), nq, r.data(), std::int64_t(r.size()), true);
  const auto unsorted = radius_fill(exec, tree, qs.data(), nq, r.data(), std::int64_t(r.size()), false);
  if (counts.size() != std::size_t(nq) || sorted.offsets.size() != std::size_t(nq + 1) ||
      unsorted.offsets.size() != std::size_t(nq + 1))
    return ::testing::AssertionFailure() << "wrong shape";
  if (sorted.offsets[0] != 0 || unsorted.offsets[0] != 0) return ::testing::AssertionFailure() << "offsets[0] != 0";
  for (std::int64_t q = 0; q < nq; ++q) {
    const auto& e = brute[std::size_t(q)];
    const std::int64_t b = sorted.offsets[std::size_t(q)], en = sorted.offsets[std::size_t(q + 1)];
    if (counts[std::size_t(q)] != std::int64_t(e.size()) || en - b != std::int64_t(e.size()))
      return ::testing::AssertionFailure()
             << "query " << q << ": count " << counts[std::size_t(q)] << " / " << en - b << ", expected " << e.size();
    if (!std::equal(e.begin(), e.end(), sorted.indices.begin() + b))
      return ::testing::AssertionFailure() << "query " << q << ": sorted indices differ";
    if (unsorted.offsets[std::size_t(q)] != b || unsorted.offsets[std::size_t(q + 1)] != en)
      return ::testing::AssertionFailure() << "query " << q << ": unsorted offsets differ";
    std::vector<index_t> u(unsorted.indices.begin() + b, unsorted.indices.begin() + en);
    std::sort(u.begin(), u.end());
    if (u != e) return ::testing::AssertionFailure() << "query " << q << ": unsorted indices are not the same set";
  }
  return ::testing::AssertionSuccess();
}

template <class T>
std::vector<std::pair<index_t, index_t>> brute_pairs(const std::vector<T>& pts, double r) {
  const std::size_t n = pts.size() / 3;
  std::vector<std::pair<index_t, index_t>> out;
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t j = i + 1; j < n; ++j)
      if (d2_of(&pts[3 * i], &pts[3 * j]) <= r * r) out.push_back({index_t(i), index_t(j)});
  return out;
}

template <class T>
::testing::AssertionResult pairs_match(const buffer<index_t>& got, const std::vector<T>& pts, double r) {
  const auto e = brute_pairs(pts, r);
  if (got.size() != 2 * e.size())
    return ::testing::AssertionFailure() << got.size() / 2 << " pairs, expected " << e.size();
  for (std::size_t p = 0; p < e.size(); ++p)
    if (got[2 * p] != e[p].first || got[2 * p + 1] != e[p].second)
      return ::testing::AssertionFailure() << "pair " << p << ": got (" << got[2 * p] << ", " << got[2 * p + 1]
                                           << "), expected (" << e[p].first << ", " << e[p].second << ")";
  return ::testing::AssertionSuccess();
}

template <class T>
void knn_suite(dist d, std::int64_t n, int bits) {
  SCOPED_TRACE(std::string(name(d)) + " n=" + std::to_string(n) + " bits=" + std::to_string(bits) +
               (sizeof(T) == 4 ? " float" : " double"));
  const auto pts = cast<T>(make_points(d, n, 1234u + unsigned(n)));
  const std::int64_t nq = n >= 20000 ? 60 : 150;
  const auto qs = cast<T>(make_queries(make_points(d, n, 1234u + unsigned(n)), nq, 99u));
  const auto brute = brute_sorted(pts, qs);
  // k >= n on the large sets: the first 8 queries only. Each returns all n points through the same heap as at
  // n = 1000; the rest of the queries reached no further code (docs/decisions.md#test-time).
  const std::int64_t nq_all = n >= 20000 ? 8 : nq;
  std::remove_const_t<decltype(brute)> brute_head;
  if (nq_all < nq) brute_head.assign(brute.begin(), brute.begin() + nq_all);
  const auto& brute_all = nq_all < nq ? brute_head : brute;
  for (bool ranges : {false, true}) {
    const auto tree = build(pts, 1, bits, ranges);
    for (std::int64_t k : {std::int64_t(1), std::int64_t(2), std::int64_t(8), std::int64_t(32), std::int64_t(33), n,
                           n + 5})  // 32|33: the sorted-array | heap switch
      for (double ub : {inf, 1.0, 0.1, 0.0}) {
        SCOPED_TRACE("k=" + std::to_string(k) + " ub=" + std::to_string(ub) + (ranges ? " buckets" : ""));
        const auto r1 = knn(cpu{1}, tree, qs.data(), k >= n ? nq_all : nq, k, ub);
        EXPECT_TRUE(knn_matches(r1, k >= n ? brute_all : brute, n, k, ub));
        if (k <= 8) {
          EXPECT_TRUE(same(r1, knn(cpu{2}, tree, qs.data(), nq, k, ub)));
        }
      }
  }
}

}  // namespace

TEST(QueryKnn, MatchesBruteForceFloatAndDouble) {
  for (dist d : all_dists)
    for (std::int64_t n : {1, 2, 3, 17, 1000}) {
      knn_suite<float>(d, n, 63);
      knn_suite<double>(d, n, 63);
    }
}

TEST(QueryKnn, MatchesBruteForceLarge) {
  for (dist d : all_dists) knn_suite<float>(d, 20000, 63);
  knn_suite<double>(dist::uniform, 20000, 63);
  knn_suite<double>(dist::grid_duplicate, 20000, 30);
}

TEST(QueryKnn, ThirtyBitCodes) {
  for (dist d : all_dists) knn_suite<double>(d, 1000, 30);
}

// Many queries so that for_each really runs in parallel (it runs serially
// below 2048 items): results must be bit-identical for 1 and 2 threads.
TEST(QueryKnn, IdenticalForOneAndTwoThreads) {
  const auto pts = cast<float>(make_points(dist::clustered, 20000, 7u));
  const auto qs = cast<float>(make_queries(make_points(dist::clustered, 20000, 7u), 5000, 8u));
  const auto tree = build(pts, 2);
  for (std::int64_t k : {1, 8})
    for (double ub : {inf, 0.01}) {
      const auto a = knn(cpu{1}, tree, qs.data(), 5000, k, ub);
      const auto b = knn(cpu{2}, tree, qs.data(), 5000, k, ub);
      EXPECT_TRUE(same(a, b));
    }
  // and against brute force on a subset
  const std::vector<float> sub(qs.begin(), qs.begin() + 3 * 100);
  EXPECT_TRUE(knn_matches(knn(cpu{2}, tree, sub.data(), 100, 8), brute_sorted(pts, sub), 20000, 8, inf));
}

TEST(QueryKnn, TiesResolvedByLowerIndex) {
  // 7 points at the same distance 1 from the origin, plus duplicates.
  const std::vector<double> pts = {1, 0, 0, 0, 1, 0, 0, 0, 1, -1, 0, 0, 0, -1, 0, 0, 0, -1, 1, 0, 0, 5, 5, 5};
  const auto tree = build(pts);
  const double q[3] = {0, 0, 0};
  const auto r = knn(cpu{1}, tree, q, 1, 9);
  const index_t expect[9] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
  for (int j = 0; j < 9; ++j) EXPECT_EQ(r.indices[std::size_t(j)], expect[j]) << j;
  for (int j = 0; j < 7; ++j) EXPECT_EQ(r.distances[std::size_t(j)], 1.0);
  EXPECT_EQ(r.distances[8], inf);
  // distance_upper_bound is strict: ub = 1 excludes all of them.
  const auto s = knn(cpu{1}, tree, q, 1, 3, 1.0);
  for (int j = 0; j < 3; ++j) EXPECT_EQ(s.indices[std::size_t(j)], 8);
}

TEST(QueryKnn, NoQueriesGiveEmptyResults) {
  const auto pts = cast<float>(make_points(dist::uniform, 10, 1u));
  const auto tree = build(pts);
  const auto r = knn(cpu{2}, tree, static_cast<const float*>(nullptr), 0, 3);
  EXPECT_EQ(r.nq, 0);
  EXPECT_EQ(r.k, 3);
  EXPECT_TRUE(r.distances.empty());
  EXPECT_TRUE(r.indices.empty());
  const auto c = radius_count(cpu{2}, tree, static_cast<const float*>(nullptr), 0, 0.5);
  EXPECT_TRUE(c.empty());
  const auto l = radius_fill(cpu{2}, tree, static_cast<const float*>(nullptr), 0, 0.5);
  ASSERT_EQ(l.offsets.size(), 1u);
  EXPECT_EQ(l.offsets[0], 0);
  EXPECT_TRUE(l.indices.empty());
}

TEST(QueryRadius, MatchesBruteForce) {
  for (dist d : all_dists)
    for (std::int64_t n : {1, 2, 3, 17, 1000, 20000}) {
      SCOPED_TRACE(std::string(name(d)) + " n=" + std::to_string(n));
      const auto pd = make_points(d, n, 77u + unsigned(n));
      const std::int64_t nq = n >= 20000 ? 60 : 150;
      const auto qd = make_queries(pd, nq, 5u);
      std::mt19937_64 rng(3u);
      std::uniform_real_distribution<double> u(0.0, 0.3);
      std::vector<double> per_query(static_cast<std::size_t>(nq));
      for (auto& v : per_query) v = u(rng);
      per_query[0] = 0.0;
      for (int t = 0; t < 2; ++t) {
        const bool dbl = t == 1;
        if (n >= 20000 && dbl && d != dist::uniform) continue;
        const auto pf = cast<float>(pd), qf = cast<float>(qd);
        const auto tf = build(pf);
        const auto tdd = build(pd);
        const std::vector<std::vector<double>> radii = {{0.0}, {0.05}, {1.0}, {1e5}, per_query};
        for (const std::vector<double>& r : radii) {
          SCOPED_TRACE("r[0]=" + std::to_string(r[0]) + " nr=" + std::to_string(r.size()) +
                       (dbl ? " double" : " float"));
          if (r[0] >= 1e5 && n >= 20000) {  // all points: keep the output small
            const std::vector<double> q3(qd.begin(), qd.begin() + 9);
            const std::vector<double> r3 = r.size() == 1 ? r : std::vector<double>(r.begin(), r.begin() + 3);
            if (dbl) {
              EXPECT_TRUE(ball_matches(cpu{2}, tdd, pd, q3, r3));
            } else {
              EXPECT_TRUE(ball_matches(cpu{2}, tf, pf, cast<float>(q3), r3));
            }
            continue;
          }
          if (dbl) {
            EXPECT_TRUE(ball_matches(cpu{1}, tdd, pd, qd, r));
          } else {
            EXPECT_TRUE(ball_matches(cpu{1}, tf, pf, qf, r));
          }
        }
      }
    }
}

TEST(QueryRadius, BoundaryIsInclusive) {
  const std::vector<double> pts = {1, 0, 0, 0, 2, 0, 0, 0, 3, 0.5, 0, 0};
  const auto tree = build(pts);
  const double q[3] = {0, 0, 0};
  const auto l = radius_fill(cpu{1}, tree, q, 1, 2.0);
  ASSERT_EQ(l.offsets[1], 3);
  EXPECT_EQ(l.indices[0], 0);
  EXPECT_EQ(l.indices[1], 1);
  EXPECT_EQ(l.indices[2], 3);
}

TEST(QueryRadius, IdenticalForOneAndTwoThreads) {
  const auto pts = cast<double>(make_points(dist::grid_duplicate, 20000, 11u));
  const auto qs = cast<double>(make_queries(make_points(dist::uniform, 20000, 12u), 4000, 13u));
  const auto tree = build(pts, 2);
  std::vector<double> r(4000);
  for (std::size_t i = 0; i < r.size(); ++i) r[i] = 0.25 * double(i % 5);
  for (bool sorted : {true, false}) {
    const auto a = radius_fill(cpu{1}, tree, qs.data(), 4000, r.data(), 4000, sorted);
    const auto b = radius_fill(cpu{2}, tree, qs.data(), 4000, r.data(), 4000, sorted);
    EXPECT_TRUE(same(a, b)) << sorted;
  }
  const auto c1 = radius_count(cpu{1}, tree, qs.data(), 4000, r.data(), 4000);
  const auto c2 = radius_count(cpu{2}, tree, qs.data(), 4000, r.data(), 4000);
  EXPECT_TRUE(std::equal(c1.begin(), c1.end(), c2.begin()));
}

TEST(QueryPairs, MatchesBruteForce) {
  for (dist d : all_dists)
    for (std::int64_t n : {1, 2, 3, 17, 1000, 3000}) {
      SCOPED_TRACE(std::string(name(d)) + " n=" + std::to_string(n));
      const auto pd = make_points(d, n, 555u + unsigned(n));
      const auto pf = cast<float>(pd);
      const auto tf = build(pf);
      const auto tdd = build(pd);
      for (double r : {0.0, 0.02, 1.0, 10.0}) {
        SCOPED_TRACE("r=" + std::to_string(r));
        if (n >= 3000 && r >= 1.0 && d != dist::collinear) continue;  // millions of pairs
        if (n >= 3000 && d == dist::all_duplicate) continue;
        EXPECT_TRUE(pairs_match(pairs_within(cpu{1}, tf, r), pf, r));
        EXPECT_TRUE(pairs_match(pairs_within(cpu{1}, tdd, r), pd, r));
      }
    }
}

TEST(QueryPairs, IdenticalForOneAndTwoThreads) {
  auto pd = make_points(dist::uniform, 20000, 21u);
  for (std::size_t i = 0; i < 3 * 500; ++i) pd[i + 3 * 500] = pd[i];  // duplicates: ties
  const auto pts = cast<float>(pd);
  const auto tree = build(pts, 2);
  const auto a = pairs_within(cpu{1}, tree, 0.03);
  const auto b = pairs_within(cpu{2}, tree, 0.03);
  EXPECT_GT(a.size(), 0u);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_TRUE(std::equal(a.begin(), a.end(), b.begin()));
  for (std::size_t p = 0; p < a.size() / 2; ++p) {
    ASSERT_LT(a[2 * p], a[2 * p + 1]);
    if (p > 0) {
      ASSERT_TRUE(a[2 * p - 2] < a[2 * p] || (a[2 * p - 2] == a[2 * p] && a[2 * p - 1] < a[2 * p + 1]));
    }
  }
}

// The CPU's pairs_within (the broad phase over boxes grown by r/2, then the
// exact test) against the ball query per point that a GPU runs
// (pairs_within_with), on the inputs where growing boxes in T could go wrong:
// distances of exactly r (grid spacing r), r = 0 (duplicates only), r between
// two float ulps, coordinates near T's overflow and underflow, r so large that
// r * r is infinite, and the SIMD and scalar walks.
template <class T>
void expect_grown_matches_ball(const std::vector<T>& pts, double r, const std::string& what) {
  SCOPED_TRACE(what + " r=" + std::to_string(r));
  for (int threads : {1, 2}) {
    const auto tree = build(pts, threads);
    const auto ball = detail::pairs_within_with(cpu{threads}, tree, r);
    for (bool avx2 : {true, false}) {
      const auto grown = detail::pairs_within_grown(cpu{threads}, tree, r, avx2);
      ASSERT_EQ(grown.size(), ball.size()) << threads << " threads, avx2 " << avx2;
      EXPECT_TRUE(std::equal(grown.begin(), grown.end(), ball.begin())) << threads << " threads, avx2 " << avx2;
    }
  }
}

TEST(QueryPairs, GrownBoxesGiveTheBallQuerysPairs) {
  // r = 1 takes nearly every pair: 2,100 points there (half the pairs of 3,000; still above for_each's
  // serial cutoff of 2,048, so that 2 threads split the build).
  for (dist d : all_dists)
    for (double r : {0.0, 1e-9, 0.02, 0.3, 1.0}) {
      const auto pd = make_points(d, d == dist::all_duplicate ? 300 : r >= 1.0 ? 2100 : 3000, 77u);
      expect_grown_matches_ball(pd, r, name(d));
      expect_grown_matches_ball(cast<float>(pd), r, std::string(name(d)) + " float");
    }
  // A grid of spacing 0.25 (exact in binary): neighbours at exactly r, the
  // diagonals at r * sqrt(2), r * sqrt(3); r one ulp either side too.
  std::vector<double> grid;
  for (int x = 0; x < 12; ++x)
    for (int y = 0; y < 12; ++y)
      for (int z = 0; z < 12; ++z) grid.insert(grid.end(), {0.25 * x - 1, 0.25 * y + 3, 0.25 * z});
  for (double r :
       {0.25, std::nextafter(0.25, 0.0), std::nextafter(0.25, 1.0), 0.25 * std::sqrt(2.0), 0.25 * std::sqrt(3.0), 0.5})
    for (double scale : {1.0, 1e6, 1e-6, 1e30, 1e-30}) {
      std::vector<double> g(grid);
      for (auto& v : g) v *= scale;
      expect_grown_matches_ball(g, r * scale, "grid x" + std::to_string(scale));
      expect_grown_matches_ball(cast<float>(g), r * scale, "float grid x" + std::to_string(scale));
    }
  // Float points 2^20 apart by one ulp (0.125 at 1e6): r between ulps.
  std::vector<float> near;
  for (int i = 0; i < 400; ++i) {
    const float base = 1048576.0f + 0.125f * float(i % 20);
    near.insert(near.end(), {base, base - 0.125f * float(i / 20), 7.0f});
  }
  for (double r : {0.0, 0.1, 0.125, 0.13, 0.125 * std::sqrt(2.0), 1.0})
    expect_grown_matches_ball(near, r, "float ulps");
  // Pairs at exactly distance r (as computed) at random offsets, where x -+ r/2
  // rounds either way: the grown boxes' slack must keep every one.
  auto exact_pairs = [&](auto zero, double r, unsigned seed) {
    using T = decltype(zero);
    std::mt19937_64 g(seed);
    std::uniform_real_distribution<double> w(-1.0, 1.0);
    std::vector<T> p;
    for (int k = 0; p.size() < 3 * 600; ++k) {
      const T xa = T(w(g) * 1000), xb = T(double(xa) + r);
      if (double(xb) - double(xa) != r) continue;  // keep pairs whose computed distance is r exactly
      const T y = T(4 * r * k), z = T(0.5);
      p.insert(p.end(), {xa, y, z, xb, y, z});
    }
    return p;
  };
  for (double r : {0.3, 0.0625, 1.7, 12.3}) {
    expect_grown_matches_ball(exact_pairs(0.0, r, 9u), r, "exact-r pairs");
    const float rf = float(r);
    expect_grown_matches_ball(exact_pairs(0.0f, double(rf), 10u), double(rf), "float exact-r pairs");
  }
  // Near overflow: float points at +-3e38 (their grown boxes reach inf),
  // doubles at 1e300 with r = 1e300 (r * r = inf: every pair) and 1e150.
  std::vector<float> big;
  std::vector<double> huge, tiny;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int i = 0; i < 500; ++i)
    for (int a = 0; a < 3; ++a) {
      big.push_back(float(3e38 * u(rng)));
      huge.push_back(1e300 * u(rng));
      tiny.push_back(1e-300 * u(rng));  // squares underflow: d2 = 0 <= r2 for all of them
    }
  for (double r : {1e37, 1e38, 3e38, inf}) expect_grown_matches_ball(big, r, "float near overflow");
  for (double r : {1e150, 1e300, inf}) expect_grown_matches_ball(huge, r, "double near overflow");
  for (double r : {0.0, 1e-310, 1e-300, 1e-160, 1e-150}) expect_grown_matches_ball(tiny, r, "double near underflow");
}

namespace {
template <class F>
void expect_invalid(F f, const std::string& prefix) {
  try {
    f();
    ADD_FAILURE() << "no exception, expected one starting with '" << prefix << "'";
  } catch (const std::invalid_argument& e) {
    EXPECT_EQ(std::string(e.what()).rfind(prefix, 0), 0u) << e.what();
  }
}
}  // namespace

TEST(QueryErrors, BadInputThrowsNamingTheArgument) {
  const auto pts = cast<float>(make_points(dist::uniform, 50, 1u));
  const auto tree = build(pts);
  std::vector<float> q = {0.1f, 0.2f, 0.3f, 0.4f, 0.5f, 0.6f, 0.7f, 0.8f, 0.9f, 0.f, 0.f, 0.f};
  expect_invalid([&] { knn(cpu{1}, tree, q.data(), 4, 0); }, "k:");
  expect_invalid([&] { knn(cpu{1}, tree, q.data(), 4, -3); }, "k:");
  expect_invalid([&] { knn(cpu{1}, tree, q.data(), 4, 1, std::nan("")); }, "distance_upper_bound:");
  expect_invalid([&] { radius_count(cpu{1}, tree, q.data(), 4, -1.0); }, "r:");
  expect_invalid([&] { radius_fill(cpu{1}, tree, q.data(), 4, std::nan("")); }, "r:");
  expect_invalid([&] { pairs_within(cpu{1}, tree, -0.5); }, "r:");
  const double r3[3] = {0.1, 0.2, 0.3};
  expect_invalid([&] { radius_count(cpu{1}, tree, q.data(), 4, r3, 3); }, "r:");
  expect_invalid([&] { radius_fill(cpu{1}, tree, q.data(), 4, r3, 3); }, "r:");
  const double r4[4] = {0.1, 0.2, -0.3, 0.4};
  expect_invalid([&] { radius_fill(cpu{1}, tree, q.data(), 4, r4, 4); }, "r:");
  expect_invalid([&] { knn(cpu{-1}, tree, q.data(), 4, 1); }, "threads:");
  q[3 * 3 + 1] = std::numeric_limits<float>::quiet_NaN();
  for (auto f : {+[](const bvh<float>&t, const float*x) { knn(cpu{1}, t, x, 4, 2); },
                 +[](const bvh<float>&t, const float*x) { radius_count(cpu{1}, t, x, 4, 0.1); },
                 +[](const bvh<float>&t, const float*x) { radius_fill(cpu{1}, t, x, 4, 0.1); }})
    expect_invalid([&] { f(tree, q.data()); }, "x: query 3 has a NaN coordinate");
  bvh<float> empty;
  expect_invalid([&] { knn(cpu{1}, empty, q.data(), 1, 1); }, "tree:");
}

// --- broad phase: overlapping boxes ------------------------------------------

namespace {

template <class T>
std::vector<T> random_boxes(std::int64_t n, unsigned seed, std::vector<T>& hi, double size) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<T> lo(static_cast<std::size_t>(3 * n));
  hi.assign(static_cast<std::size_t>(3 * n), T(0));
  for (std::int64_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) {
      // coarse grid so that many boxes touch exactly; some degenerate (zero extent)
      const double c = std::floor(u(rng) * 64) / 64;
      const double e = (i % 7 == 0) ? 0.0 : std::floor(u(rng) * 4) / 64 * size;
      lo[std::size_t(3 * i + a)] = T(c);
      hi[std::size_t(3 * i + a)] = T(c + e);
    }
  return lo;
}

template <class T>
bool boxes_touch(const std::vector<T>& lo, const std::vector<T>& hi, std::size_t i, std::size_t j) {
  for (int a = 0; a < 3; ++a)
    if (lo[3 * i + a] > hi[3 * j + a] || lo[3 * j + a] > hi[3 * i + a]) return false;
  return true;
}

}  // namespace

TEST(QueryOverlap, PairsMatchBruteForce) {
  for (std::int64_t n : {1, 2, 3, 50, 1000, 3000})
    for (double size : {0.0, 1.0, 8.0}) {
      std::vector<float> hi;
      const auto lo = random_boxes<float>(n, unsigned(n) + 5, hi, size);
      const auto tree = build_bvh(cpu{1}, box_source<float>{lo.data(), hi.data(), n});
      std::vector<std::pair<index_t, index_t>> expect;
      for (std::size_t i = 0; i < std::size_t(n); ++i)
        for (std::size_t j = i + 1; j < std::size_t(n); ++j)
          if (boxes_touch(lo, hi, i, j)) expect.push_back({index_t(i), index_t(j)});
      for (int threads : {1, 2, 3}) {  // 3: bucket columns of a thread count that is no power of two
        const auto got = overlap_pairs(cpu{threads}, tree);
        ASSERT_EQ(got.size(), 2 * expect.size()) << "n=" << n << " size=" << size;
        for (std::size_t p = 0; p < expect.size(); ++p) {
          ASSERT_EQ(got[2 * p], expect[p].first);
          ASSERT_EQ(got[2 * p + 1], expect[p].second);
        }
      }
    }
}

// The count-then-fill broad phase (the GPU's shape, detail::overlap_pairs_counted)
// gives the one-pass CPU version's bytes.
TEST(QueryOverlap, CountedPairsEqualTheOnePassPairs) {
  for (std::int64_t n : {1, 2, 3, 50, 1000, 20000})
    for (double size : {0.0, 1.0, 8.0}) {
      std::vector<double> hi;
      const auto lo = random_boxes<double>(n, unsigned(n) + 9, hi, size);
      const auto tree = build_bvh(cpu{2}, box_source<double>{lo.data(), hi.data(), n});
      const auto one_pass = overlap_pairs(cpu{2}, tree);
      for (int threads : {1, 2}) {
        const auto counted = detail::overlap_pairs_counted(cpu{threads}, tree);
        ASSERT_EQ(std::vector<index_t>(counted.begin(), counted.end()),
                  std::vector<index_t>(one_pass.begin(), one_pass.end()))
            << "n=" << n << " size=" << size << " threads=" << threads;
      }
    }
}

// The bucketed broad phase (self_overlap_bucketed, leaf runs of at most
// overlap_bucket leaves tested all-against-all, run pairs of up to
// overlap_run_max leaves a side): sizes around both, so trees that are one
// bucket, a root with one or two bucket children, and deeper ones; float
// (the AVX2 and SSE2 paths on x86) and double (4 and 2 lanes), thread counts 1 and 2
// byte-identical, against brute force.
template <class T>
void check_pairs_brute(const std::vector<T>& lo, const std::vector<T>& hi, std::int64_t n, const char* what) {
  std::vector<index_t> expect;
  for (std::size_t i = 0; i < std::size_t(n); ++i)
    for (std::size_t j = i + 1; j < std::size_t(n); ++j)
      if (boxes_touch(lo, hi, i, j)) {
        expect.push_back(index_t(i));
        expect.push_back(index_t(j));
      }
  for (auto method : {bvh_method::apetrei, bvh_method::karras}) {
    bvh_options opt;
    opt.method = method;
    const auto tree = build_bvh(cpu{1}, box_source<T>{lo.data(), hi.data(), n}, opt);
    const auto one = overlap_pairs(cpu{1}, tree);
    const auto two = overlap_pairs(cpu{2}, tree);
    const auto wide = detail::overlap_pairs_keyed(cpu{2}, tree, true);  // 64-bit keys (n > 2M otherwise)
    // The SSE2 kernels (walk and row ranks) where the default took AVX2.
    const auto sse1 = detail::overlap_pairs_keyed(cpu{1}, tree, false, false);
    const auto sse2 = detail::overlap_pairs_keyed(cpu{2}, tree, true, false);
    ASSERT_EQ(std::vector<index_t>(one.begin(), one.end()), expect) << what << " n=" << n;
    ASSERT_EQ(std::vector<index_t>(two.begin(), two.end()), expect) << what << " n=" << n;
    ASSERT_EQ(std::vector<index_t>(wide.begin(), wide.end()), expect) << what << " n=" << n;
    ASSERT_EQ(std::vector<index_t>(sse1.begin(), sse1.end()), expect) << what << " n=" << n << " (SSE2)";
    ASSERT_EQ(std::vector<index_t>(sse2.begin(), sse2.end()), expect) << what << " n=" << n << " (SSE2, wide keys)";
  }
}

// Which kernels the broad phase's float walk takes on this CPU (the tests
// above check the AVX2 and SSE2 ones against brute force where both exist).
TEST(QueryOverlap, ReportsTheBroadPhaseKernels) {
#if ZORDER_CPU_AVX2
  std::printf("broad phase float kernels: %s\n",
              exec::cpu_has().avx2 ? "AVX2 (and SSE2 checked)" : "SSE2 (no AVX2 on this CPU)");
#elif ZORDER_HOST_SSE2
  std::printf("broad phase float kernels: SSE2 (AVX2 not compiled)\n");
#else
  std::printf("broad phase float kernels: scalar\n");
#endif
}

// Tight clusters: rows of every length from a few to well past the rank
// limit (pair_rank_row = 16; the AVX2 ranks take rows of up to 8 in one
// vector, up to 16 in two), runs whose filters keep most leaves.
TEST(QueryOverlap, BucketedPairsClustered) {
  std::mt19937 rng(17);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int per : {3, 6, 9, 13, 20}) {
    std::vector<float> lo, hi;
    for (int c = 0; c < 40; ++c) {
      const double cx = u(rng), cy = u(rng), cz = u(rng);
      for (int k = 0; k < per; ++k)
        for (int a = 0; a < 3; ++a) {
          const double x = (a == 0 ? cx : a == 1 ? cy : cz) + 0.01 * u(rng);
          lo.push_back(float(x));
          hi.push_back(float(x + 0.004 + 0.01 * u(rng)));
        }
    }
    check_pairs_brute(lo, hi, std::int64_t(lo.size() / 3), "clustered");
  }
}

TEST(QueryOverlap, BucketedPairsEverySizeFloatAndDouble) {
  // Every n up to 4 buckets + 3, then around 1.5 and 2 times overlap_run_max
  // (run pairs of up to overlap_run_max leaves a side).
  std::vector<std::int64_t> sizes;
  for (std::int64_t n = 1; n <= 4 * overlap_bucket + 3; ++n) sizes.push_back(n);
  for (std::int64_t d = -1; d <= 3; ++d) {
    sizes.push_back(3 * overlap_run_max / 2 + d);
    sizes.push_back(2 * overlap_run_max + d);
  }
  for (std::int64_t n : sizes)
    for (double size : {0.0, 2.0, 16.0}) {
      std::vector<float> hf;
      const auto lf = random_boxes<float>(n, unsigned(7 * n + 1), hf, size);
      check_pairs_brute(lf, hf, n, "float");
      std::vector<double> hd;
      const auto ld = random_boxes<double>(n, unsigned(7 * n + 2), hd, size);
      check_pairs_brute(ld, hd, n, "double");
    }
}

// All boxes identical: every pair overlaps, rows far longer than the rank
// sort's limit (pair_rank_row) take std::sort.
TEST(QueryOverlap, BucketedPairsAllBoxesIdentical) {
  for (std::int64_t n : {2, 17, 100, 700}) {
    const std::vector<float> lo(std::size_t(3 * n), 0.25f), hi(std::size_t(3 * n), 0.5f);
    check_pairs_brute(lo, hi, n, "identical");
    const std::vector<double> pl(std::size_t(3 * n), 1.0);  // identical points: zero-extent boxes that touch
    check_pairs_brute(pl, pl, n, "identical points");
  }
}

// Unit cubes on a grid, each touching its 26 neighbours at a face, edge or
// corner only (closed boxes), plus clusters of very unequal sizes.
TEST(QueryOverlap, BucketedPairsTouchingGridAndMixedSizes) {
  const int m = 9;
  std::vector<float> lo, hi;
  for (int x = 0; x < m; ++x)
    for (int y = 0; y < m; ++y)
      for (int z = 0; z < m; ++z)
        for (int a = 0; a < 3; ++a) {
          const int c = a == 0 ? x : a == 1 ? y : z;
          lo.push_back(float(c));
          hi.push_back(float(c + 1));
        }
  check_pairs_brute(lo, hi, std::int64_t(lo.size() / 3), "grid");
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<double> dl, dh;
  for (int i = 0; i < 2500; ++i) {
    const double e = i % 97 == 0 ? 0.5 : i % 5 == 0 ? 0.05 : 0.004;  // a few huge boxes over many small ones
    for (int a = 0; a < 3; ++a) {
      const double c = u(rng);
      dl.push_back(c);
      dh.push_back(c + e);
    }
  }
  check_pairs_brute(dl, dh, 2500, "mixed");
}

// The element functions directly: over all internal nodes the bucketed walk
// reports exactly the pairs the plain self-join does, each once, with
// pos_a < pos_b; and the ranges it derives from the layout contract match the
// leftmost/rightmost walks.
TEST(QueryOverlap, BucketedElementFunctionMatchesPlainSelfJoin) {
  for (std::int64_t n : {2, 5, 16, 17, 33, 400, 3000}) {
    std::vector<float> hi;
    const auto lo = random_boxes<float>(n, unsigned(n) + 99, hi, 4.0);
    const auto tree = build_bvh(cpu{2}, box_source<float>{lo.data(), hi.data(), n});
    const tree_view<float> t = detail::view_of(tree);
    std::vector<float> soa(std::size_t(6 * leaf_soa_stride(n)));
    for (std::int64_t p = 0; p < leaf_soa_stride(n); ++p) fill_leaf_soa(t, p, soa.data(), leaf_soa_stride(n));
    const leaf_soa<float> s{soa.data(), leaf_soa_stride(n)};
#if ZORDER_CPU_AVX2
    const leaf_soa<float> s8{soa.data(), leaf_soa_stride(n), exec::cpu_has().avx2};
#else
    const leaf_soa<float> s8 = s;
#endif
    struct collect {
      std::vector<std::pair<std::int64_t, std::int64_t>>* out;
      void operator()(std::int64_t a, std::int64_t b) const { out->push_back({a, b}); }
    };
    std::vector<std::pair<std::int64_t, std::int64_t>> plain, bucketed, bucketed8;
    collect cp{&plain}, cb{&bucketed}, cb8{&bucketed8};
    for (std::int64_t i = 0; i < n - 1; ++i) {
      self_overlap_node(t, i, cp);
      self_overlap_bucketed(t, s, i, cb);
      self_overlap_bucketed(t, s8, i, cb8);  // AVX2 kernels where the CPU has them: same pairs, same order
      std::int64_t f, l;
      detail::internal_range(t, i, f, l);
      ASSERT_EQ(f, detail::first_leaf(t, i));
      ASSERT_EQ(l, detail::last_leaf(t, i));
      ASSERT_EQ(detail::split_of(t, i), detail::last_leaf(t, t.children[2 * i]));
    }
    ASSERT_EQ(bucketed8, bucketed) << "n=" << n;
    for (const auto& p : bucketed) ASSERT_LT(p.first, p.second);
    for (auto& p : plain)
      if (p.first > p.second) std::swap(p.first, p.second);
    std::sort(plain.begin(), plain.end());
    std::sort(bucketed.begin(), bucketed.end());
    ASSERT_TRUE(std::adjacent_find(bucketed.begin(), bucketed.end()) == bucketed.end()) << "a pair twice, n=" << n;
    ASSERT_EQ(bucketed, plain) << "n=" << n;
  }
}

TEST(QueryOverlap, QueryBoxesMatchBruteForce) {
  const std::int64_t n = 4000, nq = 300;
  std::vector<double> hi, qhi;
  const auto lo = random_boxes<double>(n, 11, hi, 2.0);
  const auto qlo = random_boxes<double>(nq, 12, qhi, 6.0);
  const auto tree = build_bvh(cpu{2}, box_source<double>{lo.data(), hi.data(), n});
  const auto got = boxes_fill(cpu{2}, tree, qlo.data(), qhi.data(), nq, true);
  for (std::int64_t q = 0; q < nq; ++q) {
    std::vector<index_t> expect;
    for (std::int64_t i = 0; i < n; ++i) {
      bool touch = true;
      for (int a = 0; a < 3; ++a)
        touch = touch && lo[std::size_t(3 * i + a)] <= qhi[std::size_t(3 * q + a)] &&
                qlo[std::size_t(3 * q + a)] <= hi[std::size_t(3 * i + a)];
      if (touch) expect.push_back(index_t(i));
    }
    ASSERT_EQ(std::vector<index_t>(got.indices.begin() + got.offsets[q], got.indices.begin() + got.offsets[q + 1]),
              expect)
        << "query " << q;
  }
  std::vector<double> bad_lo(qlo.begin(), qlo.begin() + 3), bad_hi(qhi.begin(), qhi.begin() + 3);
  bad_lo[1] = bad_hi[1] + 1;
  EXPECT_THROW(boxes_fill(cpu{}, tree, bad_lo.data(), bad_hi.data(), 1), std::invalid_argument);
  // The first bad box is named, and what is wrong with it (by axis: NaN lower, NaN upper, lower > upper).
  std::vector<double> lo5(qlo.begin(), qlo.begin() + 15), hi5(qhi.begin(), qhi.begin() + 15);
  lo5[3 * 3 + 2] = hi5[3 * 3 + 2] + 1;                        // box 3, axis 2: lower > upper
  hi5[3 * 3 + 1] = std::numeric_limits<double>::quiet_NaN();  // box 3, axis 1: NaN upper (reported first)
  lo5[3 * 4] = std::numeric_limits<double>::quiet_NaN();      // box 4: later, not reported
  auto message = [&](std::int64_t m) {
    try {
      boxes_fill(cpu{2}, tree, lo5.data(), hi5.data(), m);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(message(5), "upper: query box 3 has a NaN coordinate");
  EXPECT_EQ(message(3), "no error");
  hi5[3 * 3 + 1] = qhi[3 * 3 + 1];
  EXPECT_EQ(message(5), "lower/upper: query box 3 has lower > upper");
  lo5[3 * 3 + 2] = qlo[3 * 3 + 2];
  EXPECT_EQ(message(5), "lower: query box 4 has a NaN coordinate");
}

// k-NN over a BVH of boxes: the distance to a leaf is the distance to its box.
TEST(QueryKnn, BoxLeavesUseTheDistanceToTheBox) {
  const std::int64_t n = 2000, nq = 200, k = 5;
  std::vector<double> hi;
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<double> lo(3 * n);
  hi.resize(3 * n);
  for (std::int64_t i = 0; i < 3 * n; ++i) lo[i] = u(rng), hi[i] = lo[i] + 0.05 * u(rng);
  std::vector<double> q(3 * nq);
  for (auto& x : q) x = 1.2 * u(rng) - 0.1;
  for (bool ranges : {false, true}) {
    bvh_options o;
    o.keep_ranges = ranges;
    const auto tree = build_bvh(cpu{2}, box_source<double>{lo.data(), hi.data(), n}, o);
    EXPECT_FALSE(tree.point_leaves);
    const auto r = knn(cpu{2}, tree, q.data(), nq, k);
    for (std::int64_t j = 0; j < nq; ++j) {
      std::vector<std::pair<double, index_t>> all;
      for (std::int64_t i = 0; i < n; ++i) {
        double d2 = 0;
        for (int a = 0; a < 3; ++a) {
          const double d = std::max({lo[3 * i + a] - q[3 * j + a], q[3 * j + a] - hi[3 * i + a], 0.0});
          d2 += d * d;
        }
        all.push_back({d2, index_t(i)});
      }
      std::sort(all.begin(), all.end());
      for (std::int64_t m = 0; m < k; ++m) {
        ASSERT_EQ(r.indices[j * k + m], all[m].second) << "query " << j << " rank " << m;
        ASSERT_DOUBLE_EQ(r.distances[j * k + m], std::sqrt(all[m].first));
      }
    }
    EXPECT_THROW(pairs_within(cpu{}, tree, 0.1), std::invalid_argument);
  }
}

// The packed k-NN tree (trees with node ranges, traverse.hpp knn_pack_node)
// must give the very bytes of the unpacked traversal: the same tree built
// without ranges is queried by knn_search on the tree itself. Sizes around
// the bucket threshold (a root bucket at n <= 16, one record at 17), large
// coordinate offsets (LiDAR-like: where float boxes would be coarse), float
// and double, 1 and 2 threads over enough queries to run in parallel.
TEST(QueryKnn, PackedTreeMatchesUnpackedBitForBit) {
  for_each_packed_case(77u, 2500, 5u, [](std::int64_t, const std::vector<double>& p, const std::vector<double>& q) {
    const auto pf = cast<float>(p);
    const auto qf = cast<float>(q);
    const auto plain_d = build(p), packed_d = build(p, 1, 63, true);
    const auto plain_f = build(pf), packed_f = build(pf, 1, 63, true);
    for (std::int64_t k : {1, 8, 40}) {  // 40: the heap form of the candidates
      const auto want_d = knn(cpu{1}, plain_d, q.data(), 2500, k);
      EXPECT_TRUE(same(want_d, knn(cpu{2}, packed_d, q.data(), 2500, k)));
      const auto want_f = knn(cpu{1}, plain_f, qf.data(), 2500, k);
      EXPECT_TRUE(same(want_f, knn(cpu{k == 8 ? 1 : 2}, packed_f, qf.data(), 2500, k)));
    }
    // and a distance bound that cuts through the buckets
    const auto want = knn(cpu{1}, plain_d, q.data(), 2500, 8, 0.05);
    EXPECT_TRUE(same(want, knn(cpu{2}, packed_d, q.data(), 2500, 8, 0.05)));
  });
}

// The CPU's radius queries on a tree with node ranges walk the packed
// records (ball_search_packed) and fill each query's list in one walk:
// every count, offset and index (sorted and in traversal order) must be the
// node-by-node walk's and the two-pass fill's (radius_fill_with, a GPU's
// shape), for bucket-sized and larger trees, radii that take whole subtrees
// and none, per-query radii, float and double, coordinates far from the
// origin, and 1 vs 2 threads; and brute force's.
TEST(QueryRadius, PackedOnePassMatchesNodeWalkAndTwoPasses) {
  for_each_packed_case(31u, 700, 6u, [](std::int64_t n, const std::vector<double>& p, const std::vector<double>& q) {
    std::vector<double> rs(700);
    for (std::size_t i = 0; i < rs.size(); ++i) rs[i] = 0.05 * double(i % 7) * (i % 3 == 0 ? 10 : 1);
    auto check = [&](const auto& pts, const auto& qs) {
      using T = std::decay_t<decltype(pts[0])>;
      const auto plain = build(pts), packed = build(pts, 1, 63, true);
      for (const std::vector<double>& r : {std::vector<double>{0.0}, std::vector<double>{0.15}, rs}) {
        const std::int64_t nr = std::int64_t(r.size());
        const auto c0 = radius_count(cpu{1}, plain, qs.data(), 700, r.data(), nr);
        const auto c1 = radius_count(cpu{2}, packed, qs.data(), 700, r.data(), nr);
        EXPECT_TRUE(std::equal(c0.begin(), c0.end(), c1.begin()));
        for (bool sorted : {true, false}) {
          const auto want =
              detail::radius_fill_with(cpu{1}, plain, qs.data(), 700, r.data(), nr, sorted, detail::box_leaves<T>{});
          EXPECT_TRUE(same(want, radius_fill(cpu{1}, plain, qs.data(), 700, r.data(), nr, sorted))) << sorted;
          EXPECT_TRUE(same(want, radius_fill(cpu{2}, plain, qs.data(), 700, r.data(), nr, sorted))) << sorted;
          EXPECT_TRUE(same(want, radius_fill(cpu{1}, packed, qs.data(), 700, r.data(), nr, sorted))) << sorted;
          EXPECT_TRUE(same(want, radius_fill(cpu{2}, packed, qs.data(), 700, r.data(), nr, sorted))) << sorted;
        }
        if (n <= 1000) {
          EXPECT_TRUE(ball_matches(cpu{2}, packed, pts, qs, r));
        }
      }
    };
    check(p, q);
    check(cast<float>(p), cast<float>(q));
  });
}

// knn_search_packed keeps the candidates of k <= knn_small_max in an unsorted
// buffer with the slot of the worst (knn_small_set), else in knn_heap (sorted
// up to 32, a heap above): every k across both switches, odd and even
// capacities (the SSE2 max pads odd ones), k >= n, distance bounds, point sets
// full of exact ties at the k-th distance (duplicates, grids, a line), the
// points themselves as queries (the benchmarks' case) and other queries,
// against brute force, the unpacked tree, and 1 vs 2 threads bit for bit.
TEST(QueryKnn, SmallCandidateSetEveryKMatchesBruteForceAndUnpacked) {
  for (dist d : all_dists)
    for (std::int64_t n : {3, 16, 17, 40, 2000}) {
      SCOPED_TRACE(std::string(name(d)) + " n=" + std::to_string(n));
      const auto p = make_points(d, n, 901u + unsigned(n));
      auto q = make_queries(p, 150, 17u);
      q.insert(q.end(), p.begin(), p.begin() + std::min<std::ptrdiff_t>(3 * 150, std::ptrdiff_t(p.size())));
      const std::int64_t nq = std::int64_t(q.size() / 3);
      const auto brute = brute_sorted(p, q);
      const auto plain = build(p), packed = build(p, 2, 63, true);
      std::vector<std::int64_t> ks;
      for (std::int64_t k = 1; k <= 18; ++k) ks.push_back(k);
      for (std::int64_t k : {31, 32, 33, 40}) ks.push_back(k);
      ks.push_back(n), ks.push_back(n + 3);
      for (std::int64_t k : ks)
        for (double ub : {inf, 0.3, 0.02}) {
          SCOPED_TRACE("k=" + std::to_string(k) + " ub=" + std::to_string(ub));
          const auto r1 = knn(cpu{1}, packed, q.data(), nq, k, ub);
          EXPECT_TRUE(knn_matches(r1, brute, n, k, ub));
          EXPECT_TRUE(same(r1, knn(cpu{2}, packed, q.data(), nq, k, ub)));
          EXPECT_TRUE(same(r1, knn(cpu{1}, plain, q.data(), nq, k, ub)));
        }
    }
}

// The candidate sets directly: offers with many equal distances in random
// order (the worst is replaced only by a strictly better (d2, index)), every
// capacity of the small set, the same rows as sorting everything.
TEST(QueryKnn, CandidateSetsKeepTheBestByDistanceThenIndex) {
  std::mt19937_64 rng(42u);
  for (std::int64_t cap = 1; cap <= 40; ++cap)
    for (int trial = 0; trial < 200; ++trial) {
      const std::int64_t n = 1 + std::int64_t(rng() % 60);
      std::vector<std::pair<double, index_t>> all;
      std::vector<index_t> perm(static_cast<std::size_t>(n));
      for (std::int64_t i = 0; i < n; ++i) perm[std::size_t(i)] = index_t(i);
      std::shuffle(perm.begin(), perm.end(), rng);
      const double bound2 = trial % 3 == 0 ? 4.0 : inf;
      for (std::int64_t i = 0; i < n; ++i) all.push_back({double(rng() % (trial % 2 ? 3 : 7)), perm[std::size_t(i)]});
      const std::int64_t c = std::min(cap, n);
      std::vector<double> want_d, got_d(static_cast<std::size_t>(c)), heap_d(static_cast<std::size_t>(c));
      std::vector<index_t> want_i, got_i(static_cast<std::size_t>(c)), heap_i(static_cast<std::size_t>(c));
      auto sorted = all;
      std::sort(sorted.begin(), sorted.end());
      for (const auto& e : sorted)
        if (e.first < bound2 && std::int64_t(want_d.size()) < c) want_d.push_back(e.first), want_i.push_back(e.second);
      detail::knn_heap_set h(heap_d.data(), heap_i.data(), c, bound2);
      for (const auto& e : all)
        if (h.viable(e.first)) h.offer(e.first, e.second);
      const std::int64_t mh = h.finish(heap_d.data(), heap_i.data());
      ASSERT_EQ(mh, std::int64_t(want_d.size()));
      for (std::int64_t j = 0; j < mh; ++j) {
        EXPECT_EQ(heap_d[std::size_t(j)], want_d[std::size_t(j)]);
        EXPECT_EQ(heap_i[std::size_t(j)], want_i[std::size_t(j)]) << "cap " << cap << " trial " << trial;
      }
      auto check_small = [&](auto& s) {
        for (const auto& e : all)
          if (s.viable(e.first)) s.offer(e.first, e.second);
        const std::int64_t ms = s.finish(got_d.data(), got_i.data());
        ASSERT_EQ(ms, std::int64_t(want_d.size()));
        for (std::int64_t j = 0; j < ms; ++j) {
          EXPECT_EQ(got_d[std::size_t(j)], want_d[std::size_t(j)]);
          EXPECT_EQ(got_i[std::size_t(j)], want_i[std::size_t(j)]) << "cap " << cap << " trial " << trial;
        }
      };
      if (c <= 8) {
        detail::knn_small_set<8> s8(c, bound2);
        check_small(s8);
      }
      if (c <= 16) {
        detail::knn_small_set<16> s16(c, bound2);
        check_small(s16);
      }
    }
}

// The packed records hold each expanded node's children (their boxes, and the
// record or bucket of each), and knn_pack_dist2's SSE2 lanes compute exactly
// box_dist2 of the children's boxes (queries at infinity included).
TEST(QueryKnn, PackedRecordsMirrorTheTree) {
  const auto p = make_points(dist::clustered, 3000, 4u);
  const auto tree = build(p, 2, 63, true);
  const tree_view<double> t = detail::view_of(tree);
  const auto pack = detail::make_knn_pack(cpu{2}, t);
  auto q = make_queries(p, 40, 6u);
  for (double v : {inf, -inf}) q.insert(q.end(), {v, 0.5, v});
  std::int64_t records = 0;
  // walk the tree from the root in the record numbering (records are in node
  // order: the k-th expanded node is record k)
  for (std::int64_t i = 0; i < tree.n - 1; ++i) {
    if (tree.range_last[i] - tree.range_first[i] < knn_bucket) continue;
    ASSERT_LT(records, std::int64_t(pack.size()));
    const auto& r = pack[std::size_t(records++)];
    for (int s = 0; s < 2; ++s) {
      const std::int64_t c = tree.children[2 * i + s];
      const bool expanded = c < tree.n - 1 && tree.range_last[c] - tree.range_first[c] >= knn_bucket;
      EXPECT_EQ(r.ref[s] >= 0, expanded) << "node " << i;
      const std::int64_t first = c >= tree.n - 1 ? c - (tree.n - 1) : tree.range_first[c];
      if (!expanded) {
        EXPECT_EQ(~r.ref[s], s == 0 ? first : r.mid);
      }
    }
    EXPECT_EQ(r.last, tree.range_last[i]);
    for (std::size_t j = 0; j < q.size() / 3; ++j) {
      const vec3<double> x{q[3 * j], q[3 * j + 1], q[3 * j + 2]};
      double got[2];
      knn_pack_dist2(r, x, got);
      for (int s = 0; s < 2; ++s) EXPECT_EQ(got[s], detail::box_dist2(t, tree.children[2 * i + s], x));
    }
  }
  EXPECT_EQ(records, std::int64_t(pack.size()));
}

// Triangle leaves through the packed tree (a triangle BVH with node ranges):
// the same bytes as the unpacked traversal, which test_rays_nearest.py checks
// against brute force.
TEST(QueryKnn, PackedTreeOverTrianglesMatchesUnpacked) {
  std::mt19937 rng(12);
  const auto v = make_points(dist::uniform, 2000, 3u);
  std::vector<index_t> f(3 * 5000);
  for (std::size_t i = 0; i < f.size(); i += 3) {  // small triangles: a vertex and two near it in index
    const index_t a = index_t(rng() % 1990);
    f[i] = a, f[i + 1] = index_t(a + 1 + rng() % 5), f[i + 2] = index_t(a + 1 + rng() % 9);
  }
  const triangle_source<double> mesh{v.data(), f.data(), 5000, 2000};
  const auto q = make_queries(v, 3000, 9u);
  bvh_options plain, ranged;
  ranged.keep_ranges = true;
  const auto a = build_bvh(cpu{1}, mesh, plain), b = build_bvh(cpu{2}, mesh, ranged);
  for (std::int64_t k : {1, 8})
    EXPECT_TRUE(same(knn(cpu{1}, a, mesh, q.data(), 3000, k), knn(cpu{2}, b, mesh, q.data(), 3000, k)));
}
