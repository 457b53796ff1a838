#pragma once
/// The simulated tilt table: two position-controlled axes (roll outer, pitch inner; see
/// table_kinematics.hpp) with soft limits, a slew-rate limit, first-order settling, an in-position
/// flag after a dwell, homing, emergency stop and injectable faults (limit switch, stall).
///
/// Time: the model has no clock and no threads. step(dt) advances it by dt seconds of simulated
/// time; the result depends only on the sequence of calls, never on the size of the steps beyond
/// the dwell/stall timers' resolution (motion is integrated exactly over each step).
///
/// Motion law per axis, toward its target with error e = target − angle:
///     dangle/dt = clamp(e / settle_time_constant, −speed, +speed)
/// i.e. a slew at the commanded speed while |e| > speed·τ, then an exponential approach with
/// time constant τ. The move is in position once both |e| ≤ settle_tolerance continuously for
/// in_position_dwell; the table then holds the target.
///
/// States and what each command does in them (the Modbus spec page repeats this table):
///   - not homed: move_to is refused (kNotHomed); home, stop, e-stop, reset work.
///   - e-stop latched: axes frozen; move_to and home refused (kEStopActive); reset clears it.
///   - fault latched (limit switch, stall): axes frozen; move_to and home refused
///     (kFaultLatched); reset clears it unless the cause is still present (kCauseStillPresent).
///     A stall also clears `homed` (the axis may have lost its position).
///   - stop cancels a move or homing and holds the current angles; never refused.
///
/// Threading: not thread-safe; the owner (e.g. TableServer) serialises access.

#include <cstdint>
#include <string>

#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {

enum class TableAxis : std::uint8_t { kRoll = 0, kPitch = 1 };
/// "roll", "pitch".
const char* to_string(TableAxis axis) noexcept;

/// Latched faults. Values are part of the Modbus register map (input register FAULT_CODE).
enum class TableFault : std::uint16_t {
  kNone = 0,
  kLimitSwitch = 1,  ///< an axis's limit switch tripped; motion stopped
  kStall = 2,        ///< an axis did not follow its command; motion stopped, homing lost
};
/// "none", "limit-switch", "stall".
const char* to_string(TableFault fault) noexcept;

/// Outcome of a command. Values other than kAccepted are part of the Modbus register map
/// (input register REJECT_REASON records the last refusal).
enum class TableCommandResult : std::uint16_t {
  kAccepted = 0,
  kNotHomed = 1,          ///< move_to before a completed home
  kEStopActive = 2,       ///< move_to/home while the emergency stop is latched
  kFaultLatched = 3,      ///< move_to/home while a fault is latched
  kOutOfLimits = 4,       ///< a target outside the axis's soft limits
  kBadSpeed = 5,          ///< speed not in (0, max_speed]
  kCauseStillPresent = 6, ///< reset while the fault's cause persists (limit switch still tripped)
};
/// Sentence describing the result, e.g. "refused: the table is not homed (home it first)".
const char* to_string(TableCommandResult result) noexcept;

/// Rounding slack of every limit check (rad): 1e-9 rad is 5.7e-8°, far below one register count
/// (0.001° = 1.7e-5 rad), so a limit sent as a whole count is accepted although count · lsb may
/// differ from the configured double in the last bit. Speeds get the same slack in rad/s.
inline constexpr double kLimitSlack_rad = 1e-9;

/// Range of one axis (rad).
struct AxisLimits {
  double min_rad{0.0};
  double max_rad{0.0};
  /// min − slack ≤ angle ≤ max + slack; false for NaN.
  [[nodiscard]] bool contains(double angle_rad) const noexcept {
    return angle_rad >= min_rad - kLimitSlack_rad && angle_rad <= max_rad + kLimitSlack_rad;
  }
};

/// Travel and speed limits of the table, as the device publishes them.
struct TableLimits {
  AxisLimits roll{-100.0 * kDegToRad, 100.0 * kDegToRad};    ///< roll soft limits (rad)
  AxisLimits pitch{-185.0 * kDegToRad, 185.0 * kDegToRad};   ///< pitch soft limits (rad)
  double max_speed_rad_s{30.0 * kDegToRad};                   ///< slew-rate ceiling (rad/s)

  [[nodiscard]] const AxisLimits& axis(TableAxis a) const noexcept {
    return a == TableAxis::kRoll ? roll : pitch;
  }
  /// kAccepted, kOutOfLimits or kBadSpeed.
  [[nodiscard]] TableCommandResult check(const TableAngles& target, double speed_rad_s) const noexcept;
};

struct TableModelConfig {
  TableLimits limits{};
  double home_speed_rad_s{10.0 * kDegToRad};        ///< speed of a homing run (rad/s)
  TableAngles home{};                                ///< angles the home run ends at (rad)
  double settle_time_constant_s{0.15};              ///< τ of the final exponential approach (s)
  double settle_tolerance_rad{0.005 * kDegToRad};   ///< |error| that counts as arrived (rad)
  double in_position_dwell_s{0.2};                   ///< time within tolerance before in_position (s)
  double stall_detect_s{0.5};                        ///< time an axis may lag its command before kStall (s)
  TableAngles initial{};                             ///< power-on angles (rad), within limits
  bool start_homed{false};                           ///< power on already homed (tests, replays)

  /// Throws std::invalid_argument naming the first inconsistent field and its value.
  void validate() const;
};

/// Everything observable about the table at one instant.
struct TableStatus {
  TableAngles actual{};   ///< measured axis angles (rad); meaningful once homed
  TableRates rate{};      ///< measured axis rates (rad/s)
  TableAngles target{};   ///< target the servo is holding or approaching (rad)
  bool in_position{false};  ///< the last move/home reached its target (tolerance held for the dwell)
  bool moving{false};       ///< a move or homing run is in progress (motors driving)
  bool homing{false};       ///< the run in progress is a homing run
  bool homed{false};        ///< a homing run completed since power-on or the last stall
  bool estop{false};        ///< emergency stop latched
  TableFault fault{TableFault::kNone};
  TableAxis fault_axis{TableAxis::kRoll};  ///< meaningful when fault != kNone
  TableCommandResult last_rejection{TableCommandResult::kAccepted};  ///< most recent refusal
  std::uint32_t steps{0};   ///< step() calls so far (wraps)
};

class TableModel {
 public:
  /// Validates the configuration (throws std::invalid_argument).
  explicit TableModel(TableModelConfig config = {});

  /// Starts a move of both axes to `target` at `speed_rad_s` (each axis slews at that speed).
  /// Allowed when homed, without e-stop or fault; retargets a move in progress.
  TableCommandResult move_to(const TableAngles& target, double speed_rad_s);
  /// Runs both axes to config().home at home_speed; sets homed on arrival. Clears homed at start.
  TableCommandResult home();
  /// Cancels a move or homing run and holds the current angles. Always accepted.
  void stop();
  /// Freezes both axes at once and latches the e-stop. Always accepted.
  void emergency_stop();
  /// Clears the e-stop and a latched fault; the table then holds where it is.
  TableCommandResult reset_faults();

  /// Advances the simulation by dt_s ≥ 0 seconds (negative or non-finite dt is ignored).
  void step(double dt_s);

  [[nodiscard]] TableStatus status() const noexcept;
  [[nodiscard]] const TableModelConfig& config() const noexcept { return config_; }

  /// Fault injection (simulator, tests). A jammed axis does not move; the controller detects
  /// that as a stall after stall_detect_s of commanded motion.
  void set_axis_jammed(TableAxis axis, bool jammed) noexcept;
  /// A tripped limit switch latches kLimitSwitch at the next step and blocks reset while tripped.
  void set_limit_switch_tripped(TableAxis axis, bool tripped) noexcept;

 private:
  struct Axis {
    double angle_rad{0.0};
    double target_rad{0.0};
    double rate_rad_s{0.0};
    double speed_rad_s{0.0};
    double lag_s{0.0};  ///< time the axis has not followed its commanded rate
    bool jammed{false};
    bool limit_tripped{false};
  };
  enum class Motion : std::uint8_t { kHolding, kMoving, kHoming };

  TableCommandResult reject(TableCommandResult why) noexcept;
  void freeze() noexcept;
  void latch_fault(TableFault fault, TableAxis axis) noexcept;
  void step_axis(Axis& axis, TableAxis which, double dt_s);
  Axis& axis(TableAxis a) noexcept { return a == TableAxis::kRoll ? roll_ : pitch_; }

  TableModelConfig config_;
  Axis roll_;
  Axis pitch_;
  Motion motion_{Motion::kHolding};
  double settled_s_{0.0};  ///< time both axes have been within tolerance during a run
  bool in_position_{false};
  bool homed_{false};
  bool estop_{false};
  TableFault fault_{TableFault::kNone};
  TableAxis fault_axis_{TableAxis::kRoll};
  TableCommandResult last_rejection_{TableCommandResult::kAccepted};
  std::uint32_t steps_{0};
};

}  // namespace redlab::rig
