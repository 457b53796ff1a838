#pragma once
/// Kinematics of the two-axis tilt table, and the one implementation of the specific force a
/// resting block should measure at a given table attitude: static_specific_force_inB(). The
/// simulator, the calibration wizard and the error statistics call it rather than re-deriving the
/// projection.
///
/// Frames (all right-handed):
///   W  world: z up along the local vertical (opposite to gravity), x and y horizontal, fixed to
///      the table's base; x is the direction of the outer (roll) axis.
///   T  table top: coincides with W when both axes read zero.
///   B  block: the frame its sensing axes n_i_inB are given in (see estimators/block.hpp).
///
/// Axes and signs:
///   - The OUTER axis is roll φ, a rotation about the base x axis (W x, which is also T x for any
///     pitch after it, since the inner axis rides on the outer one).
///   - The INNER axis is pitch θ, a rotation about the rolled y axis (the table's y after roll).
///   - Both follow the right-hand rule: positive roll lifts the table's +y edge, positive pitch
///     lowers its +x edge.
///   - Hence R_TtoW = Rx(φ) · Ry(θ): v_inW = R_TtoW · v_inT.
///
/// Specific force: an accelerometer at rest measures the reaction to gravity, which points UP,
/// f_inW = (0, 0, +g) with g = kGravity. In block axes that is
///     f_inB = R_BtoT^T · R_TtoW^T · (0, 0, +g),
/// i.e. f_inB = (-g sinθ cosφ, g sinφ, g cosθ cosφ) rotated by R_BtoT^T. A level table therefore
/// gives f_inT = (0, 0, +g), and an axis pointing up reads +g.
///
/// Everything here is pure and allocation-free.

#include <string_view>

#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::rig {

/// Angles of the two table axes (rad), as the encoders read them.
struct TableAngles {
  double roll_rad{0.0};   ///< outer axis φ, about W x (rad)
  double pitch_rad{0.0};  ///< inner axis θ, about the rolled y (rad)
  bool operator==(const TableAngles&) const = default;
};

/// Angular rates of the two table axes (rad/s): the time derivatives of TableAngles.
struct TableRates {
  double roll_rad_s{0.0};   ///< dφ/dt (rad/s)
  double pitch_rad_s{0.0};  ///< dθ/dt (rad/s)
};

/// Right-handed rotation by `angle_rad` about x, y or z: maps vectors expressed in the rotated
/// frame into the original one.
Mat3 rotation_x(double angle_rad);
Mat3 rotation_y(double angle_rad);
Mat3 rotation_z(double angle_rad);

/// Attitude of the table top: v_inW = R_TtoW(angles) · v_inT. Equals Rx(roll) · Ry(pitch).
Mat3 R_TtoW(const TableAngles& angles);

/// Specific force measured at rest in block axes (m/s²), for a table at `angles` with the block
/// mounted on it by R_BtoT (v_inT = R_BtoT · v_inB):
///     f_inB = R_BtoT^T · R_TtoW^T · (0, 0, +kGravity).
/// This is the single implementation of the gravity projection. It is exact for a table at rest;
/// while the table moves, the axes' angular rates add centripetal terms that depend on where the
/// block sits relative to the axes, which this function does not model.
Vec3 static_specific_force_inB(const TableAngles& angles, const Mat3& R_BtoT);

/// The same projection for an attitude already expressed as R_TtoW.
Vec3 static_specific_force_inB(const Mat3& R_TtoW, const Mat3& R_BtoT);

/// The projection on a table with offsets (estimators/table_offsets.hpp): the true vertical, in
/// the frame the outer axis turns in, is v(β) instead of (0, 0, 1) (a base off level, a roll
/// encoder's zero offset), so f_inB = R_BtoTᵀ·R_TtoWᵀ·g·v(β). β = 0 gives the level table's.
Vec3 static_specific_force_inB(const TableAngles& angles, const Mat3& R_BtoT, const estimators::TableOffsets& offsets);

/// Table angles that bring the table-frame direction `up_inT` (any non-zero vector) to world up,
/// so that a resting block sees f_inT = g · up_inT / |up_inT|. Every direction is reachable with
/// roll in [-90°, 90°] and pitch in (-180°, 180°]; where pitch is undetermined (up_inT along ±y)
/// pitch is 0. Throws std::invalid_argument for a zero vector.
TableAngles table_angles_for_up_inT(const Vec3& up_inT);

/// Angular velocity of the table top in table axes (rad/s) for axis angles and rates:
///     ω_inT = Ry(θ)^T · (φ̇, 0, 0) + (0, θ̇, 0).
/// It satisfies dR_TtoW/dt = R_TtoW · [ω_inT]×.
Vec3 table_angular_velocity_inT(const TableAngles& angles, const TableRates& rates);

/// Checks that `R` is a proper rotation (orthonormal to 1e-9, determinant +1). Throws
/// std::invalid_argument naming `what` and printing the matrix otherwise. Use at the boundary
/// where a mounting rotation enters (configuration), not per sample.
void check_rotation(const Mat3& R, std::string_view what);

/// Mounting rotation R_BtoT from three successive right-handed rotations about the table's z,
/// then the new y, then the new x (yaw ψ, pitch θ, roll φ; "z-y'-x''"), all in radians:
/// R_BtoT = Rz(ψ) · Ry(θ) · Rx(φ). A block mounted square on the table has R_BtoT = identity.
Mat3 mount_rotation_zyx(double yaw_rad, double pitch_rad, double roll_rad);

}  // namespace redlab::rig
