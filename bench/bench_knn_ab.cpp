// kNN (k = 8, every point queries its neighbours, float64) side by side in one
// process: zorder's knn ("new": the packed tree with the small candidate
// set), the packed body before it ("packed", copied here), the unpacked
// knn_row path the packed tree replaced on k-d trees ("old", copied here), and
// nanoflann 1.4 (leaf size 10, OpenMP query loop). One k-d tree per thread count, variants interleaved
// per round after a warm-up; old, packed and new are checked bit-identical, nanoflann's
// distances equal. Prints best / median wall ms, process CPU ms per variant,
// the other tenants' load, and leaf distances per query.
// Usage: bench_knn_ab <points.f64 | mesh.vertices.f32> [rounds]
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <string>
#include <vector>

#define BENCH_WITH_NANOFLANN
#include "bench_common.hpp"
#include "machine_load.hpp"
#include "mesh_io.hpp"

namespace {

double cpu_ms() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// The k-d tree kNN body before the packed tree: knn_row on the tree itself.
zorder::knn_result old_knn(int threads, const zorder::bvh<double>& tree, const double* x, std::int64_t nq, int k) {
  zorder::knn_result res;
  res.nq = nq;
  res.k = k;
  res.distances = zorder::buffer<double>(std::size_t(nq * k));
  res.indices = zorder::buffer<zorder::index_t>(std::size_t(nq * k));
  const zorder::tree_view<double> t = zorder::detail::view_of(tree);
  double* dist = res.distances.data();
  zorder::index_t* idx = res.indices.data();
  zorder::exec::for_each_uneven(zorder::cpu{threads}, nq, [&](std::int64_t q) {
    const zorder::vec3<double> p = zorder::detail::query_point(x, q);
    zorder::knn_row(t, p, k, INFINITY, dist + q * k, idx + q * k, zorder::leaf_box_dist<double>{&t, p});
  });
  return res;
}

// The packed-tree body before the small candidate set (the sorted insertion
// of knn_heap, the threshold re-read from the candidates): "packed" below.
template <class T, class LeafDist, class Stats = zorder::knn_no_stats>
std::int64_t prev_packed_search(const zorder::knn_pack_view<T>& pk, const zorder::vec3<double>& q, std::int64_t k,
                                         double bound2, double* d2, zorder::index_t* idx, const LeafDist& leaf,
                                         Stats stats_in = {}, Stats* stats_out = nullptr) {
  Stats stats = stats_in;
  const zorder::tree_view<T>& t = pk.t;
  const std::int64_t n = t.n;
  zorder::detail::knn_heap h{d2, idx, k < n ? k : n, 0, bound2};
  if (h.capacity <= 0) return 0;
  if (!h.viable(n == 1 ? leaf(0) : zorder::detail::box_dist2(t, 0, q))) return 0;
  // Current item: a record (ref >= 0) or the bucket [~ref, last].
  zorder::index_t ref = pk.nodes ? 0 : ~zorder::index_t(0);
  zorder::index_t last = zorder::index_t(n - 1);
  // The packed tree is a subtree of the radix tree, so the depth bound of
  // zorder::traverse_stack_size holds (one entry per record on the path).
  zorder::index_t stack_ref[zorder::traverse_stack_size];
  zorder::index_t stack_last[zorder::traverse_stack_size];
  double stack_d2[zorder::traverse_stack_size];
  int sp = 0;
  auto pop = [&]() {
    while (sp > 0) {
      --sp;
      if (h.viable(stack_d2[sp])) {
        ref = stack_ref[sp];
        last = stack_last[sp];
        return true;
      }
    }
    return false;
  };
  for (;;) {
    if (ref < 0) {
      stats.bucket();
      for (std::int64_t p = ~ref; p <= last; ++p) h.offer(leaf(p), t.order[p]);
      if (!pop()) break;
      continue;
    }
    stats.record();
    const zorder::knn_pack_node<T>& r = pk.nodes[ref];
    double dc[2];
    zorder::knn_pack_dist2(r, q, dc);
    const zorder::index_t cref[2] = {r.ref[0], r.ref[1]};
    const zorder::index_t clast[2] = {zorder::index_t(r.mid - 1), r.last};
    const bool go0 = h.viable(dc[0]), go1 = h.viable(dc[1]);
    if (go0 && go1) {
      const int near = dc[1] < dc[0] ? 1 : 0;
      stack_ref[sp] = cref[1 - near];
      stack_last[sp] = clast[1 - near];
      stack_d2[sp] = dc[1 - near];
      ++sp;
      ref = cref[near];
      last = clast[near];
      continue;
    }
    if (go0 || go1) {
      const int s = go0 ? 0 : 1;
      ref = cref[s];
      last = clast[s];
      continue;
    }
    if (!pop()) break;
  }
  if (stats_out) *stats_out = stats;
  h.finish();
  return h.m;
}

zorder::knn_result prev_knn(int threads, const zorder::bvh<double>& tree, const double* x, std::int64_t nq, int k) {
  zorder::knn_result res;
  res.nq = nq;
  res.k = k;
  res.distances = zorder::buffer<double>(std::size_t(nq * k));
  res.indices = zorder::buffer<zorder::index_t>(std::size_t(nq * k));
  const zorder::tree_view<double> t = zorder::detail::view_of(tree);
  const auto pack = zorder::detail::make_knn_pack(zorder::cpu{threads}, t);
  const zorder::knn_pack_view<double> pk{t, pack.size() ? pack.data() : nullptr};
  double* dist = res.distances.data();
  zorder::index_t* idx = res.indices.data();
  zorder::exec::for_each_uneven(zorder::cpu{threads}, nq, [&](std::int64_t q) {
    const zorder::vec3<double> p = zorder::detail::query_point(x, q);
    double* d = dist + q * k;
    zorder::index_t* ix = idx + q * k;
    const std::int64_t m = prev_packed_search(pk, p, k, INFINITY, d, ix, zorder::leaf_box_dist<double>{&pk.t, p});
    for (std::int64_t j = 0; j < m; ++j) d[j] = std::sqrt(d[j]);
    for (std::int64_t j = m; j < k; ++j) d[j] = INFINITY, ix[j] = zorder::index_t(pk.t.n);
  });
  return res;
}

// Leaf distances per query, by a counting leaf functor (one thread).
struct counting_leaf {
  zorder::leaf_box_dist<double> d;
  std::int64_t* count;
  double operator()(std::int64_t pos) const {
    ++*count;
    return d(pos);
  }
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s <points.f64 | mesh.vertices.f32> [rounds]\n", argv[0]);
    return 2;
  }
  const std::string path = argv[1];
  std::vector<double> pts;
  if (path.size() > 4 && path.substr(path.size() - 4) == ".f32") {
    const std::vector<float> f = bench::read_raw<float>(path);
    pts.assign(f.begin(), f.end());
  } else {
    pts = bench::read_raw<double>(path);
  }
  const int rounds = argc > 2 ? std::atoi(argv[2]) : 5;
  const std::int64_t n = std::int64_t(pts.size() / 3);
  const int k = 8;
  const int maxt = zorder::exec::thread_count(zorder::cpu{});
  std::printf("%s: %lld points, k = %d, best/median of %d rounds (ms); cpu = process CPU ms, best\n", path.c_str(),
              (long long)n, k, rounds);
  const bench::cloud c{&pts};
  bench::nf_tree nf(3, c, nanoflann::KDTreeSingleIndexAdaptorParams(10));
  nf.buildIndex();
  for (int t = 1; t <= maxt; ++t) {
    const auto kd = zorder::build_kdtree(zorder::cpu{t}, zorder::point_source<double>{pts.data(), n});
    {
      // Counts, one thread: leaf (point) distances per query, old and new.
      const zorder::tree_view<double> tv = zorder::detail::view_of(kd.tree);
      const auto pack = zorder::detail::make_knn_pack(zorder::cpu{1}, tv);
      const zorder::knn_pack_view<double> pk{tv, pack.size() ? pack.data() : nullptr};
      std::int64_t co = 0, cn = 0, recs = 0, bkts = 0;
      std::vector<double> d(k);
      std::vector<zorder::index_t> ix(k);
      for (std::int64_t q = 0; q < n; q += 7) {
        const zorder::vec3<double> p{pts[3 * q], pts[3 * q + 1], pts[3 * q + 2]};
        zorder::knn_search(tv, p, k, INFINITY, d.data(), ix.data(), counting_leaf{{&tv, p}, &co});
        zorder::knn_stats st;
        zorder::knn_search_packed(pk, p, k, INFINITY, d.data(), ix.data(), counting_leaf{{&tv, p}, &cn}, st, &st);
        recs += st.records, bkts += st.buckets;
      }
      const double nq7 = double((n + 6) / 7);
      std::printf(
          "threads %d: %zu packed records (%.1f MB); per query: leaf distances old %.1f new %.1f, new: %.1f records "
          "expanded (2 box distances each), %.1f buckets scanned\n",
          t, pack.size(), pack.size() * sizeof(pack[0]) * 1e-6, co / nq7, cn / nq7, recs / nq7, bkts / nq7);
    }
    if (std::getenv("KNN_SORTED_PROBE")) {  // probe: the queries pre-sorted in the tree's (Morton) order
      std::vector<double> sq(pts.size());
      for (std::int64_t i = 0; i < n; ++i)
        for (int a = 0; a < 3; ++a) sq[3 * i + a] = pts[3 * kd.tree.order[i] + a];
      bench::stat u, s2;
      for (int r = 0; r < rounds; ++r) {
        auto ts = bench::clock_type::now();
        (void)zorder::knn(zorder::cpu{t}, kd.tree, pts.data(), n, k);
        u.v.push_back(bench::ms_since(ts));
        ts = bench::clock_type::now();
        (void)zorder::knn(zorder::cpu{t}, kd.tree, sq.data(), n, k);
        s2.v.push_back(bench::ms_since(ts));
      }
      std::printf("threads %d probe: input order %.1f/%.1f  Morton order %.1f/%.1f\n", t, u.best(), u.median(),
                  s2.best(), s2.median());
    }
    bench::stat wo, wp, wn, wf, co, cp, cn, cf;
    double load_busy = 0, load_own = 0, load_wall = 0;
    std::vector<std::uint32_t> fidx(std::size_t(n) * k);
    std::vector<double> fd2(std::size_t(n) * k);
    for (int r = -1; r < rounds; ++r) {
      const double b0 = bench::machine_busy_s(), c0 = cpu_ms();
      auto w0 = bench::clock_type::now();
      double cc = cpu_ms();
      auto ts = bench::clock_type::now();
      const zorder::knn_result a = old_knn(t, kd.tree, pts.data(), n, k);
      const double w_old = bench::ms_since(ts), c_old = cpu_ms() - cc;
      cc = cpu_ms();
      ts = bench::clock_type::now();
      const zorder::knn_result pp = prev_knn(t, kd.tree, pts.data(), n, k);
      const double w_prev = bench::ms_since(ts), c_prev = cpu_ms() - cc;
      cc = cpu_ms();
      ts = bench::clock_type::now();
      const zorder::knn_result b = zorder::knn(zorder::cpu{t}, kd.tree, pts.data(), n, k);
      const double w_new = bench::ms_since(ts), c_new = cpu_ms() - cc;
      cc = cpu_ms();
      ts = bench::clock_type::now();
#pragma omp parallel for num_threads(t) schedule(static)
      for (std::int64_t q = 0; q < n; ++q)
        nf.knnSearch(&pts[3 * q], k, &fidx[std::size_t(q) * k], &fd2[std::size_t(q) * k]);
      const double w_nf = bench::ms_since(ts), c_nf = cpu_ms() - cc;
      const double wall = bench::ms_since(w0), own = cpu_ms() - c0, busy = bench::machine_busy_s() - b0;
      if (std::memcmp(a.distances.data(), b.distances.data(), sizeof(double) * n * k) ||
          std::memcmp(a.indices.data(), b.indices.data(), sizeof(zorder::index_t) * n * k)) {
        std::printf("MISMATCH old vs new\n");
        return 1;
      }
      if (std::memcmp(pp.distances.data(), b.distances.data(), sizeof(double) * n * k) ||
          std::memcmp(pp.indices.data(), b.indices.data(), sizeof(zorder::index_t) * n * k)) {
        std::printf("MISMATCH packed vs new\n");
        return 1;
      }
      for (std::int64_t q = 0; q < n * k; ++q)
        if (b.distances[q] != std::sqrt(fd2[q])) {
          std::printf("MISMATCH vs nanoflann at %lld: %.17g %.17g\n", (long long)q, b.distances[q],
                      std::sqrt(fd2[q]));
          return 1;
        }
      if (r < 0) continue;
      wo.v.push_back(w_old), wp.v.push_back(w_prev), wn.v.push_back(w_new), wf.v.push_back(w_nf);
      co.v.push_back(c_old), cp.v.push_back(c_prev), cn.v.push_back(c_new), cf.v.push_back(c_nf);
      load_busy += busy, load_own += own * 1e-3, load_wall += wall * 1e-3;
    }
    std::printf(
        "threads %d: old %6.1f/%6.1f (cpu %6.1f)  packed %6.1f/%6.1f (cpu %6.1f)  new %6.1f/%6.1f (cpu %6.1f)  "
        "nanoflann %6.1f/%6.1f (cpu %6.1f) | new/packed %.3f/%.3f (cpu %.3f)  new/nanoflann %.3f/%.3f (cpu %.3f)  "
        "packed/nanoflann %.3f/%.3f  old/nanoflann %.3f/%.3f | other load %.2f cores\n",
        t, wo.best(), wo.median(), co.best(), wp.best(), wp.median(), cp.best(), wn.best(), wn.median(), cn.best(),
        wf.best(), wf.median(), cf.best(), wn.best() / wp.best(), wn.median() / wp.median(), cn.best() / cp.best(),
        wn.best() / wf.best(), wn.median() / wf.median(), cn.best() / cf.best(), wp.best() / wf.best(),
        wp.median() / wf.median(), wo.best() / wf.best(), wo.median() / wf.median(),
        (load_busy - load_own) / load_wall);
    std::fflush(stdout);
  }
}
