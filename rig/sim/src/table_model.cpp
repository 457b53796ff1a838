#include "redlab/rig/table_model.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace redlab::rig {

namespace {
/// An axis that moves at less than this fraction of its commanded rate is not following: the
/// stall timer runs. 0.1 leaves room for steps up to ~10 τ long (whose average rate in the
/// exponential phase is (1 − e^(−dt/τ))·τ/dt of the initial one) without false alarms.
constexpr double kStallRateFraction = 0.1;

[[noreturn]] void bad_config(const char* field, double value, const char* need) {
  std::ostringstream os;
  os << "tilt table model: " << field << " = " << value << " is invalid: " << need;
  throw std::invalid_argument(os.str());
}

void check_axis_limits(const char* name, const AxisLimits& l) {
  if (!std::isfinite(l.min_rad) || !std::isfinite(l.max_rad) || !(l.min_rad < l.max_rad)) {
    std::ostringstream os;
    os << "tilt table model: " << name << " limits [" << l.min_rad * kRadToDeg << "°, "
       << l.max_rad * kRadToDeg << "°] are invalid: need finite min < max";
    throw std::invalid_argument(os.str());
  }
}
}  // namespace

const char* to_string(TableAxis axis) noexcept {
  return axis == TableAxis::kRoll ? "roll" : "pitch";
}

const char* to_string(TableFault fault) noexcept {
  switch (fault) {
    case TableFault::kNone: return "none";
    case TableFault::kLimitSwitch: return "limit-switch";
    case TableFault::kStall: return "stall";
  }
  return "unknown";
}

const char* to_string(TableCommandResult result) noexcept {
  switch (result) {
    case TableCommandResult::kAccepted: return "accepted";
    case TableCommandResult::kNotHomed: return "refused: the table is not homed (home it first)";
    case TableCommandResult::kEStopActive:
      return "refused: the emergency stop is latched (clear the cause, then reset faults)";
    case TableCommandResult::kFaultLatched:
      return "refused: a fault is latched (read the fault code, fix the cause, then reset faults)";
    case TableCommandResult::kOutOfLimits: return "refused: target outside the axis limits";
    case TableCommandResult::kBadSpeed: return "refused: speed not in (0, max speed]";
    case TableCommandResult::kCauseStillPresent:
      return "refused: the fault's cause is still present (a limit switch is still tripped)";
  }
  return "unknown command result";
}

TableCommandResult TableLimits::check(const TableAngles& target, double speed_rad_s) const noexcept {
  if (!roll.contains(target.roll_rad) || !pitch.contains(target.pitch_rad)) {
    return TableCommandResult::kOutOfLimits;  // also catches NaN: contains() is false for it
  }
  if (!(speed_rad_s > 0.0) || !(speed_rad_s <= max_speed_rad_s + kLimitSlack_rad)) {
    return TableCommandResult::kBadSpeed;
  }
  return TableCommandResult::kAccepted;
}

void TableModelConfig::validate() const {
  check_axis_limits("roll", limits.roll);
  check_axis_limits("pitch", limits.pitch);
  if (!(limits.max_speed_rad_s > 0.0) || !std::isfinite(limits.max_speed_rad_s)) {
    bad_config("limits.max_speed_rad_s", limits.max_speed_rad_s, "need a finite value > 0");
  }
  if (!(home_speed_rad_s > 0.0) || !(home_speed_rad_s <= limits.max_speed_rad_s)) {
    bad_config("home_speed_rad_s", home_speed_rad_s, "need 0 < home speed <= max speed");
  }
  if (limits.check(home, limits.max_speed_rad_s) != TableCommandResult::kAccepted) {
    bad_config("home.roll_rad", home.roll_rad, "home angles must lie within the limits");
  }
  if (limits.check(initial, limits.max_speed_rad_s) != TableCommandResult::kAccepted) {
    bad_config("initial.roll_rad", initial.roll_rad, "initial angles must lie within the limits");
  }
  if (!(settle_time_constant_s > 0.0) || !std::isfinite(settle_time_constant_s)) {
    bad_config("settle_time_constant_s", settle_time_constant_s, "need a finite value > 0");
  }
  if (!(settle_tolerance_rad > 0.0) || !std::isfinite(settle_tolerance_rad)) {
    bad_config("settle_tolerance_rad", settle_tolerance_rad, "need a finite value > 0");
  }
  if (!(in_position_dwell_s >= 0.0) || !std::isfinite(in_position_dwell_s)) {
    bad_config("in_position_dwell_s", in_position_dwell_s, "need a finite value >= 0");
  }
  if (!(stall_detect_s > 0.0) || !std::isfinite(stall_detect_s)) {
    bad_config("stall_detect_s", stall_detect_s, "need a finite value > 0");
  }
}

TableModel::TableModel(TableModelConfig config) : config_(config) {
  config_.validate();
  roll_.angle_rad = roll_.target_rad = config_.initial.roll_rad;
  pitch_.angle_rad = pitch_.target_rad = config_.initial.pitch_rad;
  roll_.speed_rad_s = pitch_.speed_rad_s = config_.limits.max_speed_rad_s;
  homed_ = config_.start_homed;
}

TableCommandResult TableModel::reject(TableCommandResult why) noexcept {
  last_rejection_ = why;
  return why;
}

TableCommandResult TableModel::move_to(const TableAngles& target, double speed_rad_s) {
  if (const auto r = config_.limits.check(target, speed_rad_s); r != TableCommandResult::kAccepted) {
    return reject(r);
  }
  if (estop_) return reject(TableCommandResult::kEStopActive);
  if (fault_ != TableFault::kNone) return reject(TableCommandResult::kFaultLatched);
  if (!homed_) return reject(TableCommandResult::kNotHomed);
  roll_.target_rad = target.roll_rad;
  pitch_.target_rad = target.pitch_rad;
  roll_.speed_rad_s = pitch_.speed_rad_s = speed_rad_s;
  roll_.lag_s = pitch_.lag_s = 0.0;
  motion_ = Motion::kMoving;
  in_position_ = false;
  settled_s_ = 0.0;
  return TableCommandResult::kAccepted;
}

TableCommandResult TableModel::home() {
  if (estop_) return reject(TableCommandResult::kEStopActive);
  if (fault_ != TableFault::kNone) return reject(TableCommandResult::kFaultLatched);
  homed_ = false;
  roll_.target_rad = config_.home.roll_rad;
  pitch_.target_rad = config_.home.pitch_rad;
  roll_.speed_rad_s = pitch_.speed_rad_s = config_.home_speed_rad_s;
  roll_.lag_s = pitch_.lag_s = 0.0;
  motion_ = Motion::kHoming;
  in_position_ = false;
  settled_s_ = 0.0;
  return TableCommandResult::kAccepted;
}

void TableModel::freeze() noexcept {
  for (Axis* a : {&roll_, &pitch_}) {
    a->target_rad = a->angle_rad;
    a->rate_rad_s = 0.0;
    a->lag_s = 0.0;
  }
  motion_ = Motion::kHolding;
  settled_s_ = 0.0;
  in_position_ = false;
}

void TableModel::stop() {
  if (motion_ != Motion::kHolding) freeze();
}

void TableModel::emergency_stop() {
  estop_ = true;
  freeze();
}

void TableModel::latch_fault(TableFault fault, TableAxis axis_id) noexcept {
  fault_ = fault;
  fault_axis_ = axis_id;
  if (fault == TableFault::kStall) homed_ = false;
  freeze();
}

TableCommandResult TableModel::reset_faults() {
  if (roll_.limit_tripped || pitch_.limit_tripped) {
    return reject(TableCommandResult::kCauseStillPresent);
  }
  estop_ = false;
  fault_ = TableFault::kNone;
  return TableCommandResult::kAccepted;
}

void TableModel::set_axis_jammed(TableAxis a, bool jammed) noexcept { axis(a).jammed = jammed; }

void TableModel::set_limit_switch_tripped(TableAxis a, bool tripped) noexcept {
  axis(a).limit_tripped = tripped;
}

void TableModel::step_axis(Axis& ax, TableAxis which, double dt_s) {
  const double tau = config_.settle_time_constant_s;
  const double before = ax.angle_rad;
  const double error = ax.target_rad - ax.angle_rad;
  const double commanded_rate = std::clamp(error / tau, -ax.speed_rad_s, ax.speed_rad_s);
  if (!ax.jammed) {
    // Exact solution of dangle/dt = clamp(e/τ, ±v) over dt: slew until |e| = v·τ, then decay.
    double remaining_error = std::abs(error);
    double remaining_time = dt_s;
    const double boundary = ax.speed_rad_s * tau;
    if (remaining_error > boundary) {
      const double slew_time = (remaining_error - boundary) / ax.speed_rad_s;
      if (remaining_time <= slew_time) {
        remaining_error -= ax.speed_rad_s * remaining_time;
        remaining_time = 0.0;
      } else {
        remaining_error = boundary;
        remaining_time -= slew_time;
      }
    }
    if (remaining_time > 0.0) remaining_error *= std::exp(-remaining_time / tau);
    ax.angle_rad = ax.target_rad - std::copysign(remaining_error, error);
  }
  ax.rate_rad_s = (ax.angle_rad - before) / dt_s;

  const bool driving = motion_ != Motion::kHolding && std::abs(error) > config_.settle_tolerance_rad;
  if (driving && std::abs(ax.rate_rad_s) < kStallRateFraction * std::abs(commanded_rate)) {
    ax.lag_s += dt_s;
  } else {
    ax.lag_s = 0.0;
  }
  if (ax.lag_s >= config_.stall_detect_s) latch_fault(TableFault::kStall, which);
}

void TableModel::step(double dt_s) {
  if (!(dt_s > 0.0) || !std::isfinite(dt_s)) return;
  ++steps_;
  if (fault_ == TableFault::kNone) {
    if (roll_.limit_tripped) {
      latch_fault(TableFault::kLimitSwitch, TableAxis::kRoll);
    } else if (pitch_.limit_tripped) {
      latch_fault(TableFault::kLimitSwitch, TableAxis::kPitch);
    }
  }
  if (estop_ || fault_ != TableFault::kNone) {
    roll_.rate_rad_s = pitch_.rate_rad_s = 0.0;  // frozen: brakes on
    return;
  }
  step_axis(roll_, TableAxis::kRoll, dt_s);
  if (fault_ == TableFault::kNone) step_axis(pitch_, TableAxis::kPitch, dt_s);
  if (motion_ == Motion::kHolding) return;

  const double tol = config_.settle_tolerance_rad;
  const bool within = std::abs(roll_.target_rad - roll_.angle_rad) <= tol &&
                      std::abs(pitch_.target_rad - pitch_.angle_rad) <= tol;
  settled_s_ = within ? settled_s_ + dt_s : 0.0;
  if (within && settled_s_ >= config_.in_position_dwell_s) {
    if (motion_ == Motion::kHoming) homed_ = true;
    motion_ = Motion::kHolding;
    in_position_ = true;
  }
}

TableStatus TableModel::status() const noexcept {
  TableStatus s;
  s.actual = {roll_.angle_rad, pitch_.angle_rad};
  s.rate = {roll_.rate_rad_s, pitch_.rate_rad_s};
  s.target = {roll_.target_rad, pitch_.target_rad};
  s.in_position = in_position_;
  s.moving = motion_ != Motion::kHolding;
  s.homing = motion_ == Motion::kHoming;
  s.homed = homed_;
  s.estop = estop_;
  s.fault = fault_;
  s.fault_axis = fault_axis_;
  s.last_rejection = last_rejection_;
  s.steps = steps_;
  return s;
}

}  // namespace redlab::rig
