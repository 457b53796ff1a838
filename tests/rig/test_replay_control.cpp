// A replay's player controls (rig/replay_source.hpp, ReplayFeed::pause/resume/set_speed/
// set_fast/pause_before) on a synthetic recording (tests/support/synthetic_session.hpp: n4-octa
// at rest, 500 sets/s for 4 s):
//   - paused, the source hands out no set over a wait and the session clock stands still;
//     resumed, the replay goes on with the next sequence number (no gap, no duplicate) and every
//     set's estimates are those of an unpaused run, bit for bit;
//   - a seek (pause_before(T)) stops with every set before T processed and none after; the first
//     set after resume is the first at or after T, and from there on the estimates are those of
//     the unpaused run at the same set, bit for bit;
//   - a speed change takes effect on a running replay; a speed that is no speed is refused.
// The reference is a replay as fast as possible with no control touched: the pipeline is
// deterministic in the sets, so any difference is a set lost, doubled or reordered by a control.
#include <gtest/gtest.h>

#include <unistd.h>

#include <array>
#include <atomic>
#include <bit>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_replay.hpp"
#include "synthetic_session.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using ControlClock = std::chrono::steady_clock;

/// The recording: 2 000 sets keep each replay well under a second at full speed.
constexpr double kControlRate_Hz = 500.0;
constexpr double kControlSeconds = 4.0;
constexpr std::size_t kControlMaxSets = 4'000;

bool control_eventually(const std::function<bool()>& f, std::chrono::milliseconds limit = 20s) {
  const auto end = ControlClock::now() + limit;
  while (ControlClock::now() < end) {
    if (f()) return true;
    std::this_thread::sleep_for(5ms);
  }
  return f();
}

bool control_same_bits(double a, double b) {
  return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b);
}

/// One processed set: its stamps and every estimator's f and P, and the detector's statistic.
struct ControlRecord {
  std::uint32_t seq{0};
  std::int64_t host_time_ns{0};
  estimators::BankResult bank{};
};

/// Every processed set, kept on the processing thread in preallocated slots (no lock, no allocation).
class ControlLog {
 public:
  ControlLog() : records_(kControlMaxSets) {}
  void attach(SessionConfig& config) {
    config.on_processed = [this](const PipelineSnapshot& s) {
      const std::size_t i = count_.load(std::memory_order_relaxed);
      if (i >= records_.size()) return;
      records_[i] = ControlRecord{s.raw.seq, s.raw.host_time_ns, s.bank};
      count_.store(i + 1, std::memory_order_release);
    };
  }
  [[nodiscard]] std::size_t size() const noexcept { return count_.load(std::memory_order_acquire); }
  const ControlRecord& operator[](std::size_t i) const { return records_[i]; }

 private:
  std::vector<ControlRecord> records_;
  std::atomic<std::size_t> count_{0};
};

/// "" when the estimates of the two sets are the same bit for bit, else what differs first.
std::string control_difference(const ControlRecord& a, const ControlRecord& b) {
  if (a.seq != b.seq || a.host_time_ns != b.host_time_ns) return fmt::format("set {} vs {}", a.seq, b.seq);
  for (std::size_t k = 0; k < a.bank.estimators.size(); ++k) {
    const estimators::BankEstimate& x = a.bank.estimators[k];
    const estimators::BankEstimate& y = b.bank.estimators[k];
    if (x.status != y.status || x.estimate.valid != y.estimate.valid) return fmt::format("{}: status", x.name);
    for (int i = 0; i < 3; ++i) {
      if (!control_same_bits(x.estimate.f_inB(i), y.estimate.f_inB(i))) return fmt::format("{}: f_inB({})", x.name, i);
      for (int j = 0; j < 3; ++j) {
        if (!control_same_bits(x.estimate.P_inB(i, j), y.estimate.P_inB(i, j))) {
          return fmt::format("{}: P_inB({},{})", x.name, i, j);
        }
      }
    }
  }
  if (!control_same_bits(a.bank.fdi.statistic, b.bank.fdi.statistic)) return "FDI statistic";
  return "";
}

struct ControlFixture {
  fs::path dir;
  fs::path file;
  std::uint64_t sets{0};
  ControlLog reference;  ///< the unpaused, untouched replay
};

const ControlFixture& control_fixture() {
  static ControlFixture* f = [] {
    auto* x = new ControlFixture;  // the suite's, kept to the end of the process
    x->dir = fs::path(testing::TempDir()) / ("redlab_replay_control_" + std::to_string(::getpid()));
    fs::remove_all(x->dir);
    fs::create_directories(x->dir);
    x->file = x->dir / "synthetic.sqlite";
    test::SyntheticSession spec;
    spec.seconds = kControlSeconds;
    spec.rate_Hz = kControlRate_Hz;
    spec.seed = 11;
    spec.batch = 500;
    x->sets = test::write_synthetic_session(x->file, spec);
    ReplayOptions o;
    o.pacing.fast = true;
    const SessionReplay r(x->file, o);
    SessionConfig c = r.session_config();
    x->reference.attach(c);
    Session s(std::move(c));
    (void)run_replay(s);
    return x;
  }();
  return *f;
}

/// Every set of `got` is the reference's set at the same index, and there are as many.
void expect_reference_run(const ControlLog& got, const ControlFixture& f) {
  ASSERT_EQ(f.reference.size(), f.sets);
  ASSERT_EQ(got.size(), f.sets) << "a set was lost or doubled";
  for (std::size_t i = 0; i < got.size(); ++i) {
    const std::string d = control_difference(got[i], f.reference[i]);
    ASSERT_EQ(d, "") << "set index " << i << " (seq " << got[i].seq << ")";
  }
}

/// Waits until a paused replay has processed every set it handed out.
bool drained(const ReplayFeed& feed) {
  return control_eventually([&] {
    const ReplayProgress p = feed.progress();
    return feed.paused() && p.processed == p.delivered;
  });
}

TEST(ReplayControl, APausedReplayDeliversNothingAndResumesWithTheNextSet) {
  const ControlFixture& f = control_fixture();
  ReplayOptions o;
  o.pacing.speed = 2.0;  // 4 s of sets in 2 s: long enough to pause in the middle
  const SessionReplay r(f.file, o);
  SessionConfig c = r.session_config();
  const std::shared_ptr<ReplayFeed> feed = c.replay;
  ControlLog got;
  got.attach(c);
  Session s(std::move(c));
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(control_eventually([&] { return got.size() >= 200; }));
  feed->pause();
  ASSERT_TRUE(drained(*feed));
  const std::size_t at_pause = got.size();
  const double clock_at_pause = s.now_s();
  ASSERT_LT(at_pause, f.sets) << "the replay ended before it could be paused";
  // The paced replay hands out about 1 000 sets per second: over 400 ms paused, none.
  std::this_thread::sleep_for(400ms);
  EXPECT_EQ(got.size(), at_pause) << "sets were delivered while paused";
  EXPECT_EQ(feed->progress().delivered, at_pause);
  EXPECT_TRUE(control_same_bits(s.now_s(), clock_at_pause)) << "the session clock moved while paused";
  EXPECT_TRUE(control_same_bits(s.now_s(), static_cast<double>(got[at_pause - 1].host_time_ns -
                                                               feed->session_clock_zero_ns()) * 1e-9))
      << "the clock stands at the last set processed";

  feed->set_fast(true);
  feed->resume();
  ASSERT_TRUE(control_eventually([&] { return feed->finished(); }));
  s.stop();
  // No gap, no duplicate at the pause: the set after it is the next in sequence.
  ASSERT_GT(got.size(), at_pause);
  EXPECT_EQ(got[at_pause].seq, got[at_pause - 1].seq + 1);
  expect_reference_run(got, f);
}

TEST(ReplayControl, ASeekStopsBeforeItsTimeAndGoesOnAsTheUnpausedRun) {
  const ControlFixture& f = control_fixture();
  ReplayOptions o;
  o.pacing.speed = 1.0;  // paced: the seek itself must go as fast as the pipeline takes the sets
  const SessionReplay r(f.file, o);
  SessionConfig c = r.session_config();
  const std::shared_ptr<ReplayFeed> feed = c.replay;
  ControlLog got;
  got.attach(c);
  // 3.5037 s of session time: between two sets (every 2 ms from 1 s), so "at or after" matters.
  const double T_s = 3.5037;
  const auto T_ns = feed->session_clock_zero_ns() + static_cast<std::int64_t>(std::llround(T_s * 1e9));
  feed->pause_before(T_s);
  Session s(std::move(c));
  const auto started = ControlClock::now();
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(drained(*feed));
  const double seek_wall_s = std::chrono::duration<double>(ControlClock::now() - started).count();
  std::printf("[ figures  ] seek to %.4f s (2.5 s of sets, paced at speed 1) took %.3f s of wall time\n", T_s, seek_wall_s);
  const std::size_t at_pause = got.size();
  ASSERT_GT(at_pause, 0U);
  EXPECT_LT(got[at_pause - 1].host_time_ns, T_ns) << "a set at or after the seek's time was processed";
  EXPECT_EQ(feed->pause_before_ns(), std::numeric_limits<std::int64_t>::max()) << "the seek was not consumed";
  std::this_thread::sleep_for(200ms);
  EXPECT_EQ(got.size(), at_pause);
  EXPECT_LT(s.now_s(), T_s);
  EXPECT_GT(s.now_s(), T_s - 1.0 / kControlRate_Hz - 1e-9) << "the clock stands at the last set before T";

  feed->set_fast(true);
  feed->resume();
  ASSERT_TRUE(control_eventually([&] { return feed->finished(); }));
  s.stop();
  ASSERT_GT(got.size(), at_pause);
  EXPECT_GE(got[at_pause].host_time_ns, T_ns) << "the first set after the seek is before its time";
  EXPECT_EQ(got[at_pause].seq, got[at_pause - 1].seq + 1);
  expect_reference_run(got, f);
}

TEST(ReplayControl, ASpeedChangeTakesEffectAndASpeedThatIsNoSpeedIsRefused) {
  const ControlFixture& f = control_fixture();
  ReplayOptions o;
  o.pacing.speed = 0.25;  // 4 s of sets in 16 s unless the speed changes
  const SessionReplay r(f.file, o);
  SessionConfig c = r.session_config();
  const std::shared_ptr<ReplayFeed> feed = c.replay;
  EXPECT_FALSE(feed->set_speed(0.0));
  EXPECT_FALSE(feed->set_speed(-1.0));
  EXPECT_FALSE(feed->set_speed(std::numeric_limits<double>::quiet_NaN()));
  EXPECT_FALSE(feed->set_speed(std::numeric_limits<double>::infinity()));
  EXPECT_EQ(feed->pacing().speed, 0.25);
  ControlLog got;
  got.attach(c);
  Session s(std::move(c));
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(control_eventually([&] { return got.size() >= 20; }));
  ASSERT_TRUE(feed->set_speed(8.0));
  EXPECT_EQ(feed->pacing().speed, 8.0);
  // At 8× the rest (under 4 s of sets) takes under 0.5 s of pacing; at 0.25× it would take 15 s.
  // The bound leaves a loaded machine 10 s, still below the 15 s the old speed needs.
  const auto changed = ControlClock::now();
  ASSERT_TRUE(control_eventually([&] { return feed->finished(); }, 12s));
  std::printf("[ figures  ] the rest at 8x took %.3f s\n",
              std::chrono::duration<double>(ControlClock::now() - changed).count());
  s.stop();
  expect_reference_run(got, f);
}

}  // namespace
}  // namespace redlab::rig
