#pragma once
// Session files written directly with rig::SessionFileWriter, for the replay tests and benchmark:
// block n4-octa (every sensor an ADXL-203, its nominal conversion and noise) at rest on a level
// table, sample sets at a fixed rate with seeded white noise, a table poll every 50 ms with its
// stamp, and the pipeline's settings (SessionEstimation) — what the recorder writes, without a
// rig. Batches of `batch` sets are committed one transaction each, as the recorder's are.
#include <signal.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <random>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::test {

struct SyntheticSession {
  double seconds{10.0};
  double rate_Hz{1000.0};
  std::uint64_t seed{1};
  /// Sets per committed batch (the recorder's 200 ms at 100 000 sets/s is 20 000).
  std::size_t batch{20'000};
  /// CLOCK_MONOTONIC of session time 0 (ns); the first set comes 1 s later.
  std::int64_t zero_ns{1'000'000'000'000};
};

/// The pipeline configuration the synthetic sessions are recorded with.
inline rig::SessionConfig synthetic_config(double rate_Hz) {
  const estimators::Block block = rig::resolve_block("n4-octa");
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()), rig::SensorModel::kAdxl203);
  rig::LivePipeline::Config pc(block, rig::nominal_conversions(block, models), rig::nominal_channel_noise(block, models));
  pc.nominal_sample_period_s = 1.0 / rate_Hz;
  pc.bank.fdi.noise_correlation = rig::nominal_noise_correlation(block, models, rate_Hz);
  rig::SessionConfig c(std::move(pc));
  c.rate_Hz = rate_Hz;
  c.source_text = "synthetic session (tests/support/synthetic_session.hpp)";
  c.calibration_text = "nominal conversion";
  return c;
}

/// Writes the session to `path` and returns the number of sets written. With `die_uncommitted`
/// it never returns: the last batch is written but not committed, and the process SIGKILLs
/// itself with the file open, as a recording killed mid-batch (call it in a forked child).
inline std::uint64_t write_synthetic_session(const std::filesystem::path& path, const SyntheticSession& s,
                                             bool die_uncommitted = false) {
  const bool commit_last = !die_uncommitted;
  const rig::SessionConfig config = synthetic_config(s.rate_Hz);
  const estimators::Block& block = config.pipeline.block;
  const int n = block.channel_count();
  rig::SessionMetadata m;
  m.rig = "synthetic rig";
  m.block = block.name();
  m.channels = n;
  m.software = rig::software_version();
  m.rate_Hz = s.rate_Hz;
  m.source = config.source_text;
  m.start_utc = "2026-01-05T09:00:00Z";
  m.session_clock_zero_ns = s.zero_ns;
  m.recorded_from_start = true;
  m.estimation = rig::session_estimation(config);
  rig::SessionCalibration cal;
  cal.description = "nominal datasheet conversion (no calibration file): nominal conversion";
  rig::SessionFileWriter w(path, m, cal, rig::session_channels(config));

  // At rest, level: every channel reads its axis' share of the resting specific force.
  const Vec3 f_inB = rig::static_specific_force_inB(rig::TableAngles{0.0, 0.0}, Mat3::Identity());
  std::mt19937_64 rng(s.seed);
  std::normal_distribution<double> normal;
  const auto total = static_cast<std::uint64_t>(std::llround(s.seconds * s.rate_Hz));
  const auto period_ns = static_cast<std::int64_t>(std::llround(1e9 / s.rate_Hz));
  const std::int64_t first_ns = s.zero_ns + 1'000'000'000;
  constexpr std::int64_t kPollPeriod_ns = 50'000'000;
  std::int64_t next_poll_ns = s.zero_ns;
  std::vector<daq::RawSample> sets;
  std::vector<rig::TablePoll> polls;
  sets.reserve(s.batch);
  std::uint64_t written = 0;
  for (std::uint64_t i = 0; i < total; ++i) {
    daq::RawSample x;
    x.seq = static_cast<std::uint32_t>(i + 1);
    x.host_time_ns = first_ns + static_cast<std::int64_t>(i) * period_ns;
    x.device_time_us = static_cast<std::uint64_t>(x.host_time_ns / 1000);
    x.channel_count = static_cast<std::uint8_t>(n);
    x.status = daq::status_bit::kSupplyOk;
    for (int c = 0; c < n; ++c) {
      const rig::NominalConversion& k = config.pipeline.conversion[static_cast<std::size_t>(c)];
      const double y = block.axis_inB(c).dot(f_inB) + std::sqrt(config.pipeline.noise.R()(c, c)) * normal(rng);
      x.counts[static_cast<std::size_t>(c)] =
          static_cast<std::int32_t>(std::lround(k.offset_counts + y / k.scale_mps2_per_count));
    }
    sets.push_back(x);
    // The table's polls up to this set, and the one after it (the truth needs it).
    while (next_poll_ns <= x.host_time_ns + kPollPeriod_ns) {
      polls.push_back(rig::TablePoll{next_poll_ns, false, true, 0.0, 0.0});
      next_poll_ns += kPollPeriod_ns;
    }
    if (sets.size() == s.batch || i + 1 == total) {
      w.add_sets(sets);
      w.add_table_polls(polls);
      written += sets.size();
      sets.clear();
      polls.clear();
      if (i + 1 < total || commit_last) w.commit();
    }
  }
  if (die_uncommitted) ::kill(::getpid(), SIGKILL);
  if (commit_last) {
    w.set_metadata("end_utc", "2026-01-05T10:00:00Z");
    w.set_metadata("end_reason", "stopped");
    w.finish();
  }
  return written;
}

}  // namespace redlab::test
