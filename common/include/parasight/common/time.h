#pragma once
// Two clocks meet in a frame: the device's (kernel or sensor timestamp, or the recorded one during
// replay) and this process's steady clock at the moment the frame was received. They are kept
// apart in the types because they have different epochs and must never be subtracted.

#include <chrono>
#include <compare>
#include <cstdint>

namespace parasight {

// A time on the device's clock, in nanoseconds since an epoch the device chooses.
class DeviceTime {
 public:
  constexpr DeviceTime() = default;
  static constexpr DeviceTime FromNanoseconds(std::int64_t ns) { return DeviceTime(ns); }
  static constexpr DeviceTime FromSeconds(double s) {
    return DeviceTime(static_cast<std::int64_t>(s * 1e9 + (s >= 0 ? 0.5 : -0.5)));
  }
  constexpr std::int64_t nanoseconds() const { return ns_; }
  constexpr double seconds() const { return static_cast<double>(ns_) * 1e-9; }
  constexpr auto operator<=>(const DeviceTime&) const = default;

 private:
  constexpr explicit DeviceTime(std::int64_t ns) : ns_(ns) {}
  std::int64_t ns_ = 0;
};

// Signed difference between two device times, in seconds.
constexpr double SecondsBetween(DeviceTime from, DeviceTime to) {
  return static_cast<double>(to.nanoseconds() - from.nanoseconds()) * 1e-9;
}

// Now on the wall clock (UTC), in nanoseconds since the Unix epoch: for event timestamps that a
// person or another machine reads, never for intervals.
inline std::int64_t WallClockNanoseconds() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A time on this process's monotonic clock.
using SteadyClock = std::chrono::steady_clock;
using SteadyTime = SteadyClock::time_point;

// Seconds on the monotonic clock since `start`: how long a step took.
inline double SecondsSince(SteadyTime start) { return std::chrono::duration<double>(SteadyClock::now() - start).count(); }

}  // namespace parasight
