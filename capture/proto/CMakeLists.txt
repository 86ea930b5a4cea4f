# MCAP recordings carry their frames as protobuf messages of capture's own schema, with images in
# Foxglove's published schemas beside them; exports of the map use Foxglove's schemas too. Generated
# here, below every layer that writes or reads MCAP. (Protobuf names each file by its path under
# this folder, "foxglove/Pose.proto", which is what the schemas' imports say.)
find_package(Protobuf REQUIRED)
set(_schemas
    parasight/capture/recorded_frame.proto
    foxglove/Vector3.proto
    foxglove/Quaternion.proto
    foxglove/Pose.proto
    foxglove/CompressedImage.proto
    foxglove/RawImage.proto
    foxglove/PackedElementField.proto
    foxglove/PointCloud.proto
    foxglove/FrameTransform.proto
    foxglove/PosesInFrame.proto)
parasight_add_layer_library(capture parasight_capture_schemas LINK protobuf::libprotobuf)
protobuf_generate(TARGET parasight_capture_schemas LANGUAGE cpp PROTOS ${_schemas}
                  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(parasight_capture_schemas PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
# protoc's output is not ours to keep warning-free.
target_compile_options(parasight_capture_schemas PRIVATE -w)
