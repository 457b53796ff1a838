#pragma once
// The connection panel: which bench the window is connected to (the simulated rig or a real
// one, its source and calibration), each component's state and error (simulated rig, sensor
// board, tilt table), the link statistics and every lost sample set by where it was lost
// (LinkStats, rig/docs/live-pipeline.md), and a "Recover" button for the sensor link or the
// table while it is in error ("recover sensors", "recover table"). GUI thread only.

#include <string>
#include <vector>

#include <QGridLayout>
#include <QLabel>
#include <QPushButton>
#include <QWidget>

#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/panels/panel_support.hpp"

namespace redlab::gui {

/// What the panel says about the bench; fixed for a session.
struct RigDescription {
  bool simulated{true};
  std::string source_text;       ///< SessionConfig::source_text
  std::string calibration_text;  ///< SessionConfig::calibration_text
  double rate_Hz{0.0};           ///< configured sample rate (Hz); 0 when not known
};
/// The description of a session's bench.
RigDescription describe_rig(const rig::Session& session);

class ConnectionPanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  ConnectionPanel(CommandPort& port, RigDescription rig, QWidget* parent = nullptr);

  void show_frame(const Frame& frame) override;

  [[nodiscard]] QPushButton* recover_sensors_button() const noexcept { return recover_sensors_; }
  [[nodiscard]] QPushButton* recover_table_button() const noexcept { return recover_table_; }
  [[nodiscard]] const CommandFeedback& feedback() const noexcept { return feedback_; }
  /// "Simulated rig" or "Real rig".
  [[nodiscard]] QString rig_kind_text() const { return kind_->text(); }
  /// The components' lines, one per component: "sensor board: error — no reply (…)".
  [[nodiscard]] QString components_text() const;
  /// The link lines: sets received, rate, lost.
  [[nodiscard]] QString link_text() const;

 private:
  CommandFeedback feedback_;
  QLabel* kind_;
  QGridLayout* components_grid_;
  std::vector<QLabel*> component_names_;
  std::vector<QLabel*> component_states_;
  QPushButton* recover_sensors_;
  QPushButton* recover_table_;
  QLabel* received_;
  QLabel* rate_;
  QLabel* lost_;
  QLabel* link_errors_;
  QLabel* all_counters_;
  RigDescription rig_;
  // The measured rate: sets processed at the start of the current one-second window.
  double rate_window_t_s_{-1.0};
  std::uint64_t rate_window_sets_{0};
};

}  // namespace redlab::gui
