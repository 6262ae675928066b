// zorder — configuration shared by every layer.
//
// ZORDER_HD marks an element function so that nvcc compiles it for both host
// and device; a plain C++ compiler sees nothing. Every per-index function of
// the pipeline (include/zorder/detail/) carries it, so the CPU backend and the
// CUDA backend run one copy of each algorithm.
#pragma once

#include <cstdint>

#if defined(__CUDACC__)
#define ZORDER_HD __host__ __device__ __forceinline__
#define ZORDER_DEVICE_CODE 1
#else
#define ZORDER_HD inline
#define ZORDER_DEVICE_CODE 0
#endif

// ZORDER_HD, and always inlined by a plain C++ compiler too: for the CPU's
// prefetch hints (detail/primitives.hpp). GCC counts __builtin_prefetch as
// free of side effects, so a function left out of line that holds only hints
// is "pure", and its calls are deleted (seen: no prefetch instruction left).
#if defined(__CUDACC__)
#define ZORDER_HD_ALWAYS ZORDER_HD
#elif defined(__GNUC__) || defined(__clang__)
#define ZORDER_HD_ALWAYS inline __attribute__((always_inline))
#else
#define ZORDER_HD_ALWAYS inline
#endif

// The lambda that a builder written once over an execution context hands to
// a primitive (exec::for_each and friends): under nvcc it must be callable on
// the device (an extended lambda, --extended-lambda), elsewhere it is plain.
#if defined(__CUDACC__)
#define ZORDER_LAMBDA [=] __host__ __device__
#else
#define ZORDER_LAMBDA [=]
#endif

// x86 SIMD in the CPU backend, decided here once. Every x86-64 CPU has SSE2,
// so neither needs a run-time choice (the AVX2 kernels do: ZORDER_CPU_AVX2,
// detail/traverse.hpp).
//   ZORDER_HOST_SSE2  wherever code is compiled for a CPU, nvcc's host pass
//                     included: the radix tree's byte scans, the ray and
//                     query kernels (the device pass keeps the scalar forms).
//   ZORDER_CPU_SSE2   in a plain C++ compiler only, not under nvcc at all: the
//                     input passes (morton, bounds), templates whose host and
//                     device instantiations nvcc must see alike.
#if defined(__SSE2__) && !defined(__CUDA_ARCH__)
#include <emmintrin.h>
#define ZORDER_HOST_SSE2 1
#else
#define ZORDER_HOST_SSE2 0
#endif
#if defined(__SSE2__) && !defined(__CUDACC__)
#define ZORDER_CPU_SSE2 1
#else
#define ZORDER_CPU_SSE2 0
#endif

namespace zorder {

// Node and primitive indices are int32 (as in the Python contract). A tree of
// n primitives has 2n-1 nodes, so n must stay below 2^30 to keep every node
// number representable; builders check this before allocating anything.
using index_t = std::int32_t;
inline constexpr std::int64_t max_primitives = (std::int64_t{1} << 30);

}  // namespace zorder
