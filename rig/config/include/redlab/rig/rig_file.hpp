#pragma once
/// Reading a rig file: the TOML description of one physical bench (rig/docs/rig-file.md) — which
/// block is mounted, how the sensor board is reached (serial device or CAN interface), which
/// sensor model each sensor is (so the nominal count → m/s² conversion is known), how the tilt
/// table is reached over Modbus (TCP or RTU, unit id), optional software limits of the table, and
/// how the block is mounted on the table (R_BtoT), and optionally its calibration file.
///
/// Promises: a file is either read completely or refused with a RigFileError whose what() has
/// the form "file:line: field: message", says what to change, and names the first problem only.
/// Unknown keys are errors (typos are not ignored). Angles are degrees in the file and radians
/// in the structs. Parsing is set-up code: it allocates and throws; nothing here runs per sample.

#include <cstdint>
#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/daq/modbus_client.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

/// A rig file that cannot be used. what() names the file, the line and the field, and says what
/// to change.
class RigFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class BoardTransport : std::uint8_t {
  kSerial,  ///< COBS framing over a serial device (daq/docs/serial-protocol.md)
  kCan,     ///< the CAN mapping on a SocketCAN interface (daq/docs/can-mapping.md)
};
/// "serial", "can".
const char* to_string(BoardTransport transport) noexcept;

/// How the sensor board is reached, and what it carries.
struct RigSensorBoard {
  BoardTransport transport{BoardTransport::kSerial};
  std::string device;            ///< serial: device path, e.g. /dev/ttyUSB0
  std::uint32_t baud{115'200};   ///< serial: line rate (bits/s), one of daq::supported_baud_rates()
  std::string interface;         ///< can: SocketCAN interface name, e.g. can0
  std::uint32_t base_id{0x100};  ///< can: base identifier of the board (multiple of 16, ≤ 0x7F0)
  /// Model of each Block sensor, in block order (same length as Block::sensor_count()).
  std::vector<SensorModel> models;
  /// The board's sample rate (`rate_hz`, sample sets per second, > 0 and at most kMaxBoardRate_Hz);
  /// nullopt when the file does not give it.
  std::optional<double> rate_Hz;
};

/// Highest board sample rate a rig file may give (Hz).
inline constexpr double kMaxBoardRate_Hz = 100'000.0;

/// How the tilt table is reached and what the rig allows it to do.
struct RigTable {
  /// Endpoint (TCP host/port or RTU device/baud) and unit id; the other fields keep the defaults
  /// of daq::ModbusConfig.
  daq::ModbusConfig link{};
  /// Software limits of this rig (cables, fixtures), checked by RedLab before a move is sent, in
  /// addition to the limits the table itself publishes. nullopt: only the table's own limits.
  std::optional<TableLimits> limits;
};

struct RigFile {
  std::filesystem::path path;  ///< the file read ("" when parsed from text)
  std::string name;            ///< rig name for reports; defaults to the file name
  std::string description;
  std::string block_spec;      ///< the `block` value as written (preset or path)
  estimators::Block block;
  RigSensorBoard sensor_board;
  RigTable table;
  /// Mounting of the block on the table top: v_inT = R_BtoT · v_inB.
  Mat3 R_BtoT = Mat3::Identity();
  double mount_yaw_rad{0.0};    ///< z-y'-x'' angles R_BtoT was built from (rad)
  double mount_pitch_rad{0.0};
  double mount_roll_rad{0.0};
  /// The `calibration` key: a calibration file (rig/docs/calibration-file.md), resolved against
  /// the rig file's folder; empty: none, each channel uses its sensor model's nominal conversion.
  /// Only the path is read here: the file is loaded and checked against the block when a
  /// session starts (rig_session_config), so `redlab table` does not depend on it.
  std::filesystem::path calibration;
  /// "file:line" of the `calibration` key, for messages about the calibration file.
  std::string calibration_where;
};

/// Parses a rig from TOML text. `source_name` is used in messages; a relative block path is
/// resolved against `base_dir` (the rig file's folder).
RigFile parse_rig_toml(std::string_view text, const std::string& source_name,
                       const std::filesystem::path& base_dir);

/// Reads and parses a rig file. Throws RigFileError.
RigFile load_rig_file(const std::filesystem::path& path);

/// The text of an endpoint, e.g. "tcp 127.0.0.1:1502 unit 1" or "rtu /dev/ttyUSB1 115200 unit 3".
std::string describe(const daq::ModbusConfig& link);

}  // namespace redlab::rig
