#include "redlab/rig/table_kinematics.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>

#include "redlab/estimators/table_offsets.hpp"

namespace redlab::rig {

namespace {
/// Tolerance of the rotation check: orthonormality and determinant to 1e-9 (dimensionless); a
/// rotation assembled from doubles is good to ~1e-15, a hand-typed one with 12 digits to ~1e-12.
constexpr double kRotationTolerance = 1e-9;
}  // namespace

Mat3 rotation_x(double angle_rad) {
  const double c = std::cos(angle_rad);
  const double s = std::sin(angle_rad);
  Mat3 R;
  R << 1.0, 0.0, 0.0,  //
      0.0, c, -s,      //
      0.0, s, c;
  return R;
}

Mat3 rotation_y(double angle_rad) {
  const double c = std::cos(angle_rad);
  const double s = std::sin(angle_rad);
  Mat3 R;
  R << c, 0.0, s,    //
      0.0, 1.0, 0.0,  //
      -s, 0.0, c;
  return R;
}

Mat3 rotation_z(double angle_rad) {
  const double c = std::cos(angle_rad);
  const double s = std::sin(angle_rad);
  Mat3 R;
  R << c, -s, 0.0,  //
      s, c, 0.0,    //
      0.0, 0.0, 1.0;
  return R;
}

Mat3 R_TtoW(const TableAngles& angles) {
  return rotation_x(angles.roll_rad) * rotation_y(angles.pitch_rad);
}

Vec3 static_specific_force_inB(const Mat3& R_TtoW, const Mat3& R_BtoT) {
  const Vec3 f_inW(0.0, 0.0, kGravity);  // resting specific force points up
  const Vec3 f_inT = R_TtoW.transpose() * f_inW;
  return R_BtoT.transpose() * f_inT;
}

Vec3 static_specific_force_inB(const TableAngles& angles, const Mat3& R_BtoT) {
  return static_specific_force_inB(R_TtoW(angles), R_BtoT);
}

Vec3 static_specific_force_inB(const TableAngles& angles, const Mat3& R_BtoT, const estimators::TableOffsets& offsets) {
  return R_BtoT.transpose() * estimators::offset_specific_force(R_TtoW(angles).transpose(), offsets);
}

TableAngles table_angles_for_up_inT(const Vec3& up_inT) {
  const double norm = up_inT.norm();
  if (!(norm > 0.0) || !std::isfinite(norm)) {
    std::ostringstream os;
    os << "table_angles_for_up_inT: the direction must be a finite non-zero vector, got ("
       << up_inT.transpose() << ")";
    throw std::invalid_argument(os.str());
  }
  // R_TtoW^T · z = (-sinθ cosφ, sinφ, cosθ cosφ) must equal u = up_inT / |up_inT|.
  const Vec3 u = up_inT / norm;
  TableAngles a;
  a.roll_rad = std::asin(std::clamp(u.y(), -1.0, 1.0));
  const double cos_roll_x = -u.x();  // = sinθ cosφ
  const double cos_roll_z = u.z();   // = cosθ cosφ
  a.pitch_rad = (std::hypot(cos_roll_x, cos_roll_z) > 0.0) ? std::atan2(cos_roll_x, cos_roll_z) : 0.0;
  if (a.pitch_rad <= -kPi) a.pitch_rad = kPi;  // keep (-180°, 180°]
  return a;
}

Vec3 table_angular_velocity_inT(const TableAngles& angles, const TableRates& rates) {
  // T = Rx(φ)·Ry(θ): the roll rate acts about W x = Rx(φ) x, expressed in T as Ry(θ)^T x;
  // the pitch rate acts about the rolled y, which is T y.
  const Vec3 roll_axis_inT = rotation_y(angles.pitch_rad).transpose() * Vec3::UnitX();
  return roll_axis_inT * rates.roll_rad_s + Vec3::UnitY() * rates.pitch_rad_s;
}

void check_rotation(const Mat3& R, std::string_view what) {
  const double orthogonality_error = (R.transpose() * R - Mat3::Identity()).cwiseAbs().maxCoeff();
  const double det = R.determinant();
  if (!R.allFinite() || !(orthogonality_error <= kRotationTolerance) ||
      !(std::abs(det - 1.0) <= kRotationTolerance)) {
    std::ostringstream os;
    os << std::string(what) << " is not a rotation (need R^T R = I and det R = +1 to "
       << kRotationTolerance << "; |R^T R - I|max = " << orthogonality_error << ", det = " << det
       << "):\n"
       << R;
    throw std::invalid_argument(os.str());
  }
}

Mat3 mount_rotation_zyx(double yaw_rad, double pitch_rad, double roll_rad) {
  return rotation_z(yaw_rad) * rotation_y(pitch_rad) * rotation_x(roll_rad);
}

}  // namespace redlab::rig
