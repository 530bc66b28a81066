# biped::mcap: a run's channels (topics, protobuf schemas, encoders) and the MCAP writer that
# records them with zstd. Beside the schema rather than in core/, which has no protobuf;
# biped-sim gets its --mcap from here.
# Debian's libzstd-dev: the header and the shared library (its CMake config also wants the
# static one, which other installs leave out)
find_path(BIPED_ZSTD_INCLUDE_DIR zstd.h REQUIRED)
find_library(BIPED_ZSTD_LIBRARY zstd REQUIRED)

add_library(biped_mcap
  src/channels.cpp
  src/run_recording.cpp
  src/writer.cpp)
add_library(biped::mcap ALIAS biped_mcap)
target_include_directories(biped_mcap PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(biped_mcap PUBLIC biped::core biped::proto PRIVATE ${BIPED_ZSTD_LIBRARY} biped_warnings)
target_include_directories(biped_mcap SYSTEM PRIVATE ${BIPED_ZSTD_INCLUDE_DIR})
if(BIPED_SANITIZE)
  target_compile_options(biped_mcap PRIVATE -UNDEBUG)
endif()

target_link_libraries(biped-sim PRIVATE biped::mcap)
target_compile_definitions(biped-sim PRIVATE BIPED_WITH_MCAP)
