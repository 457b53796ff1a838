#pragma once
// The fault-injection panel: a fault of one kind (stuck, dead-zero, dead-rail, bias-step,
// bias-ramp, noise, scale, dropout; session_command.hpp) on one sensor ("fault N KIND [VALUE]"),
// clearing one sensor's faults or every sensor's ("clear N", "clear"), and the noise of every
// channel ("noise F"). On the simulated rig the fault is made in the simulated sensors; on a real
// rig the same commands alter the board's readings in software before the estimators see them.
// The panel says which, in plain view. GUI thread only.

#include <array>

#include <QComboBox>
#include <QDoubleSpinBox>
#include <QLabel>
#include <QPushButton>
#include <QWidget>

#include "redlab/estimators/block.hpp"
#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/panels/panel_support.hpp"

namespace redlab::gui {

/// One kind of fault, as the command takes it.
struct FaultKindChoice {
  const char* word;     ///< the KIND of the command
  const char* unit;     ///< the VALUE's unit (spin box suffix); nullptr: the kind takes no value
  double initial;       ///< the value offered first
  double min;
  double max;
  int decimals;
  const char* tooltip;  ///< what the fault does
};
inline constexpr std::array<FaultKindChoice, 8> kFaultKinds{{
    {"stuck", nullptr, 0.0, 0.0, 0.0, 0, "The sensor's output freezes at its last reading."},
    {"dead-zero", nullptr, 0.0, 0.0, 0.0, 0, "The sensor's output falls to zero volts."},
    {"dead-rail", nullptr, 0.0, 0.0, 0.0, 0, "The sensor's output jumps to the supply rail."},
    {"bias-step", " m/s²", 1.5, -50.0, 50.0, 2, "A constant offset appears on the sensor's axes (m/s²)."},
    {"bias-ramp", " m/s² per s", 0.2, -10.0, 10.0, 3, "An offset that grows at this rate (m/s² per second)."},
    {"noise", " ×", 5.0, 0.0, 1000.0, 1, "The sensor's noise is multiplied by this factor."},
    {"scale", " ×", 1.1, 0.0, 10.0, 3, "The sensor's sensitivity is multiplied by this factor."},
    {"dropout", " (probability)", 0.1, 0.0, 1.0, 3, "Each reading is lost with this probability."},
}};

class FaultInjectionPanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  /// `block`: the session's block (sensor names); `simulated`: Session::simulated().
  FaultInjectionPanel(CommandPort& port, const estimators::Block& block, bool simulated, QWidget* parent = nullptr);

  void show_frame(const Frame& frame) override;

  [[nodiscard]] QComboBox* sensor_box() const noexcept { return sensor_; }
  [[nodiscard]] QComboBox* kind_box() const noexcept { return kind_; }
  [[nodiscard]] QDoubleSpinBox* value_box() const noexcept { return value_; }
  [[nodiscard]] QPushButton* inject_button() const noexcept { return inject_; }
  [[nodiscard]] QPushButton* clear_button() const noexcept { return clear_; }
  [[nodiscard]] QPushButton* clear_all_button() const noexcept { return clear_all_; }
  [[nodiscard]] QDoubleSpinBox* noise_box() const noexcept { return noise_; }
  [[nodiscard]] QPushButton* noise_button() const noexcept { return set_noise_; }
  [[nodiscard]] const CommandFeedback& feedback() const noexcept { return feedback_; }
  /// "Simulated rig: …" or "Software fault on a real rig's readings: …".
  [[nodiscard]] QString mode_text() const { return mode_->text(); }

 private:
  void kind_changed(int index);
  void inject();

  CommandFeedback feedback_;
  QLabel* mode_;
  QComboBox* sensor_;
  QComboBox* kind_;
  QDoubleSpinBox* value_;
  QPushButton* inject_;
  QPushButton* clear_;
  QPushButton* clear_all_;
  QDoubleSpinBox* noise_;
  QPushButton* set_noise_;
};

}  // namespace redlab::gui
