#include "window/panels/fdi_panel.hpp"

#include <QGroupBox>
#include <QHBoxLayout>
#include <QVBoxLayout>

#include <algorithm>
#include <array>
#include <cmath>
#include <string>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::gui {
namespace {

const char* fdi_state_colour(estimators::FdiState s) {
  switch (s) {
    case estimators::FdiState::kMonitoring: return "#1b7f3b";
    case estimators::FdiState::kAlarm: return kWarningColour;
    case estimators::FdiState::kConfirmed: return kWarningColour;
    case estimators::FdiState::kIsolated: return kProblemColour;
    case estimators::FdiState::kBlind: return kProblemColour;
  }
  return "#000000";
}

const char* fdi_state_meaning(estimators::FdiState s) {
  switch (s) {
    case estimators::FdiState::kMonitoring: return "no alarm: the readings agree with each other";
    case estimators::FdiState::kAlarm: return "the readings disagree: looking for the faulty sensor";
    case estimators::FdiState::kConfirmed: return "a fault is confirmed but no sensor can be named yet";
    case estimators::FdiState::kIsolated: return "a faulty sensor was found and taken out of the estimates";
    case estimators::FdiState::kBlind: return "too few working axes left to check them against each other";
  }
  return "";
}

const char* fdi_panel_superscript(char c) {
  static constexpr std::array<const char*, 10> kDigits{"⁰", "¹", "²", "³", "⁴", "⁵", "⁶", "⁷", "⁸", "⁹"};
  return c == '-' ? "⁻" : kDigits[static_cast<std::size_t>(c - '0')];
}

/// "10⁻³: 1 in 1 000 samples" for a decade; the plain number otherwise.
std::string fdi_panel_probability_text(double p) {
  const int exponent = static_cast<int>(std::lround(std::log10(p)));
  if (exponent > 0 || std::abs(std::pow(10.0, exponent) - p) > 1e-9 * p) return command_number(p);
  std::string power = "10";
  for (const char c : std::to_string(exponent)) power += fdi_panel_superscript(c);
  const std::string digits = std::to_string(std::llround(1.0 / p));
  std::string every;  // digits in groups of three: "1 000 000"
  for (std::size_t i = 0; i < digits.size(); ++i) {
    if (i > 0 && (digits.size() - i) % 3 == 0) every += ' ';
    every += digits[i];
  }
  return fmt::format("{}: 1 in {} samples", power, every);
}

}  // namespace

void FdiPanel::update_preview() {
  const double p = p_fa_box_->currentData().toDouble();
  preview_->setText(QString::fromStdString(
      dof_ > 0 ? fmt::format("Apply: threshold {:.2f} for p_fa {} on the working channels now",
                             estimators::stats::chi2_threshold(p, static_cast<double>(dof_)), command_number(p))
               : fmt::format("Apply: p_fa {} (no parity check on the working channels now)", command_number(p))));
}

FdiPanel::FdiPanel(CommandPort& port, const estimators::Block& block, double p_fa, QWidget* parent)
    : QWidget(parent),
      feedback_(port, this),
      block_(block),
      p_fa_value_(p_fa),
      dof_(std::max(block.channel_count() - 3, 0)) {
  auto* layout = new QVBoxLayout(this);

  auto* state_box = new QGroupBox("Detector", this);
  auto* state_col = new QVBoxLayout(state_box);
  state_ = new QLabel("no sample set yet", state_box);
  QFont bold = state_->font();
  bold.setBold(true);
  state_->setFont(bold);
  statistic_ = new QLabel(state_box);
  statistic_->setToolTip(
      "The parity statistic ‖p‖² (dimensionless: in units of the channels' noise) against the χ² threshold. "
      "Above the threshold on a sample is an instantaneous alarm.");
  candidate_ = new QLabel(state_box);
  candidate_->setWordWrap(true);
  excluded_ = new QLabel(state_box);
  excluded_->setWordWrap(true);
  excluded_->setToolTip("Sensors the detector took out of the estimates.");
  for (QLabel* l : {state_, statistic_, candidate_, excluded_}) state_col->addWidget(l);
  layout->addWidget(state_box);

  auto* threshold_box = new QGroupBox("Threshold", this);
  auto* threshold_col = new QVBoxLayout(threshold_box);
  p_fa_ = new QLabel(QString::fromStdString(
                         fmt::format("in force: p_fa {} per sample (set at start)", command_number(p_fa_value_))),
                     threshold_box);
  p_fa_->setWordWrap(true);
  p_fa_->setToolTip("The false-alarm probability p_fa: the chance that a fault-free sample exceeds the threshold.");
  threshold_col->addWidget(p_fa_);
  auto* p_fa_row = new QHBoxLayout();
  p_fa_box_ = new QComboBox(threshold_box);
  bool start_offered = false;
  for (const double p : kOfferedPfa) {
    if (!start_offered && p_fa_value_ >= p) {  // the starting value in its place, if it is not a decade
      if (p_fa_value_ != p) p_fa_box_->addItem(QString::fromStdString(command_number(p_fa_value_)), p_fa_value_);
      start_offered = true;
    }
    p_fa_box_->addItem(QString::fromStdString(fdi_panel_probability_text(p)), p);
  }
  if (!start_offered) p_fa_box_->addItem(QString::fromStdString(command_number(p_fa_value_)), p_fa_value_);
  p_fa_box_->setCurrentIndex(p_fa_box_->findData(p_fa_value_));
  p_fa_box_->setToolTip("A smaller p_fa raises the threshold: fewer false alarms, but a fault must be larger, or "
                        "last longer, to be detected.");
  apply_p_fa_ = new QPushButton("Apply", threshold_box);
  apply_p_fa_->setToolTip("Make the chosen p_fa the detector's from the next sample set; an open alarm is dropped and "
                          "detection restarts (command: p-fa P).");
  p_fa_row->addWidget(p_fa_box_, 1);
  p_fa_row->addWidget(apply_p_fa_);
  threshold_col->addLayout(p_fa_row);
  preview_ = new QLabel(threshold_box);
  preview_->setWordWrap(true);
  threshold_col->addWidget(preview_);
  layout->addWidget(threshold_box);
  update_preview();

  auto* alarm_box = new QGroupBox("Alarms and events", this);
  auto* alarm_col = new QVBoxLayout(alarm_box);
  counts_ = new QLabel(alarm_box);
  counts_->setText("no counts yet");
  counts_->setToolTip("Counted since the session started.");
  events_ = new QListWidget(alarm_box);
  events_->setToolTip("The detector's events, newest first: a fault confirmed, a sensor isolated, the detector blind.");
  events_->setMinimumHeight(80);
  clear_list_ = new QPushButton("Clear list", alarm_box);
  clear_list_->setToolTip("Empty the list above (the detector and its counts are not changed).");
  alarm_col->addWidget(counts_);
  alarm_col->addWidget(events_);
  alarm_col->addWidget(clear_list_, 0, Qt::AlignLeft);
  layout->addWidget(alarm_box);

  auto* readmit_box = new QGroupBox("Re-admit", this);
  auto* readmit_row = new QHBoxLayout(readmit_box);
  sensor_ = new QComboBox(readmit_box);
  for (int s = 0; s < block_.sensor_count(); ++s) {
    sensor_->addItem(QString::fromStdString(block_.sensor(s).name), s + 1);
  }
  sensor_->setToolTip("The sensor to put back into the estimates.");
  readmit_ = new QPushButton("Re-admit sensor", readmit_box);
  readmit_->setToolTip("Put the chosen excluded sensor back into the estimates; the detector re-arms (command: "
                       "readmit N).");
  readmit_all_ = new QPushButton("Re-admit all and re-arm", readmit_box);
  readmit_all_->setToolTip("Put every excluded sensor back into the estimates and re-arm the detector (command: "
                           "readmit all).");
  readmit_row->addWidget(sensor_);
  readmit_row->addWidget(readmit_);
  readmit_row->addWidget(readmit_all_);
  layout->addWidget(readmit_box);

  layout->addWidget(feedback_.label());
  layout->addStretch(1);

  connect(readmit_, &QPushButton::clicked, this,
          [this] { feedback_.send(fmt::format("readmit {}", sensor_->currentData().toInt())); });
  connect(readmit_all_, &QPushButton::clicked, this, [this] { feedback_.send("readmit all"); });
  connect(apply_p_fa_, &QPushButton::clicked, this, [this] {
    feedback_.send(fmt::format("p-fa {}", command_number(p_fa_box_->currentData().toDouble())));
  });
  connect(p_fa_box_, qOverload<int>(&QComboBox::currentIndexChanged), this, [this] { update_preview(); });
  connect(clear_list_, &QPushButton::clicked, events_, &QListWidget::clear);
}

void FdiPanel::show_frame(const Frame& frame) {
  feedback_.poll();
  const rig::SessionSnapshot& snap = frame.snapshot;
  for (const rig::SessionEvent& e : frame.new_events) {
    if (e.kind != rig::SessionEvent::Kind::kFdi) continue;
    events_->insertItem(0, QString::fromStdString(fmt::format("t = {:.2f} s: {}", e.t_s, e.text)));
    if (e.fdi && e.fdi->kind == rig::FdiEvent::Kind::kIsolated) {
      events_->item(0)->setForeground(QColor(kProblemColour));
    }
  }
  while (events_->count() > kMaxListedEvents) delete events_->takeItem(events_->count() - 1);

  if (snap.have_sample) {
    const estimators::FdiResult& f = snap.sample.bank.fdi;
    state_->setText(QString::fromStdString(std::string(estimators::to_string(f.state))));
    state_->setStyleSheet(QString("color: %1;").arg(fdi_state_colour(f.state)));
    state_->setToolTip(fdi_state_meaning(f.state));
    int working_channels = 0;  // the parity space's dimension d: working channels beyond the three an estimate needs
    for (int ch = 0; ch < block_.channel_count(); ++ch) working_channels += snap.sample.mask.test(ch) ? 1 : 0;
    const int dof = working_channels > 3 ? working_channels - 3 : 0;
    if (f.p_fa > 0.0) p_fa_value_ = f.p_fa;
    dof_ = std::isfinite(f.threshold) ? dof : 0;
    p_fa_->setText(QString::fromStdString(
        std::isfinite(f.threshold)
            ? fmt::format("in force: p_fa {} per sample, threshold {:.2f} (χ², {} degrees of freedom)",
                          command_number(p_fa_value_), f.threshold, dof)
            : fmt::format("in force: p_fa {} per sample; no parity check (too few working axes)",
                          command_number(p_fa_value_))));
    update_preview();
    statistic_->setText(QString::fromStdString(
        std::isfinite(f.threshold)
            ? fmt::format("‖p‖² {:.2f} vs threshold {:.2f} (χ², {} degrees of freedom){}", f.statistic, f.threshold, dof,
                          f.instant_alarm ? ": above" : "")
            : std::string("no parity check: too few working axes")));
    candidate_->setText(f.candidate_sensor >= 0 && f.candidate_sensor < block_.sensor_count()
                            ? QString::fromStdString(fmt::format("suspect: {} (evidence G₁ {:.1f}, next G₂ {:.1f})",
                                                                 block_.sensor(f.candidate_sensor).name, f.glr_best,
                                                                 f.glr_second))
                            : QString());
    candidate_->setVisible(!candidate_->text().isEmpty());
    candidate_->setStyleSheet(QString("color: %1;").arg(kWarningColour));
    std::vector<std::string> out;
    for (int s = 0; s < block_.sensor_count(); ++s) {
      bool working = true;
      for (const int ch : block_.sensor(s).channels) working = working && snap.sample.mask.test(ch);
      if (!working) out.push_back(block_.sensor(s).name);
    }
    excluded_->setText(QString::fromStdString(
        out.empty() ? std::string("every sensor in the estimates")
                    : fmt::format("excluded from the estimates: {}", fmt::join(out, ", "))));
    excluded_->setStyleSheet(out.empty() ? QString() : QString("color: %1;").arg(kProblemColour));
  }
  if (snap.have_stats) {
    counts_->setText(QString::fromStdString(fmt::format(
        "alarms raised: {}, cleared by themselves: {}\nsensors isolated: {}, samples above the threshold: {}", snap.stats.alarms,
        snap.stats.alarms_cleared, snap.stats.isolations, snap.stats.instant_alarms)));
  }
}

}  // namespace redlab::gui
