// The broad phase side by side in one process: zorder::overlap_pairs against
// its body before the AVX2 kernels, the 32-leaf run pairs and the longer list
// blocks (main at 2fdb91b: its walk with the SSE2 kernels, 256-key list
// blocks, SSE2 row ranks; copied here as "before"), one tree per thread count, variants interleaved per round after a
// warm-up, the pair arrays checked byte-identical. Prints best / median wall
// ms, the calling thread's CPU ms (= the whole call at 1 thread), and the
// other tenants' load. Dev tool for docs/benchmarks.md ("Broad phase: AVX2
// kernels").
// Usage: bench_broad_ab <mesh-stem> [rounds] [threads,...] [morton_bits]
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "bench_common.hpp"
#include "machine_load.hpp"
#include "mesh_io.hpp"
#include "zorder/query.hpp"

// ---- the body before (pair lists and output stage as they were) -----------
namespace zorder { namespace detail {
// Per-thread pair lists of the broad phase, one per bucket of lower indices:
// each a chain of fixed-size blocks carved from the thread's slabs (buffer<>,
// so repeated calls reuse pages). Pushing touches only the bucket's tail.
template <class K>
struct old_bucket_lists {
  using key_type = K;
  static constexpr std::size_t block = 256;     // keys per block
  static constexpr std::size_t slab = 1 << 16;  // keys per slab
  struct list {
    K* tail = nullptr;
    std::size_t used = block;
    std::vector<K*> blocks;
  };
  std::vector<list> lists;
  std::vector<buffer<K>> slabs;
  std::size_t slab_used = slab;
  explicit old_bucket_lists(std::int64_t nb, std::size_t = 0) : lists(static_cast<std::size_t>(nb)) {}
  void push(std::int64_t b, K key) {
    list& l = lists[static_cast<std::size_t>(b)];
    if (l.used == block) {
      if (slab_used == slab) {
        slabs.emplace_back(slab);
        slab_used = 0;
      }
      l.tail = slabs.back().data() + slab_used;
      slab_used += block;
      l.blocks.push_back(l.tail);
      l.used = 0;
    }
    l.tail[l.used++] = key;
  }
  std::int64_t size(std::int64_t b) const {
    const list& l = lists[static_cast<std::size_t>(b)];
    return l.blocks.empty() ? 0 : std::int64_t((l.blocks.size() - 1) * block + l.used);
  }
  template <class F>
  void each(std::int64_t b, F f) const {
    const list& l = lists[static_cast<std::size_t>(b)];
    for (std::size_t k = 0; k < l.blocks.size(); ++k) {
      const std::size_t m = k + 1 == l.blocks.size() ? l.used : block;
      const K* x = l.blocks[k];
      for (std::size_t e = 0; e < m; ++e) f(x[e]);
    }
  }
};

}}
namespace zorder { namespace detail {
// Rows of at most old_pair_rank_row entries are ordered by rank (rank_row).
inline constexpr std::int64_t old_pair_rank_row = 16;

// Write the k (<= old_pair_rank_row) distinct js of row i as pairs (i, j) in
// ascending j to out: each j goes to the slot of its rank. js may be read up
// to three entries past k (masked).
inline void old_rank_row(const index_t* js, std::int64_t k, index_t i, index_t* out) {
#if ZORDER_RAY_SSE
  // rank = the number of lanes with js[q] < js[e], summed as -1s in four
  // lanes; lanes at or past k masked off.
  __m128i valid[old_pair_rank_row / 4];
  const __m128i kv = _mm_set1_epi32(int(k)), lane = _mm_set_epi32(3, 2, 1, 0);
  for (int q = 0; q < old_pair_rank_row / 4; ++q) valid[q] = _mm_cmplt_epi32(_mm_add_epi32(lane, _mm_set1_epi32(4 * q)), kv);
  const int quads = int((k + 3) / 4);
  for (std::int64_t e = 0; e < k; ++e) {
    const __m128i x = _mm_set1_epi32(js[e]);
    __m128i acc = _mm_setzero_si128();
    for (int q = 0; q < quads; ++q) {
      const __m128i y = _mm_loadu_si128(reinterpret_cast<const __m128i*>(js + 4 * q));
      acc = _mm_sub_epi32(acc, _mm_and_si128(_mm_cmplt_epi32(y, x), valid[q]));
    }
    acc = _mm_add_epi32(acc, _mm_shuffle_epi32(acc, 0x4E));
    acc = _mm_add_epi32(acc, _mm_shuffle_epi32(acc, 0xB1));
    const int rank = _mm_cvtsi128_si32(acc);
    out[2 * rank] = i;
    out[2 * rank + 1] = js[e];
  }
#else
  for (std::int64_t e = 0; e < k; ++e) {
    int rank = 0;
    for (std::int64_t q = 0; q < k; ++q) rank += js[q] < js[e];
    out[2 * rank] = i;
    out[2 * rank + 1] = js[e];
  }
#endif
}

// The second step: the pairs in order, (P, 2), from the p threads' lists.
template <class K>
buffer<index_t> old_overlap_write(const cpu& exec, const old_bucket_lists<K>* lists, int p, std::int64_t n, int shift, int hb) {
  const std::int64_t nb = ((n - 1) >> shift) + 1;
  // Bucket b's pairs are output range [st[b], st[b + 1]).
  buffer<std::int64_t> starts(static_cast<std::size_t>(nb + 1));
  std::int64_t* st = starts.data();
  exec::for_each(exec, nb, [=](std::int64_t b) {
    std::int64_t m = 0;
    for (int l = 0; l < p; ++l) m += lists[l].size(b);
    st[b] = m;
  });
  const std::int64_t total = exec::exclusive_scan(exec, st, st, nb);
  st[nb] = total;

  // Each bucket: rows by lower index (a counting sort), each row sorted,
  // written as pairs.
  buffer<index_t> pairs(static_cast<std::size_t>(2 * total));
  index_t* out = pairs.data();
  const std::int64_t rows = std::int64_t(1) << shift;
  struct bucket_scratch {
    std::vector<std::int64_t> off;  // rows + 1 row offsets
    std::vector<index_t> js;        // the bucket's higher indices by row
  };
  std::vector<bucket_scratch> scratch(static_cast<std::size_t>(p));
  bucket_scratch* scr = scratch.data();
  exec::for_each_uneven_tid(exec, nb, [=](std::int64_t b, int tid) {
    const std::int64_t b0 = st[b], m = st[b + 1] - b0;
    if (m == 0) return;
    bucket_scratch& w = scr[tid];
    if (w.js.size() < std::size_t(m + 3)) w.js.resize(std::size_t(m + 3));  // + 3: a row's last quad
    w.off.assign(std::size_t(rows + 1), 0);
    std::int64_t* off = w.off.data();
    index_t* js = w.js.data();
    const std::uint64_t base = std::uint64_t(b) << shift;
    const K jmask = K((K(1) << hb) - 1);
    for (int l = 0; l < p; ++l) lists[l].each(b, [=](K key) { ++off[(key >> hb) + 1]; });
    for (std::int64_t r = 0; r < rows; ++r) off[r + 1] += off[r];
    for (int l = 0; l < p; ++l)
      lists[l].each(b, [=](K key) { js[off[key >> hb]++] = index_t(key & jmask); });
    // off[r] is now the end of row r (the start of row r + 1). A row's js
    // are distinct (each pair once); short rows, almost all of them, are put
    // in order by rank (how many of the row are smaller), written straight
    // to their output slots: branch-free, unlike a sort's compares.
    std::int64_t begin = 0;
    for (std::int64_t r = 0; r < rows; ++r) {
      const std::int64_t end = off[r], k = end - begin;
      const index_t i = index_t(base + std::uint64_t(r));
      index_t* row = out + 2 * (b0 + begin);
      if (k <= old_pair_rank_row) {
        old_rank_row(js + begin, k, i, row);
      } else {
        std::sort(js + begin, js + end);
        for (std::int64_t e = 0; e < k; ++e) {
          row[2 * e] = i;
          row[2 * e + 1] = js[begin + e];
        }
      }
      begin = end;
    }
  });
  return pairs;
}



}}

namespace zorder { namespace detail {
// main 2fdb91b: self_overlap_big (pairs split down to 16-leaf buckets) and overlap_collect
template <class T, class Visit>
void old_self_overlap_big(const tree_view<T>& t, const leaf_soa<T>& s, std::int64_t i, std::int64_t f,
                                std::int64_t l, Visit& visit) {
  constexpr std::int64_t B = overlap_bucket;
  const std::int64_t g = detail::split_of(t, i);
  if (g - f + 1 <= B) detail::overlap_within_run(s, f, g, visit);
  if (l - g <= B) detail::overlap_within_run(s, g + 1, l, visit);
  // Pending pairs (a, b) with their ranges; same bound as self_overlap_node.
  // (Testing both children at a split and pushing only the overlapping ones,
  // branch-free, measured no faster: docs/benchmarks.md.)
  struct pending {
    index_t a, b, fa, la, fb, lb;
  };
  pending st[pair_stack_size];
  int sp = 0;
  st[sp++] = {t.children[2 * i], t.children[2 * i + 1], index_t(f), index_t(g), index_t(g + 1), index_t(l)};
  auto extent = [&](std::int64_t v) {
    const T* lo = t.lower + 3 * v;
    const T* hi = t.upper + 3 * v;
    return (hi[0] - lo[0]) + (hi[1] - lo[1]) + (hi[2] - lo[2]);
  };
  while (sp > 0) {
    const pending p = st[--sp];
    if (!detail::box_overlaps(t, p.b, t.lower + 3 * std::int64_t(p.a), t.upper + 3 * std::int64_t(p.a))) continue;
    const bool big_a = p.la - p.fa >= B, big_b = p.lb - p.fb >= B;
    if (!big_a && !big_b) {
      detail::overlap_runs(t, s, p.a, p.fa, p.la, p.b, p.fb, p.lb, visit);
      continue;
    }
    // Split the big side; of two big sides, the larger box.
    if (big_a && (!big_b || extent(p.a) >= extent(p.b))) {
      const index_t ga = index_t(detail::split_of(t, p.a));
      st[sp++] = {t.children[2 * p.a + 1], p.b, index_t(ga + 1), p.la, p.fb, p.lb};
      st[sp++] = {t.children[2 * p.a], p.b, p.fa, ga, p.fb, p.lb};
    } else {
      const index_t gb = index_t(detail::split_of(t, p.b));
      st[sp++] = {p.a, t.children[2 * p.b + 1], p.fa, p.la, index_t(gb + 1), p.lb};
      st[sp++] = {p.a, t.children[2 * p.b], p.fa, p.la, p.fb, gb};
    }
  }
}

template <class T, class K>
void old_overlap_collect(const cpu& exec, const bvh<T>& tree, old_bucket_lists<K>* lists, int shift, int hb) {
  const std::int64_t n = tree.n;
  const tree_view<T> t = view_of(tree);
  const index_t* order = tree.order.data();
  const std::int64_t stride = leaf_soa_stride(n);
  buffer<T> soa(static_cast<std::size_t>(6 * stride));
  T* d = soa.data();
  exec::for_each(exec, stride, [=](std::int64_t p) { fill_leaf_soa(t, p, d, stride); });
  const leaf_soa<T> s{d, stride};  // avx2 = false: the SSE2 kernels, as in main
  struct sink {
    const index_t* order;
    old_bucket_lists<K>* out;
    int shift, hb;
    void operator()(std::int64_t pa, std::int64_t pb) const {
      const std::uint32_t x = std::uint32_t(order[pa]), y = std::uint32_t(order[pb]);
      const std::uint32_t lo = x < y ? x : y, hi = x < y ? y : x;
      out->push(std::int64_t(lo >> shift), K(lo & ((1u << shift) - 1u)) << hb | K(hi));
    }
  };
  if (n <= overlap_bucket) {  // one bucket (or a single leaf)
    sink v{order, lists, shift, hb};
    detail::overlap_within_run(s, 0, n - 1, v);
    return;
  }
  // The big nodes and their ranges, top-down (children's ranges from the
  // layout: detail::split_of; a few per cent of all nodes, and no task for
  // the others). The walk itself is a chain of cache misses (~100 ns a node),
  // so only its top is walked here: a big node of more than `cut` leaves is
  // a task of its own, one of at most `cut` is a task walking its subtree's
  // big nodes itself. A few thousand tasks, in parallel.
  const std::int64_t cut = std::max<std::int64_t>(4 * overlap_bucket, n / 1024);
  std::vector<big_node> single, subtree;
  {
    big_node stack[traverse_stack_size];  // one pending sibling per level
    int sp = 0;
    stack[sp++] = {0, 0, index_t(n - 1)};
    while (sp > 0) {
      const big_node v = stack[--sp];
      if (v.last - v.first + 1 <= cut) {
        subtree.push_back(v);
        continue;
      }
      single.push_back(v);
      const std::int64_t g = split_of(t, v.node);
      if (g - v.first + 1 > overlap_bucket) stack[sp++] = {t.children[2 * v.node], v.first, index_t(g)};
      if (v.last - g > overlap_bucket) stack[sp++] = {t.children[2 * v.node + 1], index_t(g + 1), v.last};
    }
  }
  const std::int64_t n1 = std::int64_t(single.size()), n2 = std::int64_t(subtree.size());
  const big_node* sg = single.data();
  const big_node* sb = subtree.data();
  exec::for_each_task(exec, n1 + n2, [=](std::int64_t k) {
    sink v{order, lists + exec::thread_id(), shift, hb};
    if (k < n1) {
      old_self_overlap_big(t, s, sg[k].node, sg[k].first, sg[k].last, v);
      return;
    }
    big_node stack[traverse_stack_size];
    int sp = 0;
    stack[sp++] = sb[k - n1];
    while (sp > 0) {
      const big_node w = stack[--sp];
      old_self_overlap_big(t, s, w.node, w.first, w.last, v);
      const std::int64_t g = split_of(t, w.node);
      if (g - w.first + 1 > overlap_bucket) stack[sp++] = {t.children[2 * w.node], w.first, index_t(g)};
      if (w.last - g > overlap_bucket) stack[sp++] = {t.children[2 * w.node + 1], index_t(g + 1), w.last};
    }
  });
}

}}

namespace {

double thread_cpu_ms() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}
double process_cpu_s() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

// main's overlap_pairs body (32-bit keys: the dragon fits).
zorder::buffer<zorder::index_t> before(const zorder::cpu& ex, const zorder::bvh<float>& tree) {
  using namespace zorder::detail;
  using K = std::uint32_t;
  const std::int64_t n = tree.n;
  const int shift = pair_bucket_shift(n);
  const int p = zorder::exec::thread_count(ex);
  const int bits = n > 1 ? 64 - clz(std::uint64_t(n - 1)) : 0;
  std::vector<old_bucket_lists<K>> found;
  found.reserve(std::size_t(p));
  for (int l = 0; l < p; ++l) found.emplace_back(((n - 1) >> shift) + 1);
  old_overlap_collect(ex, tree, found.data(), shift, bits);  // main's walk, the SSE2 kernels
  return old_overlap_write(ex, found.data(), p, n, shift, bits);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: bench_broad_ab <mesh-stem> [rounds] [threads,...] [morton_bits]\n");
    return 2;
  }
  const auto mesh = bench::read_mesh(argv[1]);
  const int rounds = argc > 2 ? std::atoi(argv[2]) : 7;
  std::vector<int> threads;
  {
    std::stringstream ss(argc > 3 ? argv[3] : "1,2");
    std::string x;
    while (std::getline(ss, x, ',')) threads.push_back(std::atoi(x.c_str()));
  }
  zorder::bvh_options opt;
  if (argc > 4) opt.morton_bits = std::atoi(argv[4]);
  const std::int64_t nf = std::int64_t(mesh.faces.size() / 3), nv = std::int64_t(mesh.vertices.size() / 3);
  const zorder::triangle_source<float> src{mesh.vertices.data(), mesh.faces.data(), nf, nv};
#if ZORDER_BROAD_AVX2
  const char* kern = zorder::detail::cpu_has_avx2() ? "AVX2" : "SSE2";
#else
  const char* kern = "SSE2 or scalar";
#endif
  std::printf("mesh %s: %lld triangles; %d-bit codes; rounds %d (+1 warm-up); overlap_pairs kernels: %s\n", argv[1],
              (long long)nf, opt.morton_bits, rounds, kern);
  bool ok = true;
  for (int T : threads) {
    const zorder::cpu ex{T};
    const auto tree = zorder::build_bvh(ex, src, opt);
    struct v {
      const char* name;
      std::function<zorder::buffer<zorder::index_t>()> run;
      std::vector<double> wall, cpu;
    };
    std::vector<v> vs;
    vs.push_back({"before (main 2fdb91b body)", [&] { return before(ex, tree); }, {}, {}});
    vs.push_back({"overlap_pairs", [&] { return zorder::overlap_pairs(ex, tree); }, {}, {}});
    const zorder::buffer<zorder::index_t> ref = before(ex, tree);
    const double busy0 = bench::machine_busy_s(), cpu0 = process_cpu_s();
    const auto t0 = bench::clock_type::now();
    for (int r = 0; r <= rounds; ++r)
      for (v& x : vs) {
        const double c = thread_cpu_ms();
        const auto w0 = bench::clock_type::now();
        const auto got = x.run();
        const double w = bench::ms_since(w0), cc = thread_cpu_ms() - c;
        if (got.size() != ref.size() || std::memcmp(got.data(), ref.data(), ref.size() * sizeof(zorder::index_t))) {
          std::printf("  %s: pairs DIFFER\n", x.name);
          ok = false;
        }
        if (r > 0) {
          x.wall.push_back(w);
          x.cpu.push_back(cc);
        }
      }
    const double wall_s = bench::ms_since(t0) * 1e-3;
    const double other = std::max(0.0, (bench::machine_busy_s() - busy0 - (process_cpu_s() - cpu0)) / wall_s);
    std::printf("T=%d (other load %.2f cores), %zu pairs:\n", T, other, ref.size() / 2);
    auto best = [](std::vector<double> a) { std::sort(a.begin(), a.end()); return a[0]; };
    auto med = [](std::vector<double> a) { std::sort(a.begin(), a.end()); return a[a.size() / 2]; };
    for (const v& x : vs)
      std::printf("  %-28s wall best %7.1f median %7.1f ms | thread CPU best %7.1f median %7.1f ms\n", x.name,
                  best(x.wall), med(x.wall), best(x.cpu), med(x.cpu));
    std::printf("  after / before: best %.3f, median %.3f\n", best(vs[1].wall) / best(vs[0].wall),
                med(vs[1].wall) / med(vs[0].wall));
  }
  std::printf("pair arrays %s\n", ok ? "IDENTICAL" : "DIFFER");
  return ok ? 0 : 1;
}
