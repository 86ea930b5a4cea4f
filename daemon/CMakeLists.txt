add_subdirectory(reconstruction)
add_subdirectory(tracking)
add_subdirectory(server)
