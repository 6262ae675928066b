// zorder — execution contexts. An algorithm takes one as its first argument
// (after ArborX's execution spaces); the primitives layer (include/zorder/exec/)
// has one overload of each primitive per context, and is the only place that
// knows how a backend runs work.
#pragma once

namespace zorder {

// Run on the CPU with OpenMP. threads = 0 means every core (omp_get_max_threads);
// threads = 1 runs the very same code serially.
struct cpu {
  int threads = 0;
};

}  // namespace zorder
