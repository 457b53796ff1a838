#pragma once
// The window's 3D view: the block on the tilt table at the table's actual attitude, every
// sensing axis as an arrow coloured by its health, the specific force of each shown estimator
// and the table's truth, and the error ellipsoid of one estimator's covariance.
//
// Frames (estimators/table_offsets.hpp, rig/sim table_kinematics.hpp): the scene is drawn in
// the table base's frame W (z up). The table top is at R_TtoW(actual angles); the block sits on
// it by R_BtoT (the session's TableLinkConfig), so a vector in block axes is drawn as
// R_BtoW·v_inB, R_BtoW = R_TtoW·R_BtoT. Without a known table attitude the table is drawn level.
// Scene lengths are in "scene units": the block's sensing arrows are kAxisLength long, and a
// specific force of 1 g is kForceLength long.
//
// Per frame only actor matrices, colours, visibilities and texts change: the pipelines (sources,
// mappers) are built once in the constructor. GUI thread only.

#include <array>
#include <optional>
#include <string>
#include <vector>

#include <QPoint>
#include <QVTKOpenGLNativeWidget.h>
#include <vtkActor.h>
#include <vtkGenericOpenGLRenderWindow.h>
#include <vtkNew.h>
#include <vtkRenderer.h>
#include <vtkSmartPointer.h>
#include <vtkTextActor.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/types.hpp"
#include "window/frame_view.hpp"
#include "window/window_style.hpp"

namespace redlab::gui {

/// The health of channel `channel` in a frame's sample (window_style.hpp's rules): isolated when
/// it is not in the mask; suspect when the detector is in alarm with the channel's sensor as its
/// candidate; working otherwise.
AxisHealth axis_health(const estimators::Block& block, const rig::PipelineSnapshot& sample, int channel) noexcept;

/// The ellipsoid scale factor a covariance with largest standard deviation `sigma_max_mps2`
/// (m/s²) gets: a round number (1, 2 or 5 × 10ᵏ) making the 1σ ellipsoid about an eighth of g
/// long. Keeps `current` while that draws it between 1/25 and 1/2.5 of g (no flicker from frame
/// to frame). Returns `current` for a non-positive or non-finite sigma.
double ellipsoid_scale_for(double sigma_max_mps2, double current) noexcept;

class SceneView final : public QVTKOpenGLNativeWidget, public FrameView {
  Q_OBJECT

 public:
  /// Length of a sensing-axis arrow and of a 1 g specific force (scene units).
  static constexpr double kAxisLength = 1.1;
  static constexpr double kForceLength = 1.7;

  /// `block`: whose axes are drawn (copied); `R_BtoT`: how it is mounted on the table.
  SceneView(const estimators::Block& block, const Mat3& R_BtoT, QWidget* parent = nullptr);
  ~SceneView() override;
  SceneView(const SceneView&) = delete;
  SceneView& operator=(const SceneView&) = delete;

  void show_frame(const Frame& frame) override;
  /// Arrow thickness and text size of the normal or the projector style.
  void set_style(const WindowStyle& style);

  /// Where the middle of channel `channel`'s arrowhead is drawn, in this widget's coordinates
  /// (pixels from the top-left corner), with the camera as it is now; nullopt for a channel
  /// out of range or a point outside the widget. For tests and for the docs' pointers.
  [[nodiscard]] std::optional<QPoint> arrow_head_pixel(int channel);
  /// The health each channel's arrow shows now.
  [[nodiscard]] AxisHealth health(int channel) const { return health_.at(static_cast<std::size_t>(channel)); }
  /// The corner text about the ellipsoid, e.g. "ellipsoid: least-squares 1 sigma × 200" (empty while
  /// none is drawn).
  [[nodiscard]] const std::string& ellipsoid_text() const noexcept { return ellipsoid_text_; }
  /// The ellipsoid's scale factor now (1 before the first covariance).
  [[nodiscard]] double ellipsoid_scale() const noexcept { return ellipsoid_scale_; }
  /// Block-to-base rotation the last frame was drawn with.
  [[nodiscard]] const Mat3& R_BtoW() const noexcept { return R_BtoW_; }

 public slots:
  /// Puts the camera back where it started: the table seen from the front right, slightly above.
  void reset_camera();

 private:
  void build_scene();
  void place_arrow(vtkActor* actor, const Vec3& origin_inW, const Vec3& vector_inW, double thickness) const;
  void update_legend(const ViewSelection& selection);

  estimators::Block block_;
  Mat3 R_BtoT_;
  Mat3 R_BtoW_{Mat3::Identity()};
  WindowStyle style_{normal_style()};
  std::vector<AxisHealth> health_;
  std::string ellipsoid_text_;
  double ellipsoid_scale_{1.0};

  vtkNew<vtkGenericOpenGLRenderWindow> window_;
  vtkNew<vtkRenderer> renderer_;
  vtkSmartPointer<vtkActor> table_;
  vtkSmartPointer<vtkActor> block_box_;
  std::vector<vtkSmartPointer<vtkActor>> axis_arrows_;
  std::array<vtkSmartPointer<vtkActor>, estimators::kBankEstimatorCount> force_arrows_;
  vtkSmartPointer<vtkActor> truth_arrow_;
  vtkSmartPointer<vtkActor> ellipsoid_;
  vtkSmartPointer<vtkTextActor> corner_text_;
  vtkSmartPointer<vtkTextActor> status_text_;
  std::vector<vtkSmartPointer<vtkTextActor>> legend_;
};

}  // namespace redlab::gui
