cmake_minimum_required(VERSION 3.18)
# The version has one source, the VERSION file; the Python package's metadata
# reads it too (pyproject.toml), and zorder.__version__ is written below.
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/VERSION" ZORDER_VERSION LIMIT_COUNT 1)
project(zorder VERSION ${ZORDER_VERSION} LANGUAGES CXX)

# zorder: parallel BVH / octree / k-d tree construction after Karras 2012.
# The core is header-only (include/zorder/); this file exports it as the
# INTERFACE target zorder::zorder, and builds tests, benchmarks and the Python
# module where asked. No global compile flags are set for consumers.

set(ZORDER_TOP_LEVEL OFF)
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(ZORDER_TOP_LEVEL ON)
endif()

option(ZORDER_BUILD_TESTS "Build the C++ tests" ${ZORDER_TOP_LEVEL})
option(ZORDER_BUILD_BENCH "Build the C++ benchmarks" ${ZORDER_TOP_LEVEL})
option(ZORDER_BUILD_PYTHON "Build the Python module" OFF)
set(ZORDER_CUDA AUTO CACHE STRING
    "Build the CUDA backend (library zorder::cuda): AUTO (where nvcc and a usable GPU are found), ON, OFF")
set_property(CACHE ZORDER_CUDA PROPERTY STRINGS AUTO ON OFF)
set(ZORDER_MPI AUTO CACHE STRING "Build the distributed trees' tests, benchmark and Python module (zorder._mpi): AUTO (where MPI is found), ON, OFF")
set_property(CACHE ZORDER_MPI PROPERTY STRINGS AUTO ON OFF)

if(ZORDER_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_package(OpenMP REQUIRED COMPONENTS CXX)

add_library(zorder INTERFACE)
add_library(zorder::zorder ALIAS zorder)
target_include_directories(zorder INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:include>)
target_compile_features(zorder INTERFACE cxx_std_17)
target_link_libraries(zorder INTERFACE OpenMP::OpenMP_CXX)
# Device code compiled from these headers must round every product and sum
# as the CPU does: nvcc's default (--fmad=true) contracts a * b + c into one
# fused multiply-add, which changes the last bit of box distances, ray/box and
# ray/triangle tests and surface areas, and so the trees' and queries' bytes
# (CPU and GPU must agree exactly). g++ on x86-64 without -mfma has no FMA to
# contract to. Consumers that compile CUDA against zorder::zorder inherit it.
target_compile_options(zorder INTERFACE $<$<COMPILE_LANGUAGE:CUDA>:--fmad=false>)

# The CUDA backend: the builders of include/zorder/ instantiated for the GPU
# (src/cuda/*.cu), behind the plain-C++ declarations of zorder/cuda.hpp. It
# compiles wherever nvcc is, GPU or not; running it needs a device. Whether it
# is built: cmake/zorder_cuda.cmake (AUTO: where nvcc and a usable GPU are).
include(cmake/zorder_cuda.cmake)
set(ZORDER_HAVE_CUDA OFF)
zorder_find_nvcc(_zorder_nvcc)
set(_zorder_gpu "")
if(ZORDER_CUDA STREQUAL "AUTO" AND _zorder_nvcc)
  zorder_probe_gpu(_zorder_gpu)
endif()
zorder_cuda_rule("${ZORDER_CUDA}" "${_zorder_nvcc}" "${_zorder_gpu}" _zorder_build ZORDER_CUDA_NOT_BUILT)
if(_zorder_build STREQUAL "ERROR")
  message(FATAL_ERROR "${ZORDER_CUDA_NOT_BUILT}")
elseif(_zorder_build)
  if(NOT CMAKE_CUDA_COMPILER)
    set(CMAKE_CUDA_COMPILER ${_zorder_nvcc})
  endif()
  if(ZORDER_CUDA STREQUAL "AUTO")  # ON fails loudly in enable_language instead
    include(CheckLanguage)
    check_language(CUDA)
    if(NOT CMAKE_CUDA_COMPILER)
      set(_zorder_build OFF)
      set(ZORDER_CUDA_NOT_BUILT "nvcc (${_zorder_nvcc}) could not compile a test program when it was built")
    endif()
  endif()
endif()
if(_zorder_build)
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
    set(CMAKE_CUDA_ARCHITECTURES 80 90)  # A100, H100 (override with -DCMAKE_CUDA_ARCHITECTURES=...)
  endif()
  enable_language(CUDA)
  find_package(CUDAToolkit REQUIRED)
  set(ZORDER_HAVE_CUDA ON)
else()
  message(STATUS "zorder: no CUDA backend: ${ZORDER_CUDA_NOT_BUILT}")
endif()
if(ZORDER_HAVE_CUDA)
  add_library(zorder_cuda STATIC src/cuda/runtime.cu src/cuda/build.cu src/cuda/query.cu src/cuda/proximity.cu)
  add_library(zorder::cuda ALIAS zorder_cuda)
  target_link_libraries(zorder_cuda PUBLIC zorder CUDA::cudart_static)
  target_compile_definitions(zorder_cuda PUBLIC ZORDER_HAVE_CUDA=1)
  target_compile_features(zorder_cuda PUBLIC cuda_std_17)
  set_target_properties(zorder_cuda PROPERTIES POSITION_INDEPENDENT_CODE ON CUDA_RUNTIME_LIBRARY Static)
  # --extended-lambda: the builders hand __host__ __device__ lambdas to the
  # primitives (ZORDER_LAMBDA); -fopenmp keeps the host-side inline code of
  # exec/cpu.hpp identical to the C++ translation units' (one definition).
  target_compile_options(zorder_cuda PRIVATE
    $<$<COMPILE_LANGUAGE:CUDA>:--extended-lambda -Xcompiler=-fopenmp>)
  message(STATUS "zorder: CUDA backend for architectures ${CMAKE_CUDA_ARCHITECTURES}")
endif()

# MPI, for the distributed trees (zorder/distributed.hpp, header-only like
# the rest; a consumer links MPI itself). Optional: without it zorder builds
# and works, and only the distributed parts are left out.
set(ZORDER_HAVE_MPI OFF)
if(NOT ZORDER_MPI STREQUAL "OFF")
  find_package(MPI COMPONENTS CXX QUIET)
  if(MPI_CXX_FOUND)
    set(ZORDER_HAVE_MPI ON)
    # The C++ bindings of MPI-2 (deprecated, and not used here) stay out.
    set_property(TARGET MPI::MPI_CXX APPEND PROPERTY INTERFACE_COMPILE_DEFINITIONS OMPI_SKIP_MPICXX MPICH_SKIP_MPICXX)
    message(STATUS "zorder: MPI found (${MPI_CXX_LIBRARY_VERSION_STRING}), building the distributed parts")
  elseif(ZORDER_MPI STREQUAL "ON")
    message(FATAL_ERROR "ZORDER_MPI=ON but no MPI was found (install e.g. libopenmpi-dev openmpi-bin)")
  else()
    message(STATUS "zorder: MPI not found, building without the distributed parts")
  endif()
endif()

if(ZORDER_BUILD_PYTHON)
  # Built by scikit-build-core (pip install .); see pyproject.toml.
  # SKBUILD_SABI_COMPONENT is Development.SABIModule where scikit-build-core
  # builds an abi3 wheel (wheel.py-api = "cp312" in pyproject.toml, on Python
  # >= 3.12; empty below), and nanobind's STABLE_ABI then compiles the module
  # against the limited API; on older Pythons STABLE_ABI is ignored. One abi3
  # wheel serves every CPython >= 3.12 (docs/wheels.md: the cost measured).
  find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module ${SKBUILD_SABI_COMPONENT})
  find_package(nanobind CONFIG REQUIRED)
  # NOMINSIZE: nanobind otherwise builds the module with -Os, which made every
  # stage 2-3x slower than the same headers at -O3 (measured, dragon 871K).
  # One translation unit per family of bindings, so that the cores compile
  # them at once (src/python/bind.hpp); the CUDA one only with the backend.
  # Listed longest compile first: Ninja starts them in this order, and the
  # longest one started last is what a 2-core install waits for
  # (docs/decisions.md#install-time).
  nanobind_add_module(_core NB_STATIC NOMINSIZE STABLE_ABI src/python/bind_kdtree_nd.cpp src/python/bind_bvh.cpp
                      src/python/bind_trees.cpp src/python/bind_queries.cpp src/python/bind_proximity.cpp
                      src/python/bind_state.cpp src/python/module.cpp)
  target_link_libraries(_core PRIVATE zorder::zorder)
  if(ZORDER_HAVE_CUDA)
    target_sources(_core PRIVATE src/python/bind_cuda.cpp)
    target_link_libraries(_core PRIVATE zorder::cuda)
  else()
    # zorder.cuda.status() says why: the reason above, as a C string.
    string(REPLACE "\\" "\\\\" _zorder_why "${ZORDER_CUDA_NOT_BUILT}")
    string(REPLACE "\"" "\\\"" _zorder_why "${_zorder_why}")
    file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/generated/zorder_cuda_not_built.h
         CONTENT "#define ZORDER_CUDA_NOT_BUILT \"@_zorder_why@\"\n" @ONLY)
    target_sources(_core PRIVATE src/python/bind_cuda_absent.cpp)
    target_include_directories(_core PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
  endif()
  install(TARGETS _core LIBRARY DESTINATION zorder)
  if(DEFINED SKBUILD_PROJECT_VERSION AND NOT SKBUILD_PROJECT_VERSION VERSION_EQUAL PROJECT_VERSION)
    message(FATAL_ERROR "wheel version ${SKBUILD_PROJECT_VERSION} differs from VERSION's ${PROJECT_VERSION}")
  endif()
  file(CONFIGURE OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/_version.py"
       CONTENT "__version__ = \"${PROJECT_VERSION}\"  # written by CMake from the VERSION file\n")
  install(FILES "${CMAKE_CURRENT_BINARY_DIR}/_version.py" DESTINATION zorder)
  if(ZORDER_HAVE_MPI)
    # zorder.distributed: the communicator comes from mpi4py at run time.
    nanobind_add_module(_mpi NB_STATIC NOMINSIZE src/python/mpi_module.cpp)
    target_link_libraries(_mpi PRIVATE zorder::zorder MPI::MPI_CXX)
    install(TARGETS _mpi LIBRARY DESTINATION zorder)
  endif()
  # Type stubs of the module as built (with or without the CUDA classes),
  # written by nanobind's stubgen at build time; the facade modules carry
  # their own annotations and python/zorder/py.typed marks the package typed.
  nanobind_add_stub(_core_stub MODULE _core OUTPUT _core.pyi PYTHON_PATH $<TARGET_FILE_DIR:_core> DEPENDS _core)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_core.pyi DESTINATION zorder)
else()
  include(GNUInstallDirs)
  include(CMakePackageConfigHelpers)
  install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(TARGETS zorder EXPORT zorderTargets)
  if(ZORDER_HAVE_CUDA)
    set_target_properties(zorder_cuda PROPERTIES EXPORT_NAME cuda)
    install(TARGETS zorder_cuda EXPORT zorderTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
  endif()
  install(EXPORT zorderTargets NAMESPACE zorder:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/zorder)
  configure_package_config_file(cmake/zorderConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/zorderConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/zorder)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/zorderConfigVersion.cmake
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/zorderConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/zorderConfigVersion.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/zorder)

  if(ZORDER_BUILD_TESTS)
    enable_testing()
    add_subdirectory(tests/cpp)
    add_test(NAME CMake.CudaRule COMMAND ${CMAKE_COMMAND} -P ${PROJECT_SOURCE_DIR}/tests/cmake/cuda_rule.cmake)
    # The Python module's CUDA bindings, compiled (not linked) against the
    # backend where both are at hand, so that the test build checks them:
    # pip builds them only where a GPU is (cmake/zorder_cuda.cmake).
    if(ZORDER_HAVE_CUDA)
      find_package(Python 3.9 QUIET COMPONENTS Interpreter Development.Module)
      if(Python_FOUND AND NOT nanobind_DIR)
        execute_process(COMMAND ${Python_EXECUTABLE} -m nanobind --cmake_dir OUTPUT_VARIABLE nanobind_DIR
                        OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
      endif()
      find_package(nanobind CONFIG QUIET)
      if(Python_FOUND AND nanobind_FOUND)
        add_library(zorder_bind_cuda_check OBJECT src/python/bind_cuda.cpp)
        target_include_directories(zorder_bind_cuda_check PRIVATE ${NB_DIR}/include)
        target_link_libraries(zorder_bind_cuda_check PRIVATE zorder::cuda Python::Module)
        set_target_properties(zorder_bind_cuda_check PROPERTIES POSITION_INDEPENDENT_CODE ON)
      else()
        message(STATUS "zorder: Python or nanobind not found: src/python/bind_cuda.cpp is not compiled here")
      endif()
    endif()
  endif()
  if(ZORDER_BUILD_BENCH)
    add_subdirectory(bench)
  endif()
endif()
