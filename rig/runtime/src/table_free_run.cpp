#include "redlab/rig/table_free_run.hpp"

#include <chrono>
#include <stdexcept>
#include <vector>

#include <fmt/format.h>

namespace redlab::rig {

TableFreeRun calibrate_table_free(const SampleRecording& recording, const estimators::Block& block,
                                  const TableFreeRunOptions& options) {
  if (recording.channel_count() != block.channel_count()) {
    throw std::invalid_argument(fmt::format(
        "{}: {} channel columns after the time column, but block '{}' has {} channels; record one column per "
        "channel, in the block's order ({} first)",
        recording.source, recording.channel_count(), block.name(), block.channel_count(), block.channel_label(0)));
  }
  TableFreeRun run;
  run.detection = estimators::detect_still_intervals(recording.samples, recording.sample_rate_Hz, options.detector);
  const std::vector<estimators::StillInterval>& intervals = run.detection.intervals;
  const int needed = estimators::table_free_minimum_intervals(block.channel_count());
  if (static_cast<int>(intervals.size()) < needed) {
    throw estimators::CalibrationPlanError(
        fmt::format("{}: {} still intervals found ({} s or longer), {} needed for {} channels; hold the block still "
                    "in more orientations (20 or more, spread over every direction), a few seconds each",
                    recording.source, intervals.size(), options.detector.min_duration_s, needed,
                    block.channel_count()),
        -1, estimators::kScale);
  }
  std::vector<Eigen::MatrixXd> segments;
  segments.reserve(intervals.size());
  for (const estimators::StillInterval& iv : intervals) {
    segments.emplace_back(recording.samples.middleCols(iv.begin, iv.samples()));
  }
  run.noise = estimators::estimate_noise(segments, recording.sample_rate_Hz);
  try {
    run.fit = estimators::fit_table_free(block, intervals, run.noise.model, options.fit);
  } catch (const estimators::CalibrationPlanError& e) {
    throw estimators::CalibrationPlanError(fmt::format("{}: {}", recording.source, e.what()), e.channel(),
                                           e.parameter());
  }

  CalibrationProvenance p;
  p.rig = options.rig_name;
  p.block = block.name();
  p.date_utc = utc_timestamp(std::chrono::system_clock::now());
  p.plan = "table-free";
  p.positions = static_cast<int>(intervals.size());
  double seconds = 0.0;
  for (const estimators::StillInterval& iv : intervals) {
    p.samples_per_position.push_back(iv.samples());
    seconds += iv.samples() / recording.sample_rate_Hz;
  }
  p.seconds_per_position = seconds / static_cast<double>(intervals.size());
  p.sample_rate_Hz = recording.sample_rate_Hz;
  p.software = software_version();
  run.file = calibration_from_fit(block, run.fit.calibration, run.noise.model, std::move(p), CalibrationMode::kTableFree);
  return run;
}

}  // namespace redlab::rig
