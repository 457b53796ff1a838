// The live charts (gui/window/chart_view.hpp) over a streaming Session of the in-process
// simulated rig, under a private Xvfb: after a few seconds the components' charts hold lines of
// every shown estimator's colour and the truth's; paused, two grabs a second apart are the same
// image while the trace intake keeps growing; resumed, the charts move on. The screenshots are
// written as PNG files and read back from disk for the checks. No wall-clock time is asserted:
// waits are on conditions with generous timeouts.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include <QApplication>
#include <QImage>
#include <QPixmap>
#include <QSurfaceFormat>
#include <QVTKOpenGLNativeWidget.h>

#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "window/chart_view.hpp"
#include "window/window_style.hpp"

namespace redlab::gui {
namespace {

namespace fs = std::filesystem;
namespace est = redlab::estimators;
using namespace std::chrono_literals;

/// The display and the QApplication, for every test of this binary.
class ChartViewQtEnvironment final : public ::testing::Environment {
 public:
  void SetUp() override {
    display_ = std::make_unique<OffscreenDisplay>();
    QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
    app_ = std::make_unique<QApplication>(argc_, argv_);
  }
  void TearDown() override {
    app_.reset();
    display_.reset();
  }

 private:
  int argc_{1};
  char name_[24] = "test_gui_chart_view";
  char* argv_[2] = {name_, nullptr};
  std::unique_ptr<OffscreenDisplay> display_;
  std::unique_ptr<QApplication> app_;
};
[[maybe_unused]] ::testing::Environment* const kChartViewQtEnvironment =
    ::testing::AddGlobalTestEnvironment(new ChartViewQtEnvironment);

fs::path chart_view_shot_dir() {
  const fs::path dir = fs::path(::testing::TempDir()) / "redlab_chart_view";
  fs::create_directories(dir);
  return dir;
}

/// The charts over a streaming session, driven like the window drives them: a frame every
/// ~33 ms with the newest snapshot and the selection.
class ChartViewTest : public ::testing::Test {
 protected:
  void SetUp() override {
    rig::SimBenchOptions o;
    o.rate_Hz = 1000.0;
    o.seed = 3;
    session_ = std::make_unique<rig::Session>(rig::simulated_session_config(o));
    view_ = std::make_unique<ChartView>(*session_);
    view_->resize(1000, 700);
    view_->show();
    selection_.shown.fill(true);
    selection_.truth = true;
    const rig::Transition t = session_->start();
    ASSERT_TRUE(t.ok()) << t.message;
  }
  void TearDown() override {
    view_.reset();
    if (session_) session_->stop();
  }

  /// Runs frames until `done()` or `timeout`; true if done.
  template <class Done>
  bool frames_until(Done done, std::chrono::milliseconds timeout = 30s) {
    const auto end = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < end) {
      frame();
      if (done()) return true;
    }
    return done();
  }
  void frame() {
    session_->snapshot(snapshot_);
    events_.clear();
    last_event_ = session_->events_since(last_event_, events_);
    view_->show_frame(Frame{snapshot_, events_, selection_});
    QApplication::processEvents();
    QApplication::sendPostedEvents();
    std::this_thread::sleep_for(33ms);
  }
  /// Grabs the view, writes it to `name` and reads the file back.
  QImage shot(const std::string& name) {
    const fs::path file = chart_view_shot_dir() / name;
    EXPECT_TRUE(view_->grab().save(QString::fromStdString(file.string()), "PNG")) << file;
    std::cout << "screenshot: " << file.string() << "\n";
    QImage back(QString::fromStdString(file.string()));
    EXPECT_FALSE(back.isNull()) << file;
    return back.convertToFormat(QImage::Format_RGB32);
  }

  std::unique_ptr<rig::Session> session_;
  std::unique_ptr<ChartView> view_;
  ViewSelection selection_{};
  rig::SessionSnapshot snapshot_{};
  std::vector<rig::SessionEvent> events_;
  std::uint64_t last_event_{0};
};

/// Pixels of `img` within `r` whose colour is within `tolerance` (0–255 per channel) of `c`.
int chart_pixels_near(const QImage& img, const QRect& r, const Rgb& c, int tolerance = 28) {
  const int cr = static_cast<int>(std::lround(c.r * 255.0));
  const int cg = static_cast<int>(std::lround(c.g * 255.0));
  const int cb = static_cast<int>(std::lround(c.b * 255.0));
  int n = 0;
  const QRect inside = r.intersected(img.rect());
  for (int y = inside.top(); y <= inside.bottom(); ++y) {
    for (int x = inside.left(); x <= inside.right(); ++x) {
      const QRgb p = img.pixel(x, y);
      n += (std::abs(qRed(p) - cr) <= tolerance && std::abs(qGreen(p) - cg) <= tolerance &&
            std::abs(qBlue(p) - cb) <= tolerance)
               ? 1
               : 0;
    }
  }
  return n;
}

TEST_F(ChartViewTest, StreamingChartsShowEveryShownEstimatorAndTheTruth) {
  // Three seconds of session time in the charts, the truth resolved for most of them.
  ASSERT_TRUE(frames_until([&] { return session_->now_s() > 3.0 && view_->trace_points() > 2000; }));
  frame();
  ASSERT_GT(view_->drawn_points(), 0U);
  EXPECT_EQ(view_->trace_dropped(), 0U);
  const QImage img = shot("chart_view_streaming.png");
  ASSERT_EQ(img.width(), view_->width());

  // With all six shown, least squares, maximum likelihood, Bayesian and the net give nearly the
  // same estimate (equal channel noise) and the one drawn last covers the others; the no-redundancy
  // estimate's wider scatter, the net's band and the Kalman filter's smooth line inside it show.
  const auto colour_pixels = [&](const QImage& image, est::BankEstimator e) {
    int n = 0;
    for (const ChartPanel p : {ChartPanel::kForceX, ChartPanel::kForceY, ChartPanel::kForceZ}) {
      n += chart_pixels_near(image, view_->chart_area(p), estimator_colour(e));
    }
    return n;
  };
  for (const est::BankEstimator e :
       {est::BankEstimator::kNoRedundancy, est::BankEstimator::kNeuralNet, est::BankEstimator::kKalman}) {
    const int n = colour_pixels(img, e);
    std::cout << "all shown, estimator " << est::slot(e) << ": " << n << " pixels in the component charts\n";
    EXPECT_GT(n, 20) << "estimator " << est::slot(e) << "'s colour is missing from the component charts";
  }
  int truth = 0;
  for (const ChartPanel p : {ChartPanel::kForceX, ChartPanel::kForceY, ChartPanel::kForceZ}) {
    truth += chart_pixels_near(img, view_->chart_area(p), truth_colour(), 20);
  }
  std::cout << "truth: " << truth << " pixels\n";
  EXPECT_GT(truth, 50) << "the truth's white line is missing";
  // The other charts are not empty: some errors, the statistic, the raw channels.
  int errors = 0;
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    errors += chart_pixels_near(img, view_->chart_area(ChartPanel::kError),
                                estimator_colour(static_cast<est::BankEstimator>(e)));
  }
  EXPECT_GT(errors, 50);
  int raw = 0;
  const QRect raw_area = view_->chart_area(ChartPanel::kRaw);
  for (int y = raw_area.top(); y <= raw_area.bottom(); ++y) {
    for (int x = raw_area.left(); x <= raw_area.right(); ++x) {
      const QRgb p = img.pixel(x, y);
      raw += std::max({qRed(p), qGreen(p), qBlue(p)}) > 150 ? 1 : 0;  // bright: a line, not the background
    }
  }
  EXPECT_GT(raw, 100);

  // Each estimator shown alone draws its components in its own colour.
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    selection_.shown.fill(false);
    selection_.shown[static_cast<std::size_t>(e)] = true;
    frame();
    const QImage alone = shot("chart_view_only_" + std::to_string(e) + ".png");
    const int n = colour_pixels(alone, static_cast<est::BankEstimator>(e));
    std::cout << "estimator " << e << " alone: " << n << " pixels in the component charts\n";
    EXPECT_GT(n, 300) << "estimator " << e << " shown alone is not drawn in its colour";
  }
}

TEST_F(ChartViewTest, PauseFreezesTheChartsWhileTheIntakeGoesOnAndResumeShowsThePresent) {
  ASSERT_TRUE(frames_until([&] { return session_->now_s() > 1.5 && view_->drawn_points() > 0; }));
  view_->set_paused(true);
  EXPECT_TRUE(view_->paused());
  frame();
  const std::int64_t drawn = view_->drawn_host_time_ns();
  const QImage first = shot("chart_view_paused_1.png");
  const std::uint64_t taken = view_->trace_points();
  // A second of frames while paused.
  const double until = session_->now_s() + 1.0;
  ASSERT_TRUE(frames_until([&] { return session_->now_s() > until; }));
  const QImage second = shot("chart_view_paused_2.png");
  EXPECT_GT(view_->trace_points(), taken + 200) << "the intake stopped while paused";
  EXPECT_EQ(view_->drawn_host_time_ns(), drawn);
  EXPECT_EQ(view_->trace_dropped(), 0U);
  EXPECT_TRUE(first == second) << "the paused charts changed";

  view_->set_paused(false);
  frame();
  EXPECT_GT(view_->drawn_host_time_ns(), drawn);
  const QImage resumed = shot("chart_view_resumed.png");
  EXPECT_FALSE(resumed == second) << "resuming did not move the charts on";
}

}  // namespace
}  // namespace redlab::gui
