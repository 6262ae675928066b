// zorder — an owning, uninitialised array. The tree's arrays are written in
// full by the build, so zero-filling them first (std::vector) would be a
// wasted pass over memory on the hot path.
//
// Large buffers are 2 MiB aligned and, on Linux, advised to use transparent
// huge pages: a fresh 4 KiB page costs a fault, and for a build that touches
// ~100 MB of new memory (871K triangles, 63-bit codes) the faults cost as much
// as a whole stage on a virtual machine (measured: 64 MiB of 4 KiB pages
// 21 ms, of huge pages 7.5 ms; docs/benchmarks.md).
#pragma once

#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>
#include <type_traits>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace zorder {

namespace detail {

inline constexpr std::size_t huge_page = std::size_t(2) << 20;

inline void* allocate_bytes(std::size_t bytes) {
  void* p = nullptr;
  if (bytes >= 2 * huge_page) {
    const std::size_t rounded = (bytes + huge_page - 1) / huge_page * huge_page;
    p = std::aligned_alloc(huge_page, rounded);
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    if (p) madvise(p, rounded, MADV_HUGEPAGE);  // a hint: failure is harmless
#endif
  } else {
    p = std::malloc(bytes ? bytes : 1);
  }
  if (!p) throw std::bad_alloc();
  return p;
}

struct free_deleter {
  void operator()(void* p) const noexcept { std::free(p); }
};

}  // namespace detail

template <class T>
class buffer {
  static_assert(std::is_trivially_copyable_v<T> && std::is_trivially_destructible_v<T>,
                "buffer holds plain data");

 public:
  buffer() = default;
  explicit buffer(std::size_t n)
      : data_(n ? static_cast<T*>(detail::allocate_bytes(n * sizeof(T))) : nullptr), size_(n) {}
  buffer(buffer&&) noexcept = default;
  buffer& operator=(buffer&&) noexcept = default;

  T* data() noexcept { return data_.get(); }
  const T* data() const noexcept { return data_.get(); }
  std::size_t size() const noexcept { return size_; }
  bool empty() const noexcept { return size_ == 0; }
  T& operator[](std::size_t i) noexcept { return data_.get()[i]; }
  const T& operator[](std::size_t i) const noexcept { return data_.get()[i]; }
  T* begin() noexcept { return data(); }
  T* end() noexcept { return data() + size_; }
  const T* begin() const noexcept { return data(); }
  const T* end() const noexcept { return data() + size_; }

 private:
  std::unique_ptr<T, detail::free_deleter> data_;
  std::size_t size_ = 0;
};

}  // namespace zorder
