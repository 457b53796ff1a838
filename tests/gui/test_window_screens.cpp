// The bench window's screens, under a private Xvfb: the window over a real in-process simulated
// Session (the simulated rig in this process, its board on a pty and its table over Modbus TCP,
// as `redlab gui` runs it), grabbed to PNG files that the checks read back.
//   - connected and streaming: not blank; every working sensing axis' arrowhead is drawn in the
//     working colour where the view says it is; the estimates and the truth are drawn;
//   - a fault isolated: after "fault 3 bias-step 3" the detector takes sensor 3 out of the mask,
//     and the arrowheads of its two axes show the isolated colour at their pixels, while other
//     sensors' stay working;
//   - the table tilted: the scene turns the block with the table's actual attitude;
//   - the emergency stop: the button latches the table's e-stop, the banner says so in words, and a
//     move refused meanwhile shows its reason there;
//   - projector mode: larger text (the status line's and the e-stop's font) and still a full
//     picture;
//   - the wizard running: the calibration tab shown, a 6-position plan started, its rows in their
//     states (the first done, the next under way); the window's frame counter goes on rising
//     while the wizard moves the table and captures, and the 3D view is still drawn;
//   - a replay paused at a chosen time (`redlab gui --replay`: gui::ReplayBench over a synthetic
//     recording, tests/support/synthetic_session.hpp): seek to T, paused; the replay's time label
//     shows T, the session clock and the window's snapshot stay put over many frames, the 3D view
//     is drawn; the table panel and the e-stop refuse at once, saying a recording cannot be
//     moved; a seek backward (a new Session) rebinds the window to it;
//   - Open in a live window: the window shows the replay, and "Back to the live bench" returns
//     to the live Session with its views.
// The PNGs stay in the test's temporary directory (printed), for a person to look at.
//
// Colours are classified by their ratios, not matched exactly: the arrows are lit (ambient +
// diffuse, no specular), which scales the three channels of a colour by the same factor, so the
// ratios of the health colours (window_style.cpp) survive while the brightness varies. No test
// asserts a wall-clock time; waits are on conditions with generous timeouts.
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Geometry>

#include <QApplication>
#include <QFontInfo>
#include <QImage>
#include <QLabel>
#include <QPushButton>
#include <QTabWidget>
#include <QTableWidget>
#include <QSurfaceFormat>
#include <QVTKOpenGLNativeWidget.h>

#include <gtest/gtest.h>

#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "window/bench_views.hpp"
#include "synthetic_session.hpp"
#include "window/bench_window.hpp"
#include "window/command_port.hpp"
#include "window/panels/table_panel.hpp"
#include "window/replay/replay_bench.hpp"
#include "window/scene_view.hpp"
#include "window/wizard/calibration_pages.hpp"

namespace redlab::gui {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

/// The display and the QApplication, for every test of this binary.
class ScreensQtEnvironment final : public ::testing::Environment {
 public:
  void SetUp() override {
    display_ = std::make_unique<OffscreenDisplay>(OffscreenDisplay::Mode::kAlways);
    QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
    app_ = std::make_unique<QApplication>(argc_, argv_);
  }
  void TearDown() override {
    app_.reset();
    display_.reset();
  }

 private:
  int argc_{1};
  char name_[16] = "test_gui_window";
  char* argv_[2] = {name_, nullptr};
  std::unique_ptr<OffscreenDisplay> display_;
  std::unique_ptr<QApplication> app_;
};
[[maybe_unused]] ::testing::Environment* const kScreensQtEnvironment =
    ::testing::AddGlobalTestEnvironment(new ScreensQtEnvironment);

/// Runs the event loop until `done` or `timeout` (generous: a loaded 2-core machine under a
/// sanitizer); returns done().
bool screens_wait(const std::function<bool()>& done, std::chrono::milliseconds timeout = 30s) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    QApplication::processEvents(QEventLoop::AllEvents, 20);
    if (done()) return true;
    std::this_thread::sleep_for(5ms);
  }
  return done();
}

bool screens_isolated_like(QColor c) {
  return c.red() > 90 && c.green() < 0.45 * c.red() && c.blue() < 0.45 * c.red();
}
bool screens_working_like(QColor c) {
  return c.green() > 90 && c.red() < 0.6 * c.green() && c.blue() < 0.7 * c.green();
}

/// Pixels within `radius` of `p` (a square) that satisfy `pred`.
int screens_count_near(const QImage& img, QPoint p, int radius, const std::function<bool(QColor)>& pred) {
  int n = 0;
  for (int y = p.y() - radius; y <= p.y() + radius; ++y) {
    for (int x = p.x() - radius; x <= p.x() + radius; ++x) {
      if (x >= 0 && y >= 0 && x < img.width() && y < img.height() && pred(img.pixelColor(x, y))) ++n;
    }
  }
  return n;
}

/// Standard deviation of the pixels' grey level over `img` (0 for a blank picture).
double screens_grey_spread(const QImage& img) {
  double sum = 0.0;
  double sum2 = 0.0;
  const double n = static_cast<double>(img.width()) * img.height();
  for (int y = 0; y < img.height(); ++y) {
    for (int x = 0; x < img.width(); ++x) {
      const double g = qGray(img.pixel(x, y));
      sum += g;
      sum2 += g * g;
    }
  }
  const double mean = sum / n;
  return std::sqrt(std::max(0.0, sum2 / n - mean * mean));
}

/// The part of `img` (the whole window's grab) that `widget` covers.
QImage screens_part(const QImage& img, const QWidget& widget, const QWidget& window) {
  const QPoint tl = widget.mapTo(&window, QPoint(0, 0));
  return img.copy(QRect(tl, widget.size()));
}

fs::path screens_dir() {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab-window-screens-" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

/// A started in-process simulated session, its command port and the full window over it.
class WindowScreens : public ::testing::Test {
 protected:
  void SetUp() override {
    rig::SimBenchOptions o;
    o.rate_Hz = 200.0;
    o.seed = 11;
    session_ = std::make_unique<rig::Session>(rig::simulated_session_config(o));  // exe empty: in process
    const rig::Transition t = session_->start();
    ASSERT_TRUE(t.ok()) << t.message;
    port_ = std::make_unique<SessionCommandPort>(*session_);
    window_ = std::make_unique<BenchWindow>(*session_, *port_);
    add_bench_views(*window_, *session_, *port_);
    window_->resize(1260, 960);  // within the Xvfb screen (1280×1024)
    window_->show();
    // Streaming, with the table homed (the simulated table homes itself at start) and its truth known.
    ASSERT_TRUE(screens_wait([&] {
      const rig::SessionSnapshot& s = window_->last_snapshot();
      return s.have_sample && s.truth.known && s.truth.at_rest && s.link.sets_processed > 100;
    })) << "no sample sets with a known table truth";
  }
  void TearDown() override {
    window_.reset();
    port_.reset();
    if (session_) session_->stop();
    session_.reset();
  }

  /// Lets a few frames pass, then grabs the whole window and saves it as `name`.
  QImage grab(const std::string& name) {
    const std::uint64_t f = window_->frames();
    EXPECT_TRUE(screens_wait([&] { return window_->frames() >= f + 3; }));
    QImage img = window_->grab().toImage().convertToFormat(QImage::Format_RGB32);
    const fs::path file = screens_dir() / name;
    EXPECT_TRUE(img.save(QString::fromStdString(file.string()), "PNG")) << file;
    std::printf("screenshot: %s\n", file.c_str());
    return img;
  }

  /// Where channel `c`'s arrowhead is, in the window's coordinates.
  std::optional<QPoint> head_in_window(int c) {
    SceneView& scene = window_->scene();
    const std::optional<QPoint> p = scene.arrow_head_pixel(c);
    if (!p) return std::nullopt;
    return scene.mapTo(window_.get(), *p);
  }

  std::unique_ptr<rig::Session> session_;
  std::unique_ptr<SessionCommandPort> port_;
  std::unique_ptr<BenchWindow> window_;
};

TEST_F(WindowScreens, StreamingShowsEveryWorkingAxisInTheWorkingColourAtItsArrowhead) {
  const QImage img = grab("streaming.png");
  // A picture, not a blank: the 3D view, the charts and the panels make a wide spread of greys.
  EXPECT_GT(screens_grey_spread(img), 20.0);
  const estimators::Block& block = session_->block();
  int working_heads = 0;
  for (int c = 0; c < block.channel_count(); ++c) {
    EXPECT_EQ(window_->scene().health(c), AxisHealth::kWorking) << block.channel_label(c);
    const std::optional<QPoint> p = head_in_window(c);
    ASSERT_TRUE(p.has_value()) << block.channel_label(c) << ": arrowhead outside the view";
    const int green = screens_count_near(img, *p, 2, screens_working_like);
    const int red = screens_count_near(img, *p, 2, screens_isolated_like);
    EXPECT_EQ(red, 0) << block.channel_label(c) << " at " << p->x() << "," << p->y();
    working_heads += green > 0 ? 1 : 0;
  }
  // Every head is in front of the block for this camera (the axes point up and out of the
  // cone), so each one's 5×5 neighbourhood holds its own colour.
  EXPECT_EQ(working_heads, block.channel_count());
  EXPECT_NE(window_->scene().ellipsoid_text().find("ellipsoid: least-squares 1 sigma ×"), std::string::npos)
      << window_->scene().ellipsoid_text();
  EXPECT_TRUE(window_->problems().empty()) << window_->problems().front();
  EXPECT_TRUE(window_->estop_button()->isVisible());
}

TEST_F(WindowScreens, AnIsolatedSensorsArrowsShowTheIsolatedColourWhereTheyAre) {
  const SentCommand sent = port_->send("fault 3 bias-step 3");
  ASSERT_GT(sent.id, 0U) << sent.refusal;
  const estimators::Block& block = session_->block();
  const estimators::ChannelMask s3 = block.channels_of(2);
  ASSERT_TRUE(screens_wait([&] {
    const rig::SessionSnapshot& s = window_->last_snapshot();
    return s.have_sample && (s.sample.mask & s3).count() == 0;
  })) << "sensor 3 was not isolated";
  const QImage img = grab("isolated-s3.png");
  EXPECT_GT(screens_grey_spread(img), 20.0);
  for (int c = 0; c < block.channel_count(); ++c) {
    const std::optional<QPoint> p = head_in_window(c);
    ASSERT_TRUE(p.has_value()) << block.channel_label(c);
    const int red = screens_count_near(img, *p, 2, screens_isolated_like);
    const int green = screens_count_near(img, *p, 2, screens_working_like);
    if (s3.test(c)) {
      EXPECT_EQ(window_->scene().health(c), AxisHealth::kIsolated);
      EXPECT_GT(red, 0) << block.channel_label(c) << " at " << p->x() << "," << p->y() << " is not drawn isolated";
      EXPECT_EQ(green, 0) << block.channel_label(c);
    } else {
      EXPECT_EQ(window_->scene().health(c), AxisHealth::kWorking) << block.channel_label(c);
      EXPECT_EQ(red, 0) << block.channel_label(c) << " at " << p->x() << "," << p->y();
      EXPECT_GT(green, 0) << block.channel_label(c);
    }
  }
}

TEST_F(WindowScreens, TheBlockIsDrawnAtTheTablesActualAttitude) {
  const estimators::Block& block = session_->block();
  std::vector<QPoint> level;
  for (int c = 0; c < block.channel_count(); ++c) level.push_back(head_in_window(c).value_or(QPoint(-1000, -1000)));
  const SentCommand sent = port_->send("move 20 -15");
  ASSERT_GT(sent.id, 0U) << sent.refusal;
  constexpr double kDeg = M_PI / 180.0;
  ASSERT_TRUE(screens_wait([&] {
    const rig::SessionSnapshot& s = window_->last_snapshot();
    return s.truth.known && s.truth.at_rest && std::abs(s.truth.angles.roll_rad - 20 * kDeg) < 0.01 &&
           std::abs(s.truth.angles.pitch_rad + 15 * kDeg) < 0.01;
  }, 60s)) << "the table did not reach roll 20° pitch -15°";
  const QImage img = grab("tilted.png");
  // The scene's rotation is the table's: R_BtoW = R_TtoW(actual angles)·R_BtoT, R_BtoT = I here.
  const rig::TableAngles a = window_->last_snapshot().truth.angles;
  const Mat3 R_TtoW = Eigen::AngleAxisd(a.roll_rad, Vec3::UnitX()).toRotationMatrix() *
                      Eigen::AngleAxisd(a.pitch_rad, Vec3::UnitY()).toRotationMatrix();
  EXPECT_LT((window_->scene().R_BtoW() - R_TtoW).cwiseAbs().maxCoeff(), 1e-9);
  // Every axis turned with it: its arrowhead moved on the screen, and is still drawn working.
  for (int c = 0; c < block.channel_count(); ++c) {
    const std::optional<QPoint> p = head_in_window(c);
    ASSERT_TRUE(p.has_value()) << block.channel_label(c);
    EXPECT_GT((*p - level[static_cast<std::size_t>(c)]).manhattanLength(), 10) << block.channel_label(c);
    EXPECT_GT(screens_count_near(img, *p, 2, screens_working_like), 0) << block.channel_label(c);
  }
}

/// Whether one of the banner's lines contains `part`.
bool screens_banner_has(const BenchWindow& w, const std::string& part) {
  for (const std::string& p : w.problems()) {
    if (p.find(part) != std::string::npos) return true;
  }
  return false;
}

TEST_F(WindowScreens, TheEmergencyStopLatchesAndTheBannerSaysSoAndShowsARefusal) {
  QLabel* banner = window_->findChild<QLabel*>("problem_banner");
  ASSERT_NE(banner, nullptr);
  EXPECT_FALSE(banner->isVisible()) << banner->text().toStdString();
  window_->estop_button()->click();
  ASSERT_TRUE(screens_wait([&] { return screens_banner_has(*window_, "emergency stop latched"); }))
      << "the e-stop did not latch";
  EXPECT_TRUE(banner->isVisible());
  // A move while the e-stop is latched is refused by the table: its reason shows in the banner.
  const SentCommand move = port_->send("move 10 0");
  ASSERT_GT(move.id, 0U) << move.refusal;
  ASSERT_TRUE(screens_wait([&] { return screens_banner_has(*window_, "'move 10 0' refused"); }))
      << (window_->problems().empty() ? std::string("no problem shown") : window_->problems().back());
  (void)grab("estop.png");
  // Reset releases it: the latched line goes (the refusal stays its kProblemHold_s).
  ASSERT_GT(port_->send("reset").id, 0U);
  ASSERT_TRUE(screens_wait([&] { return !screens_banner_has(*window_, "emergency stop latched"); }));
  EXPECT_TRUE(screens_banner_has(*window_, "'move 10 0' refused"));
}

TEST_F(WindowScreens, ProjectorModeHasLargerTextAndStillDrawsTheScene) {
  QLabel* status = window_->findChild<QLabel*>("status_line");
  ASSERT_NE(status, nullptr);
  const int normal_px = QFontInfo(status->font()).pixelSize();
  const int normal_estop_px = QFontInfo(window_->estop_button()->font()).pixelSize();
  window_->set_projector(true);
  ASSERT_TRUE(window_->projector());
  ASSERT_TRUE(screens_wait([&] { return window_->isFullScreen(); }, 10s));
  const QImage img = grab("projector.png");
  // The projector style's 20 pt against 10 pt: at least half again as tall whatever the font.
  EXPECT_GT(QFontInfo(status->font()).pixelSize(), normal_px * 3 / 2);
  EXPECT_GT(QFontInfo(window_->estop_button()->font()).pixelSize(), normal_estop_px * 3 / 2);
  EXPECT_GT(screens_grey_spread(img), 20.0);
  int heads = 0;
  for (int c = 0; c < session_->block().channel_count(); ++c) {
    if (const auto p = head_in_window(c)) heads += screens_count_near(img, *p, 2, screens_working_like) > 0 ? 1 : 0;
  }
  EXPECT_EQ(heads, session_->block().channel_count());
  window_->set_projector(false);
  EXPECT_FALSE(window_->projector());
}

}  // namespace
}  // namespace redlab::gui

namespace redlab::gui {
namespace {

TEST_F(WindowScreens, TheWizardRunsOnItsTabWhileTheWindowGoesOnDrawing) {
  auto* pages = window_->findChild<CalibrationPages*>("calibration_pages");
  auto* tabs = window_->findChild<QTabWidget*>("below_tabs");
  ASSERT_NE(pages, nullptr);
  ASSERT_NE(tabs, nullptr);
  tabs->setCurrentWidget(pages);
  WizardPlanChoice choice;
  choice.spec = "6";
  choice.seconds = 1.0;
  pages->set_plan_choice(choice);
  ASSERT_TRUE(pages->plan_check().has_value() && pages->plan_check()->ok()) << pages->plan_refusal().toStdString();
  const std::uint64_t frames_at_start = window_->frames();
  ASSERT_TRUE(pages->next()) << pages->check_label()->text().toStdString();
  QTableWidget* rows = pages->positions_table();
  ASSERT_EQ(rows->rowCount(), 6);
  const auto state = [&](int r) { return rows->item(r, CalibrationPages::kPosState)->text(); };
  // The frame counter, read whenever the pages show a change of the rows' states (their 100 ms
  // poll): it must have moved on between any two such changes (the wizard's thread moves the
  // table and captures; the GUI thread's 33 ms frame timer keeps drawing in between).
  std::vector<QString> last(6);
  std::uint64_t frames_at_change = window_->frames();
  int changes = 0;
  bool stalled = false;
  ASSERT_TRUE(screens_wait(
      [&] {
        bool changed = false;
        for (int r = 0; r < 6; ++r) {
          if (state(r) == last[static_cast<std::size_t>(r)]) continue;
          last[static_cast<std::size_t>(r)] = state(r);
          changed = true;
        }
        if (changed) {
          if (changes > 0 && window_->frames() == frames_at_change) stalled = true;
          frames_at_change = window_->frames();
          ++changes;
        }
        return state(0) == QStringLiteral("done") && state(1) != QStringLiteral("waiting") &&
               state(1) != QStringLiteral("done");
      },
      120s))
      << "row 1: " << state(0).toStdString() << ", row 2: " << state(1).toStdString() << "; "
      << pages->progress_label()->text().toStdString();
  EXPECT_FALSE(stalled) << "a row changed state with no frame drawn since the previous change";
  EXPECT_GE(changes, 2);
  // Every frame period at least about once: over the wizard's first position (a capture of 1 s
  // at least) the 30 Hz timer gave well over 10 frames. Counted, not timed.
  EXPECT_GT(window_->frames(), frames_at_start + 10);
  EXPECT_EQ(state(5), QStringLiteral("waiting"));
  const std::uint64_t before_grab = window_->frames();
  const QImage img = grab("wizard-running.png");
  EXPECT_GT(window_->frames(), before_grab);
  EXPECT_GT(screens_grey_spread(screens_part(img, window_->scene(), *window_)), 12.0) << "the 3D view is blank";
  EXPECT_GT(screens_grey_spread(screens_part(img, *pages, *window_)), 12.0) << "the wizard's page is blank";
  int heads = 0;
  for (int c = 0; c < session_->block().channel_count(); ++c) {
    if (const auto p = head_in_window(c)) heads += screens_count_near(img, *p, 2, screens_working_like) > 0 ? 1 : 0;
  }
  EXPECT_EQ(heads, session_->block().channel_count()) << "the sensing axes are not all drawn while the wizard runs";
  pages->cancel();
  ASSERT_TRUE(screens_wait([&] { return pages->page() == CalibrationPages::kPlanPage; }, 60s));
}

/// A synthetic recording (n4-octa at rest on a level table, 200 sets/s for 20 s from session time
/// 1 s) in the test's directory.
fs::path screens_recording() {
  const fs::path file = screens_dir() / "recorded.sqlite";
  if (!fs::exists(file)) {
    test::SyntheticSession spec;
    spec.seconds = 20.0;
    spec.rate_Hz = 200.0;
    spec.batch = 400;
    EXPECT_EQ(test::write_synthetic_session(file, spec), 4000U);
  }
  return file;
}

bool screens_replay_settled(ReplayPanel& r) {
  if (r.session() == nullptr || r.seeking() || !r.paused()) return false;
  const rig::ReplayProgress g = r.session()->config().replay->progress();
  return g.processed == g.delivered;
}

TEST(WindowReplay, APausedReplayStandsAtTheChosenTimeAndItsTableRefusesCommands) {
  const QString recording = QString::fromStdString(screens_recording().string());
  {
    // What opening a 20 s recording costs the GUI thread (the file's header and span read, the
    // replay's Session started): printed for the record, not asserted.
    ReplayPanel alone;
    const auto t0 = std::chrono::steady_clock::now();
    ASSERT_TRUE(alone.open_file(recording)) << alone.message().toStdString();
    std::printf("open a 20 s recording (4000 sets) and start its Session, on the GUI thread: %.1f ms\n",
                std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  const auto t0 = std::chrono::steady_clock::now();
  ReplayBench bench(recording, BenchViewsOptions{});
  std::printf("the whole replay window built over it: %.1f ms\n",
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  BenchWindow& window = bench.window();
  ReplayPanel& replay = bench.replay();
  window.resize(1260, 960);
  window.show();
  EXPECT_TRUE(bench.showing_replay());
  EXPECT_EQ(&window.session(), replay.session());
  EXPECT_EQ(window.findChild<CalibrationPages*>("calibration_pages"), nullptr) << "a replay has no wizard";

  // Forward to 6 s from the start (the same Session), paused there.
  constexpr double kT = 6.0;
  replay.seek(kT);
  ASSERT_TRUE(screens_wait([&] { return screens_replay_settled(replay); }, 60s)) << replay.time_text().toStdString();
  ASSERT_TRUE(screens_wait([&] { return window.last_snapshot().have_sample && window.last_snapshot().t_s > kT - 0.1; }));
  // The last set before 6 s is at 5.995 s (200 sets/s): "6.00 s" to two decimals.
  EXPECT_TRUE(replay.time_label()->text().startsWith(QStringLiteral("6.00 s / "))) << replay.time_text().toStdString();
  const double clock = replay.session()->now_s();
  const double shown_t = window.last_snapshot().t_s;
  const std::uint64_t sets = window.last_snapshot().link.sets_processed;
  EXPECT_NEAR(clock, kT - 0.005, 1e-6);
  const std::uint64_t f0 = window.frames();
  ASSERT_TRUE(screens_wait([&] { return window.frames() >= f0 + 15; }));
  EXPECT_EQ(replay.session()->now_s(), clock) << "the session clock moved while paused";
  EXPECT_EQ(window.last_snapshot().t_s, shown_t);
  EXPECT_EQ(window.last_snapshot().link.sets_processed, sets);
  EXPECT_TRUE(replay.time_label()->text().startsWith(QStringLiteral("6.00 s / ")));

  const QImage img = window.grab().toImage().convertToFormat(QImage::Format_RGB32);
  const fs::path file = screens_dir() / "replay-paused.png";
  EXPECT_TRUE(img.save(QString::fromStdString(file.string()), "PNG"));
  std::printf("screenshot: %s\n", file.c_str());
  EXPECT_GT(screens_grey_spread(screens_part(img, window.scene(), window)), 12.0) << "the 3D view is blank";
  int heads = 0;
  for (int c = 0; c < window.session().block().channel_count(); ++c) {
    if (const auto p = window.scene().arrow_head_pixel(c)) {
      heads += screens_count_near(img, window.scene().mapTo(&window, *p), 2, screens_working_like) > 0 ? 1 : 0;
    }
  }
  EXPECT_EQ(heads, window.session().block().channel_count());

  // The recorded table takes no commands: the table panel and the e-stop say so at once.
  auto* table = window.findChild<TablePanel*>();
  ASSERT_NE(table, nullptr);
  table->home_button()->click();
  EXPECT_TRUE(table->feedback().showing_problem());
  EXPECT_NE(table->feedback().label()->text().indexOf(QStringLiteral("a recording cannot be moved")), -1)
      << table->feedback().label()->text().toStdString();
  window.estop_button()->click();
  bool banner = false;
  for (const std::string& p : window.problems()) banner = banner || p.find("emergency stop refused: a recording cannot be moved") == 0;
  EXPECT_TRUE(banner) << (window.problems().empty() ? std::string("no problem shown") : window.problems().front());

  // Backward: a new Session, and the window follows it.
  rig::Session* before = replay.session();
  // How long the GUI thread spends in a seek backward (a new Session started, the window rebound
  // to it): printed for the record, not asserted (a loaded machine).
  const auto seek_started = std::chrono::steady_clock::now();
  replay.seek(2.0);
  std::printf("seek backward (new Session started + window rebound), on the GUI thread: %.1f ms\n",
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - seek_started).count());
  ASSERT_TRUE(screens_wait([&] { return screens_replay_settled(replay); }, 60s));
  EXPECT_NE(replay.session(), before);
  EXPECT_EQ(&window.session(), replay.session());
  ASSERT_TRUE(screens_wait([&] { return window.last_snapshot().have_sample && window.last_snapshot().t_s < 2.0; }));
  EXPECT_NEAR(window.last_snapshot().t_s, 2.0 - 0.005, 1e-6);
  EXPECT_NE(window.findChild<TablePanel*>(), nullptr);
  EXPECT_TRUE(window.problems().empty()) << window.problems().front();  // the refusal was the old Session's
}

TEST_F(WindowScreens, OpenInALiveWindowShowsTheReplayAndBackToLiveReturns) {
  // This fixture's window is not a ReplayBench: make one over the same live Session.
  window_.reset();
  ReplayBench bench(*session_, *port_, BenchViewsOptions{});
  bench.window().resize(1260, 960);
  bench.window().show();
  EXPECT_FALSE(bench.showing_replay());
  EXPECT_EQ(&bench.window().session(), session_.get());
  ASSERT_NE(bench.window().findChild<CalibrationPages*>("calibration_pages"), nullptr);
  ASSERT_TRUE(bench.replay().open_file(QString::fromStdString(screens_recording().string())))
      << bench.replay().message().toStdString();
  EXPECT_TRUE(bench.showing_replay());
  EXPECT_EQ(&bench.window().session(), bench.replay().session());
  EXPECT_EQ(bench.window().findChild<CalibrationPages*>("calibration_pages"), nullptr);
  bench.replay().set_fast();
  bench.replay().play();
  ASSERT_TRUE(screens_wait([&] {
    const rig::SessionSnapshot& s = bench.window().last_snapshot();
    return s.have_sample && s.t_s > 1.5;  // the recording's sets start at 1 s
  })) << bench.replay().time_text().toStdString();
  // The live bench streams on meanwhile.
  const std::uint64_t live_sets = [&] {
    rig::SessionSnapshot s;
    session_->snapshot(s);
    return s.link.sets_processed;
  }();
  auto* back = bench.window().findChild<QPushButton*>("back_to_live_button");
  ASSERT_NE(back, nullptr);
  ASSERT_TRUE(back->isEnabled());
  back->click();
  EXPECT_FALSE(bench.showing_replay());
  EXPECT_TRUE(bench.replay().paused());
  EXPECT_EQ(&bench.window().session(), session_.get());
  ASSERT_NE(bench.window().findChild<CalibrationPages*>("calibration_pages"), nullptr);
  ASSERT_TRUE(screens_wait([&] { return bench.window().last_snapshot().link.sets_processed > live_sets; }));
  // The live table takes commands again.
  auto* table = bench.window().findChild<TablePanel*>();
  ASSERT_NE(table, nullptr);
  table->home_button()->click();
  EXPECT_FALSE(table->feedback().showing_problem()) << table->feedback().label()->text().toStdString();
}

}  // namespace
}  // namespace redlab::gui
