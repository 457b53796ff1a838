#pragma once
/// Reading a plan file: the TOML list of tilt-table attitudes (roll, pitch) with a dwell time each
/// (rig/docs/plan-file.md). The same file is a calibration plan for `redlab calibrate --plan FILE`
/// (the dwell is the time collected at each position) and a table profile for
/// `redlab run --profile FILE` (the dwell is the time the table holds each position).
///
/// Promises: a file is either read completely or refused with a PlanFileError whose what() has
/// the form "file:line: field: message", says what to change, and names the first problem only.
/// Unknown keys are errors. Angles are degrees in the file and radians in the structs. Whether
/// the table can reach a position depends on the rig, not the file: plan_limit_problems() checks
/// that against the table's limits, naming each position by its file:line. Set-up code: it
/// allocates and throws; nothing here runs per sample.

#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/rig/table_kinematics.hpp"
#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

/// A plan file that cannot be used. what() names the file, the line and the field, and says what
/// to change.
class PlanFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Longest dwell a position may ask for (s): an hour, far beyond any calibration or lab run; a
/// larger value is taken for a typo (milliseconds written as seconds).
inline constexpr double kMaxPlanDwell_s = 3600.0;

/// One table attitude of a plan.
struct PlanPosition {
  std::string name;                   ///< from the file, or "position K" (1-based)
  TableAngles angles{};               ///< table axes (rad)
  double dwell_s{0.0};                ///< time at the position (s), > 0
  std::optional<double> speed_rad_s;  ///< speed of the move there (rad/s); nullopt: the link's default
  std::string where;                  ///< "file:line" of its [[position]] table ("" when not from a file)
};

struct PlanFile {
  std::filesystem::path path;  ///< the file read ("" when parsed from text)
  std::string name;            ///< from the file; defaults to the file name without extension
  std::string description;
  std::vector<PlanPosition> positions;  ///< at least one, in file order
};

/// Parses a plan from TOML text. `source_name` is used in messages (usually the path).
PlanFile parse_plan_toml(std::string_view text, const std::string& source_name);

/// Reads and parses a plan file. Throws PlanFileError.
PlanFile load_plan_file(const std::filesystem::path& path);

/// The plan as TOML text that parse_plan_toml() reads back to the same positions (angles and
/// dwells written to 1e-6 degrees and seconds), e.g. to keep a built-in or optimal plan as a file.
std::string plan_toml(const PlanFile& plan);

/// What keeps the table from playing `positions`: one line per problem, each naming the position
/// (its file:line when it has one, its number and name), the axis, the value and the limit, e.g.
/// "plan.toml:12: position 3 'tilted': roll 120° is outside the table's roll limits −100° … 100°".
/// Speeds above `limits.max_speed_rad_s` are problems too. Empty when every position is reachable.
std::vector<std::string> plan_limit_problems(const std::vector<PlanPosition>& positions, const TableLimits& limits);

}  // namespace redlab::rig
