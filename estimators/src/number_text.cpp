#include "redlab/estimators/number_text.hpp"

#include <array>
#include <charconv>
#include <cmath>

namespace redlab::estimators {

std::string number_text(double x) {
  if (std::isnan(x)) {
    return "nan";
  }
  if (std::isinf(x)) {
    return x > 0.0 ? "inf" : "-inf";
  }
  // 24 characters hold the longest shortest-round-trip double, "-2.2250738585072014e-308".
  std::array<char, 32> buf{};
  const auto res = std::to_chars(buf.data(), buf.data() + buf.size(), x);
  return std::string(buf.data(), res.ptr);
}

}  // namespace redlab::estimators
