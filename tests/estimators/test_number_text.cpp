// number_text(): the one formatter of doubles in messages, tables and files.
#include <gtest/gtest.h>

#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/spectrum.hpp"

namespace {

using redlab::estimators::number_text;

double read_back(const std::string& text) {
  double v = 0.0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  EXPECT_EQ(ec, std::errc{}) << text;
  EXPECT_EQ(end, text.data() + text.size()) << text;
  return v;
}

std::uint64_t bits_of(double x) {
  std::uint64_t b = 0;
  std::memcpy(&b, &x, sizeof b);
  return b;
}

TEST(NumberText, ReadsBackToTheSameDouble) {
  const std::vector<double> values = {0.0,
                                      -0.0,
                                      0.1,
                                      1.0 / 3.0,
                                      1e-4,
                                      9.80665,
                                      -273.15,
                                      1e22,
                                      0.30000000000000004,
                                      std::numeric_limits<double>::min(),
                                      std::numeric_limits<double>::denorm_min(),
                                      std::numeric_limits<double>::max(),
                                      -std::numeric_limits<double>::max(),
                                      std::numeric_limits<double>::epsilon()};
  for (const double x : values) {
    EXPECT_EQ(bits_of(read_back(number_text(x))), bits_of(x)) << number_text(x);
  }
}

TEST(NumberText, ReadsBackForSeededRandomBitPatterns) {
  std::mt19937_64 rng(20240611);
  int finite = 0;
  while (finite < 20000) {
    const std::uint64_t b = rng();
    double x = 0.0;
    std::memcpy(&x, &b, sizeof x);
    if (!std::isfinite(x)) continue;
    ++finite;
    ASSERT_EQ(bits_of(read_back(number_text(x))), b) << number_text(x);
  }
}

TEST(NumberText, IsTheShortestTextAndNeverPads) {
  EXPECT_EQ(number_text(0.1), "0.1");
  EXPECT_EQ(number_text(30.0), "30");
  EXPECT_EQ(number_text(0.001), "0.001");   // fixed and scientific are as long: fixed
  EXPECT_EQ(number_text(1e-4), "1e-04");    // scientific is shorter
  EXPECT_EQ(number_text(20000.0), "20000");
  EXPECT_EQ(number_text(100000.0), "1e+05");
  EXPECT_EQ(number_text(1e-7), "1e-07");  // std::to_string gave "0.000000"
  EXPECT_EQ(number_text(1e22), "1e+22");
  EXPECT_EQ(number_text(-0.0), "-0");
  EXPECT_EQ(number_text(2.5e-300), "2.5e-300");
}

TEST(NumberText, NamesNonFiniteValues) {
  EXPECT_EQ(number_text(std::numeric_limits<double>::quiet_NaN()), "nan");
  EXPECT_EQ(number_text(-std::numeric_limits<double>::quiet_NaN()), "nan");
  EXPECT_EQ(number_text(std::numeric_limits<double>::infinity()), "inf");
  EXPECT_EQ(number_text(-std::numeric_limits<double>::infinity()), "-inf");
}

TEST(NumberText, EstimatorMessagesQuoteTheRefusedValueExactly) {
  const std::vector<double> x(64, 0.0);
  try {
    (void)redlab::estimators::welch_psd(x, -1e-7, 16, 0.5);
    FAIL() << "welch_psd accepted fs_hz = -1e-7";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("fs_hz = -1e-07 "), std::string::npos) << e.what();
  }
  try {
    (void)redlab::estimators::welch_psd(x, 100.0, 16, 1.25);
    FAIL() << "welch_psd accepted overlap = 1.25";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("overlap = 1.25 "), std::string::npos) << e.what();
  }
}

}  // namespace
