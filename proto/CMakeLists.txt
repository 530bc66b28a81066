# biped::proto: the wire schema, compiled by protoc; and Foxglove's scene schemas (foxglove/,
# vendored from @foxglove/schemas, MIT) that the recordings' scene channel uses.
find_package(Protobuf REQUIRED)

set(BIPED_FOXGLOVE_PROTOS ArrowPrimitive Color CubePrimitive CylinderPrimitive KeyValuePair
    LinePrimitive ModelPrimitive Point3 Pose Quaternion SceneEntity SceneEntityDeletion
    SceneUpdate SpherePrimitive TextPrimitive TriangleListPrimitive Vector3)
list(TRANSFORM BIPED_FOXGLOVE_PROTOS PREPEND foxglove/)
list(TRANSFORM BIPED_FOXGLOVE_PROTOS APPEND .proto)
add_library(biped_proto biped/v1/biped.proto ${BIPED_FOXGLOVE_PROTOS})
add_library(biped::proto ALIAS biped_proto)
protobuf_generate(TARGET biped_proto LANGUAGE cpp
                  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
                  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(biped_proto SYSTEM PUBLIC ${CMAKE_CURRENT_BINARY_DIR} ${Protobuf_INCLUDE_DIRS})
target_link_libraries(biped_proto PUBLIC ${Protobuf_LIBRARIES})
set_target_properties(biped_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)
