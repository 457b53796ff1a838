#include "redlab/rig/sim_rig.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <mutex>
#include <sstream>
#include <system_error>
#include <thread>
#include <utility>

#include "redlab/daq/can_socket.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/fault_effects.hpp"
#include "redlab/rig/sim_rng.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {
namespace {

using Kind = SimRigError::Kind;

constexpr std::int64_t kNsPerS = 1'000'000'000;
constexpr std::int64_t kNsPerUs = 1'000;

/// derive_seed() stream of the rig seed that drives the table vibration (documented in
/// app/docs/sim.md; the board's units use stream 16, see rig/docs/sensor-models.md).
constexpr std::uint64_t kStreamVibration = 81;

/// Commands that may wait to be applied at once; results remembered for waiters.
constexpr std::size_t kQueueCapacity = 32;
constexpr std::size_t kResultSlots = 256;

/// The RTU relay stops polling a pty master whose slave is closed (POLLHUP) for this long.
constexpr int kRelayHupBackoff_ms = 50;

std::int64_t monotonic_ns() noexcept {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * kNsPerS + ts.tv_nsec;
}

void sleep_until_ns(std::int64_t t_ns) noexcept {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_ns / kNsPerS);
  ts.tv_nsec = static_cast<long>(t_ns % kNsPerS);
  while (::clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

std::string errno_text(int e) { return std::strerror(e); }

/// A pty pair in raw mode. The slave is closed again at once (the host opens it by path); the
/// master is non-blocking and close-on-exec.
struct Pty {
  int master{-1};
  std::string slave_path;
};

Pty open_raw_pty(const char* what) {
  termios raw{};
  ::cfmakeraw(&raw);
  int master = -1;
  int slave = -1;
  char name[128] = {};
  if (::openpty(&master, &slave, name, &raw, nullptr) != 0) {
    const int e = errno;
    throw SimRigError(Kind::kPty, std::string("simulated rig: cannot create a pseudo-terminal for the ") +
                                      what + ": " + errno_text(e) +
                                      ". Check /dev/ptmx and the limit in /proc/sys/kernel/pty/max.");
  }
  ::fcntl(master, F_SETFD, FD_CLOEXEC);
  ::fcntl(master, F_SETFL, ::fcntl(master, F_GETFL) | O_NONBLOCK);
  ::close(slave);
  return {master, name};
}

/// Smallest signed width that holds every code of every channel's ADC.
int bits_needed(const SensorBoardModel& board) {
  int bits = 2;
  for (int c = 0; c < board.channel_count(); ++c) {
    const Adc& adc = board.adc(c);
    while (bits < 32 && (adc.max_code() > (std::int64_t{1} << (bits - 1)) - 1 ||
                         adc.min_code() < -(std::int64_t{1} << (bits - 1)))) {
      ++bits;
    }
  }
  return bits;
}

[[noreturn]] void config_error(const std::string& what) {
  throw SimRigError(Kind::kConfig, "simulated rig: " + what);
}

}  // namespace

std::string_view to_string(SimCommandStatus status) {
  switch (status) {
    case SimCommandStatus::kOk:
      return "ok";
    case SimCommandStatus::kNoSensor:
      return "no such sensor";
    case SimCommandStatus::kBadValue:
      return "value refused";
    case SimCommandStatus::kQueueFull:
      return "too many commands pending (the streaming thread is stalled)";
    case SimCommandStatus::kTimeout:
      return "not applied in time (the streaming thread is stalled); it will apply later";
  }
  return "unknown status";
}

bool is_loopback_address(std::string_view address) {
  if (address == "localhost" || address == "::1") return true;
  in_addr a4{};
  const std::string text(address);
  if (::inet_pton(AF_INET, text.c_str(), &a4) == 1) {
    return (ntohl(a4.s_addr) >> 24U) == 127U;
  }
  in6_addr a6{};
  if (::inet_pton(AF_INET6, text.c_str(), &a6) == 1) {
    static const in6_addr loop = IN6ADDR_LOOPBACK_INIT;
    return std::memcmp(&a6, &loop, sizeof a6) == 0;
  }
  return false;
}

std::string sim_fault_text(const Fault& f) {
  switch (f.kind) {
    case FaultKind::kStuck:
      return "stuck";
    case FaultKind::kDead:
      return f.dead_level == DeadLevel::kZeroVolts ? "dead-zero" : "dead-rail";
    case FaultKind::kBiasStep:
      return "bias-step " + estimators::number_text(f.value);
    case FaultKind::kBiasRamp:
      return "bias-ramp " + estimators::number_text(f.value);
    case FaultKind::kNoiseIncrease:
      return "noise " + estimators::number_text(f.value);
    case FaultKind::kScaleChange:
      return "scale " + estimators::number_text(f.value);
    case FaultKind::kDropout:
      return "dropout " + estimators::number_text(f.value);
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------------

struct SimulatedRig::Impl {
  enum class CommandKind : std::uint8_t { kInject, kClearSensor, kClearAll, kNoise };
  struct Command {
    CommandKind kind{CommandKind::kClearAll};
    int sensor{0};
    Fault fault{};
    double factor{1.0};
    std::uint64_t ticket{0};
  };

  Impl(const SimRigConfig& c, const std::vector<SensorModel>& models, const SensorBoardConfig& bc)
      : config(c),
        board(c.block, models, bc),
        vibration_rng(derive_seed(c.seed, kStreamVibration)),
        sensor_noise(static_cast<std::size_t>(c.block.sensor_count()), -1.0),
        mirror(static_cast<std::size_t>(c.block.sensor_count())) {
    period_ns = static_cast<double>(kNsPerS) / c.rate_Hz;
  }

  const SimRigConfig& config;
  SensorBoardModel board;  // streaming thread only while running, else under `mutex`
  estimators::SimRng vibration_rng;
  double period_ns{0.0};

  // Links.
  Pty serial;
  std::unique_ptr<daq::CanSocket> can;
  /// Replaced by start() on the controlling thread, read by status() from any thread: the
  /// pointer changes only under server_mutex, and status() holds it while it uses the server.
  /// The streaming thread uses it without the lock: it runs only between a start() that has
  /// installed the server and the stop() that joins it.
  std::unique_ptr<TableServer> server;
  mutable std::mutex server_mutex;
  std::atomic<std::uint16_t> bound_port{0};  ///< the server's TCP port, for modbus_port()
  Pty rtu_server_end;  // the server opens this one's slave
  Pty rtu_host_end;    // the host opens this one's slave
  int relay_wake[2]{-1, -1};
  std::thread relay;
  bool link_made{false};

  // Streaming.
  std::thread streamer;
  std::atomic<bool> stop_requested{false};
  std::atomic<bool> running{false};
  std::atomic<std::uint64_t> sets_sent{0};
  std::atomic<std::uint64_t> sets_dropped{0};
  std::atomic<std::uint64_t> late_skips{0};
  std::atomic<std::uint64_t> sets_produced{0};  // deadlines handled so far (k)
  std::atomic<std::int64_t> start_ns{0};
  std::atomic<std::int64_t> stop_ns{0};
  // Partial pty frame waiting for room (streaming thread only).
  std::array<std::uint8_t, daq::serial::kMaxWireFrameSize> tail{};
  std::size_t tail_off{0};
  std::size_t tail_size{0};
  std::array<daq::CanFrame, daq::can::kMaxFramesPerSet> can_frames{};
  std::uint32_t last_table_steps{0};
  std::int64_t last_table_step_ns{0};
  // Streaming thread's view of the noise settings: a sensor's own noise-fault factor (< 0: none)
  // and the global factor.
  std::vector<double> sensor_noise;
  double noise_factor_applied{1.0};

  // Commands (guarded by mutex).
  mutable std::mutex mutex;
  std::condition_variable applied_cv;
  std::array<Command, kQueueCapacity> queue{};
  std::size_t queue_head{0};
  std::size_t queue_count{0};
  std::uint64_t next_ticket{1};
  std::uint64_t applied_ticket{0};
  std::array<std::uint32_t, kResultSlots> result_seq{};
  bool streaming{false};  // the streaming thread owns the board
  std::uint32_t idle_seq{0};  // next seq while not streaming
  // What the commands asked for, for status(): per sensor, per kind.
  struct SensorFaults {
    std::array<std::optional<Fault>, kFaultKindCount> by_kind{};
  };
  std::vector<SensorFaults> mirror;
  double noise_factor{1.0};

  void apply_noise(int sensor) {
    const double own = sensor_noise[static_cast<std::size_t>(sensor)];
    const double eff = combined_noise_factor(own, noise_factor_applied);  // fault_effects.hpp
    if (noise_nominal(own, noise_factor_applied)) {
      for (const int c : config.block.sensor(sensor).channels) board.clear_fault(c, FaultKind::kNoiseIncrease);
    } else {
      board.inject_sensor_fault(sensor, Fault::noise_increase(eff));
    }
  }

  void apply(const Command& cmd) {
    const int n = config.block.sensor_count();
    switch (cmd.kind) {
      case CommandKind::kInject:
        if (cmd.fault.kind == FaultKind::kNoiseIncrease) {
          sensor_noise[static_cast<std::size_t>(cmd.sensor)] = cmd.fault.value;
          apply_noise(cmd.sensor);
        } else {
          board.inject_sensor_fault(cmd.sensor, cmd.fault);
        }
        break;
      case CommandKind::kClearSensor:
        for (const int c : config.block.sensor(cmd.sensor).channels) board.clear_faults(c);
        sensor_noise[static_cast<std::size_t>(cmd.sensor)] = -1.0;
        apply_noise(cmd.sensor);
        break;
      case CommandKind::kClearAll:
        board.clear_all_faults();
        std::fill(sensor_noise.begin(), sensor_noise.end(), -1.0);
        for (int s = 0; s < n; ++s) apply_noise(s);
        break;
      case CommandKind::kNoise:
        noise_factor_applied = cmd.factor;
        for (int s = 0; s < n; ++s) apply_noise(s);
        break;
    }
  }

  /// Streaming thread, between two sets: applies what is queued; `seq` is the next set's number.
  void drain_commands(std::uint32_t seq) {
    std::unique_lock lock(mutex);
    if (queue_count == 0) return;
    while (queue_count > 0) {
      const Command& cmd = queue[queue_head];
      apply(cmd);
      result_seq[cmd.ticket % kResultSlots] = seq;
      applied_ticket = cmd.ticket;
      queue_head = (queue_head + 1) % kQueueCapacity;
      --queue_count;
    }
    lock.unlock();
    applied_cv.notify_all();
  }

  void update_mirror(const Command& cmd) {
    switch (cmd.kind) {
      case CommandKind::kInject:
        mirror[static_cast<std::size_t>(cmd.sensor)].by_kind[static_cast<std::size_t>(cmd.fault.kind)] = cmd.fault;
        break;
      case CommandKind::kClearSensor:
        mirror[static_cast<std::size_t>(cmd.sensor)] = {};
        break;
      case CommandKind::kClearAll:
        std::fill(mirror.begin(), mirror.end(), SensorFaults{});
        break;
      case CommandKind::kNoise:
        noise_factor = cmd.factor;
        break;
    }
  }

  SimCommandResult submit(Command cmd) {
    std::unique_lock lock(mutex);
    if (!streaming) {
      apply(cmd);
      update_mirror(cmd);
      return {SimCommandStatus::kOk, idle_seq};
    }
    if (queue_count == kQueueCapacity) return {SimCommandStatus::kQueueFull, 0};
    cmd.ticket = next_ticket++;
    queue[(queue_head + queue_count) % kQueueCapacity] = cmd;
    ++queue_count;
    update_mirror(cmd);
    const std::uint64_t ticket = cmd.ticket;
    if (!applied_cv.wait_for(lock, kSimCommandTimeout, [&] { return applied_ticket >= ticket || !streaming; })) {
      return {SimCommandStatus::kTimeout, 0};
    }
    return {SimCommandStatus::kOk, result_seq[ticket % kResultSlots]};
  }

  /// The table's attitude at `now_ns`: the model's angles advanced with its rates over the time
  /// since the model last stepped (at most one tick).
  TableAngles table_attitude(std::int64_t now_ns, bool& moving) {
    const TableStatus st = server->status();
    if (st.steps != last_table_steps) {
      last_table_steps = st.steps;
      last_table_step_ns = now_ns;
    }
    const double tick_s = std::chrono::duration<double>(config.table_tick).count();
    const double ahead_s =
        std::clamp(static_cast<double>(now_ns - last_table_step_ns) / static_cast<double>(kNsPerS), 0.0, tick_s);
    moving = st.moving;
    return {st.actual.roll_rad + st.rate.roll_rad_s * ahead_s, st.actual.pitch_rad + st.rate.pitch_rad_s * ahead_s};
  }

  /// Writes as much of the pending tail as the pty takes; true when nothing is left.
  bool flush_tail() noexcept {
    while (tail_off < tail_size) {
      const ssize_t n = ::write(serial.master, tail.data() + tail_off, tail_size - tail_off);
      if (n <= 0) return false;
      tail_off += static_cast<std::size_t>(n);
    }
    return true;
  }

  bool send_pty(const daq::RawSample& raw, daq::serial::SampleWidth width) noexcept {
    if (!flush_tail()) return false;
    const daq::serial::EncodeResult r = daq::serial::encode_frame(raw, width, tail);
    if (r.status != daq::serial::EncodeStatus::kOk) return false;
    tail_off = 0;
    tail_size = r.size;
    const ssize_t n = ::write(serial.master, tail.data(), tail_size);
    if (n <= 0) {
      tail_size = 0;  // nothing went out: the set is dropped whole
      return false;
    }
    tail_off = static_cast<std::size_t>(n);
    flush_tail();  // the rest goes before the next set
    return true;
  }

  bool send_can(const daq::RawSample& raw, daq::can::CanWidth width) noexcept {
    const daq::can::CanEncodeResult r = daq::can::encode_set(raw, width, config.can_base_id, can_frames);
    if (r.status != daq::can::CanEncodeStatus::kOk) return false;
    for (std::size_t i = 0; i < r.frames; ++i) {
      if (can->send(can_frames[i], std::chrono::milliseconds{0}) != daq::IoStatus::kOk) return false;
    }
    return true;
  }

  void stream(daq::serial::SampleWidth serial_width, daq::can::CanWidth can_width) noexcept {
    const std::int64_t t0 = monotonic_ns();
    start_ns.store(t0);
    if (config.link == SimLinkKind::kPty) {
      // The spec's leading delimiter: the host's first frame is not taken for a tail.
      const std::uint8_t zero = 0;
      [[maybe_unused]] const ssize_t n = ::write(serial.master, &zero, 1);
    }
    const auto late_limit_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(kMaxLateness).count();
    std::uint64_t k = 0;
    std::int64_t previous_deadline = t0 - static_cast<std::int64_t>(std::llround(period_ns));
    daq::RawSample raw{};
    while (!stop_requested.load(std::memory_order_acquire)) {
      std::int64_t deadline = t0 + static_cast<std::int64_t>(std::llround(static_cast<double>(k) * period_ns));
      sleep_until_ns(deadline);
      if (stop_requested.load(std::memory_order_acquire)) break;
      std::int64_t now = monotonic_ns();
      if (now - deadline > late_limit_ns) {
        const auto k_now = static_cast<std::uint64_t>(static_cast<double>(now - t0) / period_ns);
        late_skips.fetch_add(k_now - k, std::memory_order_relaxed);
        k = k_now;
        deadline = t0 + static_cast<std::int64_t>(std::llround(static_cast<double>(k) * period_ns));
      }
      const auto seq = static_cast<std::uint32_t>(k);
      drain_commands(seq);

      bool moving = false;
      const TableAngles angles = table_attitude(now, moving);
      Vec3 f_inB = static_specific_force_inB(angles, config.R_BtoT, config.table_offsets);
      if (moving && config.vibration_rms_mps2 > 0.0) {
        const double x = vibration_rng.normal();
        const double y = vibration_rng.normal();
        const double z = vibration_rng.normal();
        f_inB += config.vibration_rms_mps2 * Vec3(x, y, z);
      }
      const double dt_s = static_cast<double>(deadline - previous_deadline) / static_cast<double>(kNsPerS);
      previous_deadline = deadline;
      bool sent = false;
      if (board.sample(f_inB, config.temperature_degC, dt_s, raw) == SampleStatus::kOk) {
        raw.seq = seq;
        raw.device_time_us = static_cast<std::uint64_t>((deadline - t0) / kNsPerUs);
        raw.host_time_ns = 0;
        sent = config.link == SimLinkKind::kPty ? send_pty(raw, serial_width) : send_can(raw, can_width);
      }
      (sent ? sets_sent : sets_dropped).fetch_add(1, std::memory_order_relaxed);
      ++k;
      sets_produced.store(k, std::memory_order_relaxed);
    }
    stop_ns.store(monotonic_ns());
  }

  void relay_loop() noexcept {
    const std::array<int, 2> masters{rtu_server_end.master, rtu_host_end.master};
    std::array<std::int64_t, 2> hup_until{0, 0};
    std::array<std::uint8_t, 512> buf{};
    for (;;) {
      const std::int64_t now = monotonic_ns();
      std::array<pollfd, 3> p{};
      p[0] = {relay_wake[0], POLLIN, 0};
      for (std::size_t i = 0; i < 2; ++i) {
        p[i + 1] = {now >= hup_until[i] ? masters[i] : -1, POLLIN, 0};
      }
      if (::poll(p.data(), p.size(), kRelayHupBackoff_ms) < 0 && errno != EINTR) return;
      if ((p[0].revents & POLLIN) != 0) return;
      for (std::size_t i = 0; i < 2; ++i) {
        if ((p[i + 1].revents & POLLIN) != 0) {
          const ssize_t n = ::read(masters[i], buf.data(), buf.size());
          if (n > 0) {
            // A Modbus frame is short and the other side reads it at once; if it cannot take it
            // (nobody has the slave open), the bytes are lost as on an unplugged cable.
            [[maybe_unused]] const ssize_t w = ::write(masters[1 - i], buf.data(), static_cast<std::size_t>(n));
          }
        } else if ((p[i + 1].revents & (POLLHUP | POLLERR)) != 0) {
          hup_until[i] = monotonic_ns() + std::int64_t{kRelayHupBackoff_ms} * 1'000'000;
        }
      }
    }
  }

  void close_links() noexcept {
    for (Pty* p : {&serial, &rtu_server_end, &rtu_host_end}) {
      if (p->master >= 0) ::close(p->master);
      p->master = -1;
    }
    for (int& fd : relay_wake) {
      if (fd >= 0) ::close(fd);
      fd = -1;
    }
    if (can) can->close();
    can.reset();
  }
};

// ---------------------------------------------------------------------------------------------

SimulatedRig::SimulatedRig(SimRigConfig config) : config_(std::move(config)) {
  const SimRigConfig& c = config_;
  if (!(c.rate_Hz >= kSimMinRate_Hz && c.rate_Hz <= kSimMaxRate_Hz)) {
    config_error("rate " + estimators::number_text(c.rate_Hz) + " Hz is out of range: use " +
                 estimators::number_text(kSimMinRate_Hz) + " to " + estimators::number_text(kSimMaxRate_Hz) + " Hz");
  }
  if (!std::isfinite(c.temperature_degC)) config_error("temperature_degC is not a finite number");
  if (!(std::isfinite(c.vibration_rms_mps2) && c.vibration_rms_mps2 >= 0.0)) {
    config_error("vibration_rms_mps2 = " + estimators::number_text(c.vibration_rms_mps2) +
                 " m/s²: give a finite value >= 0");
  }
  if (c.table_tick <= std::chrono::milliseconds{0}) config_error("table_tick must be positive");
  if (c.modbus_address.empty() && !c.modbus_rtu) {
    config_error("no Modbus link: give a TCP listening address, or enable RTU");
  }
  if (c.link == SimLinkKind::kCan) {
    if (c.can_interface.empty()) config_error("the CAN link needs an interface name (e.g. can0, vcan0)");
    if (!daq::can::is_valid_base_id(c.can_base_id)) {
      std::ostringstream os;
      os << "CAN base id 0x" << std::hex << c.can_base_id
         << " is not usable: give a multiple of 0x10 up to 0x7F0 (the board takes 16 identifiers)";
      config_error(os.str());
    }
    if (!c.serial_link.empty()) config_error("a serial link path is only used with the pty link, not with CAN");
  }
  for (const double a : {c.table_offsets.roll_rad, c.table_offsets.pitch_rad}) {
    if (!std::isfinite(a) || std::abs(a) > kMaxSimTableOffset_rad) {
      config_error("a table offset of " + estimators::number_text(a * kRadToDeg) +
                   "° is out of range; give at most ±10° (a table's base tilt is a fraction of a degree)");
    }
  }
  try {
    check_rotation(c.R_BtoT, "simulated rig: mounting rotation R_BtoT");
    c.table.validate();
  } catch (const std::invalid_argument& e) {
    throw SimRigError(Kind::kConfig, e.what());
  }
  models_ = c.models.empty() ? std::vector<SensorModel>(static_cast<std::size_t>(c.block.sensor_count()),
                                                         SensorModel::kAdxl203)
                             : c.models;
  board_config_ = c.unit_spread ? c.board : without_unit_spread(c.board);
  board_config_.seed = c.seed;
  try {
    impl_ = std::make_unique<Impl>(config_, models_, board_config_);
  } catch (const std::invalid_argument& e) {
    throw SimRigError(Kind::kConfig, e.what());
  }
  for (int ch = 0; ch < impl_->board.channel_count(); ++ch) {
    conversions_.push_back(impl_->board.nominal_conversion(ch));
  }
  const int bits = bits_needed(impl_->board);
  serial_width_ = bits <= 16 ? daq::serial::SampleWidth::k16
                  : bits <= 24 ? daq::serial::SampleWidth::k24
                               : daq::serial::SampleWidth::k32;
  if (c.link == SimLinkKind::kCan && bits > 24) {
    config_error("the board's ADC codes need " + std::to_string(bits) +
                 " bits, more than the CAN mapping's 24: use the pty link");
  }
  can_width_ = bits <= 16 ? daq::can::CanWidth::k16 : daq::can::CanWidth::k24;
}

SimulatedRig::~SimulatedRig() { stop(); }

NominalConversion SimulatedRig::nominal_conversion(int channel) const {
  return conversions_.at(static_cast<std::size_t>(channel));
}

void SimulatedRig::start() {
  Impl& s = *impl_;
  if (s.running.load()) return;
  std::unique_ptr<TableServer> fresh;  // this run's table server, installed once it runs
  try {
    if (config_.link == SimLinkKind::kPty) {
      s.serial = open_raw_pty("sensor board");
      serial_device_ = s.serial.slave_path;
      if (!config_.serial_link.empty()) {
        const std::filesystem::path& link = config_.serial_link;
        std::error_code ec;
        const auto st = std::filesystem::symlink_status(link, ec);
        if (std::filesystem::exists(st) && !std::filesystem::is_symlink(st)) {
          throw SimRigError(Kind::kLink, "simulated rig: " + link.string() +
                                             " exists and is not a symbolic link; remove it or choose "
                                             "another link path");
        }
        // Re-point atomically, as udev does, so a host never sees the path missing mid-way.
        const std::filesystem::path tmp = link.string() + ".tmp" + std::to_string(::getpid());
        std::filesystem::remove(tmp, ec);
        std::filesystem::create_symlink(serial_device_, tmp, ec);
        if (!ec) std::filesystem::rename(tmp, link, ec);
        if (ec) {
          std::filesystem::remove(tmp);
          throw SimRigError(Kind::kLink, "simulated rig: cannot make the link " + link.string() + " -> " +
                                             serial_device_ + ": " + ec.message() +
                                             ". Check that the directory exists and is writable.");
        }
        s.link_made = true;
      }
    } else {
      daq::CanConfig cc;
      cc.interface = config_.can_interface;
      // The board only sends: receive its own identifiers at most, and no error frames.
      cc.filters = {daq::CanFilter{config_.can_base_id, 0x7F0U, false, false}};
      cc.error_mask = 0;
      s.can = std::make_unique<daq::CanSocket>(cc);
      daq::Error e = s.can->open();
      if (e.ok()) e = s.can->start();
      if (!e.ok()) throw SimRigError(Kind::kCan, "simulated rig: " + e.message);
    }

    TableServerConfig tc;
    tc.tcp_address = config_.modbus_address;
    tc.tcp_port = config_.modbus_port;
    tc.tick = config_.table_tick;
    tc.model = config_.table;
    if (config_.modbus_rtu) {
      s.rtu_server_end = open_raw_pty("Modbus RTU (server end)");
      s.rtu_host_end = open_raw_pty("Modbus RTU (host end)");
      rtu_device_ = s.rtu_host_end.slave_path;
      tc.rtu = TableServerRtu{s.rtu_server_end.slave_path};
      if (::pipe2(s.relay_wake, O_CLOEXEC | O_NONBLOCK) != 0) {
        throw SimRigError(Kind::kPty, "simulated rig: cannot create the RTU relay's wake-up pipe: " +
                                          errno_text(errno) + ". Check the process's file descriptor limit.");
      }
    }
    fresh = std::make_unique<TableServer>(tc);
    try {
      fresh->start();
    } catch (const TableServerError& e) {
      throw SimRigError(Kind::kModbus, e.what());
    }
  } catch (...) {
    if (fresh) fresh->stop();
    std::unique_ptr<TableServer> previous;
    {
      const std::lock_guard lock(s.server_mutex);
      previous = std::move(s.server);  // as before the first start(): no table
    }
    s.bound_port.store(0);
    s.close_links();
    if (s.link_made) {
      std::error_code ec;
      std::filesystem::remove(config_.serial_link, ec);
      s.link_made = false;
    }
    serial_device_.clear();
    rtu_device_.clear();
    throw;
  }

  {
    // The previous run's server (stopped) is destroyed after the lock is released, so status()
    // never waits for its destructor and never sees it half destroyed.
    std::unique_ptr<TableServer> previous;
    const std::lock_guard lock(s.server_mutex);
    previous = std::exchange(s.server, std::move(fresh));
    s.bound_port.store(s.server->tcp_port());
  }
  if (config_.modbus_rtu) s.relay = std::thread([&s] { s.relay_loop(); });
  s.stop_requested.store(false);
  s.sets_sent.store(0);
  s.sets_dropped.store(0);
  s.late_skips.store(0);
  s.sets_produced.store(0);
  s.tail_off = s.tail_size = 0;
  {
    std::lock_guard lock(s.mutex);
    s.streaming = true;
  }
  s.running.store(true);
  s.streamer = std::thread([&s, sw = serial_width_, cw = can_width_] { s.stream(sw, cw); });
}

void SimulatedRig::stop() noexcept {
  Impl& s = *impl_;
  if (!s.running.load()) return;
  s.stop_requested.store(true, std::memory_order_release);
  if (s.streamer.joinable()) s.streamer.join();
  {
    std::lock_guard lock(s.mutex);
    // Commands queued after the last set: apply them so the mirror and the board agree.
    const auto seq_now = static_cast<std::uint32_t>(s.sets_produced.load());
    while (s.queue_count > 0) {
      s.apply(s.queue[s.queue_head]);
      s.applied_ticket = s.queue[s.queue_head].ticket;
      s.result_seq[s.applied_ticket % kResultSlots] = seq_now;
      s.queue_head = (s.queue_head + 1) % kQueueCapacity;
      --s.queue_count;
    }
    s.streaming = false;
    s.idle_seq = seq_now;
  }
  s.applied_cv.notify_all();
  if (s.relay.joinable()) {
    const char byte = 1;
    [[maybe_unused]] const ssize_t n = ::write(s.relay_wake[1], &byte, 1);
    s.relay.join();
  }
  // Closing the master is the unplug the host sees; the link goes first so that a host
  // retrying the path finds nothing rather than a dead pty.
  if (s.link_made) {
    std::error_code ec;
    if (std::filesystem::read_symlink(config_.serial_link, ec) == serial_device_) {
      std::filesystem::remove(config_.serial_link, ec);
    }
    s.link_made = false;
  }
  s.close_links();
  if (s.server) s.server->stop();
  s.running.store(false);
}

bool SimulatedRig::running() const noexcept { return impl_->running.load(); }

std::uint16_t SimulatedRig::modbus_port() const noexcept { return impl_->bound_port.load(); }

TableServer& SimulatedRig::table() {
  const std::lock_guard lock(impl_->server_mutex);
  if (!impl_->server) throw std::logic_error("SimulatedRig::table() called before start()");
  return *impl_->server;
}

SimCommandResult SimulatedRig::inject_fault(int sensor, const Fault& fault) {
  if (sensor < 0 || sensor >= config_.block.sensor_count()) return {SimCommandStatus::kNoSensor, 0};
  if (!ChannelFaults::valid(fault)) return {SimCommandStatus::kBadValue, 0};
  Impl::Command cmd;
  cmd.kind = Impl::CommandKind::kInject;
  cmd.sensor = sensor;
  cmd.fault = fault;
  return impl_->submit(cmd);
}

SimCommandResult SimulatedRig::clear_faults(int sensor) {
  if (sensor < 0 || sensor >= config_.block.sensor_count()) return {SimCommandStatus::kNoSensor, 0};
  Impl::Command cmd;
  cmd.kind = Impl::CommandKind::kClearSensor;
  cmd.sensor = sensor;
  return impl_->submit(cmd);
}

SimCommandResult SimulatedRig::clear_all_faults() {
  Impl::Command cmd;
  cmd.kind = Impl::CommandKind::kClearAll;
  return impl_->submit(cmd);
}

SimCommandResult SimulatedRig::set_noise_factor(double factor) {
  if (!(std::isfinite(factor) && factor >= 0.0)) return {SimCommandStatus::kBadValue, 0};
  Impl::Command cmd;
  cmd.kind = Impl::CommandKind::kNoise;
  cmd.factor = factor;
  return impl_->submit(cmd);
}

SimRigStatus SimulatedRig::status() const {
  const Impl& s = *impl_;
  SimRigStatus out;
  out.running = s.running.load();
  out.sets_sent = s.sets_sent.load();
  out.sets_dropped = s.sets_dropped.load();
  out.late_skips = s.late_skips.load();
  const std::uint64_t k = s.sets_produced.load();
  out.next_seq = static_cast<std::uint32_t>(k);
  out.rate_Hz = config_.rate_Hz;
  const std::int64_t t0 = s.start_ns.load();
  if (t0 != 0) {
    const std::int64_t t1 = out.running ? monotonic_ns() : s.stop_ns.load();
    out.elapsed_s = static_cast<double>(t1 - t0) / static_cast<double>(kNsPerS);
    if (out.elapsed_s > 0.0) out.measured_rate_Hz = static_cast<double>(k) / out.elapsed_s;
  }
  {
    const std::lock_guard server_lock(s.server_mutex);
    if (s.server) out.table = s.server->status();
  }
  std::lock_guard lock(s.mutex);
  out.noise_factor = s.noise_factor;
  for (std::size_t sensor = 0; sensor < s.mirror.size(); ++sensor) {
    for (const auto& f : s.mirror[sensor].by_kind) {
      if (f) out.faults.push_back({static_cast<int>(sensor), *f});
    }
  }
  return out;
}

}  // namespace redlab::rig
