#include "redlab/rig/table_controller.hpp"

#include "redlab/estimators/number_text.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <string>
#include <thread>

#include "redlab/rig/table_registers.hpp"

namespace redlab::rig {

namespace {

using Clock = std::chrono::steady_clock;
namespace reg = table_map;

std::string deg(double rad) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f°", rad * kRadToDeg);
  return buf;
}

std::string deg_s(double rad_s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f°/s", rad_s * kRadToDeg);
  return buf;
}

TableResult fail(TableError error, std::string message) { return {error, std::move(message)}; }

/// The angle the device will actually receive (rounded to a register count).
double as_sent(double angle_rad) { return reg::angle_from_counts(reg::angle_to_counts(angle_rad)); }

}  // namespace

const char* to_string(TableError error) noexcept {
  switch (error) {
    case TableError::kNone: return "none";
    case TableError::kLink: return "link";
    case TableError::kTimeout: return "timeout";
    case TableError::kOutOfLimits: return "out-of-limits";
    case TableError::kBadSpeed: return "bad-speed";
    case TableError::kRefused: return "refused";
    case TableError::kEStop: return "e-stop";
    case TableError::kFault: return "fault";
    case TableError::kInterrupted: return "interrupted";
    case TableError::kProtocol: return "protocol";
  }
  return "unknown";
}

TableController::TableController(TableControllerConfig config)
    : config_(std::move(config)), client_(config_.link) {}

TableResult TableController::connect() {
  client_.close();
  limits_.reset();
  if (daq::Error e = client_.open(); !e.ok()) return fail(TableError::kLink, "tilt table: " + e.message);
  if (daq::Error e = client_.start(); !e.ok()) return fail(TableError::kLink, "tilt table: " + e.message);
  std::array<std::uint16_t, reg::input::kCount> image{};
  if (TableResult r = from_io(client_.read_input_registers(0, image, config_.request_timeout),
                              "reading the register map");
      !r.ok()) {
    return r;
  }
  if (image[reg::input::kMapVersion] != reg::kMapVersion) {
    return fail(TableError::kProtocol,
                "tilt table at " + client_.device() + " reports register map version " +
                    std::to_string(image[reg::input::kMapVersion]) + ", RedLab speaks version " +
                    std::to_string(reg::kMapVersion) + ". Check that this is a RedLab tilt table.");
  }
  limits_ = reg::decode_limits(image);
  return {};
}

void TableController::disconnect() noexcept {
  client_.close();
  limits_.reset();
}

TableResult TableController::from_io(daq::IoStatus status, const char* what) {
  switch (status) {
    case daq::IoStatus::kOk: return {};
    case daq::IoStatus::kTimeout:
    case daq::IoStatus::kWouldBlock:
      return fail(TableError::kTimeout, std::string{"tilt table: "} + what + ": " + client_.last_error().message);
    case daq::IoStatus::kDisconnected:
      return fail(TableError::kLink, std::string{"tilt table: "} + what + ": " + client_.last_error().message);
    case daq::IoStatus::kError: break;
  }
  const std::uint8_t ex = client_.last_exception();
  if (ex == reg::exception::kIllegalDataValue) {
    return fail(TableError::kOutOfLimits, std::string{"tilt table: "} + what +
                                              ": the device refused a value (exception 0x03: "
                                              "outside its limits or range). " +
                                              client_.last_error().message);
  }
  if (ex == reg::exception::kServerDeviceFailure) return explain_refusal(what);
  if (ex != 0) {
    return fail(TableError::kProtocol, std::string{"tilt table: "} + what + ": " + client_.last_error().message);
  }
  return fail(TableError::kLink, std::string{"tilt table: "} + what + ": " + client_.last_error().message);
}

TableResult TableController::explain_refusal(const char* what) {
  TableStatus s;
  std::string why = "the device refused the command in its current state (exception 0x04)";
  TableError error = TableError::kRefused;
  std::array<std::uint16_t, reg::input::kStatusBlockCount> block{};
  if (client_.read_input_registers(0, block, config_.request_timeout) == daq::IoStatus::kOk) {
    s = reg::decode_status(block);
    why = std::string{"the device "} + to_string(s.last_rejection);
    if (s.last_rejection == TableCommandResult::kEStopActive) error = TableError::kEStop;
    if (s.last_rejection == TableCommandResult::kFaultLatched) error = TableError::kFault;
    if (s.fault != TableFault::kNone) {
      why += std::string{"; latched fault: "} + to_string(s.fault) + " on " + to_string(s.fault_axis);
    }
  }
  return fail(error, std::string{"tilt table: "} + what + ": " + why + ".");
}

TableResult TableController::check_target(const TableAngles& target, double speed_rad_s) const {
  if (!limits_) {
    return fail(TableError::kLink, "tilt table: limits unknown: connect() to " + client_.device() +
                                       " first; nothing was sent.");
  }
  const TableLimits& l = *limits_;
  const struct {
    const char* name;
    double value;
    const AxisLimits& range;
  } axes[] = {{"roll", as_sent(target.roll_rad), l.roll}, {"pitch", as_sent(target.pitch_rad), l.pitch}};
  for (const auto& a : axes) {
    if (!a.range.contains(a.value)) {
      return fail(TableError::kOutOfLimits,
                  std::string{"tilt table: "} + a.name + " target " + deg(a.value) +
                      " is outside the table's " + a.name + " limits [" + deg(a.range.min_rad) +
                      ", " + deg(a.range.max_rad) + "]; nothing was sent.");
    }
  }
  const double speed = reg::speed_from_counts(reg::speed_to_counts(speed_rad_s));
  if (!(speed_rad_s > 0.0) || !(speed > 0.0) || !(speed <= l.max_speed_rad_s + kLimitSlack_rad)) {
    return fail(TableError::kBadSpeed, "tilt table: speed " + deg_s(speed_rad_s) +
                                           " is outside (0, " + deg_s(l.max_speed_rad_s) +
                                           "]; nothing was sent.");
  }
  return {};
}

TableResult TableController::move_to(const TableAngles& target, std::optional<double> speed_rad_s) {
  const double speed = speed_rad_s.value_or(
      limits_ ? std::min(config_.default_speed_rad_s, limits_->max_speed_rad_s) : config_.default_speed_rad_s);
  if (TableResult r = check_target(target, speed); !r.ok()) return r;
  std::array<std::uint16_t, reg::holding::kCount> block{};
  reg::encode_move(target, speed, block);
  return from_io(client_.write_registers(reg::holding::kTargetRoll, block, config_.request_timeout),
                 "move");
}

TableResult TableController::command(std::uint16_t code, const char* what) {
  return from_io(client_.write_register(reg::holding::kCommand, code, config_.request_timeout), what);
}

TableResult TableController::home() { return command(static_cast<std::uint16_t>(reg::Command::kHome), "home"); }

TableResult TableController::stop() { return command(static_cast<std::uint16_t>(reg::Command::kStop), "stop"); }

TableResult TableController::emergency_stop() {
  return command(static_cast<std::uint16_t>(reg::Command::kEStop), "emergency stop");
}

TableResult TableController::reset_faults() {
  return command(static_cast<std::uint16_t>(reg::Command::kResetFaults), "reset faults");
}

TableResult TableController::poll_status(TableStatus& out) {
  std::array<std::uint16_t, reg::input::kStatusBlockCount> block{};
  if (TableResult r = from_io(client_.read_input_registers(0, block, config_.request_timeout),
                              "reading the status");
      !r.ok()) {
    return r;
  }
  out = reg::decode_status(block);
  return {};
}

TableResult TableController::wait_in_position(std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + timeout;
  TableResult last;
  for (;;) {
    TableStatus s;
    last = poll_status(s);
    if (last.ok()) {
      if (s.estop) {
        return fail(TableError::kEStop, "tilt table: the emergency stop is latched; the table stopped at roll " +
                                            deg(s.actual.roll_rad) + ", pitch " + deg(s.actual.pitch_rad) +
                                            ". Clear the cause, then reset faults.");
      }
      if (s.fault != TableFault::kNone) {
        return fail(TableError::kFault, std::string{"tilt table: fault "} + to_string(s.fault) + " on the " +
                                            to_string(s.fault_axis) +
                                            " axis; motion stopped. Fix the cause, then reset faults" +
                                            (s.homed ? "." : " and home the table."));
      }
      if (s.in_position && !s.moving) return {};
      if (!s.moving) {
        return fail(TableError::kInterrupted, "tilt table: the move was stopped at roll " +
                                                  deg(s.actual.roll_rad) + ", pitch " +
                                                  deg(s.actual.pitch_rad) + " before reaching its target.");
      }
    } else if (last.error == TableError::kLink) {
      return last;
    }
    const auto now = Clock::now();
    if (now >= deadline) {
      return fail(TableError::kTimeout,
                  "tilt table: not in position after " + std::to_string(timeout.count()) + " ms" +
                      (last.ok() ? std::string{"; the table is still moving."} : "; " + last.message));
    }
    std::this_thread::sleep_for(std::min<Clock::duration>(config_.poll_period, deadline - now));
  }
}

TableResult TableController::move_and_wait(const TableAngles& target, std::chrono::milliseconds timeout,
                                           std::optional<double> speed_rad_s) {
  if (TableResult r = move_to(target, speed_rad_s); !r.ok()) return r;
  return wait_in_position(timeout);
}

namespace {
/// Degrees for a message: the radian value converted back, rounded to 1e-9° so that a limit
/// written as 30 in the file reads 30, not 29.999999999999996.
std::string limit_degrees_text(double v_deg) { return estimators::number_text(std::round(v_deg * 1e9) / 1e9); }
}  // namespace

TableControllerConfig table_controller_config(const RigTable& table) {
  TableControllerConfig config;
  config.link = table.link;
  return config;
}

TableResult check_rig_limits(const RigTable& table, const std::string& rig_name, const TableAngles& target,
                             double speed_rad_s) {
  if (!table.limits) {
    return {};
  }
  const TableLimits& lim = *table.limits;
  const auto axis = [&](const char* which, const AxisLimits& a, double v) -> TableResult {
    if (a.contains(v)) {
      return {};
    }
    return {TableError::kOutOfLimits,
            std::string(which) + " " + limit_degrees_text(v * kRadToDeg) + "° is outside the limits of rig '" + rig_name +
                "' [" + limit_degrees_text(a.min_rad * kRadToDeg) + "°, " + limit_degrees_text(a.max_rad * kRadToDeg) +
                "°] ([table.limits] in the rig file); choose a target inside them"};
  };
  if (TableResult r = axis("roll", lim.roll, target.roll_rad); !r.ok()) {
    return r;
  }
  if (TableResult r = axis("pitch", lim.pitch, target.pitch_rad); !r.ok()) {
    return r;
  }
  if (!(speed_rad_s > 0.0) || speed_rad_s > lim.max_speed_rad_s + kLimitSlack_rad) {
    return {TableError::kBadSpeed, "speed " + limit_degrees_text(speed_rad_s * kRadToDeg) + "°/s is outside (0, " +
                                       limit_degrees_text(lim.max_speed_rad_s * kRadToDeg) + "°/s], the speed limit of rig '" +
                                       rig_name + "' ([table.limits] max_speed_deg_s); give a lower --speed"};
  }
  return {};
}

}  // namespace redlab::rig
