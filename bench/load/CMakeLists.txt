# Server load generator (a Beast client) and the frame-encoding benchmark.
find_package(Boost 1.74 REQUIRED)

add_executable(biped-load loadgen.cpp)
target_link_libraries(biped-load PRIVATE biped::server Boost::headers Threads::Threads biped_warnings)
target_compile_definitions(biped-load PRIVATE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)

add_executable(bench_frame_encode frame_encode_bench.cpp)
target_link_libraries(bench_frame_encode PRIVATE biped::server benchmark::benchmark biped_warnings)

add_executable(bench_recording recording_bench.cpp)
target_link_libraries(bench_recording PRIVATE biped::server benchmark::benchmark biped_warnings)
