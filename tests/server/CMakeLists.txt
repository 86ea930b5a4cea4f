parasight_add_test(server server server_test.cpp LINK parasight_server Threads::Threads)
