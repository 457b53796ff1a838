// The live pipeline's reader under load (issue 8 §5): how far behind the board it reads
// (ReaderLagMeter, ReaderTiming), what a loss is put down to (loss_cause_text), and which
// scheduling it got (Config::realtime_reader, reader_scheduling_text). The meter is checked on
// synthetic clocks; the pipeline on a source whose read() really stalls the reader thread, so
// that the backlog it then hands over is stamped late by the real clock. No test bounds a time
// from above: a stall of 60 ms is at least 60 ms (sleep_for never returns early), and the
// on-time sets carry host = device exactly, so their lag is exactly 0 whatever the load.
#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>

#include <algorithm>
#include <cerrno>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;

constexpr std::int64_t kReaderTimingPeriod_ns = 500'000;  // 2 kHz

bool reader_timing_wait_for(const std::function<bool()>& condition) {
  const auto deadline = std::chrono::steady_clock::now() + 30s;  // generous: a loaded 2-core CI machine
  while (!condition()) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(1ms);
  }
  return true;
}

// ---------------------------------------------------------------------------------------------
// ReaderLagMeter on synthetic clocks

TEST(ReaderLagMeter, ABoardClockDriftingAHundredPpmReadsAsOnTimeForAnHour) {
  // Sets every 0.5 ms, read the instant they are sent, by a host whose clock runs 100 ppm faster
  // than the board's: host − device grows by 50 ns per set. Against the smallest difference of
  // the current and the previous 1 s window the lag can reach 2 s · 100 ppm = 200 µs, never more.
  ReaderLagMeter meter;
  std::int64_t worst_ns = 0;
  const std::int64_t host0_ns = 5'000'000'000;
  for (std::int64_t k = 0; k < 7'200'000; ++k) {  // one hour at 2 kHz
    const std::uint64_t device_us = 1'000'000 + static_cast<std::uint64_t>(k) * 500U;
    const std::int64_t host_ns = host0_ns + k * kReaderTimingPeriod_ns + k * 50;
    worst_ns = std::max(worst_ns, meter.add(host_ns, device_us));
  }
  EXPECT_LE(worst_ns, 200'000 + 50);  // + one set's drift at the window's edge
  EXPECT_GT(worst_ns, 0);             // the drift is there: the baseline does follow it
}

TEST(ReaderLagMeter, ABacklogReadLateShowsHowLateItsOldestSetIsAndThenOnTimeAgain) {
  ReaderLagMeter meter;
  std::int64_t host_ns = 2'000'000'000;
  std::uint64_t device_us = 77;
  for (int k = 0; k < 400; ++k) {  // on time
    EXPECT_EQ(meter.add(host_ns, device_us), 0);
    host_ns += kReaderTimingPeriod_ns;
    device_us += 500;
  }
  // The reader sleeps 40 ms: 80 sets pile up and are read at one instant, the oldest 40 ms late.
  const std::int64_t read_at_ns = host_ns + 40'000'000 - kReaderTimingPeriod_ns;
  for (int k = 0; k < 80; ++k) {
    EXPECT_EQ(meter.add(read_at_ns, device_us), 40'000'000 - kReaderTimingPeriod_ns * (k + 1)) << k;
    device_us += 500;
  }
  host_ns += 80 * kReaderTimingPeriod_ns;
  EXPECT_EQ(meter.add(host_ns, device_us), 0);
}

TEST(ReaderLagMeter, ABoardThatRestartsItsClockStartsTheMeterOverInsteadOfLookingLate) {
  ReaderLagMeter meter;
  (void)meter.add(1'000'000'000, 5'000'000);
  (void)meter.add(1'000'500'000, 5'000'500);
  // The board resets: its clock starts from 0 again, 5 s "earlier" than before.
  EXPECT_EQ(meter.add(1'001'000'000, 0), 0);
  EXPECT_EQ(meter.add(1'001'500'000, 500), 0);
  // A clock near the top of its range wraps over 2⁶⁴ ns in the offset: still exact.
  ReaderLagMeter high;
  const std::uint64_t top_us = 18'446'744'073'709'551ULL;  // ·1000 is 616 ns short of 2⁶⁴
  (void)high.add(3'000'000'000, top_us);
  EXPECT_EQ(high.add(3'000'000'000 + 10'000'000, top_us + 500), 10'000'000 - kReaderTimingPeriod_ns);
}

// ---------------------------------------------------------------------------------------------
// What a loss is put down to

TEST(LossCauseText, NamesThePcTheLinkOrTheSenderFromTheCountersAndTheLag) {
  LinkStats none;
  none.frames = 100;
  ReaderTiming late;
  late.lag_at_loss_us = 39'600;  // rounds to 40 ms
  EXPECT_EQ(loss_cause_text(none, late, true), "");

  LinkStats gap = none;
  gap.sequence_gaps = 1;
  gap.sets_missed = 80;
  EXPECT_EQ(loss_cause_text(gap, late, true), "this PC is overloaded (the reader fell 40 ms behind)");
  ReaderTiming on_time;
  on_time.lag_at_loss_us = kReaderLateLag_us - 1;
  on_time.lag_max_us = 90'000;  // late at some other time, not near the loss
  EXPECT_EQ(loss_cause_text(gap, on_time, false), "the board skipped them while the reader was on time: check the board");
  EXPECT_EQ(loss_cause_text(gap, on_time, true),
            "the simulated rig skipped them while the reader was on time (the rig runs on this PC: is it busy?)");

  LinkStats overflow = none;
  overflow.queue_overflows = 12;
  EXPECT_EQ(loss_cause_text(overflow, on_time, true),
            "this PC is overloaded (processing fell behind: 12 sets did not fit the queue)");
  overflow.sets_missed = 3;
  EXPECT_EQ(loss_cause_text(overflow, late, true),
            "this PC is overloaded (the reader fell 40 ms behind; processing fell behind: 12 sets did not fit the queue)");

  LinkStats damaged = gap;
  damaged.crc_errors = 2;
  damaged.malformed = 1;
  EXPECT_EQ(loss_cause_text(damaged, on_time, false),
            "the link damaged frames (crc errors 2, malformed 1, oversize 0): check the cable, its connectors and the "
            "baud rate");
  damaged.disconnects = 1;
  damaged.sets_rejected = 4;
  EXPECT_EQ(loss_cause_text(damaged, late, false),
            "this PC is overloaded (the reader fell 40 ms behind); the link damaged frames (crc errors 2, malformed 1, "
            "oversize 0): check the cable, its connectors and the baud rate; the board was disconnected 1 time; 4 "
            "sets had another channel count than the block's");
}

TEST(ReaderSchedulingText, SaysWhatTheThreadHasAndWhyNotRealTime) {
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kRealtime, SCHED_FIFO, 10, 0}), "real-time (SCHED_FIFO 10)");
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kNotPermitted, SCHED_OTHER, 0, EPERM}),
            "normal priority (no RLIMIT_RTPRIO; see app/docs/run.md)");
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kTurnedOff, SCHED_OTHER, 0, 0}),
            "normal priority (real-time turned off)");
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kNoDeadline, SCHED_OTHER, 0, 0}),
            "normal priority (a recording has no deadline)");
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kRefused, SCHED_OTHER, 0, EINVAL}),
            "normal priority (SCHED_FIFO refused: Invalid argument; see app/docs/run.md)");
  // What the thread has wins over what was asked for: an inherited FIFO is reported as such.
  EXPECT_EQ(reader_scheduling_text({ReaderPriority::kTurnedOff, SCHED_FIFO, 3, 0}), "real-time (SCHED_FIFO 3)");
}

// ---------------------------------------------------------------------------------------------
// The pipeline's reader

/// A board streaming at 2 kHz by the real clock, read by the pipeline's reader: each read()
/// waits one period and hands over one set stamped host = device (on time, lag exactly 0).
/// Once `stall` is set, one read() sleeps kStall inside the reader thread, as a reader the
/// scheduler left off the CPU, then hands over the backlog the board sent meanwhile, stamped
/// when it is read; of it only the first kKept sets survived (the kernel buffer overflowed), so
/// the next set shows a sequence gap of kSkipped. With `late` false the same gap comes without
/// the stall and without a backlog.
class StallingSource final : public SampleSource {
 public:
  static constexpr auto kStall = 60ms;
  static constexpr int kKept = 40;
  static constexpr std::uint32_t kSkipped = 80;

  explicit StallingSource(const estimators::Block& block, bool late) : late_(late) {
    const std::vector<SensorModel> models(static_cast<std::size_t>(block.sensor_count()), SensorModel::kAdxl203);
    SensorBoardModel board(block, models);
    (void)board.sample(Vec3(0.0, 0.0, 9.80665), 25.0, 0.0005, set_);
  }

  std::atomic<bool> stall{false};
  std::atomic<bool> stalled{false};  ///< the stall and the gap are behind
  /// The reader thread's scheduling, as pthread_getschedparam reports it inside read().
  std::atomic<int> seen_policy{-1};
  std::atomic<int> seen_priority{-1};

  daq::Error open() override {
    state_ = daq::TransportState::kOpen;
    return {};
  }
  daq::Error start() override {
    state_ = daq::TransportState::kRunning;
    return {};
  }
  void stop() noexcept override {
    if (state_ == daq::TransportState::kRunning) state_ = daq::TransportState::kOpen;
  }
  void close() noexcept override { state_ = daq::TransportState::kClosed; }

  SourceStatus read(std::chrono::milliseconds, daq::SampleSink sink, std::size_t* delivered) noexcept override {
    if (seen_policy.load() < 0) {
      int policy = -1;
      sched_param p{};
      if (::pthread_getschedparam(::pthread_self(), &policy, &p) == 0) {
        seen_priority.store(p.sched_priority);
        seen_policy.store(policy);
      }
    }
    std::size_t n = 0;
    if (stall.load() && !stalled.load()) {
      if (late_) {
        const std::uint64_t from_us = device_now_us();
        std::this_thread::sleep_for(kStall);
        const std::int64_t read_ns = monotonic_now_ns();  // ≥ from_us·1000 + 60 ms
        for (int k = 0; k < kKept; ++k) deliver(sink, from_us + static_cast<std::uint64_t>(k) * 500U, read_ns, n);
      }
      seq_ += kSkipped;  // lost in the overflowing buffer: the source's codec counts the gap
      ++counters_.sequence_gaps;
      counters_.sets_missed += kSkipped;
      const std::uint64_t now_us = device_now_us();
      deliver(sink, now_us, static_cast<std::int64_t>(now_us) * 1000, n);
      stalled.store(true);
    } else {
      std::this_thread::sleep_for(std::chrono::nanoseconds(kReaderTimingPeriod_ns));
      const std::uint64_t now_us = device_now_us();
      deliver(sink, now_us, static_cast<std::int64_t>(now_us) * 1000, n);  // read the instant it was sent
    }
    if (delivered != nullptr) *delivered = n;
    return SourceStatus::kOk;
  }
  SourceCounters counters() const noexcept override { return counters_; }
  daq::TransportState state() const noexcept override { return state_; }
  const std::string& device() const noexcept override { return device_; }
  const daq::Error& last_error() const noexcept override { return error_; }

 private:
  /// The board's clock: the host's monotonic clock in µs, kept increasing.
  std::uint64_t device_now_us() noexcept {
    last_us_ = std::max(last_us_ + 1, static_cast<std::uint64_t>(monotonic_now_ns() / 1000));
    return last_us_;
  }
  void deliver(daq::SampleSink& sink, std::uint64_t device_us, std::int64_t host_ns, std::size_t& n) {
    set_.seq = seq_++;
    set_.device_time_us = device_us;
    set_.host_time_ns = host_ns;
    ++counters_.frames;
    ++n;
    sink(set_);
  }

  bool late_;
  daq::RawSample set_{};
  std::uint32_t seq_{0};
  std::uint64_t last_us_{0};
  SourceCounters counters_{};
  daq::TransportState state_{daq::TransportState::kClosed};
  std::string device_{"stalling board"};
  daq::Error error_{};
};

LivePipeline::Config reader_timing_config(const estimators::Block& block) {
  const std::vector<SensorModel> models(static_cast<std::size_t>(block.sensor_count()), SensorModel::kAdxl203);
  LivePipeline::Config cfg(block, nominal_conversions(block, models), nominal_channel_noise(block, models));
  cfg.nominal_sample_period_s = 0.0005;
  return cfg;
}

/// Runs a pipeline over a StallingSource until its stall and gap are through and a snapshot
/// carries the gap; returns the pipeline's figures after stop().
struct StallRun {
  LinkStats link;
  ReaderTiming timing;
  PipelineSnapshot last;
};
StallRun run_stall(bool late) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  auto owned = std::make_unique<StallingSource>(block, late);
  StallingSource& source = *owned;
  LivePipeline pipe(reader_timing_config(block), std::move(owned));
  EXPECT_TRUE(pipe.start().ok()) << pipe.error();
  EXPECT_TRUE(reader_timing_wait_for([&] { return pipe.link_stats().sets_processed >= 200; }));
  source.stall.store(true);
  EXPECT_TRUE(reader_timing_wait_for([&] { return source.stalled.load(); }));
  // A few on-time sets after the gap, so that a snapshot carries the reader's figures of it.
  const std::uint64_t after = pipe.link_stats().frames + 20;
  StallRun out;
  EXPECT_TRUE(reader_timing_wait_for([&] {
    return pipe.link_stats().sets_processed >= after && pipe.latest(out.last) && out.last.link.sets_missed > 0 &&
           out.last.reader.lag_at_loss_us == pipe.reader_timing().lag_at_loss_us;
  }));
  pipe.stop();
  out.link = pipe.link_stats();
  out.timing = pipe.reader_timing();
  return out;
}

TEST(ReaderTimingInPipeline, AReaderStalledSixtyMillisecondsBeforeAGapIsBlamedOnThisPcWithItsLag) {
  const StallRun r = run_stall(true);
  EXPECT_EQ(r.link.sets_lost(), StallingSource::kSkipped);
  // The oldest set of the backlog was read after the whole stall: at least 60 ms late.
  const std::uint64_t stall_us = std::chrono::duration_cast<std::chrono::microseconds>(StallingSource::kStall).count();
  EXPECT_GE(r.timing.lag_at_loss_us, stall_us);
  EXPECT_GE(r.timing.lag_max_us, r.timing.lag_at_loss_us);
  EXPECT_GE(r.timing.late_reads, 1U);
  EXPECT_EQ(r.timing.lag_us, 0U);  // the newest read was on time again
  const std::string cause = loss_cause_text(r.link, r.timing, false);
  EXPECT_EQ(cause, "this PC is overloaded (the reader fell " + std::to_string((r.timing.lag_at_loss_us + 500) / 1000) +
                       " ms behind)");
  // The snapshots carry the same figures to the dashboard.
  EXPECT_EQ(loss_cause_text(r.last.link, r.last.reader, false).rfind("this PC is overloaded (the reader fell ", 0), 0U);
}

TEST(ReaderTimingInPipeline, TheSameGapWithTheReaderOnTimeIsBlamedOnTheBoard) {
  const StallRun r = run_stall(false);
  EXPECT_EQ(r.link.sets_lost(), StallingSource::kSkipped);
  // Every set was stamped host = device: the lag is exactly 0 throughout.
  EXPECT_EQ(r.timing.lag_at_loss_us, 0U);
  EXPECT_EQ(r.timing.late_reads, 0U);
  EXPECT_EQ(loss_cause_text(r.link, r.timing, false),
            "the board skipped them while the reader was on time: check the board");
}

/// What RLIMIT_RTPRIO lets this process ask for: the configured 10, or less.
int expected_fifo_priority() {
  rlimit limit{};
  if (::getrlimit(RLIMIT_RTPRIO, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY && limit.rlim_cur > 0 &&
      limit.rlim_cur < 10) {
    return static_cast<int>(limit.rlim_cur);
  }
  return 10;
}

TEST(ReaderTimingInPipeline, TheReportedSchedulingIsWhatTheReaderThreadHas) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  for (const bool realtime : {true, false}) {
    SCOPED_TRACE(realtime ? "realtime_reader" : "--no-realtime");
    auto owned = std::make_unique<StallingSource>(block, false);
    StallingSource& source = *owned;
    LivePipeline::Config cfg = reader_timing_config(block);
    cfg.realtime_reader = realtime;
    LivePipeline pipe(std::move(cfg), std::move(owned));
    EXPECT_EQ(pipe.reader_timing().scheduling.kind, ReaderPriority::kNotStarted);
    ASSERT_TRUE(pipe.start().ok()) << pipe.error();
    PipelineSnapshot snap;
    ASSERT_TRUE(reader_timing_wait_for([&] { return source.seen_policy.load() >= 0 && pipe.latest(snap); }));
    pipe.stop();
    const ReaderScheduling s = pipe.reader_timing().scheduling;
    EXPECT_EQ(s.policy, source.seen_policy.load());
    EXPECT_EQ(s.priority, source.seen_priority.load());
    EXPECT_EQ(snap.reader.scheduling.policy, s.policy);
    EXPECT_EQ(snap.reader.scheduling.kind, s.kind);
    const std::string text = reader_scheduling_text(s);
    if (!realtime) {
      EXPECT_EQ(s.policy, SCHED_OTHER);
      EXPECT_EQ(s.kind, ReaderPriority::kTurnedOff);
      EXPECT_EQ(text, "normal priority (real-time turned off)");
    } else if (s.policy == SCHED_FIFO) {  // permitted here (CAP_SYS_NICE or RLIMIT_RTPRIO)
      EXPECT_EQ(s.kind, ReaderPriority::kRealtime);
      EXPECT_EQ(s.priority, expected_fifo_priority());
      EXPECT_EQ(text, "real-time (SCHED_FIFO " + std::to_string(expected_fifo_priority()) + ")");
    } else {  // not permitted: normal priority, and the text says why
      EXPECT_EQ(s.policy, SCHED_OTHER);
      EXPECT_TRUE(s.kind == ReaderPriority::kNotPermitted || s.kind == ReaderPriority::kRefused) << text;
      EXPECT_EQ(text.rfind("normal priority (", 0), 0U) << text;
      EXPECT_NE(text.find("app/docs/run.md"), std::string::npos) << text;
    }
  }
}

TEST(ReaderTimingInPipeline, APriorityOutsideOneToNinetyNineIsRefusedByName) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  for (const int priority : {0, 100}) {
    LivePipeline::Config cfg = reader_timing_config(block);
    cfg.realtime_priority = priority;
    try {
      LivePipeline pipe(std::move(cfg), std::make_unique<StallingSource>(block, false));
      ADD_FAILURE() << "priority " << priority << " was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("realtime_priority = " + std::to_string(priority)), std::string::npos)
          << e.what();
    }
  }
}

}  // namespace
}  // namespace redlab::rig
