#include "window/panels/table_panel.hpp"

#include <QGridLayout>
#include <QHBoxLayout>
#include <QVBoxLayout>

#include <fmt/format.h>

#include "redlab/estimators/types.hpp"

namespace redlab::gui {
namespace {

QDoubleSpinBox* table_angle_box(QWidget* parent, double min_deg, double max_deg, const char* tooltip) {
  auto* b = new QDoubleSpinBox(parent);
  b->setRange(min_deg, max_deg);
  b->setDecimals(1);
  b->setSingleStep(5.0);
  b->setSuffix(" °");
  b->setValue(0.0);
  b->setToolTip(tooltip);
  return b;
}

QPushButton* table_button(const char* text, const char* tooltip, QWidget* parent) {
  auto* b = new QPushButton(text, parent);
  b->setToolTip(tooltip);
  return b;
}

}  // namespace

TablePanel::TablePanel(CommandPort& port, QWidget* parent) : QWidget(parent), feedback_(port, this) {
  const rig::TableLimits defaults{};
  auto* layout = new QVBoxLayout(this);

  auto* go_box = new QGroupBox("Go to angles", this);
  auto* go_grid = new QGridLayout(go_box);
  roll_ = table_angle_box(go_box, defaults.roll.min_rad * kRadToDeg, defaults.roll.max_rad * kRadToDeg,
                          "Roll: the outer axis's angle to move to (degrees).");
  pitch_ = table_angle_box(go_box, defaults.pitch.min_rad * kRadToDeg, defaults.pitch.max_rad * kRadToDeg,
                           "Pitch: the inner axis's angle to move to (degrees).");
  speed_ = new QDoubleSpinBox(go_box);
  speed_->setRange(0.1, defaults.max_speed_rad_s * kRadToDeg);
  speed_->setDecimals(1);
  speed_->setSuffix(" °/s");
  speed_->setValue(kDefaultSpeed_deg_s);
  speed_->setToolTip("How fast each axis turns during the move (degrees per second).");
  go_ = table_button("Go", "Move the table to the roll and pitch above at this speed (command: move ROLL PITCH SPEED).",
                     go_box);
  go_grid->addWidget(new QLabel("Roll", go_box), 0, 0);
  go_grid->addWidget(roll_, 0, 1);
  go_grid->addWidget(new QLabel("Pitch", go_box), 1, 0);
  go_grid->addWidget(pitch_, 1, 1);
  go_grid->addWidget(new QLabel("Speed", go_box), 2, 0);
  go_grid->addWidget(speed_, 2, 1);
  go_grid->addWidget(go_, 0, 2, 3, 1);
  layout->addWidget(go_box);

  auto* preset_box = new QGroupBox("Presets", this);
  auto* preset_grid = new QGridLayout(preset_box);
  for (std::size_t i = 0; i < kTablePresets.size(); ++i) {
    const TablePreset& p = kTablePresets[i];
    auto* b = table_button(p.name, "", preset_box);
    b->setToolTip(QString::fromStdString(
        fmt::format("{} Moves to roll {}°, pitch {}° at the speed above.", p.tooltip, p.roll_deg, p.pitch_deg)));
    presets_[i] = b;
    preset_grid->addWidget(b, static_cast<int>(i / 2), static_cast<int>(i % 2));
    connect(b, &QPushButton::clicked, this, [this, i] {
      const TablePreset& q = kTablePresets[i];
      roll_->setValue(q.roll_deg);
      pitch_->setValue(q.pitch_deg);
      go();
    });
  }
  layout->addWidget(preset_box);

  auto* motion_box = new QGroupBox("Motion", this);
  auto* motion_row = new QHBoxLayout(motion_box);
  home_ = table_button("Home", "Run the homing sequence: the table finds its reference marks (command: home).",
                       motion_box);
  stop_ = table_button("Stop", "Stop the move in progress and hold the current angles (command: stop).", motion_box);
  reset_ = table_button("Reset", "Clear a latched emergency stop or fault (command: reset).", motion_box);
  estop_ = table_button("EMERGENCY STOP", "Cut the motors at once; Reset clears it (command: estop).", motion_box);
  estop_->setStyleSheet("background-color: #c00000; color: white; font-weight: bold;");
  motion_row->addWidget(home_);
  motion_row->addWidget(stop_);
  motion_row->addWidget(reset_);
  motion_row->addWidget(estop_);
  layout->addWidget(motion_box);

  auto* state_box = new QGroupBox("Table state", this);
  auto* state_col = new QVBoxLayout(state_box);
  link_ = new QLabel("no table yet", state_box);
  flags_ = new QLabel(state_box);
  target_ = new QLabel(state_box);
  actual_ = new QLabel(state_box);
  alarm_ = new QLabel(state_box);
  alarm_->setStyleSheet(QString("color: %1; font-weight: bold;").arg(kProblemColour));
  alarm_->setWordWrap(true);
  alarm_->hide();
  message_ = new QLabel(state_box);
  message_->setWordWrap(true);
  target_->setToolTip("The angles the table's servo is holding or moving to.");
  actual_->setToolTip("The angles the table's encoders measure.");
  for (QLabel* l : {link_, flags_, target_, actual_, alarm_, message_}) state_col->addWidget(l);
  layout->addWidget(state_box);

  layout->addWidget(feedback_.label());
  layout->addStretch(1);

  connect(go_, &QPushButton::clicked, this, [this] { go(); });
  connect(home_, &QPushButton::clicked, this, [this] { send("home"); });
  connect(stop_, &QPushButton::clicked, this, [this] { send("stop"); });
  connect(reset_, &QPushButton::clicked, this, [this] { send("reset"); });
  connect(estop_, &QPushButton::clicked, this, [this] { send("estop"); });
}

void TablePanel::send(const std::string& text) {
  feedback_.send(text);
  emit command_sent(QString::fromStdString(text));
}

void TablePanel::go() {
  send(fmt::format("move {} {} {}", command_number(roll_->value()), command_number(pitch_->value()),
                   command_number(speed_->value())));
}

void TablePanel::apply_limits(const rig::TableLimits& limits) {
  if (limits_ && limits_->roll.min_rad == limits.roll.min_rad && limits_->roll.max_rad == limits.roll.max_rad &&
      limits_->pitch.min_rad == limits.pitch.min_rad && limits_->pitch.max_rad == limits.pitch.max_rad &&
      limits_->max_speed_rad_s == limits.max_speed_rad_s) {
    return;
  }
  limits_ = limits;
  roll_->setRange(limits.roll.min_rad * kRadToDeg, limits.roll.max_rad * kRadToDeg);
  pitch_->setRange(limits.pitch.min_rad * kRadToDeg, limits.pitch.max_rad * kRadToDeg);
  speed_->setMaximum(limits.max_speed_rad_s * kRadToDeg);
  roll_->setToolTip(QString::fromStdString(fmt::format("Roll: the outer axis's angle to move to ({:.0f}° … {:.0f}°).",
                                                       limits.roll.min_rad * kRadToDeg,
                                                       limits.roll.max_rad * kRadToDeg)));
  pitch_->setToolTip(QString::fromStdString(fmt::format("Pitch: the inner axis's angle to move to ({:.0f}° … {:.0f}°).",
                                                        limits.pitch.min_rad * kRadToDeg,
                                                        limits.pitch.max_rad * kRadToDeg)));
  for (std::size_t i = 0; i < kTablePresets.size(); ++i) {
    const TablePreset& p = kTablePresets[i];
    const bool reachable = limits.roll.contains(p.roll_deg * kDegToRad) && limits.pitch.contains(p.pitch_deg * kDegToRad);
    presets_[i]->setEnabled(reachable);
    presets_[i]->setToolTip(reachable ? QString::fromStdString(fmt::format("{} Moves to roll {}°, pitch {}° at the speed above.",
                                                                           p.tooltip, p.roll_deg, p.pitch_deg))
                                      : QString("Outside this table's limits."));
  }
}

void TablePanel::show_frame(const Frame& frame) {
  feedback_.poll();
  const rig::TableView& t = frame.snapshot.table;
  if (t.limits) apply_limits(*t.limits);
  link_->setText(QString::fromStdString(
      t.connected ? fmt::format("connected to {}", t.endpoint.empty() ? std::string("the table") : t.endpoint)
                  : fmt::format("not connected{}", t.endpoint.empty() ? std::string() : " (" + t.endpoint + ")")));
  link_->setStyleSheet(t.connected ? QString() : QString("color: %1;").arg(kProblemColour));
  if (!t.have_status) {
    flags_->setText("no status from the table yet");
    target_->clear();
    actual_->clear();
    alarm_->hide();
  } else {
    const rig::TableStatus& s = t.status;
    flags_->setText(QString::fromStdString(fmt::format(
        "{}, {}", s.homed ? "homed" : "not homed",
        s.homing ? "homing" : s.moving ? "moving" : s.in_position ? "in position" : "holding")));
    target_->setText("target: roll " + degrees_text(s.target.roll_rad) + ", pitch " + degrees_text(s.target.pitch_rad));
    actual_->setText("actual: roll " + degrees_text(s.actual.roll_rad) + ", pitch " + degrees_text(s.actual.pitch_rad));
    std::string alarm;
    if (s.estop) alarm = "Emergency stop latched: press Reset to clear it.";
    if (s.fault != rig::TableFault::kNone) {
      alarm += fmt::format("{}Table fault: {} on the {} axis; press Reset, then Home.", alarm.empty() ? "" : " ",
                           to_string(s.fault), to_string(s.fault_axis));
    }
    alarm_->setText(QString::fromStdString(alarm));
    alarm_->setVisible(!alarm.empty());
  }
  message_->setText(QString::fromStdString(t.last_message));
  message_->setStyleSheet(t.last_failed ? QString("color: %1;").arg(kProblemColour) : QString());
}

QString TablePanel::state_text() const {
  return link_->text() + "\n" + flags_->text() + "\n" + target_->text() + "\n" + actual_->text() + "\n" +
         alarm_->text();
}

}  // namespace redlab::gui
