// The session report's statistics (rig/session_report.hpp) on sessions with a known truth: a
// synthetic table program (tests/support/synthetic_positions.hpp) holding n4-octa at six
// attitudes with white Gaussian channel noise of known covariance R, replayed as recorded.
//   - the positions found are the attitudes held, with the commanded attitude and the truth;
//   - the linear unbiased estimators (least squares, max likelihood) have a bias within k·SE of
//     zero, i.e. their mean estimate is the known truth;
//   - their variance is the closed form of their error covariance, and the bias's SE is what that
//     variance gives for the position's sets, σ_a/√n;
//   - every set at rest is in one position, counted as the live run statistics count them;
//   - positions from polls: a link gap and a move each end one; a session never at rest has none.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numeric>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_report.hpp"
#include "synthetic_positions.hpp"

namespace {

namespace fs = std::filesystem;
using redlab::Mat3;
using redlab::MatN3;
using redlab::MatNN;
using redlab::Vec3;
using redlab::kDegToRad;
namespace rig = redlab::rig;
namespace test = redlab::test;

fs::path temp_file(const std::string& name) {
  const fs::path p = fs::path(testing::TempDir()) / (name + "_" + std::to_string(::getpid()) + ".sqlite");
  fs::remove(p);
  return p;
}

/// Six attitudes, 2 s each, at 500 Hz: 1000 sets a position.
test::SyntheticProgram six_positions() {
  test::SyntheticProgram p;
  for (const auto& [roll, pitch] : {std::pair{0.0, 0.0}, {30.0, 0.0}, {0.0, 45.0}, {-60.0, 20.0}, {90.0, 0.0},
                                    {10.0, -80.0}}) {
    p.holds.push_back({rig::TableAngles{roll * kDegToRad, pitch * kDegToRad}, 2.0});
  }
  p.seed = 7;
  return p;
}

/// One report for the whole file (the replay is deterministic).
const rig::SessionReport& six_report() {
  static const rig::SessionReport r = [] {
    const fs::path f = temp_file("session_report_six");
    test::write_synthetic_program(f, six_positions());
    return rig::make_session_report(f);
  }();
  return r;
}

/// The error covariance of a linear estimator f̂ = G·y under channel noise R: G R Gᵀ ((m/s²)²).
Mat3 error_covariance(const Eigen::MatrixXd& G, const MatNN& R) { return G * R * G.transpose(); }

TEST(SessionReport, FindsThePositionsThatWereCommandedWithTheirTruth) {
  const rig::SessionReport& r = six_report();
  const test::SyntheticProgram p = six_positions();
  ASSERT_TRUE(r.run.finished) << r.run.failure;
  ASSERT_EQ(r.positions.size(), p.holds.size());
  for (std::size_t i = 0; i < p.holds.size(); ++i) {
    const rig::ReportPosition& pos = r.positions[i];
    const rig::TableAngles& held = p.holds[i].angles;
    EXPECT_EQ(pos.number, static_cast<int>(i) + 1);
    // The polls carry the held attitude exactly, so the position's is that one to rounding.
    EXPECT_NEAR(pos.actual.roll_rad, held.roll_rad, 1e-12) << "position " << i + 1;
    EXPECT_NEAR(pos.actual.pitch_rad, held.pitch_rad, 1e-12) << "position " << i + 1;
    ASSERT_TRUE(pos.commanded.has_value()) << "position " << i + 1;
    EXPECT_NEAR(pos.commanded->roll_rad, held.roll_rad, 1e-12);
    EXPECT_NEAR(pos.commanded->pitch_rad, held.pitch_rad, 1e-12);
    const Vec3 f = rig::static_specific_force_inB(held, Mat3::Identity());
    EXPECT_LT((pos.f_true_inB - f).norm(), 1e-9) << "position " << i + 1;
    // A hold of 2 s at 500 Hz: 1000 sets, less the first poll interval or two (the truth wants the
    // poll before its bracket at rest too) and the last (the move's first poll ends the rest).
    EXPECT_GT(pos.sets, 850U) << "position " << i + 1;
    EXPECT_LE(pos.sets, 1000U) << "position " << i + 1;
  }
  // Every set with a truth is in a position, and counted as the live run statistics count them.
  const std::uint64_t placed = std::accumulate(r.positions.begin(), r.positions.end(), std::uint64_t{0},
                                               [](std::uint64_t s, const rig::ReportPosition& x) { return s + x.sets; });
  EXPECT_EQ(placed, r.sets_at_rest);
  EXPECT_EQ(r.sets_at_rest, r.run.stats.samples_with_truth);
  EXPECT_EQ(r.sets_at_rest + r.sets_moving + r.sets_without_truth, r.run.stats.samples);
  EXPECT_GT(r.sets_moving, 0U);  // the five moves
  EXPECT_TRUE(r.caveats.empty()) << r.caveats.front();
  // The series: at most kReportPlotBins bins, every set in one.
  EXPECT_LE(r.trace.t_s.size(), rig::kReportPlotBins);
  EXPECT_EQ(std::accumulate(r.trace.sets.begin(), r.trace.sets.end(), std::uint64_t{0}), r.run.stats.samples);
}

TEST(SessionReport, LinearEstimatorsAreUnbiasedWithTheVarianceAndStandardErrorOfTheirNoise) {
  const rig::SessionReport& r = six_report();
  ASSERT_EQ(r.positions.size(), 6U);
  const rig::SessionConfig config = test::synthetic_config(500.0);
  const redlab::estimators::Block& block = config.pipeline.block;
  // R as the synthetic readings have it: the nominal noise, plus the rounding to counts (a
  // uniform error of one count, LSB²/12 per channel, independent of the noise at these levels).
  MatNN R = config.pipeline.noise.R();
  for (int c = 0; c < block.channel_count(); ++c) {
    const double lsb = config.pipeline.conversion[static_cast<std::size_t>(c)].scale_mps2_per_count;
    R(c, c) += lsb * lsb / 12.0;
  }
  const MatN3 N = block.N();
  // Least squares G = (NᵀN)⁻¹Nᵀ; maximum likelihood G = (NᵀR⁻¹N)⁻¹NᵀR⁻¹ with the pipeline's R.
  const Eigen::MatrixXd G_ls = (N.transpose() * N).ldlt().solve(N.transpose());
  const MatNN R_pipe = config.pipeline.noise.R();
  const Eigen::MatrixXd RinvN = R_pipe.ldlt().solve(N);
  const Eigen::MatrixXd G_ml = (N.transpose() * RinvN).ldlt().solve(RinvN.transpose());
  const std::array<std::pair<redlab::estimators::BankEstimator, Eigen::MatrixXd>, 2> linear{
      std::pair{redlab::estimators::BankEstimator::kLeastSquares, G_ls},
      std::pair{redlab::estimators::BankEstimator::kMaxLikelihood, G_ml}};

  double z2_sum = 0.0;
  int z_count = 0;
  double se_ratio_sum = 0.0;
  double var_ratio_sum = 0.0;
  int ratio_count = 0;
  for (const rig::ReportPosition& pos : r.positions) {
    for (const auto& [which, G] : linear) {
      const rig::ReportEstimatorStats& e = pos.estimators[redlab::estimators::slot(which)];
      ASSERT_EQ(e.batches, rig::kReportBatches);
      ASSERT_EQ(e.sets, pos.sets);
      const Mat3 P = error_covariance(G, R);
      for (int a = 0; a < 3; ++a) {
        const rig::ReportAxisStats& s = e.axis[static_cast<std::size_t>(a)];
        // Bias: the batch means are 20 independent means of 1/20 of the sets each, so bias/SE is
        // Student's t with 19 degrees of freedom. |t₁₉| > 5 has probability 8e-5: over the 36
        // checks here a false failure has odds of 0.3 %, while a real bias of 5 SE (3e-4 m/s²
        // here, a fraction of one count) is caught.
        const double z = s.bias_mps2 / s.bias_se_mps2;
        EXPECT_LT(std::abs(z), 5.0) << e.name << " position " << pos.number << " axis " << a << ": bias "
                                    << s.bias_mps2 << " ± " << s.bias_se_mps2;
        z2_sum += z * z;
        ++z_count;
        // The SE against σ_a/√n: an SE from 20 batches scatters by 1/√(2·19) = 16 % (rel.), so a
        // single ratio is within [0.5, 1.6] at 3σ.
        const double se_expected = std::sqrt(P(a, a) / static_cast<double>(e.sets));
        const double se_ratio = s.bias_se_mps2 / se_expected;
        EXPECT_GT(se_ratio, 0.5) << e.name << " position " << pos.number << " axis " << a;
        EXPECT_LT(se_ratio, 1.6) << e.name << " position " << pos.number << " axis " << a;
        se_ratio_sum += se_ratio;
        // The variance against the closed form: from ~950 white sets it scatters by √(2/950) =
        // 4.6 % (rel.); within 20 % is 4σ.
        const double var_ratio = s.variance_m2ps4 / P(a, a);
        EXPECT_NEAR(var_ratio, 1.0, 0.2) << e.name << " position " << pos.number << " axis " << a;
        var_ratio_sum += var_ratio;
        // The variance's own SE is about the variance's scatter: √(2/n)·variance, within a factor 2.
        const double var_se_expected = std::sqrt(2.0 / static_cast<double>(e.sets)) * P(a, a);
        EXPECT_GT(s.variance_se_m2ps4, 0.5 * var_se_expected);
        EXPECT_LT(s.variance_se_m2ps4, 2.0 * var_se_expected);
        ++ratio_count;
      }
    }
  }
  const double mean_z2 = z2_sum / z_count;
  const double mean_se_ratio = se_ratio_sum / ratio_count;
  const double mean_var_ratio = var_ratio_sum / ratio_count;
  std::printf("bias/SE: mean z² %.3f over %d; SE / (σ/√n): mean %.3f; variance / closed form: mean %.3f\n",
              mean_z2, z_count, mean_se_ratio, mean_var_ratio);
  // E[t₁₉²] = 19/17 = 1.12; LS and ML see the same noise (R is nearly isotropic), so the 36 are
  // about 18 independent values: the mean of 18 t² has a spread of about 0.4; [0.3, 2.5] is wide
  // of it. The mean of the 36 SE ratios (≈18 independent, 16 % each) is within 1 ± 0.15 at 4σ,
  // the mean variance ratio (≈18 independent, 4.6 % each) within 1 ± 0.05 at 4σ.
  EXPECT_GT(mean_z2, 0.3);
  EXPECT_LT(mean_z2, 2.5);
  EXPECT_NEAR(mean_se_ratio, 1.0, 0.15);
  EXPECT_NEAR(mean_var_ratio, 1.0, 0.05);
}

TEST(SessionReport, PositionsFromPollsEndAtAMoveAndAtALinkGap) {
  const std::int64_t zero = 1'000'000'000;
  const std::int64_t dt = 50'000'000;
  std::vector<rig::TablePoll> polls;
  std::int64_t t = zero;
  const auto add = [&](int count, bool rest, double roll, bool gap = false) {
    for (int i = 0; i < count; ++i, t += dt) polls.push_back(rig::TablePoll{t, gap, rest && !gap, gap ? 0.0 : roll, 0.0});
  };
  add(10, true, 0.0);         // position 1
  add(3, false, 0.2);         // moving
  add(10, true, 0.4);         // position 2 ...
  add(1, false, 0.0, true);   // ... ended by a gap
  add(10, true, 0.4);         // position 3: the same attitude, after the gap
  const std::vector<rig::ReportPosition> p = rig::table_positions(polls, Mat3::Identity(), {}, zero);
  ASSERT_EQ(p.size(), 3U);
  EXPECT_NEAR(p[0].actual.roll_rad, 0.0, 1e-12);
  EXPECT_NEAR(p[1].actual.roll_rad, 0.4, 1e-12);
  EXPECT_NEAR(p[2].actual.roll_rad, 0.4, 1e-12);
  // The first at-rest interval needs the poll before it at rest too: a position of 10 polls spans
  // their last 8 intervals.
  EXPECT_NEAR(p[0].start_s, 0.05, 1e-9);
  EXPECT_NEAR(p[0].end_s, 0.45, 1e-9);
  EXPECT_LT(p[1].end_s, p[2].start_s);
}

TEST(SessionReport, ASessionNeverAtRestHasNoPositionsAndStillReplays) {
  test::SyntheticProgram p = six_positions();
  p.holds.resize(2);
  p.never_at_rest = true;
  const fs::path f = temp_file("session_report_moving");
  const std::uint64_t sets = test::write_synthetic_program(f, p);
  const rig::SessionReport r = rig::make_session_report(f);
  EXPECT_TRUE(r.run.finished);
  EXPECT_EQ(r.run.stats.samples, sets);
  EXPECT_TRUE(r.positions.empty());
  EXPECT_EQ(r.sets_at_rest, 0U);
  EXPECT_FALSE(r.trace.t_s.empty());
  for (const double e : r.trace.error_rms_mps2[0]) EXPECT_TRUE(std::isnan(e));
}

TEST(SessionReport, AFileThatIsNotASessionIsRefused) {
  const fs::path f = temp_file("session_report_not");
  { std::FILE* out = std::fopen(f.c_str(), "w"); ASSERT_NE(out, nullptr); std::fputs("not a database\n", out); std::fclose(out); }
  EXPECT_THROW(rig::make_session_report(f), rig::SessionFileError);
  EXPECT_THROW(rig::make_session_report(temp_file("session_report_missing")), rig::SessionFileError);
}

}  // namespace
