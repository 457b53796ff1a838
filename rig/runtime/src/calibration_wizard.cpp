#include "redlab/rig/calibration_wizard.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <numeric>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/table_offsets.hpp"
#include "redlab/rig/table_profile.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::rig {

namespace {

using estimators::number_text;

/// The wizard thread's period: it drains the tap and looks at the session this often. At the
/// simulator's 2 kHz that is 20 sample sets a turn, far within the tap's 16 384.
constexpr std::chrono::milliseconds kWizardPeriod{10};
/// Samples waiting for the table's truth beyond this (s of data) are dropped as unusable: the
/// table's polls have stopped (its link is down), which the fault check reports.
constexpr double kMaxPendingTruth_s = 2.0;
/// Time a move takes beyond its travel at speed, for the time-left estimate (s): the table's
/// final exponential approach (0.15 s), its in-position dwell (0.2 s), the polls and the command.
constexpr double kMoveOverhead_s = 1.0;
/// Span of the sample stream over which the wizard checks the configured rate before it starts
/// (s), and the fewest sample sets it takes for it.
constexpr double kRateMeasureSpan_s = 0.25;
constexpr std::uint64_t kRateMeasureSets = 20;
/// Fewest samples a position may collect: the step/drift test needs at least two blocks of eight
/// (estimators::estimate_noise's least segment).
constexpr int kMinCollectSamples = 16;
/// Blocks of the drift test at least this long estimate their own c (estimators::estimate_noise
/// with a lag window of up to a quarter block); shorter ones use the expected c.
constexpr int kMinNoiseBlockSamples = 64;

double now_s() { return static_cast<double>(monotonic_now_ns()) * 1e-9; }

bool near(const TableAngles& a, const TableAngles& b) {
  return std::abs(a.roll_rad - b.roll_rad) <= kPositionTolerance_rad &&
         std::abs(a.pitch_rad - b.pitch_rad) <= kPositionTolerance_rad;
}

double mean_dwell(const CalibrationPlan& plan) {
  double sum = 0.0;
  for (const PlanPosition& p : plan.positions) sum += p.dwell_s;
  return plan.positions.empty() ? 0.0 : sum / static_cast<double>(plan.positions.size());
}

const ComponentView* component(const SessionSnapshot& s, const char* name) {
  for (const ComponentView& c : s.components) {
    if (c.name == name) return &c;
  }
  return nullptr;
}

}  // namespace

const char* to_string(WizardState state) noexcept {
  switch (state) {
    case WizardState::kReady: return "ready";
    case WizardState::kStarting: return "starting";
    case WizardState::kMoving: return "moving";
    case WizardState::kSettling: return "settling";
    case WizardState::kCollecting: return "collecting";
    case WizardState::kAsking: return "asking";
    case WizardState::kPaused: return "paused";
    case WizardState::kFaulted: return "faulted";
    case WizardState::kFitting: return "fitting";
    case WizardState::kDone: return "done";
    case WizardState::kAborted: return "aborted";
    case WizardState::kFailed: return "failed";
  }
  return "unknown";
}

const char* to_string(PositionProblem problem) noexcept {
  switch (problem) {
    case PositionProblem::kNone: return "none";
    case PositionProblem::kMoveRefused: return "move refused";
    case PositionProblem::kNotSettling: return "not settling";
    case PositionProblem::kLeftPosition: return "left position";
    case PositionProblem::kSamplesLost: return "samples lost";
    case PositionProblem::kSaturated: return "saturated";
    case PositionProblem::kNoisy: return "too noisy";
    case PositionProblem::kDisturbed: return "disturbed";
  }
  return "unknown";
}

ExpectedChannels expected_channels(const SessionConfig& config, double rate_Hz) {
  if (!(rate_Hz > 0.0) || !std::isfinite(rate_Hz)) {
    throw std::invalid_argument(fmt::format("the sample rate {} Hz is not usable; give the board's rate (> 0)",
                                            number_text(rate_Hz)));
  }
  const LivePipeline::Config& pc = config.pipeline;
  const int n = pc.block.channel_count();
  if (static_cast<int>(pc.conversion.size()) != n || pc.noise.channel_count() != n) {
    throw std::invalid_argument(fmt::format("the session has {} conversions and {} noise channels for a block of {} "
                                            "channels",
                                            pc.conversion.size(), pc.noise.channel_count(), n));
  }
  ExpectedChannels e;
  e.scale_counts_per_mps2.resize(n);
  e.bias_counts.resize(n);
  e.noise.R.resize(n, n);
  e.noise.c.resize(n);
  const double rho = pc.bank.fdi.noise_correlation;
  for (int i = 0; i < n; ++i) {
    const NominalConversion& ci = pc.conversion[static_cast<std::size_t>(i)];
    e.scale_counts_per_mps2(i) = 1.0 / ci.scale_mps2_per_count;
    e.bias_counts(i) = ci.offset_counts;
    // An AR(1) sequence of coefficient ρ: Σ_k ρ^|k| = (1 + ρ)/(1 − ρ).
    e.noise.c(i) = (1.0 + rho) / (1.0 - rho);
    for (int j = 0; j < n; ++j) {
      e.noise.R(i, j) = pc.noise.R()(i, j) /
                        (ci.scale_mps2_per_count * pc.conversion[static_cast<std::size_t>(j)].scale_mps2_per_count);
    }
  }
  e.noise.sample_rate_Hz = rate_Hz;
  e.noise.dof = 0.0;
  return e;
}

std::string PlanCheck::refusal() const {
  std::string all;
  if (!unreachable.empty()) {
    all = "the table cannot reach every position of the plan:";
    for (const std::string& u : unreachable) all += "\n  " + u;
  }
  if (!unobservable.empty()) all += (all.empty() ? "" : "\n") + ("the plan cannot calibrate the block: " + unobservable);
  return all;
}

PlanCheck check_calibration_plan(const CalibrationPlan& plan, const estimators::Block& block,
                                 const ExpectedChannels& expected, const std::optional<TableLimits>& limits,
                                 bool quadratic, bool table_offsets) {
  if (plan.positions.size() != plan.f_inB.size()) {
    throw std::invalid_argument(fmt::format("the plan has {} positions and {} specific forces", plan.positions.size(),
                                            plan.f_inB.size()));
  }
  PlanCheck check;
  if (limits) check.unreachable = plan_limit_problems(plan.positions, *limits);
  check.seconds_each = mean_dwell(plan);
  check.samples_each = static_cast<int>(std::lround(check.seconds_each * expected.noise.sample_rate_Hz));
  if (table_offsets && plan.R_WtoB.size() != plan.positions.size()) {
    throw std::invalid_argument(fmt::format("the plan has {} positions and {} attitudes (R_WtoB)", plan.positions.size(),
                                            plan.R_WtoB.size()));
  }
  if (table_offsets && quadratic) {
    check.unobservable = "the quadratic term and the table's offsets cannot be fitted together; fit one of them";
    return check;
  }
  try {
    check.prediction = table_offsets ? estimators::predict_plan_with_table_offsets(
                                           block, plan.R_WtoB, check.seconds_each, expected.noise,
                                           expected.scale_counts_per_mps2)
                                     : estimators::predict_plan(block, plan.f_inB, check.seconds_each, expected.noise,
                                                                expected.scale_counts_per_mps2, quadratic);
  } catch (const estimators::CalibrationPlanError& e) {
    check.unobservable = e.what();
    check.channel = e.channel();
    check.parameter = e.parameter();
  }
  return check;
}

// ---------------------------------------------------------------------------------------------
// The state machine, on the wizard's thread
// ---------------------------------------------------------------------------------------------

struct CalibrationWizard::Machine {
  /// Sums of one settling window.
  struct Window {
    VecN sum;
    VecN sum2;
    int n{0};
    void clear(int count) {
      sum.setZero(count);
      sum2.setZero(count);
      n = 0;
    }
  };

  CalibrationWizard& w;
  Session& s;
  const estimators::Block& block;
  const int channels;
  const Mat3 R_BtoT;  ///< the block's mounting on the table (v_inT = R_BtoT·v_inB)
  std::shared_ptr<SampleTap> tap;
  std::deque<daq::RawSample> pending;
  WizardProgress p;
  SessionSnapshot snap;

  // The stream.
  double rate_Hz{0.0};
  int window_n{8};
  bool rate_checked{false};
  std::int64_t first_device_us{-1};
  std::uint64_t measured_sets{0};
  std::uint64_t tap_dropped{0};

  // The position.
  int index{0};
  int attempt{1};
  std::vector<PositionRecord> accepted;
  std::vector<int> skipped;
  TableAngles target{};
  std::uint64_t move_id{0};
  bool move_accepted{false};
  double deadline_s{0.0};
  std::int64_t phase_start_ns{0};
  std::uint64_t attempt_serial{0};  ///< +1 at every (re)start of a position
  bool home_requested{false};
  std::string date_utc;

  // Settling.
  Window win;
  VecN prev_mean;
  bool have_prev{false};
  int still{0};
  std::string settle_why;  ///< why the last window was not still

  // Collecting.
  Eigen::MatrixXd buf;
  int collect_n{0};
  int collected{0};
  Vec3 f_sum{Vec3::Zero()};
  double roll_sum{0.0};   ///< Σ of the truth's angles over the samples kept (rad)
  double pitch_sum{0.0};
  std::uint32_t last_seq{0};
  std::int64_t first_host_ns{0};
  std::int64_t last_host_ns{0};

  Machine(CalibrationWizard& wizard, Session& session)
      : w(wizard),
        s(session),
        block(session.block()),
        channels(session.block().channel_count()),
        R_BtoT(session.config().table.R_BtoT) {
    p.positions = static_cast<int>(w.plan_.positions.size());
    p.state = WizardState::kStarting;
    p.message = "waiting for the table to be homed and idle";
    rate_Hz = w.expected_.noise.sample_rate_Hz;
    win.clear(channels);
  }

  // ---- log and progress
  void log(std::string text, PositionProblem problem = PositionProblem::kNone, bool about_position = true) {
    const std::lock_guard<std::mutex> lock(w.log_mutex_);
    WizardLogEntry e;
    e.seq = w.log_.size() + 1;
    e.t_s = s.now_s();
    e.position = about_position ? index : -1;
    e.problem = problem;
    e.text = std::move(text);
    w.log_.push_back(std::move(e));
    p.log_entries = w.log_.size();
  }

  std::string where() const {
    return fmt::format("position {}/{} '{}'", index + 1, p.positions, w.plan_.positions[static_cast<std::size_t>(index)].name);
  }

  /// The move's speed: the position's own, else the wizard's, else nullopt (the link's default).
  std::optional<double> commanded_speed(int i) const {
    const PlanPosition& pos = w.plan_.positions[static_cast<std::size_t>(i)];
    return pos.speed_rad_s ? pos.speed_rad_s : w.options_.speed_rad_s;
  }
  double speed_rad_s(int i) const {
    return commanded_speed(i).value_or(s.config().table.controller.default_speed_rad_s);
  }
  double settle_estimate_s() const { return (w.options_.settle_windows + 1) * w.options_.settle_window_s; }

  void update_times() {
    // The plan's time: per position the travel from the one before at its speed, the table's
    // settling, the block's settling and the collection.
    double total = 0.0;
    double left = 0.0;
    TableAngles from{};
    if (snap.table.have_status) from = snap.table.status.actual;
    TableAngles prev{};
    for (int i = 0; i < p.positions; ++i) {
      const PlanPosition& pos = w.plan_.positions[static_cast<std::size_t>(i)];
      const double move = travel_rad(prev, pos.angles) / speed_rad_s(i) + kMoveOverhead_s;
      const double one = move + settle_estimate_s() + pos.dwell_s;
      total += one;
      prev = pos.angles;
      if (i < index) continue;
      if (i > index) {
        left += one;
        continue;
      }
      switch (p.state) {
        case WizardState::kMoving:
          left += travel_rad(from, pos.angles) / speed_rad_s(i) + kMoveOverhead_s + settle_estimate_s() + pos.dwell_s;
          break;
        case WizardState::kSettling: left += settle_estimate_s() + pos.dwell_s; break;
        case WizardState::kCollecting: left += std::max(0.0, pos.dwell_s - p.collected_s); break;
        default: left += one; break;
      }
    }
    p.time_left_s = left;
    p.fraction = total > 0.0 ? std::clamp(1.0 - left / total, 0.0, 1.0) : 1.0;
  }

  void publish() {
    if (index < p.positions) {
      const PlanPosition& pos = w.plan_.positions[static_cast<std::size_t>(index)];
      p.position = index;
      p.label = pos.name;
      p.target = pos.angles;
      p.collect_s = pos.dwell_s;
    } else {
      p.position = p.positions;
      p.label.clear();
    }
    p.attempt = attempt;
    p.collected_s = p.state == WizardState::kCollecting && rate_Hz > 0.0 ? collected / rate_Hz : 0.0;
    p.skipped = static_cast<int>(skipped.size());
    p.rate_Hz = rate_Hz;
    if (p.state == WizardState::kDone) {
      p.time_left_s = 0.0;
      p.fraction = 1.0;
    } else if (p.state != WizardState::kFailed && p.state != WizardState::kAborted) {
      update_times();
    }
    (void)w.progress_.publish(p);
  }

  // ---- faults
  /// What keeps the wizard from going on, or "".
  std::string fault() const {
    if (const ComponentView* c = component(snap, "sensor board"); c != nullptr && c->state == ComponentState::kError) {
      return "the sensor board link failed: " + c->error + "; it is reopened by itself (or: recover sensors)";
    }
    if (const ComponentView* c = component(snap, "tilt table"); c != nullptr && c->state == ComponentState::kError) {
      return "the tilt table link failed: " + c->error + "; the session retries it every 2 s (or: recover table)";
    }
    const TableView& t = snap.table;
    if (!t.connected) {
      return "the tilt table link is down" + (t.last_message.empty() ? std::string() : " (" + t.last_message + ")") +
             "; it reconnects by itself";
    }
    if (!t.have_status) return "no status from the tilt table yet";
    if (t.status.estop) return "the table's emergency stop is latched: release it, then reset the table (reset)";
    if (t.status.fault != TableFault::kNone) {
      return fmt::format("the table faulted ({} on the {} axis): clear the cause, then reset the table (reset)",
                         to_string(t.status.fault), to_string(t.status.fault_axis));
    }
    if (!t.status.homed) return "the table is not homed (a stall loses the homing): the wizard homes it";
    return {};
  }

  bool sim_failed(std::string& why) const {
    const ComponentView* c = component(snap, "simulated rig");
    if (c == nullptr || c->state != ComponentState::kError) return false;
    why = "the simulated rig failed: " + c->error + "; it is not restarted by itself: restart the calibration";
    return true;
  }

  /// Homes the table once when it is reachable, not homed and not already homing.
  void home_if_needed() {
    const TableView& t = snap.table;
    if (!t.connected || !t.have_status || t.status.homed || t.status.homing || t.status.moving) return;
    if (t.status.estop || t.status.fault != TableFault::kNone || home_requested) return;
    home_requested = true;
    (void)s.submit(session_command(s, "home"));
    log("the table is not homed: homing it", PositionProblem::kNone, false);
  }

  // ---- transitions
  void enter_moving() {
    target = w.plan_.positions[static_cast<std::size_t>(index)].angles;
    move_id = s.submit(move_command(target, commanded_speed(index)));
    move_accepted = false;
    TableAngles from = snap.table.have_status ? snap.table.status.actual : TableAngles{};
    deadline_s = now_s() + travel_rad(from, target) / speed_rad_s(index) + w.options_.move_margin_s;
    pending.clear();
    ++attempt_serial;
    p.state = WizardState::kMoving;
    p.message = fmt::format("{}: moving the table to {}", where(), angles_text(target));
  }

  void enter_settling() {
    p.state = WizardState::kSettling;
    phase_start_ns = monotonic_now_ns();
    deadline_s = now_s() + w.options_.settle_timeout_s;
    win.clear(channels);
    have_prev = false;
    still = 0;
    settle_why = "no still sample yet";
    p.message = fmt::format("{}: in position; waiting for the block to settle", where());
  }

  void enter_collecting() {
    p.state = WizardState::kCollecting;
    collect_n = static_cast<int>(std::lround(w.plan_.positions[static_cast<std::size_t>(index)].dwell_s * rate_Hz));
    buf.resize(channels, collect_n);
    collected = 0;
    f_sum.setZero();
    roll_sum = 0.0;
    pitch_sum = 0.0;
    tap_dropped = tap->dropped();
    p.message = fmt::format("{}: collecting {} samples", where(), collect_n);
  }

  void next_position() {
    ++index;
    attempt = 1;
    if (index == p.positions) {
      p.state = WizardState::kFitting;
      p.message = "every position collected: estimating the noise and fitting";
      return;
    }
    enter_moving();
  }

  /// A failed attempt: retry, or ask once the retries are used up.
  void problem(PositionProblem kind, const std::string& why) {
    p.last_problem = kind;
    if (attempt > w.options_.max_retries) {
      log(fmt::format("{}: {}: {}", where(), to_string(kind), why), kind);
      std::string reason;
      p.skip_possible = skip_possible(reason);
      p.question = fmt::format("{} failed {} times (last: {}: {}). Retry, skip{} or abort?", where(), attempt,
                               to_string(kind), why, p.skip_possible ? "" : " (not possible: " + reason + ")");
      p.state = WizardState::kAsking;
      p.message = p.question;
      return;
    }
    ++attempt;
    ++p.retries;
    log(fmt::format("{}: {}: {}; retry {} of {}", where(), to_string(kind), why, attempt - 1, w.options_.max_retries),
        kind);
    enter_moving();
  }

  /// Whether the accepted positions and those still to come calibrate every parameter without
  /// the current one.
  bool skip_possible(std::string& why) const {
    std::vector<Vec3> f;
    std::vector<Mat3> M;
    for (const PositionRecord& r : accepted) {
      f.push_back(r.f_inB);
      M.push_back(base_to_block(r.measured, R_BtoT));
    }
    for (std::size_t i = static_cast<std::size_t>(index) + 1; i < w.plan_.f_inB.size(); ++i) {
      f.push_back(w.plan_.f_inB[i]);
      if (i < w.plan_.R_WtoB.size()) M.push_back(w.plan_.R_WtoB[i]);
    }
    try {
      estimators::check_plan(block, f, w.options_.fit.quadratic);
      if (w.options_.fit.table_offsets) {
        estimators::check_table_offsets(block, M, w.expected_.noise, w.expected_.scale_counts_per_mps2);
      }
      return true;
    } catch (const estimators::CalibrationPlanError& e) {
      why = e.what();
    } catch (const std::invalid_argument& e) {
      why = e.what();
    }
    return false;
  }

  // ---- samples
  bool saturated(const daq::RawSample& x, std::string& why) const {
    if ((x.status & daq::status_bit::kSaturated) != 0) {
      why = "a sample set has the saturated status bit (a channel at a rail)";
      return true;
    }
    const auto& rails = w.options_.rail_counts;
    for (int i = 0; i < channels && static_cast<std::size_t>(i) < rails.size(); ++i) {
      const std::int32_t v = x.counts[static_cast<std::size_t>(i)];
      if (v <= rails[static_cast<std::size_t>(i)].first || v >= rails[static_cast<std::size_t>(i)].second) {
        why = fmt::format("{} reads {} counts, at its rail", block.channel_label(i), v);
        return true;
      }
    }
    return false;
  }

  void restart_settling() {
    win.clear(channels);
    have_prev = false;
    still = 0;
  }

  void settle_sample(const daq::RawSample& x, bool at_target) {
    if (!at_target) {
      restart_settling();
      settle_why = "the table is not at rest at the position";
      return;
    }
    std::string why;
    if (saturated(x, why)) {
      problem(PositionProblem::kSaturated, why);
      return;
    }
    for (int i = 0; i < channels; ++i) {
      const double v = x.counts[static_cast<std::size_t>(i)];
      win.sum(i) += v;
      win.sum2(i) += v * v;
    }
    if (++win.n < window_n) return;
    const double n = win.n;
    const VecN mean = win.sum / n;
    bool is_still = true;
    const estimators::NoiseModel& e = w.expected_.noise;
    for (int i = 0; i < channels && is_still; ++i) {
      const double var = std::max(0.0, (win.sum2(i) - n * mean(i) * mean(i)) / (n - 1.0));
      if (var > w.options_.noise_limit * e.R(i, i)) {
        is_still = false;
        settle_why = fmt::format("{} varies {}× the expected variance", block.channel_label(i),
                                 number_text(std::round(var / e.R(i, i) * 10.0) / 10.0));
      } else if (have_prev) {
        const double sd = std::sqrt(2.0 * e.R(i, i) * e.c(i) / n);
        const double z = std::abs(mean(i) - prev_mean(i)) / sd;
        if (z > w.options_.settle_z) {
          is_still = false;
          settle_why = fmt::format("{}'s mean moved {} σ between windows", block.channel_label(i),
                                   number_text(std::round(z * 10.0) / 10.0));
        }
      }
    }
    still = is_still && have_prev ? still + 1 : 0;
    prev_mean = mean;
    have_prev = true;
    win.clear(channels);
    if (still >= w.options_.settle_windows) enter_collecting();
  }

  void collect_sample(const daq::RawSample& x, const TableTruth& t, bool at_target) {
    if (!at_target) {
      problem(PositionProblem::kLeftPosition,
              t.known ? fmt::format("the table left the position while collecting ({}{})",
                                    t.at_rest ? "at rest at " : "moving, at ", angles_text(t.angles))
                      : std::string("the table's attitude at a sample's time is unknown (its polls stopped)"));
      return;
    }
    if (collected > 0 && x.seq != last_seq + 1U) {
      problem(PositionProblem::kSamplesLost,
              fmt::format("{} sample sets missing (sequence gap {} → {})", x.seq - last_seq - 1U, last_seq, x.seq));
      return;
    }
    std::string why;
    if (saturated(x, why)) {
      problem(PositionProblem::kSaturated, why);
      return;
    }
    for (int i = 0; i < channels; ++i) buf(i, collected) = x.counts[static_cast<std::size_t>(i)];
    if (collected == 0) first_host_ns = x.host_time_ns;
    last_host_ns = x.host_time_ns;
    last_seq = x.seq;
    f_sum += t.f_inB;
    roll_sum += t.angles.roll_rad;
    pitch_sum += t.angles.pitch_rad;
    if (++collected == collect_n) evaluate();
  }

  /// The checks of a complete collection; accepts it or retries.
  void evaluate() {
    const int blocks = std::clamp(collect_n / kMinCollectSamples, 2, std::max(2, w.options_.drift_blocks));
    const int nb = collect_n / blocks;
    std::vector<Eigen::MatrixXd> parts;
    for (int j = 0; j < blocks; ++j) {
      const int first = j * nb;
      const int count = j + 1 == blocks ? collect_n - first : nb;
      parts.push_back(buf.middleCols(first, count));
    }
    const estimators::NoiseModel& e = w.expected_.noise;
    const auto ratio_text = [](double r) { return number_text(std::round(r * 10.0) / 10.0); };
    // Each block's variance against the expected noise. Most blocks above noise_limit: the
    // channel is noisier than it should be (too noisy). One or a few: something happened during
    // the collection (a burst, a knock, a step inside a block): disturbed. A block's variance
    // has about ν = (n_b − 1)/c degrees of freedom, so a short block gets the χ²_ν point of
    // drift_alpha over every block and channel when that is above noise_limit.
    for (int i = 0; i < channels; ++i) {
      std::vector<double> ratio;
      int worst = 0;
      for (int j = 0; j < blocks; ++j) {
        const Eigen::MatrixXd& part = parts[static_cast<std::size_t>(j)];
        const double n = static_cast<double>(part.cols());
        const double m = part.row(i).mean();
        const double var = (part.row(i).array() - m).square().sum() / (n - 1.0);
        ratio.push_back(var / e.R(i, i));
        if (ratio.back() > ratio[static_cast<std::size_t>(worst)]) worst = j;
      }
      std::vector<double> sorted = ratio;
      std::nth_element(sorted.begin(), sorted.begin() + blocks / 2, sorted.end());
      const double median = sorted[static_cast<std::size_t>(blocks / 2)];
      if (median > w.options_.noise_limit) {
        problem(PositionProblem::kNoisy,
                fmt::format("{} has {}× the expected variance (rms {} counts, expected {})", block.channel_label(i),
                            ratio_text(median), ratio_text(std::sqrt(median * e.R(i, i))),
                            ratio_text(std::sqrt(e.R(i, i)))));
        return;
      }
      const double dof = (static_cast<double>(nb) - 1.0) / std::max(1.0, e.c(i));
      const double burst = std::max(w.options_.noise_limit,
                                    estimators::stats::chi2_threshold(w.options_.drift_alpha / (channels * blocks), dof) / dof);
      if (ratio[static_cast<std::size_t>(worst)] > burst) {
        problem(PositionProblem::kDisturbed,
                fmt::format("{}: block {} of {} has {}× the expected variance while collecting (a burst or a step; limit "
                            "{}×)",
                            block.channel_label(i), worst + 1, blocks, ratio_text(ratio[static_cast<std::size_t>(worst)]),
                            ratio_text(burst)));
        return;
      }
    }
    // A drift or a step between blocks: the blocks' means must agree, with R_ii pooled within
    // the blocks (each block's own mean removed, so a step between blocks does not inflate it)
    // and c_i estimated within them too when the blocks are long enough for the lag window
    // (estimators::estimate_noise); shorter blocks use the expected c_i.
    VecN pooled = VecN::Zero(channels);
    for (const Eigen::MatrixXd& part : parts) {
      pooled += (part.colwise() - part.rowwise().mean()).rowwise().squaredNorm();
    }
    pooled /= static_cast<double>(collect_n - blocks);
    for (int i = 0; i < channels; ++i) {
      if (pooled(i) == 0.0 && e.R(i, i) >= 1.0) {
        problem(PositionProblem::kDisturbed,
                fmt::format("{} did not change by a single count while collecting (stuck or disconnected?)",
                            block.channel_label(i)));
        return;
      }
    }
    VecN c = e.c;
    if (nb >= kMinNoiseBlockSamples) {
      try {
        c = estimators::estimate_noise(parts, rate_Hz).model.c;
      } catch (const std::invalid_argument& ex) {
        problem(PositionProblem::kDisturbed, std::string("the samples are not a still sensor's: ") + ex.what());
        return;
      }
    }
    const double limit = estimators::stats::chi2_threshold(w.options_.drift_alpha / channels, blocks - 1.0);
    const VecN mean = buf.rowwise().mean();
    for (int i = 0; i < channels; ++i) {
      // A channel quieter than its quantisation (a variance under 1/12 count², a uniform error
      // of one count) is taken at that floor, so a nearly constant channel is not held to a
      // tolerance finer than its counts.
      double chi2 = 0.0;
      for (const Eigen::MatrixXd& part : parts) {
        const double d = part.row(i).mean() - mean(i);
        chi2 += static_cast<double>(part.cols()) * d * d / (std::max(pooled(i), 1.0 / 12.0) * c(i));
      }
      if (chi2 > limit) {
        problem(PositionProblem::kDisturbed,
                fmt::format("{}'s mean moved while collecting (its {} block means spread χ² {} on {} dof, limit {})",
                            block.channel_label(i), blocks, ratio_text(chi2), blocks - 1, ratio_text(limit)));
        return;
      }
    }
    PositionRecord r;
    r.index = index;
    r.label = w.plan_.positions[static_cast<std::size_t>(index)].name;
    r.angles = target;
    r.f_inB = f_sum / static_cast<double>(collected);
    r.measured = TableAngles{roll_sum / collected, pitch_sum / collected};
    r.mean = mean;
    r.samples = buf;
    r.attempts = attempt;
    r.first_host_s = s.to_session_s(first_host_ns);
    r.last_host_s = s.to_session_s(last_host_ns);
    log(fmt::format("{}: {} samples kept{}", where(), collected,
                    attempt > 1 ? fmt::format(" (attempt {})", attempt) : std::string()));
    accepted.push_back(std::move(r));
    p.done = static_cast<int>(accepted.size());
    next_position();
  }

  /// Hands the samples whose truth is known to the settling or collecting step, in order.
  void consume() {
    const TableLink* table = s.table();
    const std::int64_t newest = table != nullptr ? table->track().newest_ns() : INT64_MIN;
    const std::uint64_t serial = attempt_serial;
    while (!pending.empty() && attempt_serial == serial &&
           (p.state == WizardState::kSettling || p.state == WizardState::kCollecting)) {
      const daq::RawSample x = pending.front();
      if (x.host_time_ns > newest) break;  // the poll after it has not arrived yet
      pending.pop_front();
      if (x.host_time_ns < phase_start_ns) continue;  // from before this position's settling
      const TableTruth t = s.truth_at(x.host_time_ns);
      const bool at_target = t.known && t.at_rest && near(t.angles, target);
      if (p.state == WizardState::kSettling) {
        settle_sample(x, at_target);  // once settled, the next sample is the collection's first
      } else {
        collect_sample(x, t, at_target);
      }
    }
  }

  void drain() {
    daq::RawSample x;
    while (tap->pop(x)) pending.push_back(x);
    const double keep = std::max(rate_Hz, 1.0) * kMaxPendingTruth_s;
    while (static_cast<double>(pending.size()) > keep) pending.pop_front();
  }

  // ---- the states
  void starting() {
    std::string f = fault();
    if (!f.empty()) {
      // A link configured to home at start-up (the simulated rig's) is already doing it.
      if (!s.config().table.home_on_start) home_if_needed();
      p.message = "waiting: " + f;
      return;
    }
    if (snap.table.status.moving) {
      p.message = "waiting for the table to finish its move (homing)";
      return;
    }
    // The rate: the session's, checked against the stream's device clock.
    for (const daq::RawSample& x : pending) {
      if (rate_checked) break;
      if (first_device_us < 0) first_device_us = static_cast<std::int64_t>(x.device_time_us);
      ++measured_sets;
      const double span = static_cast<double>(static_cast<std::int64_t>(x.device_time_us) - first_device_us) * 1e-6;
      if (span >= kRateMeasureSpan_s && measured_sets > kRateMeasureSets) {
        const double measured = static_cast<double>(measured_sets - 1) / span;
        if (std::abs(measured - rate_Hz) > 0.05 * rate_Hz) {
          log(fmt::format("the board sends {} sample sets per second, not the {} Hz configured: using {} Hz",
                          number_text(std::round(measured * 10.0) / 10.0), number_text(rate_Hz),
                          number_text(std::round(measured * 10.0) / 10.0)),
              PositionProblem::kNone, false);
          rate_Hz = measured;
        }
        rate_checked = true;
      }
    }
    pending.clear();
    if (!rate_checked) {
      p.message = "measuring the sample rate";
      return;
    }
    window_n = std::max(8, static_cast<int>(std::lround(w.options_.settle_window_s * rate_Hz)));
    for (const PlanPosition& pos : w.plan_.positions) {
      if (std::lround(pos.dwell_s * rate_Hz) < kMinCollectSamples) {
        fail(fmt::format("{} s at {} Hz is {} samples per position; give at least {} (longer positions)",
                         number_text(pos.dwell_s), number_text(rate_Hz), std::lround(pos.dwell_s * rate_Hz),
                         kMinCollectSamples));
        return;
      }
    }
    // The device's own limits, now that the table is connected.
    if (snap.table.limits) {
      const TableLimits limits = w.options_.limits ? intersect(*w.options_.limits, *snap.table.limits) : *snap.table.limits;
      const std::vector<std::string> problems = plan_limit_problems(w.plan_.positions, limits);
      if (!problems.empty()) {
        std::string all = "the table cannot reach every position of the plan (its published limits):";
        for (const std::string& q : problems) all += "\n  " + q;
        fail(all);
        return;
      }
    }
    date_utc = utc_timestamp(std::chrono::system_clock::now());
    log(fmt::format("starting: {} positions, {} Hz", p.positions, number_text(rate_Hz)), PositionProblem::kNone, false);
    enter_moving();
  }

  void moving() {
    if (!move_accepted) {
      const std::optional<CommandOutcome> o = s.outcome(move_id);
      if (o && o->status == CommandStatus::kPending) return;
      if (!o || o->status != CommandStatus::kOk) {
        problem(PositionProblem::kMoveRefused,
                o ? fmt::format("{} {}: {}", o->command, to_string(o->status), o->text) : std::string("no outcome"));
        return;
      }
      move_accepted = true;
    }
    if (table_holds(snap.table, target)) {
      enter_settling();
      return;
    }
    if (now_s() > deadline_s) {
      problem(PositionProblem::kMoveRefused, fmt::format("the table was not in position at {} in time (it is {})",
                                                         angles_text(target), table_state_word(snap.table.status)));
    }
  }

  void asking() {
    const int d = w.decision_.exchange(-1, std::memory_order_acq_rel);
    if (d < 0) return;
    switch (static_cast<WizardDecision>(d)) {
      case WizardDecision::kRetry:
        log(fmt::format("{}: retrying, as asked", where()));
        ++attempt;
        ++p.retries;
        p.question.clear();
        enter_moving();
        return;
      case WizardDecision::kSkip: {
        std::string why;
        if (!skip_possible(why)) {
          log(fmt::format("{}: cannot skip it: without it {}", where(), why));
          return;
        }
        log(fmt::format("{}: skipped, as asked", where()));
        skipped.push_back(index);
        p.question.clear();
        next_position();
        return;
      }
      case WizardDecision::kAbort:
        p.question.clear();
        aborted();
        return;
    }
  }

  void fitting() {
    std::vector<Eigen::MatrixXd> segments;
    std::vector<estimators::PositionMean> means;
    CalibrationProvenance prov;
    for (const PositionRecord& r : accepted) {
      segments.push_back(r.samples);
      estimators::PositionMean m;
      m.f_inB = r.f_inB;
      m.mean = r.mean;
      m.samples = static_cast<int>(r.samples.cols());
      m.label = r.label;
      m.R_WtoB = base_to_block(r.measured, R_BtoT);
      means.push_back(std::move(m));
      prov.samples_per_position.push_back(m.samples);
    }
    auto result = std::make_unique<CalibrationResult>();
    try {
      result->noise = estimators::estimate_noise(segments, rate_Hz);
      result->fit = estimators::fit_calibration(block, means, result->noise.model, w.options_.fit);
      prov.rig = w.options_.rig_name.empty() ? s.config().table.rig_name : w.options_.rig_name;
      prov.date_utc = date_utc;
      prov.plan = w.plan_.name;
      prov.positions = static_cast<int>(accepted.size());
      double seconds = 0.0;
      for (const int n : prov.samples_per_position) seconds += n / rate_Hz;
      prov.seconds_per_position = seconds / static_cast<double>(accepted.size());
      prov.sample_rate_Hz = rate_Hz;
      prov.software = software_version();
      result->file = calibration_from_fit(block, result->fit, result->noise.model, std::move(prov));
    } catch (const std::exception& e) {
      fail(std::string("the fit failed: ") + e.what());
      return;
    }
    result->positions = std::move(accepted);
    result->skipped = skipped;
    const estimators::CalibrationFit& fit = result->fit;
    p.message = fmt::format("calibrated from {} positions: χ² {} on {} dof{}", result->positions.size(),
                            number_text(std::round(fit.chi2 * 10.0) / 10.0), fit.dof,
                            fit.se_inflation > 1.0 ? fmt::format(" (misfit: standard errors × {})",
                                                                 number_text(std::round(fit.se_inflation * 100.0) / 100.0))
                                                   : std::string());
    log(p.message, PositionProblem::kNone, false);
    w.result_ = std::move(result);
    p.state = WizardState::kDone;
  }

  void fail(const std::string& why) {
    p.state = WizardState::kFailed;
    p.message = why;
    log("failed: " + why, PositionProblem::kNone, false);
  }

  void aborted() {
    if (snap.table.have_status && snap.table.status.moving) (void)s.submit(session_command(s, "stop"));
    p.state = WizardState::kAborted;
    p.message = "aborted; the table stays where it is";
    log(p.message, PositionProblem::kNone, false);
  }

  [[nodiscard]] bool terminal() const {
    return p.state == WizardState::kDone || p.state == WizardState::kAborted || p.state == WizardState::kFailed;
  }

  void step() {
    s.snapshot(snap);
    drain();
    if (w.abort_.load(std::memory_order_acquire)) {
      aborted();
      return;
    }
    std::string why;
    if (sim_failed(why)) {
      fail(why);
      return;
    }
    const bool pause = w.pause_.load(std::memory_order_acquire);
    switch (p.state) {
      case WizardState::kStarting: starting(); return;
      case WizardState::kFitting: fitting(); return;
      case WizardState::kAsking:
        pending.clear();
        asking();
        return;
      case WizardState::kPaused:
        pending.clear();
        if (!pause) {
          log(fmt::format("{}: resumed; the position starts again", where()));
          enter_moving();
        }
        return;
      case WizardState::kFaulted: {
        pending.clear();
        const std::string f = fault();
        home_if_needed();
        if (!f.empty()) {
          p.message = "paused: " + f;
          return;
        }
        if (snap.table.status.moving) return;  // homing
        home_requested = false;
        log(fmt::format("{}: the table is back; the position starts again", where()));
        enter_moving();
        return;
      }
      case WizardState::kMoving:
      case WizardState::kSettling:
      case WizardState::kCollecting: {
        if (pause) {
          p.state = WizardState::kPaused;
          p.message = fmt::format("{}: paused; what was collected here is dropped", where());
          log(p.message);
          return;
        }
        const std::string f = fault();
        if (!f.empty()) {
          p.state = WizardState::kFaulted;
          p.message = "paused: " + f;
          log(fmt::format("{}: paused: {}; the wizard resumes when it is back", where(), f));
          home_requested = false;
          return;
        }
        if (p.state == WizardState::kMoving) {
          moving();
          return;
        }
        if (p.state == WizardState::kCollecting && tap->dropped() != tap_dropped) {
          problem(PositionProblem::kSamplesLost,
                  fmt::format("{} sample sets were dropped by a full tap", tap->dropped() - tap_dropped));
          return;
        }
        consume();
        if (p.state == WizardState::kSettling && now_s() > deadline_s) {
          problem(PositionProblem::kNotSettling, fmt::format("the block did not settle within {} s ({})",
                                                             number_text(w.options_.settle_timeout_s), settle_why));
        }
        return;
      }
      case WizardState::kReady:
      case WizardState::kDone:
      case WizardState::kAborted:
      case WizardState::kFailed:
        return;
    }
  }
};

// ---------------------------------------------------------------------------------------------

CalibrationWizard::CalibrationWizard(Session& session, CalibrationPlan plan, CalibrationWizardOptions options)
    : session_(session), plan_(std::move(plan)), options_(std::move(options)) {
  if (plan_.positions.empty()) throw std::invalid_argument("the calibration plan has no positions");
  if (options_.max_retries < 0) {
    throw std::invalid_argument(fmt::format("max_retries {} must be 0 or more", options_.max_retries));
  }
  if (!(options_.settle_window_s > 0.0) || options_.settle_windows < 1 || !(options_.settle_z > 0.0) ||
      !(options_.noise_limit > 1.0) || !(options_.drift_alpha > 0.0 && options_.drift_alpha < 1.0) ||
      options_.drift_blocks < 2) {
    throw std::invalid_argument(
        "wizard options: settle_window_s > 0, settle_windows ≥ 1, settle_z > 0, noise_limit > 1, drift_alpha in (0, 1) "
        "and drift_blocks ≥ 2 are needed");
  }
  if (options_.expected) {
    expected_ = *options_.expected;
  } else {
    if (!(session_.config().rate_Hz > 0.0)) {
      throw std::invalid_argument(
          "the board's sample rate is not known: pass the expected channels (CalibrationWizardOptions::expected) with "
          "its rate");
    }
    expected_ = expected_channels(session_.config(), session_.config().rate_Hz);
  }
  const double rate = expected_.noise.sample_rate_Hz;
  for (const PlanPosition& pos : plan_.positions) {
    if (std::lround(pos.dwell_s * rate) < kMinCollectSamples) {
      throw std::invalid_argument(fmt::format("{} s at {} Hz is {} samples per position; give at least {} s",
                                              number_text(pos.dwell_s), number_text(rate),
                                              std::lround(pos.dwell_s * rate),
                                              number_text(kMinCollectSamples / rate)));
    }
  }
  check_ = check_calibration_plan(plan_, session_.block(), expected_, options_.limits, options_.fit.quadratic,
                                  options_.fit.table_offsets);
  if (!check_.ok()) throw CalibrationRefusedError(check_);
  WizardProgress p;
  p.positions = static_cast<int>(plan_.positions.size());
  p.message = "ready";
  p.rate_Hz = rate;
  (void)progress_.publish(p);
}

CalibrationWizard::~CalibrationWizard() {
  abort();
  join();
}

void CalibrationWizard::start() {
  if (started_.exchange(true)) return;
  thread_ = std::thread([this] { run(); });
}

void CalibrationWizard::answer(WizardDecision decision) noexcept {
  decision_.store(static_cast<int>(decision), std::memory_order_release);
}

WizardProgress CalibrationWizard::progress() const {
  WizardProgress p;
  (void)progress_.latest(p);
  return p;
}

std::uint64_t CalibrationWizard::log_since(std::uint64_t after, std::vector<WizardLogEntry>& out) const {
  const std::lock_guard<std::mutex> lock(log_mutex_);
  for (std::size_t i = after; i < log_.size(); ++i) out.push_back(log_[i]);
  return log_.size();
}

void CalibrationWizard::join() {
  if (thread_.joinable()) thread_.join();
}

const CalibrationResult* CalibrationWizard::result() const noexcept {
  return finished() ? result_.get() : nullptr;
}

void CalibrationWizard::run() noexcept {
  std::shared_ptr<SampleTap> tap = session_.open_tap();
  try {
    Machine m(*this, session_);
    if (!tap) {
      m.fail("no sample tap is free (every one of the session's taps is open)");
    } else {
      m.tap = tap;
      while (!m.terminal()) {
        m.step();
        m.publish();
        if (m.terminal()) break;
        std::this_thread::sleep_for(kWizardPeriod);
      }
    }
    m.publish();
  } catch (const std::exception& e) {
    WizardProgress p = progress();
    p.state = WizardState::kFailed;
    p.message = std::string("the wizard failed: ") + e.what();
    (void)progress_.publish(p);
  }
  session_.close_tap(tap);
  finished_.store(true, std::memory_order_release);
}

}  // namespace redlab::rig
