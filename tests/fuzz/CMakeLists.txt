# libFuzzer targets, one per input the service parses from outside: client messages in both
# encodings, Foxglove client messages, parameter and scenario texts and sweep files, model files, HTTP request paths.
# Built by tests/fuzz/run.sh with clang and BIPED_SANITIZE=fuzzer-no-link,address,undefined, so
# the libraries they call are instrumented for coverage as well as checked.
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "BIPED_FUZZ needs clang (libFuzzer); configure with CXX=clang++")
endif()
if(NOT BIPED_SANITIZE MATCHES "fuzzer-no-link")
  message(WARNING "BIPED_FUZZ without BIPED_SANITIZE=fuzzer-no-link,...: the libraries are not "
                  "instrumented and the fuzzer sees only the targets' own coverage")
endif()

add_custom_target(biped_fuzz)

# The server units under test, compiled here from their sources rather than by linking all of
# biped::server: the fuzz build then needs neither Beast nor the session code.
add_library(biped_fuzz_server_units STATIC
  ${PROJECT_SOURCE_DIR}/server/src/codec.cpp
  ${PROJECT_SOURCE_DIR}/server/src/foxglove_protocol.cpp
  ${PROJECT_SOURCE_DIR}/server/src/static_files.cpp)
target_include_directories(biped_fuzz_server_units PUBLIC ${PROJECT_SOURCE_DIR}/server/include)
target_link_libraries(biped_fuzz_server_units
  PUBLIC biped::proto biped::core PRIVATE biped::mcap nlohmann_json::nlohmann_json biped_warnings)

function(biped_fuzz_target name)
  add_executable(${name} ${name}.cpp)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(${name} PRIVATE ${ARGN} biped_warnings)
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  add_dependencies(biped_fuzz ${name})
endfunction()

biped_fuzz_target(fuzz_codec_json biped_fuzz_server_units)
biped_fuzz_target(fuzz_codec_binary biped_fuzz_server_units)
biped_fuzz_target(fuzz_params biped::core biped::core_io)
biped_fuzz_target(fuzz_model_json biped::core biped::core_io)
biped_fuzz_target(fuzz_static_path biped_fuzz_server_units)
biped_fuzz_target(fuzz_foxglove biped_fuzz_server_units)
