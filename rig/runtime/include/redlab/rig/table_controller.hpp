#pragma once
/// Drives a tilt table (real or simulated) over Modbus TCP or RTU with the register map of
/// rig/docs/tilt-table-modbus.md: move to (roll, pitch), wait until in position, home, stop,
/// emergency stop, reset faults, poll the status.
///
/// Promises:
///   - Every call is bounded: one Modbus request takes at most request_timeout; a wait takes at
///     most its own timeout plus one request_timeout. Nothing blocks indefinitely, so a GUI can
///     run the controller on a worker thread and never freeze waiting for it.
///   - A target is checked against the limits the device publishes (read at connect()) BEFORE
///     anything is sent; the error names the axis, the value and the limit.
///   - Errors say what happened and what to do; a lost link names the endpoint.
///
/// Threading: the controller owns one daq::ModbusClient, which belongs to the thread that called
/// connect(); make every later call from that thread (calls from another thread fail with
/// TableError::kLink, they never race on the libmodbus context).

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>

#include "redlab/daq/modbus_client.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/table_kinematics.hpp"
#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

enum class TableError : std::uint8_t {
  kNone = 0,
  kLink,          ///< not connected, connection lost, or call from the wrong thread
  kTimeout,       ///< no reply in time, or the wait ran out before the table arrived
  kOutOfLimits,   ///< target outside the published limits (checked before sending, or exception 0x03)
  kBadSpeed,      ///< speed outside (0, max speed]
  kRefused,       ///< the device refused the command in its state (exception 0x04; see message)
  kEStop,         ///< the emergency stop is latched
  kFault,         ///< a fault is latched (limit switch, stall)
  kInterrupted,   ///< the move was stopped before it reached its target
  kProtocol,      ///< the device does not speak register map version 1 or answered unexpectedly
};
/// "none", "link", "timeout", "out-of-limits", "bad-speed", "refused", "e-stop", "fault",
/// "interrupted", "protocol".
const char* to_string(TableError error) noexcept;

/// Outcome of a controller call. message is empty on success.
struct TableResult {
  TableError error{TableError::kNone};
  std::string message;
  [[nodiscard]] bool ok() const noexcept { return error == TableError::kNone; }
};

struct TableControllerConfig {
  daq::ModbusConfig link{};  ///< endpoint, unit id, byte timeout, reconnection backoff
  std::chrono::milliseconds request_timeout{300};  ///< bound on one Modbus request
  std::chrono::milliseconds poll_period{50};       ///< status polling interval while waiting
  double default_speed_rad_s{10.0 * kDegToRad};    ///< speed of move_to without one (rad/s)
};

class TableController {
 public:
  explicit TableController(TableControllerConfig config);

  /// Connects, checks the register map version and reads the device's limits.
  TableResult connect();
  /// Closes the link. Idempotent.
  void disconnect() noexcept;

  /// Checks `target` (and the speed) against the device's limits, then sends one request that
  /// stages the target and issues MOVE. Returns once the device accepted or refused; does not wait
  /// for the motion (see wait_in_position). A kTimeout here means the outcome is unknown.
  TableResult move_to(const TableAngles& target, std::optional<double> speed_rad_s = std::nullopt);
  /// Polls until the last move or homing run is in position, or until `timeout`. Fails early with
  /// kEStop, kFault, kInterrupted (stopped) or kLink, whichever happens first.
  TableResult wait_in_position(std::chrono::milliseconds timeout);
  /// move_to, then wait_in_position(timeout).
  TableResult move_and_wait(const TableAngles& target, std::chrono::milliseconds timeout,
                            std::optional<double> speed_rad_s = std::nullopt);
  /// Starts a homing run (wait for it with wait_in_position; status().homed tells the result).
  TableResult home();
  /// Cancels a move or homing run; the table holds where it is.
  TableResult stop();
  /// Latches the emergency stop: the axes freeze and moves are refused until reset_faults().
  TableResult emergency_stop();
  /// Clears the e-stop and latched faults (refused while a limit switch is still tripped).
  TableResult reset_faults();

  /// Reads the status (one request). On failure `out` is left unchanged.
  TableResult poll_status(TableStatus& out);

  /// The limits read at connect(); nullopt before a successful connect().
  [[nodiscard]] const std::optional<TableLimits>& limits() const noexcept { return limits_; }
  /// Checks a target and speed against limits(), as move_to() does, without sending anything.
  [[nodiscard]] TableResult check_target(const TableAngles& target, double speed_rad_s) const;
  [[nodiscard]] const daq::ModbusClient& link() const noexcept { return client_; }

 private:
  TableResult command(std::uint16_t code, const char* what);
  TableResult from_io(daq::IoStatus status, const char* what);
  TableResult explain_refusal(const char* what);

  TableControllerConfig config_;
  daq::ModbusClient client_;
  std::optional<TableLimits> limits_;
};

/// The controller configuration for the rig's table (request timeout and polling as defaults).
TableControllerConfig table_controller_config(const RigTable& table);

/// Checks a target and speed (rad, rad/s) against the rig's software limits, if the file has
/// any. Returns kOutOfLimits / kBadSpeed with a message naming the axis, the value in degrees,
/// the limit and `rig_name`; kNone when allowed (or when the rig sets no limits).
TableResult check_rig_limits(const RigTable& table, const std::string& rig_name,
                             const TableAngles& target, double speed_rad_s);

}  // namespace redlab::rig
