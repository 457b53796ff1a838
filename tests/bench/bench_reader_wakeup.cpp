// Wake-up latency of the live pipeline's real reader thread (LivePipeline + SerialSampleSource on
// a pty, as `redlab run` reads the simulated rig), idle and under load, at normal priority and
// under SCHED_FIFO:
//   a writer thread stands for the board: every 0.5 ms (2 kHz) it takes the time t_w, encodes a
//   frame of the n4-octa board stamped device_time_us = t_w and writes it to the pty's master
//   (non-blocking: a full pty drops the frame whole, as the simulated rig does). It runs under
//   SCHED_FIFO 20 where permitted, so that it keeps the board's pace whatever the load;
//   the reader wakes in poll(), reads, and stamps the set's host_time_ns right after read()
//   returned (SerialSampleSource::read); the processing thread files it by sequence number;
//   wake-up latency = host_time_ns − t_w, per set.
// Each case (hog: 0 idle, 1 one busy thread per core started here; rt: 0 SCHED_OTHER, 1
// Config::realtime_reader) first measures the baseline, idle at normal priority, for
// kBaselineSets, then the case for kCaseSets, in the same run. Counters: p50, p99 and max of
// both (µs), the ratios case/baseline, the sets lost, the reader's own lag figure
// (ReaderTiming::lag_max_us, which should match max − min of the measured latencies) and
// whether it got SCHED_FIFO. BM_PtyCapacity reports how many bytes a pty holds before its writer
// gets EAGAIN and how long that lasts at 2 kHz: the buffer a late reader has.

#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <pty.h>
#include <sched.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/daq/serial_codec.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab {
namespace {

constexpr std::int64_t kPeriod_ns = 500'000;  // 2 kHz, the fastest rate `redlab run` offers
constexpr int kBaselineSets = 2'000;          // 1 s
constexpr int kCaseSets = 6'000;              // 3 s

/// A raw pty pair; both ends close on destruction.
struct WakeupPty {
  int master{-1};
  int slave{-1};
  std::string slave_path;
  WakeupPty() {
    termios raw{};
    ::cfmakeraw(&raw);
    std::array<char, 128> name{};
    if (::openpty(&master, &slave, name.data(), &raw, nullptr) == 0) slave_path = name.data();
  }
  ~WakeupPty() {
    if (master >= 0) ::close(master);
    if (slave >= 0) ::close(slave);
  }
  WakeupPty(const WakeupPty&) = delete;
  WakeupPty& operator=(const WakeupPty&) = delete;
};

/// One busy thread per core, at normal priority, until destroyed.
class CpuHog {
 public:
  explicit CpuHog(bool on) {
    if (!on) return;
    const unsigned n = std::max(1U, std::thread::hardware_concurrency());
    for (unsigned i = 0; i < n; ++i) {
      threads_.emplace_back([this] {
        std::uint64_t spins = 0;
        while (!stop_.load(std::memory_order_relaxed)) benchmark::DoNotOptimize(++spins);
      });
    }
  }
  ~CpuHog() {
    stop_.store(true);
    for (std::thread& t : threads_) t.join();
  }
  CpuHog(const CpuHog&) = delete;
  CpuHog& operator=(const CpuHog&) = delete;

 private:
  std::atomic<bool> stop_{false};
  std::vector<std::thread> threads_;
};

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

struct WakeupFigures {
  double p50_us{0.0};
  double p99_us{0.0};
  double max_us{0.0};
  double min_us{0.0};
  std::uint64_t lost{0};
  std::uint64_t reader_lag_max_us{0};
  bool reader_realtime{false};
  bool writer_realtime{false};
  std::string error;
};

/// Streams `sets` frames at 2 kHz through a fresh pipeline and returns the wake-up latencies.
WakeupFigures measure(int sets, bool realtime) {
  WakeupFigures out;
  const estimators::Block block = estimators::make_preset("n4-octa");
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()),
                                             rig::SensorModel::kAdxl203);
  rig::SensorBoardModel board(block, models);
  daq::RawSample sample;
  (void)board.sample(Vec3(1.5, -1.0, 9.6), 25.0, 0.0005, sample);

  WakeupPty pty;
  ::close(pty.slave);
  pty.slave = -1;
  const int fl = ::fcntl(pty.master, F_GETFL);
  ::fcntl(pty.master, F_SETFL, fl | O_NONBLOCK);

  std::vector<std::int64_t> written(static_cast<std::size_t>(sets), 0);
  std::vector<std::int64_t> woke(static_cast<std::size_t>(sets), 0);
  rig::LivePipeline::Config cfg(block, rig::nominal_conversions(block, models), rig::nominal_channel_noise(block, models));
  cfg.nominal_sample_period_s = 0.0005;
  cfg.realtime_reader = realtime;
  cfg.on_snapshot = [&woke](const rig::PipelineSnapshot& s) {  // processing thread; read after stop()
    if (s.raw.seq < woke.size()) woke[s.raw.seq] = s.raw.host_time_ns;
  };
  rig::LivePipeline pipe(std::move(cfg), std::make_unique<rig::SerialSampleSource>(
                                             daq::SerialConfig{.path = pty.slave_path, .baud = 921'600}));
  if (const daq::Error e = pipe.start(); !e.ok()) {
    out.error = e.message;
    return out;
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(50));  // the reader is in poll()

  std::atomic<bool> writer_rt{false};
  std::thread writer([&] {
    sched_param p{};
    p.sched_priority = 20;
    writer_rt.store(::pthread_setschedparam(::pthread_self(), SCHED_FIFO, &p) == 0);
    const std::uint8_t zero = 0;
    [[maybe_unused]] const ssize_t z = ::write(pty.master, &zero, 1);
    std::array<std::uint8_t, daq::serial::kMaxWireFrameSize> buf{};
    daq::RawSample s = sample;
    const std::int64_t t0 = rig::monotonic_now_ns() + 10 * kPeriod_ns;
    for (int k = 0; k < sets; ++k) {
      const std::int64_t deadline = t0 + k * kPeriod_ns;
      const timespec ts{static_cast<time_t>(deadline / 1'000'000'000), static_cast<long>(deadline % 1'000'000'000)};
      while (::clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) != 0) {
      }
      const std::int64_t t_w = rig::monotonic_now_ns();
      s.seq = static_cast<std::uint32_t>(k);
      s.device_time_us = static_cast<std::uint64_t>(t_w / 1000);
      const auto r = daq::serial::encode_frame(s, daq::serial::SampleWidth::k24, buf);
      const ssize_t n = ::write(pty.master, buf.data(), r.size);
      if (n == static_cast<ssize_t>(r.size)) {
        written[static_cast<std::size_t>(k)] = t_w;
      } else if (n > 0) {  // a partial frame: finish it (the decoder would count it damaged)
        std::size_t done = static_cast<std::size_t>(n);
        while (done < r.size) {
          const ssize_t m = ::write(pty.master, buf.data() + done, r.size - done);
          if (m > 0) {
            done += static_cast<std::size_t>(m);
          } else {
            pollfd room{pty.master, POLLOUT, 0};
            (void)::poll(&room, 1, 100);
          }
        }
      }
    }
  });
  writer.join();
  // Wait until every frame that went out whole is processed (bounded: a damaged one never is).
  const auto sent = static_cast<std::uint64_t>(
      std::count_if(written.begin(), written.end(), [](std::int64_t t) { return t > 0; }));
  const std::int64_t give_up = rig::monotonic_now_ns() + 5'000'000'000;
  while (pipe.link_stats().sets_processed < sent && rig::monotonic_now_ns() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  pipe.stop();

  std::vector<double> lat_us;
  lat_us.reserve(static_cast<std::size_t>(sets));
  for (std::size_t k = 0; k < written.size(); ++k) {
    if (written[k] > 0 && woke[k] > 0) lat_us.push_back(static_cast<double>(woke[k] - written[k]) * 1e-3);
  }
  out.p50_us = percentile(lat_us, 0.50);
  out.p99_us = percentile(lat_us, 0.99);
  out.max_us = lat_us.empty() ? 0.0 : *std::max_element(lat_us.begin(), lat_us.end());
  out.min_us = lat_us.empty() ? 0.0 : *std::min_element(lat_us.begin(), lat_us.end());
  const rig::LinkStats l = pipe.link_stats();
  out.lost = static_cast<std::uint64_t>(sets) - std::min<std::uint64_t>(l.sets_processed, sets);
  const rig::ReaderTiming t = pipe.reader_timing();
  out.reader_lag_max_us = t.lag_max_us;
  out.reader_realtime = t.scheduling.policy == SCHED_FIFO;
  out.writer_realtime = writer_rt.load();
  return out;
}

void BM_ReaderWakeupLatency(benchmark::State& state) {
  const bool hog = state.range(0) != 0;
  const bool realtime = state.range(1) != 0;
  WakeupFigures base;
  WakeupFigures run;
  for (auto _ : state) {
    base = measure(kBaselineSets, false);
    if (!base.error.empty()) {
      state.SkipWithError(base.error.c_str());
      return;
    }
    const CpuHog load(hog);
    run = measure(kCaseSets, realtime);
    if (!run.error.empty()) {
      state.SkipWithError(run.error.c_str());
      return;
    }
  }
  state.counters["p50_us"] = run.p50_us;
  state.counters["p99_us"] = run.p99_us;
  state.counters["max_us"] = run.max_us;
  state.counters["base_p50_us"] = base.p50_us;
  state.counters["base_p99_us"] = base.p99_us;
  state.counters["base_max_us"] = base.max_us;
  state.counters["ratio_p99"] = base.p99_us > 0 ? run.p99_us / base.p99_us : 0.0;
  state.counters["ratio_max"] = base.max_us > 0 ? run.max_us / base.max_us : 0.0;
  state.counters["lost"] = static_cast<double>(run.lost);
  state.counters["reader_lag_max_us"] = static_cast<double>(run.reader_lag_max_us);
  state.counters["max_minus_min_us"] = run.max_us - run.min_us;
  state.counters["reader_fifo"] = run.reader_realtime ? 1.0 : 0.0;
  state.counters["writer_fifo"] = run.writer_realtime ? 1.0 : 0.0;
  state.SetLabel(std::string(hog ? "hog" : "idle") + (realtime ? " realtime" : " normal"));
}
BENCHMARK(BM_ReaderWakeupLatency)
    ->ArgNames({"hog", "rt"})
    ->Args({0, 0})
    ->Args({0, 1})
    ->Args({1, 0})
    ->Args({1, 1})
    ->Iterations(1)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

/// Bytes a raw pty takes before its writer gets EAGAIN with nobody reading, the largest single
/// read() from its slave, and the time the whole buffer lasts at 2 kHz of n4-octa frames.
void BM_PtyCapacity(benchmark::State& state) {
  std::size_t capacity = 0;
  std::size_t largest_read = 0;
  std::size_t frame_bytes = 0;
  for (auto _ : state) {
    const estimators::Block block = estimators::make_preset("n4-octa");
    const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()),
                                               rig::SensorModel::kAdxl203);
    rig::SensorBoardModel board(block, models);
    daq::RawSample s;
    (void)board.sample(Vec3(0.0, 0.0, 9.8), 25.0, 0.0005, s);
    std::array<std::uint8_t, daq::serial::kMaxWireFrameSize> buf{};
    frame_bytes = daq::serial::encode_frame(s, daq::serial::SampleWidth::k24, buf).size;

    WakeupPty pty;
    ::fcntl(pty.master, F_SETFL, ::fcntl(pty.master, F_GETFL) | O_NONBLOCK);
    ::fcntl(pty.slave, F_SETFL, ::fcntl(pty.slave, F_GETFL) | O_NONBLOCK);
    capacity = 0;
    for (;;) {
      const ssize_t n = ::write(pty.master, buf.data(), frame_bytes);
      if (n <= 0) break;
      capacity += static_cast<std::size_t>(n);
    }
    std::vector<std::uint8_t> rx(1 << 20);
    largest_read = 0;
    for (;;) {
      const ssize_t n = ::read(pty.slave, rx.data(), rx.size());
      if (n <= 0) break;
      largest_read = std::max(largest_read, static_cast<std::size_t>(n));
    }
  }
  const double bytes_per_s = static_cast<double>(frame_bytes) * 1e9 / static_cast<double>(kPeriod_ns);
  state.counters["pty_capacity_bytes"] = static_cast<double>(capacity);
  state.counters["largest_read_bytes"] = static_cast<double>(largest_read);
  state.counters["frame_bytes"] = static_cast<double>(frame_bytes);
  state.counters["capacity_ms_at_2kHz"] = static_cast<double>(capacity) / bytes_per_s * 1e3;
}
BENCHMARK(BM_PtyCapacity)->Iterations(1)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab

BENCHMARK_MAIN();
