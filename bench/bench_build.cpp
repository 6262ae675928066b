// Per-stage BVH build times (the paper's Table 1) on a raw mesh, best of N,
// for both code widths and threads 1..nproc, beside the sort alone on the
// same codes. Usage: bench_build <mesh-stem> [repeats] [lmax_initial lmax_shift]
// or bench_build --synthetic N [repeats]: a random triangle soup of N triangles
// (the tiny run CTest uses so this driver never rots).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>

#include "mesh_io.hpp"
#include "zorder/zorder.hpp"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s <mesh-stem> [repeats] [lmax_initial lmax_shift]\n", argv[0]);
    return 2;
  }
  bench::mesh m;
  if (std::string(argv[1]) == "--synthetic") {
    const std::int64_t nf = argc > 2 ? std::atoll(argv[2]) : 1000;
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    m.vertices.resize(std::size_t(9 * nf));
    for (auto& x : m.vertices) x = u(rng);
    m.faces.resize(std::size_t(3 * nf));
    for (std::size_t i = 0; i < m.faces.size(); ++i) m.faces[i] = std::int32_t(i);
    argv += 1;  // the remaining arguments shift by one
    argc -= 1;
  } else {
    m = bench::read_mesh(argv[1]);
  }
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 7;
  zorder::bvh_options opt;
  if (argc > 4) opt.search = {std::atoi(argv[3]), std::atoi(argv[4])};
  const zorder::triangle_source<float> src{m.vertices.data(), m.faces.data(), m.num_faces(), m.num_vertices()};
  const int maxt = zorder::exec::thread_count(zorder::cpu{});
  std::printf("%lld triangles, lmax start %d growth x%d, best of %d\n", (long long)m.num_faces(),
              opt.search.initial, 1 << opt.search.growth_shift, repeats);
  std::printf("bits thr   bounds   morton     sort    build    boxes    total | sort-alone\n");
  for (int bits : {30, 63}) {
    opt.morton_bits = bits;
    for (int t = 1; t <= maxt; ++t) {
      zorder::bvh_timings best;
      best.total = 1e300;
      double sort_alone = 1e300;
      for (int r = 0; r < repeats; ++r) {
        const auto tree = zorder::build_bvh(zorder::cpu{t}, src, opt);
        if (tree.timings.total < best.total) best = tree.timings;
        const auto t0 = std::chrono::steady_clock::now();
        zorder::buffer<zorder::index_t> order(tree.n);
        if (bits == 30) {
          zorder::buffer<std::uint32_t> s(tree.n);
          zorder::exec::sort_codes(zorder::cpu{t}, tree.morton30.data(), tree.n, 30, s.data(), order.data());
        } else {
          zorder::buffer<std::uint64_t> s(tree.n);
          zorder::exec::sort_codes(zorder::cpu{t}, tree.morton63.data(), tree.n, 63, s.data(), order.data());
        }
        sort_alone = std::min(sort_alone,
                              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
      std::printf("%4d %3d %8.2f %8.2f %8.2f %8.2f %8.2f %8.2f | %8.2f\n", bits, t, best.bounds, best.morton,
                  best.sort, best.build, best.boxes, best.total, sort_alone);
    }
  }
}
