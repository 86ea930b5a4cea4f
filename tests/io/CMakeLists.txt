parasight_add_test(io formats formats_test.cpp LINK parasight_io)
