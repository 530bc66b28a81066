# Client tests: bipedctl and the Python client against a real biped-server on loopback, run by
# Debian's pytest (/usr/bin/python3 has python3-websockets and python3-protobuf).
set(BIPED_TEST_PYTHON /usr/bin/python3 CACHE FILEPATH "Python with websockets, protobuf and pytest")

set(_env
  BIPED_SERVER=$<TARGET_FILE:biped-server>
  BIPEDCTL=$<TARGET_FILE:bipedctl>
  BIPED_SIM=$<TARGET_FILE:biped-sim>
  BIPED_PROTO_PY=${BIPED_PYTHON_GEN_DIR}
  PYTHONPATH=${PROJECT_SOURCE_DIR}/clients/python
  PYTHONDONTWRITEBYTECODE=1)

foreach(suite bipedctl python_client)
  add_test(NAME clients_${suite}
           COMMAND ${BIPED_TEST_PYTHON} -m pytest -q -p no:cacheprovider
                   ${CMAKE_CURRENT_SOURCE_DIR}/test_${suite}.py
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  # a sanitized server runs the suites several times slower
  if(BIPED_SANITIZE)
    set(_timeout 1500)
  else()
    set(_timeout 300)
  endif()
  set_tests_properties(clients_${suite} PROPERTIES ENVIRONMENT "${_env}" TIMEOUT ${_timeout} LABELS clients)
endforeach()
