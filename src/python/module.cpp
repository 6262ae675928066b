// zorder._core — the nanobind module under the Python package `zorder`.
// Thin by design: the Python layer (python/zorder/) checks types and shapes
// and names the argument in every message; this layer converts arrays, drops
// the GIL for the build, and exposes the tree's arrays as read-only numpy views
// owned by the tree object (no copy on access).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/pair.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <variant>

#include "zorder/zorder.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

template <class T>
using coords_in = nb::ndarray<const T, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using faces_in = nb::ndarray<const std::int32_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// A built tree of either precision, with its primitive kind.
struct PyBVH {
  std::variant<zorder::bvh<float>, zorder::bvh<double>> tree;
  std::string kind;  // "boxes", "triangles" or "points"

  template <class F>
  decltype(auto) visit(F&& f) const {
    return std::visit(std::forward<F>(f), tree);
  }
};

// A read-only numpy view of a tree array, kept alive by the tree's Python object.
template <class V>
nb::object view(const PyBVH& self, const V* data, std::size_t rows, std::size_t cols) {
  const std::size_t shape2[2] = {rows, cols};
  const std::size_t shape1[1] = {rows};
  nb::handle owner = nb::find(self);
  if (cols == 0)
    return nb::cast(nb::ndarray<nb::numpy, const V>(data, 1, shape1, owner));
  return nb::cast(nb::ndarray<nb::numpy, const V>(data, 2, shape2, owner));
}

zorder::cpu make_exec(int threads) {
  if (threads < 0) throw std::invalid_argument("threads: must be >= 1, got " + std::to_string(threads));
  return zorder::cpu{threads};
}

zorder::bvh_options make_options(int morton_bits) {
  zorder::bvh_options o;
  o.morton_bits = morton_bits;
  return o;
}

template <class T>
PyBVH build_boxes(coords_in<T> lower, coords_in<T> upper, int morton_bits, int threads) {
  if (lower.shape(0) != upper.shape(0))
    throw std::invalid_argument("upper: must have as many rows as lower");
  const zorder::box_source<T> src{lower.data(), upper.data(), std::int64_t(lower.shape(0))};
  const auto exec = make_exec(threads);
  const auto opt = make_options(morton_bits);
  nb::gil_scoped_release release;
  return PyBVH{zorder::build_bvh(exec, src, opt), "boxes"};
}

template <class T>
PyBVH build_triangles(coords_in<T> vertices, faces_in faces, int morton_bits, int threads) {
  const zorder::triangle_source<T> src{vertices.data(), faces.data(), std::int64_t(faces.shape(0)),
                                       std::int64_t(vertices.shape(0))};
  const auto exec = make_exec(threads);
  const auto opt = make_options(morton_bits);
  nb::gil_scoped_release release;
  return PyBVH{zorder::build_bvh(exec, src, opt), "triangles"};
}

template <class T>
PyBVH build_points(coords_in<T> points, int morton_bits, int threads) {
  const zorder::point_source<T> src{points.data(), std::int64_t(points.shape(0))};
  const auto exec = make_exec(threads);
  const auto opt = make_options(morton_bits);
  nb::gil_scoped_release release;
  return PyBVH{zorder::build_bvh(exec, src, opt), "points"};
}

// The sort stage alone on given codes, best of `repeats` (milliseconds): the
// baseline the benchmark prints beside the build.
template <class Code>
double time_sort(nb::ndarray<const Code, nb::ndim<1>, nb::c_contig, nb::device::cpu> codes, int bits,
                 int threads, int repeats) {
  const std::int64_t n = std::int64_t(codes.shape(0));
  const auto exec = make_exec(threads);
  nb::gil_scoped_release release;
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    zorder::buffer<Code> sorted(static_cast<std::size_t>(n));
    zorder::buffer<zorder::index_t> order(static_cast<std::size_t>(n));
    zorder::exec::sort_codes(exec, codes.data(), n, bits, sorted.data(), order.data());
    best = std::min(best, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "zorder native core (see the zorder package for the documented API)";

  nb::class_<PyBVH>(m, "BVHCore")
      .def("__len__", [](const PyBVH& s) { return s.visit([](auto& t) { return t.n; }); })
      .def_prop_ro("kind", [](const PyBVH& s) { return s.kind; })
      .def_prop_ro("dtype", [](const PyBVH& s) {
        return std::string(std::holds_alternative<zorder::bvh<float>>(s.tree) ? "float32" : "float64");
      })
      .def_prop_ro("morton_bits", [](const PyBVH& s) { return s.visit([](auto& t) { return t.morton_bits; }); })
      .def_prop_ro("children", [](const PyBVH& s) {
        return s.visit([&](auto& t) { return view(s, t.children.data(), std::size_t(t.n - 1), 2); });
      })
      .def_prop_ro("parent", [](const PyBVH& s) {
        return s.visit([&](auto& t) { return view(s, t.parent.data(), std::size_t(2 * t.n - 1), 0); });
      })
      .def_prop_ro("lower", [](const PyBVH& s) {
        return s.visit([&](auto& t) { return view(s, t.lower.data(), std::size_t(2 * t.n - 1), 3); });
      })
      .def_prop_ro("upper", [](const PyBVH& s) {
        return s.visit([&](auto& t) { return view(s, t.upper.data(), std::size_t(2 * t.n - 1), 3); });
      })
      .def_prop_ro("order", [](const PyBVH& s) {
        return s.visit([&](auto& t) { return view(s, t.order.data(), std::size_t(t.n), 0); });
      })
      .def_prop_ro("morton", [](const PyBVH& s) {
        return s.visit([&](auto& t) {
          return t.morton_bits == 30 ? view(s, t.morton30.data(), std::size_t(t.n), 0)
                                     : view(s, t.morton63.data(), std::size_t(t.n), 0);
        });
      })
      .def_prop_ro("domain_lo_side", [](const PyBVH& s) {
        return s.visit([](auto& t) {
          const auto& d = t.domain;
          return nb::make_tuple(double(d.lo.x), double(d.lo.y), double(d.lo.z), double(d.side));
        });
      })
      .def_prop_ro("timings", [](const PyBVH& s) {
        return s.visit([](auto& t) {
          nb::dict d;
          d["bounds"] = t.timings.bounds;
          d["morton"] = t.timings.morton;
          d["sort"] = t.timings.sort;
          d["build"] = t.timings.build;
          d["boxes"] = t.timings.boxes;
          d["total"] = t.timings.total;
          return d;
        });
      });

  m.def("build_boxes", &build_boxes<float>, "lower"_a, "upper"_a, "morton_bits"_a, "threads"_a);
  m.def("build_boxes", &build_boxes<double>, "lower"_a, "upper"_a, "morton_bits"_a, "threads"_a);
  m.def("build_triangles", &build_triangles<float>, "vertices"_a, "faces"_a, "morton_bits"_a, "threads"_a);
  m.def("build_triangles", &build_triangles<double>, "vertices"_a, "faces"_a, "morton_bits"_a, "threads"_a);
  m.def("build_points", &build_points<float>, "points"_a, "morton_bits"_a, "threads"_a);
  m.def("build_points", &build_points<double>, "points"_a, "morton_bits"_a, "threads"_a);
  m.def("time_sort", &time_sort<std::uint32_t>, "codes"_a, "bits"_a, "threads"_a, "repeats"_a);
  m.def("time_sort", &time_sort<std::uint64_t>, "codes"_a, "bits"_a, "threads"_a, "repeats"_a);
  m.def("max_threads", [] { return zorder::exec::thread_count(zorder::cpu{}); });
  m.def("cache_limit", [] { return zorder::cache_limit(); });
  m.def("set_cache_limit", [](std::size_t bytes) { zorder::set_cache_limit(bytes); }, "bytes"_a);
  m.def("cached_bytes", [] { return zorder::cached_bytes(); });
}
