// zorder — scratch memory reused across builds.
//
// A build needs temporaries (unsorted codes, the sort's ping-pong buffers and
// histograms, the visit counters of the box pass) as large as the output
// itself. Fresh memory costs a page fault per page on first touch, which on a
// virtual machine is as expensive as a whole stage; a physics loop rebuilding
// every step should pay it once. A workspace keeps each temporary between
// builds and grows it when a larger build needs more (like CUB's caller-owned
// temporary storage, but owned by a reusable object).
//
// build_bvh() without a workspace argument uses one per calling thread
// (thread_local), so concurrent builds from different threads never share
// scratch memory. thread_workspace().release() returns it to the system.
#pragma once

#include <array>
#include <cstddef>

#include "zorder/buffer.hpp"

namespace zorder {

class workspace {
 public:
  enum slot : int { codes = 0, sort_a, sort_b, sort_va, sort_vb, histogram, visits, num_slots };

  // At least n elements of T in the given slot; contents are unspecified.
  template <class T>
  T* get(slot s, std::size_t n) {
    buffer<std::byte>& b = slots_[static_cast<std::size_t>(s)];
    const std::size_t bytes = n * sizeof(T);
    if (b.size() < bytes) {
      b = buffer<std::byte>();  // free first: never hold both
      b = buffer<std::byte>(bytes + bytes / 8);  // some headroom for growing inputs
    }
    return reinterpret_cast<T*>(b.data());
  }

  // Bytes held, and giving them back.
  std::size_t bytes() const {
    std::size_t total = 0;
    for (const auto& b : slots_) total += b.size();
    return total;
  }
  void release() {
    for (auto& b : slots_) b = buffer<std::byte>();
  }

 private:
  std::array<buffer<std::byte>, num_slots> slots_;
};

// The calling thread's workspace (used by the builders by default).
inline workspace& thread_workspace() {
  thread_local workspace ws;
  return ws;
}

}  // namespace zorder
