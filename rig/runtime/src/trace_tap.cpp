#include "redlab/rig/trace_tap.hpp"

namespace redlab::rig {

namespace est = redlab::estimators;

template class Tap<TracePoint, 8'192>;
template class Taps<TraceTap>;

TracePoint make_trace_point(const PipelineSnapshot& s, std::uint64_t number, double t_s,
                            const TableTruth& truth) noexcept {
  TracePoint p;
  p.number = number;
  p.seq = s.raw.seq;
  p.host_time_ns = s.raw.host_time_ns;
  p.t_s = t_s;
  for (std::size_t e = 0; e < p.f_inB.size(); ++e) {
    const est::BankEstimate& b = s.bank.estimators[e];
    if (b.status != est::Status::kOk || !b.estimate.valid) continue;
    p.valid_bits = static_cast<std::uint8_t>(p.valid_bits | (1U << e));
    for (int k = 0; k < 3; ++k) p.f_inB[e][static_cast<std::size_t>(k)] = b.estimate.f_inB(k);
  }
  p.truth_known = truth.known;
  p.truth_at_rest = truth.at_rest;
  if (truth.known) {
    for (int k = 0; k < 3; ++k) p.truth_f_inB[static_cast<std::size_t>(k)] = truth.f_inB(k);
  }
  const est::FdiResult& r = s.bank.fdi;
  p.statistic = r.statistic;
  p.threshold = r.threshold;
  p.instant_alarm = r.instant_alarm;
  p.in_alarm = r.state == est::FdiState::kAlarm || r.state == est::FdiState::kConfirmed;
  p.isolated_sensor = r.isolated_sensor;
  p.y_mps2 = s.y_mps2;
  p.channel_count = s.channel_count;
  p.mask = s.mask;
  return p;
}

}  // namespace redlab::rig
