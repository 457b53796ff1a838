#pragma once
// Boundary checks of sensor-model configurations (internal to redlab::rig).

#include <cmath>
#include <stdexcept>
#include <string>
#include <string_view>

namespace redlab::rig::detail {

inline void require_finite(std::string_view model, std::string_view field, double value) {
  if (!std::isfinite(value)) {
    throw std::invalid_argument(std::string(model) + " configuration: " + std::string(field) +
                                " = " + std::to_string(value) + " is not a finite number");
  }
}

inline void require_non_negative(std::string_view model, std::string_view field, double value) {
  require_finite(model, field, value);
  if (value < 0.0) {
    throw std::invalid_argument(std::string(model) + " configuration: " + std::string(field) +
                                " = " + std::to_string(value) + " must not be negative");
  }
}

inline void require_positive(std::string_view model, std::string_view field, double value) {
  require_finite(model, field, value);
  if (!(value > 0.0)) {
    throw std::invalid_argument(std::string(model) + " configuration: " + std::string(field) +
                                " = " + std::to_string(value) + " must be positive");
  }
}

}  // namespace redlab::rig::detail
