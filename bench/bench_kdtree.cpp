// k-d tree build and kNN (k = 8, the points themselves as queries) against
// nanoflann (Debian libnanoflann-dev) in the same process, at threads 1..nproc.
// nanoflann's build is single-threaded; its queries run in an OpenMP loop with
// the same thread count as zorder's. Best and median of R rounds after a
// warm-up, variants interleaved per round. Usage: bench_kdtree <points.f64> [R]
// (<points.f64>: N x 3 float64, raw little-endian, as bench/run_all.sh writes).
#include <cstdio>
#include <cstdlib>
#include <vector>

#define BENCH_WITH_NANOFLANN
#include "bench_common.hpp"
#include "mesh_io.hpp"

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
  for (int t = 1; t <= maxt; ++t) {
    bench::stat zb, nb, zq, nq;
    for (int r = -1; r < rounds; ++r) {  // r = -1: warm-up
      bench::knn_times tm;
      if (!bench::knn_round(pts, t, k, tm)) return 1;
      if (r >= 0) {
        zb.v.push_back(tm.zbuild);
        nb.v.push_back(tm.nbuild);
        zq.v.push_back(tm.zknn);
        nq.v.push_back(tm.nknn);
      }
    }
    std::printf("%7d  %6.1f/%6.1f  %7.1f/%7.1f  %5.2f | %6.0f/%6.0f  %6.0f/%6.0f  %5.2f | %6.2f\n", t, zb.best(),
                zb.median(), nb.best(), nb.median(), zb.best() / nb.best(), zq.best(), zq.median(), nq.best(),
                nq.median(), zq.best() / nq.best(), n / zq.best() / 1e3);
  }
}
