#include "redlab/rig/session_study.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/running_moments.hpp"

namespace redlab::rig {

namespace {

constexpr double kSessionStudyNaN = std::numeric_limits<double>::quiet_NaN();

/// One estimator of a position in the study's shape, without the ratios to LS.
estimators::EstimatorStats session_study_estimator(const ReportEstimatorStats& e) {
  estimators::EstimatorStats st;
  st.name = std::string(e.name);
  double variance_sum = 0.0;
  double systematic_sq = 0.0;
  Vec3 bias = Vec3::Zero();
  for (std::size_t a = 0; a < 3; ++a) {
    const ReportAxisStats& r = e.axis[a];
    estimators::AxisStats& x = st.axis[a];
    x.bias_mps2 = r.bias_mps2;
    x.bias_se_mps2 = r.bias_se_mps2;
    x.variance_m2ps4 = r.variance_m2ps4;
    x.variance_se_m2ps4 = r.variance_se_m2ps4;
    // The noise's share of the mean, SE², taken off its square (NaN SE: nothing to take off).
    const double se_sq = std::isfinite(r.bias_se_mps2) ? r.bias_se_mps2 * r.bias_se_mps2 : 0.0;
    x.systematic_rms_mps2 = std::sqrt(std::max(0.0, r.bias_mps2 * r.bias_mps2 - se_sq));
    x.rms_mps2 = std::sqrt(r.bias_mps2 * r.bias_mps2 + r.variance_m2ps4);
    variance_sum += x.variance_m2ps4;
    systematic_sq += x.systematic_rms_mps2 * x.systematic_rms_mps2;
    bias(static_cast<Eigen::Index>(a)) = x.bias_mps2;
  }
  st.mean_variance_m2ps4 = variance_sum / 3.0;
  st.bias_norm_mps2 = bias.norm();
  st.systematic_rms_mps2 = std::sqrt(systematic_sq);
  st.mse_m2ps4 = (variance_sum + systematic_sq) / 3.0;
  st.samples = static_cast<std::int64_t>(e.sets);
  st.invalid_samples = static_cast<std::int64_t>(e.invalid_sets);
  return st;
}

double session_study_largest_eigenvalue(const MatNN& R) {
  if (R.size() == 0) return kSessionStudyNaN;
  const Eigen::SelfAdjointEigenSolver<MatNN> eig(R, Eigen::EigenvaluesOnly);
  return eig.eigenvalues().maxCoeff();
}

}  // namespace

std::string session_point_label(const ReportPosition& position) {
  return fmt::format("roll {:.1f}° pitch {:.1f}°", position.actual.roll_rad * kRadToDeg,
                     position.actual.pitch_rad * kRadToDeg);
}

SessionTheory session_theory(const SessionReport& report, estimators::ChannelMask mask) {
  SessionTheory t;
  const int n = static_cast<int>(report.axes_inB.size());
  if (n == 0 || report.noise_R_m2ps4.rows() != n || report.noise_R_m2ps4.cols() != n) {
    t.ls_P_inB = Mat3::Constant(kSessionStudyNaN);
    t.ml_P_inB = Mat3::Constant(kSessionStudyNaN);
    return t;
  }
  MatN3 N(n, 3);
  for (int c = 0; c < n; ++c) N.row(c) = report.axes_inB[static_cast<std::size_t>(c)].transpose();
  const estimators::WorkingChannels w = estimators::WorkingChannels::of(mask, n);
  t.working_channels = w.count;
  const MatN3 N_w = estimators::select_rows(N, w);
  if (!estimators::spans_3d(N_w)) {
    t.ls_P_inB = Mat3::Constant(kSessionStudyNaN);
    t.ml_P_inB = Mat3::Constant(kSessionStudyNaN);
    return t;
  }
  const MatNN R_w = estimators::select_block(report.noise_R_m2ps4, w);
  t.observable = true;
  t.ls_P_inB = estimators::solve_least_squares(N_w, R_w).P_inB;
  t.ml_P_inB = estimators::solve_weighted_least_squares(N_w, R_w).P_inB;
  return t;
}

SessionStudy session_study(const SessionReport& report, const std::string& name) {
  SessionStudy out;
  estimators::StudyResult& r = out.result;
  r.name = name;
  r.parameter = estimators::SweepParameter::kNone;
  r.runs = kReportBatches;
  r.seed = report.metadata.seed.value_or(0);
  r.sample_updates = static_cast<std::int64_t>(report.run.stats.samples);
  const std::size_t ls = estimators::slot(estimators::BankEstimator::kLeastSquares);

  double diag_min = std::numeric_limits<double>::infinity();
  double diag_max = 0.0;
  for (Eigen::Index c = 0; c < report.noise_R_m2ps4.rows(); ++c) {
    diag_min = std::min(diag_min, report.noise_R_m2ps4(c, c));
    diag_max = std::max(diag_max, report.noise_R_m2ps4(c, c));
  }
  const double r_norm = session_study_largest_eigenvalue(report.noise_R_m2ps4);

  for (const ReportPosition& p : report.positions) {
    estimators::StudyPoint pt;
    pt.x = p.number;
    pt.label = session_point_label(p);
    pt.diag_spread = diag_min > 0.0 ? diag_max / diag_min : kSessionStudyNaN;
    pt.correlation = kSessionStudyNaN;  // a measured R, not one of the study's ρ
    pt.r_norm_m2ps4 = r_norm;
    pt.d_norm_m2ps4 = kSessionStudyNaN;         // the table's truth has no process noise D
    pt.kalman_d_norm_m2ps4 = kSessionStudyNaN;  // not recorded in the study's terms
    for (std::size_t k = 0; k < estimators::kBankEstimatorCount; ++k) {
      pt.estimators[k] = session_study_estimator(p.estimators[k]);
    }
    // Ratios to least squares at the same position; the ratio's SE from the per-batch ratios.
    const estimators::EstimatorStats& ls_stats = pt.estimators[ls];
    for (std::size_t k = 0; k < estimators::kBankEstimatorCount; ++k) {
      estimators::EstimatorStats& st = pt.estimators[k];
      estimators::RunningMoments ratios;
      for (std::size_t b = 0; b < static_cast<std::size_t>(kReportBatches); ++b) {
        const double ratio = p.estimators[k].batch_variance_m2ps4[b] / p.estimators[ls].batch_variance_m2ps4[b];
        if (std::isfinite(ratio)) estimators::welford_add(ratios, ratio);
      }
      st.variance_ratio_se = estimators::standard_error(ratios);
      st.variance_ratio_to_ls = st.mean_variance_m2ps4 / ls_stats.mean_variance_m2ps4;
      st.bias_ratio_to_ls = ls_stats.bias_norm_mps2 > 0.0 ? st.bias_norm_mps2 / ls_stats.bias_norm_mps2
                                                          : std::numeric_limits<double>::infinity();
    }
    estimators::FdiStats& f = pt.fdi;
    f.samples = static_cast<std::int64_t>(p.fdi.samples);
    f.alarms = static_cast<std::int64_t>(p.fdi.alarms);
    f.runs_with_isolation = p.fdi.isolations > 0 ? 1 : 0;
    f.false_alarm_rate = kSessionStudyNaN;
    f.mean_isolation_delay_s = kSessionStudyNaN;
    r.points.push_back(std::move(pt));
    out.theory.push_back(session_theory(report, p.fdi.working_at_start));
  }
  return out;
}

}  // namespace redlab::rig
