#pragma once
/// Text of the tilt table's state, as every front end shows it (app/docs/table.md).

#include <string>

#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

/// One word for the table's state, most serious first: "e-stop", "fault", "not-homed", "homing",
/// "moving", "in-position", "holding".
const char* table_state_word(const TableStatus& status) noexcept;

/// "roll 10.000° pitch -5.000°".
std::string angles_text(const TableAngles& angles);

}  // namespace redlab::rig
