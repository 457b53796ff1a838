#pragma once
// A session file with a table program, written directly with rig::SessionFileWriter, for the
// report tests: block n4-octa on the pipeline of synthetic_session.hpp (every sensor an ADXL-203,
// its nominal conversion and noise), held at a list of table attitudes with a move between each
// two. The readings are the resting specific force at the table's attitude (moving: the attitude
// interpolated linearly) through the nominal axes, plus seeded white Gaussian noise of each
// channel's nominal variance, quantised to counts. The table is polled every 50 ms (at rest with
// the attitude, or moving) and its state recorded every 100 ms (target = the attitude held or
// approached), as the recorder writes them.
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <random>
#include <vector>

#include "redlab/rig/session_file.hpp"
#include "redlab/rig/table_kinematics.hpp"
#include "synthetic_session.hpp"

namespace redlab::test {

struct SyntheticHold {
  rig::TableAngles angles{};  ///< the attitude held (rad)
  double seconds{2.0};        ///< how long it is held (s)
};

struct SyntheticProgram {
  std::vector<SyntheticHold> holds;
  double move_s{0.5};        ///< each move between two holds (s)
  double rate_Hz{500.0};
  std::uint64_t seed{1};
  /// Polls say "moving" throughout: a session with no truth to compare against.
  bool never_at_rest{false};
  std::int64_t zero_ns{1'000'000'000'000};  ///< CLOCK_MONOTONIC of session time 0; sets start 1 s later
};

/// The table's attitude at `t_s` seconds after the first set, and whether it is held there.
inline rig::TableAngles synthetic_attitude(const SyntheticProgram& p, double t_s, bool& at_rest) {
  double start = 0.0;
  for (std::size_t i = 0; i < p.holds.size(); ++i) {
    const double end = start + p.holds[i].seconds;
    if (t_s < end || i + 1 == p.holds.size()) {
      at_rest = true;
      return p.holds[i].angles;
    }
    if (t_s < end + p.move_s) {
      const double w = (t_s - end) / p.move_s;
      const rig::TableAngles& a = p.holds[i].angles;
      const rig::TableAngles& b = p.holds[i + 1].angles;
      at_rest = false;
      return {a.roll_rad + w * (b.roll_rad - a.roll_rad), a.pitch_rad + w * (b.pitch_rad - a.pitch_rad)};
    }
    start = end + p.move_s;
  }
  at_rest = false;
  return {};
}

/// The attitude the table is commanded to at `t_s` (held, or the next one while moving).
inline rig::TableAngles synthetic_target(const SyntheticProgram& p, double t_s) {
  double start = 0.0;
  for (std::size_t i = 0; i < p.holds.size(); ++i) {
    const double end = start + p.holds[i].seconds;
    if (t_s < end || i + 1 == p.holds.size()) return p.holds[i].angles;
    if (t_s < end + p.move_s) return p.holds[i + 1].angles;
    start = end + p.move_s;
  }
  return {};
}

/// Seconds of the whole program (holds and moves).
inline double synthetic_program_s(const SyntheticProgram& p) {
  double s = 0.0;
  for (const SyntheticHold& h : p.holds) s += h.seconds;
  return s + p.move_s * static_cast<double>(p.holds.empty() ? 0 : p.holds.size() - 1);
}

/// Writes the session to `path`; returns the number of sets written.
inline std::uint64_t write_synthetic_program(const std::filesystem::path& path, const SyntheticProgram& p) {
  const rig::SessionConfig config = synthetic_config(p.rate_Hz);
  const estimators::Block& block = config.pipeline.block;
  const int n = block.channel_count();
  rig::SessionMetadata m;
  m.lab = "Lab 3: estimators";
  m.group = "7";
  m.operator_name = "synthetic";
  m.rig = "synthetic rig";
  m.block = block.name();
  m.channels = n;
  m.software = rig::software_version();
  m.seed = p.seed;
  m.rate_Hz = p.rate_Hz;
  m.source = config.source_text;
  m.start_utc = "2026-01-05T09:00:00Z";
  m.session_clock_zero_ns = p.zero_ns;
  m.recorded_from_start = true;
  m.estimation = rig::session_estimation(config);
  rig::SessionCalibration cal;
  cal.description = "nominal datasheet conversion (no calibration file): nominal conversion";
  rig::SessionFileWriter w(path, m, cal, rig::session_channels(config));

  std::mt19937_64 rng(p.seed);
  std::normal_distribution<double> normal;
  const double seconds = synthetic_program_s(p);
  const auto total = static_cast<std::uint64_t>(std::llround(seconds * p.rate_Hz));
  const auto period_ns = static_cast<std::int64_t>(std::llround(1e9 / p.rate_Hz));
  const std::int64_t first_ns = p.zero_ns + 1'000'000'000;
  constexpr std::int64_t kPollPeriod_ns = 50'000'000;
  constexpr std::int64_t kStatePeriod_ns = 100'000'000;
  std::int64_t next_poll_ns = first_ns - 2 * kPollPeriod_ns;
  std::int64_t next_state_ns = first_ns;
  std::vector<daq::RawSample> sets;
  std::vector<rig::TablePoll> polls;
  const auto seconds_of = [&](std::int64_t t_ns) { return static_cast<double>(t_ns - first_ns) * 1e-9; };
  for (std::uint64_t i = 0; i < total; ++i) {
    daq::RawSample x;
    x.seq = static_cast<std::uint32_t>(i + 1);
    x.host_time_ns = first_ns + static_cast<std::int64_t>(i) * period_ns;
    x.device_time_us = static_cast<std::uint64_t>(x.host_time_ns / 1000);
    x.channel_count = static_cast<std::uint8_t>(n);
    x.status = daq::status_bit::kSupplyOk;
    bool at_rest = false;
    const rig::TableAngles angles = synthetic_attitude(p, std::max(0.0, seconds_of(x.host_time_ns)), at_rest);
    const Vec3 f_inB = rig::static_specific_force_inB(angles, Mat3::Identity());
    for (int c = 0; c < n; ++c) {
      const rig::NominalConversion& k = config.pipeline.conversion[static_cast<std::size_t>(c)];
      const double y = block.axis_inB(c).dot(f_inB) + std::sqrt(config.pipeline.noise.R()(c, c)) * normal(rng);
      x.counts[static_cast<std::size_t>(c)] =
          static_cast<std::int32_t>(std::lround(k.offset_counts + y / k.scale_mps2_per_count));
    }
    sets.push_back(x);
    // The table's polls up to this set and the one after it (the truth needs it).
    while (next_poll_ns <= x.host_time_ns + kPollPeriod_ns) {
      bool rest = false;
      const rig::TableAngles a = synthetic_attitude(p, std::max(0.0, seconds_of(next_poll_ns)), rest);
      polls.push_back(rig::TablePoll{next_poll_ns, false, rest && !p.never_at_rest, a.roll_rad, a.pitch_rad});
      next_poll_ns += kPollPeriod_ns;
    }
    while (next_state_ns <= x.host_time_ns) {
      const double t = seconds_of(next_state_ns);
      bool rest = false;
      rig::RecordedTableState st;
      st.t_s = static_cast<double>(next_state_ns - p.zero_ns) * 1e-9;
      st.connected = true;
      st.have_status = true;
      st.status.actual = synthetic_attitude(p, t, rest);
      st.status.target = synthetic_target(p, t);
      st.status.homed = true;
      st.status.in_position = rest && !p.never_at_rest;
      st.status.moving = !st.status.in_position;
      w.add_table_state(st);
      next_state_ns += kStatePeriod_ns;
    }
  }
  w.add_sets(sets);
  w.add_table_polls(polls);
  w.set_metadata("end_utc", "2026-01-05T09:01:00Z");
  w.set_metadata("end_reason", "stopped");
  w.finish();
  return total;
}

}  // namespace redlab::test
