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
biped_test(test_biped_sim_cli core/test_biped_sim_cli.cpp)
target_link_libraries(test_biped_sim_cli PRIVATE nlohmann_json::nlohmann_json)
target_compile_definitions(test_biped_sim_cli PRIVATE BIPED_SIM_PATH="$<TARGET_FILE:biped-sim>")
add_dependencies(test_biped_sim_cli biped-sim)

foreach(dir server clients)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
