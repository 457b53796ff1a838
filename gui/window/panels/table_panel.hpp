#pragma once
// The table panel: go to angles (roll, pitch in °, speed in °/s), the presets a class uses
// (level, ±45° of roll or pitch, upside down) — only those inside the table's limits are offered
// — home, stop, reset and an emergency stop, and the table's state as the Session last polled it
// (homed, moving, target and actual angles, e-stop latched, fault). Every control sends the
// Session command of its text form (session_command.hpp): "move R P S", "home", "stop", "reset",
// "estop". A refusal shows under the controls (CommandFeedback). GUI thread only.

#include <array>
#include <optional>

#include <QGroupBox>
#include <QLabel>
#include <QPushButton>
#include <QDoubleSpinBox>
#include <QWidget>

#include "redlab/rig/table_link.hpp"
#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/panels/panel_support.hpp"

namespace redlab::gui {

/// One preset attitude of the table (degrees).
struct TablePreset {
  const char* name;     ///< button text, "Roll +45°"
  double roll_deg;
  double pitch_deg;
  const char* tooltip;  ///< what the block then shows
};
/// Level, roll ±45°, pitch ±45°, upside down (pitch 180°: the roll axis cannot reach 180°).
inline constexpr std::array<TablePreset, 6> kTablePresets{{
    {"Level", 0.0, 0.0, "Top up: the block feels +1 g along its z axis."},
    {"Roll +45°", 45.0, 0.0, "Tilted 45° about the outer (roll) axis."},
    {"Roll −45°", -45.0, 0.0, "Tilted −45° about the outer (roll) axis."},
    {"Pitch +45°", 0.0, 45.0, "Tilted 45° about the inner (pitch) axis."},
    {"Pitch −45°", 0.0, -45.0, "Tilted −45° about the inner (pitch) axis."},
    {"Upside down", 0.0, 180.0, "Pitch 180°: the block feels −1 g along its z axis."},
}};

class TablePanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  /// Default speed of a move (°/s), as the table link's default.
  static constexpr double kDefaultSpeed_deg_s = 10.0;

  explicit TablePanel(CommandPort& port, QWidget* parent = nullptr);

  void show_frame(const Frame& frame) override;

  /// The controls (for the window's shortcuts and for tests).
  [[nodiscard]] QDoubleSpinBox* roll_box() const noexcept { return roll_; }
  [[nodiscard]] QDoubleSpinBox* pitch_box() const noexcept { return pitch_; }
  [[nodiscard]] QDoubleSpinBox* speed_box() const noexcept { return speed_; }
  [[nodiscard]] QPushButton* go_button() const noexcept { return go_; }
  [[nodiscard]] QPushButton* preset_button(std::size_t i) const { return presets_.at(i); }
  [[nodiscard]] QPushButton* home_button() const noexcept { return home_; }
  [[nodiscard]] QPushButton* stop_button() const noexcept { return stop_; }
  [[nodiscard]] QPushButton* reset_button() const noexcept { return reset_; }
  [[nodiscard]] QPushButton* estop_button() const noexcept { return estop_; }
  [[nodiscard]] const CommandFeedback& feedback() const noexcept { return feedback_; }
  /// The state lines: "target roll 10.0°, pitch −5.0°", "actual …", flags.
  [[nodiscard]] QString state_text() const;

 signals:
  /// A command was sent (its text), accepted for queuing or not.
  void command_sent(const QString& text);

 private:
  void send(const std::string& text);
  void go();
  void apply_limits(const rig::TableLimits& limits);

  CommandFeedback feedback_;
  QDoubleSpinBox* roll_;
  QDoubleSpinBox* pitch_;
  QDoubleSpinBox* speed_;
  QPushButton* go_;
  std::array<QPushButton*, kTablePresets.size()> presets_{};
  QPushButton* home_;
  QPushButton* stop_;
  QPushButton* reset_;
  QPushButton* estop_;
  QLabel* link_;
  QLabel* flags_;
  QLabel* target_;
  QLabel* actual_;
  QLabel* alarm_;
  QLabel* message_;
  std::optional<rig::TableLimits> limits_;
};

}  // namespace redlab::gui
