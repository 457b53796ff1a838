#include "redlab/rig/session_replay.hpp"

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <thread>
#include <tuple>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/calibration_apply.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/rig_file.hpp"

namespace redlab::rig {

namespace fs = std::filesystem;
using estimators::number_text;

const std::array<std::string_view, estimators::kBankEstimatorCount> kBankEstimatorNames{
    "no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};

namespace {

/// How run_replay() looks at a running replay.
constexpr std::chrono::milliseconds kRunPoll{20};
/// Scaled copies of an axis exact_block() tries: 1 + k·2⁻²³ for k = 0, −1, 1, −2, … (within
/// ±2.4e-4 of unit length, inside Block's unit-norm tolerance of 1e-3).
constexpr int kScaleTries = 4096;

bool same_bits(double a, double b) noexcept { return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b); }
bool same_bits(const Vec3& a, const Vec3& b) noexcept {
  return same_bits(a.x(), b.x()) && same_bits(a.y(), b.y()) && same_bits(a.z(), b.z());
}

/// A vector that Block's normalisation (Eigen's normalize(), as in estimators/src/block.cpp)
/// turns into exactly `axis`; nullopt if none is found (see exact_block()).
std::optional<Vec3> preimage(const Vec3& axis) {
  for (int pass = 0; pass < 2; ++pass) {
    for (int k = 0; k < kScaleTries; ++k) {
      const int step = k % 2 == 0 ? k / 2 : -(k + 1) / 2;
      const Vec3 scaled = axis * (1.0 + std::ldexp(static_cast<double>(step), -23));
      const int variants = pass == 0 ? 1 : 27;
      for (int d = 0; d < variants; ++d) {
        Vec3 x = scaled;
        if (pass == 1) {
          const int ulps[3] = {d % 3 - 1, (d / 3) % 3 - 1, d / 9 - 1};
          for (int c = 0; c < 3; ++c) {
            if (ulps[c] != 0) {
              x(c) = std::nextafter(x(c), ulps[c] > 0 ? std::numeric_limits<double>::infinity()
                                                      : -std::numeric_limits<double>::infinity());
            }
          }
        }
        Vec3 y = x;
        y.normalize();
        if (same_bits(y, axis)) return x;
      }
    }
  }
  return std::nullopt;
}

/// The largest angle between corresponding axes of two blocks of one channel count (rad).
double largest_axis_angle(const estimators::Block& a, const estimators::Block& b) {
  double largest = 0.0;
  for (int c = 0; c < a.channel_count(); ++c) {
    const Vec3& u = a.axis_inB(c);
    const Vec3& v = b.axis_inB(c);
    largest = std::max(largest, std::atan2(u.cross(v).norm(), u.dot(v)));
  }
  return largest;
}

/// The sensors of the recorded channels: each channel's sensor index and name, a sensor with two
/// channels dual-axis.
std::vector<estimators::Sensor> sensors_of(const std::vector<SessionChannel>& channels) {
  std::map<int, estimators::Sensor> by_index;
  for (const SessionChannel& c : channels) {
    estimators::Sensor& s = by_index[c.sensor];
    s.name = c.sensor_name;
    s.channels.push_back(c.channel);
  }
  std::vector<estimators::Sensor> sensors;
  for (auto& [index, s] : by_index) {
    s.kind = s.channels.size() == 2 ? estimators::SensorKind::kDualAxis : estimators::SensorKind::kSingleAxis;
    sensors.push_back(std::move(s));
  }
  return sensors;
}

/// The truth of a file without table_polls: its table states at the moments the recorder read them.
std::vector<TablePoll> polls_from_states(const std::vector<RecordedTableState>& states, std::int64_t zero_ns) {
  std::vector<TablePoll> polls;
  for (const RecordedTableState& s : states) {
    TablePoll p;
    p.time_ns = zero_ns + static_cast<std::int64_t>(std::llround(s.t_s * 1e9));
    p.gap = !s.connected || !s.have_status;
    const TableStatus& st = s.status;
    p.at_rest = !p.gap && st.homed && st.in_position && !st.moving && !st.homing && !st.estop &&
                st.fault == TableFault::kNone;
    p.roll_rad = p.gap ? 0.0 : st.actual.roll_rad;
    p.pitch_rad = p.gap ? 0.0 : st.actual.pitch_rad;
    if (polls.empty() || p.time_ns >= polls.back().time_ns) polls.push_back(p);
  }
  return polls;
}

/// "3 s", "1 min 5 s", "2 h 3 min": a duration for people.
std::string duration_text(double s) {
  if (s < 60.0) return fmt::format("{:.2f} s", s);
  const auto total = static_cast<long long>(std::llround(s));
  if (total < 3600) return fmt::format("{} min {} s", total / 60, total % 60);
  return fmt::format("{} h {} min", total / 3600, (total % 3600) / 60);
}

/// A command outcome of the Session that changed the pipeline (Session::execute's texts).
bool changed_the_pipeline(const RecordedEvent& e) {
  if (e.kind != RecordedEventKind::kCommand || e.status != CommandStatus::kOk) return false;
  for (const char* what : {"back in the estimates", "in force from the next sample set", "sensor board is active again"}) {
    if (e.text.find(what) != std::string::npos) return true;
  }
  return false;
}

}  // namespace

std::optional<estimators::Block> exact_block(const std::string& name, const std::vector<Vec3>& axes_inB,
                                             const std::vector<estimators::Sensor>& sensors,
                                             const estimators::BlockTolerances& tolerances) {
  std::vector<Vec3> given;
  given.reserve(axes_inB.size());
  for (const Vec3& a : axes_inB) {
    const std::optional<Vec3> x = preimage(a);
    if (!x) return std::nullopt;
    given.push_back(*x);
  }
  estimators::Block block(name, std::move(given), sensors, tolerances);
  for (int c = 0; c < block.channel_count(); ++c) {
    if (!same_bits(block.axis_inB(c), axes_inB[static_cast<std::size_t>(c)])) return std::nullopt;
  }
  return block;
}

bool identical(const FdiEvent& a, const FdiEvent& b) noexcept {
  return a.kind == b.kind && a.time_ns == b.time_ns && a.sensor == b.sensor && a.samples_in_alarm == b.samples_in_alarm &&
         same_bits(a.statistic, b.statistic) && same_bits(a.threshold, b.threshold) &&
         same_bits(a.glr_best, b.glr_best) && same_bits(a.glr_second, b.glr_second) && a.mask == b.mask;
}

ReplayComparison compare_runs(const ReplayRun& before, const ReplayRun& after) {
  ReplayComparison c;
  c.before = before.stats;
  c.after = after.stats;
  for (std::size_t k = 0; k < c.estimators.size(); ++k) {
    c.estimators[k] = {kBankEstimatorNames[k], before.stats.error_all[k], after.stats.error_all[k]};
  }
  // Events are the same when they are of one kind, for one sensor, raised by one sample set.
  const auto key = [](const FdiEvent& e) { return std::tuple(e.time_ns, static_cast<int>(e.kind), e.sensor); };
  std::multimap<std::tuple<std::int64_t, int, int>, const FdiEvent*> later;
  for (const FdiEvent& e : after.fdi_events) later.emplace(key(e), &e);
  for (const FdiEvent& e : before.fdi_events) {
    const auto it = later.find(key(e));
    if (it == later.end()) {
      c.fdi_only.push_back({FdiChange::Side::kBefore, e});
      continue;
    }
    ++c.fdi_same;
    c.fdi_identical += identical(e, *it->second) ? 1 : 0;
    later.erase(it);
  }
  for (const auto& [k, e] : later) c.fdi_only.push_back({FdiChange::Side::kAfter, *e});
  std::stable_sort(c.fdi_only.begin(), c.fdi_only.end(),
                   [](const FdiChange& a, const FdiChange& b) { return a.event.time_ns < b.event.time_ns; });
  return c;
}

// ---------------------------------------------------------------------------------------------
// SessionReplay

SessionReplay::SessionReplay(const fs::path& file, ReplayOptions options) : path_(file), options_(std::move(options)) {
  if (!options_.pacing.fast && !(std::isfinite(options_.pacing.speed) && options_.pacing.speed > 0.0)) {
    throw ReplayError(fmt::format("--speed {} is not a speed; give recorded seconds per second above 0 (1 real time, "
                                  "10 ten times faster), or --fast",
                                  number_text(options_.pacing.speed)));
  }
  const SessionFileReader r(file);
  const std::string p = file.string();
  metadata_ = r.metadata();
  counts_ = r.counts();
  span_ = r.set_span();
  closed_ = r.closed();
  channels_ = r.channels();
  calibrations_ = r.calibrations();
  table_states_ = r.table_states();
  const std::int64_t zero = metadata_.session_clock_zero_ns;
  if (r.has_table_polls()) {
    polls_ = r.table_polls();
  } else {
    polls_ = polls_from_states(table_states_, zero);
    caveats_.push_back("the file has no table polls (it was written before they were kept): the truth is taken from "
                       "the table states at the moments the recorder read them, up to 50 ms after each poll, so the "
                       "error statistics are close to the live ones, not equal");
  }
  for (const RecordedEvent& e : r.events()) {
    if (e.fdi) recorded_fdi_.push_back(*e.fdi);
    if (changed_the_pipeline(e)) {
      caveats_.push_back(fmt::format("at {:.3f} s the session's pipeline was changed by a command ('{}'): the replay "
                                     "does not repeat it, so what follows may differ from the live session",
                                     e.t_s, e.text));
    }
  }
  const std::vector<RecordedLinkStats> link = r.link_stats();
  if (!link.empty() && link.back().tap_dropped > 0) {
    caveats_.push_back(fmt::format("the recorder's queue dropped {} sets (holes in the recording the link did not make): "
                                   "the replay follows the live session up to the first hole",
                                   link.back().tap_dropped));
  }
  if (!metadata_.recorded_from_start) {
    caveats_.push_back("the recording began after the session's first sample set: the filters and the detector start "
                       "from the first recorded set, not from where the live ones were");
  }
  if (!closed_) {
    notes_.push_back(fmt::format("the recording was not closed (killed, or stopped on a full disk): the replay has the "
                                 "{} sets it committed",
                                 counts_.sets));
  }
  if (counts_.sets == 0) {
    throw ReplayError(fmt::format("{} holds no sample set: there is nothing to replay", p));
  }

  // The block as recorded, to the last bit.
  std::vector<Vec3> axes;
  for (const SessionChannel& c : channels_) axes.push_back(c.axis_inB);
  const std::vector<estimators::Sensor> sensors = sensors_of(channels_);
  // The recorded axes are the fitted ones when the session ran with a calibration file: checked
  // as the calibration's block was (calibration_apply.hpp), not as a nominal block file.
  estimators::BlockTolerances tolerances;
  tolerances.pair_cosine = kCalibratedPairCosine;
  try {
    recorded_.block = exact_block(metadata_.block, axes, sensors, tolerances);
    if (!recorded_.block) {
      recorded_.block.emplace(metadata_.block, axes, sensors, tolerances);
      caveats_.push_back("the block's axes could not be rebuilt to the last bit: the estimates may differ from the live "
                         "ones in their last digits");
    }
  } catch (const estimators::BlockError& e) {
    throw SessionFileError(SessionFileError::Problem::kDamaged,
                           fmt::format("{}: its channels table does not make a valid block ({}): it is damaged", p,
                                       e.what()));
  }
  for (const SessionChannel& c : channels_) recorded_.conversion.push_back(c.conversion);
  recorded_.calibration_text =
      calibrations_.empty() ? std::string("as recorded") : "as recorded: " + calibrations_.front().description;

  // The pipeline's settings as recorded; a file written before they were kept gets them rebuilt.
  if (metadata_.estimation) {
    recorded_.estimation = *metadata_.estimation;
  } else {
    SessionEstimation e;
    std::vector<SensorModel> models(static_cast<std::size_t>(recorded_.block->sensor_count()), SensorModel::kAdxl203);
    std::string from = "the datasheet figures of ADXL-203 sensors (those of the simulated rig)";
    if (!metadata_.rig_file_text.empty()) {
      try {
        const RigFile rig = parse_rig_toml(metadata_.rig_file_text, metadata_.rig_file,
                                           fs::path(metadata_.rig_file).parent_path());
        if (static_cast<int>(rig.sensor_board.models.size()) == recorded_.block->sensor_count()) {
          models = rig.sensor_board.models;
          from = "the sensor models of the embedded rig file";
        }
        e.truth_R_BtoT = rig.R_BtoT;
      } catch (const std::exception&) {
        // The embedded rig file names a block file that is not there: keep the datasheet figures.
      }
    }
    const double rate = metadata_.rate_Hz > 0.0 ? metadata_.rate_Hz : 100.0;
    e.nominal_sample_period_s = 1.0 / rate;
    e.noise_R_m2ps4 = nominal_channel_noise(*recorded_.block, models).R();
    e.fdi.noise_correlation = nominal_noise_correlation(*recorded_.block, models, rate);
    recorded_.estimation = e;
    caveats_.push_back(fmt::format("the file was written before the pipeline's settings were kept: the channel noise and "
                                   "the detector's correlation are rebuilt from {} at {} Hz, the rest are the defaults; "
                                   "the estimates may differ from the live ones",
                                   from, number_text(rate)));
  }
  recorded_.noise_R = recorded_.estimation.noise_R_m2ps4;
  try {
    (void)estimators::ChannelNoise::correlated(recorded_.noise_R);
  } catch (const std::invalid_argument& e) {
    throw SessionFileError(SessionFileError::Problem::kDamaged,
                           fmt::format("{}: its channel noise is not usable ({}): it is damaged", p, e.what()));
  }
  prepare_what_if();
}

void SessionReplay::prepare_what_if() {
  what_if_ = recorded_;
  const int n = metadata_.channels;
  if (!options_.block.empty()) {
    estimators::Block b = [&] {
      try {
        return resolve_block(options_.block);
      } catch (const std::exception& e) {
        throw ReplayError(fmt::format("--block: {}", e.what()));
      }
    }();
    if (b.channel_count() != n) {
      throw ReplayError(fmt::format("--block {}: block '{}' has {} channels but the recording has {} (its sample sets "
                                    "have one count per channel); give a block with {} channels",
                                    options_.block, b.name(), b.channel_count(), n, n));
    }
    changes_.push_back(fmt::format("block: {} ('{}') instead of the recorded '{}': axes up to {:.3f}° from the "
                                   "recorded ones; the recorded conversion and noise kept",
                                   options_.block, b.name(), metadata_.block,
                                   largest_axis_angle(b, *recorded_.block) * kRadToDeg));
    what_if_.block = std::move(b);
  }
  if (!options_.calibration.empty()) {
    CalibrationFile file = [&] {
      try {
        return load_calibration_file(options_.calibration);
      } catch (const std::exception& e) {
        throw ReplayError(fmt::format("--cal: {}", e.what()));
      }
    }();
    // The calibration applies to the nominal block: the --block given, the recorded block when it
    // was converted nominally, or the nominal axes of the recorded calibration file.
    std::optional<estimators::Block> nominal = what_if_.block;
    if (options_.block.empty() && !calibrations_.empty() &&
        calibrations_.front().source == SessionCalibration::Source::kFile) {
      try {
        const CalibrationFile used = parse_calibration_toml(calibrations_.front().file_text, calibrations_.front().path);
        std::vector<Vec3> axes;
        for (const CalibrationChannel& c : used.channels) axes.push_back(c.nominal_axis_inB);
        nominal.emplace(metadata_.block, axes, recorded_.block->sensors());
      } catch (const std::exception& e) {
        throw ReplayError(fmt::format("--cal: the recording's own calibration file cannot be read back for its nominal "
                                      "axes ({}); give --block with the nominal block as well",
                                      e.what()));
      }
    }
    const AppliedCalibration applied = [&] {
      try {
        return apply_calibration(file, *nominal);
      } catch (const std::exception& e) {
        throw ReplayError(fmt::format("--cal: {}", e.what()));
      }
    }();
    what_if_.block = applied.block;
    what_if_.conversion = applied.conversion;
    what_if_.noise_R = applied.noise.R();
    what_if_.estimation.noise_R_m2ps4 = what_if_.noise_R;
    const double cal_rate_Hz = file.provenance.sample_rate_Hz;
    std::string rate_text;
    // As rig_session_config does: c holds at the rate it was measured at.
    if (metadata_.rate_Hz > 0.0 && std::abs(cal_rate_Hz - metadata_.rate_Hz) <= 1e-9 * metadata_.rate_Hz) {
      what_if_.estimation.fdi.noise_correlation = applied.noise_correlation;
    } else {
      rate_text = fmt::format("; measured at {} Hz, so the detector keeps the recording's noise correlation",
                              number_text(cal_rate_Hz));
    }
    what_if_.estimation.truth_offsets = file.table_offsets ? estimators::TableOffsets{file.table_offsets->roll_rad,
                                                                                       file.table_offsets->pitch_rad}
                                                           : estimators::TableOffsets{};
    what_if_.calibration_text =
        fmt::format("calibration file {} ({} calibration of block '{}' on {}, {}, plan {}){}", options_.calibration,
                    to_string(file.mode), file.provenance.block, file.provenance.rig, file.provenance.date_utc,
                    file.provenance.plan, rate_text);
    const std::string was = calibrations_.empty() ? std::string("the recorded conversion")
                            : calibrations_.front().source == SessionCalibration::Source::kFile
                                ? "the recorded calibration file " + calibrations_.front().path
                                : std::string("the recorded nominal datasheet conversion");
    changes_.push_back(fmt::format("calibration: {} instead of {}: axes up to {:.3f}° from the recorded ones{}",
                                   what_if_.calibration_text, was,
                                   largest_axis_angle(*what_if_.block, *recorded_.block) * kRadToDeg,
                                   file.table_offsets ? "; the truth takes its table offsets" : ""));
  }
  if (options_.fdi_p_fa) {
    const double p = *options_.fdi_p_fa;
    if (!(p > 0.0 && p < 1.0)) {
      throw ReplayError(fmt::format("--p-fa {} is not a probability in (0, 1); give the detector's per-sample "
                                    "false-alarm probability, e.g. 1e-4",
                                    number_text(p)));
    }
    changes_.push_back(fmt::format("FDI false-alarm probability: {} per sample instead of the recorded {}",
                                   number_text(p), number_text(recorded_.estimation.fdi.p_fa)));
    what_if_.estimation.fdi.p_fa = p;
  }
}

double SessionReplay::duration_s() const noexcept {
  return span_.empty ? 0.0 : static_cast<double>(span_.last_host_ns - span_.first_host_ns) * 1e-9;
}

SessionConfig SessionReplay::make_config(const Pipeline& p, ReplayPacing pacing) const {
  LivePipeline::Config pc(*p.block, p.conversion, estimators::ChannelNoise::correlated(p.noise_R));
  pc.nominal_sample_period_s = p.estimation.nominal_sample_period_s;
  pc.bank.fdi = p.estimation.fdi;
  pc.bank.fdi_excludes = p.estimation.fdi_excludes;
  // Four of the source's chunks: while the reader fetches the next chunk from the file, the
  // processing thread has at least two chunks queued (the reader is woken at half), so the
  // file's reading and the estimators overlap instead of taking turns.
  pc.queue_capacity = static_cast<int>(4 * kReplayChunk);
  SessionConfig c(std::move(pc));
  c.table.R_BtoT = p.estimation.truth_R_BtoT;
  c.table.offsets = p.estimation.truth_offsets;
  c.table.rig_name = metadata_.rig;
  c.source_text = fmt::format("replay of {} ({}, {} of sets{})", path_.string(), metadata_.source.empty() ? metadata_.rig : metadata_.source,
                              duration_text(duration_s()),
                              metadata_.start_utc.empty() ? std::string() : ", recorded " + metadata_.start_utc);
  c.calibration_text = p.calibration_text;
  c.rate_Hz = metadata_.rate_Hz;
  c.replay = std::make_shared<ReplayFeed>(path_, pacing, metadata_.session_clock_zero_ns, counts_.sets, polls_,
                                          table_states_);
  return c;
}

SessionConfig SessionReplay::session_config() const { return make_config(what_if_, options_.pacing); }

SessionConfig SessionReplay::recorded_config(ReplayPacing pacing) const { return make_config(recorded_, pacing); }

// ---------------------------------------------------------------------------------------------
// Running a replay

ReplayRun run_replay(Session& session, const std::function<bool()>& keep_going) {
  const std::shared_ptr<ReplayFeed> feed = session.config().replay;
  if (!feed) throw std::logic_error("run_replay: the session is not a replay (SessionConfig::replay is null)");
  const auto t0 = std::chrono::steady_clock::now();
  if (session.sensors() == nullptr) {
    const Transition t = session.start();
    const SensorLink* sensors = session.sensors();
    if (sensors == nullptr || sensors->state() != ComponentState::kActive) {
      session.stop();
      throw std::runtime_error(t.message.empty() ? "the replay's sensor board did not start" : t.message);
    }
  }
  ReplayRun run;
  for (;;) {
    const LivePipeline* p = session.sensors()->pipeline();
    // Every set handed out is through the estimators, or was refused by the pipeline (a damaged
    // row of another channel count is counted in sets_rejected, never processed).
    const LinkStats link = p != nullptr ? p->link_stats() : LinkStats{};
    if (feed->finished() ||
        (feed->progress().at_end && link.sets_processed + link.sets_rejected + link.sets_discarded >= link.frames)) {
      run.finished = true;
      break;
    }
    if (p != nullptr && p->state() == PipelineState::kFailed) {
      run.failure = p->error();
      break;
    }
    if (keep_going && !keep_going()) break;
    std::this_thread::sleep_for(kRunPoll);
  }
  session.stop();
  run.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  run.stats = session.final_stats();
  if (const LivePipeline* p = session.sensors()->pipeline()) run.link = p->link_stats();
  std::vector<SessionEvent> events;
  (void)session.events_since(0, events);
  for (const SessionEvent& e : events) {
    if (e.kind == SessionEvent::Kind::kFdi && e.fdi) run.fdi_events.push_back(*e.fdi);
  }
  return run;
}

}  // namespace redlab::rig
