// The window's panels (gui/window/panels): each control sends the Session command text it
// should, clicked and typed on the real widgets (Qt Test), and a refused command — at once, or
// later as its outcome — shows its reason in the panel, in red, until the panel's next command.
// A recording FakePort sees the texts; two tests drive a real in-process simulated Session
// through SessionCommandPort (the table reaches a target set in the panel; a recording started and
// stopped in the panel leaves a session file the rig code opens with the fields typed in).
//
// The widgets need an X display: a private Xvfb (OffscreenDisplay) is started before the
// QApplication, both owned by a global test environment. No test asserts a wall-clock time; the
// Session tests wait for conditions with generous timeouts (a loaded 2-core machine).
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <unistd.h>

#include <QApplication>
#include <QImage>
#include <QSignalSpy>
#include <QSurfaceFormat>
#include <QTest>
#include <QVTKOpenGLNativeWidget.h>

#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_setup.hpp"
#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/panels/connection_panel.hpp"
#include "window/panels/estimators_panel.hpp"
#include "window/panels/fault_injection_panel.hpp"
#include "window/panels/fdi_panel.hpp"
#include "window/panels/recording_panel.hpp"
#include "window/panels/table_panel.hpp"

namespace redlab::gui {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

/// The display and the QApplication, for every test of this binary.
class PanelsQtEnvironment final : public ::testing::Environment {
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
  char name_[16] = "test_gui_panels";
  char* argv_[2] = {name_, nullptr};
  std::unique_ptr<OffscreenDisplay> display_;
  std::unique_ptr<QApplication> app_;
};
[[maybe_unused]] ::testing::Environment* const kPanelsQtEnvironment =
    ::testing::AddGlobalTestEnvironment(new PanelsQtEnvironment);

/// A CommandPort that records every text, and refuses or reports outcomes as told.
class PanelsFakePort final : public CommandPort {
 public:
  SentCommand send(const std::string& text) override {
    sent.push_back(text);
    if (!refuse_with.empty()) return {0, refuse_with};
    const std::uint64_t id = next_id_++;
    rig::CommandOutcome o;
    o.id = id;
    o.command = text;
    outcomes_[id] = o;
    last_id = id;
    return {id, {}};
  }
  [[nodiscard]] std::optional<rig::CommandOutcome> outcome(std::uint64_t id) const override {
    const auto it = outcomes_.find(id);
    if (it == outcomes_.end()) return std::nullopt;
    return it->second;
  }
  /// The Session's later outcome of the last command queued.
  void finish_last(rig::CommandStatus status, const std::string& text) {
    outcomes_.at(last_id).status = status;
    outcomes_.at(last_id).text = text;
  }
  [[nodiscard]] std::string last() const { return sent.empty() ? std::string() : sent.back(); }

  std::vector<std::string> sent;
  std::string refuse_with;  ///< non-empty: send() refuses with this reason
  std::uint64_t last_id{0};

 private:
  std::map<std::uint64_t, rig::CommandOutcome> outcomes_;
  std::uint64_t next_id_{1};
};

/// A frame built by hand.
struct PanelsFrame {
  rig::SessionSnapshot snap;
  std::vector<rig::SessionEvent> events;
  ViewSelection selection;
  [[nodiscard]] Frame frame() const { return Frame{snap, events, selection}; }
};

/// True when `text` holds `part` (std::string::contains is C++23).
bool has_text(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

void click(QWidget* w) { QTest::mouseClick(w, Qt::LeftButton); }

/// Replaces a spin box's number by typing `text`, as a user does, then Enter.
void type_number(QAbstractSpinBox* box, const char* text) {
  box->setFocus();
  box->selectAll();
  QTest::keyClicks(box, text);
  QTest::keyClick(box, Qt::Key_Return);
}

/// Chooses item `index` of a combo box with the keyboard (Home, then Down).
void choose(QComboBox* box, int index) {
  box->setFocus();
  QTest::keyClick(box, Qt::Key_Home);
  for (int i = 0; i < index; ++i) QTest::keyClick(box, Qt::Key_Down);
}

/// The panel on screen, as the window shows it.
void show_panel(QWidget& w) {
  w.resize(460, 640);
  w.show();
  ASSERT_TRUE(QTest::qWaitForWindowExposed(&w));
}

/// True when `label` is shown with a problem's colour and says `reason`.
::testing::AssertionResult shows_problem(const QLabel* label, const std::string& reason) {
  if (label->isHidden()) return ::testing::AssertionFailure() << "the feedback label is hidden";
  if (!has_text(label->text().toStdString(), reason)) {
    return ::testing::AssertionFailure() << "it says '" << label->text().toStdString() << "', not '" << reason << "'";
  }
  if (!label->styleSheet().contains(kProblemColour)) {
    return ::testing::AssertionFailure() << "not in the problem colour: " << label->styleSheet().toStdString();
  }
  return ::testing::AssertionSuccess();
}

/// Pixels of `label` (grabbed from its panel) that are the problem colour's red: the reason is on
/// screen in red, not only in the label's text.
int red_pixels(QWidget& panel, const QLabel* label) {
  const QImage img = panel.grab().toImage();
  const QRect r(label->mapTo(&panel, QPoint(0, 0)), label->size());
  const qreal ratio = img.devicePixelRatio();
  int n = 0;
  for (int y = static_cast<int>(r.top() * ratio); y < static_cast<int>(r.bottom() * ratio); ++y) {
    for (int x = static_cast<int>(r.left() * ratio); x < static_cast<int>(r.right() * ratio); ++x) {
      if (x < 0 || y < 0 || x >= img.width() || y >= img.height()) continue;
      const QColor c = img.pixelColor(x, y);
      if (c.red() > 120 && c.green() < 80 && c.blue() < 80) ++n;
    }
  }
  return n;
}

/// With REDLAB_PANEL_SCREENSHOTS=DIR, each panel's picture goes there (for the docs and review).
void save_screenshot(QWidget& panel, const char* name) {
  const char* dir = std::getenv("REDLAB_PANEL_SCREENSHOTS");
  if (dir == nullptr) return;
  QCoreApplication::processEvents();  // the layout requests of the last frame, as the window's loop runs them
  fs::create_directories(dir);
  panel.grab().save(QString::fromStdString((fs::path(dir) / (std::string(name) + ".png")).string()));
}

// ---- table ----

TEST(TablePanel, GoSendsAMoveWithTheTypedAnglesAndSpeed) {
  PanelsFakePort port;
  TablePanel panel(port);
  show_panel(panel);
  type_number(panel.roll_box(), "12.5");
  type_number(panel.pitch_box(), "-30");
  type_number(panel.speed_box(), "15");
  click(panel.go_button());
  EXPECT_EQ(port.last(), "move 12.5 -30 15");
  EXPECT_FALSE(panel.feedback().showing_problem());
}

TEST(TablePanel, PresetsHomeStopResetAndEStopSendTheirCommands) {
  PanelsFakePort port;
  TablePanel panel(port);
  show_panel(panel);
  for (std::size_t i = 0; i < kTablePresets.size(); ++i) click(panel.preset_button(i));
  click(panel.home_button());
  click(panel.stop_button());
  click(panel.reset_button());
  click(panel.estop_button());
  EXPECT_EQ(port.sent, (std::vector<std::string>{"move 0 0 10", "move 45 0 10", "move -45 0 10", "move 0 45 10",
                                                  "move 0 -45 10", "move 0 180 10", "home", "stop", "reset", "estop"}));
  // A preset also puts its angles into the boxes, so Go repeats it.
  EXPECT_DOUBLE_EQ(panel.pitch_box()->value(), 180.0);
}

TEST(TablePanel, OffersOnlyThePresetsInsideTheTableLimits) {
  PanelsFakePort port;
  TablePanel panel(port);
  PanelsFrame f;
  rig::TableLimits limits;  // a table whose pitch stops at ±100°: upside down is out of reach
  limits.pitch = {-100.0 * kDegToRad, 100.0 * kDegToRad};
  limits.roll = {-60.0 * kDegToRad, 60.0 * kDegToRad};
  limits.max_speed_rad_s = 20.0 * kDegToRad;
  f.snap.table.limits = limits;
  panel.show_frame(f.frame());
  for (std::size_t i = 0; i < kTablePresets.size(); ++i) {
    EXPECT_EQ(panel.preset_button(i)->isEnabled(), kTablePresets[i].pitch_deg != 180.0) << kTablePresets[i].name;
  }
  EXPECT_DOUBLE_EQ(panel.roll_box()->maximum(), 60.0);
  EXPECT_DOUBLE_EQ(panel.pitch_box()->minimum(), -100.0);
  EXPECT_DOUBLE_EQ(panel.speed_box()->maximum(), 20.0);
  // The default limits (roll ±100°, pitch ±185°) reach every preset.
  TablePanel defaults(port);
  f.snap.table.limits = rig::TableLimits{};
  defaults.show_frame(f.frame());
  for (std::size_t i = 0; i < kTablePresets.size(); ++i) EXPECT_TRUE(defaults.preset_button(i)->isEnabled());
}

TEST(TablePanel, ShowsTheTableStateTargetActualAndALatchedEStop) {
  PanelsFakePort port;
  TablePanel panel(port);
  PanelsFrame f;
  f.snap.table.connected = true;
  f.snap.table.have_status = true;
  f.snap.table.status.homed = true;
  f.snap.table.status.moving = true;
  f.snap.table.status.target = {10.0 * kDegToRad, -5.0 * kDegToRad};
  f.snap.table.status.actual = {4.25 * kDegToRad, -2.0 * kDegToRad};
  panel.show_frame(f.frame());
  const std::string before = panel.state_text().toStdString();
  EXPECT_TRUE(has_text(before, "homed, moving")) << before;
  EXPECT_TRUE(has_text(before, "target: roll 10.0°, pitch -5.0°")) << before;
  EXPECT_TRUE(has_text(before, "actual: roll 4.2°, pitch -2.0°")) << before;
  EXPECT_FALSE(has_text(before, "Emergency stop")) << before;
  f.snap.table.status.estop = true;
  f.snap.table.status.fault = rig::TableFault::kStall;
  panel.show_frame(f.frame());
  const std::string after = panel.state_text().toStdString();
  EXPECT_TRUE(has_text(after, "Emergency stop latched")) << after;
  EXPECT_TRUE(has_text(after, "stall")) << after;
}

TEST(TablePanel, ARefusalShowsItsReasonInRedUntilThePanelsNextCommand) {
  PanelsFakePort port;
  TablePanel panel(port);
  show_panel(panel);
  port.refuse_with = "the table is not homed: press Home first";
  click(panel.go_button());
  ASSERT_EQ(port.last(), "move 0 0 10");
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "the table is not homed: press Home first"));
  QCoreApplication::processEvents();
  EXPECT_GT(red_pixels(panel, panel.feedback().label()), 20) << "the reason is drawn in red";
  save_screenshot(panel, "table_panel_refused");
  // Frames come and go: the refusal stays.
  PanelsFrame f;
  panel.show_frame(f.frame());
  EXPECT_TRUE(panel.feedback().showing_problem());
  // The next command replaces it.
  port.refuse_with.clear();
  click(panel.home_button());
  EXPECT_FALSE(panel.feedback().showing_problem());
  EXPECT_FALSE(panel.feedback().label()->text().contains("not homed"));
}

TEST(TablePanel, ALaterRefusalOrFailureShowsItsReasonAtTheNextFrame) {
  PanelsFakePort port;
  TablePanel panel(port);
  PanelsFrame f;
  click(panel.go_button());
  panel.show_frame(f.frame());
  EXPECT_FALSE(panel.feedback().showing_problem()) << "pending: nothing wrong yet";
  port.finish_last(rig::CommandStatus::kRefused, "roll 0.000° pitch 0.000°: emergency stop latched; press Reset");
  EXPECT_FALSE(panel.feedback().showing_problem()) << "the panel looks at outcomes on its frames";
  panel.show_frame(f.frame());
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "Refused: move 0 0 10: roll 0.000° pitch 0.000°: emergency "
                                                       "stop latched; press Reset"));
  click(panel.stop_button());
  port.finish_last(rig::CommandStatus::kFailed, "no reply from the table within 500 ms");
  panel.show_frame(f.frame());
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "Failed: stop: no reply from the table within 500 ms"));
  click(panel.home_button());
  port.finish_last(rig::CommandStatus::kOk, "homing");
  panel.show_frame(f.frame());
  EXPECT_FALSE(panel.feedback().showing_problem());
  EXPECT_EQ(panel.feedback().label()->text().toStdString(), "home: homing");
}

// ---- connection ----

TEST(ConnectionPanel, SaysWhichRigAndOffersRecoveryOnlyForAComponentInError) {
  PanelsFakePort port;
  ConnectionPanel panel(port, RigDescription{true, "simulated rig n4-octa at 100 Hz", "nominal", 100.0});
  show_panel(panel);
  EXPECT_EQ(panel.rig_kind_text().toStdString(), "Simulated rig");
  PanelsFrame f;
  f.snap.components = {{"simulated rig", rig::ComponentState::kActive, ""},
                       {"sensor board", rig::ComponentState::kError, "no sample set for 2 s from /dev/pts/3"},
                       {"tilt table", rig::ComponentState::kActive, ""}};
  panel.show_frame(f.frame());
  const std::string comps = panel.components_text().toStdString();
  EXPECT_TRUE(has_text(comps, "sensor board: in error: no sample set for 2 s from /dev/pts/3")) << comps;
  EXPECT_TRUE(has_text(comps, "tilt table: running")) << comps;
  EXPECT_TRUE(panel.recover_sensors_button()->isEnabled());
  EXPECT_FALSE(panel.recover_table_button()->isEnabled());
  click(panel.recover_sensors_button());
  EXPECT_EQ(port.last(), "recover sensors");
  save_screenshot(panel, "connection_panel_sensor_error");

  f.snap.components[1] = {"sensor board", rig::ComponentState::kActive, ""};
  f.snap.components[2] = {"tilt table", rig::ComponentState::kError, "connect to 127.0.0.1:1502: refused"};
  panel.show_frame(f.frame());
  EXPECT_FALSE(panel.recover_sensors_button()->isEnabled());
  ASSERT_TRUE(panel.recover_table_button()->isEnabled());
  port.refuse_with = "'recover table': the session is stopping";
  click(panel.recover_table_button());
  EXPECT_EQ(port.last(), "recover table");
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "the session is stopping"));

  ConnectionPanel real(port, RigDescription{false, "serial /dev/ttyUSB0 at 2000 Hz", "cal.toml", 2000.0});
  EXPECT_EQ(real.rig_kind_text().toStdString(), "Real rig");
}

TEST(ConnectionPanel, ShowsTheLinkCountersAndEveryLostSetByWhereItWasLost) {
  PanelsFakePort port;
  ConnectionPanel panel(port, RigDescription{});
  PanelsFrame f;
  f.snap.link.frames = 1000;
  f.snap.link.sets_processed = 990;
  f.snap.link.queue_overflows = 8;
  f.snap.link.sets_rejected = 2;
  f.snap.link.sets_missed = 5;
  f.snap.link.sequence_gaps = 1;
  f.snap.link.crc_errors = 3;
  f.snap.link.disconnects = 1;
  f.snap.link.reopens = 1;
  panel.show_frame(f.frame());
  const std::string link = panel.link_text().toStdString();
  EXPECT_TRUE(has_text(link, "1000 sample sets received, 990 processed")) << link;
  EXPECT_TRUE(has_text(link, "15 sample sets lost: 5 missed on the link, 0 incomplete (CAN), 8 the processing had no "
                            "room for, 2 with a wrong channel count, 0 discarded"))
      << link;
  EXPECT_TRUE(has_text(link, "3 damaged frames (3 CRC errors")) << link;
  EXPECT_TRUE(has_text(link, "1 disconnects, 1 reopened")) << link;
  // The rate: sets processed per second of session time, once a second of it has passed.
  f.snap.t_s = 10.0;
  panel.show_frame(f.frame());
  f.snap.t_s = 11.0;
  f.snap.link.sets_processed = 1190;
  panel.show_frame(f.frame());
  EXPECT_TRUE(has_text(panel.link_text().toStdString(), "200.0 Hz measured")) << panel.link_text().toStdString();
}

// ---- estimators ----

TEST(EstimatorsPanel, CheckboxesAndTheEllipsoidChoiceEditTheWindowsSelection) {
  ViewSelection selection;
  EstimatorsPanel panel(selection);
  show_panel(panel);
  QSignalSpy changed(&panel, &EstimatorsPanel::selection_changed);
  using estimators::BankEstimator;
  ASSERT_FALSE(selection.is_shown(BankEstimator::kBayesian));
  click(panel.shown_box(BankEstimator::kBayesian));
  EXPECT_TRUE(selection.is_shown(BankEstimator::kBayesian));
  ASSERT_TRUE(selection.is_shown(BankEstimator::kKalman));
  click(panel.shown_box(BankEstimator::kKalman));
  EXPECT_FALSE(selection.is_shown(BankEstimator::kKalman));
  click(panel.truth_box());
  EXPECT_FALSE(selection.truth);
  choose(panel.ellipsoid_box(), 4);
  EXPECT_EQ(selection.ellipsoid, BankEstimator::kKalman);
  EXPECT_GE(changed.count(), 4);
  // The window changes the selection itself (a shortcut): the boxes follow, without a signal.
  const int signals_before = changed.count();
  selection.shown[estimators::slot(BankEstimator::kNeuralNet)] = true;
  PanelsFrame f;
  f.selection = selection;
  panel.show_frame(f.frame());
  EXPECT_TRUE(panel.shown_box(BankEstimator::kNeuralNet)->isChecked());
  EXPECT_EQ(changed.count(), signals_before);
}

TEST(EstimatorsPanel, ShowsEachEstimateAndTheTruthInMetresPerSecondSquared) {
  ViewSelection selection;
  EstimatorsPanel panel(selection);
  show_panel(panel);
  PanelsFrame f;
  f.snap.have_sample = true;
  for (auto& e : f.snap.sample.bank.estimators) e.status = estimators::Status::kNotObservable;
  auto& ls = f.snap.sample.bank.estimators[estimators::slot(estimators::BankEstimator::kLeastSquares)];
  ls.status = estimators::Status::kOk;
  ls.estimate.valid = true;
  ls.estimate.f_inB = Vec3(0.1, -0.25, 9.8);
  f.snap.truth.known = true;
  f.snap.truth.f_inB = Vec3(0.0, 0.0, kGravity);
  panel.show_frame(f.frame());
  EXPECT_EQ(panel.estimate_text(estimators::BankEstimator::kLeastSquares).toStdString(),
            " +0.100  -0.250  +9.800   9.804");
  EXPECT_TRUE(has_text(panel.estimate_text(estimators::BankEstimator::kKalman).toStdString(), "none (not observable)"));
  EXPECT_TRUE(has_text(panel.truth_text().toStdString(), "+9.807")) << panel.truth_text().toStdString();
  save_screenshot(panel, "estimators_panel");
}

// ---- fault detection ----

TEST(FdiPanel, ReadmitButtonsSendTheirCommandsForTheChosenSensor) {
  PanelsFakePort port;
  const estimators::Block block = estimators::make_preset("n4-octa");
  FdiPanel panel(port, block, 1e-3);
  show_panel(panel);
  choose(panel.sensor_box(), 2);
  click(panel.readmit_button());
  EXPECT_EQ(port.last(), "readmit 3");
  click(panel.readmit_all_button());
  EXPECT_EQ(port.last(), "readmit all");
  const std::string threshold = panel.threshold_text().toStdString();
  EXPECT_EQ(threshold, "in force: p_fa 0.001 per sample (set at start)");
  PanelsFrame f;
  port.finish_last(rig::CommandStatus::kRefused, "no sensor is excluded");
  panel.show_frame(f.frame());
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "no sensor is excluded"));
}

TEST(FdiPanel, ShowsStateStatisticExcludedSensorsAndListsTheDetectorsEvents) {
  PanelsFakePort port;
  const estimators::Block block = estimators::make_preset("n4-octa");
  FdiPanel panel(port, block, 1e-3);
  show_panel(panel);
  PanelsFrame f;
  f.snap.have_sample = true;
  f.snap.have_stats = true;
  f.snap.stats.alarms = 2;
  f.snap.stats.isolations = 1;
  estimators::FdiResult& r = f.snap.sample.bank.fdi;
  r.state = estimators::FdiState::kIsolated;
  r.statistic = 3.5;
  r.threshold = 16.27;  // χ²₃ at 1 − 10⁻³: six working channels after S2 left
  estimators::ChannelMask mask = block.all_channels();
  for (const int ch : block.sensor(1).channels) mask.set(ch, false);
  f.snap.sample.mask = mask;
  rig::FdiEvent isolated;
  isolated.kind = rig::FdiEvent::Kind::kIsolated;
  isolated.sensor = 1;
  f.events.push_back(rig::SessionEvent{7, 3.25, rig::SessionEvent::Kind::kFdi, "fdi",
                                       "isolated S2 after 12 samples in alarm", 0, rig::CommandStatus::kOk, isolated});
  f.events.push_back(rig::SessionEvent{8, 3.5, rig::SessionEvent::Kind::kTable, "table", "in position", 0,
                                       rig::CommandStatus::kOk, std::nullopt});
  panel.show_frame(f.frame());
  EXPECT_EQ(panel.state_text().toStdString(), "isolated");
  EXPECT_EQ(panel.statistic_text().toStdString(), "‖p‖² 3.50 vs threshold 16.27 (χ², 3 degrees of freedom)");
  EXPECT_EQ(panel.excluded_text().toStdString(), "excluded from the estimates: S2");
  ASSERT_EQ(panel.event_list()->count(), 1) << "only the detector's events are listed";
  EXPECT_EQ(panel.event_list()->item(0)->text().toStdString(), "t = 3.25 s: isolated S2 after 12 samples in alarm");
  save_screenshot(panel, "fdi_panel_isolated");
  f.events.clear();
  panel.show_frame(f.frame());
  EXPECT_EQ(panel.event_list()->count(), 1) << "events are listed once";
  click(panel.clear_list_button());
  EXPECT_EQ(panel.event_list()->count(), 0);
  EXPECT_TRUE(port.sent.empty()) << "clearing the list sends nothing";
}

TEST(FdiPanel, ApplySendsTheChosenFalseAlarmProbabilityAsACommandTheSessionParses) {
  PanelsFakePort port;
  const estimators::Block block = estimators::make_preset("n4-octa");
  FdiPanel panel(port, block, 1e-3);
  show_panel(panel);
  ASSERT_EQ(panel.p_fa_box()->count(), 6) << "the decades 10⁻² … 10⁻⁷; the start value 10⁻³ is one";
  EXPECT_EQ(panel.p_fa_box()->currentData().toDouble(), 1e-3) << "the value in force is chosen at first";
  EXPECT_EQ(panel.p_fa_box()->itemText(1).toStdString(), "10⁻³: 1 in 1 000 samples");
  choose(panel.p_fa_box(), 2);
  // Before Apply: the threshold 10⁻⁴ gives on the octahedron's d = 8 − 3 = 5 (χ²₅ tables: 25.74).
  EXPECT_EQ(panel.preview_text().toStdString(), "Apply: threshold 25.74 for p_fa 0.0001 on the working channels now");
  EXPECT_TRUE(port.sent.empty()) << "choosing sends nothing";
  click(panel.apply_p_fa_button());
  EXPECT_EQ(port.sent, std::vector<std::string>{"p-fa 0.0001"});
  // Every offered value makes a command the parser takes back to the same P.
  for (int i = 0; i < panel.p_fa_box()->count(); ++i) {
    panel.p_fa_box()->setCurrentIndex(i);
    click(panel.apply_p_fa_button());
    const rig::SessionCommand c = rig::parse_session_command(port.last(), block.sensor_count());
    EXPECT_EQ(c.kind, rig::SessionCommand::Kind::kFalseAlarm) << port.last();
    EXPECT_EQ(c.p_fa, panel.p_fa_box()->itemData(i).toDouble()) << port.last();
  }
  // The Session's refusal shows with its reason.
  port.finish_last(rig::CommandStatus::kRefused, "the sensor board link is not running");
  PanelsFrame f;
  panel.show_frame(f.frame());
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "the sensor board link is not running"));
  // A starting value that is not a decade is offered in its place.
  FdiPanel odd(port, block, 5e-3);
  ASSERT_EQ(odd.p_fa_box()->count(), 7);
  EXPECT_EQ(odd.p_fa_box()->currentIndex(), 1);
  EXPECT_EQ(odd.p_fa_box()->currentText().toStdString(), "0.005");
}

// ---- fault injection ----

TEST(FaultInjectionPanel, EachControlSendsItsFaultClearOrNoiseCommand) {
  PanelsFakePort port;
  const estimators::Block block = estimators::make_preset("n4-octa");
  FaultInjectionPanel panel(port, block, true);
  show_panel(panel);
  choose(panel.sensor_box(), 1);
  choose(panel.kind_box(), 3);  // bias-step
  ASSERT_TRUE(panel.value_box()->isEnabled());
  type_number(panel.value_box(), "2.5");
  click(panel.inject_button());
  EXPECT_EQ(port.last(), "fault 2 bias-step 2.5");
  choose(panel.kind_box(), 0);  // stuck takes no value
  EXPECT_FALSE(panel.value_box()->isEnabled());
  click(panel.inject_button());
  EXPECT_EQ(port.last(), "fault 2 stuck");
  choose(panel.kind_box(), 7);  // dropout
  type_number(panel.value_box(), "0.25");
  click(panel.inject_button());
  EXPECT_EQ(port.last(), "fault 2 dropout 0.25");
  click(panel.clear_button());
  EXPECT_EQ(port.last(), "clear 2");
  click(panel.clear_all_button());
  EXPECT_EQ(port.last(), "clear");
  type_number(panel.noise_box(), "3");
  click(panel.noise_button());
  EXPECT_EQ(port.last(), "noise 3");
  EXPECT_TRUE(panel.mode_text().toStdString().starts_with("Simulated rig")) << panel.mode_text().toStdString();
}

TEST(FaultInjectionPanel, OnARealRigSaysTheFaultIsInSoftwareAndShowsARefusal) {
  PanelsFakePort port;
  const estimators::Block block = estimators::make_preset("n4-octa");
  FaultInjectionPanel panel(port, block, false);
  show_panel(panel);
  EXPECT_TRUE(panel.mode_text().toStdString().starts_with("Software fault on a real rig's readings"))
      << panel.mode_text().toStdString();
  port.refuse_with = "'fault 1 stuck': software faults need the sensor board running";
  click(panel.inject_button());
  EXPECT_EQ(port.last(), "fault 1 stuck") << "the same text as on the simulated rig";
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "software faults need the sensor board running"));
  save_screenshot(panel, "fault_injection_real_rig_refused");
}

// ---- a real Session ----

/// Waits until `done()`, pumping the Qt events; true if done within `timeout`.
template <class Done>
bool panels_eventually(Done done, std::chrono::milliseconds timeout = 30s) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    QCoreApplication::processEvents();
    std::this_thread::sleep_for(20ms);
  }
  return done();
}

/// One frame of a real Session for `view`, as the window makes it.
struct PanelsSessionFrames {
  explicit PanelsSessionFrames(rig::Session& s) : session(s) {}
  rig::Session& session;
  ViewSelection selection;
  rig::SessionSnapshot snap;
  std::vector<rig::SessionEvent> events;
  std::uint64_t seen{0};
  void show(FrameView& view) {
    session.snapshot(snap);
    events.clear();
    seen = session.events_since(seen, events);
    view.show_frame(Frame{snap, events, selection});
  }
};

rig::SessionConfig panels_simulated_bench() {
  rig::SimBenchOptions o;
  o.rate_Hz = 100.0;
  o.seed = 11;
  return rig::simulated_session_config(o);  // in process
}

bool panels_table_at_rest(PanelsSessionFrames& frames, FrameView& view) {
  return panels_eventually([&] {
    frames.show(view);
    const rig::TableView& t = frames.snap.table;
    return t.have_status && t.status.homed && t.status.in_position && !t.status.moving;
  });
}

TEST(PanelsOnASession, HomeThenGoInTheTablePanelMovesTheSimulatedTable) {
  rig::Session session(panels_simulated_bench());
  ASSERT_TRUE(session.start().ok());
  SessionCommandPort port(session);
  TablePanel panel(port);
  show_panel(panel);
  PanelsSessionFrames frames{session};
  ASSERT_TRUE(panels_table_at_rest(frames, panel)) << "the simulated table homes itself at start";

  click(panel.home_button());
  // Its outcome (the table accepted the homing run), then a poll taken after it, then rest.
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return panel.feedback().label()->text() != "home: sent";
  }));
  const std::uint64_t polls_at_outcome = frames.snap.table.polls;
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return frames.snap.table.polls > polls_at_outcome + 1;
  }));
  ASSERT_TRUE(panels_table_at_rest(frames, panel));
  EXPECT_FALSE(panel.feedback().showing_problem()) << panel.feedback().label()->text().toStdString();

  type_number(panel.roll_box(), "10");
  type_number(panel.pitch_box(), "-5");
  type_number(panel.speed_box(), "30");
  click(panel.go_button());
  // The table's target is what the panel asked for (to its angle registers' 0.001°).
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    const rig::TableStatus& s = frames.snap.table.status;
    return std::abs(s.target.roll_rad - 10.0 * kDegToRad) < 0.002 * kDegToRad &&
           std::abs(s.target.pitch_rad + 5.0 * kDegToRad) < 0.002 * kDegToRad;
  })) << panel.state_text().toStdString();
  ASSERT_TRUE(panels_table_at_rest(frames, panel));
  EXPECT_FALSE(panel.feedback().showing_problem()) << panel.feedback().label()->text().toStdString();
  EXPECT_TRUE(has_text(panel.state_text().toStdString(), "target: roll 10.0°, pitch -5.0°"))
      << panel.state_text().toStdString();
  EXPECT_TRUE(has_text(panel.state_text().toStdString(), "actual: roll 10.0°, pitch -5.0°"))
      << panel.state_text().toStdString();
  save_screenshot(panel, "table_panel_session");
  session.stop();
}

TEST(PanelsOnASession, TheSessionsRefusalOfAReadmitShowsInTheFdiPanel) {
  rig::Session session(panels_simulated_bench());
  ASSERT_TRUE(session.start().ok());
  SessionCommandPort port(session);
  FdiPanel panel(port, session.block(), session.config().pipeline.bank.fdi.p_fa);
  show_panel(panel);
  PanelsSessionFrames frames{session};
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return frames.snap.have_sample;
  }));
  click(panel.readmit_all_button());  // nothing is excluded
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return panel.feedback().showing_problem();
  }));
  EXPECT_TRUE(shows_problem(panel.feedback().label(), "Refused: readmit all: no sensor is excluded"));
  EXPECT_EQ(panel.state_text().toStdString(), "monitoring");
  save_screenshot(panel, "fdi_panel_session");
  session.stop();
}

TEST(PanelsOnASession, ApplyingAFalseAlarmProbabilityInTheFdiPanelChangesTheThresholdShown) {
  rig::Session session(panels_simulated_bench());
  ASSERT_TRUE(session.start().ok());
  SessionCommandPort port(session);
  FdiPanel panel(port, session.block(), session.config().pipeline.bank.fdi.p_fa);
  show_panel(panel);
  PanelsSessionFrames frames{session};
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return frames.snap.have_sample;
  }));
  const int d = frames.snap.sample.mask.count() - 3;
  ASSERT_EQ(d, 5);
  const auto shown = [](double p_fa, double threshold) {
    return "in force: p_fa " + command_number(p_fa) + " per sample, threshold " +
           QString::number(threshold, 'f', 2).toStdString() + " (χ², 5 degrees of freedom)";
  };
  EXPECT_EQ(panel.threshold_text().toStdString(), shown(1e-3, estimators::stats::chi2_threshold(1e-3, d)));

  choose(panel.p_fa_box(), 4);  // 10⁻⁶
  click(panel.apply_p_fa_button());
  const double chi2 = estimators::stats::chi2_threshold(1e-6, d);  // 35.89
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return frames.snap.sample.bank.fdi.p_fa == 1e-6;
  })) << panel.threshold_text().toStdString();
  EXPECT_EQ(frames.snap.sample.bank.fdi.threshold, chi2);
  EXPECT_EQ(panel.threshold_text().toStdString(), shown(1e-6, chi2));
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return panel.feedback().label()->text() != "p-fa 1e-06: sent";
  }));
  EXPECT_FALSE(panel.feedback().showing_problem()) << panel.feedback().label()->text().toStdString();
  EXPECT_TRUE(has_text(panel.feedback().label()->text().toStdString(),
                       "p-fa 1e-06: threshold χ²_5 = " + QString::number(chi2, 'f', 2).toStdString() +
                           " for p_fa 1e-06 on 8 working channels"))
      << panel.feedback().label()->text().toStdString();
  save_screenshot(panel, "fdi_panel_p_fa");
  session.stop();
}

/// A folder of its own under the system's temporary one, removed afterwards.
struct PanelsTempDir {
  fs::path path;
  PanelsTempDir() {
    path = fs::temp_directory_path() / ("redlab_panels_" + std::to_string(::getpid()));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~PanelsTempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

TEST(PanelsOnASession, ARecordingStartedAndStoppedInThePanelIsASessionFileWithItsFields) {
  PanelsTempDir dir;
  const fs::path file = dir.path / "group3.sqlite";
  rig::Session session(panels_simulated_bench());
  ASSERT_TRUE(session.start().ok());
  rig::RecordingInfo info;
  info.seed = 11;
  RecordingPanel panel(session, info);
  show_panel(panel);
  QSignalSpy changed(&panel, &RecordingPanel::recording_changed);
  PanelsSessionFrames frames{session};
  EXPECT_FALSE(panel.note_button()->isEnabled()) << "notes need a recording";

  QTest::keyClicks(panel.file_edit(), QString::fromStdString(file.string()));
  QTest::keyClicks(panel.lab_edit(), "Lab B");
  QTest::keyClicks(panel.group_edit(), "group 3");
  QTest::keyClicks(panel.operator_edit(), "Ada");
  click(panel.start_button());
  ASSERT_TRUE(panel.recording()) << panel.problem_text().toStdString();
  ASSERT_EQ(changed.count(), 1);
  EXPECT_FALSE(panel.start_button()->isEnabled());
  ASSERT_TRUE(panels_eventually([&] {
    frames.show(panel);
    return panel.recorder()->status().counts.sets >= 50;
  }));
  EXPECT_TRUE(panel.status_text().toStdString().starts_with("recording to " + file.string()))
      << panel.status_text().toStdString();
  QTest::keyClicks(panel.note_edit(), "tilted the table by hand");
  click(panel.note_button());
  EXPECT_TRUE(panel.note_edit()->text().isEmpty());
  save_screenshot(panel, "recording_panel_recording");
  click(panel.stop_button());
  ASSERT_FALSE(panel.recording());
  ASSERT_TRUE(panel.last_status().has_value());
  EXPECT_EQ(panel.last_status()->state, rig::RecorderState::kStopped);
  EXPECT_TRUE(panel.problem_text().isEmpty()) << panel.problem_text().toStdString();

  {
    const rig::SessionFileReader reader(file);
    EXPECT_EQ(reader.metadata().lab, "Lab B");
    EXPECT_EQ(reader.metadata().group, "group 3");
    EXPECT_EQ(reader.metadata().operator_name, "Ada");
    ASSERT_TRUE(reader.metadata().seed.has_value());
    EXPECT_EQ(*reader.metadata().seed, 11U);
    EXPECT_TRUE(reader.closed());
    EXPECT_GE(reader.counts().sets, 50U);
    EXPECT_EQ(reader.counts().sets, panel.last_status()->counts.sets);
    bool note_found = false;
    for (const rig::RecordedEvent& e : reader.events()) {
      note_found = note_found || (e.kind == rig::RecordedEventKind::kNote && e.text == "tilted the table by hand");
    }
    EXPECT_TRUE(note_found) << "the note is in the recording's event log";
  }

  // The same file again, without "replace": refused in plain words, and the first recording kept.
  const std::uint64_t sets = panel.last_status()->counts.sets;
  click(panel.start_button());
  EXPECT_FALSE(panel.recording());
  const std::string problem = panel.problem_text().toStdString();
  EXPECT_TRUE(has_text(problem, "already exists")) << problem;
  EXPECT_TRUE(has_text(problem, "Replace the file if it exists")) << problem;
  save_screenshot(panel, "recording_panel_exists");
  session.stop();
  const rig::SessionFileReader again(file);
  EXPECT_EQ(again.counts().sets, sets);
}

TEST(PanelsOnASession, ARecordingThatCannotStartSaysWhyAndLeavesNoFile) {
  PanelsTempDir dir;
  rig::Session session(panels_simulated_bench());  // not started yet
  RecordingPanel panel(session, rig::RecordingInfo{});
  show_panel(panel);
  click(panel.start_button());
  EXPECT_FALSE(panel.recording());
  EXPECT_TRUE(has_text(panel.problem_text().toStdString(), "Give a file name")) << panel.problem_text().toStdString();

  QTest::keyClicks(panel.file_edit(), QString::fromStdString((dir.path / "no_such_folder" / "g.sqlite").string()));
  click(panel.start_button());
  EXPECT_FALSE(panel.recording());
  EXPECT_TRUE(has_text(panel.problem_text().toStdString(), "The recording did not start: "))
      << panel.problem_text().toStdString();

  // A session that has not started: the file the recorder created is removed again (it holds nothing).
  const fs::path file = dir.path / "early.sqlite";
  panel.file_edit()->clear();
  QTest::keyClicks(panel.file_edit(), QString::fromStdString(file.string()));
  click(panel.start_button());
  EXPECT_FALSE(panel.recording());
  EXPECT_FALSE(panel.problem_text().isEmpty());
  EXPECT_FALSE(fs::exists(file));
  EXPECT_FALSE(panel.note_button()->isEnabled());
}

}  // namespace
}  // namespace redlab::gui
