#include "window/panels/estimators_panel.hpp"

#include <QGridLayout>
#include <QGroupBox>
#include <QPainter>
#include <QPixmap>
#include <QVBoxLayout>

#include <fmt/format.h>

#include "window/window_style.hpp"

namespace redlab::gui {
namespace {

/// What each estimator is, for its tooltip (the method's numbering).
constexpr std::array<const char*, estimators::kBankEstimatorCount> kEstimatorPanelTooltips{
    "(4) No redundancy: three sensors only, as an ordinary triad would.",
    "(5) Least squares over every working axis.",
    "(6) Maximum likelihood: least squares weighted by each channel's noise.",
    "(7) Bayesian: maximum likelihood with a prior on the specific force.",
    "(8)–(9) Kalman filter: follows the specific force over time.",
    "Neural net trained on simulated readings of this block.",
};

/// A square of the estimator's colour, with a grey edge so that the truth's white shows too.
QIcon estimator_swatch(const QColor& colour) {
  QPixmap p(14, 14);
  p.fill(QColor(110, 110, 110));
  QPainter painter(&p);
  painter.fillRect(1, 1, 12, 12, colour);
  return QIcon(p);
}

std::string vector_text(const Vec3& f) {
  return fmt::format("{:+7.3f} {:+7.3f} {:+7.3f}  {:6.3f}", f.x(), f.y(), f.z(), f.norm());
}

}  // namespace

EstimatorsPanel::EstimatorsPanel(ViewSelection& selection, QWidget* parent) : QWidget(parent), selection_(selection) {
  auto* layout = new QVBoxLayout(this);
  auto* box = new QGroupBox("Estimates of the specific force (block axes x, y, z)", this);
  auto* grid = new QGridLayout(box);
  grid->addWidget(new QLabel("Show", box), 0, 0);
  grid->addWidget(new QLabel("f_x, f_y, f_z and |f| (m/s²)", box), 0, 1);
  for (int i = 0; i < estimators::kBankEstimatorCount; ++i) {
    const auto e = static_cast<estimators::BankEstimator>(i);
    const std::size_t k = estimators::slot(e);
    auto* check = new QCheckBox(kBankEstimatorNames[k], box);
    check->setIcon(estimator_swatch(estimator_colour(e).qcolor()));
    check->setChecked(selection_.shown[k]);
    check->setToolTip(QString(kEstimatorPanelTooltips[k]) + " Tick to draw it in the 3D view and the charts.");
    shown_[k] = check;
    auto* values = new QLabel("–", box);
    values->setFont(QFont("Monospace"));
    values->setToolTip("This estimator's newest specific force in block axes, and its length (m/s²).");
    values_[k] = values;
    grid->addWidget(check, i + 1, 0);
    grid->addWidget(values, i + 1, 1);
    connect(check, &QCheckBox::toggled, this, [this, k](bool on) {
      selection_.shown[k] = on;
      emit selection_changed();
    });
  }
  truth_ = new QCheckBox("truth (table)", box);
  truth_->setIcon(estimator_swatch(truth_colour().qcolor()));
  truth_->setChecked(selection_.truth);
  truth_->setToolTip("The specific force the table's angles give, when the table is known and at rest. Tick to draw it.");
  truth_values_ = new QLabel("–", box);
  truth_values_->setFont(QFont("Monospace"));
  grid->addWidget(truth_, estimators::kBankEstimatorCount + 1, 0);
  grid->addWidget(truth_values_, estimators::kBankEstimatorCount + 1, 1);
  connect(truth_, &QCheckBox::toggled, this, [this](bool on) {
    selection_.truth = on;
    emit selection_changed();
  });
  layout->addWidget(box);

  auto* ell_box = new QGroupBox("Error ellipsoid in the 3D view", this);
  auto* ell_col = new QVBoxLayout(ell_box);
  ellipsoid_ = new QComboBox(ell_box);
  for (int i = 0; i < estimators::kBankEstimatorCount; ++i) {
    const auto e = static_cast<estimators::BankEstimator>(i);
    ellipsoid_->addItem(estimator_swatch(estimator_colour(e).qcolor()), kBankEstimatorNames[estimators::slot(e)], i);
  }
  ellipsoid_->setCurrentIndex(static_cast<int>(selection_.ellipsoid));
  ellipsoid_->setToolTip("Whose error covariance the 3D view draws around its estimate (scaled so it can be seen).");
  ell_col->addWidget(ellipsoid_);
  connect(ellipsoid_, QOverload<int>::of(&QComboBox::currentIndexChanged), this, [this](int i) {
    if (i < 0) return;
    selection_.ellipsoid = static_cast<estimators::BankEstimator>(i);
    emit selection_changed();
  });
  layout->addWidget(ell_box);
  layout->addStretch(1);
}

void EstimatorsPanel::show_frame(const Frame& frame) {
  const rig::SessionSnapshot& snap = frame.snapshot;
  for (std::size_t k = 0; k < values_.size(); ++k) {
    if (!snap.have_sample) {
      values_[k]->setText("no sample set yet");
      continue;
    }
    const estimators::BankEstimate& b = snap.sample.bank.estimators[k];
    values_[k]->setText(QString::fromStdString(
        b.status == estimators::Status::kOk && b.estimate.valid
            ? vector_text(b.estimate.f_inB)
            : fmt::format("none ({})", estimators::to_string(b.status))));
  }
  truth_values_->setText(QString::fromStdString(snap.truth.known ? vector_text(snap.truth.f_inB)
                                                                 : std::string("table not known")));
  // The window may change the selection itself (a shortcut): follow it without echoing.
  for (std::size_t k = 0; k < shown_.size(); ++k) {
    if (shown_[k]->isChecked() != frame.selection.shown[k]) {
      const QSignalBlocker block(shown_[k]);
      shown_[k]->setChecked(frame.selection.shown[k]);
    }
  }
  if (truth_->isChecked() != frame.selection.truth) {
    const QSignalBlocker block(truth_);
    truth_->setChecked(frame.selection.truth);
  }
  if (ellipsoid_->currentIndex() != static_cast<int>(frame.selection.ellipsoid)) {
    const QSignalBlocker block(ellipsoid_);
    ellipsoid_->setCurrentIndex(static_cast<int>(frame.selection.ellipsoid));
  }
}

}  // namespace redlab::gui
