#pragma once
/// The input checks the table fits share (calibration.cpp defines them; table_offsets.cpp uses
/// them too). Internal to the library. Each throws std::invalid_argument naming `who` and the
/// channel or field.

#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators::calibration_detail {

/// False-alarm probability of the misfit test (its 99.9 % point; rule 5 of calibration.hpp).
inline constexpr double kMisfitAlpha = 1e-3;
/// A fitted axis farther than this from nominal is refused, by the table fit and the table-free one (rad).
inline constexpr double kMaxMisalignment_rad = 45.0 * kDegToRad;

/// "channel 3 (S2.a)": 1-based, with the block's label.
std::string channel_text(const Block& block, int c);
/// R is n×n, positive definite and finite; c positive; dof 0 or above 2.
void check_noise(const NoiseModel& noise, const Block& block, const char* who);
/// At least one position, every force finite.
void check_forces(const std::vector<Vec3>& f, const char* who);
/// One positive, finite nominal scale per channel.
void check_scales(const VecN& scale, const Block& block, const char* who);
/// check_noise, check_scales, and a positive dwell and sample rate.
void check_prediction_inputs(const Block& block, double seconds_each, const NoiseModel& noise, const VecN& scale,
                             const char* who);

}  // namespace redlab::estimators::calibration_detail
