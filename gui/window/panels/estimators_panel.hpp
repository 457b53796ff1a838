#pragma once
// The estimators panel: which of the bank's six estimators (estimator_bank.hpp) and whether the
// table's truth the 3D view and the charts show, whose covariance the 3D view draws as an
// ellipsoid, and the current estimates as numbers (specific force in block axes, m/s²). It edits
// the window's ViewSelection and sends no command. GUI thread only.

#include <array>

#include <QCheckBox>
#include <QComboBox>
#include <QLabel>
#include <QWidget>

#include "redlab/estimators/estimator_bank.hpp"
#include "window/frame_view.hpp"

namespace redlab::gui {

/// The bank's names of the estimators, in BankEstimator order (BankEstimate::name).
inline constexpr std::array<const char*, estimators::kBankEstimatorCount> kBankEstimatorNames{
    "no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};

class EstimatorsPanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  /// `selection` is the window's; it must outlive the panel. The controls start from it.
  explicit EstimatorsPanel(ViewSelection& selection, QWidget* parent = nullptr);

  void show_frame(const Frame& frame) override;

  [[nodiscard]] QCheckBox* shown_box(estimators::BankEstimator e) const { return shown_.at(estimators::slot(e)); }
  [[nodiscard]] QCheckBox* truth_box() const noexcept { return truth_; }
  [[nodiscard]] QComboBox* ellipsoid_box() const noexcept { return ellipsoid_; }
  /// The numbers shown for an estimator, f_x f_y f_z |f| in m/s² (" +0.012  -0.004  +9.806   9.806"), or
  /// why there is none ("none (not observable)").
  [[nodiscard]] QString estimate_text(estimators::BankEstimator e) const { return values_.at(estimators::slot(e))->text(); }
  [[nodiscard]] QString truth_text() const { return truth_values_->text(); }

 signals:
  /// The user changed the selection (the window redraws its views).
  void selection_changed();

 private:
  ViewSelection& selection_;
  std::array<QCheckBox*, estimators::kBankEstimatorCount> shown_{};
  std::array<QLabel*, estimators::kBankEstimatorCount> values_{};
  QCheckBox* truth_;
  QLabel* truth_values_;
  QComboBox* ellipsoid_;
};

}  // namespace redlab::gui
