#!/usr/bin/env bash
# The library's C++ tests under sanitizers (the sanitize step of
# scripts/test.sh), both with clang++ and LLVM's OpenMP runtime (libomp):
#  1. AddressSanitizer + UndefinedBehaviorSanitizer, any error fatal. clang++
#     rather than g++: the same tests compile faster
#     (docs/decisions.md#unity-tests), and the Release build is g++'s;
#  2. ThreadSanitizer on the OpenMP paths: libomp's TSan support, the Archer
#     tool (libarcher), loaded through OMP_TOOL_LIBRARIES, so that OpenMP
#     barriers and reductions are understood and not reported as races. GCC's
#     libgomp is not instrumented, so TSan on a g++ build only reports false
#     positives.
# Both build the core tests only (ZORDER_TESTS_CORE_ONLY: not the paper's
# baselines of bench/, which the Release run covers, nor the consumer builds
# and the nvcc check, which run no library code), in the four unity groups
# (ZORDER_TESTS_UNITY), at -O1 (the sanitizers' own advice) with line tables
# (-g1) rather than full debug information: enough for the reports'
# file:line stacks, for about half the compile time
# (docs/reliability.md#sanitizers).
# Usage: bash scripts/sanitize.sh [asan|tsan|all]
set -euo pipefail
cd "$(dirname "$0")/.."
what=${1:-all}
jobs=$(nproc 2>/dev/null || echo 2)
mkdir -p build

archer=$(ls /usr/lib/llvm-*/lib/libarcher.so 2>/dev/null | sort -V | tail -n 1)
if ! command -v clang++ > /dev/null || [ -z "$archer" ]; then
  echo "sanitizers: clang++ or LLVM's OpenMP (libomp, libarcher) missing (Debian: clang libomp-dev)"; exit 1
fi

run_build() {  # name, sanitizer flags
  # Without the MPI tests: Open MPI's own allocations and threads would be reported, not ours.
  local name=$1 flags=$2
  cmake -S . -B "build/$name" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" \
    -DZORDER_BUILD_BENCH=OFF -DZORDER_CUDA=OFF -DZORDER_MPI=OFF -DZORDER_TESTS_CORE_ONLY=ON -DZORDER_TESTS_UNITY=ON \
    -DCMAKE_CXX_COMPILER=clang++ "-DCMAKE_CXX_FLAGS=$flags -fno-omit-frame-pointer" \
    "-DOpenMP_CXX_FLAGS=-fopenmp=libomp" -DOpenMP_CXX_LIB_NAMES=omp "-DOpenMP_omp_LIBRARY=$(dirname "$archer")/libomp.so"
  cmake --build "build/$name" -j"$jobs"
}

if [ "$what" = asan ] || [ "$what" = all ]; then
  echo "== C++ tests under AddressSanitizer + UndefinedBehaviorSanitizer (clang++, libomp)"
  run_build asan "-fsanitize=address,undefined -fno-sanitize-recover=all"
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 \
    ctest --test-dir build/asan -j"$jobs" --output-on-failure
fi

if [ "$what" = tsan ] || [ "$what" = all ]; then
  echo "== ThreadSanitizer negative control: a planted OpenMP race must be reported"
  clang++ -fopenmp=libomp -fsanitize=thread -g tests/sanitize/planted_race.cpp -o build/planted_race
  report=$(OMP_TOOL_LIBRARIES=$archer TSAN_OPTIONS="ignore_noninstrumented_modules=1" ./build/planted_race 2>&1 || true)
  if grep -q "ThreadSanitizer: data race" <<< "$report"; then
    echo "reported, as it must be"
  else
    echo "ThreadSanitizer did not report the planted race: the TSan run would prove nothing"; exit 1
  fi
  echo "== C++ tests under ThreadSanitizer (clang++, libomp, $archer)"
  run_build tsan "-fsanitize=thread"
  OMP_TOOL_LIBRARIES=$archer TSAN_OPTIONS="halt_on_error=1 ignore_noninstrumented_modules=1" \
    ctest --test-dir build/tsan -j"$jobs" --output-on-failure
fi
