# biped::server: codec, simulation manager, sessions; and the biped-server executable.
find_package(Boost 1.74 REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(Threads REQUIRED)

add_library(biped_server
  src/access.cpp
  src/codec.cpp
  src/config.cpp
  src/foxglove_protocol.cpp
  src/manager.cpp
  src/metrics.cpp
  src/net/foxglove_session.cpp
  src/net/http_session.cpp
  src/net/lingering_close.cpp
  src/net/mailbox.cpp
  src/net/outbound_queue.cpp
  src/net/send_queue.cpp
  src/net/ws_session.cpp
  src/recording.cpp
  src/runs/archive.cpp
  src/runs/downloads.cpp
  src/runs/fanout.cpp
  src/runs/history.cpp
  src/runs/owners.cpp
  src/runs/pacer.cpp
  src/runs/resolve.cpp
  src/runs/run_table.cpp
  src/runs/wire.cpp
  src/server.cpp
  src/static_files.cpp
  src/sweeps.cpp
  src/wire_step.cpp)
add_library(biped::server ALIAS biped_server)
target_include_directories(biped_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(biped_server
  PUBLIC biped::proto biped::core biped::core_io
  PRIVATE biped::mcap biped_server_net Threads::Threads biped_warnings)

# The sessions' headers (src/net) and what compiling against them takes: the session tests
# instantiate the sessions on beast::test::stream with the same definitions as the server.
add_library(biped_server_net INTERFACE)
target_include_directories(biped_server_net INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(biped_server_net INTERFACE Boost::headers spdlog::spdlog fmt::fmt biped::mcap)
target_compile_definitions(biped_server_net INTERFACE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)

add_executable(biped-server src/main.cpp)
target_link_libraries(biped-server PRIVATE biped::server spdlog::spdlog fmt::fmt biped_warnings)
install(TARGETS biped-server RUNTIME DESTINATION bin)
