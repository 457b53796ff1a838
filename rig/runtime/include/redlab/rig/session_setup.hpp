#pragma once
/// How a front end describes the bench it wants, and the SessionConfig that runs it: the
/// simulated rig (in a child process or in this one) with its block, rate, seed and units, or a
/// real rig from its rig file. The choice of conversion (nominal, the simulator's own unit
/// parameters, or a calibration file) and its one-line description are made here, once, for the
/// terminal and the window.
/// Set-up code: it allocates and throws SessionSetupError naming the option and what to give.

#include <cstdint>
#include <stdexcept>
#include <string>

#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::rig {

/// A value that cannot make a session; what() names the option (--block, --rate) and what to give.
class SessionSetupError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct SimBenchOptions {
  std::string block{"n4-octa"};  ///< preset or block file
  double rate_Hz{100.0};         ///< kSimMinRate_Hz … kSimMaxRate_Hz
  std::uint64_t seed{1};
  /// Units as manufactured (own offset, sensitivity, misalignment) instead of datasheet-typical.
  bool unit_spread{false};
  /// With unit_spread: convert with the datasheet figures instead of the simulator's unit parameters.
  bool nominal{false};
  /// A calibration file (rig/docs/calibration-file.md) of this block to convert with, instead of
  /// the nominal figures or the simulator's truth; empty: none. Excludes `nominal`.
  std::string calibration;
  /// Run the simulator as `exe sim …` in a child process; empty: in this process.
  std::string exe;
  /// The simulated table's offsets (its base off level, its roll encoder's zero; `--table-tilt`).
  estimators::TableOffsets table_tilt{};
};

/// The session of the simulated rig. Throws SessionSetupError (a calibration file that is
/// malformed or made for another block included, its message after "--cal: ").
SessionConfig simulated_session_config(const SimBenchOptions& options);
/// The session of a real rig described by a rig file, converted with `calibration` when given
/// (the --cal option), else with the rig file's `calibration` key, else nominally. Throws
/// SessionSetupError when the calibration file is malformed or made for another block, naming
/// the option or the rig file's line.
SessionConfig rig_session_config(const RigFile& rig, const std::string& calibration = {});

}  // namespace redlab::rig
