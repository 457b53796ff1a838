// Replay of a one-hour 1 kHz session through all six estimators and the FDI, as fast as possible
// (issue 10, "Speed: replay of a one-hour 1 kHz session"):
//   BM_ReplayFast          `redlab replay FILE --fast`'s path: rig::SessionReplay → a Session with
//                          the file as its sample source (back-pressure, nothing dropped), the
//                          recorded table polls as its truth, the bank of six estimators and the
//                          detector, the run statistics and the event log; timed from the
//                          Session's start to its stop.
//   BM_PipelineFromMemory  baseline 1: the same sets, already in memory, through the same
//                          LivePipeline (same block, conversion, noise and detector settings) with
//                          the same per-set work (truth polls fed, RunStats), without the file and
//                          the Session: what the estimators and the detector cost.
//   BM_ReadSetsAlone       baseline 2: reading the sets from the file alone, in the source's chunks
//                          of 4 096 (SessionFileReader::read_sets): what SQLite costs.
// The session is synthetic (tests/support/synthetic_session.hpp: n4-octa, 8 channels, 1 kHz, a
// poll every 50 ms, at rest), written with SessionFileWriter into TMPDIR (else /tmp) before the
// benchmarks run, and removed after them. Report: each one's time, and its ratio to real time
// (the recorded hour over the time taken); and the replay's time over each baseline's, printed
// at the end. REDLAB_BENCH_REPLAY_SECONDS shortens the session (default 3600) for a quick look.
//
// Measured on the 2-core build machine while other builds ran (load average 3.0), 2026-12-17,
// best of 2: the hour (3.6 million sets, 227 MB) replays in 6.62 s, 544× real time; from memory
// the pipeline takes 3.95 s (912×) and reading the sets alone 3.11 s (1 159×); replay / pipeline
// from memory 1.68, replay / reading alone 2.13. Reading and processing run on two threads; on an
// idle machine the replay would come near the slower of the two.

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>
#include <fmt/format.h>

#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
#include "synthetic_session.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr double kRate_Hz = 1000.0;

double session_seconds() {
  const char* s = std::getenv("REDLAB_BENCH_REPLAY_SECONDS");
  const double v = s != nullptr ? std::atof(s) : 0.0;
  return v > 0.0 ? v : 3600.0;
}

struct BenchSession {
  fs::path path;
  std::uint64_t sets{0};
  double seconds{0.0};
  double write_s{0.0};
};

bool g_session_written = false;

/// The synthetic session, written once.
const BenchSession& bench_session() {
  static const BenchSession s = [] {
    g_session_written = true;
    const char* tmp = std::getenv("TMPDIR");
    BenchSession b;
    b.path = fs::path(tmp != nullptr && *tmp != '\0' ? tmp : "/tmp") /
             fmt::format("redlab_bench_replay_{}.sqlite", ::getpid());
    for (const char* suffix : {"", "-wal", "-shm", "-journal"}) fs::remove(b.path.string() + suffix);
    test::SyntheticSession spec;
    spec.seconds = session_seconds();
    spec.rate_Hz = kRate_Hz;
    spec.seed = 11;
    const auto t0 = Clock::now();
    b.sets = test::write_synthetic_session(b.path, spec);
    b.write_s = std::chrono::duration<double>(Clock::now() - t0).count();
    b.seconds = spec.seconds;
    std::printf("synthetic session: %llu sets of 8 channels (%.0f s at %.0f Hz) written in %.1f s, %.1f MB\n",
                static_cast<unsigned long long>(b.sets), b.seconds, kRate_Hz, b.write_s,
                static_cast<double>(fs::file_size(b.path)) / 1e6);
    std::fflush(stdout);
    return b;
  }();
  return s;
}

/// Fastest time of each benchmark (s), for the ratios printed at the end.
double g_replay_s = 0.0;
double g_memory_s = 0.0;
double g_read_s = 0.0;

void keep_fastest(double& slot, double t) { slot = slot == 0.0 ? t : std::min(slot, t); }

void report(benchmark::State& state, double wall_s, std::uint64_t sets) {
  state.SetIterationTime(wall_s);
  state.counters["x_real_time"] = bench_session().seconds / wall_s;
  state.counters["sets_per_s"] = static_cast<double>(sets) / wall_s;
}

void BM_ReplayFast(benchmark::State& state) {
  const BenchSession& b = bench_session();
  ReplayOptions o;
  o.pacing.fast = true;
  const SessionReplay replay(b.path, o);
  for (auto _ : state) {
    Session s(replay.session_config());
    const ReplayRun run = run_replay(s);
    if (!run.finished || run.stats.samples != b.sets || run.link.queue_overflows != 0) {
      state.SkipWithError("the replay did not process every set exactly once");
      return;
    }
    report(state, run.wall_s, b.sets);
    state.counters["with_truth"] = static_cast<double>(run.stats.samples_with_truth);
    keep_fastest(g_replay_s, run.wall_s);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * b.sets));
}
BENCHMARK(BM_ReplayFast)->UseManualTime()->Iterations(1)->Repetitions(2)->Unit(benchmark::kMillisecond);

/// The sets from memory, with back-pressure, as ReplaySampleSource hands them out.
class MemorySource final : public SampleSource {
 public:
  explicit MemorySource(const std::vector<daq::RawSample>& sets) : sets_(sets) {}
  daq::Error open() override {
    state_ = daq::TransportState::kOpen;
    return {};
  }
  daq::Error start() override {
    state_ = daq::TransportState::kRunning;
    return {};
  }
  void stop() noexcept override { state_ = daq::TransportState::kOpen; }
  void close() noexcept override { state_ = daq::TransportState::kClosed; }
  SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink, std::size_t* delivered) noexcept override {
    if (next_ == sets_.size()) {
      std::this_thread::sleep_for(timeout);
      return SourceStatus::kTimeout;
    }
    const std::size_t first = next_;
    const std::size_t end = std::min(sets_.size(), next_ + kReplayChunk);
    for (; next_ < end; ++next_) sink(sets_[next_]);
    counters_.frames = next_;
    if (delivered != nullptr) *delivered = end - first;
    return SourceStatus::kOk;
  }
  SourceCounters counters() const noexcept override { return counters_; }
  daq::TransportState state() const noexcept override { return state_; }
  const std::string& device() const noexcept override { return device_; }
  const daq::Error& last_error() const noexcept override { return error_; }
  bool waits_for_room() const noexcept override { return true; }

 private:
  const std::vector<daq::RawSample>& sets_;
  std::size_t next_{0};
  daq::TransportState state_{daq::TransportState::kClosed};
  SourceCounters counters_{};
  std::string device_{"memory"};
  daq::Error error_{};
};

void BM_PipelineFromMemory(benchmark::State& state) {
  const BenchSession& b = bench_session();
  const SessionReplay replay(b.path, ReplayOptions{});
  const SessionConfig config = replay.session_config();  // the replay's own pipeline settings
  std::vector<daq::RawSample> sets;
  std::vector<TablePoll> polls;
  {
    const SessionFileReader r(b.path);
    sets.reserve(b.sets);
    std::uint64_t row = 0;
    while (true) {
      const std::uint64_t last = r.read_sets(row, 1 << 16, sets);
      if (last == row) break;
      row = last;
    }
    polls = r.table_polls();
  }
  for (auto _ : state) {
    TableTrack track(config.table.R_BtoT, config.table.offsets);
    RunStats stats(&track);
    std::size_t next_poll = 0;
    std::atomic<std::uint64_t> processed{0};
    LivePipeline::Config pc = config.pipeline;
    pc.on_snapshot = [&](const PipelineSnapshot& s) {
      while (next_poll < polls.size() && polls[next_poll].time_ns <= s.raw.host_time_ns) track.push(polls[next_poll++]);
      stats.record(s);
      processed.fetch_add(1, std::memory_order_release);
    };
    LivePipeline pipeline(pc, std::make_unique<MemorySource>(sets));
    const auto t0 = Clock::now();
    if (!pipeline.start().ok()) {
      state.SkipWithError("the pipeline did not start");
      return;
    }
    while (processed.load(std::memory_order_acquire) < sets.size()) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    pipeline.stop();
    stats.finish();
    const double wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    report(state, wall_s, sets.size());
    keep_fastest(g_memory_s, wall_s);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * b.sets));
}
BENCHMARK(BM_PipelineFromMemory)->UseManualTime()->Iterations(1)->Repetitions(2)->Unit(benchmark::kMillisecond);

void BM_ReadSetsAlone(benchmark::State& state) {
  const BenchSession& b = bench_session();
  std::vector<daq::RawSample> chunk;
  chunk.reserve(kReplayChunk);
  for (auto _ : state) {
    const auto t0 = Clock::now();
    const SessionFileReader r(b.path);
    std::uint64_t row = 0;
    std::uint64_t n = 0;
    for (;;) {
      chunk.clear();
      const std::uint64_t last = r.read_sets(row, kReplayChunk, chunk);
      if (last == row) break;
      row = last;
      n += chunk.size();
      benchmark::DoNotOptimize(chunk.data());
    }
    const double wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
    if (n != b.sets) {
      state.SkipWithError("not every set was read");
      return;
    }
    report(state, wall_s, n);
    keep_fastest(g_read_s, wall_s);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * b.sets));
}
BENCHMARK(BM_ReadSetsAlone)->UseManualTime()->Iterations(1)->Repetitions(2)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab::rig

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  using namespace redlab::rig;
  if (!g_session_written) return 0;
  const double hour = bench_session().seconds;
  if (g_replay_s > 0.0) {
    std::printf("replay of %.0f s at 1 kHz: %.2f s, %.1f× real time\n", hour, g_replay_s, hour / g_replay_s);
  }
  if (g_replay_s > 0.0 && g_memory_s > 0.0) {
    std::printf("ratio replay / pipeline from memory: %.2f (the file and the Session cost %.0f %% on top)\n",
                g_replay_s / g_memory_s, 100.0 * (g_replay_s / g_memory_s - 1.0));
  }
  if (g_replay_s > 0.0 && g_read_s > 0.0) {
    std::printf("ratio replay / reading the sets alone: %.2f\n", g_replay_s / g_read_s);
  }
  for (const char* suffix : {"", "-wal", "-shm", "-journal"}) {
    std::filesystem::remove(bench_session().path.string() + suffix);
  }
  return 0;
}
