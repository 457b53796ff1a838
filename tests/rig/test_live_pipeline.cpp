// The live pipeline over a real pty: the test plays the sensor board on the master side, writing
// frames encoded with daq::serial::encode_frame from a seeded rig::SensorBoardModel (block
// n4-octa, known specific force); the pipeline reads the slave through a symlink, as it would open
// /dev/serial/by-id/…. Every wait is a condition polled against a deadline; nothing asserts time.

#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <numbers>
#include <condition_variable>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <functional>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "alloc_counter.hpp"
#include "redlab/daq/serial_codec.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

/// How long any condition may take to become true before the test fails (generous: the machine
/// is shared, and the point is "happens", not "happens fast").
constexpr auto kDeadline = 20s;

/// Polls `condition` until it holds or kDeadline passes; returns whether it held.
bool wait_for(const std::function<bool()>& condition) {
  const auto deadline = Clock::now() + kDeadline;
  while (!condition()) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(1ms);
  }
  return true;
}

/// One pty pair whose slave is reachable through `link` (re-pointed atomically, as udev does).
class FakeBoardPort {
 public:
  explicit FakeBoardPort(const std::filesystem::path& link) : link_(link) {
    termios raw{};
    ::cfmakeraw(&raw);
    std::array<char, 128> name{};
    int slave = -1;
    if (::openpty(&master_, &slave, name.data(), &raw, nullptr) != 0) {
      ADD_FAILURE() << "openpty failed";
      return;
    }
    ::close(slave);  // the pipeline opens the slave by path; termios settings stay on the pty
    slave_path_ = name.data();
    const std::filesystem::path tmp = link.string() + ".new";
    std::filesystem::remove(tmp);
    std::filesystem::create_symlink(slave_path_, tmp);
    std::filesystem::rename(tmp, link);
  }
  ~FakeBoardPort() { unplug(); }
  FakeBoardPort(const FakeBoardPort&) = delete;
  FakeBoardPort& operator=(const FakeBoardPort&) = delete;

  /// The link goes first, as udev removes a by-id link: left dangling, it would name /dev/pts/N,
  /// which openpty in a test running beside this one may be handed next, and the pipeline would
  /// "reconnect" to that test's board (and hold it exclusively).
  void unplug() {
    if (master_ < 0) return;
    std::error_code ec;
    if (std::filesystem::read_symlink(link_, ec) == slave_path_) std::filesystem::remove(link_, ec);
    ::close(master_);
    master_ = -1;
  }

  void send(const std::uint8_t* data, std::size_t size) const {
    std::size_t done = 0;
    const auto deadline = Clock::now() + kDeadline;
    while (done < size && Clock::now() < deadline) {
      const ssize_t n = ::write(master_, data + done, size - done);
      if (n > 0) {
        done += static_cast<std::size_t>(n);
      } else {
        pollfd p{master_, POLLOUT, 0};
        ::poll(&p, 1, 10);
      }
    }
    ASSERT_EQ(done, size) << "board side could not write";
  }

 private:
  std::filesystem::path link_;
  std::string slave_path_;
  int master_{-1};
};

/// An ideal ADXL-203: no unit spread, so the nominal conversion is the exact one and the
/// residual error is the sensor noise (≈ 1 mg) and the 16-bit quantisation (≈ 0.08 mg).
SensorBoardConfig ideal_board(std::uint64_t seed) {
  SensorBoardConfig c;
  c.seed = seed;
  c.adxl203.sensitivity_limit_rel = 0.0;
  c.adxl203.zero_g_offset_limit_g = 0.0;
  c.adxl203.filter_resistor_limit_rel = 0.0;
  c.adxl203.misalignment_rms_rad = 0.0;
  c.adxl203.cross_axis_rms = 0.0;
  c.adxl203.offset_tc_rms_g_per_degC = 0.0;
  c.adxl203.sensitivity_tc_rms_per_degC = 0.0;
  return c;
}

/// Sample period of the simulated board (s): 100 Hz.
constexpr double kPeriod_s = 0.01;

/// The board side: a SensorBoardModel whose sample sets become wire frames.
class Board {
 public:
  Board(const estimators::Block& block, std::uint64_t seed, const Vec3& f_inB)
      : models_(static_cast<std::size_t>(block.sensor_count()), SensorModel::kAdxl203),
        model_(block, models_, ideal_board(seed)),
        f_inB_(f_inB) {}

  const std::vector<SensorModel>& models() const { return models_; }

  /// Sample set `seq`, as the board's ADCs read it.
  daq::RawSample sample(std::uint32_t seq) {
    daq::RawSample s;
    EXPECT_EQ(model_.sample(f_inB_, 25.0, kPeriod_s, s), SampleStatus::kOk);
    s.seq = seq;
    s.device_time_us = static_cast<std::uint64_t>(seq) * 10'000U;
    return s;
  }

  /// The wire bytes of set `seq` (a leading 0x00 if `first`, as a stream must start).
  std::vector<std::uint8_t> frame(std::uint32_t seq, bool first = false) {
    const daq::RawSample s = sample(seq);
    std::array<std::uint8_t, daq::serial::kMaxWireFrameSize> buf{};
    const daq::serial::EncodeResult r = daq::serial::encode_frame(s, daq::serial::SampleWidth::k24, buf);
    EXPECT_EQ(r.status, daq::serial::EncodeStatus::kOk);
    const std::size_t lead = first ? 1U : 0U;
    std::vector<std::uint8_t> out(lead + r.size, 0x00);
    std::memcpy(out.data() + lead, buf.data(), r.size);
    return out;
  }

  /// Frames for seq in [from, to), concatenated.
  std::vector<std::uint8_t> frames(std::uint32_t from, std::uint32_t to, bool first = false) {
    std::vector<std::uint8_t> out;
    for (std::uint32_t q = from; q < to; ++q) {
      const auto f = frame(q, first && q == from);
      out.insert(out.end(), f.begin(), f.end());
    }
    return out;
  }

 private:
  std::vector<SensorModel> models_;
  SensorBoardModel model_;
  Vec3 f_inB_;
};

/// A source with no device behind it: every read() runs the test's script, which hands sets to
/// the sink as fast as it likes (faster than any line). Owned by the pipeline's reader thread.
class ScriptedSource final : public SampleSource {
 public:
  using Script = std::function<SourceStatus(daq::SampleSink)>;
  explicit ScriptedSource(Script script) : script_(std::move(script)) {}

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
    std::size_t n = 0;
    auto counting = [&](const daq::RawSample& s) {
      ++n;
      ++counters_.frames;
      sink(s);
    };
    const SourceStatus status = script_(counting);
    if (delivered != nullptr) *delivered = n;
    return status;
  }
  SourceCounters counters() const noexcept override { return counters_; }
  daq::TransportState state() const noexcept override { return state_; }
  const std::string& device() const noexcept override { return device_; }
  const daq::Error& last_error() const noexcept override { return error_; }

 private:
  Script script_;
  SourceCounters counters_{};
  daq::TransportState state_{daq::TransportState::kClosed};
  std::string device_{"scripted"};
  daq::Error error_{};
};

/// A block at rest, tilted: about 1 g, off every axis (m/s²).
const Vec3 kTruth_inB(1.5, -1.0, 9.6);

class LivePipelineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("redlab-pipe-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    link_ = dir_ / "ttyBOARD";
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  LivePipeline::Config config(const Board& board) const {
    LivePipeline::Config c(block_, nominal_conversions(block_, board.models(), ideal_board(1)),
                           nominal_channel_noise(block_, board.models(), ideal_board(1)));
    c.queue_capacity = 4096;
    c.nominal_sample_period_s = kPeriod_s;
    return c;
  }

  std::unique_ptr<SampleSource> source() const {
    return std::make_unique<SerialSampleSource>(daq::SerialConfig{
        .path = link_.string(), .baud = 921'600, .reopen = {10ms, 100ms}, .exclusive = true});
  }

  estimators::Block block_ = estimators::make_preset("n4-octa");
  std::filesystem::path dir_;
  std::filesystem::path link_;
};

TEST_F(LivePipelineTest, EverySetArrivesWithoutLossAndAllSixEstimatesMatchTheTruth) {
  FakeBoardPort port(link_);
  Board board(block_, 11, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  // The callback runs on the processing thread; the vectors are read after stop() joined it.
  std::vector<std::uint32_t> seqs;
  std::vector<estimators::BankResult> results;
  seqs.reserve(1000);
  results.reserve(1000);
  cfg.on_snapshot = [&](const PipelineSnapshot& s) {
    seqs.push_back(s.raw.seq);
    results.push_back(s.bank);
  };
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  ASSERT_EQ(pipe.state(), PipelineState::kRunning);

  constexpr std::uint32_t kSets = 1000;
  const auto bytes = board.frames(0, kSets, true);
  port.send(bytes.data(), bytes.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == kSets; }))
      << "published " << pipe.snapshot_count() << " of " << kSets;

  PipelineSnapshot last;
  ASSERT_TRUE(pipe.latest(last));
  EXPECT_EQ(last.raw.seq, kSets - 1);
  EXPECT_EQ(last.index, kSets);
  EXPECT_GE(last.publish_time_ns, last.raw.host_time_ns);
  EXPECT_NEAR(last.dt_s, kPeriod_s, 1e-12);
  pipe.stop();
  EXPECT_EQ(pipe.state(), PipelineState::kStopped);

  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.frames, kSets);
  EXPECT_EQ(st.sets_processed, kSets);
  EXPECT_EQ(st.sets_lost(), 0U);
  EXPECT_EQ(st.crc_errors + st.malformed + st.sequence_gaps + st.queue_overflows, 0U);
  EXPECT_EQ(st.disconnects, 0U);

  ASSERT_EQ(seqs.size(), kSets);
  for (std::uint32_t k = 0; k < kSets; ++k) ASSERT_EQ(seqs[k], k) << "sets out of order or repeated";

  // Errors against the truth. The four closed-form estimators report their covariance P under the
  // nominal noise model, which is the simulated noise (ideal units; white noise through the 50 Hz
  // pole, sampled at 100 Hz, is correlated by e^(−2π·50·0.01) ≈ 2e-14 between samples). Each of
  // 1000 × 3 errors lies within 5 sd unless something is wrong (two-sided 5.7e-7 per check,
  // 0.2 % for all 3000 of one estimator). The Kalman filter averages and is checked against the
  // LS sd; the net, a fitted regression, against 5 LS sd plus its fit error 4·σ_LS·√(9/400).
  const Mat3 P_ls = results.back()[estimators::BankEstimator::kLeastSquares].estimate.P_inB;
  for (std::size_t k = 0; k < results.size(); ++k) {
    const estimators::BankResult& r = results[k];
    ASSERT_EQ(r.mask, block_.all_channels()) << "set " << k << ": a sensor was excluded on clean data";
    for (const estimators::BankEstimate& e : r.estimators) {
      ASSERT_EQ(e.status, estimators::Status::kOk) << e.name << " at set " << k;
      const Vec3 err = e.estimate.f_inB - kTruth_inB;
      for (int c = 0; c < 3; ++c) {
        const double sd_ls = std::sqrt(P_ls(c, c));
        double bound = 5.0 * sd_ls;
        if (e.name == "no-redundancy" || e.name == "max-likelihood" || e.name == "bayesian") {
          bound = 5.0 * std::sqrt(e.estimate.P_inB(c, c));
        } else if (e.name == "neural-net") {
          bound += 4.0 * sd_ls * std::sqrt(9.0 / 400.0);
        }
        ASSERT_LE(std::abs(err(c)), bound) << e.name << " set " << k << " component " << c;
      }
    }
  }
}

TEST_F(LivePipelineTest, TheProcessingThreadAllocatesNothingPerSet) {
  FakeBoardPort port(link_);
  Board board(block_, 18, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  // The callback runs on the processing thread between two sets; the allocation counter is per
  // thread, so successive readings bracket exactly one set's conversion, bank update and
  // publication. The callback itself only writes into this preallocated array.
  constexpr int kSets = 600;
  std::array<std::size_t, kSets> allocations{};
  int calls = 0;
  std::size_t probe_allocations = 0;
  std::string probe;
  cfg.on_snapshot = [&](const PipelineSnapshot&) {
    if (calls == kSets) {
      // Self-check after the measurement: the counter does see this thread's allocations.
      const std::size_t before = test::allocation_count();
      probe.assign(200, 'x');
      probe_allocations = test::allocation_count() - before;
    }
    if (calls < kSets) allocations[static_cast<std::size_t>(calls)] = test::allocation_count();
    ++calls;
  };
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  const auto bytes = board.frames(0, kSets + 1, true);
  port.send(bytes.data(), bytes.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == kSets + 1; }));
  pipe.stop();
  ASSERT_EQ(calls, kSets + 1);
  EXPECT_GE(probe_allocations, 1U) << "the allocation counter does not see the processing thread";
  EXPECT_EQ(allocations[kSets - 1] - allocations[0], 0U)
      << "the processing thread allocated while handling sets 1.." << kSets - 1;
}

TEST_F(LivePipelineTest, SkippedSequenceNumbersAreCountedAsGapsAndMissedSets) {
  FakeBoardPort port(link_);
  Board board(block_, 12, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  std::vector<std::pair<std::uint32_t, double>> dts;  // read after stop() joined the thread
  cfg.on_snapshot = [&](const PipelineSnapshot& s) { dts.emplace_back(s.raw.seq, s.dt_s); };
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  auto bytes = board.frames(0, 10, true);
  const auto after_gap = board.frames(20, 30);  // 10..19 never sent
  const auto after_second_gap = board.frames(31, 40);  // 30 never sent
  bytes.insert(bytes.end(), after_gap.begin(), after_gap.end());
  bytes.insert(bytes.end(), after_second_gap.begin(), after_second_gap.end());
  port.send(bytes.data(), bytes.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == 29; })) << pipe.snapshot_count();
  PipelineSnapshot s;
  ASSERT_TRUE(pipe.latest(s));
  EXPECT_EQ(s.raw.seq, 39U);
  EXPECT_EQ(s.link.sequence_gaps, 2U);
  EXPECT_EQ(s.link.sets_missed, 11U);
  EXPECT_EQ(s.link.sets_lost(), 11U);
  EXPECT_EQ(s.link.frames, 29U);
  pipe.stop();
  // dt comes from the device clock (10 ms per sequence step), so it spans the missing sets.
  ASSERT_EQ(dts.size(), 29U);
  for (const auto& [seq, dt] : dts) {
    const double expected = seq == 20 ? 11 * kPeriod_s : seq == 31 ? 2 * kPeriod_s : kPeriod_s;
    EXPECT_NEAR(dt, expected, 1e-12) << "set " << seq;
  }
}

TEST_F(LivePipelineTest, SlowAndGreedyConsumersNeitherSlowAcquisitionNorSeeTornSnapshots) {
  FakeBoardPort port(link_);
  Board board(block_, 13, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  const std::vector<NominalConversion> conv = cfg.conversion;
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();

  std::atomic<bool> done{false};
  std::atomic<std::uint64_t> greedy_copies{0};
  std::atomic<std::uint64_t> torn{0};
  std::atomic<std::uint64_t> backwards{0};
  // A snapshot is consistent when its readings are the conversion of its own raw counts and its
  // link counters include its own set: fields written at different times by the processing
  // thread, so a copy that mixed two snapshots would break one of these.
  const auto consistent = [&](const PipelineSnapshot& s) {
    for (int c = 0; c < s.channel_count; ++c) {
      if (s.y_mps2[static_cast<std::size_t>(c)] != conv[static_cast<std::size_t>(c)].to_mps2(s.raw.counts[static_cast<std::size_t>(c)])) {
        return false;
      }
    }
    return s.link.sets_processed >= s.index && s.index >= 1 &&
           s.bank[estimators::BankEstimator::kLeastSquares].estimate.valid;
  };
  std::thread greedy([&] {  // copies as fast as it can
    PipelineSnapshot s;
    std::uint64_t last_index = 0;
    while (!done.load()) {
      if (!pipe.latest(s)) continue;
      greedy_copies.fetch_add(1);
      if (!consistent(s)) torn.fetch_add(1);
      if (s.index < last_index) backwards.fetch_add(1);
      last_index = s.index;
    }
  });
  std::thread slow([&] {  // looks now and then, like a dashboard at 20 Hz
    PipelineSnapshot s;
    while (!done.load()) {
      if (pipe.latest(s) && !consistent(s)) torn.fetch_add(1);
      std::this_thread::sleep_for(50ms);
    }
  });

  constexpr std::uint32_t kSets = 3000;
  for (std::uint32_t from = 0; from < kSets; from += 100) {
    const auto bytes = board.frames(from, from + 100, from == 0);
    port.send(bytes.data(), bytes.size());
  }
  const bool all = wait_for([&] { return pipe.link_stats().sets_processed == kSets; });
  // The 3000 sets can be processed before a loaded machine first schedules the greedy thread;
  // the newest snapshot stays published, so it gets its copies after that at the latest.
  const bool copied = wait_for([&] { return greedy_copies.load() > 0; });
  done.store(true);
  greedy.join();
  slow.join();
  ASSERT_TRUE(all) << pipe.link_stats().sets_processed;
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.frames, kSets);
  EXPECT_EQ(st.queue_overflows, 0U);
  EXPECT_EQ(st.sets_lost(), 0U);
  // Publication never waited for a consumer and never had to skip a snapshot.
  EXPECT_EQ(st.snapshots_skipped, 0U);
  EXPECT_EQ(pipe.snapshot_count(), kSets);
  EXPECT_TRUE(copied) << "the greedy consumer never got a snapshot";
  EXPECT_EQ(torn.load(), 0U);
  EXPECT_EQ(backwards.load(), 0U);
}

TEST_F(LivePipelineTest, TinyQueueBehindAStalledProcessingCountsOverflowsExactly) {
  FakeBoardPort port(link_);
  Board board(block_, 14, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  constexpr int kCapacity = 4;
  cfg.queue_capacity = kCapacity;
  std::mutex m;
  std::condition_variable cv;
  bool entered = false;
  bool release = false;
  std::vector<std::uint32_t> processed;
  cfg.on_snapshot = [&](const PipelineSnapshot& s) {
    processed.push_back(s.raw.seq);
    std::unique_lock<std::mutex> lock(m);
    if (!entered) {  // stall on the first set until the test lets go
      entered = true;
      cv.notify_all();
      cv.wait_for(lock, kDeadline, [&] { return release; });
    }
  };
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();

  const auto first = board.frames(0, 1, true);
  port.send(first.data(), first.size());
  {
    std::unique_lock<std::mutex> lock(m);
    ASSERT_TRUE(cv.wait_for(lock, kDeadline, [&] { return entered; }));
  }
  // Processing is stuck inside set 0, which it already took off the ring: 4 of the next 20 sets
  // fit, 16 overflow, and the reader keeps decoding all of them.
  constexpr std::uint32_t kBurst = 20;
  const auto burst = board.frames(1, 1 + kBurst);
  port.send(burst.data(), burst.size());
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().frames == 1 + kBurst; })) << pipe.link_stats().frames;
  EXPECT_EQ(pipe.link_stats().queue_overflows, kBurst - kCapacity);
  {
    const std::lock_guard<std::mutex> lock(m);
    release = true;
  }
  cv.notify_all();
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().sets_processed == 1 + kCapacity; }));
  pipe.stop();
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.queue_overflows, kBurst - kCapacity);
  EXPECT_EQ(st.sets_lost(), kBurst - kCapacity);
  EXPECT_EQ(st.sequence_gaps, 0U) << "the device sent every set; the loss is the host's";
  EXPECT_EQ(st.sets_processed + st.queue_overflows, st.frames);
  EXPECT_EQ(processed, (std::vector<std::uint32_t>{0, 1, 2, 3, 4}));
}

TEST_F(LivePipelineTest, ClosingTheMasterIsCountedAsADisconnectAndTheReopenedPortFlowsAgain) {
  auto port = std::make_unique<FakeBoardPort>(link_);
  Board board(block_, 15, kTruth_inB);
  LivePipeline pipe(config(board), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  const auto before = board.frames(0, 50, true);
  // Half a frame that the unplugging cuts off: it must not be glued to the next stream.
  const auto cut = board.frame(50);
  port->send(before.data(), before.size());
  port->send(cut.data(), cut.size() / 2);
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == 50; })) << pipe.snapshot_count();

  port->unplug();
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().disconnects == 1; }));
  EXPECT_EQ(pipe.state(), PipelineState::kRunning) << "a disconnect is not a failure";
  port.reset();

  port = std::make_unique<FakeBoardPort>(link_);  // plugged back in at the same path
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().reopens == 1; })) << pipe.error();
  const auto after = board.frames(51, 101, true);
  port->send(after.data(), after.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == 100; })) << pipe.snapshot_count();
  PipelineSnapshot s;
  ASSERT_TRUE(pipe.latest(s));
  EXPECT_EQ(s.raw.seq, 100U);
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.disconnects, 1U);
  EXPECT_EQ(st.reopens, 1U);
  EXPECT_EQ(st.frames, 100U);
  EXPECT_EQ(st.crc_errors + st.malformed, 0U) << "the cut half frame was not discarded";
  // Set 50 went down with the link: accounted across the reconnection as one gap of one set.
  EXPECT_EQ(st.sequence_gaps, 1U);
  EXPECT_EQ(st.sets_missed, 1U);
  EXPECT_EQ(st.sets_lost(), 1U);
  pipe.stop();
}

TEST_F(LivePipelineTest, ANewCalibrationTakesEffectFromTheNextSet) {
  FakeBoardPort port(link_);
  Board board(block_, 16, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  std::vector<NominalConversion> doubled = cfg.conversion;
  for (NominalConversion& k : doubled) k.scale_mps2_per_count *= 2.0;
  LivePipeline pipe(std::move(cfg), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  const auto a = board.frames(0, 5, true);
  port.send(a.data(), a.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == 5; }));
  pipe.set_calibration(doubled);
  const auto b = board.frames(5, 6);
  port.send(b.data(), b.size());
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == 6; }));
  PipelineSnapshot s;
  ASSERT_TRUE(pipe.latest(s));
  EXPECT_EQ(s.calibration_version, 1U);
  EXPECT_EQ(s.y_mps2[0], doubled[0].to_mps2(s.raw.counts[0]));
  EXPECT_THROW(pipe.set_calibration(std::span<const NominalConversion>(doubled).first(3)),
               std::invalid_argument);
}

TEST_F(LivePipelineTest, StopDrainsEverySetTheReaderQueuedAndARestartSeesNoneOfThem) {
  Board board(block_, 19, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  // (run, seq) of every snapshot; `run` is written only while the pipeline is stopped, and the
  // vector is read only after stop() joined the processing thread.
  int run = 1;
  std::vector<std::pair<int, std::uint32_t>> seen;
  seen.reserve(100);
  cfg.on_snapshot = [&](const PipelineSnapshot& s) { seen.emplace_back(run, s.raw.seq); };

  // The script runs on the reader thread. Run 1: sets 0..9; then, once the test asks for it, a
  // read that parks until the test calls stop(), and inside it (stop() is joining the reader)
  // set 10, and once the processing thread has emptied the ring again (and, with the stop flag
  // set, could think it is done), sets 11..40 in one burst: sets in flight when stop() was
  // called. Run 2: sets 100..104.
  std::atomic<bool> park{false};
  std::atomic<bool> parked{false};
  std::atomic<bool> stopping{false};
  LivePipeline* pipe_ptr = nullptr;
  int reads = 0;
  auto script = [&](daq::SampleSink sink) {
    ++reads;
    if (run == 1) {
      if (reads == 1) {
        for (std::uint32_t q = 0; q < 10; ++q) sink(board.sample(q));
        return SourceStatus::kOk;
      }
      if (!park.load() || parked.load()) {
        std::this_thread::sleep_for(1ms);
        return SourceStatus::kTimeout;
      }
      parked.store(true);
      EXPECT_TRUE(wait_for([&] { return stopping.load(); }));
      std::this_thread::sleep_for(50ms);  // stop() has set its flag and is joining this thread
      sink(board.sample(10));
      EXPECT_TRUE(wait_for([&] { return pipe_ptr->link_stats().sets_processed == 11; }));
      std::this_thread::sleep_for(50ms);  // the processing thread has seen the empty ring
      for (std::uint32_t q = 11; q <= 40; ++q) sink(board.sample(q));
      return SourceStatus::kOk;
    }
    if (reads == 1) {
      for (std::uint32_t q = 100; q < 105; ++q) sink(board.sample(q));
      return SourceStatus::kOk;
    }
    std::this_thread::sleep_for(1ms);
    return SourceStatus::kTimeout;
  };
  LivePipeline pipe(std::move(cfg), std::make_unique<ScriptedSource>(script));
  pipe_ptr = &pipe;
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().sets_processed == 10; }));
  park.store(true);
  ASSERT_TRUE(wait_for([&] { return parked.load(); }));
  stopping.store(true);
  pipe.stop();

  LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.frames, 41U);
  EXPECT_EQ(st.queue_overflows + st.sets_rejected, 0U);
  EXPECT_EQ(st.sets_processed, st.frames - st.queue_overflows - st.sets_rejected)
      << "stop() returned with sets still queued";
  EXPECT_EQ(seen.size(), 41U);

  run = 2;
  reads = 0;
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().frames == 46; }));
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().sets_processed >= 46; }));
  pipe.stop();
  st = pipe.link_stats();
  EXPECT_EQ(st.sets_processed, st.frames - st.queue_overflows - st.sets_rejected);
  std::vector<std::uint32_t> second_run;
  for (const auto& [r, seq] : seen) {
    if (r == 2) second_run.push_back(seq);
  }
  EXPECT_EQ(second_run, (std::vector<std::uint32_t>{100, 101, 102, 103, 104}))
      << "the restarted pipeline processed sets queued before the stop";
}

TEST_F(LivePipelineTest, SetsArrivingAfterTheCallbackThrewAreCountedAsDiscarded) {
  Board board(block_, 21, kTruth_inB);
  LivePipeline::Config cfg = config(board);
  int calls = 0;
  cfg.on_snapshot = [&](const PipelineSnapshot&) {
    if (++calls == 3) throw std::runtime_error("recorder disk full");
  };
  std::uint32_t next = 0;
  auto script = [&](daq::SampleSink sink) {  // 5 sets per read, 40 in all
    if (next >= 40) {
      std::this_thread::sleep_for(1ms);
      return SourceStatus::kTimeout;
    }
    for (int k = 0; k < 5; ++k) sink(board.sample(next++));
    return SourceStatus::kOk;
  };
  LivePipeline pipe(std::move(cfg), std::make_unique<ScriptedSource>(script));
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().frames == 40; }));
  pipe.stop();
  EXPECT_EQ(pipe.state(), PipelineState::kFailed);
  EXPECT_NE(pipe.error().find("recorder disk full"), std::string::npos) << pipe.error();
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.sets_processed, 3U);
  EXPECT_EQ(st.sets_discarded, 37U);
  EXPECT_EQ(st.sets_lost(), 37U);
  EXPECT_EQ(st.sets_processed, st.frames - st.queue_overflows - st.sets_rejected - st.sets_discarded);
}

TEST_F(LivePipelineTest, AnOversizeRunIsCountedAsOversizeNotAsMalformed) {
  FakeBoardPort port(link_);
  Board board(block_, 20, kTruth_inB);
  LivePipeline pipe(config(board), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  auto bytes = board.frames(0, 5, true);
  bytes.insert(bytes.end(), 200, 0x33);  // no delimiter for longer than the largest frame
  bytes.push_back(0x00);
  const auto after = board.frames(5, 10);
  bytes.insert(bytes.end(), after.begin(), after.end());
  port.send(bytes.data(), bytes.size());
  ASSERT_TRUE(wait_for([&] { return pipe.link_stats().sets_processed == 10; })) << pipe.link_stats().sets_processed;
  pipe.stop();
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.malformed, 0U) << "an oversize run is not a malformed frame";
  EXPECT_EQ(st.oversize, 1U);
  EXPECT_EQ(st.crc_errors, 0U);
  EXPECT_GE(st.resyncs, 1U);
  EXPECT_EQ(st.frames, 10U);
  EXPECT_EQ(st.bytes_read, bytes.size());
  EXPECT_NE(link_counters_text(st).find("  malformed 0  oversize 1  "), std::string::npos)
      << link_counters_text(st);
}

TEST_F(LivePipelineTest, AFrameSentTwiceIsProcessedOnceAndShownAsADuplicate) {
  FakeBoardPort port(link_);
  Board board(block_, 22, kTruth_inB);
  LivePipeline pipe(config(board), source());
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  auto bytes = board.frames(0, 5, true);
  const auto five = board.frame(5);
  bytes.insert(bytes.end(), five.begin(), five.end());
  bytes.insert(bytes.end(), five.begin(), five.end());  // the same bytes again
  const auto rest = board.frames(6, 10);
  bytes.insert(bytes.end(), rest.begin(), rest.end());
  port.send(bytes.data(), bytes.size());
  ASSERT_TRUE(wait_for([&] {
    const LinkStats st = pipe.link_stats();
    return st.bytes_read == bytes.size() && st.sets_processed == st.frames;
  }));
  pipe.stop();
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.frames, 10U);
  EXPECT_EQ(st.sets_processed, 10U);
  EXPECT_EQ(st.duplicates, 1U);
  EXPECT_EQ(st.sequence_restarts, 0U);
  EXPECT_EQ(st.sets_lost(), 0U);
  EXPECT_NE(link_counters_text(st).find("  restarts 0  duplicates 1  "), std::string::npos) << link_counters_text(st);
}

TEST(LinkCountersText, PrintsEveryCounterOnceUnderItsDocumentedName) {
  LinkStats s;
  std::uint64_t v = 1;
  for (const LinkCounterField& f : kLinkCounterFields) s.*f.member = v++;
  EXPECT_EQ(link_counters_text(s),
            "frames 1  crc errors 2  malformed 3  oversize 4  resyncs 5  gaps 6 (missed 7)  queue overflows 8  "
            "CAN socket drops 9  incomplete 10  disconnects 11  reopens 12 (attempts 13)  restarts 14  "
            "duplicates 15  processed 16  rejected 17  discarded 18  snapshots skipped 19  bytes 20  CAN frames 21");
  // sets_lost() is the sum of the five ways a set can be lost.
  EXPECT_EQ(s.sets_lost(), s.sets_missed + s.incomplete_sets + s.queue_overflows + s.sets_rejected + s.sets_discarded);
  // The names the documentation defines: rig/docs/live-pipeline.md "Counters".
  const std::filesystem::path doc =
      std::filesystem::path(__FILE__).parent_path().parent_path().parent_path() / "rig/docs/live-pipeline.md";
  std::ifstream in(doc);
  ASSERT_TRUE(in) << doc;
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  for (const LinkCounterField& f : kLinkCounterFields) {
    EXPECT_NE(text.find("| " + std::string(f.name) + " |"), std::string::npos)
        << "'" << f.name << "' is not in the counter table of " << doc;
  }
}

TEST_F(LivePipelineTest, BadConfigurationAndAMissingDeviceAreReportedByName) {
  Board board(block_, 17, kTruth_inB);
  LivePipeline::Config short_conv = config(board);
  short_conv.conversion.resize(6);
  try {
    LivePipeline p(std::move(short_conv), source());
    ADD_FAILURE() << "6 conversions for 8 channels were accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("6 conversions"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("8 channels"), std::string::npos) << e.what();
  }
  LivePipeline::Config zero_scale = config(board);
  zero_scale.conversion[3].scale_mps2_per_count = 0.0;
  try {
    LivePipeline p(std::move(zero_scale), source());
    ADD_FAILURE() << "a zero scale was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("channel " + block_.channel_label(3)), std::string::npos) << e.what();
  }
  LivePipeline::Config no_queue = config(board);
  no_queue.queue_capacity = 0;
  EXPECT_THROW(LivePipeline(std::move(no_queue), source()), std::invalid_argument);
  EXPECT_THROW(LivePipeline(config(board), nullptr), std::invalid_argument);

  // No pty behind the path: start() fails naming it and the pipeline stays stopped.
  LivePipeline pipe(config(board), source());
  const daq::Error e = pipe.start();
  EXPECT_FALSE(e.ok());
  EXPECT_NE(e.message.find(link_.string()), std::string::npos) << e.message;
  EXPECT_EQ(pipe.state(), PipelineState::kStopped);
}

TEST(NominalConversion, MatchesWhatTheSensorBoardModelReportsWithoutBuildingOne) {
  const estimators::Block block = estimators::make_preset("cone:6");
  std::vector<SensorModel> models{SensorModel::kAdxl203, SensorModel::kKx67, SensorModel::kAdxl203,
                                  SensorModel::kKx67, SensorModel::kAdxl203, SensorModel::kKx67};
  const SensorBoardModel board(block, models);
  const std::vector<NominalConversion> conv = nominal_conversions(block, models);
  ASSERT_EQ(conv.size(), 6U);
  for (int c = 0; c < 6; ++c) {
    EXPECT_EQ(conv[static_cast<std::size_t>(c)].offset_counts, board.nominal_conversion(c).offset_counts);
    EXPECT_EQ(conv[static_cast<std::size_t>(c)].scale_mps2_per_count,
              board.nominal_conversion(c).scale_mps2_per_count);
  }
  // Noise: the channel's own rms (noise_rms_g at nominal supply) plus quantisation LSB²/12.
  const estimators::ChannelNoise noise = nominal_channel_noise(block, models);
  for (int c = 0; c < 6; ++c) {
    // Datasheet figures: ADXL-203 110 µg/√Hz through its 50 Hz pole; KX67 3 µg/√Hz, 300 Hz.
    const bool adxl = board.model_of_channel(c) == SensorModel::kAdxl203;
    const double sd = single_pole_noise_rms(adxl ? 110e-6 : 3e-6, adxl ? 50.0 : 300.0) * kGravity;
    const double lsb = conv[static_cast<std::size_t>(c)].scale_mps2_per_count;
    EXPECT_NEAR(noise.R()(c, c), sd * sd + lsb * lsb / 12.0, 1e-12 * noise.R()(c, c));
  }
  EXPECT_THROW(nominal_conversions(block, std::span<const SensorModel>(models).first(5)),
               std::invalid_argument);
}

TEST(NominalNoiseCorrelation, IsTheSlowestOutputFilterSampledAtTheRate) {
  // ADXL-203 with its default 0.1 µF filter capacitor: 50 Hz, ρ = e^(−2π·50/rate).
  const estimators::Block octa = estimators::make_preset("n4-octa");
  const std::vector<SensorModel> adxl(4, SensorModel::kAdxl203);
  for (const double rate : {100.0, 500.0, 2000.0}) {
    EXPECT_NEAR(nominal_noise_correlation(octa, adxl, rate), std::exp(-2.0 * std::numbers::pi * 50.0 / rate), 1e-12)
        << rate << " Hz";
  }
  EXPECT_NEAR(nominal_noise_correlation(octa, adxl, 500.0), 0.534, 0.001);  // the figure app/docs/run.md quotes
  // A mixed block takes its slowest filter: the ADXL-203's 50 Hz, not the KX67's 300 Hz.
  const estimators::Block cone = estimators::make_preset("cone:6");
  std::vector<SensorModel> kx(6, SensorModel::kKx67);
  EXPECT_NEAR(nominal_noise_correlation(cone, kx, 1000.0), std::exp(-2.0 * std::numbers::pi * 300.0 / 1000.0), 1e-12);
  kx[3] = SensorModel::kAdxl203;
  EXPECT_NEAR(nominal_noise_correlation(cone, kx, 1000.0), std::exp(-2.0 * std::numbers::pi * 50.0 / 1000.0), 1e-12);
  EXPECT_THROW(nominal_noise_correlation(octa, adxl, 0.0), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::rig
