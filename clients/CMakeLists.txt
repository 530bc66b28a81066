# Scripted clients: the bipedctl command line tool (C++, Beast) and the Python package's
# protobuf module, generated from proto/ into the build dir.
find_package(Boost 1.74 REQUIRED)
find_package(Protobuf REQUIRED)
find_package(Threads REQUIRED)

# The C++ clients' transport (WebSocket and HTTP GET, blocking with timeouts): bipedctl and the
# server's tests share it. Beast lives in transport.cpp only; bipedctl's main.cpp knows the
# schema, not the sockets.
add_library(biped_client_transport STATIC transport/transport.cpp)
add_library(biped::client_transport ALIAS biped_client_transport)
target_include_directories(biped_client_transport PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/transport/include)
target_link_libraries(biped_client_transport PRIVATE Boost::headers Threads::Threads biped_warnings)
target_compile_definitions(biped_client_transport PRIVATE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)

add_executable(bipedctl bipedctl/main.cpp)
target_link_libraries(bipedctl PRIVATE biped::client_transport biped::proto Threads::Threads biped_warnings)
install(TARGETS bipedctl RUNTIME DESTINATION bin)

# biped_pb2.py for clients/python (found through BIPED_PROTO_PY, see clients/python/README.md)
set(BIPED_PYTHON_GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/python-gen CACHE INTERNAL "")
set(_proto ${PROJECT_SOURCE_DIR}/proto/biped/v1/biped.proto)
set(_pb2 ${BIPED_PYTHON_GEN_DIR}/biped/v1/biped_pb2.py)
add_custom_command(
  OUTPUT ${_pb2}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${BIPED_PYTHON_GEN_DIR}
  COMMAND ${Protobuf_PROTOC_EXECUTABLE} --python_out=${BIPED_PYTHON_GEN_DIR}
          -I ${PROJECT_SOURCE_DIR}/proto ${_proto}
  DEPENDS ${_proto}
  COMMENT "Generating the Python protobuf module")
add_custom_target(biped_python_proto ALL DEPENDS ${_pb2})
