// `redlab sim`: argument handling, the stdout contract and the stdin control protocol of the
// simulated rig. The rig itself is redlab::rig::SimulatedRig (rig/); the options, output lines
// and commands are specified in app/docs/sim.md.
#include <poll.h>
#include <signal.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sim_calibration.hpp"
#include "redlab/rig/sim_rig.hpp"

namespace redlab::app {
namespace {

/// Longest command line accepted on stdin (bytes, newline excluded).
constexpr std::size_t kMaxCommandLine = 1024;

struct SimArgs {
  std::string block{"n4-octa"};
  double rate_Hz{500.0};
  std::uint64_t seed{1};
  std::string can;
  std::string can_base_id{"0x100"};
  int modbus_port{1502};
  std::string bind{"127.0.0.1"};
  bool rtu{false};
  std::string link;
  bool unit_spread{false};
  bool describe_units{false};
  double table_speed_deg_s{0.0};  ///< 0: the simulated table's default top speed
  std::vector<double> table_tilt_deg;  ///< empty, or the table's offsets (roll, pitch) in degrees
};

using estimators::number_text;

std::uint32_t parse_base_id(const std::string& text) {
  std::uint32_t value = 0;
  std::string_view t = text;
  int base = 10;
  if (t.size() > 2 && t[0] == '0' && (t[1] == 'x' || t[1] == 'X')) {
    t.remove_prefix(2);
    base = 16;
  }
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), value, base);
  if (ec != std::errc{} || end != t.data() + t.size() || !daq::can::is_valid_base_id(value)) {
    throw UsageError(fmt::format("--can-base-id {} is not usable: give a multiple of 0x10 from 0x000 to 0x7F0 "
                                 "(the board takes 16 identifiers), e.g. 0x100",
                                 text));
  }
  return value;
}

}  // namespace

estimators::TableOffsets table_tilt(const std::vector<double>& degrees) {
  const double limit_deg = rig::kMaxSimTableOffset_rad * kRadToDeg;
  if (degrees.size() != 2) {
    throw UsageError(fmt::format("--table-tilt takes two angles in degrees, ROLL,PITCH (e.g. 0.3,-0.2); {} given",
                                 degrees.size()));
  }
  for (const double d : degrees) {
    if (!std::isfinite(d) || std::abs(d) > limit_deg) {
      throw UsageError(fmt::format("--table-tilt {} is out of range; give each angle within ±{}° (a table's base is off "
                                   "level by a fraction of a degree)",
                                   number_text(d), number_text(limit_deg)));
    }
  }
  return {degrees[0] * kDegToRad, degrees[1] * kDegToRad};
}

namespace {

rig::SimRigConfig make_config(const SimArgs& a) {
  if (!(a.rate_Hz >= rig::kSimMinRate_Hz && a.rate_Hz <= rig::kSimMaxRate_Hz)) {
    throw UsageError(fmt::format("--rate {} is out of range {}..{} (Hz)", number_text(a.rate_Hz), number_text(rig::kSimMinRate_Hz),
                                 number_text(rig::kSimMaxRate_Hz)));
  }
  if (a.modbus_port < 0 || a.modbus_port > 65535) {
    throw UsageError(fmt::format("--modbus-port {} is out of range 0..65535 (0 picks a free port)", a.modbus_port));
  }
  if (a.bind.empty()) throw UsageError("--bind needs a numeric address such as 127.0.0.1");
  if (!a.can.empty() && !a.link.empty()) {
    throw UsageError("--link names the serial pty; it cannot be used with --can");
  }
  rig::SimRigConfig c;
  c.block = rig::resolve_block(a.block);  // a bad spec or block file: usage (2)
  c.rate_Hz = a.rate_Hz;
  c.seed = a.seed;
  c.unit_spread = a.unit_spread;
  c.modbus_address = a.bind;
  c.modbus_port = static_cast<std::uint16_t>(a.modbus_port);
  c.modbus_rtu = a.rtu;
  if (!a.can.empty()) {
    c.link = rig::SimLinkKind::kCan;
    c.can_interface = a.can;
    c.can_base_id = parse_base_id(a.can_base_id);
  }
  c.serial_link = a.link;
  if (a.table_speed_deg_s != 0.0) {
    if (!(a.table_speed_deg_s > 0.0) || a.table_speed_deg_s > 600.0) {
      throw UsageError(fmt::format("--table-speed {} is out of range; give the table's top speed in °/s, above 0 and "
                                   "at most 600 (the speed register's reach)",
                                   number_text(a.table_speed_deg_s)));
    }
    c.table.limits.max_speed_rad_s = a.table_speed_deg_s * kDegToRad;
    c.table.home_speed_rad_s = std::min(c.table.home_speed_rad_s, c.table.limits.max_speed_rad_s);
  }
  if (!a.table_tilt_deg.empty()) c.table_offsets = table_tilt(a.table_tilt_deg);
  return c;
}

// ---------------------------------------------------------------- --describe-units

std::string vec_text(const Vec3& v) {
  return fmt::format("[{}, {}, {}]", number_text(v.x()), number_text(v.y()), number_text(v.z()));
}

/// The simulated units' true parameters, in the calibration file's field names
/// (rig/docs/calibration-file.md): what a perfect calibration of this rig would find.
void describe_units(const SimArgs& a) {
  const rig::SimRigConfig config = make_config(a);
  const estimators::Block& block = config.block;
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()), rig::SensorModel::kAdxl203);
  // With --unit-spread the simulator's twin (sim_truth_calibration); without it every unit is at
  // its datasheet typical values, so the nominal conversion and axes are the truth.
  std::vector<rig::NominalConversion> conversion;
  std::vector<Vec3> axes;
  VecN variance_mps2(block.channel_count());
  if (a.unit_spread) {
    const rig::SimTruthCalibration truth = rig::sim_truth_calibration(block, models, a.seed, config.temperature_degC);
    conversion = truth.conversion;
    for (int c = 0; c < block.channel_count(); ++c) {
      axes.push_back(truth.block.axis_inB(c));
      variance_mps2(c) = truth.noise.R()(c, c);
    }
  } else {
    conversion = rig::nominal_conversions(block, models);
    const estimators::ChannelNoise noise = rig::nominal_channel_noise(block, models);
    for (int c = 0; c < block.channel_count(); ++c) {
      axes.push_back(block.axis_inB(c));
      variance_mps2(c) = noise.R()(c, c);
    }
  }
  std::string out = fmt::format(
      "# The simulated units' true parameters (redlab sim --describe-units): {}, seed {}, {} °C, nominal "
      "supply.\n# Field names as in a calibration file (rig/docs/calibration-file.md): counts, m/s², radians.\n",
      a.unit_spread ? "ADXL-203 units as manufactured (--unit-spread)" : "datasheet-typical ADXL-203 units", a.seed,
      number_text(config.temperature_degC));
  out += fmt::format("block = \"{}\"\nseed = {}\nunit_spread = {}\ntemperature_degC = {}\n", block.name(), a.seed,
                     a.unit_spread ? "true" : "false", number_text(config.temperature_degC));
  for (int c = 0; c < block.channel_count(); ++c) {
    const rig::NominalConversion& conv = conversion[static_cast<std::size_t>(c)];
    const double k = 1.0 / conv.scale_mps2_per_count;
    const Vec3& n0 = block.axis_inB(c);
    const Vec3& n = axes[static_cast<std::size_t>(c)];
    const estimators::AxisParameters tilt = estimators::axis_parameters(k * n, n0);
    out += fmt::format("\n[[channel]]\nlabel = \"{}\"\nnominal_axis_inB = {}\n", block.channel_label(c), vec_text(n0));
    out += fmt::format("scale_counts_per_mps2 = {}\nbias_counts = {}\naxis_inB = {}\n", number_text(k),
                       number_text(conv.offset_counts), vec_text(n));
    out += fmt::format("tilt_u_rad = {}\ntilt_w_rad = {}\nmisalignment_rad = {}\n", number_text(tilt.tilt_u_rad),
                       number_text(tilt.tilt_w_rad), number_text(std::acos(std::clamp(n.dot(n0), -1.0, 1.0))));
    // Noise: the sensor's white noise through its output filter plus the ADC's quantisation.
    out += fmt::format("noise_rms_counts = {}\n", number_text(std::sqrt(variance_mps2(c)) * k));
  }
  // What `redlab calibrate --table-offsets` finds (estimators/table_offsets.hpp).
  out += fmt::format("\n[table_offsets]\n# the table's offsets (--table-tilt; 0: a level table)\nroll_rad = {}\npitch_rad = {}\n",
                     number_text(config.table_offsets.roll_rad), number_text(config.table_offsets.pitch_rad));
  std::fputs(out.c_str(), stdout);
  std::fflush(stdout);
}

std::string address_with_port(const std::string& address, std::uint16_t port) {
  return address.find(':') != std::string::npos ? fmt::format("[{}]:{}", address, port)
                                                : fmt::format("{}:{}", address, port);
}

void say(const std::string& line) {
  std::fputs(line.c_str(), stdout);
  std::fputc('\n', stdout);
  std::fflush(stdout);
}

// ---------------------------------------------------------------- stdin commands

std::vector<std::string_view> split(std::string_view line) {
  std::vector<std::string_view> words;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r') ++i;
    if (i > start) words.push_back(line.substr(start, i - start));
  }
  return words;
}

std::optional<double> parse_number(std::string_view text) {
  double v = 0.0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc{} || end != text.data() + text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

std::optional<int> parse_int(std::string_view text) {
  int v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc{} || end != text.data() + text.size()) return std::nullopt;
  return v;
}

constexpr const char* kCommandList = "commands: fault SENSOR KIND [VALUE], clear [SENSOR], noise FACTOR, status, quit";

struct Reply {
  std::string line;
  bool quit{false};
};

class Controller {
 public:
  explicit Controller(rig::SimulatedRig& rig) : rig_(rig) {}

  Reply handle(std::string_view line) {
    const std::vector<std::string_view> w = split(line);
    if (w.empty()) return {fmt::format("error: empty line; {}", kCommandList)};
    const std::string_view cmd = w[0];
    if (cmd == "fault") return {fault(w)};
    if (cmd == "clear") return {clear(w)};
    if (cmd == "noise") return {noise(w)};
    if (cmd == "status") return {w.size() == 1 ? status() : "error: status takes no arguments"};
    if (cmd == "quit" || cmd == "exit") return {"ok quit", true};
    if (cmd == "help") return {fmt::format("ok {}", kCommandList)};
    return {fmt::format("error: unknown command '{}'; {}", cmd, kCommandList)};
  }

 private:
  std::optional<int> sensor_arg(std::string_view text, std::string& error) const {
    const int n = rig_.block().sensor_count();
    const std::optional<int> s = parse_int(text);
    if (!s || *s < 1 || *s > n) {
      error = fmt::format("error: sensor '{}' does not exist: block '{}' has sensors 1..{}", text,
                          rig_.block().name(), n);
      return std::nullopt;
    }
    return *s - 1;
  }

  static std::string result_text(const rig::SimCommandResult& r, const std::string& what) {
    if (r.ok()) return fmt::format("ok {} from seq {}", what, r.effective_seq);
    return fmt::format("error: {}: {}", what, rig::to_string(r.status));
  }

  std::string fault(const std::vector<std::string_view>& w) {
    if (w.size() < 3 || w.size() > 4) return fmt::format("error: usage: fault SENSOR KIND [VALUE]; KIND is one of {}", rig::kFaultWordList);
    std::string error;
    const std::optional<int> sensor = sensor_arg(w[1], error);
    if (!sensor) return error;
    const std::string_view kind = w[2];
    const bool has_value = w.size() == 4;
    std::optional<double> value;
    if (has_value) {
      value = parse_number(w[3]);
      if (!value) return fmt::format("error: value '{}' of {} is not a finite number", w[3], kind);
    }
    const std::optional<rig::Fault> f = rig::parse_fault_words(kind, value, error);
    if (!f) return "error: " + error;
    if (!rig::ChannelFaults::valid(*f)) {
      return fmt::format("error: value {} is refused for {}: factors must be >= 0, probabilities 0..1", w[3], kind);
    }
    return result_text(rig_.inject_fault(*sensor, *f),
                       fmt::format("fault {} {}", *sensor + 1, rig::sim_fault_text(*f)));
  }

  std::string clear(const std::vector<std::string_view>& w) {
    if (w.size() == 1) return result_text(rig_.clear_all_faults(), "clear all");
    if (w.size() != 2) return "error: usage: clear [SENSOR]";
    std::string error;
    const std::optional<int> sensor = sensor_arg(w[1], error);
    if (!sensor) return error;
    return result_text(rig_.clear_faults(*sensor), fmt::format("clear {}", *sensor + 1));
  }

  std::string noise(const std::vector<std::string_view>& w) {
    if (w.size() != 2) return "error: usage: noise FACTOR (1 = nominal)";
    const std::optional<double> factor = parse_number(w[1]);
    if (!factor || *factor < 0.0) {
      return fmt::format("error: noise factor '{}' is not a number >= 0 (1 = nominal)", w[1]);
    }
    return result_text(rig_.set_noise_factor(*factor), fmt::format("noise {}", number_text(*factor)));
  }

  std::string status() const {
    const rig::SimRigStatus s = rig_.status();
    std::string faults;
    for (const rig::SimActiveFault& f : s.faults) {
      if (!faults.empty()) faults += ';';
      std::string text = rig::sim_fault_text(f.fault);
      for (char& ch : text) {
        if (ch == ' ') ch = ':';
      }
      faults += fmt::format("{}:{}", f.sensor + 1, text);
    }
    const rig::TableStatus& t = s.table;
    return fmt::format(
        "ok sent={} dropped={} late={} seq={} rate_Hz={} measured_Hz={:.1f} roll_deg={:.3f} pitch_deg={:.3f} "
        "table={} homed={} noise={} faults={}",
        s.sets_sent, s.sets_dropped, s.late_skips, s.next_seq, number_text(s.rate_Hz), s.measured_rate_Hz,
        t.actual.roll_rad * kRadToDeg, t.actual.pitch_rad * kRadToDeg,
        t.estop ? "e-stop" : t.fault != rig::TableFault::kNone ? "fault" : t.moving ? "moving" : "holding",
        t.homed ? "yes" : "no", number_text(s.noise_factor), faults.empty() ? "none" : faults);
  }

  rig::SimulatedRig& rig_;
};

// ---------------------------------------------------------------- the run

/// Blocks the termination signals in every thread (the rig's threads inherit the mask) and
/// returns a signalfd that reports them; -1 on failure.
int termination_signals() {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  sigaddset(&set, SIGHUP);
  if (pthread_sigmask(SIG_BLOCK, &set, nullptr) != 0) return -1;
  return ::signalfd(-1, &set, SFD_CLOEXEC);
}

void run(const SimArgs& args) {
  if (args.describe_units) {
    describe_units(args);
    return;
  }
  rig::SimRigConfig config = make_config(args);
  std::unique_ptr<rig::SimulatedRig> rig;
  try {
    rig = std::make_unique<rig::SimulatedRig>(std::move(config));
  } catch (const rig::SimRigError& e) {
    throw UsageError(e.what());
  }

  ::signal(SIGPIPE, SIG_IGN);  // a parent that stops reading must not kill the rig
  const int sig_fd = termination_signals();
  if (sig_fd < 0) throw std::runtime_error(fmt::format("cannot set up signal handling: {}", std::strerror(errno)));

  try {
    rig->start();
  } catch (const rig::SimRigError& e) {
    ::close(sig_fd);
    if (e.kind() == rig::SimRigError::Kind::kModbus && !args.bind.empty()) {
      throw std::runtime_error(fmt::format("{} (Modbus TCP on {}). Use --modbus-port to choose another port "
                                           "(--modbus-port 0 picks a free one), or --bind another address.",
                                           e.what(), address_with_port(args.bind, static_cast<std::uint16_t>(args.modbus_port))));
    }
    throw;
  }
  if (!rig::is_loopback_address(args.bind)) {
    std::fprintf(stderr,
                 "redlab sim: warning: Modbus TCP listens on %s, which is not loopback. Modbus has no "
                 "authentication: anyone who can reach this address can move the table.\n",
                 args.bind.c_str());
  }

  if (rig->config().link == rig::SimLinkKind::kPty) {
    say(fmt::format("serial: {}", rig->serial_device()));
  } else {
    say(fmt::format("can: {} base 0x{:03X}", rig->config().can_interface, rig->config().can_base_id));
  }
  say(fmt::format("modbus-tcp: {}", address_with_port(args.bind, rig->modbus_port())));
  if (args.rtu) say(fmt::format("modbus-rtu: {}", rig->rtu_device()));
  say("ready");
  std::fprintf(stderr, "redlab sim: block %s (%d channels), %s Hz, seed %llu%s%s; commands on stdin (help, quit)\n",
               rig->block().name().c_str(), rig->block().channel_count(), number_text(args.rate_Hz).c_str(),
               static_cast<unsigned long long>(args.seed), args.link.empty() ? "" : ", link ",
               args.link.c_str());

  Controller control(*rig);
  bool stdin_open = true;
  bool quit = false;
  std::string line;
  bool discarding = false;  // inside an over-long line
  char buf[512];
  while (!quit) {
    pollfd p[2] = {{sig_fd, POLLIN, 0}, {stdin_open ? STDIN_FILENO : -1, POLLIN, 0}};
    if (::poll(p, 2, -1) < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if ((p[0].revents & POLLIN) != 0) break;  // SIGINT, SIGTERM or SIGHUP: clean exit
    if ((p[1].revents & (POLLIN | POLLHUP | POLLERR)) == 0) continue;
    const ssize_t n = ::read(STDIN_FILENO, buf, sizeof buf);
    if (n < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (n <= 0) {
      stdin_open = false;  // EOF: keep running (detached, stdin from /dev/null)
      continue;
    }
    for (ssize_t i = 0; i < n && !quit; ++i) {
      const char ch = buf[i];
      if (ch != '\n') {
        if (!discarding && line.size() < kMaxCommandLine) {
          line.push_back(ch);
        } else {
          discarding = true;
        }
        continue;
      }
      if (discarding) {
        say(fmt::format("error: line longer than {} bytes ignored", kMaxCommandLine));
      } else {
        const Reply r = control.handle(line);
        say(r.line);
        quit = r.quit;
      }
      line.clear();
      discarding = false;
    }
  }
  rig->stop();
  ::close(sig_fd);
}

}  // namespace

void add_sim_command(CLI::App& app) {
  auto args = std::make_shared<SimArgs>();
  CLI::App* sub = app.add_subcommand(
      "sim", "Run the simulated rig: the tilt table on Modbus and the sensor board on a pty or CAN");
  sub->add_option("--block", args->block, "preset spec (e.g. n4-octa, cone:6) or block TOML file (default n4-octa)");
  sub->add_option("--rate", args->rate_Hz, "sample sets per second, 10..2000 (default 500)");
  sub->add_option("--seed", args->seed, "seed of the units, their noise and the vibration (default 1)");
  sub->add_option("--can", args->can, "stream on this CAN interface instead of a pty (e.g. can0, vcan0)");
  sub->add_option("--can-base-id", args->can_base_id, "first of the board's 16 CAN identifiers (default 0x100)");
  sub->add_option("--modbus-port", args->modbus_port, "Modbus TCP port (default 1502; 0 picks a free one)");
  sub->add_option("--bind", args->bind, "Modbus TCP listening address (default 127.0.0.1)");
  sub->add_flag("--rtu", args->rtu, "also serve Modbus RTU on a second pty");
  sub->add_flag("--unit-spread", args->unit_spread,
                "units as manufactured (own offset, sensitivity, misalignment); default: datasheet typical units");
  sub->add_option("--link", args->link, "make PATH a symlink to the serial pty (kept across restarts)");
  sub->add_option("--table-speed", args->table_speed_deg_s,
                  "top speed of the simulated table in °/s (default 30; higher for quick calibrations in tests)");
  sub->add_option("--table-tilt", args->table_tilt_deg,
                  "ROLL,PITCH: the simulated table's offsets in ° (its base off level, its roll encoder's zero), "
                  "what calibrate --table-offsets finds (default 0,0)")
      ->delimiter(',')
      ->expected(2);
  sub->add_flag("--describe-units", args->describe_units,
                "print the units' true parameters per channel (TOML, the calibration file's field names) and exit");
  // Exit statuses: app/docs/exit-codes.md.
  sub->callback([args] {
    run_subcommand("sim", [&] {
      run(*args);
      return kExitOk;
    });
  });
}

}  // namespace redlab::app
