#include "redlab/rig/adc.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

namespace redlab::rig {

Adc::Adc(const AdcConfig& config) : config_(config) {
  if (config.bits < kAdcMinBits || config.bits > kAdcMaxBits) {
    throw std::invalid_argument("ADC resolution " + std::to_string(config.bits) +
                                " bits is outside " + std::to_string(kAdcMinBits) + "…" +
                                std::to_string(kAdcMaxBits) + " bits; set adc.bits within it");
  }
  if (config.reference == AdcReference::kFixed &&
      !(std::isfinite(config.fixed_reference_V) && config.fixed_reference_V > 0.0)) {
    throw std::invalid_argument("ADC fixed reference " + std::to_string(config.fixed_reference_V) +
                                " V is not a positive voltage; set adc.fixed_reference_V > 0");
  }
  const std::int64_t span = std::int64_t{1} << config.bits;
  codes_per_span_ = static_cast<double>(span);
  if (config.input == AdcInputRange::kUnipolar) {
    min_code_ = 0;
    max_code_ = static_cast<std::int32_t>(span - 1);
  } else {
    min_code_ = static_cast<std::int32_t>(-(span / 2));
    max_code_ = static_cast<std::int32_t>(span / 2 - 1);
  }
}

double Adc::reference_V(double supply_V) const {
  return config_.reference == AdcReference::kRatiometric ? supply_V : config_.fixed_reference_V;
}

double Adc::lsb_V(double supply_V) const {
  const double span_V = config_.input == AdcInputRange::kUnipolar ? reference_V(supply_V)
                                                                   : 2.0 * reference_V(supply_V);
  return span_V / codes_per_span_;
}

AdcReading Adc::convert(double input_V, double supply_V) const {
  const double lsb = lsb_V(supply_V);
  const double code = std::round(input_V / lsb);
  if (!std::isfinite(code)) {
    return {min_code_, true};
  }
  if (code <= static_cast<double>(min_code_)) {
    return {min_code_, true};
  }
  if (code >= static_cast<double>(max_code_)) {
    return {max_code_, true};
  }
  return {static_cast<std::int32_t>(code), false};
}

double Adc::volts(std::int32_t counts, double supply_V) const {
  return static_cast<double>(counts) * lsb_V(supply_V);
}

}  // namespace redlab::rig
