#include "window/panels/panel_support.hpp"

#include <fmt/format.h>

#include "redlab/estimators/types.hpp"

namespace redlab::gui {

CommandFeedback::CommandFeedback(CommandPort& port, QWidget* parent) : port_(port), label_(new QLabel(parent)) {
  label_->setObjectName("command_feedback");
  label_->setWordWrap(true);
  label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  label_->setToolTip("How this panel's last command ended. A refusal stays here until the panel's next command.");
  label_->hide();
}

bool CommandFeedback::send(const std::string& text) {
  last_sent_ = text;
  pending_ = 0;
  const SentCommand sent = port_.send(text);
  if (sent.id == 0) {
    show(QString::fromStdString("Refused: " + sent.refusal), true);
    return false;
  }
  pending_ = sent.id;
  show(QString::fromStdString(text + ": sent"), false);
  return true;
}

void CommandFeedback::poll() {
  if (pending_ == 0) return;
  const std::optional<rig::CommandOutcome> o = port_.outcome(pending_);
  if (!o) {
    pending_ = 0;
    return;
  }
  switch (o->status) {
    case rig::CommandStatus::kPending:
      return;
    case rig::CommandStatus::kOk:
      show(QString::fromStdString(o->command + ": " + o->text), false);
      break;
    case rig::CommandStatus::kRefused:
      show(QString::fromStdString("Refused: " + o->command + ": " + o->text), true);
      break;
    case rig::CommandStatus::kFailed:
      show(QString::fromStdString("Failed: " + o->command + ": " + o->text), true);
      break;
  }
  pending_ = 0;
}

void CommandFeedback::show_error(const QString& text) {
  pending_ = 0;
  show(text, true);
}

void CommandFeedback::clear() {
  pending_ = 0;
  problem_ = false;
  label_->clear();
  label_->hide();
}

void CommandFeedback::show(const QString& text, bool problem) {
  problem_ = problem;
  label_->setText(text);
  label_->setStyleSheet(problem ? QString("color: %1; font-weight: bold;").arg(kProblemColour)
                                : QString("color: #555555;"));
  label_->setVisible(!text.isEmpty());
}

std::string command_number(double value) { return fmt::format("{}", value); }

QString with_unit(double value, int decimals, const char* unit) {
  return QString::fromStdString(fmt::format("{:.{}f} {}", value, decimals, unit));
}

QString degrees_text(double angle_rad) {
  return QString::fromStdString(fmt::format("{:.1f}°", angle_rad * kRadToDeg));
}

}  // namespace redlab::gui
