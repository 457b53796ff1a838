#include "run/dashboard_view.hpp"

#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <optional>

#include <fmt/format.h>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_command.hpp"
#include "run/dashboard.hpp"

namespace redlab::app {
namespace {

/// Table step of an arrow key (rad).
constexpr double kDashboardKeyStep_rad = 5.0 * kDegToRad;
/// Longest note typed on the dashboard (bytes).
constexpr std::size_t kDashboardMaxNoteBytes = 400;

/// The fault kinds the dashboard's `f` key cycles through, with the value it uses for each.
struct DashboardFaultPreset {
  const char* kind;
  const char* value;  ///< "" for kinds without a value
};
constexpr DashboardFaultPreset kDashboardFaultCycle[] = {
    {"bias-step", "1.0"}, {"bias-ramp", "0.5"}, {"stuck", ""}, {"dead-zero", ""},
    {"dead-rail", ""},    {"noise", "20"},      {"scale", "1.2"}, {"dropout", "0.05"},
};
constexpr std::size_t kDashboardFaultCycleSize = sizeof(kDashboardFaultCycle) / sizeof(kDashboardFaultCycle[0]);

/// What a dashboard key does.
enum class RunKeyAction : std::uint8_t {
  kRollMinus, kRollPlus, kPitchPlus, kPitchMinus, kHome, kStop, kEStop, kReset, kSelect, kFault, kClear,
  kReadmit, kReadmitAll, kReadings, kNote, kQuit,
};

/// One dashboard key. DashboardKeys::handle() dispatches through kRunKeyBindings and `redlab run
/// --help` lists it (run_dashboard_keys_help), so the help names exactly the keys the dashboard has.
struct RunKeyBinding {
  Key key;           ///< Key::kChar for a character
  char ch;           ///< with Key::kChar: the character; '1' stands for 1 … 9 (kSelect)
  RunKeyAction action;
  const char* name;  ///< as the help prints it; nullptr: not listed (an alias of the line before)
  const char* help;  ///< what it does
};
constexpr RunKeyBinding kRunKeyBindings[] = {
    {Key::kLeft, '\0', RunKeyAction::kRollMinus, "←", "roll one step down from the current target"},
    {Key::kRight, '\0', RunKeyAction::kRollPlus, "→", "roll one step up"},
    {Key::kUp, '\0', RunKeyAction::kPitchPlus, "↑", "pitch one step up"},
    {Key::kDown, '\0', RunKeyAction::kPitchMinus, "↓", "pitch one step down"},
    {Key::kChar, 'h', RunKeyAction::kHome, "h", "home the table"},
    {Key::kChar, 's', RunKeyAction::kStop, "s", "stop the table; it holds where it is"},
    {Key::kChar, 'e', RunKeyAction::kEStop, "e", "latch the table's emergency stop"},
    {Key::kChar, 'r', RunKeyAction::kReset, "r", "reset the emergency stop and latched faults"},
    {Key::kChar, '1', RunKeyAction::kSelect, "1-9", "select a sensor"},
    {Key::kChar, 'f', RunKeyAction::kFault, "f",
     "clear the selected sensor, then inject the next fault of its own cycle (the simulated rig's; with --rig, a "
     "software fault on the board's readings)"},
    {Key::kChar, 'c', RunKeyAction::kClear, "c",
     "clear the selected sensor's faults, simulated or software (it stays excluded until re-admitted)"},
    {Key::kChar, 'a', RunKeyAction::kReadmit, "a", "re-admit the selected sensor (readmit N)"},
    {Key::kChar, 'A', RunKeyAction::kReadmitAll, "A", "re-admit every excluded sensor (readmit all)"},
    {Key::kChar, 'p', RunKeyAction::kReadings, "p", "show or hide the readings panel (counts and m/s² per channel)"},
    {Key::kChar, 'n', RunKeyAction::kNote, "n", "with --record: type a note (Enter saves it, Esc drops it)"},
    {Key::kChar, 'q', RunKeyAction::kQuit, "q", "quit (Ctrl-C too)"},
    {Key::kChar, 'Q', RunKeyAction::kQuit, nullptr, ""},
};

/// The binding of a key press, or nullptr for a key the dashboard does not use.
const RunKeyBinding* run_key_binding(const KeyPress& k) {
  const bool digit = k.key == Key::kChar && k.ch >= '1' && k.ch <= '9';
  for (const RunKeyBinding& b : kRunKeyBindings) {
    if (b.key == k.key && (k.key != Key::kChar || b.ch == (digit ? '1' : k.ch))) return &b;
  }
  return nullptr;
}

/// The keys that command the table (which a replay's table refuses).
bool is_table_key(RunKeyAction a) {
  switch (a) {
    case RunKeyAction::kRollMinus:
    case RunKeyAction::kRollPlus:
    case RunKeyAction::kPitchPlus:
    case RunKeyAction::kPitchMinus:
    case RunKeyAction::kHome:
    case RunKeyAction::kStop:
    case RunKeyAction::kEStop:
    case RunKeyAction::kReset:
      return true;
    default:
      return false;
  }
}

}  // namespace

std::string run_dashboard_keys_help() {
  std::string cycle;
  for (const DashboardFaultPreset& p : kDashboardFaultCycle) {
    cycle += fmt::format("{}{}{}{}", cycle.empty() ? "" : ", ", p.kind, *p.value == '\0' ? "" : " ", p.value);
  }
  std::string text = fmt::format("Dashboard keys (a table step is {:g}°):\n", kDashboardKeyStep_rad * kRadToDeg);
  for (const RunKeyBinding& b : kRunKeyBindings) {
    if (b.name == nullptr) continue;
    text += fmt::format("  {:<5} {}\n", b.name, b.help);
    if (b.action == RunKeyAction::kFault) text += fmt::format("        ({})\n", cycle);
  }
  return text;
}

std::string session_event_line(const rig::Session& session, const rig::SessionEvent& e) {
  if (e.kind == rig::SessionEvent::Kind::kCommand) {
    const std::optional<rig::CommandOutcome> o = session.outcome(e.command_id);
    const std::string command = o ? o->command : std::string("?");
    if (e.source == "table") return fmt::format("t = {:.2f} s: {}: {} (table)", e.t_s, command, e.text);
    if (e.source == "simulated rig") return fmt::format("t = {:.2f} s: {} (simulated rig): {}", e.t_s, command, e.text);
    return fmt::format("t = {:.2f} s: {}: {} ({})", e.t_s, command, e.text, rig::to_string(e.status));
  }
  if (e.kind == rig::SessionEvent::Kind::kSim) return "sim: " + e.text;
  return fmt::format("t = {:.2f} s: {} ({})", e.t_s, e.text, e.source);
}

// -- RunLog --

void RunLog::show(const std::string& m) {
  if (dashboard) {
    messages.push_back(m);
    while (messages.size() > kMessages) messages.pop_front();
  } else {
    std::printf("%s\n", m.c_str());
    std::fflush(stdout);
  }
}

void RunLog::take(const rig::Session& session) {
  std::vector<rig::SessionEvent> events;
  seen = session.events_since(seen, events);
  for (const rig::SessionEvent& e : events) {
    if (e.kind == rig::SessionEvent::Kind::kFdi) {
      if (e.fdi) fdi_all.push_back(*e.fdi);
      fdi_recent.push_back(e);
      while (fdi_recent.size() > 4) fdi_recent.pop_front();
      continue;  // listed in the summary and on the dashboard's FDI line
    }
    if (e.kind == rig::SessionEvent::Kind::kComponent && e.status == rig::CommandStatus::kOk && e.text == "active") {
      continue;  // the bring-up went as planned
    }
    if (e.kind == rig::SessionEvent::Kind::kCommand && e.status != rig::CommandStatus::kOk &&
        std::find(scheduled.begin(), scheduled.end(), e.command_id) != scheduled.end()) {
      ++commands_failed;
    }
    if (e.kind == rig::SessionEvent::Kind::kSim && !dashboard) {
      std::fprintf(stderr, "%s\n", session_event_line(session, e).c_str());
      continue;
    }
    if (dashboard && e.kind == rig::SessionEvent::Kind::kTable) {
      if (!homing_line.empty()) {
        messages.erase(std::remove(messages.begin(), messages.end(), homing_line), messages.end());
        homing_line.clear();
      }
      // The start-up homing the table link starts by itself (label "start-up", table_link.hpp).
      if (e.status == rig::CommandStatus::kOk && e.text.rfind("start-up: ", 0) == 0) {
        homing_line = session_event_line(session, e);
      }
    }
    show(session_event_line(session, e));
  }
}

// -- DashboardKeys --

void DashboardKeys::note_key(const KeyPress& k, RunLog& log) {
  if (k.key != Key::kChar) return;
  const auto c = static_cast<unsigned char>(k.ch);
  if (c == '\r' || c == '\n') {
    if (!note.empty()) {
      recorder->note(note);
      log.show("note: " + note);
    }
    typing_note = false;
    note.clear();
  } else if (c == 0x1b) {
    typing_note = false;
    note.clear();
  } else if (c == 0x7f || c == 0x08) {
    // One UTF-8 character back.
    while (!note.empty() && (static_cast<unsigned char>(note.back()) & 0xC0U) == 0x80U) note.pop_back();
    if (!note.empty()) note.pop_back();
  } else if (c >= 0x20 && note.size() < kDashboardMaxNoteBytes) {
    note.push_back(k.ch);
  }
}

bool DashboardKeys::handle(const KeyPress& k, rig::Session& session, RunLog& log) {
  if (typing_note) {
    note_key(k, log);
    return true;
  }
  const auto submit = [&](const std::string& text) {
    try {
      (void)session.submit(rig::session_command(session, text));
    } catch (const rig::SessionCommandError& e) {
      log.show(e.what());
    }
  };
  const auto move_by = [&](double droll, double dpitch, const char* name) {
    rig::SessionCommand c;
    c.kind = rig::SessionCommand::Kind::kTable;
    c.table.kind = rig::TableRequest::Kind::kMoveBy;
    c.table.angles = {droll, dpitch};
    c.text = std::string("key ") + name;
    c.table.label = c.text;
    (void)session.submit(std::move(c));
  };
  const int sensor = selected_sensor + 1;  // 1-based, as the commands take it
  const RunKeyBinding* b = run_key_binding(k);
  if (b == nullptr) return true;
  if (!table_refusal.empty() && is_table_key(b->action)) {
    log.show(fmt::format("key {}: {}", b->name, table_refusal));
    return true;
  }
  switch (b->action) {
    case RunKeyAction::kRollMinus: move_by(-kDashboardKeyStep_rad, 0.0, b->name); break;
    case RunKeyAction::kRollPlus: move_by(kDashboardKeyStep_rad, 0.0, b->name); break;
    case RunKeyAction::kPitchPlus: move_by(0.0, kDashboardKeyStep_rad, b->name); break;
    case RunKeyAction::kPitchMinus: move_by(0.0, -kDashboardKeyStep_rad, b->name); break;
    case RunKeyAction::kHome: submit("home"); break;
    case RunKeyAction::kStop: submit("stop"); break;
    case RunKeyAction::kEStop: submit("estop"); break;
    case RunKeyAction::kReset: submit("reset"); break;
    case RunKeyAction::kSelect:
      if (k.ch - '1' < session.block().sensor_count()) selected_sensor = k.ch - '1';
      break;
    case RunKeyAction::kFault:
      if (session.simulated() || session.software_faults()) {
        std::size_t& next = fault_cycle[static_cast<std::size_t>(selected_sensor)];
        const DashboardFaultPreset& p = kDashboardFaultCycle[next];
        next = (next + 1) % kDashboardFaultCycleSize;
        submit(fmt::format("clear {}", sensor));
        submit(fmt::format("fault {} {} {}", sensor, p.kind, p.value));
      }
      break;
    case RunKeyAction::kClear:
      if (session.simulated() || session.software_faults()) submit(fmt::format("clear {}", sensor));
      break;
    case RunKeyAction::kReadmit:
      ++readmits;
      submit(fmt::format("readmit {}", sensor));
      break;
    case RunKeyAction::kReadmitAll:
      ++readmits;
      submit("readmit all");
      break;
    case RunKeyAction::kReadings: show_readings = !show_readings; break;
    case RunKeyAction::kNote:
      if (recorder != nullptr) {
        typing_note = true;
      } else {
        log.show("notes go into a recording: run with --record FILE to keep them");
      }
      break;
    case RunKeyAction::kQuit: return false;
  }
  return true;
}

std::string DashboardKeys::next_fault() const {
  const DashboardFaultPreset& p = kDashboardFaultCycle[fault_cycle[static_cast<std::size_t>(selected_sensor)]];
  return *p.value == '\0' ? std::string(p.kind) : fmt::format("{} {}", p.kind, p.value);
}

// -- DashboardScreen --

DashboardScreen::Turn DashboardScreen::turn(const rig::SessionSnapshot& snap, double t_s) {
  Turn result = Turn::kGoOn;
  pressed_.clear();
  pollfd in{STDIN_FILENO, POLLIN, 0};
  if (::poll(&in, 1, 0) > 0 && (in.revents & (POLLIN | POLLHUP)) != 0 && !read_keys(pressed_)) {
    result = Turn::kTerminalClosed;
  }
  bool quit = false;
  for (const KeyPress& k : pressed_) quit = !keys_.handle(k, session_, log_) || quit;
  if (quit && result == Turn::kGoOn) result = Turn::kQuit;
  // A new size (SIGWINCH) or a key is drawn at once; otherwise about ten frames a second.
  const bool redraw_now = RawTerminal::resized() || !pressed_.empty();
  const auto now = std::chrono::steady_clock::now();
  if (now >= next_frame_ || redraw_now) {
    next_frame_ = now + kDashboardFramePeriod;
    DashboardData d;
    d.source = source.empty() ? session_.config().source_text : source;
    d.replay = replay;
    d.calibration = session_.config().calibration_text;
    d.block = &session_.block();
    d.rate_Hz = session_.config().rate_Hz;
    d.t_s = t_s;
    d.session = &snap;
    d.fdi_events.assign(log_.fdi_recent.begin(), log_.fdi_recent.end());
    d.selected_sensor = keys_.selected_sensor;
    d.simulated = session_.simulated();
    d.software_faults = session_.software_faults();
    d.next_fault = keys_.next_fault();
    d.show_readings = keys_.show_readings;
    d.messages = log_.messages;
    if (keys_.typing_note) d.messages.push_back("note (Enter saves it, Esc drops it): " + keys_.note + "_");
    terminal_.size(d.columns, d.rows);
    terminal_.draw(render_dashboard(d));
  }
  return result;
}

}  // namespace redlab::app
