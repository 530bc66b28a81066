# The Foxglove WebSocket endpoint driven by the protocol's own client library
# (@foxglove/ws-protocol, protobufjs for the messages; Node, with `npm ci` in this folder:
# scripts/test does it). The test starts biped-server itself; skipped (77) without node or
# before `npm ci` here.
find_program(BIPED_NODE_EXECUTABLE node)
if(NOT BIPED_NODE_EXECUTABLE)
  set(BIPED_NODE_EXECUTABLE node)
endif()
add_test(NAME foxglove_ws_protocol_client
         COMMAND sh -c "command -v '${BIPED_NODE_EXECUTABLE}' >/dev/null && test -d node_modules/@foxglove/ws-protocol || { echo 'skipped: needs node and npm ci in tests/foxglove (scripts/test does it)'; exit 77; }; exec '${BIPED_NODE_EXECUTABLE}' --test --test-concurrency=1 --test-reporter=spec foxglove.test.mjs"
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(foxglove_ws_protocol_client PROPERTIES
  TIMEOUT 300
  SKIP_RETURN_CODE 77
  LABELS "mcap;foxglove"
  ENVIRONMENT "BIPED_SERVER_PATH=$<TARGET_FILE:biped-server>;BIPED_WEB_ROOT=${PROJECT_SOURCE_DIR}/web")
