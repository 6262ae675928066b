find_package(GTest REQUIRED)
# ZORDER_TESTS_CORE_ONLY (the sanitizer builds of scripts/sanitize.sh): the
# library's own tests only, without the paper's baselines (bench/baselines/),
# the downstream-consumer builds and the device-code compile check.
option(ZORDER_TESTS_CORE_ONLY "Build and register only the library's own C++ tests" OFF)
add_executable(zorder_tests test_quality.cpp test_morton.cpp test_radix_tree.cpp test_bvh.cpp test_primitives.cpp test_query.cpp test_octree.cpp test_kdtree.cpp test_refit.cpp test_agglomerative.cpp test_ray.cpp test_proximity.cpp)
target_sources(zorder_tests PRIVATE test_kdtree_nd.cpp)  # the m-dimensional tree behind zorder.KDTree
target_sources(zorder_tests PRIVATE test_fixed_domain.cpp)
target_sources(zorder_tests PRIVATE test_distributed_logic.cpp)  # the distributed trees' logic, no MPI
target_sources(zorder_tests PRIVATE test_memory.cpp)
if(NOT ZORDER_TESTS_CORE_ONLY)
  target_sources(zorder_tests PRIVATE test_baselines.cpp)  # the paper's baselines (bench/baselines/)
endif()
target_link_libraries(zorder_tests PRIVATE zorder::zorder GTest::gtest GTest::gtest_main)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(zorder_tests PRIVATE -Wall -Wextra -Wpedantic -Werror)
endif()
# ZORDER_TESTS_UNITY (the test command's three builds of this target): the
# test files compiled in four groups of about equal compile time, one
# translation unit each, so that the builders and queries every file uses are
# instantiated and optimised once per group instead of once per file
# (docs/decisions.md#unity-tests). Off by default, so that editing one test
# file recompiles only it. The files of one group share their anonymous
# namespaces: two of them must not define helpers of the same name (a clash
# is a compile error, or worse, another file's overload).
option(ZORDER_TESTS_UNITY "Compile the C++ tests in four unity groups" OFF)
if(ZORDER_TESTS_UNITY)
  set_target_properties(zorder_tests PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
  set_source_files_properties(test_query.cpp test_agglomerative.cpp test_kdtree.cpp test_primitives.cpp
                              PROPERTIES UNITY_GROUP queries)
  set_source_files_properties(test_quality.cpp test_refit.cpp test_octree.cpp test_morton.cpp
                              PROPERTIES UNITY_GROUP builders)
  set_source_files_properties(test_ray.cpp test_proximity.cpp test_kdtree_nd.cpp test_radix_tree.cpp
                              PROPERTIES UNITY_GROUP meshes)
  set_source_files_properties(test_bvh.cpp test_fixed_domain.cpp test_distributed_logic.cpp test_memory.cpp
                              test_baselines.cpp PROPERTIES UNITY_GROUP trees)
endif()
include(GoogleTest)
gtest_discover_tests(zorder_tests DISCOVERY_TIMEOUT 60)

# The CUDA backend against the CPU backend (GPU cases skip without a device).
if(TARGET zorder::cuda)
  add_executable(zorder_cuda_tests test_cuda.cpp)
  target_link_libraries(zorder_cuda_tests PRIVATE zorder::cuda GTest::gtest GTest::gtest_main)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(zorder_cuda_tests PRIVATE -Wall -Wextra -Wpedantic -Werror)
  endif()
  gtest_discover_tests(zorder_cuda_tests DISCOVERY_TIMEOUT 60)
endif()

# The distributed trees under mpirun, P = 1..4 ranks (oversubscribed where
# the machine has fewer cores; Open MPI refuses to run as root, as CI does,
# unless told), each run with a timeout: a hang fails instead of blocking CI.
if(ZORDER_HAVE_MPI)
  add_executable(zorder_distributed_tests test_distributed.cpp)
  target_link_libraries(zorder_distributed_tests PRIVATE zorder::zorder MPI::MPI_CXX GTest::gtest)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(zorder_distributed_tests PRIVATE -Wall -Wextra -Wpedantic -Werror)
  endif()
  execute_process(COMMAND ${MPIEXEC_EXECUTABLE} --version OUTPUT_VARIABLE _mpiexec_version ERROR_QUIET)
  set(_oversubscribe "")
  if(_mpiexec_version MATCHES "Open MPI|OpenRTE")
    set(_oversubscribe --oversubscribe)
  endif()
  foreach(np 1 2 3 4)
    add_test(NAME Distributed.Ranks${np}
             COMMAND ${MPIEXEC_EXECUTABLE} ${_oversubscribe} ${MPIEXEC_NUMPROC_FLAG} ${np} ${MPIEXEC_PREFLAGS}
                     $<TARGET_FILE:zorder_distributed_tests> ${MPIEXEC_POSTFLAGS})
    set_tests_properties(Distributed.Ranks${np} PROPERTIES TIMEOUT 120 PROCESSORS ${np}
                         ENVIRONMENT "OMP_NUM_THREADS=1;OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1")
  endforeach()
endif()

if(ZORDER_TESTS_CORE_ONLY)
  return()
endif()

# In unity groups, a test file that leans on another file of its group (a
# helper, an include) would compile in CI and fail in the default build: each
# file is also compiled alone, for syntax and instantiation only
# (-fsyntax-only, the cheapest form: docs/decisions.md#unity-tests), as CTest
# tests.
if(ZORDER_TESTS_UNITY)
  set(_alone_includes -I${PROJECT_SOURCE_DIR}/include)
  foreach(dir IN LISTS GTEST_INCLUDE_DIRS)
    if(NOT dir IN_LIST CMAKE_CXX_IMPLICIT_INCLUDE_DIRECTORIES)
      list(APPEND _alone_includes -I${dir})
    endif()
  endforeach()
  get_target_property(_test_sources zorder_tests SOURCES)
  foreach(src IN LISTS _test_sources)
    get_filename_component(stem ${src} NAME_WE)
    add_test(NAME TestFileAlone.${stem}
             COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 ${OpenMP_CXX_FLAGS} -fsyntax-only -Wall -Wextra -Wpedantic
                     -Werror ${_alone_includes} ${CMAKE_CURRENT_SOURCE_DIR}/${src})
  endforeach()
endif()

# Device-code compile check of the element functions (no GPU needed).
find_program(ZORDER_NVCC nvcc HINTS /usr/local/cuda/bin)
if(ZORDER_NVCC)
  add_test(NAME CudaElementFunctions.CompileForDevice
           COMMAND ${ZORDER_NVCC} -std=c++17 -arch=sm_80 --fmad=false -I${PROJECT_SOURCE_DIR}/include
                   -c ${PROJECT_SOURCE_DIR}/tests/cuda/element_functions.cu
                   -o ${CMAKE_CURRENT_BINARY_DIR}/element_functions.o)
endif()

# Downstream use: install to a scratch prefix and build a consumer with
# find_package(zorder); and the same consumer through add_subdirectory.
set(_consumer_bin ${CMAKE_CURRENT_BINARY_DIR}/consumer)
add_test(NAME Consumer.FindPackage
         COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DBIN=${_consumer_bin}/fp -DMODE=find_package
                 -P ${PROJECT_SOURCE_DIR}/tests/consumer/run.cmake)
add_test(NAME Consumer.AddSubdirectory
         COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DBIN=${_consumer_bin}/as -DMODE=add_subdirectory
                 -P ${PROJECT_SOURCE_DIR}/tests/consumer/run.cmake)

# Every header compiles on its own (it includes what it uses): one translation
# unit per header under include/zorder/, each including only that header.
# Headers that need nvcc (*.cuh) are left to the CUDA build.
# The distributed trees' headers need MPI's: they are checked where it is.
file(GLOB_RECURSE ZORDER_ALL_HEADERS RELATIVE ${PROJECT_SOURCE_DIR}/include ${PROJECT_SOURCE_DIR}/include/zorder/*.hpp)
set(ZORDER_HEADER_TUS)
set(ZORDER_MPI_HEADER_TUS)
foreach(header IN LISTS ZORDER_ALL_HEADERS)
  string(MAKE_C_IDENTIFIER ${header} stem)
  set(tu ${CMAKE_CURRENT_BINARY_DIR}/headers/${stem}.cpp)
  file(CONFIGURE OUTPUT ${tu} CONTENT "#include \"${header}\"\n#include \"${header}\"  // and its include guard\n")
  if(header MATCHES "distributed")
    list(APPEND ZORDER_MPI_HEADER_TUS ${tu})
  else()
    list(APPEND ZORDER_HEADER_TUS ${tu})
  endif()
endforeach()
add_library(zorder_header_check OBJECT ${ZORDER_HEADER_TUS})
target_link_libraries(zorder_header_check PRIVATE zorder::zorder)
if(ZORDER_HAVE_MPI)
  target_sources(zorder_header_check PRIVATE ${ZORDER_MPI_HEADER_TUS})
  target_link_libraries(zorder_header_check PRIVATE MPI::MPI_CXX)
endif()
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(zorder_header_check PRIVATE -Wall -Wextra -Wpedantic -Werror)
endif()
