#pragma once
// The terminal dashboard over one running Session, as `redlab run` and `redlab replay --dashboard`
// show it: what they take from the session's log (RunLog), the keys and the Session commands they
// become (DashboardKeys, kRunKeyBindings), and one turn of the screen (DashboardScreen: the keys
// waiting on stdin, then a frame when one is due). The loops that call it stay with their
// commands: `redlab run` also plays its schedule, notes and profile, `redlab replay` runs until
// the recording ends. Presentation only: the Session acts on the commands.
//
// Promises:
//   - A key does what `redlab run --help` lists for it (run_dashboard_keys_help(), from the same
//     table), on a live rig and in a replay alike, except that a replay's table takes no
//     commands: with DashboardKeys::table_refusal set, the table's keys (arrows, h, s, e, r)
//     submit nothing and the log shows that line instead.
//   - A frame is drawn about every kDashboardFramePeriod, and at once after a key or a change of
//     the terminal's size.

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <string>
#include <vector>

#include "redlab/rig/recorder.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/session.hpp"
#include "run/terminal.hpp"

namespace redlab::app {

/// Dashboard redraw period (~10 Hz).
inline constexpr std::chrono::milliseconds kDashboardFramePeriod{100};
/// "Dashboard keys (a table step is 5°):" and one line per key (with the `f` key's cycle), as
/// the end of `redlab run --help` lists them.
std::string run_dashboard_keys_help();

/// One line of the log as `redlab run` prints it ("t = 2.04 s: home: homing (table)").
std::string session_event_line(const rig::Session& session, const rig::SessionEvent& e);

/// What a run has taken from the session's log: the lines it shows, the FDI events for the
/// dashboard and the summary, and the failures of the scheduled commands (which decide exit 1).
struct RunLog {
  /// Lines the dashboard keeps: more than the tallest screen shows, and all of them are printed
  /// when it closes.
  static constexpr std::size_t kMessages = 64;

  bool dashboard{false};
  std::deque<std::string> messages;          ///< dashboard: the newest kMessages lines
  std::deque<rig::SessionEvent> fdi_recent;  ///< dashboard: the newest four FDI events
  std::vector<rig::FdiEvent> fdi_all;        ///< summary
  std::vector<std::uint64_t> scheduled;      ///< ids of the --at commands (only their failures make exit 1)
  int commands_failed{0};
  std::uint64_t seen{0};
  /// Dashboard: the line of the table's start-up homing while it runs. It is a state, not an
  /// outcome, so it leaves the log with the table's next event (in position, stopped, link lost).
  std::string homing_line;

  /// A line for the log: the dashboard's log, or stdout without one.
  void show(const std::string& m);
  /// Takes the session's new events.
  void take(const rig::Session& session);
};

/// The dashboard's keys, turned into Session commands (the dashboard presents; the Session acts).
struct DashboardKeys {
  explicit DashboardKeys(int sensor_count) : fault_cycle(static_cast<std::size_t>(sensor_count), 0) {}

  int selected_sensor{0};
  /// Per sensor: the entry of the `f` key's fault cycle its next `f` injects.
  std::vector<std::size_t> fault_cycle;
  bool show_readings{false};
  /// `n`: typing a note for the recording (Enter saves it, Esc drops it).
  bool typing_note{false};
  std::string note;
  /// The recording, when there is one (notes go into its event log).
  rig::Recorder* recorder{nullptr};
  /// Non-empty: the table takes no commands (a replay), and its keys show this line instead.
  std::string table_refusal;
  /// `a` and `A` presses so far: commands that change the pipeline (a replay then no longer
  /// follows its recording).
  int readmits{0};

  /// Acts on one key; returns false on `q`.
  bool handle(const KeyPress& k, rig::Session& session, RunLog& log);
  /// What `f` injects next on the selected sensor, e.g. "bias-step 1.0".
  [[nodiscard]] std::string next_fault() const;

 private:
  /// A key while a note is being typed.
  void note_key(const KeyPress& k, RunLog& log);
};

/// The screen of a dashboard over `session` on `terminal`: turn() reads the keys waiting, acts on
/// them and draws a frame when one is due. The references must outlive it.
class DashboardScreen {
 public:
  /// What one turn saw.
  enum class Turn : std::uint8_t {
    kGoOn,            ///< nothing ends the dashboard
    kQuit,            ///< `q`
    kTerminalClosed,  ///< stdin reached its end (the terminal closed)
  };

  DashboardScreen(RawTerminal& terminal, rig::Session& session, RunLog& log, DashboardKeys& keys)
      : terminal_(terminal), session_(session), log_(log), keys_(keys) {}

  /// The title's source: the session's source_text unless set (a replay sets its file, date and pace).
  std::string source;
  /// A replay's dashboard (DashboardData::replay).
  bool replay{false};

  /// Reads the keys waiting on stdin (without blocking), acts on each, and draws `snap` (taken at
  /// session time `t_s`) when a frame is due, a key came or the terminal's size changed.
  Turn turn(const rig::SessionSnapshot& snap, double t_s);

 private:
  RawTerminal& terminal_;
  rig::Session& session_;
  RunLog& log_;
  DashboardKeys& keys_;
  std::vector<KeyPress> pressed_;
  std::chrono::steady_clock::time_point next_frame_{std::chrono::steady_clock::now()};
};

}  // namespace redlab::app
