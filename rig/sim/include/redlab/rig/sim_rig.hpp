#pragma once
/// The simulated rig: a virtual tilt table served over Modbus (TableServer) and a virtual sensor
/// board (SensorBoardModel) streaming sample sets over a pty (serial framing, serial_codec.hpp)
/// or a CAN interface (can_codec.hpp + CanSocket), in one object. A host talks to it exactly as
/// to the real rig: it opens serial_device() (or the CAN interface) and connects a Modbus master
/// to modbus_address():modbus_port() (or rtu_device()).
///
/// Physics (app/docs/sim.md "Physics" gives the defaults and their reasons):
///   - every sample set is taken at the table's ACTUAL attitude, read from the table model under
///     the server's lock and advanced to the sample instant with the axis rates (the model steps
///     every table tick, 10 ms by default); f_inB = static_specific_force_inB(angles, R_BtoT);
///   - while the table moves, seeded white vibration of vibration_rms_mps2 per block axis is added
///     to f_inB (a new draw per sample set, held over the sample period);
///   - temperature_degC is constant; the board's supply is nominal.
///
/// Timing: the streaming thread wakes on absolute deadlines t_k = t_0 + k/rate
/// (clock_nanosleep TIMER_ABSTIME, CLOCK_MONOTONIC). Sample set k carries seq k (mod 2³²) and
/// device_time_us = (t_k − t_0) in µs, where t_0 is the start of streaming. A set the link cannot
/// take at once (a full pty buffer because nobody reads the slave, a full CAN queue, a missing CAN
/// interface) is dropped and counted; its sequence number is used up, so the host sees a gap. The
/// loop never blocks on the link. If the thread falls more than kMaxLateness behind (the machine
/// stalled), the missed deadlines are skipped and counted as late_skips, their sequence numbers
/// used up likewise.
///
/// Threading: start() spawns the table server's thread, the streaming thread and, with RTU, a
/// relay thread. Control calls (inject_fault, clear_*, set_noise_factor) may come from any
/// thread: they are validated at once, queued (fixed capacity, no allocation in the streaming
/// thread) and applied by the streaming thread between two sample sets; the call returns once
/// applied, with the sequence number of the first set that reflects it. The board model is only
/// ever touched by the streaming thread while running. status() and modbus_port() may be called
/// from any thread at any time, also while the controlling thread stops or restarts the rig (a
/// restart replaces the table server; status() never sees it half replaced). The object itself
/// (start/stop, serial_device(), rtu_device(), table()) belongs to one controlling thread.
///
/// Security: Modbus has no authentication, so the server binds to 127.0.0.1 unless another
/// address is configured (the caller should then warn the user; see is_loopback_address()).

#include <array>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/daq/can_codec.hpp"
#include "redlab/daq/serial_codec.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/table_model.hpp"
#include "redlab/rig/table_server.hpp"

namespace redlab::rig {

/// Sample rates the simulated board runs at (Hz).
inline constexpr double kSimMinRate_Hz = 10.0;
inline constexpr double kSimMaxRate_Hz = 2000.0;
/// Largest table offset the simulator takes (rad): a base tilt is a fraction of a degree.
inline constexpr double kMaxSimTableOffset_rad = 10.0 * kDegToRad;
/// Default vibration while the table moves: 0.05 m/s² rms per block axis (≈ 5 mg, an assumption
/// of the order of a stepper-driven table; it is 5 × the ADXL-203's own 0.0096 m/s² rms noise).
inline constexpr double kDefaultVibrationRms_mps2 = 0.05;
/// Falling further behind than this makes the streaming thread skip the missed deadlines; a
/// shorter stall (a loaded machine) is caught up by sending the late sets at once, with their
/// own deadlines as device_time_us, so the host sees no gap.
inline constexpr std::chrono::milliseconds kMaxLateness{1'000};
/// Longest a control call waits for the streaming thread to apply it.
inline constexpr std::chrono::milliseconds kSimCommandTimeout{2'000};

/// How the sensor board is connected.
enum class SimLinkKind : std::uint8_t {
  kPty,  ///< serial framing on a pseudo-terminal (the host opens the slave, like a USB adapter)
  kCan,  ///< the CAN mapping on a SocketCAN interface
};

struct SimRigConfig {
  estimators::Block block{estimators::make_preset("n4-octa")};
  /// One model per block sensor; empty means ADXL-203 everywhere.
  std::vector<SensorModel> models{};
  /// Sensor models; its seed is replaced by `seed` below.
  SensorBoardConfig board{};
  /// false (default): every unit sits at its datasheet typical values (without_unit_spread), so
  /// the nominal conversion a host uses before any calibration is exact and the fault detector
  /// sees only noise. true: units as manufactured, each with its own offset, sensitivity,
  /// misalignment and cross-axis (up to ±0.1 g of offset on an ADXL-203): what a calibration
  /// removes, and what an uncalibrated host's fault detector flags as faults.
  bool unit_spread{false};
  std::uint64_t seed{1};            ///< fixes the units, their noise, dropouts and the vibration
  double rate_Hz{500.0};            ///< sample sets per second, kSimMinRate_Hz … kSimMaxRate_Hz
  Mat3 R_BtoT{Mat3::Identity()};    ///< how the block is mounted on the table (v_inT = R_BtoT·v_inB)
  /// The table's offsets (estimators/table_offsets.hpp): a base off level and a roll encoder's
  /// zero offset, as the vertical the outer axis sees; zero: a level table with true encoders.
  /// The encoders (the Modbus registers) still read the commanded angles.
  estimators::TableOffsets table_offsets{};
  double temperature_degC{25.0};    ///< board and sensor temperature (°C)
  double vibration_rms_mps2{kDefaultVibrationRms_mps2};  ///< per axis while the table moves (m/s²)

  SimLinkKind link{SimLinkKind::kPty};
  /// kPty: a symlink made to point at the pty slave (replaced atomically if it is a symlink
  /// already, refused if it is anything else) and removed by stop(). Empty: none.
  std::filesystem::path serial_link{};
  std::string can_interface{};                       ///< kCan: e.g. "can0", "vcan0"
  std::uint32_t can_base_id{daq::can::kDefaultBaseId};  ///< kCan: see daq::can::is_valid_base_id

  /// Modbus TCP listening address (numeric); empty disables TCP (then modbus_rtu is needed).
  std::string modbus_address{"127.0.0.1"};
  std::uint16_t modbus_port{1502};  ///< 0 picks a free port (read it back with modbus_port())
  bool modbus_rtu{false};           ///< also serve Modbus RTU on a pty of its own (rtu_device())
  /// The table: limits, speeds, settling. A real table powers up not homed; so does this one
  /// unless table.start_homed is set.
  TableModelConfig table{};
  std::chrono::milliseconds table_tick{10};  ///< table model step and server loop period
};

/// Why the rig cannot be built or started; what() names the device, address or field, and says
/// what to do.
class SimRigError : public std::runtime_error {
 public:
  enum class Kind : std::uint8_t {
    kConfig,  ///< a configuration value is out of range
    kModbus,  ///< the Modbus server could not bind or open its device
    kPty,     ///< no pseudo-terminal could be created or configured
    kLink,    ///< the serial_link path could not be made
    kCan,     ///< the CAN interface could not be opened
  };
  SimRigError(Kind kind, const std::string& what) : std::runtime_error(what), kind_(kind) {}
  [[nodiscard]] Kind kind() const noexcept { return kind_; }

 private:
  Kind kind_;
};

/// Outcome of a control call.
enum class SimCommandStatus : std::uint8_t {
  kOk,
  kNoSensor,    ///< sensor index out of range: nothing changed
  kBadValue,    ///< fault parameter or noise factor refused (see sensor_faults.hpp): nothing changed
  kQueueFull,   ///< too many commands pending (the streaming thread is stalled): nothing changed
  kTimeout,     ///< queued, but not applied within kSimCommandTimeout (applied later)
};
/// "ok", "no such sensor", ...
std::string_view to_string(SimCommandStatus status);

struct SimCommandResult {
  SimCommandStatus status{SimCommandStatus::kOk};
  /// With kOk: sequence number of the first sample set that reflects the command.
  std::uint32_t effective_seq{0};
  [[nodiscard]] bool ok() const noexcept { return status == SimCommandStatus::kOk; }
};

/// A fault active on a sensor, as commanded.
struct SimActiveFault {
  int sensor{0};  ///< 0-based
  Fault fault{};
};

struct SimRigStatus {
  bool running{false};
  std::uint64_t sets_sent{0};      ///< sample sets the link took whole
  std::uint64_t sets_dropped{0};   ///< sets the link could not take (sequence numbers used up)
  std::uint64_t late_skips{0};     ///< deadlines skipped after falling behind (numbers used up)
  std::uint32_t next_seq{0};       ///< sequence number of the next set
  double rate_Hz{0.0};             ///< configured rate (Hz)
  double measured_rate_Hz{0.0};    ///< sets produced (sent + dropped) per second of streaming
  double elapsed_s{0.0};           ///< streaming time so far (s)
  double noise_factor{1.0};        ///< current noise multiplier of every channel
  TableStatus table{};             ///< the table model's state
  std::vector<SimActiveFault> faults;  ///< active faults, by sensor then kind
};

/// True for 127.0.0.0/8, ::1 and "localhost".
bool is_loopback_address(std::string_view address);

/// One-line text of a fault as the `redlab sim` command language writes it, e.g. "bias-step 0.5",
/// "dead-rail", "noise 3".
std::string sim_fault_text(const Fault& fault);

class SimulatedRig {
 public:
  /// Validates the configuration and builds the board model (throws SimRigError kConfig).
  explicit SimulatedRig(SimRigConfig config);
  ~SimulatedRig();  ///< stops
  SimulatedRig(const SimulatedRig&) = delete;
  SimulatedRig& operator=(const SimulatedRig&) = delete;

  /// Creates the pty (or opens the CAN interface), makes the link, starts the Modbus server and
  /// the streaming thread. Throws SimRigError; on failure everything started is undone.
  void start();
  /// Stops every thread, closes the pty master (the host sees the device disappear), removes the
  /// serial link if it still points at this rig's pty, stops the Modbus server. Idempotent.
  void stop() noexcept;
  [[nodiscard]] bool running() const noexcept;

  [[nodiscard]] const SimRigConfig& config() const noexcept { return config_; }
  [[nodiscard]] const estimators::Block& block() const noexcept { return config_.block; }
  /// Sensor model of each block sensor (the defaults filled in).
  [[nodiscard]] const std::vector<SensorModel>& models() const noexcept { return models_; }
  /// The board configuration in use (seed filled in): a SensorBoardModel built from block(),
  /// models() and this is the rig's twin, unit for unit.
  [[nodiscard]] const SensorBoardConfig& board_config() const noexcept { return board_config_; }
  /// Nominal count → m/s² conversion of each channel (datasheet figures, nominal supply).
  [[nodiscard]] NominalConversion nominal_conversion(int channel) const;
  /// Sample width on the serial link (the smallest that holds every ADC's codes).
  [[nodiscard]] daq::serial::SampleWidth serial_width() const noexcept { return serial_width_; }
  [[nodiscard]] daq::can::CanWidth can_width() const noexcept { return can_width_; }

  /// Pty slave path the host opens (e.g. /dev/pts/3); empty before start() and with CAN.
  [[nodiscard]] const std::string& serial_device() const noexcept { return serial_device_; }
  /// The symlink made to serial_device(), or empty.
  [[nodiscard]] const std::filesystem::path& serial_link() const noexcept { return config_.serial_link; }
  /// Modbus TCP port actually bound by the last start() (0 before, and without TCP). Any thread.
  [[nodiscard]] std::uint16_t modbus_port() const noexcept;
  [[nodiscard]] const std::string& modbus_address() const noexcept { return config_.modbus_address; }
  /// Pty slave path a Modbus RTU master opens; empty without RTU.
  [[nodiscard]] const std::string& rtu_device() const noexcept { return rtu_device_; }
  /// The table server (with_model() for truth or table faults, status()). Valid after start()
  /// until the next start(), which replaces it: do not keep the reference across a restart.
  /// Controlling thread (or threads it hands the reference to while the rig runs).
  [[nodiscard]] TableServer& table();

  /// Injects `fault` on every channel of `sensor` (0-based), replacing a fault of the same kind.
  SimCommandResult inject_fault(int sensor, const Fault& fault);
  /// Clears every fault of one sensor (0-based).
  SimCommandResult clear_faults(int sensor);
  SimCommandResult clear_all_faults();
  /// Multiplies every channel's noise by `factor` (≥ 0, finite; 1 = nominal). It combines with a
  /// sensor's own noise fault by multiplication. It is carried by the channels' noise-increase
  /// mechanism, so the sets' kFaultInjected bit is set while factor ≠ 1.
  SimCommandResult set_noise_factor(double factor);

  /// Counters, the table's state and the active faults. Any thread, at any time.
  [[nodiscard]] SimRigStatus status() const;

 private:
  struct Impl;
  SimRigConfig config_;
  std::vector<SensorModel> models_;
  SensorBoardConfig board_config_;
  std::vector<NominalConversion> conversions_;
  daq::serial::SampleWidth serial_width_{daq::serial::SampleWidth::k16};
  daq::can::CanWidth can_width_{daq::can::CanWidth::k16};
  std::string serial_device_;
  std::string rtu_device_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace redlab::rig
