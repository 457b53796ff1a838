#pragma once
// What every panel of the window shares: the line under its controls that says how its last
// command ended (a refusal or failure in red, with the Session's reason in its own words; an
// accepted command in grey), and the number formats of the command texts and of the labels.
// GUI thread only.

#include <cstdint>
#include <string>

#include <QLabel>
#include <QString>

#include "window/command_port.hpp"

namespace redlab::gui {

/// A panel's route to the Session, with the outcome of its last command on a label the panel
/// places under its controls. A refusal (at once from CommandPort::send, or later as the
/// outcome kRefused/kFailed) stays on the label until the panel's next command.
class CommandFeedback {
 public:
  /// Creates the label (object name "command_feedback", word-wrapped, hidden while empty) as a
  /// child of `parent`; the panel puts it in its layout.
  CommandFeedback(CommandPort& port, QWidget* parent);

  [[nodiscard]] QLabel* label() const noexcept { return label_; }
  /// Sends `text` (clearing the previous message); a refusal shows at once. True when queued.
  bool send(const std::string& text);
  /// Looks at the outcome of the command in flight (call it every frame): a refusal or failure
  /// shows its reason in red, an accepted command what it did, in grey.
  void poll();
  /// Shows a problem that is not a command's outcome (a recording that cannot start), in red,
  /// until the next send() or show_error().
  void show_error(const QString& text);
  /// Removes the message.
  void clear();
  /// The text sent last ("" before any).
  [[nodiscard]] const std::string& last_sent() const noexcept { return last_sent_; }
  /// True while the label shows a refusal, failure or error.
  [[nodiscard]] bool showing_problem() const noexcept { return problem_; }

 private:
  void show(const QString& text, bool problem);

  CommandPort& port_;
  QLabel* label_;
  std::uint64_t pending_{0};
  std::string last_sent_;
  bool problem_{false};
};

/// A number as a command text takes it: the shortest text that reads back as `value` ("10",
/// "-2.5", "0.001").
std::string command_number(double value);
/// A number with `decimals` decimals and its unit, for a label: "9.807 m/s²", "12.5 °".
QString with_unit(double value, int decimals, const char* unit);
/// Angle (rad) in degrees with one decimal: "12.5°".
QString degrees_text(double angle_rad);

/// Colour of a problem's text (a refusal, a component in error, a latched e-stop).
inline constexpr const char* kProblemColour = "#b00020";
/// Colour of a warning's text (an alarm, a software fault on a real rig).
inline constexpr const char* kWarningColour = "#a05a00";

}  // namespace redlab::gui
