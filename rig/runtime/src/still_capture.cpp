#include "redlab/rig/still_capture.hpp"

#include <algorithm>
#include <cmath>
#include <deque>
#include <memory>
#include <thread>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/table_profile.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::rig {

namespace {

using estimators::number_text;

/// When the session does not know its rate, the lead-in measures it over at least this span of
/// the board's clock (s) and this many sets, as the calibration wizard does before it starts.
constexpr double kRateMeasureSpan_s = 0.25;
constexpr long long kRateMeasureSets = 20;
constexpr std::chrono::milliseconds kMaxPeriod{200};

double seconds_between(std::int64_t from_ns, std::int64_t to_ns) { return static_cast<double>(to_ns - from_ns) * 1e-9; }

bool near(const TableAngles& a, const TableAngles& b) {
  return std::abs(a.roll_rad - b.roll_rad) <= kPositionTolerance_rad &&
         std::abs(a.pitch_rad - b.pitch_rad) <= kPositionTolerance_rad;
}

const ComponentView* component(const SessionSnapshot& s, const char* name) {
  for (const ComponentView& c : s.components) {
    if (c.name == name) return &c;
  }
  return nullptr;
}

/// "1.2 s" with one decimal, for messages.
std::string secs(double s) { return number_text(std::round(s * 10.0) / 10.0) + " s"; }

/// Closes the tap however the capture ends.
struct TapGuard {
  Session& session;
  std::shared_ptr<SampleTap> tap;
  ~TapGuard() {
    if (tap) session.close_tap(tap);
  }
};

class Capturer {
 public:
  Capturer(Session& s, const StillCaptureOptions& o, const StillCaptureCallback& cb)
      : s_(s), o_(o), cb_(cb), channels_(s.block().channel_count()), rate_Hz_(s.config().rate_Hz) {
    if (rate_Hz_ > 0.0) p_.target = std::llround(o_.seconds * rate_Hz_);
  }

  StillCapture run() {
    TapGuard guard{s_, s_.open_tap()};
    if (!guard.tap) {
      throw StillCaptureError(StillCaptureProblem::kNoTap,
                              "no sample tap is free (every one of the session's taps is open): close another "
                              "consumer (recorder, wizard) and capture again");
    }
    tap_ = guard.tap.get();
    enter(StillCapturePhase::kWaitingForTable);
    for (;;) {
      s_.snapshot(snap_);
      check_components();
      drain();
      switch (p_.phase) {
        case StillCapturePhase::kWaitingForTable: wait_for_table(); break;
        case StillCapturePhase::kLeadIn:
        case StillCapturePhase::kCollecting: consume(); break;
        case StillCapturePhase::kDone: break;
      }
      if (p_.phase == StillCapturePhase::kDone) break;
      p_.waited_s = seconds_between(phase_start_ns_, monotonic_now_ns());
      p_.collected = collected_;
      p_.collected_s = rate_Hz_ > 0.0 ? static_cast<double>(collected_) / rate_Hz_ : 0.0;
      if (cb_ && !cb_(p_)) {
        throw StillCaptureError(StillCaptureProblem::kAborted,
                                fmt::format("the capture was aborted after {} of {} ({} sets kept)",
                                            secs(p_.collected_s), secs(o_.seconds), collected_));
      }
      std::this_thread::sleep_for(o_.period);
    }
    p_.collected = collected_;
    p_.collected_s = o_.seconds;
    p_.message = fmt::format("captured {} sets", collected_);
    if (cb_) (void)cb_(p_);
    return result();
  }

 private:
  // ---- phases
  void enter(StillCapturePhase phase) {
    p_.phase = phase;
    phase_start_ns_ = monotonic_now_ns();
    p_.waited_s = 0.0;
    p_.target_s = o_.seconds;
  }

  /// Step 1: the table as the session's snapshot shows it.
  void wait_for_table() {
    pending_.clear();
    StillCaptureProblem kind = StillCaptureProblem::kTableNotReady;
    const std::string why = table_not_ready(kind);
    if (why.empty()) {
      enter(StillCapturePhase::kLeadIn);
      restart_lead_in("waiting for the table's polls to show it at rest");
      last_set_ns_ = monotonic_now_ns();
      return;
    }
    p_.message = "waiting: " + why;
    if (seconds_between(phase_start_ns_, monotonic_now_ns()) > o_.table_timeout_s) {
      throw StillCaptureError(kind, fmt::format("the table was not ready within {}: {}", secs(o_.table_timeout_s), why));
    }
  }

  /// Why the table is not homed, in position and idle, or "" when it is; `kind` says whether it
  /// could not be reached (kTableLink) or is not ready (kTableNotReady).
  std::string table_not_ready(StillCaptureProblem& kind) {
    kind = StillCaptureProblem::kTableLink;
    if (const ComponentView* c = component(snap_, "tilt table"); c != nullptr && c->state == ComponentState::kError) {
      return "the tilt table link failed: " + c->error + "; the session retries it every 2 s (check the table's "
             "cable, power and address)";
    }
    const TableView& t = snap_.table;
    if (!t.connected) {
      return "the tilt table is not connected" +
             (t.last_message.empty() ? std::string() : " (" + t.last_message + ")") + "; the link connects by itself";
    }
    if (!t.have_status) return "no status from the tilt table yet";
    kind = StillCaptureProblem::kTableNotReady;
    const TableStatus& st = t.status;
    if (st.estop) return "the table's emergency stop is latched: release it, then reset the table (redlab table reset)";
    if (st.fault != TableFault::kNone) {
      return fmt::format("the table faulted ({} on the {} axis): clear the cause, then reset the table (redlab table "
                         "reset)",
                         to_string(st.fault), to_string(st.fault_axis));
    }
    if (!st.homed) {
      if (st.homing || st.moving) return "the table is homing";
      if (!o_.home_table) return "the table is not homed: home it (redlab table home)";
      if (!home_requested_) {
        home_requested_ = true;
        (void)s_.submit(session_command(s_, "home"));
      }
      return "the table is not homed: homing it";
    }
    if (st.moving) return "the table is moving";
    if (!st.in_position) return "the table is not in position (a move was stopped): move it, or home it";
    return {};
  }

  void restart_lead_in(std::string why) {
    lead_sets_ = 0;
    lead_first_seq_ = 0;
    lead_first_us_ = 0;
    p_.message = std::move(why);
  }

  /// Steps 2 and 3: the sets whose truth is known, in order.
  void consume() {
    const std::int64_t now = monotonic_now_ns();
    if (seconds_between(last_set_ns_, now) > o_.stall_timeout_s) {
      throw StillCaptureError(StillCaptureProblem::kLinkFailed,
                              fmt::format("no sample set arrived for {}: the sensor board stopped sending (check its "
                                          "cable and power) and capture again",
                                          secs(seconds_between(last_set_ns_, now))));
    }
    if (p_.phase == StillCapturePhase::kCollecting && tap_->dropped() != dropped_at_start_) {
      throw StillCaptureError(
          StillCaptureProblem::kSamplesLost,
          fmt::format("{} sample sets were dropped by a full tap {} into the capture (this process fell behind by 8 "
                      "s): capture again on a less loaded machine",
                      tap_->dropped() - dropped_at_start_, secs(time_into())));
    }
    const std::int64_t newest_poll = s_.table()->track().newest_ns();
    while (!pending_.empty() && p_.phase != StillCapturePhase::kDone) {
      const daq::RawSample& x = pending_.front();
      if (x.host_time_ns > newest_poll) {
        // The poll after it has not arrived yet: it waits, unless the polls have stopped.
        if (seconds_between(x.host_time_ns, now) > o_.stall_timeout_s) {
          if (p_.phase == StillCapturePhase::kCollecting) {
            throw StillCaptureError(
                StillCaptureProblem::kTruthLost,
                fmt::format("the table's polls stopped {} into the capture (no poll for {}): its attitude at the "
                            "samples' time is unknown; check the table link and capture again",
                            secs(time_into()), secs(seconds_between(x.host_time_ns, now))));
          }
          restart_lead_in("waiting for the table's polls (none for " + secs(seconds_between(x.host_time_ns, now)) +
                          ")");
          pending_.pop_front();
          continue;
        }
        break;
      }
      const daq::RawSample set = x;
      pending_.pop_front();
      const TableTruth truth = s_.truth_at(set.host_time_ns);
      if (p_.phase == StillCapturePhase::kLeadIn) {
        lead_in(set, truth);
      } else {
        collect(set, truth);
      }
    }
    if (p_.phase == StillCapturePhase::kLeadIn &&
        seconds_between(phase_start_ns_, now) > o_.table_timeout_s) {
      throw StillCaptureError(StillCaptureProblem::kTableNotReady,
                              fmt::format("the table was not at rest by its polls within {} ({}): keep it still (no "
                                          "other Modbus master moving it) and capture again",
                                          secs(o_.table_timeout_s), p_.message));
    }
  }

  void lead_in(const daq::RawSample& set, const TableTruth& truth) {
    if (!truth.known || !truth.at_rest) {
      restart_lead_in(truth.known ? "the table is not at rest by its polls yet" : "the table's polls have a gap");
      return;
    }
    if (lead_sets_ == 0) {
      lead_first_seq_ = set.seq;
      lead_first_us_ = set.device_time_us;
    }
    ++lead_sets_;
    lead_angles_ = truth.angles;
    const double span_s = static_cast<double>(set.device_time_us - lead_first_us_) * 1e-6;
    if (!(rate_Hz_ > 0.0)) {
      if (span_s < std::max(o_.lead_in_s, kRateMeasureSpan_s) || lead_sets_ < kRateMeasureSets) {
        p_.message = "lead-in: measuring the sample rate on the board's clock";
        return;
      }
      // Sequence numbers, not set counts: a set lost in the lead-in does not bias the rate.
      rate_Hz_ = static_cast<double>(set.seq - lead_first_seq_) / span_s;
    } else if (static_cast<double>(lead_sets_) < o_.lead_in_s * rate_Hz_) {
      p_.message = fmt::format("lead-in: the table is at rest, {} of {}", secs(static_cast<double>(lead_sets_) / rate_Hz_),
                               secs(o_.lead_in_s));
      return;
    }
    start_collecting();
  }

  void start_collecting() {
    target_ = std::llround(o_.seconds * rate_Hz_);
    if (target_ < kMinStillSamples) {
      throw std::invalid_argument(fmt::format("{} at {} Hz is {} sample sets; a still capture needs at least {} "
                                              "(a longer capture)",
                                              secs(o_.seconds), number_text(rate_Hz_), target_, kMinStillSamples));
    }
    enter(StillCapturePhase::kCollecting);
    counts_.resize(channels_, target_);
    collected_ = 0;
    dropped_at_start_ = tap_->dropped();
    angle_sum_ = {};
    f_sum_.setZero();
    p_.target = target_;
    p_.message = fmt::format("collecting {} sets at {}", target_, angles_text(lead_angles_));
  }

  void collect(const daq::RawSample& set, const TableTruth& truth) {
    if (!truth.known) {
      throw StillCaptureError(StillCaptureProblem::kTruthLost,
                              fmt::format("the table's attitude at set {} ({} into the capture) is unknown (its link "
                                          "dropped): check the table link and capture again",
                                          set.seq, secs(time_into())));
    }
    if (!truth.at_rest || !near(truth.angles, lead_angles_)) {
      throw StillCaptureError(
          StillCaptureProblem::kTableMoved,
          fmt::format("the table moved during the capture: at set {} ({} into it) it was {} {}, the capture was at {}; "
                      "keep the table still (no moves, no other Modbus master) and capture again",
                      set.seq, secs(time_into()), truth.at_rest ? "at rest at" : "moving, at", angles_text(truth.angles),
                      angles_text(lead_angles_)));
    }
    if (collected_ > 0 && set.seq != last_seq_ + 1U) {
      throw StillCaptureError(StillCaptureProblem::kSamplesLost,
                              fmt::format("{} sample sets are missing {} into the capture (sequence {} → {}): the "
                                          "link lost them (see the link counters); capture again",
                                          set.seq - last_seq_ - 1U, secs(time_into()), last_seq_, set.seq));
    }
    if ((set.status & daq::status_bit::kSaturated) != 0) {
      throw StillCaptureError(StillCaptureProblem::kSaturated,
                              fmt::format("set {} ({} into the capture) is saturated (a channel at a rail): a still "
                                          "capture needs every channel within its range; level the table, or check "
                                          "the sensors' supply",
                                          set.seq, secs(time_into())));
    }
    if (set.channel_count != channels_) {
      throw StillCaptureError(StillCaptureProblem::kLinkFailed,
                              fmt::format("set {} has {} channels, the block '{}' has {}: the board does not match "
                                          "the block; check the rig file",
                                          set.seq, static_cast<int>(set.channel_count), s_.block().name(), channels_));
    }
    for (int i = 0; i < channels_; ++i) counts_(i, collected_) = set.counts[static_cast<std::size_t>(i)];
    if (collected_ == 0) {
      first_seq_ = set.seq;
      first_us_ = set.device_time_us;
      first_host_ns_ = set.host_time_ns;
    }
    last_seq_ = set.seq;
    last_us_ = set.device_time_us;
    last_host_ns_ = set.host_time_ns;
    angle_sum_.roll_rad += truth.angles.roll_rad;
    angle_sum_.pitch_rad += truth.angles.pitch_rad;
    f_sum_ += truth.f_inB;
    if (++collected_ == target_) p_.phase = StillCapturePhase::kDone;
  }

  [[nodiscard]] double time_into() const { return rate_Hz_ > 0.0 ? static_cast<double>(collected_) / rate_Hz_ : 0.0; }

  // ---- every turn
  void check_components() const {
    for (const char* name : {"simulated rig", "sensor board"}) {
      const ComponentView* c = component(snap_, name);
      if (c != nullptr && c->state == ComponentState::kError) {
        throw StillCaptureError(StillCaptureProblem::kLinkFailed,
                                fmt::format("the {} failed: {}; the capture cannot go on (restart it)", name, c->error));
      }
    }
  }

  void drain() {
    daq::RawSample x;
    bool any = false;
    while (tap_->pop(x)) {
      pending_.push_back(x);
      any = true;
    }
    if (any) last_set_ns_ = monotonic_now_ns();
  }

  StillCapture result() const {
    StillCapture r;
    r.counts = counts_;
    r.configured_rate_Hz = s_.config().rate_Hz;
    r.device_span_s = static_cast<double>(last_us_ - first_us_) * 1e-6;
    r.sample_rate_Hz = r.device_span_s > 0.0 ? static_cast<double>(collected_ - 1) / r.device_span_s : 0.0;
    const double n = static_cast<double>(collected_);
    r.table_angles = {angle_sum_.roll_rad / n, angle_sum_.pitch_rad / n};
    r.f_inB = f_sum_ / n;
    r.first_seq = first_seq_;
    r.last_seq = last_seq_;
    r.first_host_s = s_.to_session_s(first_host_ns_);
    r.last_host_s = s_.to_session_s(last_host_ns_);
    if (!(r.sample_rate_Hz > 0.0) || !std::isfinite(r.sample_rate_Hz)) {
      throw StillCaptureError(StillCaptureProblem::kLinkFailed,
                              fmt::format("the board's clock did not advance over the capture (device time {} µs "
                                          "from set {} to set {}): its timestamps are unusable",
                                          last_us_ - first_us_, first_seq_, last_seq_));
    }
    return r;
  }

  Session& s_;
  const StillCaptureOptions& o_;
  const StillCaptureCallback& cb_;
  const int channels_;
  double rate_Hz_;
  SampleTap* tap_{nullptr};
  SessionSnapshot snap_;
  StillCaptureProgress p_;
  std::deque<daq::RawSample> pending_;
  std::int64_t phase_start_ns_{0};
  std::int64_t last_set_ns_{0};
  bool home_requested_{false};

  // Lead-in.
  long long lead_sets_{0};
  std::uint32_t lead_first_seq_{0};
  std::uint64_t lead_first_us_{0};
  TableAngles lead_angles_{};

  // Collection.
  long long target_{0};
  long long collected_{0};
  Eigen::MatrixXd counts_;
  std::uint64_t dropped_at_start_{0};
  TableAngles angle_sum_{};
  Vec3 f_sum_{Vec3::Zero()};
  std::uint32_t first_seq_{0};
  std::uint32_t last_seq_{0};
  std::uint64_t first_us_{0};
  std::uint64_t last_us_{0};
  std::int64_t first_host_ns_{0};
  std::int64_t last_host_ns_{0};
};

}  // namespace

const char* to_string(StillCapturePhase phase) noexcept {
  switch (phase) {
    case StillCapturePhase::kWaitingForTable: return "waiting for the table";
    case StillCapturePhase::kLeadIn: return "lead-in";
    case StillCapturePhase::kCollecting: return "collecting";
    case StillCapturePhase::kDone: return "done";
  }
  return "unknown";
}

const char* to_string(StillCaptureProblem problem) noexcept {
  switch (problem) {
    case StillCaptureProblem::kAborted: return "aborted";
    case StillCaptureProblem::kTableLink: return "table link";
    case StillCaptureProblem::kTableNotReady: return "table not ready";
    case StillCaptureProblem::kTableMoved: return "table moved";
    case StillCaptureProblem::kTruthLost: return "truth lost";
    case StillCaptureProblem::kSamplesLost: return "samples lost";
    case StillCaptureProblem::kSaturated: return "saturated";
    case StillCaptureProblem::kLinkFailed: return "link failed";
    case StillCaptureProblem::kNoTap: return "no tap";
  }
  return "unknown";
}

StillCapture capture_still(Session& session, const StillCaptureOptions& options, const StillCaptureCallback& progress) {
  if (!(options.seconds > 0.0) || !std::isfinite(options.seconds)) {
    throw std::invalid_argument(fmt::format("the capture's length {} s must be a positive number of seconds",
                                            number_text(options.seconds)));
  }
  if (!(options.lead_in_s >= 0.0) || !(options.table_timeout_s > 0.0) || !(options.stall_timeout_s > 0.0)) {
    throw std::invalid_argument(fmt::format("still capture options: lead_in_s {} must be ≥ 0, table_timeout_s {} and "
                                            "stall_timeout_s {} > 0 (s)",
                                            number_text(options.lead_in_s), number_text(options.table_timeout_s),
                                            number_text(options.stall_timeout_s)));
  }
  if (options.period < std::chrono::milliseconds{1} || options.period > kMaxPeriod) {
    throw std::invalid_argument(fmt::format("still capture period {} ms must be 1 … {} ms (progress at least 5 times "
                                            "a second)",
                                            options.period.count(), kMaxPeriod.count()));
  }
  if (session.table() == nullptr || session.sensors() == nullptr) {
    throw std::invalid_argument("capture_still: the session is not started; start() it first");
  }
  const double rate = session.config().rate_Hz;
  if (rate > 0.0 && std::llround(options.seconds * rate) < kMinStillSamples) {
    throw std::invalid_argument(fmt::format("{} s at {} Hz is {} sample sets; a still capture needs at least {} "
                                            "(give at least {} s)",
                                            number_text(options.seconds), number_text(rate),
                                            std::llround(options.seconds * rate), kMinStillSamples,
                                            number_text(static_cast<double>(kMinStillSamples) / rate)));
  }
  Capturer c(session, options, progress);
  return c.run();
}

}  // namespace redlab::rig
