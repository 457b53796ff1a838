#include "redlab/rig/session_command.hpp"

#include <charconv>
#include <cmath>
#include <sstream>

#include <fmt/format.h>

#include "redlab/estimators/types.hpp"

namespace redlab::rig {
namespace {

std::vector<std::string> words_of(std::string_view text) {
  std::istringstream in{std::string(text)};
  std::vector<std::string> w;
  for (std::string s; in >> s;) {
    w.push_back(s);
  }
  return w;
}

std::optional<double> to_number(const std::string& s) {
  double v = 0.0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc{} || end != s.data() + s.size() || !std::isfinite(v)) {
    return std::nullopt;
  }
  return v;
}

double number(const std::string& s, std::string_view command, const char* what) {
  const auto v = to_number(s);
  if (!v) {
    throw SessionCommandError(fmt::format("'{}': {} '{}' is not a number", command, what, s));
  }
  return *v;
}

int sensor_number(const std::string& s, std::string_view command, int sensor_count) {
  int v = 0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc{} || end != s.data() + s.size() || v < 1 || v > sensor_count) {
    throw SessionCommandError(
        fmt::format("'{}': sensor '{}' is not a sensor of this block; give 1 … {}", command, s, sensor_count));
  }
  return v;
}


}  // namespace

SessionCommand parse_session_command(std::string_view text, int sensor_count) {
  const std::vector<std::string> w = words_of(text);
  if (w.empty()) {
    throw SessionCommandError(
        "empty command; give move, home, stop, estop, reset, fault, clear, noise, readmit, p-fa or recover");
  }
  SessionCommand c;
  for (const std::string& s : w) {
    c.text += (c.text.empty() ? "" : " ") + s;
  }
  const std::string& verb = w[0];
  const auto argc_is = [&](std::size_t lo, std::size_t hi, const char* usage) {
    if (w.size() - 1 < lo || w.size() - 1 > hi) {
      throw SessionCommandError(fmt::format("'{}': usage: {}", c.text, usage));
    }
  };
  if (verb == "move") {
    argc_is(2, 3, "move ROLL PITCH [SPEED] (degrees, °/s)");
    TableRequest r;
    r.kind = TableRequest::Kind::kMove;
    r.angles.roll_rad = number(w[1], c.text, "ROLL") * kDegToRad;
    r.angles.pitch_rad = number(w[2], c.text, "PITCH") * kDegToRad;
    if (w.size() == 4) {
      const double speed = number(w[3], c.text, "SPEED");
      if (!(speed > 0.0)) {
        throw SessionCommandError(fmt::format("'{}': SPEED {} must be positive (°/s)", c.text, w[3]));
      }
      r.speed_rad_s = speed * kDegToRad;
    }
    r.label = c.text;
    c.table = r;
    c.kind = SessionCommand::Kind::kTable;
  } else if (verb == "home" || verb == "stop" || verb == "estop" || verb == "reset") {
    argc_is(0, 0, verb.c_str());
    TableRequest r;
    r.kind = verb == "home"    ? TableRequest::Kind::kHome
             : verb == "stop"  ? TableRequest::Kind::kStop
             : verb == "estop" ? TableRequest::Kind::kEStop
                               : TableRequest::Kind::kReset;
    r.label = c.text;
    c.table = r;
    c.kind = SessionCommand::Kind::kTable;
  } else if (verb == "fault") {
    if (w.size() < 3) {
      throw SessionCommandError(fmt::format("'{}': usage: fault SENSOR KIND [VALUE]", c.text));
    }
    const int sensor = sensor_number(w[1], c.text, sensor_count);
    if (w.size() > 4) {
      throw SessionCommandError(fmt::format("'{}': usage: fault SENSOR KIND [VALUE]", c.text));
    }
    const std::optional<double> value =
        w.size() == 4 ? std::optional<double>(number(w[3], c.text, "VALUE")) : std::nullopt;
    std::string error;
    const std::optional<Fault> fault = parse_fault_words(w[2], value, error);
    if (!fault) throw SessionCommandError(fmt::format("'{}': {}", c.text, error));
    c.kind = SessionCommand::Kind::kSim;
    c.sim.kind = SimCommand::Kind::kFault;
    c.sim.sensor = sensor - 1;
    c.sim.fault = *fault;

  } else if (verb == "clear") {
    argc_is(0, 1, "clear [SENSOR]");
    c.kind = SessionCommand::Kind::kSim;
    c.sim.kind = SimCommand::Kind::kClearAll;
    if (w.size() == 2) {
      c.sim.kind = SimCommand::Kind::kClear;
      c.sim.sensor = sensor_number(w[1], c.text, sensor_count) - 1;
    }
  } else if (verb == "noise") {
    argc_is(1, 1, "noise FACTOR (1 = nominal)");
    const double f = number(w[1], c.text, "FACTOR");
    if (f < 0.0) {
      throw SessionCommandError(fmt::format("'{}': FACTOR must be ≥ 0 (1 = nominal)", c.text));
    }
    c.kind = SessionCommand::Kind::kSim;
    c.sim.kind = SimCommand::Kind::kNoise;
    c.sim.factor = f;
  } else if (verb == "readmit") {
    argc_is(1, 1, "readmit SENSOR | readmit all");
    c.kind = SessionCommand::Kind::kReadmit;
    c.sensor = w[1] == "all" ? -1 : sensor_number(w[1], c.text, sensor_count) - 1;
  } else if (verb == "p-fa") {
    argc_is(1, 1, "p-fa P (per-sample false-alarm probability, e.g. 1e-4)");
    const double p = number(w[1], c.text, "P");
    // Above ½ a "false alarm" would be the rule rather than the exception (and the χ² threshold
    // would fall under the test's mean).
    if (!(p > 0.0 && p < 0.5)) {
      throw SessionCommandError(fmt::format(
          "'{}': P = {} is outside 0 < P < 0.5; give a per-sample false-alarm probability such as 1e-3 (the "
          "default) or 1e-6",
          c.text, w[1]));
    }
    c.kind = SessionCommand::Kind::kFalseAlarm;
    c.p_fa = p;
  } else if (verb == "recover") {
    argc_is(1, 1, "recover sensors | recover table");
    if (w[1] != "sensors" && w[1] != "table") {
      throw SessionCommandError(fmt::format("'{}': give recover sensors or recover table", c.text));
    }
    c.kind = SessionCommand::Kind::kRecover;
    c.component = w[1];
  } else {
    throw SessionCommandError(fmt::format(
        "'{}': unknown command '{}'; give move, home, stop, estop, reset (table), fault, clear, noise (simulated "
        "rig), readmit, p-fa (fault detector) or recover",
        c.text, verb));
  }
  return c;
}

ScheduledCommand parse_scheduled_command(std::string_view entry, int sensor_count) {
  const std::size_t colon = entry.find(':');
  if (colon == std::string_view::npos) {
    throw SessionCommandError(fmt::format("--at '{}': expected T:COMMAND, e.g. \"2.0:fault 3 bias-step 1.5\"", entry));
  }
  std::string t_text(entry.substr(0, colon));
  while (!t_text.empty() && t_text.back() == ' ') {
    t_text.pop_back();
  }
  const auto t = to_number(t_text);
  if (!t || *t < 0.0) {
    throw SessionCommandError(fmt::format("--at '{}': time '{}' is not a number of seconds ≥ 0", entry, t_text));
  }
  ScheduledCommand s;
  s.at_s = *t;
  try {
    s.command = parse_session_command(entry.substr(colon + 1), sensor_count);
  } catch (const SessionCommandError& e) {
    throw SessionCommandError(fmt::format("--at '{}': {}", entry, e.what()));
  }
  return s;
}

}  // namespace redlab::rig
