# The in-process Python module biped (clients/python), tested with Debian's pytest against the
# biped-sim binary built beside it: the same requests must give the same bytes. One ctest entry
# per test file; the timing ones (threads, speed) run alone so that other tests do not share
# their two cores. The notebook is executed with nbclient (python3-nbclient, python3-ipykernel).
if(NOT TARGET biped_python)
  return()
endif()

set(_env
  BIPED_SIM=$<TARGET_FILE:biped-sim>
  PYTHONPATH=${BIPED_PYTHON_PACKAGE_DIR}
  BIPED_NOTEBOOK=${PROJECT_SOURCE_DIR}/clients/python/notebooks/paper.ipynb
  PYTHONDONTWRITEBYTECODE=1
  PYDEVD_DISABLE_FILE_VALIDATION=1)
if(BIPED_PYTHON_GEN_DIR)
  list(APPEND _env BIPED_PROTO_PY=${BIPED_PYTHON_GEN_DIR})
endif()

foreach(suite run errors threads sweep memory notebook speed install)
  add_test(NAME python_${suite}
           COMMAND ${Python_EXECUTABLE} -m pytest -q -s -p no:cacheprovider
                   ${CMAKE_CURRENT_SOURCE_DIR}/test_${suite}.py
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(python_${suite} PROPERTIES ENVIRONMENT "${_env}" TIMEOUT 600 LABELS python)
endforeach()
set_tests_properties(python_threads python_speed PROPERTIES RUN_SERIAL TRUE)
