#pragma once
// Large buffers recycled instead of mapped afresh: a frame's pyramid, score images and sample
// grids are a few megabytes each, allocated and freed every frame. glibc serves such blocks
// with mmap and returns them with munmap, so every frame faults in and zeroes its pages again;
// on TUM fr1_rpy (640x480) those faults cost about a fifth of the tracker's time and half of its
// feature detection. Keeping them on the heap reuses the same pages; the heap
// then holds on to its peak (tens of megabytes), which a camera service keeps anyway.

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace parasight {

// Call once at the start of main(), before threads start. A no-op off glibc.
inline void RecycleLargeAllocations() {
#if defined(__GLIBC__)
  // The largest threshold glibc accepts on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX, 32 MiB): blocks
  // up to it come from the heap.
  mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024);
  // Free memory at the top of the heap is given back to the system only above this.
  mallopt(M_TRIM_THRESHOLD, 256 * 1024 * 1024);
#endif
}

}  // namespace parasight
