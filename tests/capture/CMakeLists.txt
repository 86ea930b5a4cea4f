parasight_add_test(capture source_uri source_uri_test.cpp LINK parasight_capture)
parasight_add_test(capture synthetic_camera synthetic_camera_test.cpp LINK parasight_capture opencv_imgproc TIMEOUT 20)
parasight_add_test(capture synthetic_source synthetic_source_test.cpp LINK parasight_capture)

# The scripted V4L2 kernel fake the backend's tests drive.
add_library(parasight_fake_v4l2 STATIC support/fake_v4l2.cpp)
target_include_directories(parasight_fake_v4l2 PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(parasight_fake_v4l2 PUBLIC parasight_capture opencv_core opencv_imgcodecs)
parasight_warnings(parasight_fake_v4l2)
parasight_add_test(capture v4l2_source v4l2_source_test.cpp LINK parasight_fake_v4l2)
parasight_add_test(capture decode decode_test.cpp LINK parasight_capture opencv_imgproc)
parasight_add_test(capture replay replay_test.cpp LINK parasight_fake_v4l2 opencv_imgcodecs opencv_videoio)
parasight_add_test(capture libcamera libcamera_source_test.cpp LINK parasight_capture)
