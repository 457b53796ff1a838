#pragma once
// What the window hands each of its views and panels at every frame (about 30 per second, on
// the GUI thread): the Session's newest snapshot, the events that entered its log since the
// last frame, and what the user chose to see. Views only present: they copy from the frame and
// never wait on the Session.

#include <array>
#include <span>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::gui {

/// Which estimators the views show, and whose covariance the 3D view draws as an ellipsoid.
/// Owned by the window; the estimators panel edits it.
struct ViewSelection {
  std::array<bool, estimators::kBankEstimatorCount> shown{false, true, true, false, true, false};
  estimators::BankEstimator ellipsoid{estimators::BankEstimator::kLeastSquares};
  bool truth{true};  ///< the table's truth, where the table is known
  [[nodiscard]] bool is_shown(estimators::BankEstimator e) const { return shown[estimators::slot(e)]; }
};

struct Frame {
  const rig::SessionSnapshot& snapshot;
  std::span<const rig::SessionEvent> new_events;
  const ViewSelection& selection;
};

/// A part of the window that is redrawn from each frame.
class FrameView {
 public:
  virtual ~FrameView() = default;
  virtual void show_frame(const Frame& frame) = 0;
};

}  // namespace redlab::gui
