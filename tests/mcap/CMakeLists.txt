# MCAP recordings: the writer and the channels (C++), and recordings of biped-sim and of
# biped-server read with the official TypeScript reader (@mcap/core, @mcap/support for zstd,
# protobufjs for the messages; Node, with `npm ci` in this folder: scripts/test does it).
if(NOT TARGET biped::mcap)
  return()
endif()
find_path(BIPED_TEST_ZSTD_INCLUDE_DIR zstd.h REQUIRED)
find_library(BIPED_TEST_ZSTD_LIBRARY zstd REQUIRED)

function(biped_mcap_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE biped::mcap ${BIPED_TEST_ZSTD_LIBRARY} GTest::gtest GTest::gtest_main
                        biped_warnings)
  target_include_directories(${name} SYSTEM PRIVATE ${BIPED_TEST_ZSTD_INCLUDE_DIR})
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120 LABELS mcap)
endfunction()

biped_mcap_test(test_mcap_writer test_writer.cpp)
biped_mcap_test(test_mcap_channels test_channels.cpp)

# The Node test: it runs biped-sim and biped-server itself; skipped (77) without node or before
# `npm ci` here
find_program(BIPED_NODE_EXECUTABLE node)
if(NOT BIPED_NODE_EXECUTABLE)
  set(BIPED_NODE_EXECUTABLE node)
endif()
add_test(NAME mcap_read_by_official_reader
         COMMAND sh -c "command -v '${BIPED_NODE_EXECUTABLE}' >/dev/null && test -d node_modules/@mcap/core || { echo 'skipped: needs node and npm ci in tests/mcap (scripts/test does it)'; exit 77; }; exec '${BIPED_NODE_EXECUTABLE}' --test --test-concurrency=1 --test-reporter=spec mcap.test.mjs"
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(mcap_read_by_official_reader PROPERTIES
  TIMEOUT 300
  SKIP_RETURN_CODE 77
  LABELS mcap
  ENVIRONMENT "BIPED_SIM_PATH=$<TARGET_FILE:biped-sim>;BIPED_SERVER_PATH=$<TARGET_FILE:biped-server>;BIPED_WEB_ROOT=${PROJECT_SOURCE_DIR}/web")
