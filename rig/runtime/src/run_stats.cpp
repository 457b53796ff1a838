#include "redlab/rig/run_stats.hpp"

#include <cmath>

namespace redlab::rig {

namespace est = redlab::estimators;

const char* to_string(FdiEvent::Kind kind) noexcept {
  switch (kind) {
    case FdiEvent::Kind::kConfirmed: return "confirmed";
    case FdiEvent::Kind::kIsolated: return "isolated";
    case FdiEvent::Kind::kBlind: return "blind";
  }
  return "unknown";
}

double ErrorStats::rms() const noexcept { return n == 0 ? 0.0 : std::sqrt(sum_sq / static_cast<double>(n)); }

RunStats::RunStats(const TableTrack* track) : track_(track), pending_(kPendingCapacity) {}

void RunStats::push_event(const FdiEvent& e) noexcept {
  if (!events_.try_push(e)) ++stats_.events_dropped;
}

void RunStats::resolve(bool all) noexcept {
  const std::int64_t newest = track_ != nullptr ? track_->newest_ns() : INT64_MIN;
  while (pending_size_ > 0) {
    const Pending& p = pending_[pending_head_];
    if (p.time_ns > newest && !all && pending_size_ < kPendingCapacity) break;
    const TableTruth truth = track_ != nullptr ? track_->truth_at(p.time_ns) : TableTruth{};
    if (p.isolations > resolved_isolations_) {
      resolved_isolations_ = p.isolations;
      stats_.error_since_isolation = {};
    }
    if (truth.known && truth.at_rest) {
      ++stats_.samples_with_truth;
      for (std::size_t k = 0; k < p.f_inB.size(); ++k) {
        if (!p.valid[k]) continue;
        const double err = (p.f_inB[k] - truth.f_inB).norm();
        stats_.error_all[k].add(err);
        stats_.error_since_isolation[k].add(err);
      }
    } else if (!truth.known) {
      ++stats_.samples_without_truth;
    }
    pending_head_ = (pending_head_ + 1) % kPendingCapacity;
    --pending_size_;
  }
}

void RunStats::record(const PipelineSnapshot& s) noexcept {
  const est::FdiResult& r = s.bank.fdi;
  ++stats_.samples;

  if (r.state != est::FdiState::kBlind && r.input_ok) {
    if (r.state == est::FdiState::kMonitoring) {
      stats_.statistic_sum += r.statistic;
      ++stats_.statistic_n;
    }
    stats_.statistic_max = r.statistic > stats_.statistic_max ? r.statistic : stats_.statistic_max;
    if (r.instant_alarm) ++stats_.instant_alarms;
    stats_.last_threshold = r.threshold;
  }
  stats_.last_dof = r.mask.count() - 3;

  FdiEvent e;
  e.time_ns = s.raw.host_time_ns;
  e.statistic = r.statistic;
  e.threshold = r.threshold;
  e.glr_best = r.glr_best;
  e.glr_second = r.glr_second;
  e.mask = r.mask;
  e.sensor = r.candidate_sensor;
  e.samples_in_alarm = r.samples_in_alarm;
  const bool open_before = previous_ == est::FdiState::kAlarm || previous_ == est::FdiState::kConfirmed;
  if (r.isolated_sensor >= 0) {
    e.kind = FdiEvent::Kind::kIsolated;
    e.sensor = r.isolated_sensor;
    push_event(e);
    ++stats_.isolations;
  } else if (r.state != previous_ || first_) {
    // Alarms and clears are counted, not listed: without a fault the instantaneous test alone
    // raises p_fa alarms per sample (2 a second at 2 kHz), which would crowd out the events.
    if (r.state == est::FdiState::kAlarm && !open_before) {
      ++stats_.alarms;
    } else if (r.state == est::FdiState::kConfirmed) {
      e.kind = FdiEvent::Kind::kConfirmed;
      push_event(e);
    } else if (r.state == est::FdiState::kMonitoring && open_before) {
      ++stats_.alarms_cleared;
    } else if (r.state == est::FdiState::kBlind) {
      e.kind = FdiEvent::Kind::kBlind;
      push_event(e);
    }
  }
  previous_ = r.state;
  first_ = false;

  // Queue this sample's estimates for its truth; take the errors of those whose truth is known.
  if (pending_size_ == kPendingCapacity) resolve(false);
  Pending& p = pending_[(pending_head_ + pending_size_) % kPendingCapacity];
  p.time_ns = s.raw.host_time_ns;
  // The isolating sample itself still counts before the isolation, as every earlier one.
  p.isolations = stats_.isolations - (r.isolated_sensor >= 0 ? 1 : 0);
  for (std::size_t k = 0; k < s.bank.estimators.size(); ++k) {
    const est::BankEstimate& b = s.bank.estimators[k];
    p.valid[k] = b.status == est::Status::kOk && b.estimate.valid;
    p.f_inB[k] = b.estimate.f_inB;
  }
  ++pending_size_;
  resolve(false);
  // Consumers look ten times a second; a copy every kPublishEvery sets keeps them within a few
  // milliseconds and costs the processing thread a fraction of what a copy per set would.
  if (stats_.samples % kPublishEvery == 0) view_.publish(stats_);
}

void RunStats::finish() noexcept {
  resolve(true);
  view_.publish(stats_);
}

}  // namespace redlab::rig
