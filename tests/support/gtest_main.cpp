// The GoogleTest entry point for every parasight test: like gtest_main, except that a run in which
// every test that ran was skipped (no camera, no shared data) exits 77, which CTest reports as
// "skipped" rather than "passed".

#include <gtest/gtest.h>

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  const int result = RUN_ALL_TESTS();
  const ::testing::UnitTest& unit = *::testing::UnitTest::GetInstance();
  if (result == 0 && unit.test_to_run_count() > 0 && unit.skipped_test_count() == unit.test_to_run_count()) {
    return 77;
  }
  return result;
}
