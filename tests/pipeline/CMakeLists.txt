parasight_add_test(pipeline pipeline pipeline_test.cpp TIMEOUT 60 LINK parasight_pipeline opencv_imgproc)
