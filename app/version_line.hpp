#pragma once
/// The text that names the software and the seed in the header of every summary and report the
/// commands write (`redlab run`'s summary, the study's report.md, `calibrate` and `noise`): the
/// labs' report template asks for both, so that a result handed in can be reproduced. One
/// function, so that every command prints them alike.

#include <cstdint>
#include <optional>
#include <string>

#include "redlab/rig/calibration_file.hpp"  // rig::software_version()

namespace redlab::app {

/// "redlab 0.1.0, seed 7" for a simulated rig or a study (the seed of its units and noise);
/// "redlab 0.1.0, no seed (a real rig)" without one.
inline std::string version_and_seed(std::optional<std::uint64_t> seed) {
  return rig::software_version() + (seed ? ", seed " + std::to_string(*seed) : std::string(", no seed (a real rig)"));
}

}  // namespace redlab::app
