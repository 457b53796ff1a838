#pragma once
/// The commands a Session takes, as values, and their text form (app/docs/run.md, "Commands"),
/// shared by `redlab run --at`, the dashboard's keys and the window:
///   table:           move ROLL PITCH [SPEED]   (°, °, °/s)  |  home | stop | estop | reset
///   simulated rig:   fault SENSOR KIND [VALUE] | clear [SENSOR] | noise FACTOR
///   fault detector:  readmit SENSOR | readmit all | p-fa P   (per-sample false-alarm probability, 0 < P < 0.5)
///   session:         recover sensors|table
/// SENSOR is 1-based; KIND is stuck, dead-zero, dead-rail, bias-step M/S2, bias-ramp M/S2_PER_S,
/// noise FACTOR, scale FACTOR, dropout PROBABILITY. Calibrations are set by value only.

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/sim_component.hpp"
#include "redlab/rig/table_link.hpp"

namespace redlab::rig {

/// A command text that cannot be carried out; what() names the command, the word and what to do.
class SessionCommandError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct SessionCommand {
  enum class Kind : std::uint8_t {
    kTable,             ///< `table`
    kSim,               ///< `sim` (simulated rig only)
    kReadmit,           ///< sensor (0-based), or every sensor when sensor < 0
    kSetCalibration,    ///< `calibration`: one conversion per channel
    kClearCalibration,  ///< back to the session's configured conversion
    kRecover,           ///< `component`: "sensors" or "table"
    kFalseAlarm,        ///< `p_fa`: the detector's per-sample false-alarm probability from now on
  };
  Kind kind{Kind::kTable};
  std::string text;  ///< as written (normalised spacing), used in messages and the event log
  TableRequest table{};
  SimCommand sim{};
  int sensor{-1};
  std::vector<NominalConversion> calibration;
  std::string component;
  double p_fa{0.0};  ///< kFalseAlarm: 0 < p_fa < 0.5
};

/// Parses and checks one command for a block of `sensor_count` sensors.
SessionCommand parse_session_command(std::string_view text, int sensor_count);

/// One scheduled entry: "T:COMMAND".
struct ScheduledCommand {
  double at_s{0.0};  ///< session seconds
  SessionCommand command;
  bool done{false};
};
/// Parses "T:COMMAND" (T ≥ 0 seconds). Throws SessionCommandError naming the entry.
ScheduledCommand parse_scheduled_command(std::string_view entry, int sensor_count);

}  // namespace redlab::rig
