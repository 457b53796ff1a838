// Configuration analysis: the figures the brief marks [checked], recomputed by the library, plus
// the promises of analysis.hpp (unobservable cases carry no numbers, exact reliability).
//
// Tolerances: blocks built from their construction (cone:N, n4-octa) are exact up to rounding of
// trigonometric functions and a 3×3 SVD, i.e. errors of a few 1e-16 on O(1) quantities; 1e-12 is
// thousands of times that and still far below any figure quoted to two or three digits.
// The printed matrix N6 is rounded to 6 decimals (±5e-7 per entry); see the N6 tests.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "redlab/estimators/analysis.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::estimators::analysis {
namespace {

constexpr double kExact = 1e-12;

FailureCase single(const Block& b, int s) { return analyze_failure_set(b, {s}); }

// By value: callers pass temporaries (cov_of(single(b, s))).
Covariance cov_of(const FailureCase& fc) {
  EXPECT_TRUE(fc.accuracy.covariance.has_value());
  return *fc.accuracy.covariance;
}

std::vector<FailureCase> cases_with(const FailureAnalysis& fa, std::size_t failures) {
  std::vector<FailureCase> out;
  for (const FailureCase& fc : fa.cases) {
    if (fc.failed_sensors.size() == failures) {
      out.push_back(fc);
    }
  }
  return out;
}

// ------------------------------------------------------------------ n4-octa at α = 45°

TEST(AnalysisN4Octa, EachComponentIs0375DWithAllWorking) {
  const LsAccuracy acc = ls_accuracy(make_preset("n4-octa"), make_preset("n4-octa").all_channels());
  ASSERT_TRUE(acc.observable);
  for (int c = 0; c < 3; ++c) {
    EXPECT_NEAR(acc.covariance->variance_D(c), 0.375, kExact) << "component " << c;
  }
  EXPECT_NEAR(acc.covariance->trace_D, 1.125, kExact);
}

// The n4-octa figures in closed form (P = (NᵀN)⁻¹ in units of D = σ²). Sensor k's two axes n_k,
// m_k are orthonormal (the face normal and a direction in the face), so their share of NᵀN is
// n nᵀ + m mᵀ = I − u_k u_kᵀ with u_k = n_k × m_k. From the construction (presets.cpp, octa():
// normal at polar θ, cos θ = 1/√3, azimuth φ_k = 45° + 90°k; second axis cos α·e_edge +
// sin α·e_up, and n × e_edge = e_up, n × e_up = −e_edge):
//   u(φ) = cos α·e_up − sin α·e_edge = (1/√2)(sin φ − a cos φ, −cos φ − a sin φ, b) at α = 45°,
// with a = cos θ = 1/√3, b = sin θ = √(2/3). Then
//   u(φ)·u(ψ) = ½[(1 + a²) cos(φ − ψ) + b²] = ⅔ cos(φ − ψ) + ⅓,
// so |u| = 1, Σ_k u_k u_kᵀ = (4/3)·I (NᵀN = 4I − Σ u uᵀ = (8/3)·I), and u_z² = ⅓ for every k.
//  - One failed sensor k: NᵀN' = (5/3)·I + u_k u_kᵀ, so P = (3/5)·I − (9/40)·u_k u_kᵀ:
//    trace 9/5 − 9/40 = 1.575, var_c = 3/5 − (9/40)·u_c². z: 3/5 − 3/40 = 0.525. At φ = 45°,
//    u_x² = ¼(1 − a)² = ⅓ − 1/(2√3) and u_y² = ¼(1 + a)² = ⅓ + 1/(2√3), so x, y are
//    0.525 ± 9/(80√3) = 0.525 ± 3√3/80 = 0.5900 / 0.4600 D; the other sensors are this turned by
//    90° (x and y swap). "About 0.525 D" is the mean (and z), with a ±0.065 D spread in x, y.
//  - Two failed sensors j, k with c = u_j·u_k: NᵀN'' = ⅔·I + u_j u_jᵀ + u_k u_kᵀ, eigenvalues
//    5/3 + c along v₊ ∝ u_j + u_k, 5/3 − c along v₋ ∝ u_j − u_k, ⅔ along w ∝ u_j × u_k. Adjacent
//    (Δφ = 90°): c = ⅓; opposite (180°): c = −⅓. Either way c² = 1/9 and the trace is
//    (10/3)/(25/9 − 1/9) + 3/2 = 1.25 + 1.5 = 2.75 D.
//    z: v₊_z² = (2/3)/(1 + c), v₋_z = 0, w_z² = 1 − v₊_z², so
//    var_z = v₊_z²/(5/3 + c) + (3/2)·w_z²: adjacent ½/2 + (3/2)·½ = 1, opposite 1/(4/3) = 0.75.
//    Opposite (sensors 1, 3): v₊ = ẑ; v₋ ∝ (1 − a, −(1 + a), 0), v₋_x² = (2 − √3)/4, and w ⟂ v₋
//    in the xy plane, eigenvalues ½ and 3/2: var_x = [(2 − √3) + 3(2 + √3)]/8 = 1 + √3/4,
//    var_y = 1 − √3/4 = 0.567 / 1.433 D (1, 3 and 2, 4 swap x and y).
//    Adjacent (sensors 1, 2): u_j + u_k = (1, −a, √2·b), u_j − u_k = (−a, −1, 0), so
//    v₊² = (3/8, 1/8, ½), v₋² = (¼, ¾, 0), w² = (3/8, 1/8, ½) and with eigenvalues ½, ¾, 3/2:
//    var_x = 3/16 + 3/16 + 9/16 = 15/16, var_y = 1/16 + 9/16 + 3/16 = 13/16, var_z = 1
//    (0.8125 / 0.9375 / 1 D; other adjacent pairs swap x and y).
//    So the brief's 0.75–1 D is exactly the range of z over all pairs, and of all three
//    components for adjacent pairs.
// closed_form_octa_covariance() below evaluates P = (3/5)I − (9/40)u uᵀ and the two-failure
// eigen-decomposition from the block's axes alone, without the analysis code under test.

/// u_k = n_k × m_k of sensor k of a dual-axis block: the normal of the plane of its two axes.
Vec3 plane_normal(const Block& b, int sensor) {
  const std::vector<int>& ch = b.sensor(sensor).channels;
  return b.axis_inB(ch[0]).cross(b.axis_inB(ch[1]));
}

/// P (units of D) of n4-octa at 45° with the sensors `failed` (one or two) removed, from the
/// closed forms above: one failure (3/5)I − (9/40)uuᵀ; two, Σ v vᵀ/λ over v₊, v₋, w.
Mat3 closed_form_octa_covariance(const Block& b, const std::vector<int>& failed) {
  const Vec3 uj = plane_normal(b, failed[0]);
  if (failed.size() == 1) {
    return 0.6 * Mat3::Identity() - (9.0 / 40.0) * uj * uj.transpose();
  }
  const Vec3 uk = plane_normal(b, failed[1]);
  const double c = uj.dot(uk);
  const Vec3 vp = (uj + uk).normalized();
  const Vec3 vm = (uj - uk).normalized();
  const Vec3 w = uj.cross(uk).normalized();
  return vp * vp.transpose() / (5.0 / 3.0 + c) + vm * vm.transpose() / (5.0 / 3.0 - c) + 1.5 * w * w.transpose();
}

TEST(AnalysisN4Octa, CovariancesMatchTheirClosedFormsForEveryOneAndTwoSensorFailure) {
  const Block b = make_preset("n4-octa");
  // The premises of the closed forms: orthonormal axes per sensor, u_z² = ⅓, u_j·u_k = ⅔cosΔφ + ⅓.
  for (int k = 0; k < 4; ++k) {
    const std::vector<int>& ch = b.sensor(k).channels;
    ASSERT_NEAR(b.axis_inB(ch[0]).dot(b.axis_inB(ch[1])), 0.0, kExact) << "sensor " << k + 1;
    EXPECT_NEAR(plane_normal(b, k).z() * plane_normal(b, k).z(), 1.0 / 3.0, kExact) << "sensor " << k + 1;
    EXPECT_NEAR(plane_normal(b, k).dot(plane_normal(b, (k + 1) % 4)), 1.0 / 3.0, kExact);
    EXPECT_NEAR(plane_normal(b, k).dot(plane_normal(b, (k + 2) % 4)), -1.0 / 3.0, kExact);
  }
  for (int j = 0; j < 4; ++j) {
    const Mat3 p1 = closed_form_octa_covariance(b, {j});
    EXPECT_TRUE(cov_of(single(b, j)).P_D.isApprox(p1, kExact)) << "sensor " << j + 1;
    for (int k = j + 1; k < 4; ++k) {
      const Mat3 p2 = closed_form_octa_covariance(b, {j, k});
      EXPECT_TRUE(cov_of(analyze_failure_set(b, {j, k})).P_D.isApprox(p2, kExact)) << "sensors " << j + 1 << ", " << k + 1;
      const bool opposite = k - j == 2;
      const Vec3 v = p2.diagonal();
      EXPECT_NEAR(v.z(), opposite ? 0.75 : 1.0, kExact);
      EXPECT_NEAR(v.head<2>().minCoeff(), opposite ? 1.0 - std::sqrt(3.0) / 4.0 : 13.0 / 16.0, kExact);
      EXPECT_NEAR(v.head<2>().maxCoeff(), opposite ? 1.0 + std::sqrt(3.0) / 4.0 : 15.0 / 16.0, kExact);
    }
  }
}

TEST(AnalysisN4Octa, OneFailureGivesMeanComponentVariance0525DWithXYSpread) {
  const Block b = make_preset("n4-octa");
  const double kXYSpread = 3.0 * std::sqrt(3.0) / 80.0;  // 0.0650 D: x, y are 0.4600 / 0.5900 D
  for (int s = 0; s < b.sensor_count(); ++s) {
    const Covariance c = cov_of(single(b, s));
    EXPECT_NEAR(c.trace_D / 3.0, 0.525, kExact) << "sensor " << s + 1;
    EXPECT_NEAR(c.variance_D.z(), 0.525, kExact) << "sensor " << s + 1;
    EXPECT_NEAR(std::min(c.variance_D.x(), c.variance_D.y()), 0.525 - kXYSpread, kExact) << "sensor " << s + 1;
    EXPECT_NEAR(std::max(c.variance_D.x(), c.variance_D.y()), 0.525 + kXYSpread, kExact) << "sensor " << s + 1;
  }
}

// Derived above: with two failed the brief's 0.75D–1D is exactly the range of the z component
// over all pairs, and of all three components for two ADJACENT failed sensors (13/16..1 D). Two
// OPPOSITE failed sensors (1,3 or 2,4) leave x, y at 1 ∓ √3/4 = 0.567 / 1.433 D, outside that
// range. The trace is 2.75 D for every pair (c² = 1/9 for both kinds).
TEST(AnalysisN4Octa, TwoFailuresKeepZWithin075To1DAndAdjacentPairsAllComponents) {
  const Block b = make_preset("n4-octa");
  AnalysisOptions opt;
  opt.max_failures = 2;
  const FailureAnalysis fa = analyze_failures(b, opt);
  const FailureSummary& two = fa.summary[2];
  ASSERT_EQ(two.cases, 6);
  ASSERT_EQ(two.observable_cases, 6);
  EXPECT_NEAR(two.z_variance_D->min, 0.75, kExact);
  EXPECT_NEAR(two.z_variance_D->max, 1.0, kExact);
  for (const FailureCase& fc : cases_with(fa, 2)) {
    const Covariance c = cov_of(fc);
    const bool opposite = fc.failed_sensors[1] - fc.failed_sensors[0] == 2;
    if (opposite) {
      EXPECT_NEAR(c.variance_D.head<2>().minCoeff(), 1.0 - std::sqrt(3.0) / 4.0, kExact);
      EXPECT_NEAR(c.variance_D.head<2>().maxCoeff(), 1.0 + std::sqrt(3.0) / 4.0, kExact);
    } else {
      EXPECT_GE(c.variance_D.minCoeff(), 0.75 - kExact);
      EXPECT_LE(c.variance_D.maxCoeff(), 1.0 + kExact);
    }
    EXPECT_NEAR(c.trace_D, 2.75, kExact);
  }
}

TEST(AnalysisN4Octa, AlphaSweepFindsTheOptimumAt45Deg) {
  const AlphaSweep sw = sweep_octa_alpha(1.0);
  ASSERT_EQ(sw.points.size(), 91U);
  EXPECT_EQ(sw.points.front().alpha_deg, 0.0);
  EXPECT_EQ(sw.points.back().alpha_deg, 90.0);
  ASSERT_TRUE(sw.optimum_deg.has_value());
  EXPECT_EQ(*sw.optimum_deg, 45.0);
  EXPECT_NEAR(*sw.minimum_trace_D, 1.125, kExact);
  // The all-working and the worst single-failure trace are both smallest at 45°.
  const auto worst_min = std::min_element(sw.points.begin(), sw.points.end(), [](const auto& a, const auto& b) {
    return *a.worst_single_failure_trace_D < *b.worst_single_failure_trace_D;
  });
  EXPECT_EQ(worst_min->alpha_deg, 45.0);
  EXPECT_NEAR(*worst_min->worst_single_failure_trace_D, 9.0 / 5.0 - 9.0 / 40.0, kExact);  // 1.575, derived above
}

TEST(AnalysisN4Octa, AlphaAndItsMirrorHaveTheSameCovarianceSpectrumSoTheSweepStopsAt90) {
  for (const double alpha : {7.0, 30.0, 61.0, 89.0}) {
    const Block a = make_preset("n4-octa:" + std::to_string(alpha));
    const Block mirror = make_preset("n4-octa:" + std::to_string(180.0 - alpha));
    const Mat3 Pa = ls_accuracy(a, a.all_channels()).covariance->P_D;
    const Mat3 Pm = ls_accuracy(mirror, mirror.all_channels()).covariance->P_D;
    const Vec3 ea = Eigen::SelfAdjointEigenSolver<Mat3>(Pa).eigenvalues();
    const Vec3 em = Eigen::SelfAdjointEigenSolver<Mat3>(Pm).eigenvalues();
    EXPECT_TRUE(ea.isApprox(em, kExact)) << "alpha " << alpha << ": " << ea.transpose() << " vs " << em.transpose();
  }
}

TEST(AnalysisN4Octa, AlphaSweepEndPointIsKeptWhenTheStepDoesNotDivide90) {
  const AlphaSweep sw = sweep_octa_alpha(7.0);
  ASSERT_EQ(sw.points.size(), 14U);  // 0, 7, ..., 84, then 90
  EXPECT_EQ(sw.points[12].alpha_deg, 84.0);
  EXPECT_EQ(sw.points[13].alpha_deg, 90.0);
}

// ------------------------------------------------------------------ six-sensor cone

// cone:6 is the construction; the printed n6-cone has entries rounded to 6 decimals. A ±5e-7
// change per entry moves NᵀN by at most 6·2·5e-7 = 6e-6 per entry; the worst covariance in these
// cases has eigenvalue 3 D, so the covariance moves by ≲ 3²·3·6e-6 ≈ 2e-4 D in the worst case
// (first-order bound ‖P‖²·‖ΔNᵀN‖_F). 5e-4 D covers it and is still 40 times finer than the
// two-decimal figures checked.
constexpr double kPrinted = 5e-4;

void expect_six_cone_figures(const Block& b, double tol) {
  AnalysisOptions opt;
  opt.max_failures = 2;
  const FailureAnalysis fa = analyze_failures(b, opt);
  ASSERT_EQ(fa.cases.size(), 1U + 6U + 15U);
  EXPECT_NEAR(cov_of(fa.cases[0]).trace_D, 1.5, tol);
  for (int c = 0; c < 3; ++c) {
    EXPECT_NEAR(cov_of(fa.cases[0]).variance_D(c), 0.5, tol);
  }
  const FailureSummary& one = fa.summary[1];
  EXPECT_NEAR(one.trace_D->min, 2.0, tol);
  EXPECT_NEAR(one.trace_D->max, 2.0, tol);
  const double x_lo = std::min(one.x_variance_D->min, one.y_variance_D->min);
  const double x_hi = std::max(one.x_variance_D->max, one.y_variance_D->max);
  EXPECT_NEAR(x_lo, 0.5, tol);
  EXPECT_NEAR(x_hi, 5.0 / 6.0, tol);  // the brief's 0.83 D
  EXPECT_NEAR(one.z_variance_D->min, 2.0 / 3.0, tol);
  EXPECT_NEAR(one.z_variance_D->max, 2.0 / 3.0, tol);
  const FailureSummary& two = fa.summary[2];
  EXPECT_EQ(two.observable_cases, 15);
  EXPECT_NEAR(two.trace_D->min, 2.5, tol);
  EXPECT_NEAR(two.trace_D->max, 4.1, tol);
}

TEST(AnalysisSixCone, TraceIs15And2And25To41DForZeroOneTwoFailures) { expect_six_cone_figures(make_preset("cone:6"), kExact); }

TEST(AnalysisSixCone, PrintedMatrixN6GivesTheSameFiguresWithinItsRounding) {
  expect_six_cone_figures(make_preset("n6-cone"), kPrinted);
}

// cone:6 in closed form: axes n_k at polar θ (cos²θ = ⅓, sin²θ = ⅔) and azimuth 60°·k, so
// NᵀN = Σ n nᵀ = diag(6·⅔·½, 6·⅔·½, 6·⅓) = 2·I: P = I/2, trace 1.5 D.
//  - One failed sensor k: NᵀN' = 2I − n nᵀ, eigenvalue 1 along n and 2 across it, so
//    P = I/2 + n nᵀ/2: trace 2 D, var_z = ½ + ⅓·½ = ⅔ D, var_x = ½ + ⅓cos²φ_k ∈ {5/6, 7/12},
//    var_y = ½ + ⅓sin²φ_k ∈ {½, ¾}: x, y span 0.5 … 5/6 D (the brief's 0.83 D).
//  - Two failed sensors j, k with c = n_j·n_k = cos²θ + sin²θ·cos Δφ = ⅓ + ⅔ cos Δφ: the pair's
//    share has eigenvalues 1 ± c, so NᵀN'' has 1 − c, 1 + c and 2, and the trace is
//    1/(1 − c) + 1/(1 + c) + ½ = 2/(1 − c²) + ½. Adjacent (60°): c = ⅔, 2/(5/9) + ½ = 4.1 D;
//    every second (120°): c = 0, 2.5 D; opposite (180°): c = −⅓, 2/(8/9) + ½ = 2.75 D.
TEST(AnalysisSixCone, AdjacentPairIsTheWorstAndEverySecondPairTheBest) {
  const Block b = make_preset("cone:6");
  // The closed form's c from the axes themselves, and its trace, without the analysis code.
  const auto closed_form_trace = [&b](int j, int k) {
    const double c = b.axis_inB(j).dot(b.axis_inB(k));
    return 2.0 / (1.0 - c * c) + 0.5;
  };
  EXPECT_NEAR(closed_form_trace(0, 1), 4.1, kExact);
  EXPECT_NEAR(closed_form_trace(0, 2), 2.5, kExact);
  EXPECT_NEAR(closed_form_trace(0, 3), 2.75, kExact);
  EXPECT_NEAR(cov_of(analyze_failure_set(b, {0, 1})).trace_D, 4.1, kExact);
  EXPECT_NEAR(cov_of(analyze_failure_set(b, {0, 2})).trace_D, 2.5, kExact);
  EXPECT_NEAR(cov_of(analyze_failure_set(b, {0, 3})).trace_D, 2.75, kExact);
}

// ------------------------------------------------------------------ rank and unobservable cases

void expect_not_observable(const FailureCase& fc, int rank) {
  EXPECT_EQ(fc.accuracy.rank, rank);
  EXPECT_FALSE(fc.accuracy.observable);
  EXPECT_FALSE(fc.accuracy.covariance.has_value());
  EXPECT_EQ(fc.parity_dim, -1);
  EXPECT_FALSE(fc.detectable);
  EXPECT_FALSE(fc.isolable);
  EXPECT_FALSE(fc.worst_mdb_inSigma.has_value());
}

TEST(AnalysisRank, TriadWithAnyFailureIsNotObservableAndCarriesNoNumbers) {
  AnalysisOptions opt;
  opt.max_failures = 3;
  const FailureAnalysis fa = analyze_failures(make_preset("triad"), opt);
  ASSERT_EQ(fa.cases.size(), 8U);
  EXPECT_TRUE(fa.cases[0].accuracy.observable);
  for (std::size_t i = 1; i < fa.cases.size(); ++i) {
    expect_not_observable(fa.cases[i], 3 - static_cast<int>(fa.cases[i].failed_sensors.size()));
  }
  EXPECT_FALSE(fa.summary[1].trace_D.has_value());
  EXPECT_EQ(fa.summary[1].observable_cases, 0);
}

TEST(AnalysisRank, FourConeLosesObservabilityWithAnyTwoFailed) {
  const FailureAnalysis fa = analyze_failures(make_preset("cone:4"));
  for (const FailureCase& fc : cases_with(fa, 2)) {
    expect_not_observable(fc, 2);
  }
  EXPECT_EQ(fa.summary[1].observable_cases, 4);
}

TEST(AnalysisRank, PrintedN4LosesObservabilityWhenOppositeSensorsFail) {
  const Block b = make_preset("n4-thesis");
  expect_not_observable(analyze_failure_set(b, {0, 2}), 2);
  expect_not_observable(analyze_failure_set(b, {1, 3}), 2);
  EXPECT_TRUE(analyze_failure_set(b, {0, 1}).accuracy.observable);
}

TEST(AnalysisRank, OctaWithThreeFailedIsNotObservable) {
  AnalysisOptions opt;
  opt.max_failures = 3;
  const FailureAnalysis fa = analyze_failures(make_preset("n4-octa"), opt);
  EXPECT_EQ(fa.summary[3].cases, 4);
  EXPECT_EQ(fa.summary[3].observable_cases, 0);
}

// A third axis tilted ε out of the x-y plane: relative singular value ≈ ε/√2·(…). Far below the
// tolerance it is rank 2 (no huge variance is reported); well above it, the z variance is
// finite and of order 1/ε².
TEST(AnalysisRank, NearlyCoplanarAxesAreDecidedBySingularValuesNotDeterminant) {
  const auto block_with_tilt = [](double eps) {
    std::vector<Vec3> axes{Vec3::UnitX(), Vec3::UnitY(), Vec3(1.0, 1.0, eps).normalized(), Vec3::UnitZ()};
    std::vector<Sensor> sensors;
    for (int k = 0; k < 4; ++k) {
      sensors.push_back({"S" + std::to_string(k + 1), SensorKind::kSingleAxis, {k}});
    }
    return Block("tilt", axes, sensors);
  };
  const Block flat = block_with_tilt(1e-13);
  expect_not_observable(analyze_failure_set(flat, {3}), 2);
  const Block tilted = block_with_tilt(1e-4);
  const FailureCase fc = analyze_failure_set(tilted, {3});
  ASSERT_TRUE(fc.accuracy.observable);
  EXPECT_GT(cov_of(fc).variance_D.z(), 1e7);
  EXPECT_TRUE(std::isfinite(cov_of(fc).variance_D.z()));
}

TEST(AnalysisRank, CovarianceAgreesWithASolveOfTheNormalEquations) {
  const Block b = make_preset("dodeca6");
  const int failed[] = {1, 4};
  const ChannelMask working = b.without_sensors(failed);
  const LsAccuracy acc = ls_accuracy(b, working);
  MatN3 N_w(working.count(), 3);
  for (int c = 0, r = 0; c < b.channel_count(); ++c) {
    if (working.test(c)) {
      N_w.row(r++) = b.axis_inB(c).transpose();
    }
  }
  const Mat3 normal = N_w.transpose() * N_w;
  const Mat3 P = normal.ldlt().solve(Mat3::Identity());
  EXPECT_TRUE(acc.covariance->P_D.isApprox(P, 1e-12));
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(P);
  EXPECT_NEAR(acc.covariance->max_eigenvalue_D, eig.eigenvalues().maxCoeff(), 1e-12);
  EXPECT_NEAR(acc.covariance->trace_D, P.trace(), 1e-12);
}

// ------------------------------------------------------------------ detection

TEST(AnalysisFdi, SixConeDetectsAndIsolatesUntilTwoFailedThenOnlyDetects) {
  AnalysisOptions opt;
  opt.max_failures = 3;
  const FailureAnalysis fa = analyze_failures(make_preset("cone:6"), opt);
  EXPECT_EQ(fa.summary[0].isolable_cases, 1);
  EXPECT_EQ(fa.summary[1].isolable_cases, 6);   // 5 channels: parity space of dimension 2
  EXPECT_EQ(fa.summary[2].detectable_cases, 15);  // 4 channels: dimension 1, detect only
  EXPECT_EQ(fa.summary[2].isolable_cases, 0);
  EXPECT_EQ(fa.summary[3].detectable_cases, 0);   // 3 channels: no parity space
  EXPECT_EQ(fa.summary[3].observable_cases, 20);
  for (const FailureCase& fc : cases_with(fa, 3)) {
    EXPECT_EQ(fc.parity_dim, 0);
    EXPECT_FALSE(fc.worst_mdb_inSigma.has_value());
  }
}

// With R = D·I a bias b on channel j adds b²(1 − h_jj)/D to the parity statistic's
// non-centrality, h_jj = n_jᵀ(NᵀN)⁻¹n_j. All six cone channels have h_jj = 3/6, so the MDB is
// √(λ/(1 − ½)) σ with λ the non-centrality the chi-square test (3 dof) detects.
TEST(AnalysisFdi, MinimumDetectableBiasOfSixConeFollowsFromLeverage) {
  AnalysisOptions opt;
  opt.max_failures = 0;
  const FailureCase fc = analyze_failures(make_preset("cone:6"), opt).cases[0];
  ASSERT_TRUE(fc.worst_mdb_inSigma.has_value());
  const double lambda = stats::detectable_noncentrality(opt.p_fa, opt.p_md, 3.0);
  EXPECT_NEAR(*fc.worst_mdb_inSigma, std::sqrt(lambda / 0.5), 1e-9 * std::sqrt(lambda / 0.5));
}

// ------------------------------------------------------------------ rotation sweep

TEST(AnalysisRotation, EqualisationFunctionalIsTheSpreadAboutTheMean) {
  EXPECT_NEAR(equalisation_functional(Vec3(1.0, 2.0, 3.0)), 2.0, kExact);
  EXPECT_NEAR(equalisation_functional(Vec3(0.7, 0.7, 0.7)), 0.0, kExact);
}

TEST(AnalysisRotation, SweepPointMatchesTheStaticallyRotatedPreset) {
  const RotationSweep sw = sweep_rotation(make_preset("cone:6"), 0, 1.0);
  ASSERT_EQ(sw.points.size(), 360U);
  const Block turned = make_preset("cone:6:30");
  const FailureCase fc = single(turned, 0);
  EXPECT_NEAR(*sw.points[30].I_D2, equalisation_functional(cov_of(fc).variance_D), kExact);
}

// Our convention: sensor k of cone:N at azimuth 360°(k−1)/N, rotation counter-clockwise about
// +z. With sensor 1 failed the remaining set is symmetric about x, so x and y variances are
// equal (I minimal) at 45° for every N. The original quotes 45°, 27°, 15° for N = 4, 5, 6; those
// come out when sensor N (at azimuth −360°/N) is the failed one, i.e. the original numbers its
// sensors the other way round.
TEST(AnalysisRotation, FirstSensorFailedIsEqualisedAt45DegForFourFiveAndSixSensors) {
  for (const char* spec : {"cone:4", "cone:5", "cone:6"}) {
    const RotationSweep sw = sweep_rotation(make_preset(spec), 0, 1.0);
    ASSERT_TRUE(sw.optimum_deg.has_value()) << spec;
    EXPECT_EQ(*sw.optimum_deg, 45.0) << spec;
    EXPECT_LT(*sw.minimum_I_D2, kExact) << spec;
  }
}

TEST(AnalysisRotation, LastSensorFailedReproducesTheOriginals45And27And15Deg) {
  const std::vector<std::pair<const char*, double>> expected{{"cone:4", 45.0}, {"cone:5", 27.0}, {"cone:6", 15.0}};
  for (const auto& [spec, angle] : expected) {
    const Block b = make_preset(spec);
    const RotationSweep sw = sweep_rotation(b, b.sensor_count() - 1, 1.0);
    ASSERT_TRUE(sw.optimum_deg.has_value()) << spec;
    EXPECT_EQ(*sw.optimum_deg, angle) << spec;
  }
}

// Σ_j I_j: each I_j = c + 2d_j² with d_j ∝ cos(2θ + 2φ_j); summed over φ_j = 360°j/N the
// 4θ-harmonics cancel unless N divides 4. So the original's "constant" holds for 5 and 6
// sensors and fails for 4, where all four cases are equalised at once (sum 0 at 45°).
TEST(AnalysisRotation, SumOverSingleFailuresIsConstantForFiveAndSixButNotFourSensors) {
  const RotationSweep five = sweep_rotation(make_preset("cone:5"), 0, 1.0);
  const RotationSweep six = sweep_rotation(make_preset("cone:6"), 0, 1.0);
  const RotationSweep four = sweep_rotation(make_preset("cone:4"), 0, 1.0);
  ASSERT_TRUE(five.sum_I_D2 && six.sum_I_D2 && four.sum_I_D2);
  EXPECT_NEAR(five.sum_I_D2->max - five.sum_I_D2->min, 0.0, kExact);
  EXPECT_NEAR(five.sum_I_D2->min, 0.45, kExact);
  EXPECT_NEAR(six.sum_I_D2->max - six.sum_I_D2->min, 0.0, kExact);
  EXPECT_NEAR(six.sum_I_D2->min, 1.0 / 6.0, kExact);
  EXPECT_NEAR(four.sum_I_D2->min, 0.0, kExact);
  EXPECT_NEAR(four.sum_I_D2->max, 4.5, kExact);
}

TEST(AnalysisRotation, TriadWithAFailedSensorHasNoOptimum) {
  const RotationSweep sw = sweep_rotation(make_preset("triad"), 2, 10.0);
  EXPECT_EQ(sw.points.size(), 36U);
  EXPECT_FALSE(sw.optimum_deg.has_value());
  EXPECT_FALSE(sw.sum_I_D2.has_value());
  for (const RotationPoint& p : sw.points) {
    EXPECT_FALSE(p.I_D2.has_value());
    EXPECT_FALSE(p.variance_D.has_value());
  }
}

TEST(AnalysisRotation, RejectsAStepOutsideItsRangeAndAnUnknownSensor) {
  const Block b = make_preset("cone:6");
  EXPECT_THROW(sweep_rotation(b, 0, 0.0), std::invalid_argument);
  EXPECT_THROW(sweep_rotation(b, 0, 400.0), std::invalid_argument);
  EXPECT_THROW(sweep_rotation(b, 6, 1.0), std::invalid_argument);
  EXPECT_THROW(sweep_rotation(b, -1, 1.0), std::invalid_argument);
}

// ------------------------------------------------------------------ reliability

double binomial_tail(int n, int k_min, double p) {
  double sum = 0.0;
  for (int k = k_min; k <= n; ++k) {
    sum += std::tgamma(n + 1.0) / (std::tgamma(k + 1.0) * std::tgamma(n - k + 1.0)) * std::pow(p, k) *
           std::pow(1.0 - p, n - k);
  }
  return sum;
}

constexpr double kLambda_per_h = 1e-4;
constexpr double kHours = 5000.0;

TEST(AnalysisReliability, TriadWorksOnlyWhileEverySensorWorks) {
  const Reliability r = reliability(make_preset("triad"), kLambda_per_h, kHours);
  ASSERT_EQ(r.grid.size(), static_cast<std::size_t>(kDefaultReliabilityGridPoints));
  for (const ReliabilityPoint& p : r.grid) {
    EXPECT_NEAR(p.p_works, std::exp(-3.0 * kLambda_per_h * p.t_h), kExact) << "t " << p.t_h;
    EXPECT_EQ(p.p_detect, 0.0);
    EXPECT_EQ(p.p_isolate, 0.0);
  }
  EXPECT_EQ(r.grid.front().t_h, 0.0);
  EXPECT_EQ(r.at_end.t_h, kHours);
  EXPECT_NEAR(r.at_end.p_works, std::exp(-3.0 * kLambda_per_h * kHours), kExact);
}

// cone:4: any 3 of its axes are independent and 2 never are, so it works with ≤ 1 failed
// sensor; it detects only with all 4 (parity dimension 1) and never isolates.
TEST(AnalysisReliability, FourConeMatchesTheBinomialClosedForm) {
  const Reliability r = reliability(make_preset("cone:4"), kLambda_per_h, kHours);
  for (const ReliabilityPoint& pt : r.grid) {
    const double p = std::exp(-kLambda_per_h * pt.t_h);
    EXPECT_NEAR(pt.p_works, std::pow(p, 4) + 4.0 * std::pow(p, 3) * (1.0 - p), kExact);
    EXPECT_NEAR(pt.p_detect, std::pow(p, 4), kExact);
    EXPECT_EQ(pt.p_isolate, 0.0);
  }
}

// cone:6: no plane holds three of its axes, so it works with ≥ 3 sensors, detects with ≥ 4 and
// isolates with ≥ 5.
TEST(AnalysisReliability, SixConeMatchesTheBinomialClosedForm) {
  const Reliability r = reliability(make_preset("cone:6"), kLambda_per_h, kHours);
  for (const ReliabilityPoint& pt : r.grid) {
    const double p = std::exp(-kLambda_per_h * pt.t_h);
    EXPECT_NEAR(pt.p_works, binomial_tail(6, 3, p), kExact);
    EXPECT_NEAR(pt.p_detect, binomial_tail(6, 4, p), kExact);
    EXPECT_NEAR(pt.p_isolate, binomial_tail(6, 5, p), kExact);
  }
  EXPECT_EQ(r.counts[3].working, 20);
  EXPECT_EQ(r.counts[4].working, 0);
}

TEST(AnalysisReliability, OctaWorksWithUpToTwoFailedDualAxisSensors) {
  const Reliability r = reliability(make_preset("n4-octa"), kLambda_per_h, kHours);
  const double p = std::exp(-kLambda_per_h * kHours);
  EXPECT_NEAR(r.at_end.p_works, binomial_tail(4, 2, p), kExact);
  ASSERT_EQ(r.counts.size(), 5U);
  EXPECT_EQ(r.counts[2].working, 6);
  EXPECT_EQ(r.counts[3].working, 0);
}

TEST(AnalysisReliability, RejectsNegativeRateAndNonPositiveDuration) {
  const Block b = make_preset("cone:6");
  EXPECT_THROW(reliability(b, -1e-4, 100.0), std::invalid_argument);
  EXPECT_THROW(reliability(b, 1e-4, 0.0), std::invalid_argument);
  EXPECT_THROW(reliability(b, std::numeric_limits<double>::infinity(), 100.0), std::invalid_argument);
  EXPECT_THROW(reliability(b, 1e-4, 100.0, 1), std::invalid_argument);
}

// ------------------------------------------------------------------ enumeration

TEST(AnalysisFailures, EnumeratesEveryCombinationInLexicographicOrder) {
  AnalysisOptions opt;
  opt.max_failures = 2;
  const FailureAnalysis fa = analyze_failures(make_preset("cone:5"), opt);
  ASSERT_EQ(fa.cases.size(), 1U + 5U + 10U);
  EXPECT_TRUE(fa.cases[0].failed_sensors.empty());
  EXPECT_EQ(fa.cases[1].failed_sensors, std::vector<int>{0});
  EXPECT_EQ(fa.cases[6].failed_sensors, (std::vector<int>{0, 1}));
  EXPECT_EQ(fa.cases.back().failed_sensors, (std::vector<int>{3, 4}));
  EXPECT_EQ(fa.summary.size(), 3U);
}

TEST(AnalysisFailures, RejectsMaxFailuresBeyondTheSensorCountAndBadProbabilities) {
  const Block b = make_preset("triad");
  AnalysisOptions opt;
  opt.max_failures = 4;
  EXPECT_THROW(analyze_failures(b, opt), std::invalid_argument);
  opt.max_failures = 1;
  opt.p_fa = 0.0;
  EXPECT_THROW(analyze_failures(b, opt), std::invalid_argument);
  EXPECT_THROW(analyze_failure_set(b, {3}), std::invalid_argument);
  EXPECT_THROW(analyze_failure_set(b, {1, 1}), std::invalid_argument);
}

TEST(AnalysisFailures, DualAxisFailureRemovesBothChannels) {
  const Block b = make_preset("n4-octa");
  const FailureCase fc = single(b, 2);
  EXPECT_EQ(fc.accuracy.working_channels, 6);
  EXPECT_FALSE(fc.working.test(4));
  EXPECT_FALSE(fc.working.test(5));
  EXPECT_EQ(fc.parity_dim, 3);
}

}  // namespace
}  // namespace redlab::estimators::analysis
