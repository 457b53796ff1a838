#include "redlab/estimators/analysis.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include <Eigen/SVD>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/parity.hpp"

namespace redlab::estimators::analysis {
namespace {

void check_probability(double p, const char* name) {
  if (!(p > 0.0 && p < 1.0)) {
    throw std::invalid_argument(std::string(name) + " = " + number_text(p) +
                                " is not a probability strictly between 0 and 1");
  }
}

void check_step(double step_deg) {
  if (!(step_deg >= kMinSweepStep_deg && step_deg <= kMaxSweepStep_deg)) {
    throw std::invalid_argument("sweep step " + number_text(step_deg) + " deg is outside " +
                                number_text(kMinSweepStep_deg) + ".." +
                                number_text(kMaxSweepStep_deg) + " deg");
  }
}

void widen(std::optional<Range>& range, double value) {
  if (!range) {
    range = Range{value, value};
  } else {
    range->min = std::min(range->min, value);
    range->max = std::max(range->max, value);
  }
}

/// Calls f(failed) for every k-subset of 0..n−1, in lexicographic order.
template <typename F>
void for_each_combination(int n, int k, F&& f) {
  std::vector<int> idx(static_cast<std::size_t>(k));
  for (int i = 0; i < k; ++i) {
    idx[static_cast<std::size_t>(i)] = i;
  }
  while (true) {
    f(idx);
    int i = k - 1;
    while (i >= 0 && idx[static_cast<std::size_t>(i)] == n - k + i) {
      --i;
    }
    if (i < 0) {
      return;
    }
    ++idx[static_cast<std::size_t>(i)];
    for (int j = i + 1; j < k; ++j) {
      idx[static_cast<std::size_t>(j)] = idx[static_cast<std::size_t>(j - 1)] + 1;
    }
  }
}

/// A sample of a swept quantity: the angle (deg) and the value, absent where undefined.
struct Sample {
  double angle_deg;
  std::optional<double> value;
};

/// The smallest value and the first angle whose value lies within kOptimumTieTolerance of it.
void first_minimum(const std::vector<Sample>& samples, std::optional<double>& minimum,
                   std::optional<double>& argmin_deg) {
  minimum.reset();
  argmin_deg.reset();
  for (const Sample& s : samples) {
    if (s.value && (!minimum || *s.value < *minimum)) {
      minimum = *s.value;
    }
  }
  if (!minimum) {
    return;
  }
  for (const Sample& s : samples) {
    if (s.value && *s.value <= *minimum + kOptimumTieTolerance) {
      argmin_deg = s.angle_deg;
      return;
    }
  }
}

/// Unit noise covariance R = I (the analysis works in units of D).
MatNN unit_noise(int channels) { return MatNN::Identity(channels, channels); }

}  // namespace

LsAccuracy ls_accuracy(const Block& block, ChannelMask working, double rank_tolerance) {
  LsAccuracy out;
  MatN3 N_w(working.count(), 3);
  int row = 0;
  for (int c = 0; c < block.channel_count(); ++c) {
    if (working.test(c)) {
      N_w.row(row++) = block.axis_inB(c).transpose();
    }
  }
  out.working_channels = row;
  if (row == 0) {
    return out;
  }
  // The SVD of N_w itself (not an eigen-decomposition of N_wᵀN_w, which would square the
  // condition number) decides the rank and gives P = V·diag(1/σ²)·Vᵀ without forming an inverse.
  const Eigen::JacobiSVD<MatN3> svd(N_w, Eigen::ComputeFullV);
  const Vec3 sigma = [&] {
    Vec3 s = Vec3::Zero();
    const auto& sv = svd.singularValues();
    for (Eigen::Index i = 0; i < sv.size(); ++i) {
      s(i) = sv(i);
    }
    return s;
  }();
  const double threshold = rank_tolerance * sigma(0);
  out.rank = 0;
  for (int i = 0; i < 3; ++i) {
    if (sigma(i) > threshold && sigma(i) > 0.0) {
      ++out.rank;
    }
  }
  out.observable = out.rank == 3;
  if (!out.observable) {
    return out;
  }
  const Vec3 inv_sigma2 = sigma.array().square().inverse().matrix();
  const Mat3& V = svd.matrixV();
  Covariance cov;
  cov.P_D.noalias() = V * inv_sigma2.asDiagonal() * V.transpose();
  cov.variance_D = cov.P_D.diagonal();
  cov.trace_D = inv_sigma2.sum();
  cov.max_eigenvalue_D = inv_sigma2(2);  // σ sorted decreasing, so 1/σ² is largest last
  out.covariance = cov;
  return out;
}

double equalisation_functional(const Vec3& variance_D) {
  const double mean = variance_D.mean();
  return (variance_D.array() - mean).square().sum();
}

FailureCase analyze_failure_set(const Block& block, std::vector<int> failed_sensors,
                                const AnalysisOptions& options) {
  std::sort(failed_sensors.begin(), failed_sensors.end());
  for (std::size_t i = 0; i < failed_sensors.size(); ++i) {
    const int s = failed_sensors[i];
    if (s < 0 || s >= block.sensor_count()) {
      throw std::invalid_argument("sensor index " + std::to_string(s) + " is outside 0.." +
                                  std::to_string(block.sensor_count() - 1) + " for block '" +
                                  block.name() + "'");
    }
    if (i > 0 && failed_sensors[i - 1] == s) {
      throw std::invalid_argument("sensor index " + std::to_string(s) + " is listed twice");
    }
  }
  FailureCase fc;
  fc.failed_sensors = std::move(failed_sensors);
  fc.working = block.without_sensors(fc.failed_sensors);
  fc.accuracy = ls_accuracy(block, fc.working, options.rank_tolerance);
  if (!fc.accuracy.observable) {
    return fc;
  }
  const FdiCapability cap = fdi_capability(block, fc.working, unit_noise(block.channel_count()),
                                           options.p_fa, options.p_md);
  fc.parity_dim = fc.accuracy.working_channels - 3;
  fc.detectable = cap.detectable;
  fc.isolable = cap.detectable && cap.isolable;
  if (cap.detectable && std::isfinite(cap.worst_mdb_inSigma)) {
    fc.worst_mdb_inSigma = cap.worst_mdb_inSigma;
  }
  return fc;
}

FailureAnalysis analyze_failures(const Block& block, const AnalysisOptions& options) {
  if (options.max_failures < 0 || options.max_failures > block.sensor_count()) {
    throw std::invalid_argument("max_failures = " + std::to_string(options.max_failures) +
                                " is outside 0.." + std::to_string(block.sensor_count()) +
                                " (the sensor count of block '" + block.name() + "')");
  }
  check_probability(options.p_fa, "p_fa");
  check_probability(options.p_md, "p_md");
  FailureAnalysis out;
  out.options = options;
  for (int k = 0; k <= options.max_failures; ++k) {
    FailureSummary sum;
    sum.failures = k;
    for_each_combination(block.sensor_count(), k, [&](const std::vector<int>& failed) {
      FailureCase fc = analyze_failure_set(block, failed, options);
      ++sum.cases;
      if (fc.accuracy.observable) {
        const Covariance& cov = *fc.accuracy.covariance;
        ++sum.observable_cases;
        widen(sum.x_variance_D, cov.variance_D.x());
        widen(sum.y_variance_D, cov.variance_D.y());
        widen(sum.z_variance_D, cov.variance_D.z());
        widen(sum.component_variance_D, cov.variance_D.minCoeff());
        widen(sum.component_variance_D, cov.variance_D.maxCoeff());
        widen(sum.trace_D, cov.trace_D);
        widen(sum.max_eigenvalue_D, cov.max_eigenvalue_D);
      }
      sum.detectable_cases += fc.detectable ? 1 : 0;
      sum.isolable_cases += fc.isolable ? 1 : 0;
      out.cases.push_back(std::move(fc));
    });
    out.summary.push_back(sum);
  }
  return out;
}

RotationSweep sweep_rotation(const Block& block, int failed_sensor, double step_deg,
                             double rank_tolerance) {
  if (failed_sensor < 0 || failed_sensor >= block.sensor_count()) {
    throw std::invalid_argument("failed sensor index " + std::to_string(failed_sensor) +
                                " is outside 0.." + std::to_string(block.sensor_count() - 1) +
                                " for block '" + block.name() + "'");
  }
  check_step(step_deg);
  RotationSweep out;
  out.failed_sensor = failed_sensor;
  out.step_deg = step_deg;
  constexpr double kFullTurn_deg = 360.0;
  // The last point stays clear of 360° itself, which repeats 0°.
  const double end_deg = kFullTurn_deg - 1e-9 * step_deg;
  for (int k = 0; k * step_deg < end_deg; ++k) {
    RotationPoint pt;
    pt.angle_deg = k * step_deg;
    const Block turned = block.rotated_about_z(pt.angle_deg * kDegToRad);
    double sum = 0.0;
    bool sum_defined = true;
    for (int j = 0; j < turned.sensor_count(); ++j) {
      const int failed[] = {j};
      const LsAccuracy acc = ls_accuracy(turned, turned.without_sensors(failed), rank_tolerance);
      if (!acc.observable) {
        sum_defined = false;
        continue;
      }
      const double I = equalisation_functional(acc.covariance->variance_D);
      sum += I;
      if (j == failed_sensor) {
        pt.variance_D = acc.covariance->variance_D;
        pt.I_D2 = I;
      }
    }
    if (sum_defined) {
      pt.sum_I_D2 = sum;
    }
    out.points.push_back(pt);
  }
  std::vector<Sample> samples;
  for (const RotationPoint& pt : out.points) {
    samples.push_back({pt.angle_deg, pt.I_D2});
  }
  first_minimum(samples, out.minimum_I_D2, out.optimum_deg);
  bool all_sums = true;
  for (const RotationPoint& pt : out.points) {
    if (!pt.sum_I_D2) {
      all_sums = false;
      break;
    }
    widen(out.sum_I_D2, *pt.sum_I_D2);
  }
  if (!all_sums) {
    out.sum_I_D2.reset();
  }
  return out;
}

AlphaSweep sweep_octa_alpha(double step_deg, double rank_tolerance) {
  check_step(step_deg);
  AlphaSweep out;
  out.step_deg = step_deg;
  std::vector<double> alphas;
  const double last_inner_deg = kAlphaSweepEnd_deg - 1e-9 * step_deg;
  for (int k = 0; k * step_deg < last_inner_deg; ++k) {
    alphas.push_back(k * step_deg);
  }
  alphas.push_back(kAlphaSweepEnd_deg);
  for (double alpha : alphas) {
    const Block block = make_preset("n4-octa:" + number_text(alpha));
    AlphaPoint pt;
    pt.alpha_deg = alpha;
    const LsAccuracy all = ls_accuracy(block, block.all_channels(), rank_tolerance);
    if (all.observable) {
      pt.trace_D = all.covariance->trace_D;
    }
    double worst = 0.0;
    bool defined = true;
    for (int j = 0; j < block.sensor_count(); ++j) {
      const int failed[] = {j};
      const LsAccuracy acc = ls_accuracy(block, block.without_sensors(failed), rank_tolerance);
      if (!acc.observable) {
        defined = false;
        break;
      }
      worst = std::max(worst, acc.covariance->trace_D);
    }
    if (defined) {
      pt.worst_single_failure_trace_D = worst;
    }
    out.points.push_back(pt);
  }
  std::vector<Sample> samples;
  for (const AlphaPoint& pt : out.points) {
    samples.push_back({pt.alpha_deg, pt.trace_D});
  }
  first_minimum(samples, out.minimum_trace_D, out.optimum_deg);
  return out;
}

Reliability reliability(const Block& block, double lambda_per_h, double hours, int grid_points,
                        const AnalysisOptions& options) {
  if (!(std::isfinite(lambda_per_h) && lambda_per_h >= 0.0)) {
    throw std::invalid_argument("failure rate lambda = " + number_text(lambda_per_h) +
                                " per hour must be finite and not negative");
  }
  if (!(std::isfinite(hours) && hours > 0.0)) {
    throw std::invalid_argument("duration = " + number_text(hours) +
                                " h must be finite and positive");
  }
  if (grid_points < 2) {
    throw std::invalid_argument("reliability grid needs at least 2 points, got " +
                                std::to_string(grid_points));
  }
  check_probability(options.p_fa, "p_fa");
  check_probability(options.p_md, "p_md");

  const int S = block.sensor_count();
  Reliability out;
  out.lambda_per_h = lambda_per_h;
  out.hours = hours;
  out.counts.resize(static_cast<std::size_t>(S) + 1);
  for (int k = 0; k <= S; ++k) {
    out.counts[static_cast<std::size_t>(k)].failures = k;
  }
  // Exact enumeration of the 2^S sets of failed sensors (S ≤ kMaxChannels).
  const std::uint32_t subsets = std::uint32_t{1} << S;
  std::vector<int> failed;
  for (std::uint32_t bits = 0; bits < subsets; ++bits) {
    failed.clear();
    for (int s = 0; s < S; ++s) {
      if (((bits >> s) & 1U) != 0U) {
        failed.push_back(s);
      }
    }
    const FailureCase fc = analyze_failure_set(block, failed, options);
    FailureCounts& c = out.counts[failed.size()];
    ++c.subsets;
    c.working += fc.accuracy.observable ? 1 : 0;
    c.detectable += fc.detectable ? 1 : 0;
    c.isolable += fc.isolable ? 1 : 0;
  }

  const auto at = [&](double t_h) {
    ReliabilityPoint pt;
    pt.t_h = t_h;
    const double x = lambda_per_h * t_h;
    const double survive = std::exp(-x);
    const double fail = -std::expm1(-x);  // 1 − e^(−x) without cancellation for small x
    for (const FailureCounts& c : out.counts) {
      if (c.working == 0) {
        continue;
      }
      const double weight = std::pow(survive, S - c.failures) * std::pow(fail, c.failures);
      pt.p_works += static_cast<double>(c.working) * weight;
      pt.p_detect += static_cast<double>(c.detectable) * weight;
      pt.p_isolate += static_cast<double>(c.isolable) * weight;
    }
    return pt;
  };
  for (int i = 0; i < grid_points; ++i) {
    const double t_h = (i == grid_points - 1) ? hours : hours * i / (grid_points - 1);
    out.grid.push_back(at(t_h));
  }
  out.at_end = out.grid.back();
  return out;
}

}  // namespace redlab::estimators::analysis
