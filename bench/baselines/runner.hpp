// Benchmark-side: two ways to run a data-parallel pass, so that the baselines
// (garanzha.hpp, zhou.hpp) and our own stages (ours.hpp) are written once and
// can be either run for real or timed by the paper's simulated-N-cores method.
//
//   real_runner      kernel(n, f) = zorder::exec::for_each, scan = exclusive_scan:
//                    exactly the primitives the library's own builders use.
//                    Every kernel, ours and the baselines', takes the bit_scan
//                    tag (exec/cpu.hpp: the tasks compiled for LZCNT/TZCNT
//                    where the CPU has them), whether or not the library's
//                    own pass does, so no method gets instructions the
//                    others lack; simulated_cores runs its groups the same way.
//   simulated_cores  Karras 2012, section 5: "we simulated larger GPUs with N
//                    times as many cores [...] by breaking each kernel launch
//                    into N equal sized groups of thread blocks [...] We thus
//                    timed each group separately, and reported the largest
//                    execution time." Every kernel(n, f) splits [0, n) into N
//                    equal groups, runs them one after another on the calling
//                    thread and times each; a stage's simulated time is the sum
//                    over its kernels of the longest group. A kernel that is
//                    serial by nature (the scan's carry chain) is one group.
//                    Repeating a run keeps, per (kernel, group), the fastest of
//                    the repetitions (the kernel sequence of a single-threaded
//                    run is deterministic, so kernel k is the same pass each
//                    time).
//
// Not part of the library's public API.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <limits>
#include <vector>

#include "zorder/exec/cpu.hpp"

namespace baselines {

struct real_runner {
  zorder::cpu exec;
  template <class F>
  void kernel(std::int64_t n, F f) const {
    zorder::exec::for_each(exec, n, f, zorder::exec::bit_scan);
  }
  // f(b, e) for the consecutive blocks of `block` indices of [0, n).
  template <class F>
  void blocks(std::int64_t n, std::int64_t block, F f) const {
    zorder::exec::for_each_block(exec, n, block, f, zorder::exec::bit_scan);
  }
  int threads() const { return zorder::exec::thread_count(exec); }
  template <class In, class Out>
  Out scan(const In* in, Out* out, std::int64_t n) const {
    return zorder::exec::exclusive_scan(exec, in, out, n);
  }
  template <class F>
  void serial(F f) const {
    f();
  }
};

class simulated_cores {
 public:
  explicit simulated_cores(int groups) : groups_(groups) {}
  int groups() const { return groups_; }

  // Call before each repetition of the stage.
  void begin_run() { k_ = 0; }

  // f(i) for i in [0, n), as N timed groups of consecutive indices.
  template <class F>
  void kernel(std::int64_t n, F f) {
    ranges(n, [&](int, std::int64_t b, std::int64_t e) {
      zorder::exec::detail::run_range(b, e, f, zorder::exec::bit_scan);
    });
  }

  // f(b, e) for consecutive blocks of at most `block` indices, each group's
  // range of [0, n) cut into blocks (as the threads of for_each_block cut
  // theirs).
  template <class F>
  void blocks(std::int64_t n, std::int64_t block, F f) {
    ranges(n, [&](int, std::int64_t b, std::int64_t e) {
      for (std::int64_t x = b; x < e; x += block)
        zorder::exec::detail::run_block(x, std::min(e, x + block), f, zorder::exec::bit_scan);
    });
  }
  int threads() const { return groups_; }

  // body(g, b, e) once per non-empty group g = [b, e); its time into slot g.
  template <class Body>
  void ranges(std::int64_t n, Body body) {
    std::vector<double>& best = slot(groups_);
    for (int g = 0; g < groups_; ++g) {
      std::int64_t b, e;
      zorder::exec::chunk(n, groups_, g, b, e);
      if (b >= e) {
        best[std::size_t(g)] = std::min(best[std::size_t(g)], 0.0);
        continue;
      }
      const auto t0 = clock::now();
      body(g, b, e);
      const double ms = std::chrono::duration<double, std::milli>(clock::now() - t0).count();
      best[std::size_t(g)] = std::min(best[std::size_t(g)], ms);
    }
  }

  // A serial step: one group.
  template <class F>
  void serial(F f) {
    std::vector<double>& best = slot(1);
    const auto t0 = clock::now();
    f();
    best[0] = std::min(best[0], std::chrono::duration<double, std::milli>(clock::now() - t0).count());
  }

  // Exclusive scan as the three phases of a chunked scan (our exclusive_scan,
  // and Merrill-Grimshaw's reduce-then-scan): per-group sums (parallel), the
  // carry chain over N partials (serial), per-group scans (parallel).
  template <class In, class Out>
  Out scan(const In* in, Out* out, std::int64_t n) {
    std::vector<Out> part(std::size_t(groups_) + 1, Out(0));
    ranges(n, [&](int g, std::int64_t b, std::int64_t e) {
      Out s = 0;
      for (std::int64_t i = b; i < e; ++i) s += in[i];
      part[std::size_t(g) + 1] = s;
    });
    serial([&] {
      for (int t = 0; t < groups_; ++t) part[std::size_t(t) + 1] += part[std::size_t(t)];
    });
    ranges(n, [&](int g, std::int64_t b, std::int64_t e) {
      Out s = part[std::size_t(g)];
      for (std::int64_t i = b; i < e; ++i) {
        const Out v = Out(in[i]);
        out[i] = s;
        s += v;
      }
    });
    return part[std::size_t(groups_)];
  }

  // The stage's simulated time: sum over kernels of the longest group.
  double total_ms() const {
    double t = 0;
    for (const auto& k : best_) t += *std::max_element(k.begin(), k.end());
    return t;
  }
  std::size_t kernels() const { return best_.size(); }

 private:
  using clock = std::chrono::steady_clock;
  std::vector<double>& slot(int width) {
    if (k_ == best_.size()) best_.emplace_back(std::size_t(width), std::numeric_limits<double>::infinity());
    return best_[k_++];
  }
  int groups_;
  std::size_t k_ = 0;
  std::vector<std::vector<double>> best_;
};

}  // namespace baselines
