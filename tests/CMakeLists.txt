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

foreach(dir server clients)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
