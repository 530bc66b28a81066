find_package(benchmark REQUIRED)
add_executable(bench_core core_bench.cpp)
target_link_libraries(bench_core PRIVATE biped::core benchmark::benchmark biped_warnings)

# the load generator and the server benchmarks need the service
if(BIPED_BUILD_SERVICE AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/load/CMakeLists.txt)
  add_subdirectory(load)
endif()
