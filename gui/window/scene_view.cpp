#include "window/scene_view.hpp"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>
#include <vtkArrowSource.h>
#include <vtkCamera.h>
#include <vtkCubeSource.h>
#include <vtkInteractorStyleTrackballCamera.h>
#include <vtkMatrix4x4.h>
#include <vtkPolyDataMapper.h>
#include <vtkProperty.h>
#include <vtkRenderWindowInteractor.h>
#include <vtkSphereSource.h>
#include <vtkTextProperty.h>

#include "redlab/rig/table_kinematics.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::gui {
namespace {

// The scene's sizes (scene units; a sensing arrow is SceneView::kAxisLength long).
constexpr double kScenePlateHalf = 1.5;      // half the table plate's side
constexpr double kScenePlateThick = 0.08;    // the plate's thickness
constexpr double kSceneBlockEdge = 0.6;      // the block's box edge
constexpr double kSceneTipLength = 0.2;      // arrowhead length, fraction of the arrow's length
constexpr double kSceneTipRadius = 0.07;     // arrowhead radius at thickness 1
constexpr double kSceneShaftRadius = 0.022;  // shaft radius at thickness 1
// Arrow thickness of each kind, at arrow_scale 1: the truth is drawn thinner inside the
// estimates (which are translucent), so it shows where they overlap it.
constexpr double kSceneAxisThickness = 0.8;
constexpr double kSceneForceThickness = 1.3;
constexpr double kSceneTruthThickness = 0.7;
constexpr double kSceneForceOpacity = 0.55;
constexpr double kSceneEllipsoidOpacity = 0.45;
// The ellipsoid's 1σ length aimed at, and the band kept without rescaling (fractions of g).
constexpr double kSceneEllipsoidAim = 1.0 / 8.0;
constexpr double kSceneEllipsoidLow = 1.0 / 25.0;
constexpr double kSceneEllipsoidHigh = 1.0 / 2.5;
// Text height in pixels per point of WindowStyle::font_pt.
constexpr double kSceneTextPxPerPt = 1.4;

/// The block's centre in table-top axes: the box rests on the plate (scene units).
Vec3 scene_block_centre_inT() { return {0.0, 0.0, kSceneBlockEdge / 2.0}; }

void scene_set_colour(vtkActor* actor, Rgb c) { actor->GetProperty()->SetColor(c.r, c.g, c.b); }

/// An actor with shaded, non-specular material (colours stay close to their hue under the light).
vtkSmartPointer<vtkActor> scene_actor(vtkPolyDataMapper* mapper) {
  auto a = vtkSmartPointer<vtkActor>::New();
  a->SetMapper(mapper);
  a->GetProperty()->SetAmbient(0.35);
  a->GetProperty()->SetDiffuse(0.75);
  a->GetProperty()->SetSpecular(0.0);
  vtkNew<vtkMatrix4x4> m;
  a->SetUserMatrix(m);
  return a;
}

/// Sets `actor`'s matrix to the rotation (columns of `R`) scaled by `scale` per column, then
/// moved to `origin`.
void scene_set_matrix(vtkActor* actor, const Mat3& R, const Vec3& scale, const Vec3& origin) {
  vtkMatrix4x4* m = actor->GetUserMatrix();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) m->SetElement(i, j, R(i, j) * scale(j));
    m->SetElement(i, 3, origin(i));
  }
  m->Modified();
}

vtkSmartPointer<vtkTextActor> scene_text(double font_px) {
  auto t = vtkSmartPointer<vtkTextActor>::New();
  t->GetTextProperty()->SetFontSize(static_cast<int>(std::lround(font_px)));
  t->GetTextProperty()->SetColor(0.92, 0.92, 0.92);
  t->GetTextProperty()->SetFontFamilyToArial();
  return t;
}

double scene_round_125(double x) {
  const double decade = std::pow(10.0, std::floor(std::log10(x)));
  const double m = x / decade;  // in [1, 10)
  // Nearest of 1, 2, 5, 10 on a log scale (boundaries at their geometric means).
  const double r = m < std::sqrt(2.0) ? 1.0 : m < std::sqrt(10.0) ? 2.0 : m < std::sqrt(50.0) ? 5.0 : 10.0;
  return r * decade;
}

}  // namespace

AxisHealth axis_health(const estimators::Block& block, const rig::PipelineSnapshot& sample, int channel) noexcept {
  if (!sample.mask.test(channel)) return AxisHealth::kIsolated;
  const estimators::FdiResult& fdi = sample.bank.fdi;
  const bool alarm = fdi.state == estimators::FdiState::kAlarm || fdi.state == estimators::FdiState::kConfirmed;
  if (alarm && fdi.candidate_sensor >= 0 && fdi.candidate_sensor == block.sensor_of(channel)) {
    return AxisHealth::kSuspect;
  }
  return AxisHealth::kWorking;
}

double ellipsoid_scale_for(double sigma_max_mps2, double current) noexcept {
  if (!(sigma_max_mps2 > 0.0) || !std::isfinite(sigma_max_mps2)) return current;
  const double drawn = sigma_max_mps2 * current / kGravity;
  if (drawn >= kSceneEllipsoidLow && drawn <= kSceneEllipsoidHigh) return current;
  return scene_round_125(kSceneEllipsoidAim * kGravity / sigma_max_mps2);
}

SceneView::SceneView(const estimators::Block& block, const Mat3& R_BtoT, QWidget* parent)
    : QVTKOpenGLNativeWidget(parent), block_(block), R_BtoT_(R_BtoT),
      health_(static_cast<std::size_t>(block.channel_count()), AxisHealth::kWorking) {
  setRenderWindow(window_);
  window_->AddRenderer(renderer_);
  vtkNew<vtkInteractorStyleTrackballCamera> style;
  if (vtkRenderWindowInteractor* i = interactor()) i->SetInteractorStyle(style);
  build_scene();
  reset_camera();
  setMinimumSize(320, 240);
}

SceneView::~SceneView() = default;

void SceneView::build_scene() {
  renderer_->SetBackground(0.11, 0.12, 0.15);
  renderer_->SetBackground2(0.22, 0.24, 0.29);
  renderer_->GradientBackgroundOn();

  vtkNew<vtkCubeSource> plate;
  plate->SetXLength(2.0 * kScenePlateHalf);
  plate->SetYLength(2.0 * kScenePlateHalf);
  plate->SetZLength(kScenePlateThick);
  plate->SetCenter(0.0, 0.0, -kScenePlateThick / 2.0);
  vtkNew<vtkPolyDataMapper> plate_mapper;
  plate_mapper->SetInputConnection(plate->GetOutputPort());
  table_ = scene_actor(plate_mapper);
  scene_set_colour(table_, {0.50, 0.52, 0.56});
  renderer_->AddActor(table_);

  vtkNew<vtkCubeSource> box;
  box->SetXLength(kSceneBlockEdge);
  box->SetYLength(kSceneBlockEdge);
  box->SetZLength(kSceneBlockEdge);
  vtkNew<vtkPolyDataMapper> box_mapper;
  box_mapper->SetInputConnection(box->GetOutputPort());
  block_box_ = scene_actor(box_mapper);
  scene_set_colour(block_box_, {0.30, 0.33, 0.40});
  renderer_->AddActor(block_box_);

  // One arrow pipeline shared by every arrow: a unit arrow along +x, placed by each actor's matrix.
  vtkNew<vtkArrowSource> arrow;
  arrow->SetTipLength(kSceneTipLength);
  arrow->SetTipRadius(kSceneTipRadius);
  arrow->SetShaftRadius(kSceneShaftRadius);
  arrow->SetTipResolution(24);
  arrow->SetShaftResolution(16);
  vtkNew<vtkPolyDataMapper> arrow_mapper;
  arrow_mapper->SetInputConnection(arrow->GetOutputPort());
  for (int c = 0; c < block_.channel_count(); ++c) {
    axis_arrows_.push_back(scene_actor(arrow_mapper));
    renderer_->AddActor(axis_arrows_.back());
  }
  truth_arrow_ = scene_actor(arrow_mapper);
  scene_set_colour(truth_arrow_, truth_colour());
  renderer_->AddActor(truth_arrow_);
  for (int k = 0; k < estimators::kBankEstimatorCount; ++k) {
    auto& a = force_arrows_[static_cast<std::size_t>(k)];
    a = scene_actor(arrow_mapper);
    scene_set_colour(a, estimator_colour(static_cast<estimators::BankEstimator>(k)));
    a->GetProperty()->SetOpacity(kSceneForceOpacity);
    a->VisibilityOff();
    renderer_->AddActor(a);
  }

  vtkNew<vtkSphereSource> sphere;
  sphere->SetRadius(1.0);
  sphere->SetThetaResolution(40);
  sphere->SetPhiResolution(20);
  vtkNew<vtkPolyDataMapper> sphere_mapper;
  sphere_mapper->SetInputConnection(sphere->GetOutputPort());
  ellipsoid_ = scene_actor(sphere_mapper);
  ellipsoid_->GetProperty()->SetOpacity(kSceneEllipsoidOpacity);
  ellipsoid_->VisibilityOff();
  renderer_->AddActor(ellipsoid_);

  const double px = style_.font_pt * kSceneTextPxPerPt;
  corner_text_ = scene_text(px);
  corner_text_->SetPosition(10, 10);
  renderer_->AddActor2D(corner_text_);
  status_text_ = scene_text(px);
  status_text_->GetTextProperty()->SetJustificationToRight();
  status_text_->GetTextProperty()->SetVerticalJustificationToTop();
  renderer_->AddActor2D(status_text_);

  // Legend: the three health colours, then one line per estimator and the truth (shown or not).
  auto add_line = [&](const std::string& text, Rgb c) {
    auto t = scene_text(px);
    t->SetInput(text.c_str());
    t->GetTextProperty()->SetColor(c.r, c.g, c.b);
    t->GetTextProperty()->SetVerticalJustificationToTop();
    legend_.push_back(t);
    renderer_->AddActor2D(t);
  };
  for (AxisHealth h : {AxisHealth::kWorking, AxisHealth::kSuspect, AxisHealth::kIsolated}) {
    add_line(std::string("axis ") + to_string(h), health_colour(h));
  }
  static constexpr const char* kNames[estimators::kBankEstimatorCount] = {
      "no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};
  for (int k = 0; k < estimators::kBankEstimatorCount; ++k) {
    add_line(std::string("f ") + kNames[k], estimator_colour(static_cast<estimators::BankEstimator>(k)));
  }
  add_line("f truth (table)", truth_colour());
}

void SceneView::set_style(const WindowStyle& style) {
  style_ = style;
  const int px = static_cast<int>(std::lround(style_.font_pt * kSceneTextPxPerPt));
  corner_text_->GetTextProperty()->SetFontSize(px);
  status_text_->GetTextProperty()->SetFontSize(px);
  for (auto& t : legend_) t->GetTextProperty()->SetFontSize(px);
}

void SceneView::reset_camera() {
  vtkCamera* cam = renderer_->GetActiveCamera();
  cam->SetFocalPoint(0.0, 0.0, 0.75);
  cam->SetPosition(3.7, -4.4, 3.4);
  cam->SetViewUp(0.0, 0.0, 1.0);
  cam->SetViewAngle(30.0);
  renderer_->ResetCameraClippingRange();
  window_->Render();
}

void SceneView::place_arrow(vtkActor* actor, const Vec3& origin_inW, const Vec3& vector_inW, double thickness) const {
  const double length = vector_inW.norm();
  if (!(length > 1e-9)) {
    actor->VisibilityOff();
    return;
  }
  const Vec3 d = vector_inW / length;
  // Any unit vector across d: from whichever base axis is least aligned with it.
  Vec3 across = std::abs(d.x()) < 0.9 ? Vec3::UnitX() : Vec3::UnitY();
  const Vec3 e1 = d.cross(across).normalized();
  const Vec3 e2 = d.cross(e1);
  Mat3 R;
  R.col(0) = d;
  R.col(1) = e1;
  R.col(2) = e2;
  scene_set_matrix(actor, R, Vec3(length, thickness, thickness), origin_inW);
  actor->VisibilityOn();
}

void SceneView::update_legend(const ViewSelection& selection) {
  const int* size = renderer_->GetSize();
  const double line = style_.font_pt * kSceneTextPxPerPt * 1.35;
  double y = size[1] - 10.0;
  for (std::size_t i = 0; i < legend_.size(); ++i) {
    bool on = true;
    if (i >= 3 && i < 3 + estimators::kBankEstimatorCount) {
      on = selection.is_shown(static_cast<estimators::BankEstimator>(i - 3));
    } else if (i == 3 + estimators::kBankEstimatorCount) {
      on = selection.truth;
    }
    legend_[i]->SetVisibility(on ? 1 : 0);
    if (!on) continue;
    legend_[i]->SetPosition(10.0, y);
    y -= line;
  }
  status_text_->SetPosition(size[0] - 10.0, size[1] - 10.0);
}

void SceneView::show_frame(const Frame& frame) {
  const rig::SessionSnapshot& s = frame.snapshot;
  // The table's attitude: the truth's (at its newest poll) when known, else its last status.
  rig::TableAngles angles{};
  std::string where = "table: unknown attitude (drawn level)";
  if (s.truth.known) {
    angles = s.truth.angles;
    where = "table " + rig::angles_text(angles) + (s.truth.at_rest ? ", at rest" : ", not at rest");
  } else if (s.table.have_status && s.table.status.homed) {
    angles = s.table.status.actual;
    where = "table " + rig::angles_text(angles);
  }
  const Mat3 R_TtoW = rig::R_TtoW(angles);
  R_BtoW_ = R_TtoW * R_BtoT_;
  const Vec3 centre_inW = R_TtoW * scene_block_centre_inT();
  scene_set_matrix(table_, R_TtoW, Vec3::Ones(), Vec3::Zero());
  scene_set_matrix(block_box_, R_BtoW_, Vec3::Ones(), centre_inW);

  const double scale = style_.arrow_scale;
  for (int c = 0; c < block_.channel_count(); ++c) {
    const auto i = static_cast<std::size_t>(c);
    health_[i] = s.have_sample ? axis_health(block_, s.sample, c) : AxisHealth::kWorking;
    scene_set_colour(axis_arrows_[i], health_colour(health_[i]));
    place_arrow(axis_arrows_[i], centre_inW, R_BtoW_ * block_.axis_inB(c) * kAxisLength, kSceneAxisThickness * scale);
  }

  // Specific forces, 1 g = kForceLength, drawn from the block's centre in base axes.
  const double per_mps2 = kForceLength / kGravity;
  for (int k = 0; k < estimators::kBankEstimatorCount; ++k) {
    const auto e = static_cast<estimators::BankEstimator>(k);
    vtkActor* a = force_arrows_[static_cast<std::size_t>(k)];
    const estimators::BankEstimate& b = s.sample.bank[e];
    if (s.have_sample && frame.selection.is_shown(e) && b.status == estimators::Status::kOk && b.estimate.valid) {
      place_arrow(a, centre_inW, R_BtoW_ * b.estimate.f_inB * per_mps2, kSceneForceThickness * scale);
    } else {
      a->VisibilityOff();
    }
  }
  if (frame.selection.truth && s.truth.known) {
    place_arrow(truth_arrow_, centre_inW, R_BtoW_ * s.truth.f_inB * per_mps2, kSceneTruthThickness * scale);
  } else {
    truth_arrow_->VisibilityOff();
  }

  // The ellipsoid: P in base axes, R_BtoW·P_inB·R_BtoWᵀ, its principal axes scaled to 1σ × factor,
  // centred at the tip of its estimate.
  ellipsoid_text_.clear();
  const auto ell = frame.selection.ellipsoid;
  const estimators::BankEstimate& eb = s.sample.bank[ell];
  if (s.have_sample && eb.status == estimators::Status::kOk && eb.estimate.valid && eb.estimate.has_covariance) {
    const Mat3 P_inW = R_BtoW_ * eb.estimate.P_inB * R_BtoW_.transpose();
    const Eigen::SelfAdjointEigenSolver<Mat3> eig(P_inW);
    const Vec3 sigma = eig.eigenvalues().cwiseMax(0.0).cwiseSqrt();
    ellipsoid_scale_ = ellipsoid_scale_for(sigma.maxCoeff(), ellipsoid_scale_);
    const Vec3 radii = (sigma * ellipsoid_scale_ * per_mps2).cwiseMax(1e-4);
    scene_set_matrix(ellipsoid_, eig.eigenvectors(), radii, centre_inW + R_BtoW_ * eb.estimate.f_inB * per_mps2);
    scene_set_colour(ellipsoid_, estimator_colour(ell));
    ellipsoid_->VisibilityOn();
    // "sigma" in letters: VTK's built-in fonts have no Greek glyphs.
    ellipsoid_text_ = fmt::format("ellipsoid: {} 1 sigma × {:g}", eb.name, ellipsoid_scale_);
  } else {
    ellipsoid_->VisibilityOff();
  }
  corner_text_->SetInput(ellipsoid_text_.c_str());
  status_text_->SetInput(where.c_str());
  update_legend(frame.selection);
  renderer_->ResetCameraClippingRange();
  window_->Render();
}

std::optional<QPoint> SceneView::arrow_head_pixel(int channel) {
  if (channel < 0 || channel >= block_.channel_count()) return std::nullopt;
  vtkMatrix4x4* m = axis_arrows_[static_cast<std::size_t>(channel)]->GetUserMatrix();
  // The middle of the arrowhead along the unit arrow: x = 1 − tip/2.
  const double x = 1.0 - kSceneTipLength / 2.0;
  double world[4] = {m->GetElement(0, 0) * x + m->GetElement(0, 3), m->GetElement(1, 0) * x + m->GetElement(1, 3),
                     m->GetElement(2, 0) * x + m->GetElement(2, 3), 1.0};
  renderer_->SetWorldPoint(world);
  renderer_->WorldToDisplay();
  double display[3];
  renderer_->GetDisplayPoint(display);
  const int* size = window_->GetSize();
  const double ratio = devicePixelRatioF();
  const int col = static_cast<int>(std::lround(display[0] / ratio));
  const int row = static_cast<int>(std::lround((size[1] - 1 - display[1]) / ratio));
  if (col < 0 || row < 0 || col >= width() || row >= height()) return std::nullopt;
  return QPoint(col, row);
}

}  // namespace redlab::gui
