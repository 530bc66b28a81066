cmake_minimum_required(VERSION 3.25)
project(biped_running VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(BIPED_WERROR "Treat warnings as errors" OFF)
set(BIPED_SANITIZE "" CACHE STRING "Sanitizers to build with: address,undefined | thread | empty")
option(BIPED_BUILD_TESTS "Build the tests" ${PROJECT_IS_TOP_LEVEL})
option(BIPED_BUILD_BENCH "Build the benchmarks" ${PROJECT_IS_TOP_LEVEL})

add_library(biped_warnings INTERFACE)
target_compile_options(biped_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion
                       -Wno-sign-conversion $<$<BOOL:${BIPED_WERROR}>:-Werror>)
if(BIPED_SANITIZE)
  add_compile_options(-fsanitize=${BIPED_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${BIPED_SANITIZE})
endif()

find_package(Eigen3 3.4 CONFIG REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)

add_subdirectory(core)
# the service: schema, server and clients build when their dependencies are present
foreach(dir proto server clients)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()

if(BIPED_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(BIPED_BUILD_BENCH)
  add_subdirectory(bench)
endif()
