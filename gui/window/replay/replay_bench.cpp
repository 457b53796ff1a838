#include "window/replay/replay_bench.hpp"

#include <utility>

#include <QPushButton>
#include <QTimer>
#include <QVBoxLayout>
#include <fmt/format.h>

#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/session_command.hpp"
#include "window/panels/recording_panel.hpp"

namespace redlab::gui {

namespace {
/// How often the live window looks whether its recording panel records (ms): Open waits for it.
constexpr int kReplayBenchPoll_ms = 200;
}  // namespace

std::string replay_table_refusal(const rig::Session& session) {
  const std::shared_ptr<rig::ReplayFeed>& feed = session.config().replay;
  return fmt::format("a recording cannot be moved (the table is played back from {})",
                     feed ? feed->path().string() : std::string("the session file"));
}

SentCommand ReplayCommandPort::send(const std::string& text) {
  try {
    const rig::SessionCommand c = rig::session_command(session_, text);
    if (c.kind == rig::SessionCommand::Kind::kTable) return {0, replay_table_refusal(session_)};
  } catch (const rig::SessionCommandError& e) {
    return {0, e.what()};
  }
  return inner_.send(text);
}

ReplayBench::ReplayBench(rig::Session& live, CommandPort& live_port, BenchViewsOptions views)
    : live_(&live), live_port_(&live_port), views_(std::move(views)) {
  panel_ = new ReplayPanel;
  build_window(live, live_port);
  add_bench_views(*window_, live, live_port, views_);
  shown_port_ = live_port_;
  shown_replay_ = false;
  update_controls();
}

ReplayBench::ReplayBench(const QString& file, BenchViewsOptions views) : views_(std::move(views)) {
  auto panel = std::make_unique<ReplayPanel>();
  if (!panel->open_file(file)) throw ReplayOpenError(panel->message().toStdString());
  panel_ = panel.release();  // the window's dock owns it from build_window() on
  rig::Session& session = *panel_->session();
  replay_port_ = std::make_unique<ReplayCommandPort>(session);
  build_window(session, *replay_port_);
  BenchViewsOptions v = views_;
  v.replay = true;
  add_bench_views(*window_, session, *replay_port_, v);
  shown_port_ = replay_port_.get();
  shown_replay_ = true;
  update_controls();
}

ReplayBench::~ReplayBench() {
  window_->set_running(false);
  // The views over the replay's Session go before the panel that owns it.
  panel_->setParent(nullptr);
  window_.reset();
  delete panel_;
}

void ReplayBench::build_window(rig::Session& session, CommandPort& port) {
  window_ = std::make_unique<BenchWindow>(session, port);
  auto* box = new QWidget;
  auto* layout = new QVBoxLayout(box);
  layout->setContentsMargins(0, 0, 0, 0);
  layout->addWidget(panel_);
  // The side dock is narrow: a long file name wraps instead of widening the dock.
  panel_->file_label()->setWordWrap(true);
  if (live_ != nullptr) {
    live_button_ = new QPushButton(tr("Back to the live bench"), box);
    live_button_->setObjectName("back_to_live_button");
    live_button_->setToolTip(tr("Shows the live bench again; the replay stays where it stands, paused"));
    layout->addWidget(live_button_);
    connect(live_button_, &QPushButton::clicked, this, &ReplayBench::show_live);
    // The live bench's recording panel cannot follow the window to a replay: Open waits for it.
    auto* poll = new QTimer(this);
    connect(poll, &QTimer::timeout, this, &ReplayBench::update_controls);
    poll->start(kReplayBenchPoll_ms);
  }
  // A replay's window: the player first. A live window: the replay after the bench's panels.
  window_->add_fixed_panel(box, tr("Replay"), live_ == nullptr);
  connect(panel_, &ReplayPanel::sessionChanged, this, &ReplayBench::on_session_changed);
  // Play or a seek on the panel while the live bench is shown: show the replay that moves.
  connect(panel_->play_button(), &QPushButton::clicked, this, &ReplayBench::show_replay);
  connect(panel_->seek_slider(), &QAbstractSlider::sliderReleased, this, &ReplayBench::show_replay);
}

void ReplayBench::on_session_changed(rig::Session* session) {
  if (session == nullptr) return;
  auto port = std::make_unique<ReplayCommandPort>(*session);
  BenchViewsOptions v = views_;
  v.replay = true;
  window_->rebind(*session, *port);  // the views over the previous Session (and its port) go now
  replay_port_ = std::move(port);
  add_bench_views(*window_, *session, *replay_port_, v);
  shown_port_ = replay_port_.get();
  shown_replay_ = true;
  update_controls();
}

void ReplayBench::show_replay() {
  if (shown_replay_ || panel_->session() == nullptr) return;
  on_session_changed(panel_->session());
}

void ReplayBench::show_live() {
  if (live_ == nullptr || !shown_replay_) return;
  panel_->pause();
  window_->rebind(*live_, *live_port_);
  add_bench_views(*window_, *live_, *live_port_, views_);
  shown_port_ = live_port_;
  shown_replay_ = false;
  update_controls();
}

void ReplayBench::update_controls() {
  if (live_button_ != nullptr) live_button_->setEnabled(shown_replay_ && panel_->is_open());
  if (live_ == nullptr) return;
  bool recording = false;
  if (!shown_replay_) {
    if (auto* rec = window_->findChild<RecordingPanel*>()) recording = rec->recorder() != nullptr;
  }
  panel_->open_button()->setEnabled(!recording);
  panel_->open_button()->setToolTip(recording ? tr("Stop the recording first: the window shows one session at a time")
                                              : tr("Opens a session file and shows its replay in this window"));
}

}  // namespace redlab::gui
