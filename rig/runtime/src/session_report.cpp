#include "redlab/rig/session_report.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <utility>

#include "redlab/estimators/running_moments.hpp"

namespace redlab::rig {

namespace {

using estimators::RunningMoments;
constexpr std::size_t kReportEstimators = estimators::kBankEstimatorCount;
constexpr double kReportNaN = std::numeric_limits<double>::quiet_NaN();

/// Session seconds of a host time (ns).
double report_seconds(std::int64_t time_ns, std::int64_t zero_ns) {
  return static_cast<double>(time_ns - zero_ns) * 1e-9;
}

/// One bin of the downsampled series, summed on the processing thread.
struct ReportBin {
  std::uint32_t sets{0};
  std::array<Vec3, kReportEstimators> f_sum{};
  std::array<std::uint32_t, kReportEstimators> f_n{};
  Vec3 truth_sum{Vec3::Zero()};
  std::uint32_t truth_n{0};
  std::array<double, kReportEstimators> err_sq{};
  std::array<std::uint32_t, kReportEstimators> err_n{};
  double parity_max{-std::numeric_limits<double>::infinity()};
  double parity_sum{0.0};
  std::uint32_t parity_n{0};
  double threshold_max{-std::numeric_limits<double>::infinity()};
};

/// A position's time span (CLOCK_MONOTONIC ns), from its first poll to its last.
struct ReportSpan {
  std::int64_t start_ns{0};
  std::int64_t end_ns{0};
};

/// Everything reduced on the processing thread: sized once, before the replay starts.
class ReportReducer {
 public:
  ReportReducer(const std::vector<TablePoll>& polls, const std::vector<ReportPosition>& positions,
                const Mat3& R_BtoT, const estimators::TableOffsets& offsets, std::int64_t zero_ns,
                const SetSpan& span)
      : polls_(polls), track_(R_BtoT, offsets) {
    spans_.reserve(positions.size());
    for (const ReportPosition& p : positions) {
      spans_.push_back({zero_ns + static_cast<std::int64_t>(std::llround(p.start_s * 1e9)),
                        zero_ns + static_cast<std::int64_t>(std::llround(p.end_s * 1e9))});
    }
    batches_.assign(positions.size() * kReportBatches * kReportEstimators * 3, RunningMoments{});
    valid_.assign(positions.size() * kReportEstimators, 0);
    invalid_.assign(positions.size() * kReportEstimators, 0);
    norm_sq_.assign(positions.size() * kReportEstimators, 0.0);
    sets_.assign(positions.size(), 0);
    fdi_.assign(positions.size(), ReportFdiStats{});
    first_ns_ = span.empty ? 0 : span.first_host_ns;
    const std::int64_t length_ns = span.empty ? 0 : span.last_host_ns - span.first_host_ns;
    // Bins of whole nanoseconds, at least 1 ns, so that the last set falls in the last bin.
    bin_ns_ = std::max<std::int64_t>(1, length_ns / static_cast<std::int64_t>(kReportPlotBins) + 1);
    bins_.assign(kReportPlotBins, ReportBin{});
  }

  /// Processing thread, once per processed set: no allocation, no lock, no throw.
  void add(const PipelineSnapshot& s) noexcept {
    const std::int64_t t = s.raw.host_time_ns;
    // The polls up to this set and the one after it: what its truth needs, as the live track
    // had them once it was polled after the set.
    while (next_poll_ < polls_.size() && (next_poll_ == 0 || polls_[next_poll_ - 1].time_ns <= t)) {
      track_.push(polls_[next_poll_++]);
    }
    const TableTruth truth = track_.truth_at(t);
    const std::int64_t offset_ns = std::max<std::int64_t>(0, t - first_ns_);
    ReportBin& bin = bins_[std::min<std::size_t>(static_cast<std::size_t>(offset_ns / bin_ns_), bins_.size() - 1)];
    ++bin.sets;
    const estimators::FdiResult& r = s.bank.fdi;
    if (r.state != estimators::FdiState::kBlind && r.input_ok) {
      bin.parity_max = std::max(bin.parity_max, r.statistic);
      bin.parity_sum += r.statistic;
      ++bin.parity_n;
      bin.threshold_max = std::max(bin.threshold_max, r.threshold);
    }
    if (truth.known) {
      bin.truth_sum += truth.f_inB;
      ++bin.truth_n;
    }
    // The position this set is at, if the table was at rest.
    while (cursor_ < spans_.size() && spans_[cursor_].end_ns < t) ++cursor_;
    const bool at_rest = truth.known && truth.at_rest;
    const bool placed = at_rest && cursor_ < spans_.size() && spans_[cursor_].start_ns <= t;
    if (at_rest) {
      ++at_rest_;
    } else if (truth.known) {
      ++moving_;
    } else {
      ++without_;
    }
    if (at_rest && !placed) ++unplaced_;
    // The detector, as the study counts it (estimators/src/study.cpp): an alarm is raised when the
    // state leaves monitoring for alarm, confirmed or isolated.
    {
      ReportFdiStats& f = placed ? fdi_[cursor_] : fdi_outside_;
      if (placed && sets_[cursor_] == 0) f.working_at_start = r.mask;
      if (r.state != estimators::FdiState::kBlind && r.input_ok) {
        ++f.samples;
        if (r.instant_alarm) ++f.instant_alarms;
        f.threshold_max = std::max(f.threshold_max, r.threshold);
      }
      const bool raised = fdi_previous_ == estimators::FdiState::kMonitoring &&
                          (r.state == estimators::FdiState::kAlarm || r.state == estimators::FdiState::kConfirmed ||
                           r.state == estimators::FdiState::kIsolated);
      if (raised) ++f.alarms;
      if (r.isolated_sensor >= 0) ++f.isolations;
      fdi_previous_ = r.state;
    }
    int batch = 0;
    if (placed) {
      ++sets_[cursor_];
      const ReportSpan& sp = spans_[cursor_];
      const double length = static_cast<double>(sp.end_ns - sp.start_ns);
      const double where = length > 0.0 ? static_cast<double>(t - sp.start_ns) / length : 0.0;
      batch = std::clamp(static_cast<int>(where * kReportBatches), 0, kReportBatches - 1);
    }
    for (std::size_t k = 0; k < kReportEstimators; ++k) {
      const estimators::BankEstimate& b = s.bank.estimators[k];
      const bool valid = b.status == estimators::Status::kOk && b.estimate.valid;
      if (valid) {
        bin.f_sum[k] += b.estimate.f_inB;
        ++bin.f_n[k];
      }
      if (!placed && !at_rest) continue;
      if (!valid) {
        if (placed) ++invalid_[cursor_ * kReportEstimators + k];
        continue;
      }
      const Vec3 e = b.estimate.f_inB - truth.f_inB;
      bin.err_sq[k] += e.squaredNorm();
      ++bin.err_n[k];
      if (!placed) continue;
      ++valid_[cursor_ * kReportEstimators + k];
      norm_sq_[cursor_ * kReportEstimators + k] += e.squaredNorm();
      for (std::size_t a = 0; a < 3; ++a) {
        estimators::welford_add(batches_[index(cursor_, static_cast<std::size_t>(batch), k, a)],
                                e(static_cast<Eigen::Index>(a)));
      }
    }
  }

  /// After the replay: the statistics into `positions`, the series into `trace`.
  void finish(std::vector<ReportPosition>& positions, ReportTrace& trace, std::int64_t zero_ns,
              SessionReport& report) const {
    for (std::size_t p = 0; p < positions.size(); ++p) {
      ReportPosition& pos = positions[p];
      pos.sets = sets_[p];
      pos.fdi = fdi_[p];
      for (std::size_t k = 0; k < kReportEstimators; ++k) {
        ReportEstimatorStats& st = pos.estimators[k];
        st.name = kBankEstimatorNames[k];
        st.sets = valid_[p * kReportEstimators + k];
        st.invalid_sets = invalid_[p * kReportEstimators + k];
        st.rms_mps2 = st.sets > 0 ? std::sqrt(norm_sq_[p * kReportEstimators + k] / static_cast<double>(st.sets))
                                  : kReportNaN;
        for (std::size_t a = 0; a < 3; ++a) {
          // As the study reduces its runs (estimators/src/study.cpp, reduce_estimator): the
          // batches combined for the figures, their means and variances for the SEs.
          RunningMoments total;
          RunningMoments batch_means;
          RunningMoments batch_variances;
          for (std::size_t b = 0; b < static_cast<std::size_t>(kReportBatches); ++b) {
            const RunningMoments& m = batches_[index(p, b, k, a)];
            estimators::welford_combine(total, m);
            if (m.n > 1) {
              estimators::welford_add(batch_means, m.mean);
              estimators::welford_add(batch_variances, estimators::sample_variance(m));
            }
          }
          ReportAxisStats& as = st.axis[a];
          as.bias_mps2 = total.n > 0 ? total.mean : kReportNaN;
          as.variance_m2ps4 = estimators::sample_variance(total);
          as.bias_se_mps2 = estimators::standard_error(batch_means);
          as.variance_se_m2ps4 = estimators::standard_error(batch_variances);
          st.batches = static_cast<int>(batch_means.n);
        }
        for (std::size_t b = 0; b < static_cast<std::size_t>(kReportBatches); ++b) {
          double sum = 0.0;
          for (std::size_t a = 0; a < 3; ++a) {
            const RunningMoments& m = batches_[index(p, b, k, a)];
            sum += m.n > 1 ? estimators::sample_variance(m) : kReportNaN;
          }
          st.batch_variance_m2ps4[b] = sum / 3.0;
        }
      }
    }
    report.sets_at_rest = at_rest_;
    report.sets_moving = moving_;
    report.sets_without_truth = without_;
    report.fdi_outside_positions = fdi_outside_;
    trace = ReportTrace{};
    trace.bin_s = static_cast<double>(bin_ns_) * 1e-9;
    for (std::size_t i = 0; i < bins_.size(); ++i) {
      const ReportBin& b = bins_[i];
      if (b.sets == 0) continue;
      const std::int64_t middle_ns = first_ns_ + static_cast<std::int64_t>(i) * bin_ns_ + bin_ns_ / 2;
      trace.t_s.push_back(report_seconds(middle_ns, zero_ns));
      trace.sets.push_back(b.sets);
      for (std::size_t k = 0; k < kReportEstimators; ++k) {
        trace.estimate_inB[k].push_back(b.f_n[k] > 0 ? Vec3(b.f_sum[k] / static_cast<double>(b.f_n[k]))
                                                     : Vec3::Constant(kReportNaN));
        trace.error_rms_mps2[k].push_back(b.err_n[k] > 0 ? std::sqrt(b.err_sq[k] / static_cast<double>(b.err_n[k]))
                                                         : kReportNaN);
      }
      trace.truth_inB.push_back(b.truth_n > 0 ? Vec3(b.truth_sum / static_cast<double>(b.truth_n))
                                              : Vec3::Constant(kReportNaN));
      trace.parity_max.push_back(b.parity_n > 0 ? b.parity_max : kReportNaN);
      trace.parity_mean.push_back(b.parity_n > 0 ? b.parity_sum / static_cast<double>(b.parity_n) : kReportNaN);
      trace.threshold.push_back(b.parity_n > 0 ? b.threshold_max : kReportNaN);
    }
  }

  /// Sets at rest that fell in no position (0 unless the positions and the truth disagree).
  [[nodiscard]] std::uint64_t unplaced() const noexcept { return unplaced_; }

 private:
  [[nodiscard]] static std::size_t index(std::size_t position, std::size_t batch, std::size_t estimator,
                                         std::size_t axis) noexcept {
    return ((position * kReportBatches + batch) * kReportEstimators + estimator) * 3 + axis;
  }

  const std::vector<TablePoll>& polls_;
  std::size_t next_poll_{0};
  TableTrack track_;
  std::vector<ReportSpan> spans_;
  std::size_t cursor_{0};
  std::vector<RunningMoments> batches_;
  std::vector<std::uint64_t> valid_;
  std::vector<std::uint64_t> invalid_;
  std::vector<double> norm_sq_;
  std::vector<std::uint64_t> sets_;
  std::vector<ReportFdiStats> fdi_;
  ReportFdiStats fdi_outside_{};
  estimators::FdiState fdi_previous_{estimators::FdiState::kBlind};
  std::int64_t first_ns_{0};
  std::int64_t bin_ns_{1};
  std::vector<ReportBin> bins_;
  std::uint64_t at_rest_{0};
  std::uint64_t moving_{0};
  std::uint64_t without_{0};
  std::uint64_t unplaced_{0};
};

/// The loss counters of a link that say sets or bytes were lost.
bool report_link_lost(const LinkStats& d, std::uint64_t recorder_dropped) {
  return d.crc_errors + d.malformed + d.oversize + d.sequence_gaps + d.sets_missed + d.queue_overflows +
             d.can_socket_drops + d.incomplete_sets + d.disconnects + d.sets_rejected + d.sets_discarded +
             recorder_dropped >
         0;
}

/// b − a, counter by counter (a counter that went backwards, a restarted link, counts as 0).
LinkStats report_link_delta(const LinkStats& a, const LinkStats& b) {
  LinkStats d;
  for (const LinkCounterField& f : kLinkCounterFields) {
    d.*f.member = b.*f.member >= a.*f.member ? b.*f.member - a.*f.member : 0;
  }
  return d;
}

}  // namespace

std::vector<ReportPosition> table_positions(const std::vector<TablePoll>& polls, const Mat3& R_BtoT,
                                            const estimators::TableOffsets& offsets, std::int64_t zero_ns) {
  std::vector<ReportPosition> out;
  TableTrack track(R_BtoT, offsets);
  bool open = false;
  ReportPosition current;
  std::int64_t start_ns = 0;
  std::int64_t end_ns = 0;
  const auto close = [&] {
    if (!open) return;
    // The truth at the middle of the span, from a track holding its polls.
    TableTrack middle(R_BtoT, offsets);
    const std::int64_t mid_ns = start_ns + (end_ns - start_ns) / 2;
    std::size_t i = 0;
    while (i < polls.size() && (i == 0 || polls[i - 1].time_ns <= mid_ns)) middle.push(polls[i++]);
    const TableTruth t = middle.truth_at(mid_ns);
    current.actual = t.angles;
    current.f_true_inB = t.f_inB;
    current.number = static_cast<int>(out.size()) + 1;
    current.start_s = report_seconds(start_ns, zero_ns);
    current.end_s = report_seconds(end_ns, zero_ns);
    out.push_back(current);
    current = ReportPosition{};
    open = false;
  };
  for (std::size_t i = 0; i < polls.size(); ++i) {
    track.push(polls[i]);
    if (i == 0) continue;
    const std::int64_t a = polls[i - 1].time_ns;
    const std::int64_t b = polls[i].time_ns;
    if (b <= a) continue;  // two polls at one instant: no interval between them
    const TableTruth t = track.truth_at(a + (b - a) / 2);
    if (t.known && t.at_rest) {
      if (!open) {
        open = true;
        start_ns = a;
      }
      end_ns = b;
    } else {
      close();
    }
  }
  close();
  return out;
}

SessionReport make_session_report(const std::filesystem::path& file, const std::function<bool()>& keep_going) {
  return make_session_report(file, ReplayOptions{}, keep_going);
}

SessionReport make_session_report(const std::filesystem::path& file, const ReplayOptions& options,
                                  const std::function<bool()>& keep_going) {
  ReplayOptions fast = options;
  fast.pacing = ReplayPacing{1.0, true};
  const SessionReplay replay(file, fast);
  SessionReport report;
  report.file = file;
  report.metadata = replay.metadata();
  report.counts = replay.counts();
  report.span = replay.span();
  report.closed = replay.closed();
  report.duration_s = replay.duration_s();
  report.caveats = replay.caveats();
  report.notes = replay.notes();
  report.changes = replay.changes();
  report.recorded_fdi_events = replay.recorded_fdi_events();
  {
    const SessionFileReader reader(file);
    report.calibrations = reader.calibrations();
    for (const RecordedEvent& e : reader.events()) {
      if (e.kind == RecordedEventKind::kComponent || e.kind == RecordedEventKind::kTable ||
          e.kind == RecordedEventKind::kRecorder) {
        report.link_events.push_back(e);
      }
    }
    report.link_stats = reader.link_stats();
  }
  for (std::size_t i = 0; i < report.link_stats.size(); ++i) {
    const RecordedLinkStats& now = report.link_stats[i];
    const RecordedLinkStats before = i > 0 ? report.link_stats[i - 1] : RecordedLinkStats{};
    const LinkStats d = report_link_delta(before.link, now.link);
    const std::uint64_t dropped = now.tap_dropped >= before.tap_dropped ? now.tap_dropped - before.tap_dropped : 0;
    if (report_link_lost(d, dropped)) {
      report.link_losses.push_back({i > 0 ? before.t_s : 0.0, now.t_s, d, dropped});
    }
  }
  if (!report.link_stats.empty()) report.link_final = report.link_stats.back();

  const std::int64_t zero_ns = report.metadata.session_clock_zero_ns;
  // The what-if's pipeline (the recorded one when there is none), at the pacing above.
  SessionConfig config = replay.session_config();
  for (int s = 0; s < config.pipeline.block.sensor_count(); ++s) {
    report.sensor_names.push_back(config.pipeline.block.sensor(s).name);
  }
  for (int c = 0; c < config.pipeline.block.channel_count(); ++c) {
    report.axes_inB.push_back(config.pipeline.block.axis_inB(c));
  }
  report.noise_R_m2ps4 = config.pipeline.noise.R();
  report.fdi_options = config.pipeline.bank.fdi;
  report.sample_period_s = config.pipeline.nominal_sample_period_s;
  const std::vector<TablePoll>& polls = replay.truth_polls();
  report.positions = table_positions(polls, config.table.R_BtoT, config.table.offsets, zero_ns);
  // The commanded attitude: the target of the recorded table state nearest each position's middle.
  const std::vector<RecordedTableState>& states = replay.table_states();
  for (ReportPosition& p : report.positions) {
    const double mid_s = 0.5 * (p.start_s + p.end_s);
    const RecordedTableState* best = nullptr;
    for (const RecordedTableState& st : states) {
      if (!st.connected || !st.have_status) continue;
      if (best == nullptr || std::abs(st.t_s - mid_s) < std::abs(best->t_s - mid_s)) best = &st;
    }
    if (best != nullptr && std::abs(best->t_s - mid_s) <= 0.5 * (p.end_s - p.start_s) + 0.1) {
      p.commanded = best->status.target;
    }
  }

  const auto reducer = std::make_shared<ReportReducer>(polls, report.positions, config.table.R_BtoT,
                                                       config.table.offsets, zero_ns, report.span);
  config.on_processed = [reducer](const PipelineSnapshot& s) { reducer->add(s); };
  {
    Session session(std::move(config));
    report.run = run_replay(session, keep_going);
  }
  reducer->finish(report.positions, report.trace, zero_ns, report);
  if (reducer->unplaced() > 0) {
    report.caveats.push_back(std::to_string(reducer->unplaced()) +
                             " sets had the table at rest outside every position found in the polls; "
                             "they are in no position's statistics");
  }
  return report;
}

}  // namespace redlab::rig
