// The paper's Table 1 on the GPU (issue 5): per-stage GPU time (CUDA events)
// of the BVH build over each mesh's triangles, both builders, 30- and 63-bit
// codes, beside CUB's radix sort alone on the same keys and the CPU build of
// the same input in the same run; every GPU tree is checked to equal the CPU
// tree byte for byte before it is timed.
//
//   bench_cuda [--rounds R] <mesh-stem> ...     (<stem>.vertices.f32 / .faces.i32, bench/mesh_io.hpp)
//   bench_cuda --synthetic N                    tiny self-contained run (exits 0 without a GPU)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "mesh_io.hpp"
#include "zorder/cuda.hpp"
#include "zorder/zorder.hpp"

using namespace zorder;

namespace {

struct stat {
  std::vector<double> v;
  double best() const { return v.empty() ? 0 : *std::min_element(v.begin(), v.end()); }
  double median() const {
    if (v.empty()) return 0;
    auto w = v;
    std::sort(w.begin(), w.end());
    return w[w.size() / 2];
  }
};

template <class A, class B>
bool same(const A& a, const B& b) {
  return a.size() == b.size() && (a.size() == 0 || std::memcmp(a.data(), b.data(), a.size() * sizeof(a[0])) == 0);
}

bool same_tree(const bvh<float>& c, const bvh<float>& g) {
  return same(c.children, g.children) && same(c.parent, g.parent) && same(c.lower, g.lower) &&
         same(c.upper, g.upper) && same(c.order, g.order) && same(c.morton30, g.morton30) &&
         same(c.morton63, g.morton63);
}

template <class Code>
double sort_alone_ms(const bvh<float>& host, int bits, int rounds) {
  // The keys in input order (the tree's codes un-permuted), on the device.
  const std::size_t n = std::size_t(host.n);
  std::vector<Code> keys(n);
  const Code* sorted = [&] {
    if constexpr (sizeof(Code) == 4) return host.morton30.data(); else return host.morton63.data();
  }();
  for (std::size_t i = 0; i < n; ++i) keys[std::size_t(host.order[i])] = sorted[i];
  auto dk = device_buffer<Code>::from_host(keys.data(), n, nullptr);
  device_buffer<Code> out(n, nullptr);
  device_buffer<index_t> ord(n, nullptr);
  stat s;
  for (int r = 0; r <= rounds; ++r) {
    cuda_rt::event_clock clock(nullptr);
    sort_codes(cuda{}, dk.data(), std::int64_t(n), bits, out.data(), ord.data());
    const double ms = clock.lap();
    if (r) s.v.push_back(ms);  // round 0 warms up
  }
  return s.best();
}

int run(const std::string& name, const bench::mesh& m, int rounds) {
  const std::int64_t nf = m.num_faces(), nv = m.num_vertices();
  auto dv = device_buffer<float>::from_host(m.vertices.data(), m.vertices.size(), nullptr);
  auto df = device_buffer<index_t>::from_host(m.faces.data(), m.faces.size(), nullptr);
  const triangle_source<float> hsrc{m.vertices.data(), m.faces.data(), nf, nv};
  const triangle_source<float> dsrc{dv.data(), df.data(), nf, nv};
  std::printf("\n## %s: %lld triangles\n\n", name.c_str(), (long long)nf);
  std::printf("| bits | method | morton | sort | build | boxes | total (best) | total (median) | CUB sort alone | total / sort | CPU build (%d threads) | CPU / GPU | same tree |\n",
              exec::thread_count(cpu{}));
  std::printf("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  int bad = 0;
  for (int bits : {30, 63})
    for (auto method : {bvh_method::karras, bvh_method::apetrei}) {
      bvh_options opt;
      opt.morton_bits = bits;
      opt.method = method;
      const auto host = build_bvh(cpu{}, hsrc, opt);
      stat cpu_total;
      for (int r = 0; r < std::max(3, rounds / 3); ++r) cpu_total.v.push_back(build_bvh(cpu{}, hsrc, opt).timings.total);
      const bool ok = same_tree(host, to_host(build_bvh(cuda{}, dsrc, opt)));
      bad += !ok;
      stat mo, so, bu, bo, to;
      for (int r = 0; r < rounds; ++r) {
        const auto t = build_bvh(cuda{}, dsrc, opt).timings;
        mo.v.push_back(t.morton), so.v.push_back(t.sort), bu.v.push_back(t.build), bo.v.push_back(t.boxes + t.bounds),
            to.v.push_back(t.total);
      }
      const double sort_ms = bits == 30 ? sort_alone_ms<std::uint32_t>(host, bits, rounds)
                                        : sort_alone_ms<std::uint64_t>(host, bits, rounds);
      std::printf("| %d | %s | %.3f | %.3f | %.3f | %.3f | **%.3f** | %.3f | %.3f | %.2f | %.2f | %.1f | %s |\n", bits,
                  method == bvh_method::karras ? "karras" : "apetrei", mo.best(), so.best(), bu.best(), bo.best(),
                  to.best(), to.median(), sort_ms, to.best() / sort_ms, cpu_total.best(), cpu_total.best() / to.best(),
                  ok ? "yes" : "**NO**");
    }
  std::printf("\n(ms, best of %d after a warm-up; `boxes` includes the bounds reduction; apetrei's fused pass is timed as build)\n", rounds);
  return bad;
}

}  // namespace

int main(int argc, char** argv) {
  int rounds = 20;
  std::vector<std::string> stems;
  std::int64_t synthetic = 0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--rounds" && i + 1 < argc) rounds = std::atoi(argv[++i]);
    else if (a == "--synthetic" && i + 1 < argc) synthetic = std::atoll(argv[++i]);
    else stems.push_back(a);
  }
  if (cuda_rt::device_count() == 0) {
    std::printf("bench_cuda: no CUDA device (%s): nothing to measure\n", cuda_rt::unavailable_reason().c_str());
    return synthetic ? 0 : 2;
  }
  std::printf("# bench_cuda on %s\n", cuda_rt::device_name().c_str());
  int bad = 0;
  if (synthetic) {
    bench::mesh m;
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(0, 1);
    m.vertices.resize(3 * std::size_t(synthetic));
    for (auto& x : m.vertices) x = u(rng);
    for (std::int64_t i = 0; i + 2 < synthetic; i += 3) m.faces.insert(m.faces.end(), {int(i), int(i + 1), int(i + 2)});
    bad += run("synthetic", m, 3);
  }
  for (const auto& s : stems) bad += run(s.substr(s.find_last_of('/') + 1), bench::read_mesh(s), rounds);
  if (bad) std::printf("\nbench_cuda: %d configurations gave a GPU tree different from the CPU tree\n", bad);
  return bad ? 1 : 0;
}
