#pragma once
// The poll() timeout the device transports (serial port, CAN socket) wait with.

#include <algorithm>
#include <chrono>

#include "redlab/daq/transport.hpp"

namespace redlab::daq::detail {

/// poll() timeout in whole milliseconds until `deadline`, rounded up so that a wait never ends
/// early, and at most kMaxTimeout; 0 once the deadline has passed.
inline int poll_timeout_ms(std::chrono::steady_clock::time_point now, std::chrono::steady_clock::time_point deadline) {
  if (deadline <= now) return 0;
  const auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline - now).count();
  return static_cast<int>(std::min<long long>(left, kMaxTimeout.count()));
}

}  // namespace redlab::daq::detail
