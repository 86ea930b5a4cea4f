# proto: the parasight.v1 schema and the framing of its messages on a byte stream.
find_package(Protobuf REQUIRED)
parasight_add_layer_library(proto parasight_proto
  SOURCES src/framing.cpp src/validate.cpp
  LINK parasight_common protobuf::libprotobuf)
protobuf_generate(TARGET parasight_proto LANGUAGE cpp
                  PROTOS ${CMAKE_CURRENT_SOURCE_DIR}/parasight.proto
                  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(parasight_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
# protoc's output is not ours to keep warning-free.
set_source_files_properties(${CMAKE_CURRENT_BINARY_DIR}/parasight.pb.cc PROPERTIES COMPILE_OPTIONS "-w")
