#pragma once
// PARASIGHT_ASAN: 1 when this test is built under AddressSanitizer, else 0. GCC says
// __SANITIZE_ADDRESS__, clang answers __has_feature(address_sanitizer). Tests use it where ASan
// changes what they measure: time allowances, and the allocator it replaces.

#if defined(__SANITIZE_ADDRESS__)
#define PARASIGHT_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define PARASIGHT_ASAN 1
#endif
#endif
#ifndef PARASIGHT_ASAN
#define PARASIGHT_ASAN 0
#endif
