// Sustained writing of 8-channel sample sets into a session file (issue 10, "Speed: recorder"):
//   BM_SessionFileWriter/batch:B  rig::SessionFileWriter with the crash guarantee: WAL,
//                                 synchronous = NORMAL, one transaction per batch of B sets and
//                                 the log folded into the file as it fills (SQLite's automatic
//                                 checkpoint, fsync included). B = 20 000 is what the recorder
//                                 commits every 200 ms at 100 000 sets/s; B = 400 its batch at
//                                 2 kHz, the simulator's fastest (commit overhead in full view).
//   BM_BareBulkInsert             the baseline: the same rows into the same columns with a bare
//                                 prepared INSERT, all of them in ONE transaction, default
//                                 (rollback-journal) SQLite, one commit at the end.
// Each writes kSets sets (10 s at 100 kHz) into a fresh file on the build machine's disk (TMPDIR,
// else /tmp), timed from the first row to the last commit (manual time), 3 repetitions.
// Report: sets per second; target ≥ 100 000 for the writer at B = 20 000; the ratio writer/bare.

#include <sqlite3.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <fmt/format.h>

#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_setup.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr std::size_t kSets = 1'000'000;
constexpr int kChannels = 8;

/// Sets like the board's: consecutive seq and times at 100 kHz, ADC counts near mid-scale with noise.
const std::vector<daq::RawSample>& sets() {
  static const std::vector<daq::RawSample> v = [] {
    std::vector<daq::RawSample> s(kSets);
    std::mt19937 rng(3);
    std::normal_distribution<double> noise(0.0, 3.0);
    for (std::size_t i = 0; i < kSets; ++i) {
      daq::RawSample& x = s[i];
      x.seq = static_cast<std::uint32_t>(i);
      x.device_time_us = 10 * i;
      x.host_time_ns = 1'000'000'000LL + 10'000LL * static_cast<std::int64_t>(i);
      x.channel_count = kChannels;
      x.status = daq::status_bit::kSupplyOk | daq::status_bit::kTemperatureValid;
      x.temperature_cC = 2310;
      for (int c = 0; c < kChannels; ++c) {
        x.counts[static_cast<std::size_t>(c)] = 2048 + 400 * (c % 3) + static_cast<std::int32_t>(std::lround(noise(rng)));
      }
    }
    return s;
  }();
  return v;
}

fs::path bench_file(const char* name) {
  const char* tmp = std::getenv("TMPDIR");
  const fs::path p = fs::path(tmp != nullptr && *tmp != '\0' ? tmp : "/tmp") /
                     fmt::format("redlab_bench_{}_{}.sqlite", name, ::getpid());
  for (const char* suffix : {"", "-wal", "-shm", "-journal"}) fs::remove(p.string() + suffix);
  return p;
}

void remove_file(const fs::path& p) {
  for (const char* suffix : {"", "-wal", "-shm", "-journal"}) fs::remove(p.string() + suffix);
}

void BM_SessionFileWriter(benchmark::State& state) {
  const auto batch = static_cast<std::size_t>(state.range(0));
  const std::vector<daq::RawSample>& v = sets();
  const SessionConfig config = simulated_session_config(SimBenchOptions{});
  SessionMetadata m;
  m.block = config.pipeline.block.name();
  m.channels = kChannels;
  SessionCalibration cal;
  cal.description = "nominal datasheet conversion";
  const std::vector<SessionChannel> channels = session_channels(config);
  for (auto _ : state) {
    const fs::path p = bench_file("writer");
    SessionFileWriter w(p, m, cal, channels);
    const auto t0 = Clock::now();
    for (std::size_t i = 0; i < kSets; i += batch) {
      w.add_sets(std::span(v).subspan(i, std::min(batch, kSets - i)));
      w.commit();
    }
    state.SetIterationTime(std::chrono::duration<double>(Clock::now() - t0).count());
    state.counters["batches"] = static_cast<double>(w.batches());
    w.finish();
    state.counters["MB"] = static_cast<double>(fs::file_size(p)) / 1e6;
    remove_file(p);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * kSets));
}
BENCHMARK(BM_SessionFileWriter)->ArgName("batch")->Arg(20'000)->Arg(400)->UseManualTime()->Iterations(1)
    ->Repetitions(3)->Unit(benchmark::kMillisecond);

void BM_BareBulkInsert(benchmark::State& state) {
  const std::vector<daq::RawSample>& v = sets();
  for (auto _ : state) {
    const fs::path p = bench_file("bare");
    sqlite3* db = nullptr;
    sqlite3_open(p.c_str(), &db);
    std::string columns = "seq, device_time_us, host_time_ns, status, temperature_cC, channel_count";
    std::string marks = "?, ?, ?, ?, ?, ?";
    for (int c = 0; c < kChannels; ++c) {
      columns += fmt::format(", c{}", c);
      marks += ", ?";
    }
    sqlite3_exec(db, ("CREATE TABLE samples (id INTEGER PRIMARY KEY, " + columns + ")").c_str(), nullptr, nullptr,
                 nullptr);
    sqlite3_stmt* s = nullptr;
    sqlite3_prepare_v2(db, fmt::format("INSERT INTO samples ({}) VALUES ({})", columns, marks).c_str(), -1, &s, nullptr);
    const auto t0 = Clock::now();
    sqlite3_exec(db, "BEGIN", nullptr, nullptr, nullptr);
    for (const daq::RawSample& x : v) {
      sqlite3_bind_int64(s, 1, x.seq);
      sqlite3_bind_int64(s, 2, static_cast<std::int64_t>(x.device_time_us));
      sqlite3_bind_int64(s, 3, x.host_time_ns);
      sqlite3_bind_int(s, 4, x.status);
      sqlite3_bind_int(s, 5, x.temperature_cC);
      sqlite3_bind_int(s, 6, x.channel_count);
      for (int c = 0; c < kChannels; ++c) sqlite3_bind_int(s, 7 + c, x.counts[static_cast<std::size_t>(c)]);
      if (sqlite3_step(s) != SQLITE_DONE) state.SkipWithError(sqlite3_errmsg(db));
      sqlite3_reset(s);
    }
    sqlite3_exec(db, "COMMIT", nullptr, nullptr, nullptr);
    state.SetIterationTime(std::chrono::duration<double>(Clock::now() - t0).count());
    sqlite3_finalize(s);
    sqlite3_close(db);
    state.counters["MB"] = static_cast<double>(fs::file_size(p)) / 1e6;
    remove_file(p);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * kSets));
}
BENCHMARK(BM_BareBulkInsert)->UseManualTime()->Iterations(1)->Repetitions(3)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab::rig

BENCHMARK_MAIN();
