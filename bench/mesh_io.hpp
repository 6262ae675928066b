// Benchmark helper: read a triangle mesh stored as two raw little-endian files,
// <stem>.vertices.f32 (V x 3 float32) and <stem>.faces.i32 (F x 3 int32), as
// written by bench/run_all.sh from the .npz meshes.
#pragma once

#include <cstdint>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace bench {

struct mesh {
  std::vector<float> vertices;
  std::vector<std::int32_t> faces;
  std::int64_t num_vertices() const { return std::int64_t(vertices.size() / 3); }
  std::int64_t num_faces() const { return std::int64_t(faces.size() / 3); }
};

template <class T>
std::vector<T> read_raw(const std::string& path) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) throw std::runtime_error("cannot open " + path);
  const auto bytes = static_cast<std::size_t>(in.tellg());
  std::vector<T> v(bytes / sizeof(T));
  in.seekg(0);
  in.read(reinterpret_cast<char*>(v.data()), std::streamsize(v.size() * sizeof(T)));
  return v;
}

inline mesh read_mesh(const std::string& stem) {
  return {read_raw<float>(stem + ".vertices.f32"), read_raw<std::int32_t>(stem + ".faces.i32")};
}

}  // namespace bench
