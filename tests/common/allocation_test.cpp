#include "parasight/common/allocation.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include "support/sanitizers.h"

namespace parasight {
namespace {

#if defined(__GLIBC__) && !PARASIGHT_ASAN
// Bytes held in mmapped blocks after allocating (and touching) `bytes`, minus before.
long MappedGrowth(std::size_t bytes, void** block) {
  const long before = static_cast<long>(mallinfo2().hblkhd);
  *block = std::malloc(bytes);
  if (*block != nullptr) std::memset(*block, 1, bytes);
  return static_cast<long>(mallinfo2().hblkhd) - before;
}
#endif

TEST(Allocation, BuffersOfAFewMegabytesComeFromTheHeapOnceLargeAllocationsAreRecycled) {
#if !defined(__GLIBC__) || PARASIGHT_ASAN
  GTEST_SKIP() << "glibc's own allocator only (a sanitizer replaces it)";
#else
  constexpr std::size_t kMiB = 1024 * 1024;
  void* block = nullptr;
  // glibc's default: a block larger than any freed before is mapped afresh.
  EXPECT_GE(MappedGrowth(20 * kMiB, &block), static_cast<long>(20 * kMiB));
  std::free(block);
  RecycleLargeAllocations();
  EXPECT_EQ(MappedGrowth(28 * kMiB, &block), 0) << "a 28 MiB block was mapped, not taken from the heap";
  std::free(block);
#endif
}

}  // namespace
}  // namespace parasight
