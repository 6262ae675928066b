#!/usr/bin/env bash
# The whole test suite, as named steps (the README's test command; CI runs it
# through .ci/run). System requirements: README.md (the test command).
#
#   bash scripts/test.sh                    every step, phase by phase
#   bash scripts/test.sh cpp-build cpp-test only those steps, in that order
#   bash scripts/test.sh --list             the steps and what each does
#
# Each step writes its output to build/logs/<step>.log and prints one line
# when it starts and one when it ends (wall and CPU time); a step that runs
# for long prints a progress line every 30 s. On a failure the log's tail is
# printed and the script stops. The steps of one phase (PHASES below) run side
# by side: they share no files, and each fills the cores the other leaves idle
# (a long last compile, a link, CTest's serial tail, pytest's one thread).
# To add a step: write step_<name> (dashes as underscores), describe it, and
# put its name in a phase.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
jobs=$(nproc 2>/dev/null || echo 2)
logs=build/logs
mkdir -p "$logs"
t_start=$SECONDS

PHASES=(
  "format venv"
  "cpp-build python-install"
  "cpp-test python-test docs sanitize"
  "mpi wheel"
)
# The tests' OpenMP threads sleep when idle instead of spinning (libgomp's
# default spins for a while after each parallel region): with several steps
# side by side, a spinning thread only takes a core from another step
# (docs/decisions.md#test-time). An OMP_WAIT_POLICY already set is kept.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}
describe() {
  case $1 in
    format) echo "C++ formatting against .clang-format (scripts/check_format.sh)" ;;
    venv) echo "the Python environment: the active venv, else build/venv (never the system Python)" ;;
    cpp-build) echo "C++ tests and benchmark drivers, one Release build (the CUDA backend too, where nvcc is)" ;;
    python-install) echo "pip install of the package: an incremental build in build/<wheel tag>" ;;
    cpp-test) echo "CTest over the C++ build" ;;
    python-test) echo "pytest over the installed package (the suite test takes cpp-build's drivers)" ;;
    sanitize) echo "the core C++ tests under ASan+UBSan and TSan (clang++, libomp; Archer for TSan)" ;;
    docs) echo "the docs site: Sphinx with warnings as errors, links, images, headless Chromium (scripts/docs.sh)" ;;
    mpi) echo "the distributed tests under mpirun, P = 1..4 (scripts/test_mpi.sh)" ;;
    wheel) echo "a manylinux wheel, a clean venv without a compiler, OpenMP coexistence, README types (scripts/wheel_test.sh)" ;;
  esac
}
STEPS=" ${PHASES[*]} "

elapsed() { local s=$((SECONDS - ${1:-$t_start})); printf '%d:%02d' $((s / 60)) $((s % 60)); }

# run NAME CMD...: CMD's output into build/logs/NAME.log, a progress line
# every 30 s (the log's last line), the log's tail on failure.
run() {
  local name=$1 t0=$SECONDS log="$logs/$1.log"
  shift
  echo "== [$(elapsed)] $name: start"
  # `times` after the step: its second line, the CPU time of everything it ran.
  ( "$@"; times > "$logs/$name.cpu" ) > "$log" 2>&1 &
  local pid=$!
  while ! wait_for "$pid" 30; do
    echo "   [$(elapsed)] $name: running for $(elapsed "$t0"): $(tail -n 1 "$log" | cut -c1-110)"
  done
  if wait "$pid"; then
    local cpu
    cpu=$(awk 'NR == 2 { s = 0; for (i = 1; i <= 2; i++) { split($i, a, /[ms]/); s += 60 * a[1] + a[2] }
      printf "%.0f", s }' "$logs/$name.cpu")
    echo "== [$(elapsed)] $name: passed in $(elapsed "$t0") (${cpu} s of CPU)"
    echo "$name: $((SECONDS - t0)) s, ${cpu} s CPU" >> "$logs/times"
  else
    echo "== [$(elapsed)] $name: FAILED after $(elapsed "$t0"); the end of $log:"
    tail -n 60 "$log"
    return 1
  fi
}

# wait_for PID SECONDS: true once PID has exited, false after SECONDS.
wait_for() {
  local i
  for ((i = 0; i < $2; i++)); do
    kill -0 "$1" 2> /dev/null || return 0
    sleep 1
  done
  ! kill -0 "$1" 2> /dev/null
}

# together STEP...: run the steps side by side; fails if any failed.
together() {
  local pids=() s rc=0
  for s in "$@"; do
    run "$s" "step_${s//-/_}" &
    pids+=($!)
  done
  for s in "${pids[@]}"; do wait "$s" || rc=1; done
  return $rc
}

# --- the steps --------------------------------------------------------------

step_format() { bash scripts/check_format.sh; }

# The interpreter every later step uses: the active virtual environment's, or
# build/venv's, created here. pip never touches the system Python.
python_env() {
  if [ -n "${VIRTUAL_ENV:-}" ] && [ -x "$VIRTUAL_ENV/bin/python" ]; then
    echo "$VIRTUAL_ENV/bin/python"
  else
    echo "$root/build/venv/bin/python"
  fi
}
PY=$(python_env)

step_venv() {
  if [ ! -x "$PY" ]; then
    echo "creating build/venv"
    python3 -m venv build/venv || { echo "python3 -m venv failed (Debian: apt-get install python3-venv)"; return 1; }
  fi
  echo "python: $PY ($("$PY" --version))"
  "$PY" -m pip install --upgrade pip
  # pyproject.toml's build requirements, so that the python step can build
  # without isolation and reuse its build folder (an isolated build starts
  # from a fresh one). The package's own dependencies come with it.
  mapfile -t reqs < <("$PY" scripts/build_requires.py)
  "$PY" -m pip install "${reqs[@]}"
  # mpi4py built against the system's Open MPI (not a wheel with an MPI of
  # its own), where there is one: the distributed module and tests need it.
  if command -v mpicc > /dev/null && ! "$PY" -c "import mpi4py" 2> /dev/null; then
    "$PY" -m pip install --no-binary mpi4py mpi4py
  fi
}

# nvcc, where it is: the test build then compiles the CUDA backend (for sm_80)
# and the Python module's CUDA bindings, GPU or not, so every kernel compiles
# on every run. Without a GPU that build is a compile check, nothing of it
# runs: its host code is compiled at -O1, which leaves the device code nvcc
# generates byte for byte the same (docs/decisions.md#test-time).
cuda_flags() {
  if command -v nvcc > /dev/null || [ -x /usr/local/cuda/bin/nvcc ]; then
    echo "-DZORDER_CUDA=ON"
    echo "-DCMAKE_CUDA_ARCHITECTURES=80"
    nvidia-smi -L > /dev/null 2>&1 || echo "-DCMAKE_CUDA_FLAGS_RELEASE=-O1 -DNDEBUG"
  else
    echo "-DZORDER_CUDA=OFF"
  fi
}

step_cpp_build() {
  local nb cuda
  nb=$("$PY" -m nanobind --cmake_dir 2> /dev/null || true)
  mapfile -t cuda < <(cuda_flags)
  # ZORDER_TESTS_UNITY: the C++ tests in four unity groups (tests/cpp/CMakeLists.txt).
  cmake -S . -B build/tests -DCMAKE_BUILD_TYPE=Release -DZORDER_BUILD_BENCH=ON -DZORDER_TESTS_UNITY=ON "${cuda[@]}" \
    -DPython_EXECUTABLE="$PY" ${nb:+-Dnanobind_DIR="$nb"}
  cmake --build build/tests -j"$jobs"
}

step_cpp_test() { ctest --test-dir build/tests -j"$jobs" --output-on-failure; }

step_sanitize() { bash scripts/sanitize.sh all; }

step_python_install() {
  # --no-build-isolation: the build uses this environment's scikit-build-core
  # and nanobind, so build/<wheel tag> (pyproject.toml's build-dir) is reused
  # and an unchanged tree compiles nothing. CPU only here unless a GPU is
  # (cmake/zorder_cuda.cmake); cpp-build compiles the CUDA side.
  # With zorder._mpi where MPI is (pip leaves it out unless asked): the mpi
  # step tests it.
  local mpi=()
  command -v mpicc > /dev/null && mpi=(-C cmake.define.ZORDER_MPI=ON)
  CMAKE_BUILD_PARALLEL_LEVEL=$jobs "$PY" -m pip install --no-build-isolation -v "${mpi[@]}" ".[test]"
  (cd build && "$PY" -c "import zorder; print('installed', zorder.__file__, '|', zorder.cuda.status() or 'CUDA')")
}

step_python_test() {
  # From the repository root, so that tests/python/conftest.py finds ../shared;
  # tests/python/test_suite.py runs the suite on cpp-build's drivers.
  local drivers=$root/build/tests/bench
  [ -x "$drivers/bench_build" ] || drivers=""  # then the suite test builds its own
  ZORDER_BENCH_DRIVERS=$drivers "$PY" -m pytest tests/python -q -p no:cacheprovider --durations=15
}

step_docs() { PYTHON=$PY bash scripts/docs.sh; }

step_mpi() { PYTHON=$PY bash scripts/test_mpi.sh; }

step_wheel() { PYTHON=$PY bash scripts/wheel_test.sh; }

# --- main -------------------------------------------------------------------

if [ "${1:-}" = "--list" ]; then
  for phase in "${PHASES[@]}"; do
    for s in $phase; do printf '%-15s %s\n' "$s" "$(describe "$s")"; done
  done
  echo "(one line of the PHASES array in scripts/test.sh = steps that run side by side)"
  exit 0
fi
: > "$logs/times"
echo "zorder tests: $(lscpu 2> /dev/null | sed -n 's/^Model name: *//p' | head -n 1), $jobs cores," \
  "load $(cut -d' ' -f1-3 /proc/loadavg 2> /dev/null); python $PY; logs in $logs/"
if [ $# -gt 0 ]; then
  for s in "$@"; do
    case $STEPS in *" $s "*) ;; *) echo "unknown step '$s' (bash scripts/test.sh --list)"; exit 2 ;; esac
    [ "$s" = venv ] || [ -x "$PY" ] || run venv step_venv
    run "$s" "step_${s//-/_}"
  done
else
  for phase in "${PHASES[@]}"; do
    # shellcheck disable=SC2086
    together $phase
  done
fi
echo "== all steps passed in $(elapsed); per step: $(paste -sd ';' "$logs/times" | sed 's/;/; /g')"
