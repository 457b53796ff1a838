#include "window/window_style.hpp"

namespace redlab::gui {

Rgb health_colour(AxisHealth health) noexcept {
  switch (health) {
    case AxisHealth::kWorking: return {0.20, 0.72, 0.30};
    case AxisHealth::kSuspect: return {1.00, 0.72, 0.00};
    case AxisHealth::kIsolated: return {0.85, 0.10, 0.10};
  }
  return {0.5, 0.5, 0.5};
}

const char* to_string(AxisHealth health) noexcept {
  switch (health) {
    case AxisHealth::kWorking: return "working";
    case AxisHealth::kSuspect: return "suspect";
    case AxisHealth::kIsolated: return "isolated";
  }
  return "?";
}

Rgb estimator_colour(estimators::BankEstimator e) noexcept {
  // Blue, orange, purple, cyan, magenta, olive: none of them near the health colours' green,
  // amber and red, so an estimate is never read as a sensor's health.
  switch (e) {
    case estimators::BankEstimator::kNoRedundancy: return {0.30, 0.45, 0.95};
    case estimators::BankEstimator::kLeastSquares: return {0.95, 0.50, 0.15};
    case estimators::BankEstimator::kMaxLikelihood: return {0.60, 0.35, 0.85};
    case estimators::BankEstimator::kBayesian: return {0.10, 0.80, 0.85};
    case estimators::BankEstimator::kKalman: return {0.90, 0.30, 0.70};
    case estimators::BankEstimator::kNeuralNet: return {0.60, 0.60, 0.20};
  }
  return {0.5, 0.5, 0.5};
}

Rgb truth_colour() noexcept { return {0.95, 0.95, 0.95}; }

WindowStyle normal_style() noexcept { return {}; }

WindowStyle projector_style() noexcept {
  WindowStyle s;
  s.projector = true;
  s.font_pt = 20;
  s.line_width = 4.0;
  s.arrow_scale = 1.8;
  return s;
}

}  // namespace redlab::gui
