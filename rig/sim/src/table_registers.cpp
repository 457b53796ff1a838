#include "redlab/rig/table_registers.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace redlab::rig::table_map {

namespace {

constexpr double kAngleLsb_rad = kAngleLsb_deg * kDegToRad;
constexpr double kSpeedLsb_rad_s = kSpeedLsb_deg_s * kDegToRad;

/// Rounds and saturates a finite value to [lo, hi]; NaN maps to 0.
template <typename Int>
Int round_saturate(double value, double lo, double hi) noexcept {
  if (std::isnan(value)) return Int{0};
  return static_cast<Int>(std::llround(std::clamp(value, lo, hi)));
}

std::uint16_t status_bits(const TableStatus& s) noexcept {
  std::uint16_t bits = 0;
  if (s.in_position) bits |= status_bit::kInPosition;
  if (s.moving) bits |= status_bit::kMoving;
  if (s.homed) bits |= status_bit::kHomed;
  if (s.estop) bits |= status_bit::kEStop;
  if (s.fault == TableFault::kLimitSwitch) bits |= status_bit::kLimitSwitch;
  if (s.fault == TableFault::kStall) bits |= status_bit::kStall;
  if (s.fault != TableFault::kNone) bits |= status_bit::kFault;
  if (s.homing) bits |= status_bit::kHoming;
  return bits;
}

/// Exception code for a refused model command.
std::uint8_t exception_for(TableCommandResult r) noexcept {
  switch (r) {
    case TableCommandResult::kAccepted: return 0;
    case TableCommandResult::kOutOfLimits:
    case TableCommandResult::kBadSpeed: return exception::kIllegalDataValue;
    case TableCommandResult::kNotHomed:
    case TableCommandResult::kEStopActive:
    case TableCommandResult::kFaultLatched:
    case TableCommandResult::kCauseStillPresent: return exception::kServerDeviceFailure;
  }
  return exception::kServerDeviceFailure;
}

bool covers(std::uint32_t begin, std::uint32_t end, std::uint16_t reg) noexcept {
  return reg >= begin && reg < end;
}

}  // namespace

std::int32_t angle_to_counts(double angle_rad) noexcept {
  return round_saturate<std::int32_t>(angle_rad / kAngleLsb_rad,
                                      std::numeric_limits<std::int32_t>::min(),
                                      std::numeric_limits<std::int32_t>::max());
}

double angle_from_counts(std::int32_t counts) noexcept { return counts * kAngleLsb_rad; }

std::uint16_t speed_to_counts(double speed_rad_s) noexcept {
  return round_saturate<std::uint16_t>(speed_rad_s / kSpeedLsb_rad_s, 0.0,
                                       std::numeric_limits<std::uint16_t>::max());
}

double speed_from_counts(std::uint16_t counts) noexcept { return counts * kSpeedLsb_rad_s; }

std::int16_t rate_to_counts(double rate_rad_s) noexcept {
  return round_saturate<std::int16_t>(rate_rad_s / kSpeedLsb_rad_s,
                                      std::numeric_limits<std::int16_t>::min(),
                                      std::numeric_limits<std::int16_t>::max());
}

double rate_from_counts(std::int16_t counts) noexcept { return counts * kSpeedLsb_rad_s; }

void put_int32(std::span<std::uint16_t> regs, std::size_t index, std::int32_t value) noexcept {
  const auto u = static_cast<std::uint32_t>(value);
  regs[index] = static_cast<std::uint16_t>(u >> 16U);
  regs[index + 1] = static_cast<std::uint16_t>(u & 0xFFFFU);
}

std::int32_t get_int32(std::span<const std::uint16_t> regs, std::size_t index) noexcept {
  const std::uint32_t u = (std::uint32_t{regs[index]} << 16U) | std::uint32_t{regs[index + 1]};
  return static_cast<std::int32_t>(u);
}

TableLimits published_limits(const TableLimits& limits) noexcept {
  // Inward to whole counts; the 1e-6-count allowance keeps a limit that is already a whole count
  // (e.g. 100° = 100000 m°, whose quotient may come out as 99999.9999999) where it is. The model's
  // limit checks allow kLimitSlack_rad, so n · lsb is accepted even when it rounds an ulp outside.
  constexpr double kCountSlack = 1e-6;
  const auto inward = [](const AxisLimits& l) {
    return AxisLimits{
        angle_from_counts(static_cast<std::int32_t>(std::ceil(l.min_rad / kAngleLsb_rad - kCountSlack))),
        angle_from_counts(static_cast<std::int32_t>(std::floor(l.max_rad / kAngleLsb_rad + kCountSlack)))};
  };
  TableLimits p;
  p.roll = inward(limits.roll);
  p.pitch = inward(limits.pitch);
  p.max_speed_rad_s = speed_from_counts(static_cast<std::uint16_t>(
      std::clamp(std::floor(limits.max_speed_rad_s / kSpeedLsb_rad_s + kCountSlack), 0.0, 65535.0)));
  return p;
}

void encode_inputs(const TableStatus& s, const TableLimits& limits,
                   std::span<std::uint16_t, input::kCount> regs) noexcept {
  const TableLimits p = published_limits(limits);
  std::fill(regs.begin(), regs.end(), std::uint16_t{0});
  regs[input::kMapVersion] = kMapVersion;
  regs[input::kStatus] = status_bits(s);
  regs[input::kFaultCode] = static_cast<std::uint16_t>(s.fault);
  regs[input::kFaultAxis] = static_cast<std::uint16_t>(
      s.fault == TableFault::kNone ? FaultAxis::kNone
                                   : (s.fault_axis == TableAxis::kRoll ? FaultAxis::kRoll : FaultAxis::kPitch));
  regs[input::kRejectReason] = static_cast<std::uint16_t>(s.last_rejection);
  regs[input::kHeartbeat] = static_cast<std::uint16_t>(s.steps & 0xFFFFU);
  put_int32(regs, input::kActualRoll, angle_to_counts(s.actual.roll_rad));
  put_int32(regs, input::kActualPitch, angle_to_counts(s.actual.pitch_rad));
  regs[input::kRollRate] = static_cast<std::uint16_t>(rate_to_counts(s.rate.roll_rad_s));
  regs[input::kPitchRate] = static_cast<std::uint16_t>(rate_to_counts(s.rate.pitch_rad_s));
  put_int32(regs, input::kActiveTargetRoll, angle_to_counts(s.target.roll_rad));
  put_int32(regs, input::kActiveTargetPitch, angle_to_counts(s.target.pitch_rad));
  put_int32(regs, input::kRollMin, angle_to_counts(p.roll.min_rad));
  put_int32(regs, input::kRollMax, angle_to_counts(p.roll.max_rad));
  put_int32(regs, input::kPitchMin, angle_to_counts(p.pitch.min_rad));
  put_int32(regs, input::kPitchMax, angle_to_counts(p.pitch.max_rad));
  regs[input::kMaxSpeed] = speed_to_counts(p.max_speed_rad_s);
}

TableStatus decode_status(std::span<const std::uint16_t, input::kStatusBlockCount> regs) noexcept {
  TableStatus s;
  const std::uint16_t bits = regs[input::kStatus];
  s.in_position = (bits & status_bit::kInPosition) != 0;
  s.moving = (bits & status_bit::kMoving) != 0;
  s.homed = (bits & status_bit::kHomed) != 0;
  s.estop = (bits & status_bit::kEStop) != 0;
  s.homing = (bits & status_bit::kHoming) != 0;
  const std::uint16_t fault = regs[input::kFaultCode];
  s.fault = fault <= static_cast<std::uint16_t>(TableFault::kStall) ? static_cast<TableFault>(fault)
                                                                      : TableFault::kNone;
  s.fault_axis = regs[input::kFaultAxis] == static_cast<std::uint16_t>(FaultAxis::kPitch)
                     ? TableAxis::kPitch
                     : TableAxis::kRoll;
  const std::uint16_t reason = regs[input::kRejectReason];
  s.last_rejection =
      reason <= static_cast<std::uint16_t>(TableCommandResult::kCauseStillPresent)
          ? static_cast<TableCommandResult>(reason)
          : TableCommandResult::kAccepted;
  s.steps = regs[input::kHeartbeat];
  s.actual = {angle_from_counts(get_int32(regs, input::kActualRoll)),
              angle_from_counts(get_int32(regs, input::kActualPitch))};
  s.rate = {rate_from_counts(static_cast<std::int16_t>(regs[input::kRollRate])),
            rate_from_counts(static_cast<std::int16_t>(regs[input::kPitchRate]))};
  s.target = {angle_from_counts(get_int32(regs, input::kActiveTargetRoll)),
              angle_from_counts(get_int32(regs, input::kActiveTargetPitch))};
  return s;
}

TableLimits decode_limits(std::span<const std::uint16_t, input::kCount> regs) noexcept {
  TableLimits l;
  l.roll = {angle_from_counts(get_int32(regs, input::kRollMin)),
            angle_from_counts(get_int32(regs, input::kRollMax))};
  l.pitch = {angle_from_counts(get_int32(regs, input::kPitchMin)),
             angle_from_counts(get_int32(regs, input::kPitchMax))};
  l.max_speed_rad_s = speed_from_counts(regs[input::kMaxSpeed]);
  return l;
}

void encode_move(const TableAngles& target, double speed_rad_s,
                 std::span<std::uint16_t, holding::kCount> regs) noexcept {
  put_int32(regs, holding::kTargetRoll, angle_to_counts(target.roll_rad));
  put_int32(regs, holding::kTargetPitch, angle_to_counts(target.pitch_rad));
  regs[holding::kSpeed] = speed_to_counts(speed_rad_s);
  regs[holding::kCommand] = static_cast<std::uint16_t>(Command::kMove);
}

TableRegisterFile::TableRegisterFile(TableModel& model)
    : model_(model), published_(published_limits(model.config().limits)) {
  const TableStatus s = model_.status();
  put_int32(holding_, holding::kTargetRoll, angle_to_counts(s.actual.roll_rad));
  put_int32(holding_, holding::kTargetPitch, angle_to_counts(s.actual.pitch_rad));
  holding_[holding::kSpeed] = speed_to_counts(published_.max_speed_rad_s);
  holding_[holding::kCommand] = static_cast<std::uint16_t>(Command::kNone);
}

std::uint8_t TableRegisterFile::read_holding(std::uint16_t address,
                                             std::span<std::uint16_t> out) const noexcept {
  if (out.empty() || std::size_t{address} + out.size() > holding::kCount) {
    return exception::kIllegalDataAddress;
  }
  std::copy_n(holding_ + address, out.size(), out.begin());
  return 0;
}

std::uint8_t TableRegisterFile::read_input(std::uint16_t address,
                                           std::span<std::uint16_t> out) const noexcept {
  if (out.empty() || std::size_t{address} + out.size() > input::kCount) {
    return exception::kIllegalDataAddress;
  }
  std::uint16_t image[input::kCount];
  encode_inputs(model_.status(), model_.config().limits, image);
  std::copy_n(image + address, out.size(), out.begin());
  return 0;
}

std::uint8_t TableRegisterFile::write(std::uint16_t address, std::span<const std::uint16_t> values) {
  const std::uint32_t begin = address;
  const std::uint32_t end = begin + static_cast<std::uint32_t>(values.size());
  if (values.empty() || end > holding::kCount) return exception::kIllegalDataAddress;
  // A 32-bit target must be written whole: no request may start or end inside a pair.
  for (const std::uint16_t pair : {holding::kTargetRoll, holding::kTargetPitch}) {
    if (covers(begin, end, pair) != covers(begin, end, static_cast<std::uint16_t>(pair + 1))) {
      return exception::kIllegalDataAddress;
    }
  }

  std::uint16_t staged[holding::kCount];
  std::copy_n(holding_, holding::kCount, staged);
  std::copy(values.begin(), values.end(), staged + begin);

  const TableAngles target{angle_from_counts(get_int32(staged, holding::kTargetRoll)),
                           angle_from_counts(get_int32(staged, holding::kTargetPitch))};
  if ((covers(begin, end, holding::kTargetRoll) && !published_.roll.contains(target.roll_rad)) ||
      (covers(begin, end, holding::kTargetPitch) && !published_.pitch.contains(target.pitch_rad))) {
    return exception::kIllegalDataValue;
  }
  const std::uint16_t speed = staged[holding::kSpeed];
  if (covers(begin, end, holding::kSpeed) &&
      (speed == 0 || speed > speed_to_counts(published_.max_speed_rad_s))) {
    return exception::kIllegalDataValue;
  }
  const bool has_command = covers(begin, end, holding::kCommand);
  const std::uint16_t command = staged[holding::kCommand];
  if (has_command && command > static_cast<std::uint16_t>(Command::kResetFaults)) {
    return exception::kIllegalDataValue;
  }

  // Valid: store the words, keeping the command register's last accepted value until it runs.
  const std::uint16_t previous_command = holding_[holding::kCommand];
  std::copy_n(staged, holding::kCount, holding_);
  holding_[holding::kCommand] = previous_command;
  if (!has_command) return 0;

  TableCommandResult result = TableCommandResult::kAccepted;
  switch (static_cast<Command>(command)) {
    case Command::kNone: break;
    case Command::kMove: result = model_.move_to(target, speed_from_counts(speed)); break;
    case Command::kHome: result = model_.home(); break;
    case Command::kStop: model_.stop(); break;
    case Command::kEStop: model_.emergency_stop(); break;
    case Command::kResetFaults: result = model_.reset_faults(); break;
  }
  if (result == TableCommandResult::kAccepted) holding_[holding::kCommand] = command;
  return exception_for(result);
}

}  // namespace redlab::rig::table_map
