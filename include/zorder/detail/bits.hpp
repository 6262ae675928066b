// zorder — count-leading (and trailing) zeros on every backend (CUDA __clz/__clzll, GCC/Clang
// builtins, MSVC intrinsics). Arguments are never zero where these are called.
#pragma once

#include <cmath>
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

// The binary exponent e of m: m = f 2^e with f in [0.5, 1), for finite
// m > 0; 0 for zero, inf or NaN. Scaling by 2^-e (exact) brings such an m
// into [0.5, 1): how the geometric tests and the SAH keep products of
// extreme coordinates from overflowing or underflowing.
ZORDER_HD int unit_exponent(double m) {
  int e = 0;
  if (m > 0 && m - m == 0) ::frexp(m, &e);
  return e;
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
