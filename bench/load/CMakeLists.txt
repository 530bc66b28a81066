# Server load generator (a Beast client) and the frame-encoding benchmark.
find_package(Boost 1.74 REQUIRED)

add_executable(biped-load loadgen.cpp)
target_link_libraries(biped-load PRIVATE biped::server Boost::headers Threads::Threads biped_warnings)
target_compile_definitions(biped-load PRIVATE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)

add_executable(bench_frame_encode frame_encode_bench.cpp)
target_link_libraries(bench_frame_encode PRIVATE biped::server benchmark::benchmark biped_warnings)

add_executable(bench_recording recording_bench.cpp)
target_link_libraries(bench_recording PRIVATE biped::server benchmark::benchmark biped_warnings)

# The load generator itself works: a few real-time runs on a real server, two measurement
# windows and their summary, the server stopped cleanly (a check of the tool, not of the
# figures: those need a quiet machine, see the README).
if(BIPED_BUILD_TESTS)
  add_test(NAME load_generator_repeat
           COMMAND bash -c "out=$(\"$0\" \"$1\" --connections 4 --rate 30 --warmup 1 --duration 1 --repeat 2) || exit 1; echo \"$out\"; grep -q 'p99 under 50 ms in [0-2] of 2 repetitions' <<<\"$out\" && grep -q 'frame delay p99 *median' <<<\"$out\""
                   ${CMAKE_CURRENT_SOURCE_DIR}/run-load.sh ${PROJECT_BINARY_DIR})
  set_tests_properties(load_generator_repeat PROPERTIES LABELS "server" TIMEOUT 60)
endif()

find_package(spdlog REQUIRED)
add_executable(bench_pacer pacer_bench.cpp)
target_link_libraries(bench_pacer PRIVATE biped::server spdlog::spdlog Threads::Threads biped_warnings)
