// k-d tree build and kNN (k = 8, the points themselves as queries) against
// nanoflann (Debian libnanoflann-dev) in the same process, at threads 1..nproc.
// nanoflann's build is single-threaded; its queries run in an OpenMP loop with
// the same thread count as zorder's. Best and median of R rounds after a
// warm-up, variants interleaved per round. Usage: bench_kdtree <points.f64> [R]
// (<points.f64>: N x 3 float64, raw little-endian, as bench/run_all.sh writes).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <nanoflann.hpp>

#include "mesh_io.hpp"
#include "zorder/kdtree.hpp"
#include "zorder/query.hpp"

namespace {

struct cloud {
  const std::vector<double>* p;
  std::size_t kdtree_get_point_count() const { return p->size() / 3; }
  double kdtree_get_pt(std::size_t i, std::size_t d) const { return (*p)[3 * i + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const { return false; }
};
using nf_tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, cloud>, cloud, 3, std::uint32_t>;

double ms(std::chrono::steady_clock::time_point a) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - a).count();
}

struct stat {
  std::vector<double> v;
  double best() const { return *std::min_element(v.begin(), v.end()); }
  double median() const {
    auto s = v;
    std::sort(s.begin(), s.end());
    return s[s.size() / 2];
  }
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s <points.f64> [rounds]\n", argv[0]);
    return 2;
  }
  const std::vector<double> pts = bench::read_raw<double>(argv[1]);
  const int rounds = argc > 2 ? std::atoi(argv[2]) : 5;
  const std::int64_t n = std::int64_t(pts.size() / 3);
  const int k = 8;
  const int maxt = zorder::exec::thread_count(zorder::cpu{});
  std::printf("%s: %lld points, k = %d, best/median of %d rounds\n", argv[1], (long long)n, k, rounds);
  std::printf("threads  zorder build  nanoflann build  ratio | zorder kNN  nanoflann kNN  ratio | zorder Mq/s\n");
  const cloud c{&pts};
  for (int t = 1; t <= maxt; ++t) {
    stat zb, nb, zq, nq;
    for (int r = -1; r < rounds; ++r) {  // r = -1: warm-up
      auto t0 = std::chrono::steady_clock::now();
      const auto kd = zorder::build_kdtree(zorder::cpu{t}, zorder::point_source<double>{pts.data(), n});
      const double zbuild = ms(t0);
      t0 = std::chrono::steady_clock::now();
      const auto res = zorder::knn(zorder::cpu{t}, kd.tree, pts.data(), n, k);
      const double zknn = ms(t0);

      t0 = std::chrono::steady_clock::now();
      nf_tree nf(3, c, nanoflann::KDTreeSingleIndexAdaptorParams(10));
      nf.buildIndex();
      const double nbuild = ms(t0);
      std::vector<std::uint32_t> idx(std::size_t(n) * k);
      std::vector<double> d2(std::size_t(n) * k);
      t0 = std::chrono::steady_clock::now();
#pragma omp parallel for num_threads(t) schedule(static)
      for (std::int64_t q = 0; q < n; ++q)
        nf.knnSearch(&pts[3 * q], k, &idx[std::size_t(q) * k], &d2[std::size_t(q) * k]);
      const double nknn = ms(t0);
      // Same neighbour distances (indices may differ on ties).
      for (std::int64_t q = 0; q < n; q += 997)
        for (int j = 0; j < k; ++j) {
          const double a = res.distances[std::size_t(q) * k + j], b = std::sqrt(d2[std::size_t(q) * k + j]);
          if (std::abs(a - b) > 1e-9 * std::max(1.0, b)) {
            std::printf("MISMATCH query %lld rank %d: zorder %.17g nanoflann %.17g\n", (long long)q, j, a, b);
            return 1;
          }
        }
      if (r >= 0) {
        zb.v.push_back(zbuild);
        nb.v.push_back(nbuild);
        zq.v.push_back(zknn);
        nq.v.push_back(nknn);
      }
    }
    std::printf("%7d  %6.1f/%6.1f  %7.1f/%7.1f  %5.2f | %6.0f/%6.0f  %6.0f/%6.0f  %5.2f | %6.2f\n", t, zb.best(),
                zb.median(), nb.best(), nb.median(), zb.best() / nb.best(), zq.best(), zq.median(), nq.best(),
                nq.median(), zq.best() / nq.best(), n / zq.best() / 1e3);
  }
}
