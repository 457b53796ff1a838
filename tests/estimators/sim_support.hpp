#pragma once
/// Test-only simulation support for the estimators, detectors and nets: seeded readings of a
/// block with known truth and (possibly correlated) Gaussian channel noise, and Monte Carlo error
/// statistics. Header-only; not for production paths (Block copies, std::normal_distribution).
///
/// Readings: y = N·f_inB + L·z, with L the lower Cholesky factor of the channel covariance R
/// ((m/s²)²) and z standard normal, so Cov(y) = R exactly. Units: m/s², (m/s²)².
/// The last section holds GoogleTest checks of the Estimator contract shared by estimator tests.

#include <cmath>
#include <cstdint>
#include <random>
#include <stdexcept>

#include <limits>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::test {

/// Covariance with standard deviations `sd_mps2` (m/s²) and correlation rho^|i−j| between
/// channels i and j (positive definite for |rho| < 1).
inline MatNN exponential_correlation_covariance(const VecN& sd_mps2, double rho) {
  const auto n = sd_mps2.size();
  MatNN R(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = 0; j < n; ++j) {
      R(i, j) = sd_mps2(i) * sd_mps2(j) * std::pow(rho, static_cast<double>(std::abs(i - j)));
    }
  }
  return R;
}

/// Seeded generator of block readings with Gaussian channel noise of covariance R.
class ChannelSimulator {
 public:
  /// Throws std::invalid_argument if R is not n×n positive definite for the block's n channels.
  ChannelSimulator(const estimators::Block& block, const MatNN& R, std::uint64_t seed)
      : N_(block.N()), rng_(seed) {
    const auto n = N_.rows();
    if (R.rows() != n || R.cols() != n) {
      throw std::invalid_argument("ChannelSimulator: R does not match the block's channel count");
    }
    const Eigen::LLT<MatNN> llt(R);
    if (llt.info() != Eigen::Success) {
      throw std::invalid_argument("ChannelSimulator: R is not positive definite");
    }
    L_ = llt.matrixL();
  }

  int channel_count() const { return static_cast<int>(N_.rows()); }
  /// Direction cosines of the simulated block (n×3).
  const MatN3& N() const { return N_; }

  /// One standard normal draw.
  double standard_normal() { return normal_(rng_); }
  /// Three independent standard normal draws.
  Vec3 standard_normal3() { return Vec3(standard_normal(), standard_normal(), standard_normal()); }
  /// A draw from N(mean, C) in 3D (m/s² and (m/s²)², or whatever units the caller uses).
  Vec3 gaussian3(const Vec3& mean, const Mat3& C) {
    const Eigen::LLT<Mat3> llt(C);
    const Mat3 Lc = llt.matrixL();
    return mean + Lc * standard_normal3();
  }
  /// Channel noise L·z (m/s²).
  VecN noise() {
    VecN z(channel_count());
    for (int i = 0; i < channel_count(); ++i) {
      z(i) = standard_normal();
    }
    return L_ * z;
  }
  /// Readings N·f_inB + noise (m/s²) for a true specific force f_inB (m/s²).
  VecN readings(const Vec3& f_inB) { return N_ * f_inB + noise(); }

  std::mt19937_64& rng() { return rng_; }

 private:
  MatN3 N_;
  MatNN L_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
};

/// Running statistics of estimation errors e = f̂ − f_true (m/s²) and of their normalised
/// squares eᵀP⁻¹e under the covariance P the estimator reported.
class ErrorStats {
 public:
  /// Adds one error; `P_reported` must be positive definite when the NEES is wanted.
  void add(const Vec3& error, const Mat3& P_reported) {
    ++count_;
    sum_ += error;
    sum_sq_ += error * error.transpose();
    nees_sum_ += error.dot(P_reported.ldlt().solve(error));
  }
  /// Adds one error without a covariance (no NEES).
  void add(const Vec3& error) {
    ++count_;
    sum_ += error;
    sum_sq_ += error * error.transpose();
  }

  long count() const { return count_; }
  /// Mean error (m/s²).
  Vec3 mean() const { return sum_ / static_cast<double>(count_); }
  /// Second moment about zero, E[e·eᵀ] ((m/s²)²): the mean-square error matrix.
  Mat3 second_moment() const { return sum_sq_ / static_cast<double>(count_); }
  /// Sample covariance about the mean ((m/s²)²).
  Mat3 covariance() const {
    const double n = static_cast<double>(count_);
    const Vec3 m = mean();
    return (sum_sq_ - n * m * m.transpose()) / (n - 1.0);
  }
  /// Standard error of each component of mean() (m/s²).
  Vec3 standard_error() const {
    return (covariance().diagonal() / static_cast<double>(count_)).cwiseSqrt();
  }
  /// Mean normalised estimation error squared; ≈ 3 when the reported covariance is right.
  double mean_nees() const { return nees_sum_ / static_cast<double>(count_); }

 private:
  long count_{0};
  Vec3 sum_ = Vec3::Zero();
  Mat3 sum_sq_ = Mat3::Zero();
  double nees_sum_{0.0};
};

/// Feeds `samples` independent readings of a constant truth f_inB (m/s²) through an estimator
/// already set to its mask, and gathers the errors of the valid estimates with their reported
/// covariance. Samples the estimator does not accept are counted in `rejected`.
struct MonteCarloResult {
  ErrorStats errors;
  long rejected{0};
  Mat3 last_P_inB = Mat3::Zero();  ///< covariance reported with the last valid estimate ((m/s²)²)
};
inline MonteCarloResult run_static_monte_carlo(estimators::Estimator& estimator, ChannelSimulator& sim,
                                               const Vec3& f_true_inB, estimators::ChannelMask mask,
                                               int samples) {
  MonteCarloResult r;
  estimators::Measurement m;
  m.mask = mask;
  estimators::Estimate est;
  for (int k = 0; k < samples; ++k) {
    m.y = sim.readings(f_true_inB);
    if (estimator.update(m, 0.01, est) != estimators::Status::kOk || !est.valid) {
      ++r.rejected;
      continue;
    }
    if (est.has_covariance) {
      r.errors.add(est.f_inB - f_true_inB, est.P_inB);
      r.last_P_inB = est.P_inB;
    } else {
      r.errors.add(est.f_inB - f_true_inB);
    }
  }
  return r;
}

// ---- Estimator contract checks (GoogleTest) ----

/// Four single-axis channels: x, y, (x+y)/√2 and z. Channels 0, 1, 2 are coplanar, so a mask of
/// just those has three working channels and still does not span 3D.
inline estimators::Block coplanar_triple_block() {
  const double h = std::sqrt(0.5);
  std::vector<estimators::Sensor> sensors;
  for (int c = 0; c < 4; ++c) {
    sensors.push_back(estimators::Sensor{"S" + std::to_string(c + 1), estimators::SensorKind::kSingleAxis, {c}});
  }
  return estimators::Block("coplanar-triple", {Vec3::UnitX(), Vec3::UnitY(), Vec3(h, h, 0.0), Vec3::UnitZ()},
               sensors);
}

/// Checks, on an estimator built for coplanar_triple_block(), that masks not spanning 3D give
/// kNotObservable and emit nothing, that bad readings give kBadInput and emit nothing, that
/// masked-out channels are ignored, and that the estimator recovers when the mask is restored.
inline void expect_rejects_unobservable_masks_and_bad_input(estimators::Estimator& e) {
  const estimators::Block block = coplanar_triple_block();
  const Vec3 f_inB(0.5, -1.0, 9.8);
  const VecN y_clean = block.N() * f_inB;
  const Vec3 sentinel_f(111.0, 222.0, 333.0);
  const auto fresh_estimate = [&] {
    estimators::Estimate out;
    out.f_inB = sentinel_f;
    out.P_inB = Mat3::Identity() * 7.0;
    out.valid = true;
    out.has_covariance = true;
    return out;
  };
  const auto expect_nothing_emitted = [&](const estimators::Estimate& out) {
    EXPECT_FALSE(out.valid);
    EXPECT_FALSE(out.has_covariance);
    EXPECT_EQ(out.f_inB, sentinel_f);
    EXPECT_EQ(out.P_inB, Mat3::Identity() * 7.0);
  };
  estimators::Measurement m;
  m.y = y_clean;

  const estimators::ChannelMask coplanar(0b0111U);
  const estimators::ChannelMask two(0b0011U);
  const estimators::ChannelMask none(0U);
  for (estimators::ChannelMask bad : {coplanar, two, none}) {
    SCOPED_TRACE("mask bits " + std::to_string(bad.bits()));
    EXPECT_EQ(e.set_mask(bad), estimators::Status::kNotObservable);
    e.reset();
    m.mask = bad;
    estimators::Estimate out = fresh_estimate();
    EXPECT_EQ(e.update(m, 0.01, out), estimators::Status::kNotObservable);
    expect_nothing_emitted(out);
  }

  ASSERT_EQ(e.set_mask(block.all_channels()), estimators::Status::kOk);
  e.reset();
  m.mask = block.all_channels();
  estimators::Estimate out = fresh_estimate();
  ASSERT_EQ(e.update(m, 0.01, out), estimators::Status::kOk);
  EXPECT_TRUE(out.valid);
  // Noise-free readings: any of the estimators must return the truth to rounding.
  EXPECT_LT((out.f_inB - f_inB).norm(), 1e-9);

  for (double bad_value : {std::numeric_limits<double>::quiet_NaN(),
                           std::numeric_limits<double>::infinity()}) {
    estimators::Measurement bad = m;
    bad.y(3) = bad_value;
    estimators::Estimate o = fresh_estimate();
    EXPECT_EQ(e.update(bad, 0.01, o), estimators::Status::kBadInput);
    expect_nothing_emitted(o);
  }
  estimators::Measurement short_y = m;
  short_y.y.conservativeResize(3);
  estimators::Estimate o = fresh_estimate();
  EXPECT_EQ(e.update(short_y, 0.01, o), estimators::Status::kBadInput);
  expect_nothing_emitted(o);

  // Channel 2 masked out: a NaN there must be ignored ({x, y, z} still spans 3D).
  const estimators::ChannelMask without_2(0b1011U);
  ASSERT_EQ(e.set_mask(without_2), estimators::Status::kOk);
  estimators::Measurement nan_in_failed = m;
  nan_in_failed.y(2) = std::numeric_limits<double>::quiet_NaN();
  nan_in_failed.mask = without_2;
  estimators::Estimate good = fresh_estimate();
  EXPECT_EQ(e.update(nan_in_failed, 0.01, good), estimators::Status::kOk);
  EXPECT_TRUE(good.valid);
  EXPECT_LT((good.f_inB - f_inB).norm(), 1e-9);
}

/// Sample size of the consistency tests.
inline constexpr int kConsistencySamples = 20000;

/// Checks that a Monte Carlo run of an estimator whose covariance P is fixed for the mask is
/// unbiased and that P is its error covariance:
/// - each component of the mean error lies within 4 standard errors of 0 (a false alarm has
///   probability ~6e-5 per component);
/// - the mean NEES of N = kConsistencySamples samples is χ²(3N)/N, mean 3, sd √(6/N) = 0.017;
///   the tolerance 0.08 is 4.6 sd, and a P off by 3% in scale already moves the mean by 0.09;
/// - the sample covariance whitened by P, W = L⁻¹ΣL⁻ᵀ (P = LLᵀ), is I: its diagonal entries have
///   sd √(2/N) = 0.010 and its off-diagonal ones √(1/N) = 0.007, so 0.05 is ≥ 5 sd. This catches
///   a P of the right size but the wrong shape, which the NEES alone would miss.
inline void expect_unbiased_and_consistent(const MonteCarloResult& r) {
  EXPECT_EQ(r.rejected, 0);
  ASSERT_GT(r.errors.count(), 1000);
  const Vec3 mean = r.errors.mean();
  const Vec3 se = r.errors.standard_error();
  for (int j = 0; j < 3; ++j) {
    EXPECT_LT(std::abs(mean(j)), 4.0 * se(j)) << "component " << j << " mean error " << mean(j)
                                              << " m/s², standard error " << se(j);
  }
  EXPECT_NEAR(r.errors.mean_nees(), 3.0, 0.08);
  const Eigen::LLT<Mat3> llt(r.last_P_inB);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const Mat3 Linv = llt.matrixL().solve(Mat3::Identity());
  const Mat3 W = Linv * r.errors.covariance() * Linv.transpose();
  EXPECT_LT((W - Mat3::Identity()).cwiseAbs().maxCoeff(), 0.05) << "whitened covariance\n" << W;
}

/// Monte Carlo cases shared by the consistency tests: a preset and the 0-based sensor that has
/// failed (−1: all working).
struct MaskCase {
  const char* preset;
  int failed_sensor;
};
inline std::string mask_case_name(const ::testing::TestParamInfo<MaskCase>& info) {
  std::string s = info.param.preset;
  for (char& c : s) {
    if (c == '-' || c == ':') {
      c = '_';
    }
  }
  return s + (info.param.failed_sensor < 0 ? std::string("_all")
                                           : "_without_S" + std::to_string(info.param.failed_sensor + 1));
}
inline const std::vector<MaskCase>& consistency_cases() {
  static const std::vector<MaskCase> cases{
      {"n6-cone", -1}, {"n6-cone", 1}, {"n4-octa", -1}, {"n4-octa", 2}};
  return cases;
}
/// The mask of a case for its block.
inline estimators::ChannelMask mask_of(const estimators::Block& block, const MaskCase& c) {
  if (c.failed_sensor < 0) {
    return block.all_channels();
  }
  const int failed[] = {c.failed_sensor};
  return block.without_sensors(failed);
}

/// Unequal, correlated channel noise for consistency tests: sd 0.01·(1 + 0.25·i) m/s² (the
/// ADXL-203 order of magnitude, spread so that R is far from σ²·I) with correlation 0.3^|i−j|.
inline MatNN spread_correlated_R(int n) {
  VecN sd(n);
  for (int i = 0; i < n; ++i) {
    sd(i) = 0.01 * (1.0 + 0.25 * i);
  }
  return exponential_correlation_covariance(sd, 0.3);
}

}  // namespace redlab::test
