#pragma once
// The bench's main window (`redlab gui`): the 3D view in the middle, the live charts under it,
// the panels in a dock at the side, an emergency-stop button that is always visible (a toolbar
// that cannot be hidden or moved away), and a banner where problems appear in plain words:
// components in error, a lost table link, a latched e-stop or fault, refused or failed
// commands.
//
// It owns the frame loop: a timer (kFramePeriod, about 30 Hz) takes the Session's snapshot and
// the events since the last frame, and hands them with the ViewSelection to every view added
// with add_view(). It never waits on the Session: snapshot() and events_since() copy, and
// commands go through the CommandPort, which only queues.
//
// Projector mode (F11, or set_projector): full screen, the projector style (large fonts, thick
// lines), the side panels hidden (F9 shows them); style_changed() tells the views that follow
// the style.
//
// One window can show one Session after another (a replay's, rebuilt at every seek backward):
// rebind() drops the views and builds the 3D view over the next Session; the panels added with
// add_fixed_panel() (the replay panel, which owns the replay's Session) stay.
//
// GUI thread only. The Session and the CommandPort must outlive the window (or its next rebind()).

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include <QList>
#include <QMainWindow>
#include <QString>

#include "redlab/rig/session.hpp"
#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/scene_view.hpp"
#include "window/window_style.hpp"

class QAction;
class QDockWidget;
class QLabel;
class QPushButton;
class QScrollArea;
class QSplitter;
class QTabWidget;
class QTimer;
class QVBoxLayout;

namespace redlab::gui {

/// Where add_view() puts a view's widget.
enum class ViewPlace : std::uint8_t {
  kBelow,  ///< under the 3D view, one tab each (the charts, the calibration pages), in a splitter with it
  kSide,   ///< in the side dock, one titled box each, in the order added (the panels)
  kNone,   ///< nowhere: the caller places the widget (or it has none); it still gets frames
};

class BenchWindow final : public QMainWindow {
  Q_OBJECT

 public:
  /// The frame period: about 30 frames per second.
  static constexpr std::chrono::milliseconds kFramePeriod{33};
  /// How long a refused or failed command, or a table event that reports a problem, stays in
  /// the banner (session seconds).
  static constexpr double kProblemHold_s = 15.0;

  /// The window over a started `session`; `port` sends its commands (the e-stop).
  BenchWindow(rig::Session& session, CommandPort& port, QWidget* parent = nullptr);
  ~BenchWindow() override;
  BenchWindow(const BenchWindow&) = delete;
  BenchWindow& operator=(const BenchWindow&) = delete;

  /// Adds a view: `view` gets every frame from now on; `widget` (may be null with kNone) is
  /// placed at `where` under `title` (the tab's or the box's). The window takes ownership of
  /// `widget`.
  void add_view(FrameView* view, QWidget* widget, ViewPlace where, const QString& title = {});
  /// Adds `widget` in a titled box at the top (`top`) or the bottom of the side dock, where it
  /// stays through rebind() (it gets no frames). The window takes ownership of it.
  void add_fixed_panel(QWidget* widget, const QString& title, bool top);
  /// Shows `session` from the next frame on, its commands going through `port`: every view added
  /// with add_view() is dropped (the widgets the window owns are deleted at once, so none of them
  /// touches the previous Session again), the 3D view is built anew over the block of `session`,
  /// the banner's held problems and the event cursor start afresh. The selection, the style and
  /// the fixed panels stay. Add the views of `session` afterwards (add_bench_views).
  void rebind(rig::Session& session, CommandPort& port);
  /// The Session shown now.
  [[nodiscard]] rig::Session& session() const noexcept { return *session_; }

  [[nodiscard]] SceneView& scene() noexcept { return *scene_; }
  /// What the views show; the estimators panel edits it.
  [[nodiscard]] ViewSelection& selection() noexcept { return selection_; }
  [[nodiscard]] const WindowStyle& style() const noexcept { return style_; }
  [[nodiscard]] bool projector() const noexcept { return style_.projector; }
  /// The banner's lines now, one problem each (empty when there is none).
  [[nodiscard]] const std::vector<std::string>& problems() const noexcept { return problems_; }
  [[nodiscard]] QPushButton* estop_button() const noexcept { return estop_; }
  /// Frames shown so far.
  [[nodiscard]] std::uint64_t frames() const noexcept { return frames_; }
  /// The newest snapshot the views were given.
  [[nodiscard]] const rig::SessionSnapshot& last_snapshot() const noexcept { return snapshot_; }

  /// Starts or stops the frame timer (started by the constructor).
  void set_running(bool running);

 public slots:
  /// One frame now: snapshot, new events, every view, the banner and the status line.
  void refresh();
  /// Projector mode on or off: full screen with the projector style, or back.
  void set_projector(bool on);
  void toggle_projector() { set_projector(!projector()); }
  /// Sends "estop"; a refusal shows in the banner.
  void emergency_stop();

 signals:
  /// The style changed (projector mode): views with a set_style() connect to this.
  void style_changed(const redlab::gui::WindowStyle& style);

 private:
  struct HeldProblem {
    double until_s{0.0};
    std::string text;
  };
  void build();
  void build_scene();
  void apply_style();
  void take_events();
  void update_banner();
  void update_status_line();

  rig::Session* session_;
  CommandPort* port_;
  ViewSelection selection_{};
  WindowStyle style_{normal_style()};

  rig::SessionSnapshot snapshot_{};
  std::vector<rig::SessionEvent> new_events_;
  std::uint64_t last_event_{0};
  std::uint64_t frames_{0};
  std::vector<HeldProblem> held_;
  std::vector<std::string> problems_;
  std::string estop_refusal_;

  std::vector<FrameView*> views_;
  /// What add_view() placed (the tab's page, the side box, the loose widget): deleted by rebind().
  std::vector<QWidget*> view_widgets_;
  int fixed_panels_{0};
  int fixed_top_{0};     ///< of them, above the views' panels
  int fixed_bottom_{0};  ///< of them, below
  QList<int> split_sizes_;  ///< the 3D view's and the tabs' heights before the last rebind()

  SceneView* scene_{nullptr};
  QSplitter* splitter_{nullptr};
  QTabWidget* below_{nullptr};
  QDockWidget* dock_{nullptr};
  QScrollArea* side_scroll_{nullptr};
  QVBoxLayout* side_layout_{nullptr};
  QLabel* banner_{nullptr};
  QLabel* status_line_{nullptr};
  QPushButton* estop_{nullptr};
  QAction* panels_action_{nullptr};
  QAction* reset_view_{nullptr};
  QTimer* timer_{nullptr};
  bool was_maximized_{false};
};

}  // namespace redlab::gui
