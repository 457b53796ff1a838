#include "window/replay/replay_panel.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <utility>

#include <fmt/format.h>

#include <QComboBox>
#include <QFileDialog>
#include <QFileInfo>
#include <QGridLayout>
#include <QHBoxLayout>
#include <QLabel>
#include <QPushButton>
#include <QSlider>
#include <QTimer>

#include "redlab/rig/session_file.hpp"

namespace redlab::gui {

namespace {
/// How often the panel reads the feed (ms): 20 updates a second keep the time label smooth.
constexpr int kReplayRefresh_ms = 50;
/// Slider steps per session second: one per millisecond.
constexpr double kSliderSteps_per_s = 1000.0;

QString replay_speed_text(double speed) {
  return QString::fromStdString(fmt::format("{:g}×", speed));
}
}  // namespace

ReplayPanel::ReplayPanel(QWidget* parent) : QWidget(parent) {
  open_button_ = new QPushButton(tr("Open session file…"), this);
  file_label_ = new QLabel(tr("no session file open"), this);
  file_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  play_button_ = new QPushButton(tr("Play"), this);
  play_button_->setEnabled(false);
  speed_box_ = new QComboBox(this);
  for (const double s : kReplaySpeeds) speed_box_->addItem(replay_speed_text(s), s);
  speed_box_->addItem(tr("fast"), 0.0);
  speed_box_->setCurrentIndex(2);  // 1×
  speed_box_->setToolTip(tr("recorded seconds per second; fast: as fast as the estimators go"));
  slider_ = new QSlider(Qt::Horizontal, this);
  slider_->setEnabled(false);
  slider_->setToolTip(tr("seek: the replay runs from the start to this time without drawing, then pauses"));
  time_label_ = new QLabel(this);
  message_label_ = new QLabel(this);
  message_label_->setWordWrap(true);
  message_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);

  auto* grid = new QGridLayout(this);
  grid->addWidget(open_button_, 0, 0);
  grid->addWidget(file_label_, 0, 1, 1, 3);
  grid->addWidget(play_button_, 1, 0);
  grid->addWidget(speed_box_, 1, 1);
  grid->addWidget(slider_, 1, 2);
  grid->addWidget(time_label_, 1, 3);
  grid->addWidget(message_label_, 2, 0, 1, 4);
  grid->setColumnStretch(2, 1);

  connect(open_button_, &QPushButton::clicked, this, [this] { choose_file(); });
  connect(play_button_, &QPushButton::clicked, this, [this] { paused() ? play() : pause(); });
  connect(speed_box_, QOverload<int>::of(&QComboBox::activated), this, [this](int i) { on_speed_chosen(i); });
  connect(slider_, &QSlider::sliderReleased, this, [this] { seek(slider_to_s(slider_->value())); });
  // A click or a key on the slider (not a drag) seeks too.
  connect(slider_, &QSlider::actionTriggered, this, [this](int action) {
    if (action != QAbstractSlider::SliderMove && !slider_->isSliderDown()) {
      QTimer::singleShot(0, this, [this] { seek(slider_to_s(slider_->sliderPosition())); });
    }
  });
  timer_ = new QTimer(this);
  connect(timer_, &QTimer::timeout, this, [this] { refresh(); });
  timer_->start(kReplayRefresh_ms);
  refresh();
}

ReplayPanel::~ReplayPanel() {
  if (session_) session_->stop();
}

void ReplayPanel::choose_file() {
  const QString path = QFileDialog::getOpenFileName(this, tr("Open a session file"), QString(),
                                                    tr("Session files (*.sqlite *.db);;All files (*)"));
  if (!path.isEmpty()) (void)open_file(path);
}

void ReplayPanel::show_message(const QString& text, bool problem) {
  message_label_->setText(text);
  message_label_->setStyleSheet(problem ? QStringLiteral("color: #b00020; font-weight: bold;") : QString());
}

bool ReplayPanel::open_file(const QString& path) {
  std::unique_ptr<rig::SessionReplay> replay;
  try {
    rig::ReplayOptions o;
    o.pacing.speed = speed_;
    o.pacing.fast = fast_;
    replay = std::make_unique<rig::SessionReplay>(std::filesystem::path(path.toStdString()), o);
  } catch (const std::exception& e) {
    // The reader's message names the file already when it can (SessionFileError does).
    const QString why = QString::fromStdString(e.what());
    show_message(why.contains(path) ? tr("Cannot replay it: %1").arg(why) : tr("Cannot replay %1: %2").arg(path, why),
                 true);
    return false;
  }
  if (replay->span().empty) {
    show_message(tr("Cannot replay %1: it holds no sample set (a recording stopped before the first one)").arg(path),
                 true);
    return false;
  }
  std::swap(replay_, replay);
  const rig::SetSpan& span = replay_->span();
  const std::int64_t zero = replay_->metadata().session_clock_zero_ns;
  first_s_ = static_cast<double>(span.first_host_ns - zero) * 1e-9;
  last_s_ = static_cast<double>(span.last_host_ns - zero) * 1e-9;
  if (!restart_at(first_s_)) {
    std::swap(replay_, replay);  // keep what ran before
    return false;
  }
  QString what = QFileInfo(path).fileName();
  const rig::SessionMetadata& m = replay_->metadata();
  what += tr(" — %1, block %2, %3 sets, %4 s").arg(QString::fromStdString(m.rig), QString::fromStdString(m.block))
              .arg(replay_->counts().sets)
              .arg(last_s_ - first_s_, 0, 'f', 1);
  file_label_->setText(what);
  file_label_->setToolTip(path);
  std::string notes;
  for (const std::string& c : replay_->caveats()) notes += (notes.empty() ? "" : "\n") + c;
  for (const std::string& n : replay_->notes()) notes += (notes.empty() ? "" : "\n") + n;
  show_message(QString::fromStdString(notes), false);
  slider_->setRange(s_to_slider(first_s_), s_to_slider(last_s_));
  slider_->setEnabled(true);
  play_button_->setEnabled(true);
  refresh();
  return true;
}

void ReplayPanel::apply_pacing(rig::ReplayFeed& feed) const {
  (void)feed.set_speed(speed_);
  feed.set_fast(fast_);
}

bool ReplayPanel::restart_at(double t_s) {
  auto session = std::make_unique<rig::Session>(replay_->session_config());
  std::shared_ptr<rig::ReplayFeed> feed = session->config().replay;
  apply_pacing(*feed);
  // Paused before its first set, or going as fast as it can to the last set before t_s.
  if (t_s <= first_s_) {
    feed->pause();
  } else {
    feed->pause_before(t_s);
  }
  const rig::Transition started = session->start();
  if (!started.ok()) {
    session->stop();
    show_message(tr("Cannot replay %1: %2")
                     .arg(QString::fromStdString(replay_->path().string()), QString::fromStdString(started.message)),
                 true);
    return false;
  }
  std::unique_ptr<rig::Session> old = std::move(session_);
  session_ = std::move(session);
  feed_ = std::move(feed);
  failed_ = false;
  emit sessionChanged(session_.get());
  if (old) old->stop();
  return true;
}

void ReplayPanel::play() {
  if (!feed_) return;
  if (at_end() || failed_) {
    if (!restart_at(first_s_)) return;
  }
  feed_->resume();
  refresh();
}

void ReplayPanel::pause() {
  if (!feed_) return;
  feed_->pause();
  refresh();
}

bool ReplayPanel::set_speed(double speed) {
  if (!(speed > 0.0) || !std::isfinite(speed)) return false;
  speed_ = speed;
  fast_ = false;
  if (feed_) apply_pacing(*feed_);
  const int i = speed_box_->findData(speed);
  if (i >= 0) speed_box_->setCurrentIndex(i);
  return true;
}

void ReplayPanel::set_fast() {
  fast_ = true;
  if (feed_) apply_pacing(*feed_);
  speed_box_->setCurrentIndex(speed_box_->count() - 1);
}

void ReplayPanel::on_speed_chosen(int index) {
  const double s = speed_box_->itemData(index).toDouble();
  if (s > 0.0) {
    (void)set_speed(s);
  } else {
    set_fast();
  }
}

void ReplayPanel::seek(double t_s) {
  if (!feed_) return;
  t_s = std::clamp(t_s, first_s_, last_s_);
  // Forward, on a replay still going: it runs on to T. Backward (or after the end): from the start.
  const bool forward = !at_end() && !failed_ && t_s > clock_s() &&
                       (feed_->pause_before_ns() == INT64_MAX ||
                        static_cast<double>(feed_->pause_before_ns() - feed_->session_clock_zero_ns()) * 1e-9 <= t_s);
  if (forward) {
    feed_->pause_before(t_s);
  } else {
    (void)restart_at(t_s);
  }
  refresh();
}

bool ReplayPanel::paused() const noexcept { return !feed_ || (feed_->paused() && !seeking()); }

bool ReplayPanel::seeking() const noexcept { return feed_ && feed_->pause_before_ns() != INT64_MAX && !at_end(); }

bool ReplayPanel::at_end() const noexcept { return feed_ && feed_->finished(); }

double ReplayPanel::clock_s() const noexcept {
  if (!feed_) return 0.0;
  const rig::ReplayProgress p = feed_->progress();
  if (p.processed == 0) return first_s_;  // nothing processed: it stands at its first set
  return static_cast<double>(feed_->now_ns() - feed_->session_clock_zero_ns()) * 1e-9;
}

QString ReplayPanel::message() const { return message_label_->text(); }

QString ReplayPanel::time_text() const {
  return QStringLiteral("%1 s / %2 s").arg(clock_s(), 0, 'f', 2).arg(last_s_, 0, 'f', 2);
}

double ReplayPanel::slider_to_s(int value) const noexcept { return static_cast<double>(value) / kSliderSteps_per_s; }

int ReplayPanel::s_to_slider(double t_s) const noexcept {
  return static_cast<int>(std::lround(std::max(0.0, t_s) * kSliderSteps_per_s));
}

void ReplayPanel::refresh() {
  if (!feed_) {
    time_label_->setText(tr("– s / – s"));
    return;
  }
  // A replay that stopped on a damaged set: the sensor board's component says why.
  if (!failed_ && session_) {
    rig::SessionSnapshot snap;
    session_->snapshot(snap);
    for (const rig::ComponentView& c : snap.components) {
      if (c.state == rig::ComponentState::kError) {
        failed_ = true;
        show_message(tr("The replay stopped at %1 s: %2")
                         .arg(clock_s(), 0, 'f', 2)
                         .arg(QString::fromStdString(c.error.empty() ? c.name + " failed" : c.error)),
                     true);
      }
    }
  }
  time_label_->setText(time_text());
  if (!slider_->isSliderDown()) {
    const QSignalBlocker block(slider_);
    slider_->setValue(s_to_slider(clock_s()));
  }
  if (seeking()) {
    play_button_->setText(tr("Seeking…"));
  } else if (at_end()) {
    play_button_->setText(tr("Play again"));
  } else {
    play_button_->setText(paused() ? tr("Play") : tr("Pause"));
  }
}

}  // namespace redlab::gui
