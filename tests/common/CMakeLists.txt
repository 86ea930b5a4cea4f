parasight_add_test(common pose pose_test.cpp LINK parasight_common)
parasight_add_test(common intrinsics intrinsics_test.cpp LINK parasight_common)
parasight_add_test(common status status_test.cpp LINK parasight_common)
parasight_add_test(common allocation allocation_test.cpp LINK parasight_common)
