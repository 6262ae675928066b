# A downstream project using an installed zorder through find_package (or
# through add_subdirectory with -DZORDER_SOURCE_DIR=...). Built by the CTest
# case Consumer.* in tests/cpp/CMakeLists.txt.
cmake_minimum_required(VERSION 3.18)
project(zorder_consumer LANGUAGES CXX)
if(ZORDER_SOURCE_DIR)
  add_subdirectory(${ZORDER_SOURCE_DIR} zorder)
else()
  find_package(zorder 0.1 REQUIRED)
endif()
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE zorder::zorder)
