#include "window/panels/connection_panel.hpp"

#include <QGroupBox>
#include <QHBoxLayout>
#include <QVBoxLayout>

#include <fmt/format.h>

#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::gui {
namespace {

/// Window over which the panel measures the sample rate (s).
constexpr double kConnectionRateWindow_s = 1.0;

const char* connection_state_words(rig::ComponentState s) {
  switch (s) {
    case rig::ComponentState::kUnconfigured: return "not set up";
    case rig::ComponentState::kInactive: return "stopped";
    case rig::ComponentState::kActive: return "running";
    case rig::ComponentState::kError: return "in error";
  }
  return "unknown";
}

}  // namespace

RigDescription describe_rig(const rig::Session& session) {
  RigDescription d;
  d.simulated = session.simulated();
  d.source_text = session.config().source_text;
  d.calibration_text = session.config().calibration_text;
  d.rate_Hz = session.config().rate_Hz;
  return d;
}

ConnectionPanel::ConnectionPanel(CommandPort& port, RigDescription rig, QWidget* parent)
    : QWidget(parent), feedback_(port, this), rig_(std::move(rig)) {
  auto* layout = new QVBoxLayout(this);

  auto* rig_box = new QGroupBox("Bench", this);
  auto* rig_col = new QVBoxLayout(rig_box);
  kind_ = new QLabel(rig_.simulated ? "Simulated rig" : "Real rig", rig_box);
  QFont bold = kind_->font();
  bold.setBold(true);
  kind_->setFont(bold);
  kind_->setToolTip(rig_.simulated ? "RedLab simulates the sensor board and the tilt table; they speak the real protocols."
                                   : "A real sensor board and tilt table, as the rig file describes them.");
  rig_col->addWidget(kind_);
  auto* source = new QLabel(QString::fromStdString(rig_.source_text), rig_box);
  source->setWordWrap(true);
  source->setToolTip("Where the sample sets come from.");
  rig_col->addWidget(source);
  auto* cal = new QLabel(QString::fromStdString("calibration: " + rig_.calibration_text), rig_box);
  cal->setWordWrap(true);
  cal->setToolTip("How the board's counts are converted to m/s².");
  rig_col->addWidget(cal);
  if (rig_.rate_Hz > 0.0) rig_col->addWidget(new QLabel(with_unit(rig_.rate_Hz, 0, "Hz configured"), rig_box));
  layout->addWidget(rig_box);

  auto* comp_box = new QGroupBox("Components", this);
  auto* comp_col = new QVBoxLayout(comp_box);
  components_grid_ = new QGridLayout();
  comp_col->addLayout(components_grid_);
  auto* recover_row = new QHBoxLayout();
  recover_sensors_ = new QPushButton("Recover sensors", comp_box);
  recover_sensors_->setToolTip("Bring the sensor-board link up again after an error (command: recover sensors).");
  recover_table_ = new QPushButton("Recover table", comp_box);
  recover_table_->setToolTip("Bring the tilt-table link up again after an error (command: recover table).");
  recover_sensors_->setEnabled(false);
  recover_table_->setEnabled(false);
  recover_row->addWidget(recover_sensors_);
  recover_row->addWidget(recover_table_);
  comp_col->addLayout(recover_row);
  layout->addWidget(comp_box);

  auto* link_box = new QGroupBox("Sensor link", this);
  auto* link_col = new QVBoxLayout(link_box);
  received_ = new QLabel("no sample set yet", link_box);
  received_->setToolTip("Sample sets decoded from the board, and those that went through the estimators.");
  rate_ = new QLabel("rate: measuring …", link_box);
  rate_->setToolTip("Sample sets processed per second, measured over the last second.");
  lost_ = new QLabel(link_box);
  lost_->setWordWrap(true);
  lost_->setToolTip("Every sample set the board sent that never reached the estimators, by where it was lost.");
  link_errors_ = new QLabel(link_box);
  link_errors_->setWordWrap(true);
  link_errors_->setToolTip("Damaged frames and device losses on the link.");
  all_counters_ = new QLabel(link_box);
  all_counters_->setWordWrap(true);
  all_counters_->setStyleSheet("color: #555555;");
  all_counters_->setToolTip("Every link counter under its documented name (rig/docs/live-pipeline.md).");
  for (QLabel* l : {received_, rate_, lost_, link_errors_, all_counters_}) link_col->addWidget(l);
  layout->addWidget(link_box);

  layout->addWidget(feedback_.label());
  layout->addStretch(1);

  connect(recover_sensors_, &QPushButton::clicked, this, [this] { feedback_.send("recover sensors"); });
  connect(recover_table_, &QPushButton::clicked, this, [this] { feedback_.send("recover table"); });
}

void ConnectionPanel::show_frame(const Frame& frame) {
  feedback_.poll();
  const rig::SessionSnapshot& snap = frame.snapshot;

  bool sensors_in_error = false;
  bool table_in_error = false;
  for (std::size_t i = 0; i < snap.components.size(); ++i) {
    const rig::ComponentView& c = snap.components[i];
    if (i >= component_names_.size()) {
      auto* name = new QLabel(this);
      auto* state = new QLabel(this);
      state->setWordWrap(true);
      components_grid_->addWidget(name, static_cast<int>(i), 0, Qt::AlignTop);
      components_grid_->addWidget(state, static_cast<int>(i), 1);
      name->show();  // added to a panel already on screen
      state->show();
      component_names_.push_back(name);
      component_states_.push_back(state);
    }
    const bool error = c.state == rig::ComponentState::kError;
    component_names_[i]->setText(QString::fromStdString(c.name));
    component_states_[i]->setText(QString::fromStdString(
        error && !c.error.empty() ? fmt::format("{}: {}", connection_state_words(c.state), c.error)
                                  : connection_state_words(c.state)));
    component_states_[i]->setStyleSheet(error ? QString("color: %1; font-weight: bold;").arg(kProblemColour)
                                              : QString());
    if (error && c.name == "sensor board") sensors_in_error = true;
    if (error && c.name == "tilt table") table_in_error = true;
  }
  recover_sensors_->setEnabled(sensors_in_error);
  recover_table_->setEnabled(table_in_error);

  const rig::LinkStats& l = snap.link;
  received_->setText(QString::fromStdString(
      fmt::format("{} sample sets received, {} processed", l.frames, l.sets_processed)));
  if (rate_window_t_s_ < 0.0 || snap.t_s < rate_window_t_s_ || l.sets_processed < rate_window_sets_) {
    rate_window_t_s_ = snap.t_s;
    rate_window_sets_ = l.sets_processed;
  } else if (snap.t_s - rate_window_t_s_ >= kConnectionRateWindow_s) {
    const double rate = static_cast<double>(l.sets_processed - rate_window_sets_) / (snap.t_s - rate_window_t_s_);
    rate_->setText(with_unit(rate, 1, "Hz measured"));
    rate_window_t_s_ = snap.t_s;
    rate_window_sets_ = l.sets_processed;
  }
  const std::uint64_t lost = l.sets_lost();
  lost_->setText(QString::fromStdString(
      lost == 0 ? std::string("no sample set lost")
                : fmt::format("{} sample sets lost: {} missed on the link, {} incomplete (CAN), {} the processing had "
                              "no room for, {} with a wrong channel count, {} discarded after a failure",
                              lost, l.sets_missed, l.incomplete_sets, l.queue_overflows, l.sets_rejected,
                              l.sets_discarded)));
  lost_->setStyleSheet(lost == 0 ? QString() : QString("color: %1;").arg(kWarningColour));
  const std::uint64_t damaged = l.crc_errors + l.malformed + l.oversize;
  link_errors_->setText(QString::fromStdString(
      fmt::format("{} damaged frames ({} CRC errors, {} malformed, {} oversize); {} disconnects, {} reopened",
                  damaged, l.crc_errors, l.malformed, l.oversize, l.disconnects, l.reopens)));
  link_errors_->setStyleSheet(damaged + l.disconnects == 0 ? QString() : QString("color: %1;").arg(kWarningColour));
  all_counters_->setText(QString::fromStdString(rig::link_counters_text(l)));
}

QString ConnectionPanel::components_text() const {
  QString out;
  for (std::size_t i = 0; i < component_names_.size(); ++i) {
    out += component_names_[i]->text() + ": " + component_states_[i]->text() + "\n";
  }
  return out;
}

QString ConnectionPanel::link_text() const {
  return received_->text() + "\n" + rate_->text() + "\n" + lost_->text() + "\n" + link_errors_->text();
}

}  // namespace redlab::gui
