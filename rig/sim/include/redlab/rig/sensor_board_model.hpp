#pragma once
/// The simulated sensor board: one sensor model per physical sensor of a Block, an ADC per
/// channel, a supply and a temperature. Given the true specific force in block axes it produces
/// one sample set of ADC counts with status bits, as the real board would send it.
///
/// Channel k of the board is channel k of the Block. A dual-axis sensor's two channels are the
/// X and Y outputs of one ADXL-203 package (channel order as in the Block: axis a → X); a
/// single-axis sensor is an ADXL-103-type single axis or a KX67-041. Each channel's true sensitive
/// axis is its Block axis turned by its package's misalignment.
///
/// Determinism: `seed` fixes every unit's spread, noise and dropout sequence (see
/// rig/docs/sensor-models.md "Seeds"); two boards built alike produce identical samples.
/// Lifecycle: construct (validates, allocates) → sample() once per sample period, fault commands
/// in between. sample() never allocates or throws. Not thread-safe: one owner thread.

#include <cstdint>
#include <string_view>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/adc.hpp"
#include "redlab/rig/adxl203.hpp"
#include "redlab/rig/kx67.hpp"
#include "redlab/rig/sensor_faults.hpp"

namespace redlab::rig {

enum class SensorModel : std::uint8_t {
  kAdxl203,  ///< dual-axis MEMS (single-axis sensors use its X axis, as an ADXL-103)
  kKx67,     ///< single-axis quartz servo accelerometer
};
std::string_view to_string(SensorModel model);

struct SensorBoardConfig {
  std::uint64_t seed = 1;                 ///< board seed: fixes every unit
  double nominal_supply_V = 5.0;          ///< sensor supply the board is designed for (V)
  double supply_tolerance_rel = 0.05;     ///< supply-ok band: ±5 % of nominal (assumption)
  Adxl203Config adxl203{};
  Kx67Config kx67{};
};

/// The same board with every unit exactly at its datasheet typical values: no spread of offset,
/// sensitivity, filter resistor, misalignment, cross-axis or temperature coefficients (noise,
/// range, filter and ADC unchanged). The nominal count → m/s² conversion is then exact, so the
/// estimators and the fault detector see only noise; a board with spread needs a calibration.
SensorBoardConfig without_unit_spread(SensorBoardConfig config);

/// Result of one sample() call.
enum class SampleStatus : std::uint8_t {
  kOk,
  kBadInput,  ///< dt ≤ 0 or a non-finite input: nothing advanced, `out` untouched
};

class SensorBoardModel {
 public:
  /// `models[s]` is the model of Block sensor s. Throws std::invalid_argument if the counts
  /// differ, a KX67 is put on a dual-axis sensor, or a configuration is invalid.
  SensorBoardModel(const estimators::Block& block, std::vector<SensorModel> models,
                   const SensorBoardConfig& config = {});

  int channel_count() const { return static_cast<int>(channels_.size()); }
  int sensor_count() const { return static_cast<int>(models_.size()); }
  SensorModel model_of_sensor(int sensor) const { return models_[static_cast<std::size_t>(sensor)]; }
  SensorModel model_of_channel(int channel) const;
  const SensorBoardConfig& config() const { return config_; }
  /// Seed of sensor s's unit (derived from the board seed).
  std::uint64_t unit_seed(int sensor) const;

  /// The simulated channel, for truth (params()) and inspection.
  const AccelChannel& channel(int channel) const { return channels_[static_cast<std::size_t>(channel)]; }
  const Adc& adc(int channel) const { return adcs_[static_cast<std::size_t>(channel)]; }
  /// The nominal count → m/s² conversion of a channel (datasheet figures, nominal supply).
  NominalConversion nominal_conversion(int channel) const {
    return conversions_[static_cast<std::size_t>(channel)];
  }

  /// Sensor supply actually present (V), > 0 and finite; kBadInput otherwise.
  SampleStatus set_supply_V(double supply_V);
  double supply_V() const { return supply_V_; }
  bool supply_ok() const;

  /// Advances every channel by `dt_s` with specific force `f_inB_mps2` (block axes, m/s²) at
  /// `temperature_degC`, and fills out.channel_count, counts, status and temperature_cC.
  /// Sequence number and times are the caller's (the board's transport layer).
  /// status: kSupplyOk when the supply is within tolerance, kTemperatureValid always,
  /// kSaturated when any channel's element is beyond range, its output at a swing limit, or its
  /// ADC code at either end; kFaultInjected when any fault is active.
  SampleStatus sample(const Vec3& f_inB_mps2, double temperature_degC, double dt_s,
                      daq::RawSample& out);

  FaultStatus inject_fault(int channel, const Fault& fault);
  FaultStatus clear_fault(int channel, FaultKind kind);
  FaultStatus clear_faults(int channel);
  /// The same fault on every channel of a sensor (a dual package failing as a whole).
  FaultStatus inject_sensor_fault(int sensor, const Fault& fault);
  void clear_all_faults();
  bool any_fault_active() const;

 private:
  bool valid_channel(int channel) const { return channel >= 0 && channel < channel_count(); }

  SensorBoardConfig config_;
  std::vector<SensorModel> models_;
  std::vector<int> channel_sensor_;
  std::vector<std::vector<int>> sensor_channels_;
  std::vector<AccelChannel> channels_;
  std::vector<Adc> adcs_;
  std::vector<NominalConversion> conversions_;
  double supply_V_;
};

}  // namespace redlab::rig
