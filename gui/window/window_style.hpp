#pragma once
// The window's look, in one place so the 3D view, the charts and the panels agree: the health
// colours of a sensing axis, one colour per estimator and the truth's, and the sizes of text
// and lines in the normal and the projector mode (large fonts and thick lines, readable from
// the back of a room). Presentation only.

#include <array>

#include <QColor>
#include <QFont>

#include "redlab/estimators/estimator_bank.hpp"

namespace redlab::gui {

/// A colour as VTK takes it: red, green, blue in [0, 1].
struct Rgb {
  double r{0.0};
  double g{0.0};
  double b{0.0};
  [[nodiscard]] QColor qcolor() const { return QColor::fromRgbF(r, g, b); }
};

/// How a sensing axis is doing, as its arrow is coloured.
enum class AxisHealth : unsigned char {
  kWorking,   ///< in the mask, and not the detector's candidate
  kSuspect,   ///< the detector's candidate sensor while an alarm is raised
  kIsolated,  ///< out of the mask (isolated by the detector, or its channel excluded)
};

/// Arrow colour of each health: green, amber, red (distinct for red-green colour blindness too
/// by their brightness: amber is the brightest, red the darkest).
Rgb health_colour(AxisHealth health) noexcept;
/// "working", "suspect", "isolated".
const char* to_string(AxisHealth health) noexcept;

/// One colour per estimator of the bank, in BankEstimator order, and the truth's (white).
Rgb estimator_colour(estimators::BankEstimator e) noexcept;
Rgb truth_colour() noexcept;

/// Sizes of the window's text and lines.
struct WindowStyle {
  bool projector{false};
  int font_pt{10};         ///< the widgets' text
  double line_width{1.5};  ///< chart lines (pixels)
  double arrow_scale{1.0}; ///< 3D arrows' shaft radius factor
};
/// The normal style and the projector style.
WindowStyle normal_style() noexcept;
WindowStyle projector_style() noexcept;

}  // namespace redlab::gui
