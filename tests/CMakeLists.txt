find_package(GTest REQUIRED)
include(GoogleTest)

add_library(biped_test_support INTERFACE)
target_include_directories(biped_test_support INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(biped_test_support INTERFACE biped::core GTest::gtest GTest::gtest_main
                      biped_warnings)

function(biped_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE biped_test_support)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endfunction()

biped_test(test_dynamics core/test_dynamics.cpp)
biped_test(test_simulation core/test_simulation.cpp)
biped_test(test_no_allocation core/test_no_allocation.cpp)
# the test replaces global operator new/delete with counting malloc/free wrappers
target_compile_options(test_no_allocation PRIVATE -Wno-mismatched-new-delete)
biped_test(test_paper_claims core/test_paper_claims.cpp)
target_link_libraries(test_paper_claims PRIVATE biped::core_io)
biped_test(test_params core/test_params.cpp)
target_link_libraries(test_params PRIVATE biped::core_io)
biped_test(test_sweep core/test_sweep.cpp)
target_link_libraries(test_sweep PRIVATE biped::core_io)
biped_test(test_step_metrics core/test_step_metrics.cpp)
target_link_libraries(test_step_metrics PRIVATE biped::core_io)
biped_test(test_orbit core/test_orbit.cpp)
biped_test(test_push core/test_push.cpp)
biped_test(test_ground core/test_ground.cpp)
biped_test(test_tree core/test_tree.cpp)
biped_test(test_articulated core/test_articulated.cpp)

# the cross-check against MuJoCo (Debian's libmujoco-dev, scripts/install-deps test); where it
# is missing, a test that reports itself skipped
find_path(MUJOCO_INCLUDE_DIR mujoco/mujoco.h)
find_library(MUJOCO_LIB mujoco)
if(MUJOCO_INCLUDE_DIR AND MUJOCO_LIB)
  biped_test(test_mujoco core/test_mujoco.cpp)
  target_include_directories(test_mujoco SYSTEM PRIVATE ${MUJOCO_INCLUDE_DIR})
  target_link_libraries(test_mujoco PRIVATE ${MUJOCO_LIB})
else()
  add_test(NAME test_mujoco_skipped
           COMMAND sh -c "echo 'libmujoco-dev not found: skipped (scripts/install-deps test installs it)'; exit 77")
  set_tests_properties(test_mujoco_skipped PROPERTIES SKIP_RETURN_CODE 77)
endif()
biped_test(test_biped_sim_cli core/test_biped_sim_cli.cpp)
target_link_libraries(test_biped_sim_cli PRIVATE nlohmann_json::nlohmann_json)
target_compile_definitions(test_biped_sim_cli PRIVATE BIPED_SIM_PATH="$<TARGET_FILE:biped-sim>")
add_dependencies(test_biped_sim_cli biped-sim)

# the service's tests need the service (BIPED_BUILD_SERVICE=OFF builds the core alone); the
# Python module's, the module
set(_biped_test_dirs)
if(BIPED_BUILD_SERVICE)
  list(APPEND _biped_test_dirs server mcap foxglove clients)
endif()
list(APPEND _biped_test_dirs python)
if(BIPED_BUILD_SERVICE)
  list(APPEND _biped_test_dirs browser)
endif()
foreach(dir ${_biped_test_dirs})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()

# scripts/run on a machine without Node.js fails loudly at its vendor step (a copy of the
# scripts, PATH without node, npm or cmake; nothing installed, built or served)
add_test(NAME scripts_run_without_node
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/scripts/vendor_without_node.sh ${PROJECT_SOURCE_DIR})
set_tests_properties(scripts_run_without_node PROPERTIES TIMEOUT 60 LABELS scripts)

# the core alone (BIPED_BUILD_SERVICE=OFF: no protobuf, Boost or server) still configures, tests
# and benchmarks included
add_test(NAME cmake_core_only_configures
         COMMAND ${CMAKE_COMMAND} -S ${PROJECT_SOURCE_DIR} -B ${CMAKE_CURRENT_BINARY_DIR}/core-only
                 -DBIPED_BUILD_SERVICE=OFF -DBIPED_BUILD_PYTHON=OFF -DCMAKE_BUILD_TYPE=Release)
set_tests_properties(cmake_core_only_configures PROPERTIES TIMEOUT 120 LABELS scripts)
