add_subdirectory(common)
add_subdirectory(capture)
add_subdirectory(tracking)
add_subdirectory(reconstruction)
