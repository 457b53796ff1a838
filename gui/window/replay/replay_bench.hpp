#pragma once
// The bench window with its replay panel: one BenchWindow that shows either the live bench or a
// recorded session, and follows the replay panel's Session as it changes.
//
// The views of the window are built over one Session (they hold it), and a replay's Session is
// replaced at every seek backward and every Open (replay_panel.hpp). So when the panel announces
// a new Session (sessionChanged), the window is rebound to it (BenchWindow::rebind): the views
// over the previous Session are deleted before the panel destroys it, and the views of a replay
// (add_bench_views with BenchViewsOptions::replay) are built over the new one. The replay panel
// itself stays in the side dock through every rebind (a fixed panel), as does the selection of
// estimators and the projector mode.
//
// In a replay the table takes no commands: the window's controls talk to the replay's Session
// through a ReplayCommandPort, which refuses the table's commands at once (the table panel's
// buttons, the always-visible emergency stop and its Esc key) with the reason, as the terminal
// dashboard's table keys do in `redlab replay`. The Session would refuse them too, later.
//
// A live window (`redlab gui`) keeps its live Session running while it shows a replay (the
// acquisition, a table move in progress, go on); "Back to the live bench" returns to it. Open is
// disabled while the live bench records (a rebind would end the recording panel's recording).
//
// GUI thread only. Rebinding builds the 3D view and the charts anew (VTK widgets): tens of
// milliseconds on the GUI thread, once per Open or seek backward, never per frame.

#include <cstdint>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include <QObject>
#include <QString>

#include "redlab/rig/session.hpp"
#include "window/bench_views.hpp"
#include "window/bench_window.hpp"
#include "window/command_port.hpp"
#include "window/replay/replay_panel.hpp"

class QPushButton;

namespace redlab::gui {

/// The command port of a replay's Session (which must outlive it): table commands are refused
/// at once with `table_refusal(session)`; every other command goes to the Session.
class ReplayCommandPort final : public CommandPort {
 public:
  explicit ReplayCommandPort(rig::Session& session) : session_(session), inner_(session) {}
  SentCommand send(const std::string& text) override;
  [[nodiscard]] std::optional<rig::CommandOutcome> outcome(std::uint64_t id) const override {
    return inner_.outcome(id);
  }

 private:
  rig::Session& session_;
  SessionCommandPort inner_;
};

/// Why a replay's table takes no commands: "a recording cannot be moved (the table is played
/// back from FILE)".
std::string replay_table_refusal(const rig::Session& session);

/// Thrown by the replay-only ReplayBench when its file cannot be replayed (the panel's message).
class ReplayOpenError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class ReplayBench final : public QObject {
  Q_OBJECT

 public:
  /// A window over the live bench `live` (started; it and `live_port` outlive this), with the
  /// views `views` describes and a replay panel whose Open shows a recording in the same window.
  ReplayBench(rig::Session& live, CommandPort& live_port, BenchViewsOptions views);
  /// A window over a replay of `file` only, paused at its first set. Throws ReplayOpenError with
  /// the panel's words when the file cannot be replayed.
  ReplayBench(const QString& file, BenchViewsOptions views);
  ~ReplayBench() override;
  ReplayBench(const ReplayBench&) = delete;
  ReplayBench& operator=(const ReplayBench&) = delete;

  [[nodiscard]] BenchWindow& window() noexcept { return *window_; }
  [[nodiscard]] ReplayPanel& replay() noexcept { return *panel_; }
  /// The port the window's controls use now (the live one, or the replay's).
  [[nodiscard]] CommandPort& port() noexcept { return *shown_port_; }
  /// The window shows the replay's Session (not the live bench's).
  [[nodiscard]] bool showing_replay() const noexcept { return live_ == nullptr || shown_replay_; }

 public slots:
  /// Back to the live bench (a live window only); the replay stays where it stands, paused.
  void show_live();
  /// Shows the replay panel's Session (when a file is open).
  void show_replay();

 private:
  void build_window(rig::Session& session, CommandPort& port);
  void on_session_changed(rig::Session* session);
  void bind(rig::Session& session, CommandPort& port, bool replay);
  void update_controls();

  rig::Session* live_{nullptr};
  CommandPort* live_port_{nullptr};
  BenchViewsOptions views_;
  std::unique_ptr<BenchWindow> window_;
  ReplayPanel* panel_{nullptr};        ///< in the window's side dock (a fixed panel)
  QPushButton* live_button_{nullptr};  ///< "Back to the live bench" (live windows only)
  std::unique_ptr<ReplayCommandPort> replay_port_;
  CommandPort* shown_port_{nullptr};
  bool shown_replay_{false};
};

}  // namespace redlab::gui
