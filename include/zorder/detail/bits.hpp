// zorder — count-leading (and trailing) zeros on every backend (CUDA __clz/__clzll, GCC/Clang
// builtins, MSVC intrinsics). Arguments are never zero where these are called.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"

#if !ZORDER_DEVICE_CODE && defined(_MSC_VER)
#include <intrin.h>
#endif

namespace zorder::detail {

ZORDER_HD int clz(std::uint32_t x) {
#if defined(__CUDA_ARCH__)
  return __clz(static_cast<int>(x));
#elif defined(_MSC_VER)
  unsigned long r;
  _BitScanReverse(&r, x);
  return 31 - static_cast<int>(r);
#else
  return __builtin_clz(x);
#endif
}

ZORDER_HD int clz(std::uint64_t x) {
#if defined(__CUDA_ARCH__)
  return __clzll(static_cast<long long>(x));
#elif defined(_MSC_VER)
  unsigned long r;
  _BitScanReverse64(&r, x);
  return 63 - static_cast<int>(r);
#else
  return __builtin_clzll(x);
#endif
}

// Count trailing zeros of a nonzero 64-bit word.
ZORDER_HD int ctz(std::uint64_t x) {
#if defined(__CUDA_ARCH__)
  return __ffsll(static_cast<long long>(x)) - 1;
#elif defined(_MSC_VER)
  unsigned long r;
  _BitScanForward64(&r, x);
  return static_cast<int>(r);
#else
  return __builtin_ctzll(x);
#endif
}

}  // namespace zorder::detail
