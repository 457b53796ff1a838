#pragma once
// The calibration `redlab run --unit-spread` uses with its own simulated rig: the simulator's unit
// parameters read from its twin (a SensorBoardModel built from the same block, models and seed
// is the rig's twin, unit for unit; see rig/include/redlab/rig/sim_rig.hpp). It is what a perfect
// calibration would find: per channel the true sensitive direction (misalignment and cross-axis
// included), the true 0 g level and sensitivity at the simulated supply and temperature, and the
// true noise.
//
// Why: it is the reference a calibration is checked against (`redlab sim --describe-units`, the
// calibration tests), and `redlab run --unit-spread` without --cal uses it so that the bench shows
// a calibrated rig out of the box. The nominal (datasheet) conversion of an ADXL-203 with unit
// spread leaves 0 g offsets of up to 0.1 g and 1° misalignments, which the
// parity test rightly reports as faults (they are 30 times the channel noise).
// `redlab run --unit-spread --nominal` uses the nominal conversion instead, to show exactly that.
// Without --unit-spread the simulated units are datasheet-typical and the nominal conversion is
// exact, so this is not needed. Set-up code (allocates, throws).

#include <cstdint>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {

struct SimTruthCalibration {
  estimators::Block block;                                     ///< the block with each channel's true direction
  std::vector<NominalConversion> conversion;  ///< counts → m/s² along that direction
  estimators::ChannelNoise noise;                              ///< true channel noise plus quantisation ((m/s²)²)
  double largest_axis_change_rad{0.0};             ///< largest angle between a nominal and a true axis
};

/// Builds the twin of the simulated board (`block`, `models`, board seed `seed`, default sensor
/// configurations, nominal supply) and reads its truth at `temperature_degC`.
SimTruthCalibration sim_truth_calibration(const estimators::Block& block, const std::vector<SensorModel>& models,
                                          std::uint64_t seed, double temperature_degC);

}  // namespace redlab::rig
