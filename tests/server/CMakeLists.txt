parasight_add_test(server server server_test.cpp LINK parasight_server Threads::Threads)
parasight_add_test(server web_gateway web_gateway_test.cpp LINK parasight_server Threads::Threads)
