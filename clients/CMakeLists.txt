# Scripted clients: the bipedctl command line tool (C++, Beast) and the Python package's
# protobuf module, generated from proto/ into the build dir.
find_package(Boost 1.74 REQUIRED)
find_package(Protobuf REQUIRED)
find_package(Threads REQUIRED)

# Beast lives in transport.cpp only; main.cpp knows the schema, not the sockets
add_executable(bipedctl bipedctl/main.cpp bipedctl/transport.cpp)
target_link_libraries(bipedctl PRIVATE biped::proto Boost::headers Threads::Threads biped_warnings)
target_compile_definitions(bipedctl PRIVATE BOOST_BEAST_USE_STD_STRING_VIEW BOOST_ASIO_NO_DEPRECATED)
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
