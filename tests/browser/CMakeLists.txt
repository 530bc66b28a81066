# The viewer in a real Chromium (Debian's, driven by playwright-core) against a real
# biped-server on loopback. Needs node, chromium, and `npm ci` in web/ and tests/browser/
# (scripts/test does both). Screenshots land in this build folder's `artifacts/`.
# The sanitizer builds rerun the core and server tests; the viewer is checked once, against the
# plain build's server (a sanitized server under real-time pacing only makes the page slower).
if(BIPED_SANITIZE)
  message(STATUS "browser tests not registered in the ${BIPED_SANITIZE} sanitizer build")
  return()
endif()

find_program(BIPED_NODE_EXECUTABLE node)
find_program(BIPED_CHROMIUM_EXECUTABLE NAMES chromium chromium-browser HINTS /usr/bin)

if(NOT BIPED_NODE_EXECUTABLE OR NOT BIPED_CHROMIUM_EXECUTABLE)
  set(missing "")
  if(NOT BIPED_NODE_EXECUTABLE)
    list(APPEND missing node)
  endif()
  if(NOT BIPED_CHROMIUM_EXECUTABLE)
    list(APPEND missing chromium)
  endif()
  string(REPLACE ";" " and " missing "${missing}")
  message(STATUS "browser tests will be skipped: ${missing} not found")
  add_test(NAME browser_viewer
           COMMAND sh -c "echo 'browser tests skipped: ${missing} not found (apt-get install nodejs npm chromium)'; exit 77")
  set_tests_properties(browser_viewer PROPERTIES SKIP_RETURN_CODE 77 LABELS browser)
  return()
endif()

add_test(NAME browser_viewer
         COMMAND ${BIPED_NODE_EXECUTABLE} --test --test-concurrency=1 --test-reporter=spec viewer.test.mjs
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(browser_viewer PROPERTIES
  TIMEOUT 420
  LABELS browser
  ENVIRONMENT "BIPED_SERVER_PATH=$<TARGET_FILE:biped-server>;BIPED_WEB_ROOT=${PROJECT_SOURCE_DIR}/web;BIPED_CHROMIUM=${BIPED_CHROMIUM_EXECUTABLE};BIPED_BROWSER_ARTIFACTS=${CMAKE_CURRENT_BINARY_DIR}/artifacts")

# Two panes' frame rate against one pane's, measured alternately in one run (the ratio is
# checked, the figures printed): on its own, so a loaded machine's timing can be rerun alone,
# and never beside another test (RUN_SERIAL: a second Chromium drawing at the same time halves
# the frame rate of whichever configuration it overlaps).
add_test(NAME browser_framerate
         COMMAND ${BIPED_NODE_EXECUTABLE} --test --test-concurrency=1 --test-reporter=spec framerate.test.mjs
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(browser_framerate PROPERTIES
  TIMEOUT 300
  RUN_SERIAL TRUE
  LABELS "browser;timing"
  ENVIRONMENT "BIPED_SERVER_PATH=$<TARGET_FILE:biped-server>;BIPED_WEB_ROOT=${PROJECT_SOURCE_DIR}/web;BIPED_CHROMIUM=${BIPED_CHROMIUM_EXECUTABLE};BIPED_BROWSER_ARTIFACTS=${CMAKE_CURRENT_BINARY_DIR}/artifacts")
