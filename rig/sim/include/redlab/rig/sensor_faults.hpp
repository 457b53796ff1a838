#pragma once
/// Faults that the simulated rig can inject into a sensor channel at run time, and the per-channel
/// record of which are active. The behaviour of each fault is specified in
/// rig/docs/sensor-models.md ("Faults"); AccelChannel applies them.
///
/// Several faults of different kinds may be active on one channel at once; injecting a fault of a
/// kind that is already active replaces its parameters. Clearing a kind restores nominal
/// behaviour for that kind. Calls never allocate or throw; a bad parameter is refused with a
/// status and changes nothing. Not thread-safe: the owner of the board model serialises commands
/// with sampling.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace redlab::rig {

enum class FaultKind : std::uint8_t {
  kStuck,          ///< output holds the value it had when the fault was injected
  kDead,           ///< output at 0 V or at its high rail
  kBiasStep,       ///< constant bias added (m/s², acceleration-equivalent)
  kBiasRamp,       ///< bias growing linearly from 0 at injection (m/s² per s)
  kNoiseIncrease,  ///< noise standard deviation multiplied by a factor
  kScaleChange,    ///< sensitivity multiplied by a factor
  kDropout,        ///< each sample independently lost with a probability
};
inline constexpr int kFaultKindCount = 7;

/// Where a dead channel's output sits.
enum class DeadLevel : std::uint8_t {
  kZeroVolts,  ///< 0 V (open output, lost supply)
  kHighRail,   ///< the output stage's high rail (shorted or latched-up amplifier)
};

/// What a lost (dropped-out) sample reads as.
enum class DropoutReading : std::uint8_t {
  kZeroVolts,  ///< 0 V, as an open contact with a pull-down (default)
  kLastValue,  ///< the last delivered output again (a board that repeats a stale conversion)
};

/// One fault command. Build it with the named constructors.
struct Fault {
  FaultKind kind{FaultKind::kStuck};
  /// bias step (m/s²), ramp rate (m/s² per s), noise or scale factor (dimensionless),
  /// dropout probability per sample (0…1); unused for stuck and dead.
  double value{0.0};
  DeadLevel dead_level{DeadLevel::kZeroVolts};
  DropoutReading dropout_reading{DropoutReading::kZeroVolts};

  static Fault stuck() { return {FaultKind::kStuck, 0.0, {}, {}}; }
  static Fault dead(DeadLevel level) { return {FaultKind::kDead, 0.0, level, {}}; }
  static Fault bias_step(double bias_mps2) { return {FaultKind::kBiasStep, bias_mps2, {}, {}}; }
  static Fault bias_ramp(double rate_mps2_per_s) {
    return {FaultKind::kBiasRamp, rate_mps2_per_s, {}, {}};
  }
  static Fault noise_increase(double factor) { return {FaultKind::kNoiseIncrease, factor, {}, {}}; }
  static Fault scale_change(double factor) { return {FaultKind::kScaleChange, factor, {}, {}}; }
  static Fault dropouts(double probability, DropoutReading reading = DropoutReading::kZeroVolts) {
    return {FaultKind::kDropout, probability, {}, reading};
  }
};

/// Result of a fault command.
enum class FaultStatus : std::uint8_t {
  kOk,
  kBadValue,   ///< non-finite value, negative factor, probability outside 0…1: nothing changed
  kNoChannel,  ///< channel or sensor index out of range (board level): nothing changed
};

/// Stable lower-case name of a kind ("stuck", "dead", "bias-step", "bias-ramp",
/// "noise-increase", "scale-change", "dropout"), for commands, logs and recordings.
std::string_view fault_kind_name(FaultKind kind);
/// The kind a name stands for, if any (the names above).
std::optional<FaultKind> parse_fault_kind(std::string_view name);
std::string_view to_string(FaultStatus status);

/// The fault kinds of the command language (`redlab sim` on stdin, `redlab run --at`, the
/// dashboard and the window), with their values: "stuck, dead-zero, dead-rail, bias-step M/S2,
/// bias-ramp M/S2_PER_S, noise FACTOR, scale FACTOR, dropout PROBABILITY".
extern const char* const kFaultWordList;

/// A fault as the command language writes it: KIND, and VALUE for the kinds that take one
/// (`value` nullopt when none was given). Returns the fault, or sets `error` to what is wrong
/// ("unknown fault kind 'x'; use one of …", "stuck takes no value", "bias-step needs a VALUE
/// (m/s²)") and returns nullopt. The value's range is checked by the rig (ChannelFaults::valid).
std::optional<Fault> parse_fault_words(std::string_view kind, std::optional<double> value, std::string& error);

/// The set of faults active on one channel, with their parameters.
class ChannelFaults {
 public:
  /// Activates (or re-parameterises) the fault's kind. kBadValue leaves everything unchanged.
  FaultStatus inject(const Fault& fault);
  void clear(FaultKind kind);
  void clear_all();

  bool active(FaultKind kind) const { return active_[index(kind)]; }
  bool any_active() const;
  /// Parameters of an active fault (meaningless when !active(kind)).
  const Fault& fault(FaultKind kind) const { return faults_[index(kind)]; }

  /// True when `fault`'s parameters are acceptable.
  static bool valid(const Fault& fault);

 private:
  static std::size_t index(FaultKind kind) { return static_cast<std::size_t>(kind); }
  std::array<Fault, kFaultKindCount> faults_{};
  std::array<bool, kFaultKindCount> active_{};
};

}  // namespace redlab::rig
