# biped::server: codec, simulation manager, sessions; and the biped-server executable.
find_package(Boost 1.74 REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(Threads REQUIRED)

add_library(biped_server
  src/access.cpp
  src/codec.cpp
  src/config.cpp
  src/manager.cpp
  src/metrics.cpp
  src/net.cpp
  src/recording.cpp
  src/runs/archive.cpp
  src/runs/downloads.cpp
  src/runs/fanout.cpp
  src/runs/pacer.cpp
  src/runs/resolve.cpp
  src/runs/wire.cpp
  src/static_files.cpp
  src/sweeps.cpp
  src/wire_step.cpp)
add_library(biped::server ALIAS biped_server)
target_include_directories(biped_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(biped_server
  PUBLIC biped::proto biped::core biped::core_io
  PRIVATE Boost::headers spdlog::spdlog fmt::fmt Threads::Threads biped_warnings)
target_compile_definitions(biped_server PRIVATE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)

add_executable(biped-server src/main.cpp)
target_link_libraries(biped-server PRIVATE biped::server spdlog::spdlog fmt::fmt biped_warnings)
install(TARGETS biped-server RUNTIME DESTINATION bin)
