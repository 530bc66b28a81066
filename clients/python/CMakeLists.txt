# The in-process Python module `biped`: the core bound with pybind11 (src/module.cpp) as
# biped._core, beside the pure-Python part of the package (biped/). The build assembles the
# whole package in ${BIPED_PYTHON_PACKAGE_DIR}/biped, so that
#   PYTHONPATH=build/clients/python/package python3 -c "import biped"
# imports what was just built; `pip install clients/python` builds the same target (setup.py).
set(BIPED_PYTHON_PACKAGE_DIR ${CMAKE_CURRENT_BINARY_DIR}/package CACHE INTERNAL "")

pybind11_add_module(biped_python MODULE NO_EXTRAS src/module.cpp)
target_link_libraries(biped_python PRIVATE biped::core biped::core_io biped_warnings)
set_target_properties(biped_python PROPERTIES
  OUTPUT_NAME _core
  LIBRARY_OUTPUT_DIRECTORY ${BIPED_PYTHON_PACKAGE_DIR}/biped
  CXX_VISIBILITY_PRESET hidden)
# a static core in a shared module
set_target_properties(biped_core biped_core_io PROPERTIES POSITION_INDEPENDENT_CODE ON)

set(_python_sources biped/__init__.py biped/__init__.pyi biped/py.typed)
set(_copied)
foreach(f ${_python_sources})
  set(_out ${BIPED_PYTHON_PACKAGE_DIR}/${f})
  add_custom_command(OUTPUT ${_out}
                     COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/${f} ${_out}
                     DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${f})
  list(APPEND _copied ${_out})
endforeach()
add_custom_target(biped_python_package ALL DEPENDS ${_copied})
add_dependencies(biped_python biped_python_package)
target_compile_definitions(biped_python PRIVATE BIPED_VERSION="${PROJECT_VERSION}")
