# programs layer: command-line tools and the file formats they write.
add_subdirectory(io)
add_subdirectory(parasight)
add_subdirectory(web)
