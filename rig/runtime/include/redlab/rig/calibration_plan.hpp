#pragma once
/// The plans of a table calibration, resolved for one rig: which table attitudes the wizard
/// visits, how long it collects at each, and the specific force the block sees there.
///
///   "6", "12", "24"  the tumble plans of estimators/calibration.hpp (tumble_plan_f_inB), each
///                    specific force turned into table angles for the rig's mounting R_BtoT
///                    (table_angles_for_up_inT; of the two attitudes that give the same "up",
///                    the one within the table's limits);
///   "optimal:N"      N attitudes from a 15° grid of roll and pitch within the table's limits,
///                    chosen D-optimally for the block (estimators::optimal_plan);
///   a file path      a plan file (plan_file.hpp): its attitudes and dwells.
/// Built-in and optimal plans are ordered to keep the table's travel short (nearest attitude
/// next, from level); a file's order is kept.
///
/// The specific force of a position is static_specific_force_inB(angles, R_BtoT), the one
/// gravity projection. Set-up code: allocates and throws PlanSpecError (or PlanFileError for a
/// file) with a message naming the --plan value and what to give.

#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

/// A --plan value that names no plan. what() says what the value may be.
class PlanSpecError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Step of the optimal plan's candidate grid, in roll and in pitch (rad).
inline constexpr double kOptimalGridStep_rad = 15.0 * kDegToRad;

struct CalibrationPlan {
  std::string spec;  ///< as given: "6", "12", "24", "optimal:8", or the plan file's path
  std::string name;  ///< for reports and the calibration file's provenance: "6", "optimal:8", the file's name
  /// Table attitudes in the order visited; dwell_s is the time collected at each (s).
  std::vector<PlanPosition> positions;
  /// The resting specific force at each position (m/s², block axes).
  std::vector<Vec3> f_inB;
  /// The rotation from the table base's frame to block axes at each position, R_BtoTᵀ·R_TtoWᵀ
  /// (what the table's offsets act through; estimators/table_offsets.hpp).
  std::vector<Mat3> R_WtoB;
};

/// R_BtoTᵀ·R_TtoW(angles)ᵀ: base frame to block axes for a block mounted by R_BtoT.
Mat3 base_to_block(const TableAngles& angles, const Mat3& R_BtoT);

/// What a plan is made for.
struct PlanRig {
  estimators::Block block{estimators::make_preset("n4-octa")};
  Mat3 R_BtoT{Mat3::Identity()};  ///< mounting, v_inT = R_BtoT·v_inB
  TableLimits limits{};           ///< what the table may reach (the rig's limits within the device's)
  double seconds{10.0};           ///< collection time per position (s), > 0
  /// True when `seconds` was given by the user: it then replaces a plan file's dwells too.
  bool seconds_given{false};
  /// For optimal:N: the noise the plan is designed against (counts) and the nominal scales.
  estimators::NoiseModel noise{};
  VecN scale_counts_per_mps2{};
  bool quadratic{false};
};

/// Resolves a --plan value. Throws PlanSpecError for an unknown value or a bad N, PlanFileError
/// for a file that cannot be read, and estimators::CalibrationPlanError when no plan from the
/// optimal grid can calibrate the block.
CalibrationPlan make_calibration_plan(std::string_view spec, const PlanRig& rig);

/// The table attitude that brings the block-axes direction `up_inB` up, for a block mounted by
/// R_BtoT: table_angles_for_up_inT(R_BtoT·up_inB), or, when that is outside `limits`, the
/// other attitude that gives the same up (roll π − φ, pitch θ + π). The first when neither is
/// within the limits (plan_limit_problems() then names it).
TableAngles table_angles_for_up_inB(const Vec3& up_inB, const Mat3& R_BtoT, const TableLimits& limits);

/// The travel between two attitudes (rad): the table moves both axes at once, so the larger step.
double travel_rad(const TableAngles& a, const TableAngles& b) noexcept;

/// The limits within both `a` and `b` (the tighter of each bound and of the speeds).
TableLimits intersect(const TableLimits& a, const TableLimits& b) noexcept;

/// "+x up", "-z up", "+x+y up", "+z+x-y up": the block axes a direction points along, largest
/// component first (components below a quarter of the largest left out).
std::string up_label(const Vec3& up_inB);

}  // namespace redlab::rig
