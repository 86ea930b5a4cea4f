parasight_add_test(proto framing framing_test.cpp LINK parasight_proto Threads::Threads)
