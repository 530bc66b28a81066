# biped::proto: the wire schema, compiled by protoc.
find_package(Protobuf REQUIRED)

add_library(biped_proto biped/v1/biped.proto)
add_library(biped::proto ALIAS biped_proto)
protobuf_generate(TARGET biped_proto LANGUAGE cpp
                  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
                  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(biped_proto SYSTEM PUBLIC ${CMAKE_CURRENT_BINARY_DIR} ${Protobuf_INCLUDE_DIRS})
target_link_libraries(biped_proto PUBLIC ${Protobuf_LIBRARIES})
set_target_properties(biped_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)
