#pragma once
/// The tilt table's Modbus register map, version 1 (specified in rig/docs/tilt-table-modbus.md),
/// as constants, fixed-point conversions, and the register-level behaviour of the device
/// (TableRegisterFile) with no transport attached. The server (table_server.hpp) puts this on
/// Modbus TCP/RTU; the controller (table_controller.hpp) encodes requests and decodes replies
/// with the same functions, so the two sides cannot drift apart.
///
/// Encoding: angles are signed 32-bit integers in 0.001° (millidegrees) spread over two
/// consecutive registers, HIGH word first (big-endian word order, "ABCD"; mbpoll -B). Speeds are
/// unsigned 16-bit in 0.01°/s, axis rates signed 16-bit in 0.01°/s. Addresses below are 0-based
/// protocol addresses (the PDU value), not 3xxxx/4xxxx reference numbers.

#include <cstddef>
#include <cstdint>
#include <span>

#include "redlab/rig/table_model.hpp"

namespace redlab::rig::table_map {

inline constexpr std::uint16_t kMapVersion = 1;
inline constexpr int kDefaultUnitId = 1;
inline constexpr std::uint16_t kDefaultTcpPort = 1502;

/// Fixed-point steps.
inline constexpr double kAngleLsb_deg = 0.001;   ///< one count of an angle register (°)
inline constexpr double kSpeedLsb_deg_s = 0.01;  ///< one count of a speed/rate register (°/s)

/// Holding registers (FC 0x03 read, 0x06/0x10 write).
namespace holding {
inline constexpr std::uint16_t kTargetRoll = 0x0000;   ///< int32 m°, 2 registers
inline constexpr std::uint16_t kTargetPitch = 0x0002;  ///< int32 m°, 2 registers
inline constexpr std::uint16_t kSpeed = 0x0004;        ///< uint16 0.01°/s, 1 … max speed
inline constexpr std::uint16_t kCommand = 0x0005;      ///< Command code; reads the last accepted
inline constexpr std::uint16_t kCount = 6;
}  // namespace holding

/// Input registers (FC 0x04 read).
namespace input {
inline constexpr std::uint16_t kMapVersion = 0x0000;    ///< = table_map::kMapVersion
inline constexpr std::uint16_t kStatus = 0x0001;        ///< status_bit flags
inline constexpr std::uint16_t kFaultCode = 0x0002;     ///< TableFault
inline constexpr std::uint16_t kFaultAxis = 0x0003;     ///< FaultAxis
inline constexpr std::uint16_t kRejectReason = 0x0004;  ///< TableCommandResult of the last refusal
inline constexpr std::uint16_t kHeartbeat = 0x0005;     ///< model steps, +1 per server tick, wraps
inline constexpr std::uint16_t kActualRoll = 0x0006;    ///< int32 m°
inline constexpr std::uint16_t kActualPitch = 0x0008;   ///< int32 m°
inline constexpr std::uint16_t kRollRate = 0x000A;      ///< int16 0.01°/s
inline constexpr std::uint16_t kPitchRate = 0x000B;     ///< int16 0.01°/s
inline constexpr std::uint16_t kActiveTargetRoll = 0x000C;   ///< int32 m°, target being held
inline constexpr std::uint16_t kActiveTargetPitch = 0x000E;  ///< int32 m°
inline constexpr std::uint16_t kRollMin = 0x0010;       ///< int32 m°, soft limit
inline constexpr std::uint16_t kRollMax = 0x0012;       ///< int32 m°
inline constexpr std::uint16_t kPitchMin = 0x0014;      ///< int32 m°
inline constexpr std::uint16_t kPitchMax = 0x0016;      ///< int32 m°
inline constexpr std::uint16_t kMaxSpeed = 0x0018;      ///< uint16 0.01°/s
inline constexpr std::uint16_t kCount = 0x0019;
/// Registers 0x0000 … 0x000F: everything a status poll needs, in one read.
inline constexpr std::uint16_t kStatusBlockCount = 0x0010;
}  // namespace input

/// Values of holding register kCommand.
enum class Command : std::uint16_t {
  kNone = 0,         ///< no action
  kMove = 1,         ///< move to the staged targets at the staged speed
  kHome = 2,         ///< homing run
  kStop = 3,         ///< cancel a move/home, hold position
  kEStop = 4,        ///< emergency stop (latched)
  kResetFaults = 5,  ///< clear e-stop and latched faults
};

/// Bits of input register kStatus.
namespace status_bit {
inline constexpr std::uint16_t kInPosition = 1U << 0;
inline constexpr std::uint16_t kMoving = 1U << 1;
inline constexpr std::uint16_t kHomed = 1U << 2;
inline constexpr std::uint16_t kEStop = 1U << 3;
inline constexpr std::uint16_t kLimitSwitch = 1U << 4;
inline constexpr std::uint16_t kStall = 1U << 5;
inline constexpr std::uint16_t kFault = 1U << 6;   ///< any latched fault (limit switch or stall)
inline constexpr std::uint16_t kHoming = 1U << 7;
}  // namespace status_bit

/// Values of input register kFaultAxis.
enum class FaultAxis : std::uint16_t { kNone = 0, kRoll = 1, kPitch = 2 };

/// Modbus exception codes the device answers with.
namespace exception {
inline constexpr std::uint8_t kIllegalFunction = 0x01;     ///< function code not supported
inline constexpr std::uint8_t kIllegalDataAddress = 0x02;  ///< address/count outside the map, or half an int32
inline constexpr std::uint8_t kIllegalDataValue = 0x03;    ///< value out of range (limits, speed, command)
inline constexpr std::uint8_t kServerDeviceFailure = 0x04; ///< command refused in the current state
inline constexpr std::uint8_t kGatewayTargetFailed = 0x0B; ///< TCP request for another unit id
}  // namespace exception

/// Angle (rad) → register value, rounded to the nearest m° and saturated to int32.
std::int32_t angle_to_counts(double angle_rad) noexcept;
/// Register value → angle (rad).
double angle_from_counts(std::int32_t counts) noexcept;
/// Speed (rad/s) → register value, rounded to 0.01°/s, saturated to [0, 65535].
std::uint16_t speed_to_counts(double speed_rad_s) noexcept;
double speed_from_counts(std::uint16_t counts) noexcept;
/// Axis rate (rad/s) → register value, rounded to 0.01°/s, saturated to int16.
std::int16_t rate_to_counts(double rate_rad_s) noexcept;
double rate_from_counts(std::int16_t counts) noexcept;

/// An int32 at regs[index] (high word) and regs[index + 1] (low word).
void put_int32(std::span<std::uint16_t> regs, std::size_t index, std::int32_t value) noexcept;
std::int32_t get_int32(std::span<const std::uint16_t> regs, std::size_t index) noexcept;

/// The limits as published: each rounded INWARD to a whole m° (and the speed down to 0.01°/s), so
/// that every register value inside the published range is accepted by the device.
TableLimits published_limits(const TableLimits& limits) noexcept;

/// Fills all input::kCount input registers from a status and the device's limits.
void encode_inputs(const TableStatus& status, const TableLimits& limits,
                   std::span<std::uint16_t, input::kCount> regs) noexcept;
/// Decodes input registers 0 … input::kStatusBlockCount − 1 (steps = heartbeat).
TableStatus decode_status(std::span<const std::uint16_t, input::kStatusBlockCount> regs) noexcept;
/// Decodes the limit registers out of a full input-register image.
TableLimits decode_limits(std::span<const std::uint16_t, input::kCount> regs) noexcept;

/// The whole holding block for "move to `target` at `speed_rad_s`": one FC 0x10 write of these
/// six registers stages the targets and the speed and issues kMove atomically.
void encode_move(const TableAngles& target, double speed_rad_s,
                 std::span<std::uint16_t, holding::kCount> regs) noexcept;

/// What the device does with register requests, independent of the transport. Each call returns
/// 0 on success or the Modbus exception code to answer with. Not thread-safe: the caller
/// serialises access together with the model it drives.
class TableRegisterFile {
 public:
  /// Drives `model`, which must outlive this object.
  explicit TableRegisterFile(TableModel& model);

  /// FC 0x03: holding registers [address, address + out.size()).
  [[nodiscard]] std::uint8_t read_holding(std::uint16_t address, std::span<std::uint16_t> out) const noexcept;
  /// FC 0x04: input registers [address, address + out.size()).
  [[nodiscard]] std::uint8_t read_input(std::uint16_t address, std::span<std::uint16_t> out) const noexcept;
  /// FC 0x06 (one value) or 0x10: validates the whole request first (addresses, whole int32
  /// pairs, value ranges), stores the values, then executes a command word if one was written.
  [[nodiscard]] std::uint8_t write(std::uint16_t address, std::span<const std::uint16_t> values);

 private:
  TableModel& model_;
  TableLimits published_;
  std::uint16_t holding_[holding::kCount]{};
};

}  // namespace redlab::rig::table_map
