// Compile-only check (no GPU needed): every element function of the pipeline
// builds as device code under nvcc, so the CUDA backend can launch the very
// functions the CPU backend runs. CTest runs this compile when nvcc exists.
#include <cstdint>

#include "zorder/detail/boxes.hpp"
#include "zorder/detail/morton.hpp"
#include "zorder/detail/primitives.hpp"
#include "zorder/detail/radix_tree.hpp"

template <int Bits, class T, class Source>
__global__ void pipeline(Source prims, zorder::morton_domain<T> dom, zorder::morton_code_t<Bits>* codes,
                         const zorder::index_t* order, zorder::index_t* children, zorder::index_t* parent,
                         std::uint32_t* visits, T* lower, T* upper) {
  const std::int64_t i = std::int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  const std::int64_t n = prims.size();
  if (i >= n) return;
  codes[i] = zorder::morton_encode<Bits>(zorder::centre(prims.box(i)), dom);
  if (i < n - 1) zorder::build_radix_node<Bits>(i, codes, n, children, parent);
  zorder::propagate_boxes<T>(i, prims, n, order, children, parent, visits, lower, upper);
}

template __global__ void pipeline<30, float, zorder::triangle_source<float>>(
    zorder::triangle_source<float>, zorder::morton_domain<float>, std::uint32_t*, const zorder::index_t*,
    zorder::index_t*, zorder::index_t*, std::uint32_t*, float*, float*);
template __global__ void pipeline<63, double, zorder::box_source<double>>(
    zorder::box_source<double>, zorder::morton_domain<double>, std::uint64_t*, const zorder::index_t*,
    zorder::index_t*, zorder::index_t*, std::uint32_t*, double*, double*);
template __global__ void pipeline<63, float, zorder::point_source<float>>(
    zorder::point_source<float>, zorder::morton_domain<float>, std::uint64_t*, const zorder::index_t*,
    zorder::index_t*, zorder::index_t*, std::uint32_t*, float*, float*);
