// The calibration wizard's pages (gui/window/wizard/calibration_pages.hpp) on an in-process
// simulated rig (units with their seeded spread, a fast table, 0.3 s per position at 200 Hz, as
// tests/rig/test_calibration_wizard.cpp makes it), under a private X display:
//   - Start on the plan page makes and starts the wizard; every row of the progress table is
//     seen capturing and ends done; the bar reaches its end;
//   - the results table has a row per channel, each parameter finite with a positive ± standard
//     error; the noise summary and χ² are shown;
//   - the compare page diffs against a previous file (the result with one bias moved by 10 of its
//     standard errors): that change, and only it, is flagged with z = −10/√2;
//   - Save writes a file the calibration-file reader accepts for this block, with the fit's
//     values bit for bit; a folder that does not exist is refused naming the file;
//   - a plan of one attitude (a plan file) is refused with the observability check's reason
//     naming a channel, and Start stays disabled;
//   - a position that does not settle (noise 10 times the channels' own) shows "retry 1" with the
//     reason, then the question with its buttons; Skip marks the row skipped;
//   - Cancel stops a running wizard, which stops the table, and returns to the plan page.
#include <gtest/gtest.h>

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <set>
#include <string>

#include <QApplication>
#include <QLabel>
#include <QProgressBar>
#include <QPushButton>
#include <QSurfaceFormat>
#include <QTableWidget>
#include <QTest>
#include <QVTKOpenGLNativeWidget.h>

#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_command.hpp"
#include "redlab/rig/session_setup.hpp"
#include "window/wizard/calibration_pages.hpp"

namespace redlab::gui {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

constexpr double kWizardRate_Hz = 200.0;
constexpr double kWizardSeconds = 0.3;

/// The private display and the application, once per process (QApplication must be made once).
QApplication& wizard_app() {
  static OffscreenDisplay display;
  static int argc = 1;
  static char name[] = "test_gui_wizard_pages";
  static char* argv[] = {name, nullptr};
  static QApplication* app = [] {
    QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
    return new QApplication(argc, argv);
  }();
  return *app;
}

/// Runs the event loop until `done` or `limit` (generous: a loaded 2-core machine).
bool wizard_wait(const std::function<bool()>& done, std::chrono::milliseconds limit = 60s) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    QApplication::processEvents();
    if (done()) return true;
    QTest::qWait(10);
  }
  return done();
}

fs::path wizard_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab_wizard_pages_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

/// The simulated rig in this process with a fast table (as tests/rig/test_calibration_wizard.cpp).
rig::SessionConfig wizard_session(std::uint64_t seed) {
  rig::SimBenchOptions o;
  o.rate_Hz = kWizardRate_Hz;
  o.seed = seed;
  o.unit_spread = true;
  o.nominal = true;
  rig::SessionConfig c = rig::simulated_session_config(o);
  rig::SimRigConfig& sim = std::get<rig::SimRigConfig>(c.sim);
  sim.table.limits.max_speed_rad_s = 360.0 * kDegToRad;
  sim.table.home_speed_rad_s = 360.0 * kDegToRad;
  sim.table.settle_time_constant_s = 0.02;
  sim.table.in_position_dwell_s = 0.05;
  sim.table.start_homed = true;
  c.table.controller.default_speed_rad_s = 360.0 * kDegToRad;
  c.table.poll_period = 20ms;
  return c;
}

WizardBench fast_bench(const rig::Session& s) {
  WizardBench b = wizard_bench(s);
  b.options.settle_window_s = 0.05;
  b.options.settle_timeout_s = 5.0;
  b.options.move_margin_s = 5.0;
  return b;
}

/// "40.77 ± 0.0012" → (40.77, 0.0012); false when the text is not of that form.
bool parse_pm(const QString& text, double& value, double& se) {
  const QStringList parts = text.split(QStringLiteral(" ± "));
  if (parts.size() != 2) return false;
  bool ok1 = false;
  bool ok2 = false;
  value = parts[0].toDouble(&ok1);
  se = parts[1].toDouble(&ok2);
  return ok1 && ok2;
}

TEST(WizardPages, RunsAPlanShowsTheResultsDiffsAndSavesAFileTheReaderAccepts) {
  (void)wizard_app();
  rig::Session session(wizard_session(3));
  ASSERT_TRUE(session.start().ok());
  CalibrationPages pages(session, fast_bench(session));
  pages.resize(1000, 700);
  pages.show();
  WizardPlanChoice choice;
  choice.spec = "6";
  choice.seconds = kWizardSeconds;
  pages.set_plan_choice(choice);
  ASSERT_TRUE(pages.plan_check().has_value()) << pages.plan_refusal().toStdString();
  EXPECT_TRUE(pages.plan_check()->ok()) << pages.plan_refusal().toStdString();
  EXPECT_TRUE(pages.next_button()->isEnabled());
  EXPECT_NE(pages.check_label()->text().indexOf(QStringLiteral("6 positions")), -1)
      << pages.check_label()->text().toStdString();

  bool ended = false;  // the pages' finished() signal
  QObject::connect(&pages, &CalibrationPages::finished, [&ended](bool) { ended = true; });
  QTest::mouseClick(pages.next_button(), Qt::LeftButton);
  ASSERT_EQ(pages.page(), CalibrationPages::kProgressPage) << pages.check_label()->text().toStdString();
  ASSERT_NE(pages.wizard(), nullptr);
  QTableWidget* rows = pages.positions_table();
  ASSERT_EQ(rows->rowCount(), 6);
  // Every state each row shows on its way, read at every poll.
  std::vector<std::set<std::string>> seen(6);
  bool grabbed = false;
  const bool finished = wizard_wait([&] {
    for (int r = 0; r < rows->rowCount(); ++r) {
      const std::string s = rows->item(r, CalibrationPages::kPosState)->text().toStdString();
      seen[static_cast<std::size_t>(r)].insert(s.substr(0, s.find(' ')));
    }
    if (!grabbed && rows->item(2, CalibrationPages::kPosState)->text().startsWith(QStringLiteral("capturing"))) {
      grabbed = pages.grab().save(QString::fromStdString((wizard_dir("shot") / "wizard_running.png").string()));
    }
    return ended;
  });
  ASSERT_TRUE(finished) << pages.progress_label()->text().toStdString();
  ASSERT_NE(pages.result(), nullptr) << pages.progress_label()->text().toStdString();
  for (int r = 0; r < 6; ++r) {
    EXPECT_EQ(rows->item(r, CalibrationPages::kPosState)->text(), QStringLiteral("done")) << "row " << r;
    EXPECT_EQ(seen[static_cast<std::size_t>(r)].count("capturing"), 1U) << "row " << r << " was never seen capturing";
  }
  EXPECT_EQ(pages.progress_bar()->value(), pages.progress_bar()->maximum());
  EXPECT_TRUE(pages.next_button()->isEnabled());

  // Results: every channel, every parameter finite with a positive standard error.
  QTest::mouseClick(pages.next_button(), Qt::LeftButton);
  ASSERT_EQ(pages.page(), CalibrationPages::kResultsPage);
  const int channels = session.block().channel_count();
  QTableWidget* results = pages.results_table();
  ASSERT_EQ(results->rowCount(), channels);
  for (int c = 0; c < channels; ++c) {
    EXPECT_EQ(results->item(c, 0)->text().toStdString(), session.block().channel_label(c));
    for (int col = 1; col <= 5; ++col) {
      double v = NAN;
      double se = NAN;
      ASSERT_TRUE(parse_pm(results->item(c, col)->text(), v, se))
          << "channel " << c << " column " << col << ": " << results->item(c, col)->text().toStdString();
      EXPECT_TRUE(std::isfinite(v) && std::isfinite(se)) << results->item(c, col)->text().toStdString();
      EXPECT_GT(se, 0.0) << results->item(c, col)->text().toStdString();
    }
  }
  const QString summary = pages.results_label()->text();
  EXPECT_NE(summary.indexOf(QStringLiteral("χ²")), -1) << summary.toStdString();
  EXPECT_NE(summary.indexOf(QStringLiteral("Noise")), -1) << summary.toStdString();
  const fs::path dir = wizard_dir("save");
  (void)pages.grab().save(QString::fromStdString((dir / "wizard_results.png").string()));

  // The previous file: this result with channel 1's bias 10 standard errors higher.
  const rig::CalibrationFile& file = pages.result()->file;
  rig::CalibrationFile previous = file;
  rig::CalibrationChannel& moved = previous.channels[1];
  moved.bias_counts += 10.0 * moved.se[estimators::kBias];
  const fs::path previous_path = dir / "previous.toml";
  rig::write_calibration_file(previous, previous_path);
  QTest::mouseClick(pages.next_button(), Qt::LeftButton);
  ASSERT_EQ(pages.page(), CalibrationPages::kSavePage);
  ASSERT_TRUE(pages.compare_with(QString::fromStdString(previous_path.string()))) << pages.diff_label()->text().toStdString();
  QTableWidget* diff = pages.diff_table();
  ASSERT_EQ(diff->rowCount(), channels * 4);  // k, b, tilt u, tilt w per channel
  int flagged = 0;
  for (int r = 0; r < diff->rowCount(); ++r) {
    if (diff->item(r, 6)->text() == QStringLiteral("!")) {
      ++flagged;
      EXPECT_EQ(diff->item(r, 0)->text().toStdString(), file.channels[1].label);
      EXPECT_EQ(diff->item(r, 1)->text(), QStringLiteral("b (counts)"));
      // z = (B − A)/√(σ_A² + σ_B²) = −10σ/(√2 σ).
      EXPECT_EQ(diff->item(r, 5)->text(), QStringLiteral("-7.07"));
    } else {
      EXPECT_EQ(diff->item(r, 5)->text(), QStringLiteral("+0.00")) << "row " << r;
    }
  }
  EXPECT_EQ(flagged, 1);
  EXPECT_NE(pages.diff_label()->text().indexOf(QStringLiteral("1 of")), -1) << pages.diff_label()->text().toStdString();
  (void)pages.grab().save(QString::fromStdString((dir / "wizard_diff.png").string()));

  // Save: a file the reader accepts for this block, the fit's values bit for bit.
  const fs::path out = dir / "cal.toml";
  ASSERT_TRUE(pages.save_to(QString::fromStdString(out.string()))) << pages.save_label()->text().toStdString();
  const rig::CalibrationFile back = rig::load_calibration_file(out);
  EXPECT_NO_THROW(rig::check_against(back, session.block()));
  ASSERT_EQ(back.channel_count(), channels);
  for (int c = 0; c < channels; ++c) {
    EXPECT_EQ(back.channels[static_cast<std::size_t>(c)].scale_counts_per_mps2,
              file.channels[static_cast<std::size_t>(c)].scale_counts_per_mps2);
    EXPECT_EQ(back.channels[static_cast<std::size_t>(c)].bias_counts, file.channels[static_cast<std::size_t>(c)].bias_counts);
  }
  // A folder that does not exist: refused, naming the file.
  const QString nowhere = QString::fromStdString((dir / "no such folder" / "cal.toml").string());
  EXPECT_FALSE(pages.save_to(nowhere));
  EXPECT_NE(pages.save_label()->text().indexOf(nowhere), -1) << pages.save_label()->text().toStdString();
  session.stop();
}

TEST(WizardPages, APlanTheCheckRefusesShowsItsReasonAndKeepsStartDisabled) {
  (void)wizard_app();
  rig::Session session(wizard_session(4));  // not started: the check needs no table
  CalibrationPages pages(session, fast_bench(session));
  const fs::path dir = wizard_dir("refused");
  const fs::path plan = dir / "level.toml";
  {
    std::ofstream f(plan);
    f << "name = \"level only\"\ndwell_s = 1\n";
    for (int k = 0; k < 3; ++k) f << "[[position]]\nroll_deg = 0\npitch_deg = 0\n";
  }
  WizardPlanChoice choice;
  choice.spec = plan.string();
  pages.set_plan_choice(choice);
  ASSERT_TRUE(pages.plan_check().has_value()) << pages.plan_refusal().toStdString();
  EXPECT_FALSE(pages.plan_check()->ok());
  ASSERT_GE(pages.plan_check()->channel, 0);
  const QString shown = pages.check_label()->text();
  EXPECT_NE(shown.indexOf(QStringLiteral("Refused before the table moves")), -1) << shown.toStdString();
  EXPECT_NE(shown.indexOf(QString::fromStdString(session.block().channel_label(pages.plan_check()->channel))), -1)
      << shown.toStdString();
  EXPECT_NE(shown.indexOf(QStringLiteral("cannot")), -1) << shown.toStdString();
  EXPECT_FALSE(pages.next_button()->isEnabled());
  pages.resize(1000, 600);
  (void)pages.grab().save(QString::fromStdString((dir / "wizard_plan_refused.png").string()));
  EXPECT_FALSE(pages.next());
  EXPECT_EQ(pages.page(), CalibrationPages::kPlanPage);
  EXPECT_EQ(pages.wizard(), nullptr);

  // A tumble plan is accepted again at once.
  choice.spec = "12";
  choice.seconds = kWizardSeconds;
  pages.set_plan_choice(choice);
  EXPECT_TRUE(pages.next_button()->isEnabled()) << pages.plan_refusal().toStdString();
  EXPECT_EQ(pages.check_label()->text().indexOf(QStringLiteral("Refused")), -1) << pages.check_label()->text().toStdString();
  (void)pages.grab().save(QString::fromStdString((dir / "wizard_plan.png").string()));
}

TEST(WizardPages, ShowsTheReasonOfARetryAndAsksWithButtonsOnceTheRetriesAreUsed) {
  (void)wizard_app();
  rig::Session session(wizard_session(6));
  ASSERT_TRUE(session.start().ok());
  WizardBench bench = fast_bench(session);
  bench.options.max_retries = 1;
  bench.options.settle_timeout_s = 1.0;
  CalibrationPages pages(session, bench);
  pages.resize(1000, 600);
  pages.show();
  WizardPlanChoice choice;
  choice.spec = "6";
  choice.seconds = kWizardSeconds;
  pages.set_plan_choice(choice);
  ASSERT_TRUE(pages.next());
  QTableWidget* rows = pages.positions_table();
  ASSERT_TRUE(wizard_wait([&] { return rows->item(0, CalibrationPages::kPosState)->text() != QStringLiteral("waiting"); }));
  // Noise 10 times the channels' own keeps the block from settling: a retry, then the question.
  const auto run = [&](const std::string& text) {
    const rig::CommandOutcome out = session.wait(session.submit(rig::session_command(session, text)), 5s);
    EXPECT_EQ(out.status, rig::CommandStatus::kOk) << text << ": " << out.text;
  };
  run("noise 10");
  ASSERT_TRUE(wizard_wait([&] { return rows->item(0, CalibrationPages::kPosState)->text().startsWith(QStringLiteral("retry 1")); }))
      << pages.progress_label()->text().toStdString();
  EXPECT_NE(rows->item(0, CalibrationPages::kPosReason)->text().indexOf(QStringLiteral("not settling")), -1)
      << rows->item(0, CalibrationPages::kPosReason)->text().toStdString();
  EXPECT_EQ(rows->item(0, CalibrationPages::kPosAttempts)->text(), QStringLiteral("2"));
  ASSERT_TRUE(wizard_wait([&] { return rows->item(0, CalibrationPages::kPosState)->text() == QStringLiteral("failed: asking"); }))
      << pages.progress_label()->text().toStdString();
  (void)wizard_wait([] { return false; }, 200ms);  // the layout settles around the question
  (void)pages.grab().save(QString::fromStdString((wizard_dir("asking") / "wizard_asking.png").string()));
  QPushButton* skip = nullptr;
  for (QPushButton* b : pages.findChildren<QPushButton*>()) {
    if (b->text() == QStringLiteral("Skip")) skip = b;
  }
  ASSERT_NE(skip, nullptr);
  ASSERT_TRUE(skip->isVisible());
  ASSERT_TRUE(skip->isEnabled()) << "five of the six ±axis positions still calibrate the block";
  run("noise 1");
  QTest::mouseClick(skip, Qt::LeftButton);
  ASSERT_TRUE(wizard_wait([&] { return rows->item(0, CalibrationPages::kPosState)->text() == QStringLiteral("skipped"); }))
      << pages.progress_label()->text().toStdString();
  EXPECT_NE(rows->item(0, CalibrationPages::kPosReason)->text().indexOf(QStringLiteral("not settling")), -1);
  EXPECT_FALSE(skip->isVisible()) << "the question stays after the answer";
  pages.cancel();
  ASSERT_TRUE(wizard_wait([&] { return pages.page() == CalibrationPages::kPlanPage; }));
  session.stop();
}

TEST(WizardPages, CancelStopsTheWizardAndTheTableAndReturnsToThePlan) {
  (void)wizard_app();
  rig::Session session(wizard_session(5));
  ASSERT_TRUE(session.start().ok());
  CalibrationPages pages(session, fast_bench(session));
  WizardPlanChoice choice;
  choice.spec = "12";
  choice.seconds = 2.0;
  pages.set_plan_choice(choice);
  ASSERT_TRUE(pages.next());
  ASSERT_TRUE(wizard_wait([&] { return pages.positions_table()->item(1, CalibrationPages::kPosState)->text() != QStringLiteral("waiting"); }))
      << pages.progress_label()->text().toStdString();
  EXPECT_TRUE(pages.cancel_button()->isEnabled());
  EXPECT_FALSE(pages.back_button()->isEnabled()) << "Back while the wizard runs";
  QTest::mouseClick(pages.cancel_button(), Qt::LeftButton);
  ASSERT_TRUE(wizard_wait([&] { return pages.page() == CalibrationPages::kPlanPage; }));
  EXPECT_EQ(pages.wizard(), nullptr);
  EXPECT_NE(pages.check_label()->text().indexOf(QStringLiteral("Cancelled")), -1) << pages.check_label()->text().toStdString();
  EXPECT_TRUE(wizard_wait([&] {
    rig::SessionSnapshot snap;
    session.snapshot(snap);
    return snap.table.have_status && !snap.table.status.moving;
  })) << "the table still moves after Cancel";
  EXPECT_TRUE(pages.next_button()->isEnabled()) << "the plan can start again";
  session.stop();
}

}  // namespace
}  // namespace redlab::gui
