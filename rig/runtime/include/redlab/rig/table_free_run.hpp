#pragma once
/// A table-free calibration from a recording (`redlab calibrate --table-free --from FILE`): the
/// block turned by hand through many still orientations of unknown attitude, recorded by any
/// tool as a plain text or CSV file of raw samples (sample_file.hpp). The still intervals are
/// found in the signal (estimators::detect_still_intervals), the noise model comes from their
/// samples (estimators::estimate_noise, one segment per interval), the fit is the joint
/// maximum-likelihood fit under |f| = g (estimators::fit_table_free, with its gauge: channel 0's
/// axis along its nominal direction, channel 1's in the plane of the nominal axes 0 and 1), and
/// the result is a calibration file in mode table-free. No device, no Session: the same code
/// serves any recording.
///
/// Set-up code: allocates and throws std::invalid_argument (or estimators::CalibrationPlanError)
/// whose message names the file and says what to record instead.

#include <string>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/table_free_calibration.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/sample_file.hpp"

namespace redlab::rig {

struct TableFreeRunOptions {
  estimators::StillDetectorOptions detector{};
  estimators::TableFreeOptions fit{};
  std::string rig_name{"table-free recording"};  ///< provenance.rig
};

struct TableFreeRun {
  estimators::StillDetection detection;
  estimators::NoiseEstimate noise;
  estimators::TableFreeFit fit;
  CalibrationFile file;
};

/// Calibrates `block` from `recording` (one column per block channel, in block order). Throws
/// std::invalid_argument when the column count differs from the block's channels, and
/// estimators::CalibrationPlanError (what() prefixed with the file) when too few still intervals
/// are found or they do not span enough orientations.
TableFreeRun calibrate_table_free(const SampleRecording& recording, const estimators::Block& block,
                                  const TableFreeRunOptions& options = {});

}  // namespace redlab::rig
