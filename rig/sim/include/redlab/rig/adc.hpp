#pragma once
/// An ideal analog-to-digital converter of the simulated sensor board: uniform quantisation with
/// round-to-nearest, clamping at the ends of the code range. No offset, gain, INL or noise of its
/// own (the sensor models carry those). Pure computation; no state; cheap to copy.
///
/// Transfer (LSB = full span / 2^bits):
///   unipolar: input 0 … Vref      → codes 0 … 2^bits − 1,          LSB = Vref / 2^bits
///   bipolar:  input −Vref … +Vref → codes −2^(bits−1) … 2^(bits−1) − 1, LSB = 2·Vref / 2^bits
///   code = clamp(round(V / LSB)),  V of a code = code · LSB
/// The reference is either the sensor supply (ratiometric) or a fixed voltage.

#include <cstdint>

namespace redlab::rig {

enum class AdcInputRange : std::uint8_t {
  kUnipolar,  ///< 0 … +Vref (single-ended MEMS outputs)
  kBipolar,   ///< −Vref … +Vref (sense-resistor voltage of a current-output sensor)
};

enum class AdcReference : std::uint8_t {
  kRatiometric,  ///< Vref = the sensor supply, so supply changes cancel for ratiometric sensors
  kFixed,        ///< Vref = AdcConfig::fixed_reference_V whatever the supply
};

inline constexpr int kAdcMinBits = 8;
inline constexpr int kAdcMaxBits = 24;

struct AdcConfig {
  int bits = 16;  ///< resolution, kAdcMinBits … kAdcMaxBits
  AdcInputRange input = AdcInputRange::kUnipolar;
  AdcReference reference = AdcReference::kRatiometric;
  double fixed_reference_V = 5.0;  ///< reference when kFixed (V), > 0
};

struct AdcReading {
  std::int32_t counts{0};
  bool clipped{false};  ///< the code sits at either end of the range (a board sees only this)
};

class Adc {
 public:
  /// Throws std::invalid_argument naming the offending field and value.
  explicit Adc(const AdcConfig& config);

  const AdcConfig& config() const { return config_; }
  /// Reference voltage in use for a given sensor supply (V).
  double reference_V(double supply_V) const;
  /// Size of one code step (V).
  double lsb_V(double supply_V) const;
  std::int32_t min_code() const { return min_code_; }
  std::int32_t max_code() const { return max_code_; }

  /// Converts an input voltage (V) with the reference derived from `supply_V` (V).
  /// A non-finite input reads as the lowest code, clipped.
  AdcReading convert(double input_V, double supply_V) const;
  /// The voltage a code stands for (V): code · LSB.
  double volts(std::int32_t counts, double supply_V) const;

 private:
  AdcConfig config_;
  std::int32_t min_code_{0};
  std::int32_t max_code_{0};
  double codes_per_span_{0.0};  ///< 2^bits
};

}  // namespace redlab::rig
