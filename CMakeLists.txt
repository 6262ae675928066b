cmake_minimum_required(VERSION 3.18)
project(zorder VERSION 0.1.0 LANGUAGES CXX)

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

if(ZORDER_BUILD_PYTHON)
  # Built by scikit-build-core (pip install .); see pyproject.toml.
  find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(nanobind CONFIG REQUIRED)
  # NOMINSIZE: nanobind otherwise builds the module with -Os, which made every
  # stage 2-3x slower than the same headers at -O3 (measured, dragon 871K).
  nanobind_add_module(_core NB_STATIC NOMINSIZE src/python/module.cpp)
  target_link_libraries(_core PRIVATE zorder::zorder)
  install(TARGETS _core LIBRARY DESTINATION zorder)
else()
  include(GNUInstallDirs)
  include(CMakePackageConfigHelpers)
  install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(TARGETS zorder EXPORT zorderTargets)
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
  endif()
  if(ZORDER_BUILD_BENCH)
    add_subdirectory(bench)
  endif()
endif()
