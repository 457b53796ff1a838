#include "redlab/rig/table_text.hpp"

#include <fmt/format.h>

namespace redlab::rig {

const char* table_state_word(const TableStatus& s) noexcept {
  if (s.estop) return "e-stop";
  if (s.fault != TableFault::kNone) return "fault";
  if (s.homing) return "homing";
  if (!s.homed) return "not-homed";
  if (s.moving) return "moving";
  return s.in_position ? "in-position" : "holding";
}

std::string angles_text(const TableAngles& a) {
  return fmt::format("roll {:.3f}° pitch {:.3f}°", a.roll_rad * kRadToDeg, a.pitch_rad * kRadToDeg);
}

}  // namespace redlab::rig
