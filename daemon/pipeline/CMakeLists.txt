# pipeline: threads and bounded queues wiring capture -> tracking -> (reconstruction) -> server.
parasight_add_layer_library(pipeline parasight_pipeline
  SOURCES src/pipeline.cpp
  LINK parasight_common parasight_capture parasight_tracking parasight_reconstruction parasight_proto parasight_server Threads::Threads)
