# Server tests: a real server on loopback (in this process, or the biped-server binary) and
# real sockets.
find_package(Boost 1.74 REQUIRED)

add_library(biped_ws_client STATIC ws_client.cpp)
target_include_directories(biped_ws_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(biped_ws_client PUBLIC biped::server biped::client_transport PRIVATE biped_warnings)

find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)

if(BIPED_SANITIZE)
  set(_biped_sanitized 1)
else()
  set(_biped_sanitized 0)
endif()

function(biped_server_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE biped_ws_client biped::server biped::core biped::core_io
                        spdlog::spdlog fmt::fmt GTest::gtest GTest::gtest_main biped_warnings)
  target_compile_definitions(${name} PRIVATE
    BIPED_TEST_WEB_ROOT="${PROJECT_SOURCE_DIR}/web"
    BIPED_SIM_PATH="$<TARGET_FILE:biped-sim>"
    BIPED_SERVER_PATH="$<TARGET_FILE:biped-server>"
    # a sanitizer's quarantine and slowdown make the memory and timing bounds meaningless:
    # those tests still run every path but leave their bounds to the release build
    BIPED_SANITIZED=${_biped_sanitized})
  add_dependencies(${name} biped-sim biped-server)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 180 LABELS server)
endfunction()

biped_server_test(test_server_codec test_codec.cpp)
biped_server_test(test_server_foxglove_protocol test_foxglove_protocol.cpp)
biped_server_test(test_server_wire_step test_wire_step.cpp)
biped_server_test(test_server_static test_static_files.cpp)
biped_server_test(test_server_api test_api.cpp)
biped_server_test(test_server_determinism test_determinism.cpp)
biped_server_test(test_server_slow_reader test_slow_reader.cpp)
biped_server_test(test_server_shutdown test_shutdown.cpp)
biped_server_test(test_server_recording test_recording.cpp)
biped_server_test(test_server_recording_restart test_recording_restart.cpp)
biped_server_test(test_server_hostile test_hostile.cpp)
biped_server_test(test_server_same_run_everywhere test_same_run_everywhere.cpp)
biped_server_test(test_server_step_requests test_step_requests.cpp)
biped_server_test(test_server_download_memory test_download_memory.cpp)
biped_server_test(test_server_ownership test_ownership.cpp)
biped_server_test(test_server_history test_history.cpp)

# The network side without a server: the outbound queue on its own, and the sessions on
# beast::test::stream against a fake application (fake_session_host.hpp), no sockets.
function(biped_net_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE biped::server biped_server_net GTest::gtest GTest::gtest_main
                        biped_warnings)
  # GCC 12 with AddressSanitizer warns falsely that Beast's HTTP response parser reads an
  # uninitialised optional (boost/beast/http/impl/basic_parser.hpp): these tests parse responses
  if(BIPED_SANITIZE)
    target_compile_options(${name} PRIVATE -Wno-maybe-uninitialized)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120 LABELS server)
endfunction()

biped_net_test(test_server_outbound_queue test_outbound_queue.cpp)
biped_net_test(test_server_sessions test_ws_session.cpp test_http_session.cpp fake_session_host.cpp)

# The manager's run table on its own, on runs that never step: the same harness, no sockets.
biped_net_test(test_server_run_table test_run_table.cpp)
