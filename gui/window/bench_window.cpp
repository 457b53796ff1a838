#include "window/bench_window.hpp"

#include <algorithm>

#include <QAction>
#include <QDockWidget>
#include <QGroupBox>
#include <QKeySequence>
#include <QLabel>
#include <QPushButton>
#include <QScrollArea>
#include <QScrollBar>
#include <QShortcut>
#include <QSplitter>
#include <QStatusBar>
#include <QTabWidget>
#include <QTimer>
#include <QToolBar>
#include <QVBoxLayout>
#include <fmt/format.h>

#include "redlab/rig/table_text.hpp"

namespace redlab::gui {
namespace {

/// The banner's look: white on the problem red, large enough to be seen from the room.
constexpr const char* kBenchBannerSheet =
    "QLabel { background: #b00020; color: white; font-weight: bold; padding: 6px; }";
constexpr const char* kBenchEstopSheet =
    "QPushButton { background: #d00000; color: white; font-weight: bold; border: 3px solid #600000;"
    " border-radius: 6px; padding: 6px 18px; }"
    "QPushButton:pressed { background: #800000; }";

/// The side dock's widest (pixels): the 3D view keeps most of a 1280-pixel screen.
constexpr int kBenchMaxDockWidth = 460;

const rig::ComponentView* bench_component(const rig::SessionSnapshot& s, const char* name) {
  for (const rig::ComponentView& c : s.components) {
    if (c.name == name) return &c;
  }
  return nullptr;
}

}  // namespace

BenchWindow::BenchWindow(rig::Session& session, CommandPort& port, QWidget* parent)
    : QMainWindow(parent), session_(&session), port_(&port) {
  build();
  apply_style();
  timer_ = new QTimer(this);
  timer_->setTimerType(Qt::PreciseTimer);
  connect(timer_, &QTimer::timeout, this, &BenchWindow::refresh);
  timer_->start(kFramePeriod);
}

BenchWindow::~BenchWindow() = default;

void BenchWindow::build() {
  setObjectName("bench_window");

  // The e-stop's toolbar: always there (not movable, not closable from the context menu).
  auto* bar = new QToolBar("emergency stop", this);
  bar->setObjectName("estop_toolbar");
  bar->setMovable(false);
  bar->setFloatable(false);
  bar->toggleViewAction()->setEnabled(false);
  bar->toggleViewAction()->setVisible(false);
  estop_ = new QPushButton("EMERGENCY STOP", bar);
  estop_->setObjectName("estop_button");
  estop_->setToolTip("Stops the tilt table at once and latches its e-stop (Esc); Reset in the table panel releases it");
  estop_->setStyleSheet(kBenchEstopSheet);
  estop_->setShortcut(QKeySequence(Qt::Key_Escape));
  connect(estop_, &QPushButton::clicked, this, &BenchWindow::emergency_stop);
  bar->addWidget(estop_);
  bar->addSeparator();
  reset_view_ = bar->addAction("Reset view");
  reset_view_->setShortcut(QKeySequence(QStringLiteral("Ctrl+R")));
  reset_view_->setToolTip("Puts the 3D view's camera back (Ctrl+R)");
  auto* panels = bar->addAction("Panels");
  panels->setCheckable(true);
  panels->setToolTip("Shows or hides the panels at the side (F9); projector mode hides them");
  panels->setShortcut(QKeySequence(Qt::Key_F9));
  panels_action_ = panels;
  auto* projector = bar->addAction("Projector");
  projector->setToolTip("Full screen with large fonts and thick lines (F11)");
  addToolBar(Qt::TopToolBarArea, bar);

  auto* central = new QWidget(this);
  auto* layout = new QVBoxLayout(central);
  layout->setContentsMargins(0, 0, 0, 0);
  layout->setSpacing(0);
  banner_ = new QLabel(central);
  banner_->setObjectName("problem_banner");
  banner_->setStyleSheet(kBenchBannerSheet);
  banner_->setWordWrap(true);
  banner_->setTextFormat(Qt::PlainText);
  banner_->hide();
  layout->addWidget(banner_);
  splitter_ = new QSplitter(Qt::Vertical, central);
  build_scene();
  below_ = new QTabWidget(splitter_);
  below_->setObjectName("below_tabs");
  splitter_->addWidget(below_);
  below_->hide();  // shown with the first tab
  splitter_->setStretchFactor(0, 3);
  splitter_->setStretchFactor(1, 2);
  layout->addWidget(splitter_, 1);
  setCentralWidget(central);
  connect(projector, &QAction::triggered, this, &BenchWindow::toggle_projector);

  dock_ = new QDockWidget("Bench", this);
  dock_->setObjectName("panel_dock");
  dock_->setFeatures(QDockWidget::DockWidgetMovable);
  side_scroll_ = new QScrollArea(dock_);
  side_scroll_->setWidgetResizable(true);
  side_scroll_->setHorizontalScrollBarPolicy(Qt::ScrollBarAlwaysOff);
  auto* side = new QWidget(side_scroll_);
  side_layout_ = new QVBoxLayout(side);
  side_layout_->addStretch(1);
  side_scroll_->setWidget(side);
  dock_->setWidget(side_scroll_);
  addDockWidget(Qt::RightDockWidgetArea, dock_);
  dock_->hide();  // shown with the first panel
  panels_action_->setEnabled(false);
  connect(panels_action_, &QAction::toggled, dock_, &QDockWidget::setVisible);
  connect(dock_, &QDockWidget::visibilityChanged, panels_action_, [this](bool) {
    panels_action_->setChecked(!dock_->isHidden());
  });

  status_line_ = new QLabel(this);
  status_line_->setObjectName("status_line");
  statusBar()->addWidget(status_line_, 1);

  auto* f11 = new QShortcut(QKeySequence(Qt::Key_F11), this);
  connect(f11, &QShortcut::activated, this, &BenchWindow::toggle_projector);
}

void BenchWindow::build_scene() {
  setWindowTitle(QString::fromStdString("RedLab — " + session_->block().name() + " — " +
                                        session_->config().source_text));
  scene_ = new SceneView(session_->block(), session_->config().table.R_BtoT);
  scene_->setObjectName("scene_view");
  splitter_->insertWidget(0, scene_);
  views_.insert(views_.begin(), scene_);
  connect(reset_view_, &QAction::triggered, scene_, &SceneView::reset_camera);
  connect(this, &BenchWindow::style_changed, scene_, &SceneView::set_style);
}

void BenchWindow::rebind(rig::Session& session, CommandPort& port) {
  if (below_->isVisible()) split_sizes_ = splitter_->sizes();
  // The views first: they hold the previous Session (and its port) and must not see it again.
  for (QWidget* w : view_widgets_) delete w;  // a deleted tab page or box leaves its tab or layout
  view_widgets_.clear();
  views_.clear();
  below_->hide();
  // The same block on the same mounting (a replay's seek backward, the same file again): the 3D
  // view stays (building a VTK widget costs the GUI thread tens of milliseconds); it draws the
  // next Session's frames as it drew the previous one's.
  const estimators::Block& was = session_->block();
  const estimators::Block& next = session.block();
  const bool same_scene = was.name() == next.name() && was.channel_count() == next.channel_count() &&
                          (was.N() - next.N()).cwiseAbs().maxCoeff() == 0.0 &&
                          session_->config().table.R_BtoT == session.config().table.R_BtoT;
  session_ = &session;
  port_ = &port;
  if (same_scene) {
    views_.push_back(scene_);
    setWindowTitle(QString::fromStdString("RedLab — " + session_->block().name() + " — " +
                                          session_->config().source_text));
  } else {
    delete scene_;
    build_scene();
    scene_->set_style(style_);
  }
  snapshot_ = rig::SessionSnapshot{};
  new_events_.clear();
  last_event_ = 0;
  held_.clear();
  problems_.clear();
  estop_refusal_.clear();
  if (fixed_panels_ == 0) {
    panels_action_->setChecked(false);  // hides the dock; the next side view shows it again
    panels_action_->setEnabled(false);
  }
  update_banner();
}

void BenchWindow::add_fixed_panel(QWidget* widget, const QString& title, bool top) {
  auto* box = new QGroupBox(title);
  box->setObjectName("fixed_panel");
  auto* l = new QVBoxLayout(box);
  l->setContentsMargins(4, 4, 4, 4);
  l->addWidget(widget);
  if (top) {
    side_layout_->insertWidget(fixed_top_, box);  // above the views' panels
    ++fixed_top_;
  } else {
    side_layout_->insertWidget(side_layout_->count() - 1, box);  // at the end, before the stretch
    ++fixed_bottom_;
  }
  ++fixed_panels_;
  side_scroll_->setMinimumWidth(std::min(kBenchMaxDockWidth, side_scroll_->widget()->sizeHint().width() +
                                                                 side_scroll_->verticalScrollBar()->sizeHint().width()));
  panels_action_->setEnabled(true);
  if (!style_.projector) panels_action_->setChecked(true);
}

void BenchWindow::add_view(FrameView* view, QWidget* widget, ViewPlace where, const QString& title) {
  if (view != nullptr) views_.push_back(view);
  if (widget == nullptr) return;
  switch (where) {
    case ViewPlace::kBelow:
      below_->addTab(widget, title);
      if (below_->count() == 1) {
        // The first tab: the split as it was before a rebind(), or the 3D view three fifths and
        // the tabs two (whatever the tab's size hint).
        const int h = std::max(splitter_->height(), 500);
        splitter_->setSizes(split_sizes_.size() == 2 ? split_sizes_ : QList<int>{h * 3 / 5, h * 2 / 5});
      }
      below_->show();
      view_widgets_.push_back(widget);
      break;
    case ViewPlace::kSide: {
      auto* box = new QGroupBox(title);
      auto* l = new QVBoxLayout(box);
      l->setContentsMargins(4, 4, 4, 4);
      l->addWidget(widget);
      side_layout_->insertWidget(side_layout_->count() - 1 - fixed_bottom_, box);  // above the bottom fixed panels
      view_widgets_.push_back(box);
      // Wide enough for the widest panel (no horizontal scrolling), within reason.
      side_scroll_->setMinimumWidth(std::min(kBenchMaxDockWidth, side_scroll_->widget()->sizeHint().width() +
                                                                     side_scroll_->verticalScrollBar()->sizeHint().width()));
      panels_action_->setEnabled(true);
      if (!style_.projector) panels_action_->setChecked(true);
      break;
    }
    case ViewPlace::kNone:
      widget->setParent(this);
      view_widgets_.push_back(widget);
      break;
  }
}

void BenchWindow::set_running(bool running) {
  if (running) {
    timer_->start(kFramePeriod);
  } else {
    timer_->stop();
  }
}

void BenchWindow::refresh() {
  session_->snapshot(snapshot_);
  new_events_.clear();
  last_event_ = session_->events_since(last_event_, new_events_);
  take_events();
  const Frame frame{snapshot_, new_events_, selection_};
  for (FrameView* v : views_) v->show_frame(frame);
  update_banner();
  update_status_line();
  ++frames_;
}

void BenchWindow::take_events() {
  for (const rig::SessionEvent& e : new_events_) {
    using Kind = rig::SessionEvent::Kind;
    if (e.kind == Kind::kCommand &&
        (e.status == rig::CommandStatus::kRefused || e.status == rig::CommandStatus::kFailed)) {
      std::string command;
      if (const auto o = port_->outcome(e.command_id)) command = o->command;
      held_.push_back({e.t_s + kProblemHold_s,
                       fmt::format("{} '{}' {}: {}", e.source.empty() ? "command" : e.source, command,
                                   rig::to_string(e.status), e.text)});
    } else if (e.kind == Kind::kTable && e.text.find("lost") != std::string::npos) {
      held_.push_back({e.t_s + kProblemHold_s, "tilt table: " + e.text});
    }
  }
  const double now = snapshot_.t_s;
  std::erase_if(held_, [now](const HeldProblem& p) { return p.until_s < now; });
}

void BenchWindow::update_banner() {
  problems_.clear();
  for (const rig::ComponentView& c : snapshot_.components) {
    if (c.state == rig::ComponentState::kError) {
      problems_.push_back(c.name + ": " + (c.error.empty() ? std::string("failed") : c.error));
    }
  }
  const rig::ComponentView* table = bench_component(snapshot_, "tilt table");
  if (table != nullptr && table->state == rig::ComponentState::kActive && !snapshot_.table.connected &&
      session_->config().replay == nullptr) {
    problems_.push_back("tilt table: link lost (" + snapshot_.table.endpoint + "); reconnecting every second");
  }
  if (snapshot_.table.have_status) {
    const rig::TableStatus& st = snapshot_.table.status;
    if (st.estop) {
      problems_.push_back("tilt table: emergency stop latched; press Reset in the table panel to release it");
    }
    if (st.fault != rig::TableFault::kNone) {
      problems_.push_back(fmt::format("tilt table: {} fault on the {} axis; the table holds still until Reset",
                                      rig::to_string(st.fault), rig::to_string(st.fault_axis)));
    }
  }
  if (!estop_refusal_.empty()) problems_.push_back("emergency stop refused: " + estop_refusal_);
  for (const HeldProblem& p : held_) problems_.push_back(p.text);

  if (problems_.empty()) {
    banner_->hide();
    return;
  }
  std::string text;
  for (const std::string& p : problems_) text += (text.empty() ? "" : "\n") + p;
  const QString q = QString::fromStdString(text);
  if (banner_->text() != q) banner_->setText(q);
  banner_->show();
}

void BenchWindow::update_status_line() {
  const rig::SessionSnapshot& s = snapshot_;
  std::string fdi = "no sample yet";
  if (s.have_sample) {
    const estimators::FdiResult& r = s.sample.bank.fdi;
    fdi = fmt::format("fdi {}  mask {}/{}", estimators::to_string(r.state), r.mask.count(),
                      session_->block().channel_count());
  }
  const std::string text = fmt::format(
      "t = {:.1f} s   sets {}   lost {}   {}   table {}   {}", s.t_s, s.link.sets_processed, s.link.sets_lost(), fdi,
      s.table.have_status ? rig::table_state_word(s.table.status) : "unknown", session_->config().source_text);
  status_line_->setText(QString::fromStdString(text));
}

void BenchWindow::emergency_stop() {
  const SentCommand sent = port_->send("estop");
  estop_refusal_ = sent.id == 0 ? sent.refusal : std::string();
  update_banner();
}

void BenchWindow::set_projector(bool on) {
  if (on == style_.projector) return;
  style_ = on ? projector_style() : normal_style();
  // The room sees the 3D view and the charts; the panels (F9) are the operator's.
  if (panels_action_->isEnabled()) panels_action_->setChecked(!on);
  if (on) {
    was_maximized_ = isMaximized();
    showFullScreen();
  } else if (was_maximized_) {
    showMaximized();
  } else {
    showNormal();
  }
  apply_style();
}

void BenchWindow::apply_style() {
  QFont f = font();
  f.setPointSize(style_.font_pt);
  setFont(f);
  estop_->setMinimumHeight(style_.projector ? 64 : 40);
  QFont ef = f;
  ef.setPointSize(style_.font_pt + (style_.projector ? 6 : 3));
  ef.setBold(true);
  estop_->setFont(ef);
  emit style_changed(style_);
}

}  // namespace redlab::gui
