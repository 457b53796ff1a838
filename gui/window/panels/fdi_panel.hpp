#pragma once
// The fault-detection panel: the parity detector's state (monitoring, alarm, confirmed,
// isolated, blind), its statistic ‖p‖² against the χ² threshold that the false-alarm probability
// p_fa sets, the sensors it excluded, the alarms counted and the detector's events as a list
// (new_events of kind kFdi), and re-admitting one sensor ("readmit N") or every one ("readmit
// all", which also re-arms the detector).
//
// The false-alarm probability: the one in force and its threshold, from the newest snapshot
// (bank.fdi.p_fa and bank.fdi.threshold), and a choice of decades 10⁻² … 10⁻⁷ (plus the starting
// value if it is none of them) with Apply, which sends "p-fa P"
// (FaultDetector::set_false_alarm_probability: the thresholds are recomputed, an open alarm is
// dropped and detection restarts, the mask is kept). Before Apply the panel shows the threshold
// the chosen P would give on the working channels now. GUI thread only.

#include <array>
#include <string>
#include <vector>

#include <QComboBox>
#include <QLabel>
#include <QListWidget>
#include <QPushButton>
#include <QWidget>

#include "redlab/estimators/block.hpp"
#include "window/command_port.hpp"
#include "window/frame_view.hpp"
#include "window/panels/panel_support.hpp"

namespace redlab::gui {

class FdiPanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  /// Most detector events the list keeps (older ones scroll away).
  static constexpr int kMaxListedEvents = 200;

  /// The false-alarm probabilities offered: the decades 10⁻² … 10⁻⁷.
  static constexpr std::array<double, 6> kOfferedPfa{1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7};

  /// `block`: the session's block (copied: sensor names and channels). `p_fa`: the detector's
  /// per-sample false-alarm probability at the start (SessionConfig::pipeline.bank.fdi.p_fa),
  /// shown until the first snapshot, which then says the one in force.
  FdiPanel(CommandPort& port, const estimators::Block& block, double p_fa, QWidget* parent = nullptr);

  void show_frame(const Frame& frame) override;

  [[nodiscard]] QComboBox* sensor_box() const noexcept { return sensor_; }
  [[nodiscard]] QPushButton* readmit_button() const noexcept { return readmit_; }
  [[nodiscard]] QPushButton* readmit_all_button() const noexcept { return readmit_all_; }
  [[nodiscard]] QPushButton* clear_list_button() const noexcept { return clear_list_; }
  /// The false-alarm probability to apply (item data: P as a double), and Apply ("p-fa P").
  [[nodiscard]] QComboBox* p_fa_box() const noexcept { return p_fa_box_; }
  [[nodiscard]] QPushButton* apply_p_fa_button() const noexcept { return apply_p_fa_; }
  [[nodiscard]] QListWidget* event_list() const noexcept { return events_; }
  [[nodiscard]] const CommandFeedback& feedback() const noexcept { return feedback_; }
  /// "monitoring", "alarm", … as shown.
  [[nodiscard]] QString state_text() const { return state_->text(); }
  /// "‖p‖² 1.23 vs threshold 16.27 (χ², 3 degrees of freedom)": d = working channels − 3.
  [[nodiscard]] QString statistic_text() const { return statistic_->text(); }
  /// "in force: p_fa 0.001 per sample, threshold 20.52 (χ², 5 degrees of freedom)"; before the
  /// first snapshot "in force: p_fa 0.001 per sample (set at start)".
  [[nodiscard]] QString threshold_text() const { return p_fa_->text(); }
  /// "Apply: threshold 25.74 for p_fa 0.0001 on the working channels now".
  [[nodiscard]] QString preview_text() const { return preview_->text(); }
  /// "S3 excluded" or "every sensor in the estimates".
  [[nodiscard]] QString excluded_text() const { return excluded_->text(); }

 private:
  CommandFeedback feedback_;
  estimators::Block block_;
  /// Shows the threshold the chosen P would give at `dof_` degrees of freedom.
  void update_preview();

  double p_fa_value_;
  int dof_;  ///< parity dimension d of the newest snapshot (working channels − 3; 0: blind)
  QLabel* state_;
  QLabel* statistic_;
  QLabel* candidate_;
  QLabel* excluded_;
  QLabel* p_fa_;
  QComboBox* p_fa_box_;
  QPushButton* apply_p_fa_;
  QLabel* preview_;
  QLabel* counts_;
  QListWidget* events_;
  QPushButton* clear_list_;
  QComboBox* sensor_;
  QPushButton* readmit_;
  QPushButton* readmit_all_;
};

}  // namespace redlab::gui
