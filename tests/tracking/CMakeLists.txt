parasight_add_test(tracking tracker tracking_test.cpp LONG TIMEOUT 40 LINK parasight_tracking parasight_capture opencv_imgproc)
