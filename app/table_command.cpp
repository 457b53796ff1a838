// `redlab table status|move|home|stop|estop|reset`: the tilt table alone, through
// rig::TableController. Degrees on the command line; the page is app/docs/table.md.
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/table_controller.hpp"
#include "run/table_text.hpp"

namespace redlab::app {
namespace {

struct TableArgs {
  TableLinkOptions link;
  double roll_deg{0.0};
  double pitch_deg{0.0};
  double speed_deg_s{0.0};
  double wait_s{0.0};
  CLI::Option* speed_opt{nullptr};
  CLI::Option* wait_opt{nullptr};
  CLI::Option* home_wait_opt{nullptr};
};

/// A link that failed is exit 3; a command the table refused or failed (limits, state, fault) is 1.
ExitCode exit_code_of(rig::TableError e) {
  switch (e) {
    case rig::TableError::kLink:
    case rig::TableError::kTimeout:
    case rig::TableError::kProtocol:
      return kExitLink;
    default:
      return kExitFailure;
  }
}

/// What failed on the link, in the words of this one-shot command. A daq message reads
/// "<device>: <what>[: <reason>]. <advice>" (daq/errors.hpp); the controller puts
/// "tilt table: [<request>: ]" before it. The device is left out (the caller names the endpoint), and so is
/// the advice unless `keep_advice`: the advice of a failed request is written for a client that
/// stays and reconnects ("Reconnecting with backoff"), while this command tries once and exits.
std::string table_link_detail(std::string text, const std::string& device, bool keep_advice) {
  if (text.rfind("tilt table: ", 0) == 0) text.erase(0, std::string("tilt table: ").size());
  std::size_t from = 0;
  if (const std::size_t at = text.find(device + ": "); !device.empty() && at != std::string::npos) {
    text.erase(at, device.size() + 2);
    from = at;
  }
  if (const std::size_t end = text.find(". ", from); !keep_advice && end != std::string::npos) text.erase(end);
  if (!text.empty() && text.back() == '.') text.pop_back();
  return text;
}

/// What to check when the table at `endpoint` (rig::describe(): "tcp HOST:PORT unit N" or
/// "rtu DEVICE BAUD unit N") does not answer.
std::string table_link_advice(const std::string& endpoint) {
  if (endpoint.rfind("rtu ", 0) == 0) {
    return "Check that the table is powered, the cable and the USB adapter, and the device, baud rate and unit "
           "id (--rtu, --baud, --unit, or the rig file's [table])";
  }
  return "Check that the table (or `redlab sim`) is running and serves Modbus TCP there, and the host, port and "
         "unit id (--host, --port, --unit, or the rig file's [table])";
}

/// The message of a link failure (exit 3) of this one-shot command: the table at the endpoint
/// could not be reached (while connecting), or stopped answering a command it may or may not have
/// carried out; what failed, what to check, and that nothing is retried.
std::string table_link_failure(const rig::TableResult& r, const rig::TableController& controller,
                               const std::string& endpoint, bool connected) {
  // Opening the link failed ("tilt table: <device>: cannot connect: …"): the daq advice is about
  // the cause (start the server, fix the host and port, join the dialout group) and stays.
  const std::string& device = controller.link().device();
  const bool opening = r.message.rfind("tilt table: " + device + ": ", 0) == 0;
  const std::string detail = table_link_detail(r.message, device, opening);
  const std::string advice = opening ? std::string() : ". " + table_link_advice(endpoint);
  if (!connected) {
    return fmt::format("the tilt table at {} could not be reached: {}{}; the command was not retried ({})", endpoint,
                       detail, advice, rig::to_string(r.error));
  }
  return fmt::format("the tilt table at {} stopped answering: {}. It may or may not have carried out the command: "
                     "check with `redlab table status` once it answers{}; the command was not retried ({})",
                     endpoint, detail, advice, rig::to_string(r.error));
}

void check(const rig::TableResult& r) {
  if (!r.ok()) {
    throw CommandError(exit_code_of(r.error), fmt::format("{} ({})", r.message, rig::to_string(r.error)));
  }
}

std::chrono::milliseconds wait_duration(double seconds, const char* option) {
  if (!std::isfinite(seconds) || seconds <= 0.0 || seconds > 3600.0) {
    throw UsageError(fmt::format("{} {} is out of range; give seconds in (0, 3600]", option,
                                 estimators::number_text(seconds)));
  }
  return std::chrono::milliseconds(static_cast<long long>(std::ceil(seconds * 1000.0)));
}

/// Connects with the options; returns the controller and the rig file, if one was given.
struct Connected {
  std::optional<rig::RigFile> rig;
  std::unique_ptr<rig::TableController> controller;
  std::string endpoint;
  std::chrono::milliseconds poll_period{};  ///< status polling interval of --wait
  bool connected{false};  ///< connect() went through: a later link failure leaves a command's outcome unknown
};

/// check() for a command sent on `c`'s link: a link failure (no connection, the connection lost,
/// no reply in time) gets this command's own wording (table_link_failure); a refusal or a
/// protocol error keeps the controller's.
void check(const Connected& c, const rig::TableResult& r) {
  if (!r.ok() && (r.error == rig::TableError::kLink || r.error == rig::TableError::kTimeout)) {
    throw CommandError(kExitLink, table_link_failure(r, *c.controller, c.endpoint, c.connected));
  }
  check(r);
}

Connected connect(const TableArgs& args) {
  Connected c;
  rig::TableControllerConfig config;
  try {
    config = args.link.resolve(c.rig);
  } catch (const std::exception& e) {
    throw UsageError(e.what());  // a bad link option or rig file
  }
  c.endpoint = rig::describe(config.link);
  c.poll_period = config.poll_period;
  c.controller = std::make_unique<rig::TableController>(config);
  check(c, c.controller->connect());
  c.connected = true;
  return c;
}

/// The "last refusal" line. REJECT_REASON keeps the latest refusal until another command is
/// refused (rig/docs/tilt-table-modbus.md), so a refusal whose cause the status shows cleared
/// (the table homed, the e-stop reset, no fault latched) is history, not the table's state.
std::string refusal_text(const rig::TableStatus& s) {
  switch (s.last_rejection) {
    case rig::TableCommandResult::kAccepted:
      return "none";
    case rig::TableCommandResult::kNotHomed:
      if (s.homed) return "none in force (an earlier command came before the table was homed)";
      break;
    case rig::TableCommandResult::kEStopActive:
      if (!s.estop) return "none in force (an earlier command came during an e-stop, reset since)";
      break;
    case rig::TableCommandResult::kFaultLatched:
    case rig::TableCommandResult::kCauseStillPresent:
      if (s.fault == rig::TableFault::kNone) {
        return "none in force (an earlier command came while a fault was latched, reset since)";
      }
      break;
    default:
      break;
  }
  return rig::to_string(s.last_rejection);
}

void print_status(const rig::TableStatus& s, const rig::TableLimits& limits, const std::string& endpoint) {
  std::printf("table: %s\n", endpoint.c_str());
  std::printf("state: %s\n", table_state_word(s));
  std::printf("actual: %s\n", angles_text(s.actual).c_str());
  std::printf("target: %s\n", angles_text(s.target).c_str());
  std::printf("rate: roll %.2f°/s pitch %.2f°/s\n", s.rate.roll_rad_s * kRadToDeg, s.rate.pitch_rad_s * kRadToDeg);
  std::printf("homed: %s\n", s.homed ? "yes" : "no");
  std::printf("in-position: %s\n", s.in_position ? "yes" : "no");
  std::printf("moving: %s\n", s.moving ? "yes" : "no");
  std::printf("e-stop: %s\n", s.estop ? "latched" : "no");
  if (s.fault == rig::TableFault::kNone) {
    std::printf("fault: none\n");
  } else {
    std::printf("fault: %s (%s axis)\n", rig::to_string(s.fault), rig::to_string(s.fault_axis));
  }
  std::printf("last refusal: %s\n", refusal_text(s).c_str());
  std::printf("limits: roll [%.3f°, %.3f°] pitch [%.3f°, %.3f°] speed %.2f°/s\n", limits.roll.min_rad * kRadToDeg,
              limits.roll.max_rad * kRadToDeg, limits.pitch.min_rad * kRadToDeg, limits.pitch.max_rad * kRadToDeg,
              limits.max_speed_rad_s * kRadToDeg);
}

void run_status(const TableArgs& args) {
  Connected c = connect(args);
  rig::TableStatus s;
  check(c, c.controller->poll_status(s));
  print_status(s, *c.controller->limits(), c.endpoint);
}

/// --wait (app/docs/table.md "Waiting"): polls the status every poll period until the move or
/// homing run has ended or `wait` runs out (exit 4). Each poll is one wait_in_position() call
/// with no time of its own: it reads the status once and words the outcome (in position, or
/// stopped, e-stop, fault: exit 1). A poll that fails ends the wait at once as a link failure
/// (exit 3): a table that does not answer is not "still moving", and waiting on would only hide
/// that nobody watches the motion. The controller reports both "still moving" and "no reply"
/// as kTimeout; the link's reply count tells them apart.
void wait_and_report(Connected& c, std::chrono::milliseconds wait, const char* what) {
  using Clock = std::chrono::steady_clock;
  const auto deadline = Clock::now() + wait;
  for (;;) {
    const std::uint64_t replies = c.controller->link().counters().replies;
    const rig::TableResult r = c.controller->wait_in_position(std::chrono::milliseconds{0});
    const bool answered = c.controller->link().counters().replies > replies;
    if (r.ok()) {
      break;
    }
    if (!answered) {  // no reply in time, a broken connection, an invalid or exception reply
      const daq::ModbusClient& link = c.controller->link();
      const std::string why = table_link_detail(link.last_error().message, link.device(), false);
      throw CommandError(kExitLink, fmt::format("{}: the table stopped answering while waiting for it to be in "
                                                "position: {} ({}). It may still be moving: check it with `redlab "
                                                "table status` once the link is back, and stop it (`redlab table "
                                                "stop`, or its own emergency stop) if needed. {}",
                                                what, why, c.endpoint, table_link_advice(c.endpoint)));
    }
    if (r.error != rig::TableError::kTimeout) {
      check(r);  // e-stop, fault, stopped before the target: exit 1
    }
    const auto now = Clock::now();
    if (now >= deadline) {
      throw CommandError(kExitNotInPosition,
                         fmt::format("{}: tilt table: not in position after {} ms; the table is still moving (the "
                                     "move goes on; `redlab table stop` cancels it)",
                                     what, wait.count()));
    }
    std::this_thread::sleep_for(std::min<Clock::duration>(c.poll_period, deadline - now));
  }
  rig::TableStatus s;
  check(c, c.controller->poll_status(s));
  std::printf("in position: %s\n", angles_text(s.actual).c_str());
}

void run_move(const TableArgs& args) {
  if (!std::isfinite(args.roll_deg) || !std::isfinite(args.pitch_deg)) {
    throw UsageError("ROLL and PITCH must be finite numbers of degrees");
  }
  std::optional<std::chrono::milliseconds> wait;
  if (args.wait_opt->count() > 0) {
    wait = wait_duration(args.wait_s, "--wait");
  }
  Connected c = connect(args);
  const rig::TableAngles target{args.roll_deg * kDegToRad, args.pitch_deg * kDegToRad};
  const double speed_rad_s =
      args.speed_opt->count() > 0 ? args.speed_deg_s * kDegToRad : rig::TableControllerConfig{}.default_speed_rad_s;
  if (c.rig) {
    check(rig::check_rig_limits(c.rig->table, c.rig->name, target, speed_rad_s));
  }
  check(c, c.controller->move_to(target, speed_rad_s));
  std::printf("move accepted: %s at %.2f°/s\n", angles_text(target).c_str(), speed_rad_s * kRadToDeg);
  if (wait) {
    std::fflush(stdout);  // seen at once, also through a pipe, while the wait goes on
    wait_and_report(c, *wait, "move");
  }
}

void run_home(const TableArgs& args) {
  std::optional<std::chrono::milliseconds> wait;
  if (args.home_wait_opt->count() > 0) {
    wait = wait_duration(args.wait_s, "--wait");
  }
  Connected c = connect(args);
  check(c, c.controller->home());
  std::printf("homing started\n");
  if (wait) {
    std::fflush(stdout);
    wait_and_report(c, *wait, "home");
  }
}

/// Runs one `redlab table` action through the app's error path (app/docs/exit-codes.md).
void as_table_command(const std::function<void()>& action) {
  run_subcommand("table", [&] {
    action();
    return kExitOk;
  });
}

template <typename Fn>
void run_simple(const TableArgs& args, Fn fn, const char* done) {
  Connected c = connect(args);
  check(c, fn(*c.controller));
  std::printf("%s\n", done);
}

}  // namespace

// -- run: table command --
void add_table_command(CLI::App& app) {
  auto args = std::make_shared<TableArgs>();
  CLI::App* cmd = app.add_subcommand("table", "Drive the tilt table alone over Modbus (app/docs/table.md)");
  cmd->require_subcommand(1);
  cmd->fallthrough();
  args->link.add_to(*cmd);

  cmd->add_subcommand("status", "Print the table's state, angles, faults and limits")->callback([args] {
    as_table_command([&] { run_status(*args); });
  });

  CLI::App* move = cmd->add_subcommand("move", "Move to ROLL PITCH (degrees)");
  move->add_option("ROLL", args->roll_deg, "roll target (°)")->required();
  move->add_option("PITCH", args->pitch_deg, "pitch target (°)")->required();
  args->speed_opt = move->add_option("--speed", args->speed_deg_s, "speed of each axis (°/s); default 10");
  args->wait_opt = move->add_option("--wait", args->wait_s, "wait up to SECONDS until in position");
  move->callback([args] { as_table_command([&] { run_move(*args); }); });

  CLI::App* home = cmd->add_subcommand("home", "Start a homing run");
  args->home_wait_opt = home->add_option("--wait", args->wait_s, "wait up to SECONDS until homed");
  home->callback([args] { as_table_command([&] { run_home(*args); }); });

  cmd->add_subcommand("stop", "Cancel a move or homing run; the table holds where it is")->callback([args] {
    as_table_command([&] { run_simple(*args, [](rig::TableController& c) { return c.stop(); }, "stopped"); });
  });
  cmd->add_subcommand("estop", "Latch the emergency stop (moves refused until reset)")->callback([args] {
    as_table_command(
        [&] { run_simple(*args, [](rig::TableController& c) { return c.emergency_stop(); }, "emergency stop latched"); });
  });
  cmd->add_subcommand("reset", "Clear the emergency stop and latched faults")->callback([args] {
    as_table_command([&] { run_simple(*args, [](rig::TableController& c) { return c.reset_faults(); }, "faults reset"); });
  });
}

}  // namespace redlab::app
