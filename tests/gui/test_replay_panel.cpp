// The replay panel (gui/window/replay/replay_panel.hpp) on a synthetic recording
// (tests/support/synthetic_session.hpp: n4-octa at rest, 500 sets/s for 6 s, sets from session
// time 1 s), under a private X display:
//   - opened, it stands paused at the first set; Play (the button) at 4× (the speed box) moves the
//     clock; Pause (the button) stops it: over a wait, the time label, the session clock and the
//     sets processed do not move;
//   - a seek forward (on the running replay) and a seek backward (the slider: a new Session,
//     announced by sessionChanged) each stand at the last set before their time, paused;
//   - a file that is not a session file is refused in plain words naming it, and the replay that
//     was open goes on.
#include <gtest/gtest.h>

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>

#include <QApplication>
#include <QComboBox>
#include <QLabel>
#include <QPushButton>
#include <QSlider>
#include <QSurfaceFormat>
#include <QTest>
#include <QVTKOpenGLNativeWidget.h>

#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/session.hpp"
#include "synthetic_session.hpp"
#include "window/replay/replay_panel.hpp"

namespace redlab::gui {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

constexpr double kReplayRate_Hz = 500.0;
constexpr double kPeriod_s = 1.0 / kReplayRate_Hz;

QApplication& replay_app() {
  static OffscreenDisplay display;
  static int argc = 1;
  static char name[] = "test_gui_replay_panel";
  static char* argv[] = {name, nullptr};
  static QApplication* app = [] {
    QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
    return new QApplication(argc, argv);
  }();
  return *app;
}

bool replay_wait(const std::function<bool()>& done, std::chrono::milliseconds limit = 30s) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    QApplication::processEvents();
    if (done()) return true;
    QTest::qWait(10);
  }
  return done();
}

/// Runs the event loop for `span` (the panel's timer keeps refreshing the labels meanwhile).
void replay_spin(std::chrono::milliseconds span) {
  const auto end = std::chrono::steady_clock::now() + span;
  while (std::chrono::steady_clock::now() < end) {
    QApplication::processEvents();
    QTest::qWait(10);
  }
}

/// Paused, with every set handed out processed: the clock can no longer move.
bool settled(const ReplayPanel& p) {
  const rig::ReplayFeed& feed = *p.session()->config().replay;
  const rig::ReplayProgress g = feed.progress();
  return p.paused() && g.processed == g.delivered;
}

TEST(ReplayPanel, PlaysPausesAndSeeksARecordingAndRefusesAFileThatIsNone) {
  (void)replay_app();
  const fs::path dir = fs::path(testing::TempDir()) / ("redlab_replay_panel_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const fs::path file = dir / "group3.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 6.0;
  spec.rate_Hz = kReplayRate_Hz;
  spec.batch = 500;
  ASSERT_EQ(test::write_synthetic_session(file, spec), 3000U);

  ReplayPanel panel;
  panel.resize(800, 160);
  panel.show();
  int changed = 0;  // sessionChanged() signals
  QObject::connect(&panel, &ReplayPanel::sessionChanged, [&changed](rig::Session*) { ++changed; });
  ASSERT_TRUE(panel.open_file(QString::fromStdString(file.string()))) << panel.message().toStdString();
  ASSERT_NE(panel.session(), nullptr);
  EXPECT_EQ(changed, 1);
  EXPECT_NEAR(panel.first_s(), 1.0, 1e-9);
  EXPECT_NEAR(panel.last_s(), 1.0 + 2999 * kPeriod_s, 1e-9);
  EXPECT_TRUE(panel.paused());
  EXPECT_NE(panel.file_label()->text().indexOf(QStringLiteral("group3.sqlite")), -1);
  replay_spin(200ms);
  EXPECT_EQ(panel.session()->config().replay->progress().delivered, 0U) << "it plays before Play";

  // 4× from the speed box, then Play.
  const int four = panel.speed_box()->findData(4.0);
  ASSERT_GE(four, 0);
  panel.speed_box()->setCurrentIndex(four);
  emit panel.speed_box()->activated(four);
  EXPECT_EQ(panel.session()->config().replay->pacing().speed, 4.0);
  QTest::mouseClick(panel.play_button(), Qt::LeftButton);
  EXPECT_FALSE(panel.paused());
  EXPECT_EQ(panel.play_button()->text(), QStringLiteral("Pause"));
  ASSERT_TRUE(replay_wait([&] { return panel.clock_s() >= 2.5; })) << panel.time_text().toStdString();

  // Pause: the time label, the session clock and the sets stop.
  QTest::mouseClick(panel.play_button(), Qt::LeftButton);
  ASSERT_TRUE(replay_wait([&] { return settled(panel); }));
  replay_spin(100ms);  // a refresh after the last set
  const QString label_at_pause = panel.time_label()->text();
  const double clock_at_pause = panel.session()->now_s();
  const std::uint64_t sets_at_pause = panel.session()->config().replay->progress().processed;
  EXPECT_LT(clock_at_pause, panel.last_s()) << "it reached the end before the pause";
  (void)panel.grab().save(QString::fromStdString((dir / "replay_paused.png").string()));
  replay_spin(500ms);  // at 4× that is 1 000 sets, had it gone on
  EXPECT_EQ(panel.time_label()->text(), label_at_pause);
  EXPECT_EQ(panel.session()->now_s(), clock_at_pause);
  EXPECT_EQ(panel.session()->config().replay->progress().processed, sets_at_pause);
  EXPECT_EQ(panel.play_button()->text(), QStringLiteral("Play"));
  EXPECT_EQ(label_at_pause, QStringLiteral("%1 s / %2 s").arg(clock_at_pause, 0, 'f', 2).arg(panel.last_s(), 0, 'f', 2));

  // Seek forward on the running replay: the same Session, paused at the last set before 5 s.
  rig::Session* before = panel.session();
  panel.seek(5.0);
  ASSERT_TRUE(replay_wait([&] { return !panel.seeking() && settled(panel); }));
  EXPECT_EQ(panel.session(), before);
  EXPECT_LT(panel.session()->now_s(), 5.0);
  EXPECT_GE(panel.session()->now_s(), 5.0 - kPeriod_s - 1e-9);
  replay_spin(100ms);
  EXPECT_EQ(panel.time_label()->text(), QStringLiteral("%1 s / %2 s").arg(panel.clock_s(), 0, 'f', 2).arg(panel.last_s(), 0, 'f', 2));

  // Seek backward with the slider: a new replay from the start, paused before 2 s.
  QSlider* slider = panel.seek_slider();
  slider->setSliderDown(true);
  slider->setSliderPosition(2000);  // ms of session time
  slider->setSliderDown(false);     // released: seeks
  ASSERT_TRUE(replay_wait([&] { return !panel.seeking() && settled(panel); }));
  EXPECT_EQ(changed, 2) << "a seek backward is a new Session";
  EXPECT_NE(panel.session(), nullptr);
  EXPECT_LT(panel.session()->now_s(), 2.0);
  EXPECT_GE(panel.session()->now_s(), 2.0 - kPeriod_s - 1e-9);
  // 1 s … 2 s holds 500 sets: every one before 2 s was processed, none after.
  EXPECT_EQ(panel.session()->config().replay->progress().processed, 500U);

  // Not a session file: refused in plain words, naming it; the replay stays.
  const fs::path junk = dir / "notes.sqlite";
  {
    std::ofstream f(junk);
    f << "these are my notes, not a recording\n";
  }
  rig::Session* kept = panel.session();
  EXPECT_FALSE(panel.open_file(QString::fromStdString(junk.string())));
  EXPECT_EQ(panel.message().indexOf(QStringLiteral("Cannot replay")), 0) << panel.message().toStdString();
  EXPECT_NE(panel.message().indexOf(QStringLiteral("not a RedLab session file")), -1) << panel.message().toStdString();
  EXPECT_NE(panel.message().indexOf(QString::fromStdString(junk.string())), -1) << panel.message().toStdString();
  EXPECT_EQ(panel.session(), kept);
  EXPECT_EQ(changed, 2);
  (void)panel.grab().save(QString::fromStdString((dir / "replay_refused.png").string()));
  std::printf("[ shots    ] %s\n", dir.string().c_str());
}

}  // namespace
}  // namespace redlab::gui
