// zorder — step 1 of the paper: Morton codes (Karras 2012, section 2).
//
// The Morton code of a point in the unit cube is the bit string
// X0 Y0 Z0 X1 Y1 Z1 ..., where x = 0.X0 X1 X2 ... : x takes the highest bit of
// every triple. 30-bit codes (10 bits per axis) live in a uint32, 63-bit codes
// (21 bits per axis) in a uint64; the unused top bits are zero.
//
// Quantisation contract (tested against an independent numpy reference):
//   key point c = centre of the primitive's box (see types.hpp: centre())
//   domain      = bounding box of the key points grown to a cube of side
//                 `side` anchored at its minimum corner `lo`
//   q           = clamp(floor((c - lo) / side * 2^b), 0, 2^b - 1) per axis
// computed in the input precision. side == 0 (all key points equal) is valid:
// every coordinate then quantises to 0.
#pragma once

#include <cstdint>

#include "zorder/config.hpp"
#include "zorder/types.hpp"

namespace zorder {

template <int Bits>
struct morton_traits;

template <>
struct morton_traits<30> {
  using code_t = std::uint32_t;
  static constexpr int bits = 30;
  static constexpr int axis_bits = 10;
};

template <>
struct morton_traits<63> {
  using code_t = std::uint64_t;
  static constexpr int bits = 63;
  static constexpr int axis_bits = 21;
};

template <int Bits>
using morton_code_t = typename morton_traits<Bits>::code_t;

namespace detail {

// Spread the low 10 bits of v so that two zero bits follow each one
// (bit k moves to bit 3k). Classic shift-and-mask sequence: 4 steps, no loop.
ZORDER_HD std::uint32_t spread_bits(std::uint32_t v) {
  v &= 0x000003ffu;
  v = (v | (v << 16)) & 0x030000ffu;
  v = (v | (v << 8)) & 0x0300f00fu;
  v = (v | (v << 4)) & 0x030c30c3u;
  v = (v | (v << 2)) & 0x09249249u;
  return v;
}

// Same for the low 21 bits of a 64-bit word (bit k moves to bit 3k): 5 steps.
ZORDER_HD std::uint64_t spread_bits(std::uint64_t v) {
  v &= 0x1fffffull;
  v = (v | (v << 32)) & 0x001f00000000ffffull;
  v = (v | (v << 16)) & 0x001f0000ff0000ffull;
  v = (v | (v << 8)) & 0x100f00f00f00f00full;
  v = (v | (v << 4)) & 0x10c30c30c30c30c3ull;
  v = (v | (v << 2)) & 0x1249249249249249ull;
  return v;
}

// Interleave three quantised coordinates; x takes the highest bit of each triple.
template <class Code>
ZORDER_HD Code interleave(Code qx, Code qy, Code qz) {
  return (spread_bits(qx) << 2) | (spread_bits(qy) << 1) | spread_bits(qz);
}

// Quantise one coordinate: clamp(floor((c - lo) / side * 2^b), 0, 2^b - 1).
// Multiplying by 2^b is exact, so this is the formula's value to the last bit.
// `side == 0` gives 0/0 = NaN for c == lo; the comparison form below maps NaN
// (and anything below 0) to 0, which is the zero-extent rule.
template <class Code, class T>
ZORDER_HD Code quantize(T c, T lo, T side, int axis_bits) {
  const T cells = T(Code(1) << axis_bits);
  const T t = (c - lo) / side * cells;
  if (!(t > T(0))) return Code(0);  // also catches NaN from side == 0
  if (t >= cells - T(1)) return (Code(1) << axis_bits) - 1;
  return Code(t);  // truncation == floor for t > 0
}

}  // namespace detail

// Morton domain: a cube given by its minimum corner and side.
template <class T>
struct morton_domain {
  vec3<T> lo;
  T side;
};

// Grow the bounding box of the key points to the cube of the contract.
template <class T>
ZORDER_HD morton_domain<T> make_domain(const aabb<T>& key_bounds) {
  const T sx = key_bounds.hi.x - key_bounds.lo.x;
  const T sy = key_bounds.hi.y - key_bounds.lo.y;
  const T sz = key_bounds.hi.z - key_bounds.lo.z;
  return {key_bounds.lo, max_(sx, max_(sy, sz))};
}

// Element function: the Morton code of one key point.
template <int Bits, class T>
ZORDER_HD morton_code_t<Bits> morton_encode(const vec3<T>& c, const morton_domain<T>& d) {
  using code_t = morton_code_t<Bits>;
  constexpr int ab = morton_traits<Bits>::axis_bits;
  return detail::interleave<code_t>(detail::quantize<code_t>(c.x, d.lo.x, d.side, ab),
                                    detail::quantize<code_t>(c.y, d.lo.y, d.side, ab),
                                    detail::quantize<code_t>(c.z, d.lo.z, d.side, ab));
}

}  // namespace zorder
