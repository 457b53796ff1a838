#include "redlab/estimators/study_claims.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <sstream>
#include <stdexcept>

#include <Eigen/Eigenvalues>

#include "redlab/estimators/linear_estimation.hpp"

namespace redlab::estimators {
namespace {

const EstimatorStats& of(const StudyPoint& p, BankEstimator e) { return p.estimators[slot(e)]; }

/// Three significant digits, for evidence sentences.
std::string g3(double x) {
  if (!std::isfinite(x)) return std::isnan(x) ? "n/a" : (x > 0 ? "∞" : "−∞");
  std::ostringstream s;
  s.precision(3);
  s << x;
  return s.str();
}

/// A standard error that may be NaN (one run) counts as zero: the comparison then rests on the
/// point estimates alone, and the evidence says how many runs there were.
double se(double x) { return std::isfinite(x) ? x : 0.0; }

/// Mean-variance standard error of an estimator at a point (mean of the axes' SEs, which is an
/// upper bound on the SE of their mean).
double variance_se(const EstimatorStats& s) {
  double sum = 0.0;
  for (const AxisStats& a : s.axis) sum += se(a.variance_se_m2ps4);
  return sum / 3.0;
}

ClaimVerdict make(std::string_view id, std::string_view claim, std::string test) {
  ClaimVerdict v;
  v.id = std::string(id);
  v.claim = std::string(claim);
  v.test = std::move(test);
  return v;
}

ClaimVerdict untestable(ClaimVerdict v, std::string why) {
  v.verdict = Verdict::kUntestable;
  v.evidence = std::move(why);
  return v;
}

/// `values[j]` with standard errors `ses[j]`: does the sequence grow overall (last exceeds first
/// by more than kSignificance combined SEs) without a significant fall between neighbours?
struct Trend {
  bool grows{false};
  bool significant_fall{false};
  int fall_at{-1};
};
Trend trend(const std::vector<double>& values, const std::vector<double>& ses) {
  Trend t;
  const std::size_t n = values.size();
  const double gap = values[n - 1] - values[0];
  t.grows = gap > kSignificance * std::hypot(ses[0], ses[n - 1]);
  for (std::size_t j = 1; j < n; ++j) {
    if (values[j - 1] - values[j] > kSignificance * std::hypot(ses[j - 1], ses[j])) {
      t.significant_fall = true;
      t.fall_at = static_cast<int>(j);
      break;
    }
  }
  return t;
}

std::string series(const StudyResult& r, const std::vector<double>& v) {
  std::string out;
  for (std::size_t j = 0; j < v.size(); ++j) {
    out += (j ? ", " : "") + r.points[j].label + ": " + g3(v[j]);
  }
  return out;
}

constexpr std::string_view kMlEqual = "ml-equals-ls-when-r-equal";
constexpr std::string_view kMlGap = "ml-gap-grows-with-r-spread";
constexpr std::string_view kKfLowest = "kf-lowest-variance";
constexpr std::string_view kKfD = "kf-advantage-shrinks-with-d";
constexpr std::string_view kKfLag = "kf-lags-above-10hz";
constexpr std::string_view kRNorm = "errors-grow-with-r-norm-kf-slowest";
constexpr std::string_view kNnBias = "nn-less-bias-than-ls";
constexpr std::string_view kKfDRange = "kf-d-good-range";
constexpr std::string_view kMlCorr = "ml-gap-shrinks-with-correlation";
constexpr std::string_view kDiagMlCorr = "diagonal-ml-gap-shrinks-with-correlation";
constexpr std::string_view kKfLagR = "kf-lag-grows-with-r-norm";

const std::vector<ClaimInfo>& claims() {
  static const std::vector<ClaimInfo> list{
      {kMlEqual, "LS matches ML only for equal, uncorrelated channel noise."},
      {kMlGap, "ML beats LS when the channel variances are unequal, and the relative variance gap "
               "(LS − ML)/LS grows with the spread of R's diagonal."},
      {kKfLowest, "The Kalman filter has the lowest error variance of the algorithms, often an "
                  "order of magnitude lower."},
      {kKfD, "The Kalman filter's advantage shrinks as the process noise D grows."},
      {kKfLag, "The Kalman filter lags: a noticeable delay appears for inputs above about 10 Hz."},
      {kRNorm, "All errors grow with the norm of R, the Kalman filter's slowest."},
      {kNnBias, "The neural net has about LS-level variance but an order of magnitude less bias."},
      {kKfDRange, "A good range for the norm of D is about 1e-6 to 8e-4 (m/s²)²; bound D's norm rather "
                  "than chase its true value."},
      {kMlCorr, "ML beats LS when the channels' noise variances are unequal and not strongly "
                "correlated (ML knowing the full R)."},
      {kDiagMlCorr, "ML beats LS when the channels' noise variances are unequal and not strongly "
                    "correlated (ML weighting by R's diagonal only)."},
      {kKfLagR, "The Kalman filter's inertia grows with large R."},
  };
  return list;
}

std::string_view claim_text(std::string_view id) {
  for (const ClaimInfo& c : claims()) {
    if (c.id == id) return c.claim;
  }
  return {};
}

ClaimVerdict ml_equal(const StudyResult& r) {
  ClaimVerdict v = make(kMlEqual, claim_text(kMlEqual),
                        "At points with equal, uncorrelated noise, ML's variance ratio to LS is 1 "
                        "within 3 standard errors (or 1e-9); at points with unequal variances it is "
                        "below 1 by more than 3 standard errors.");
  int equal = 0;
  int unequal = 0;
  std::string bad;
  std::string figures;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& ml = of(p, BankEstimator::kMaxLikelihood);
    const double tol = std::max(1e-9, kSignificance * se(ml.variance_ratio_se));
    figures += (figures.empty() ? "" : ", ") + p.label + ": " + g3(ml.variance_ratio_to_ls);
    if (p.diag_spread == 1.0 && p.correlation == 0.0) {
      ++equal;
      if (std::abs(ml.variance_ratio_to_ls - 1.0) > tol) bad += " differs from LS at " + p.label + ";";
    } else if (std::isfinite(p.diag_spread) && p.diag_spread > 1.0) {
      ++unequal;
      if (!(ml.variance_ratio_to_ls < 1.0 - tol)) bad += " does not beat LS at " + p.label + ";";
    }
  }
  if (equal == 0 || unequal == 0) {
    return untestable(v, "needs points with equal and with unequal channel variances");
  }
  v.verdict = bad.empty() ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "ML/LS variance ratio: " + figures + (bad.empty() ? "." : ". ML" + bad);
  return v;
}

/// A claim that a figure of one estimator grows along a sweep of `parameter` (≥ 3 points):
/// `figure` maps its variance ratio to LS to the figure (the SE is the ratio's), `name` labels it.
ClaimVerdict growth_claim(ClaimVerdict v, const StudyResult& r, SweepParameter parameter,
                          BankEstimator estimator, const std::string& name,
                          double (*figure)(double ratio)) {
  if (r.parameter != parameter || r.points.size() < 3) {
    return untestable(v, "needs a sweep over " + std::string(to_string(parameter)) +
                             " with at least 3 points");
  }
  std::vector<double> values;
  std::vector<double> ses;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& s = of(p, estimator);
    values.push_back(figure(s.variance_ratio_to_ls));
    ses.push_back(se(s.variance_ratio_se));
  }
  const Trend t = trend(values, ses);
  v.verdict = t.grows && !t.significant_fall ? Verdict::kHolds : Verdict::kFails;
  v.evidence = name + ": " + series(r, values) + "." +
               (t.significant_fall ? " It falls at " + r.points[static_cast<std::size_t>(t.fall_at)].label + "." : "") +
               (t.grows ? "" : " It does not grow significantly.");
  return v;
}

ClaimVerdict ml_gap(const StudyResult& r) {
  return growth_claim(make(kMlGap, claim_text(kMlGap),
                           "Over a sweep of R's diagonal spread (≥ 3 points), the gap 1 − ML/LS at the "
                           "largest spread exceeds the gap at the smallest by more than 3 standard "
                           "errors, and no step between neighbouring points falls by more than 3."),
                      r, SweepParameter::kRDiagSpread, BankEstimator::kMaxLikelihood, "(LS − ML)/LS",
                      [](double ratio) { return 1.0 - ratio; });
}

ClaimVerdict kf_lowest(const StudyResult& r) {
  ClaimVerdict v = make(kKfLowest, claim_text(kKfLowest),
                        "At every point the Kalman filter's mean error variance, plus 3 standard "
                        "errors, is below every other estimator's minus 3; \"an order of magnitude\" "
                        "is reported as the share of points where LS/KF ≥ 10.");
  if (r.points.empty()) return untestable(v, "no points");
  std::string bad;
  std::vector<double> factor;
  int tenfold = 0;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& kf = of(p, BankEstimator::kKalman);
    const double kf_hi = kf.mean_variance_m2ps4 + kSignificance * variance_se(kf);
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
      if (e == slot(BankEstimator::kKalman)) continue;
      const EstimatorStats& o = p.estimators[e];
      if (!(kf_hi < o.mean_variance_m2ps4 - kSignificance * variance_se(o))) {
        bad += " " + o.name + " at " + p.label + ";";
      }
    }
    const double f = of(p, BankEstimator::kLeastSquares).mean_variance_m2ps4 / kf.mean_variance_m2ps4;
    factor.push_back(f);
    if (f >= 10.0) ++tenfold;
  }
  v.verdict = bad.empty() ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "LS/KF variance: " + series(r, factor) + "; ≥ 10 at " + std::to_string(tenfold) +
               " of " + std::to_string(r.points.size()) + " points." +
               (bad.empty() ? "" : " Not lower than:" + bad);
  return v;
}

ClaimVerdict kf_d(const StudyResult& r) {
  return growth_claim(make(kKfD, claim_text(kKfD),
                           "Over a sweep of ‖D‖ (≥ 3 points), the Kalman filter's variance ratio to LS "
                           "at the largest D exceeds the ratio at the smallest by more than 3 standard "
                           "errors, with no significant fall between neighbours."),
                      r, SweepParameter::kDNorm, BankEstimator::kKalman, "KF/LS variance",
                      [](double ratio) { return ratio; });
}

ClaimVerdict kf_lag(const StudyResult& r) {
  ClaimVerdict v = make(kKfLag, claim_text(kKfLag),
                        "Over a sweep of input frequency, a delay is noticeable where the Kalman "
                        "filter's phase lag reaches 5° or its gain falls below 0.95. The claim holds "
                        "if the lowest such frequency lies between 3 and 30 Hz (\"about 10 Hz\", a "
                        "factor of 3 either way) and nothing is noticeable below it.");
  if (r.parameter != SweepParameter::kInputFrequency || r.points.size() < 3) {
    return untestable(v, "needs a sweep over input-frequency with at least 3 points");
  }
  double onset = std::numeric_limits<double>::quiet_NaN();
  std::string figures;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& kf = of(p, BankEstimator::kKalman);
    if (kf.harmonics.empty()) return untestable(v, "the study has no harmonic input");
    const HarmonicResponse& h = kf.harmonics.front();
    const double phase_deg = 360.0 * h.frequency_hz * h.lag_s;
    figures += (figures.empty() ? "" : "; ") + g3(h.frequency_hz) + " Hz: gain " + g3(h.gain) +
               ", lag " + g3(h.lag_s * 1e3) + " ms (" + g3(phase_deg) + "°)";
    if (std::isnan(onset) && (phase_deg >= 5.0 || h.gain < 0.95)) onset = h.frequency_hz;
  }
  const double f_max = r.points.back().x;
  if (std::isnan(onset)) {
    if (f_max < 30.0) return untestable(v, "no noticeable delay up to " + g3(f_max) + " Hz: " + figures);
    v.verdict = Verdict::kFails;
    v.evidence = "No noticeable delay anywhere up to " + g3(f_max) + " Hz. " + figures + ".";
    return v;
  }
  v.verdict = onset >= 3.0 && onset <= 30.0 ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "A delay is first noticeable at " + g3(onset) + " Hz. " + figures + ".";
  return v;
}

ClaimVerdict r_norm(const StudyResult& r) {
  ClaimVerdict v = make(kRNorm, claim_text(kRNorm),
                        "Over a sweep of ‖R‖ (≥ 3 points), every estimator's variance at the largest "
                        "‖R‖ exceeds its variance at the smallest by more than 3 standard errors, and "
                        "the Kalman filter's growth factor (last/first) is the smallest of the six.");
  if (r.parameter != SweepParameter::kRNorm || r.points.size() < 3) {
    return untestable(v, "needs a sweep over r-norm with at least 3 points");
  }
  const StudyPoint& a = r.points.front();
  const StudyPoint& b = r.points.back();
  std::string figures;
  std::string flat;
  double kf_growth = 0.0;
  double min_other = std::numeric_limits<double>::infinity();
  std::string min_name;
  for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
    const EstimatorStats& s0 = a.estimators[e];
    const EstimatorStats& s1 = b.estimators[e];
    const double growth = s1.mean_variance_m2ps4 / s0.mean_variance_m2ps4;
    figures += (figures.empty() ? "" : ", ") + s0.name + " ×" + g3(growth);
    if (!(s1.mean_variance_m2ps4 - s0.mean_variance_m2ps4 >
          kSignificance * std::hypot(variance_se(s0), variance_se(s1)))) {
      flat += " " + s0.name;
    }
    if (e == slot(BankEstimator::kKalman)) {
      kf_growth = growth;
    } else if (growth < min_other) {
      min_other = growth;
      min_name = s0.name;
    }
  }
  const bool slowest = kf_growth < min_other;
  v.verdict = flat.empty() && slowest ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "Variance growth from ‖R‖ = " + a.label + " to " + b.label + ": " + figures + "." +
               (flat.empty() ? "" : " Not growing significantly:" + flat + ".") +
               (slowest ? "" : " " + min_name + " grows slower than the Kalman filter.");
  return v;
}

ClaimVerdict nn_bias(const StudyResult& r) {
  ClaimVerdict v = make(kNnBias, claim_text(kNnBias),
                        "The bias is the systematic error, the part every run repeats (a unit's model "
                        "error along the profile). At every point where LS's systematic error is "
                        "significant (above 3 times its noise floor √(variance/runs)), the net's is at "
                        "most a tenth of LS's, and its variance is within a factor of 2 of LS's.");
  std::string figures;
  std::string bad;
  int tested = 0;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& ls = of(p, BankEstimator::kLeastSquares);
    const EstimatorStats& nn = of(p, BankEstimator::kNeuralNet);
    const double ratio = nn.systematic_rms_mps2 / ls.systematic_rms_mps2;
    figures += (figures.empty() ? "" : "; ") + p.label + ": systematic error LS " +
               g3(ls.systematic_rms_mps2) + " m/s², net " + g3(nn.systematic_rms_mps2) +
               " m/s² (ratio " + g3(ratio) + "), variance ratio " + g3(nn.variance_ratio_to_ls);
    const double floor = std::sqrt(3.0 * ls.mean_variance_m2ps4 / std::max(1, r.runs));
    if (!(ls.systematic_rms_mps2 > kSignificance * floor)) continue;
    ++tested;
    if (!(ratio <= 0.1)) bad += " systematic error at " + p.label + ";";
    if (!(nn.variance_ratio_to_ls >= 0.5 && nn.variance_ratio_to_ls <= 2.0)) {
      bad += " variance at " + p.label + ";";
    }
  }
  if (tested == 0) {
    return untestable(v, "LS has no significant systematic error at any point (give the unit sensor "
                         "errors): " + figures);
  }
  v.verdict = bad.empty() ? Verdict::kHolds : Verdict::kFails;
  v.evidence = figures + "." + (bad.empty() ? "" : " Off at:" + bad);
  return v;
}

/// Trend of a figure that should fall: the Trend of its negation (a fall of the figure is a
/// growth of the negation, a rise a significant fall).
Trend falling_trend(const std::vector<double>& values, const std::vector<double>& ses) {
  std::vector<double> negated;
  for (const double v : values) negated.push_back(-v);
  return trend(negated, ses);
}

/// ±SE text for evidence: "0.42 ± 0.01".
std::string pm(double x, double s) { return g3(x) + " ± " + g3(se(s)); }

bool in_good_d_range(double d_norm) {
  return d_norm >= kGoodDMin_m2ps4 * (1.0 - 1e-9) && d_norm <= kGoodDMax_m2ps4 * (1.0 + 1e-9);
}

double largest_eigenvalue(const Mat3& m) {
  return Eigen::SelfAdjointEigenSolver<Mat3>(m, Eigen::EigenvaluesOnly).eigenvalues().maxCoeff();
}

ClaimVerdict kf_d_range(const StudyResult& r) {
  ClaimVerdict v = make(
      kKfDRange, claim_text(kKfDRange),
      "Kalman filters with fixed D run beside the one given the true D, over a sweep of the truth's "
      "‖D‖ (≥ 3 points). The figure is each filter's mean square error, variance + systematic² "
      "(mean over the axes). \"Good\" means: at every point of the sweep, the best of the fixed-D "
      "filters whose ‖D‖ lies in [1e-6, 8e-4] (at least two are needed) has at most twice the "
      "true-D filter's error; a ratio counts as above 2 only if it exceeds 2 by more than 3 standard "
      "errors (from the run-by-run ratios). Outside the range the same factor is required: \"bound "
      "rather than chase\" says that a bounded D is enough whatever the truth.");
  if (r.parameter != SweepParameter::kDNorm || r.points.size() < 3) {
    return untestable(v, "needs a sweep over d-norm with at least 3 points");
  }
  std::vector<std::size_t> fixed;  // variants: Kalman filters with ‖D‖ in the range
  for (std::size_t i = 0; i < r.variants.size(); ++i) {
    const EstimatorVariant& var = r.variants[i];
    if (var.kind == VariantKind::kKalman && !var.kalman_closure && in_good_d_range(largest_eigenvalue(var.kalman_D))) {
      fixed.push_back(i);
    }
  }
  if (fixed.size() < 2) {
    return untestable(v, "needs at least two Kalman variants with a fixed ‖D‖ in [1e-6, 8e-4] "
                         "([[variant]] estimator = \"kalman\")");
  }
  std::string inside;
  std::string outside;
  std::string bad;
  for (const StudyPoint& p : r.points) {
    // The bank's filter has the truth's D, or the floor when the truth's is below it.
    const auto near = [](double a, double b) { return std::abs(a - b) <= 1e-9 * std::max(a, b); };
    const bool given_truth = near(p.kalman_d_norm_m2ps4, p.d_norm_m2ps4) ||
                             (p.d_norm_m2ps4 < kMinKalmanProcessNoise_m2ps4 &&
                              near(p.kalman_d_norm_m2ps4, kMinKalmanProcessNoise_m2ps4));
    if (!given_truth) {
      return untestable(v, "the bank's Kalman filter is not given the true D at " + p.label +
                               " (set kalman.d = \"truth\")");
    }
    const EstimatorStats& truth = of(p, BankEstimator::kKalman);
    PairedRatio best{std::numeric_limits<double>::infinity(), 0.0};
    std::string best_name;
    for (const std::size_t i : fixed) {
      const PairedRatio q = paired_ratio(p.variants[i].run_mse_m2ps4, truth.run_mse_m2ps4);
      if (q.ratio < best.ratio) {
        best = q;
        best_name = p.variants[i].name;
      }
    }
    const bool above = best.ratio - kSignificance * se(best.se) > kGoodDFactor;
    std::string& list = in_good_d_range(p.d_norm_m2ps4) ? inside : outside;
    list += (list.empty() ? "" : ", ") + p.label + ": " + pm(best.ratio, best.se) + " (" + best_name + ")";
    if (above) bad += " " + p.label;
  }
  v.verdict = bad.empty() ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "Mean square error of the best fixed-D filter over the true-D filter's, at the truth's "
               "‖D‖ inside the range: " + (inside.empty() ? std::string("none") : inside) +
               "; outside it: " + (outside.empty() ? std::string("none") : outside) + "." +
               (bad.empty() ? "" : " Above a factor of 2 at:" + bad + ".");
  return v;
}

/// The two readings of "ML beats LS when the variances are unequal and not strongly
/// correlated", one rule: the gap g = 1 − ML/LS is positive at the smallest correlation and
/// shrinks significantly as the correlation grows, never rising significantly on the way.
/// `ml` picks the version's statistics at a point.
ClaimVerdict ml_gap_shrinks(ClaimVerdict v, const StudyResult& r,
                            const std::function<const EstimatorStats&(const StudyPoint&)>& ml) {
  if (r.parameter != SweepParameter::kCorrelation || r.points.size() < 3) {
    return untestable(v, "needs a sweep over correlation with at least 3 points");
  }
  for (const StudyPoint& p : r.points) {
    if (!(p.diag_spread > 1.0)) {
      return untestable(v, "needs unequal channel variances (noise.diag_spread > 1) at every point");
    }
  }
  std::vector<double> gaps;
  std::vector<double> ses;
  std::string figures;
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& s = ml(p);
    gaps.push_back(1.0 - s.variance_ratio_to_ls);
    ses.push_back(se(s.variance_ratio_se));
    figures += (figures.empty() ? "" : ", ") + p.label + ": " + pm(gaps.back(), ses.back());
  }
  const bool beats_at_first = gaps.front() > kSignificance * ses.front();
  const Trend t = falling_trend(gaps, ses);
  const bool holds = beats_at_first && t.grows && !t.significant_fall;
  v.verdict = holds ? Verdict::kHolds : Verdict::kFails;
  const double last = gaps.back();
  const std::string at_last =
      last > kSignificance * ses.back()   ? "still beats LS"
      : last < -kSignificance * ses.back() ? "is worse than LS"
                                           : "is level with LS";
  v.evidence = "(LS − ML)/LS against the correlation: " + figures + "." +
               (beats_at_first ? "" : " ML does not beat LS significantly at the smallest correlation.") +
               (t.significant_fall
                    ? " The gap rises at " + r.points[static_cast<std::size_t>(t.fall_at)].label + "."
                    : "") +
               (t.grows ? "" : " The gap does not shrink significantly from the first point to the last.") +
               " At the largest correlation ML " + at_last + ". So the numbers " +
               (holds ? "support" : "do not support") + " this reading.";
  return v;
}

ClaimVerdict ml_corr(const StudyResult& r) {
  ClaimVerdict v = make(kMlCorr, claim_text(kMlCorr),
                        "Over a sweep of the correlation ρ (≥ 3 points) with unequal variances (diagonal "
                        "spread > 1), g = (LS − ML)/LS: at the smallest ρ, g exceeds 0 by more than 3 "
                        "standard errors; g at the largest ρ is below g at the smallest by more than 3 "
                        "standard errors; and no step between neighbouring points rises by more than 3.");
  v.reading = "ML is the bank's, given the full R: the best linear unbiased estimate at every "
              "correlation, (NᵀR⁻¹N)⁻¹, so g ≥ 0 always. The sentence can hold for it only if "
              "correlation takes away what the weighting gains.";
  return ml_gap_shrinks(std::move(v), r, [](const StudyPoint& p) -> const EstimatorStats& {
    return of(p, BankEstimator::kMaxLikelihood);
  });
}

ClaimVerdict diagonal_ml_corr(const StudyResult& r) {
  ClaimVerdict v = make(kDiagMlCorr, claim_text(kDiagMlCorr),
                        "As for ml-gap-shrinks-with-correlation, with the ML that weights the channels by "
                        "R's diagonal only (a [[variant]] estimator = \"max-likelihood\", r = \"diagonal\").");
  v.reading = "ML weights each channel by 1/R_ii and ignores the correlation, which is what ML was "
              "in practice when only each channel's variance was measured. It is a weighted least "
              "squares with the wrong weights: its covariance is (NᵀWN)⁻¹NᵀWRWN(NᵀWN)⁻¹, W = "
              "diag(R)⁻¹, which no theorem keeps below LS's once the channels correlate.";
  std::size_t index = r.variants.size();
  for (std::size_t i = 0; i < r.variants.size(); ++i) {
    if (r.variants[i].kind == VariantKind::kDiagonalMl) {
      index = i;
      break;
    }
  }
  if (index == r.variants.size()) {
    return untestable(v, "needs a diagonal-only ML ([[variant]] estimator = \"max-likelihood\", "
                         "r = \"diagonal\")");
  }
  return ml_gap_shrinks(std::move(v), r, [index](const StudyPoint& p) -> const EstimatorStats& {
    return p.variants[index];
  });
}

ClaimVerdict kf_lag_r(const StudyResult& r) {
  ClaimVerdict v = make(
      kKfLagR, claim_text(kKfLagR),
      "Over a sweep of ‖R‖ (≥ 3 points) with a harmonic input, the Kalman filter's lag at the "
      "harmonic's frequency (the fitted phase delay / ω) at the largest ‖R‖ exceeds its lag at the "
      "smallest by more than 3 standard errors (from the run-by-run fits), with no fall between "
      "neighbouring points of more than 3; if the study has a step input, the filter's step "
      "response time (to within 10 % of the step) must grow by the same rule. The closed-form "
      "steady state is quoted beside the measured figures and does not decide the verdict.");
  if (r.parameter != SweepParameter::kRNorm || r.points.size() < 3) {
    return untestable(v, "needs a sweep over r-norm with at least 3 points");
  }
  std::vector<double> lags;
  std::vector<double> lag_ses;
  std::vector<double> times;
  std::vector<double> time_ses;
  std::string figures;
  const bool has_step = !of(r.points.front(), BankEstimator::kKalman).steps.empty();
  for (const StudyPoint& p : r.points) {
    const EstimatorStats& kf = of(p, BankEstimator::kKalman);
    if (kf.harmonics.empty()) return untestable(v, "the study has no harmonic input");
    const HarmonicResponse& h = kf.harmonics.front();
    lags.push_back(h.lag_s);
    lag_ses.push_back(se(h.lag_se_s));
    figures += (figures.empty() ? "" : "; ") + p.label + ": lag " + pm(h.lag_s * 1e3, h.lag_se_s * 1e3) + " ms";
    const KalmanPrediction* kp = p.kalman_prediction ? &*p.kalman_prediction : nullptr;
    if (kp != nullptr && !kp->harmonics.empty()) {
      figures += " (closed form " + g3(kp->harmonics.front().lag_s * 1e3) + " ms, k = " +
                 g3(kp->steady_gain(h.axis)) + ")";
    }
    if (has_step) {
      const StepResponse& sr = kf.steps.front();
      if (!std::isfinite(sr.response_time_s)) {
        return untestable(v, "the Kalman filter did not settle within 10 % of the step before the end of "
                             "the run at " + p.label + ": lengthen the run after the step");
      }
      times.push_back(sr.response_time_s);
      time_ses.push_back(se(sr.response_time_se_s));
      figures += ", step response " + pm(sr.response_time_s * 1e3, sr.response_time_se_s * 1e3) + " ms";
      if (kp != nullptr && !kp->steps.empty()) {
        figures += " (closed form " + g3(kp->steps.front().response_time_s * 1e3) + " ms)";
      }
    }
  }
  const Trend lag = trend(lags, lag_ses);
  bool holds = lag.grows && !lag.significant_fall;
  std::string notes;
  if (!lag.grows) notes += " The lag does not grow significantly.";
  if (lag.significant_fall) {
    notes += " The lag falls at " + r.points[static_cast<std::size_t>(lag.fall_at)].label + ".";
  }
  if (has_step) {
    const Trend step = trend(times, time_ses);
    holds = holds && step.grows && !step.significant_fall;
    if (!step.grows) notes += " The step response time does not grow significantly.";
    if (step.significant_fall) {
      notes += " The step response time falls at " + r.points[static_cast<std::size_t>(step.fall_at)].label + ".";
    }
  }
  v.verdict = holds ? Verdict::kHolds : Verdict::kFails;
  v.evidence = "The Kalman filter against ‖R‖: " + figures + "." + notes;
  return v;
}

}  // namespace

PairedRatio paired_ratio(const std::vector<double>& a, const std::vector<double>& b) {
  PairedRatio out;
  const std::size_t n = std::min(a.size(), b.size());
  double sum_a = 0.0;
  double sum_b = 0.0;
  double mean = 0.0;
  double m2 = 0.0;
  std::size_t count = 0;
  for (std::size_t i = 0; i < n; ++i) {
    sum_a += a[i];
    sum_b += b[i];
    const double q = a[i] / b[i];
    if (!std::isfinite(q)) continue;
    ++count;
    const double d = q - mean;
    mean += d / static_cast<double>(count);
    m2 += d * (q - mean);
  }
  out.ratio = sum_a / sum_b;
  out.se = count >= 2 ? std::sqrt(m2 / static_cast<double>(count - 1) / static_cast<double>(count))
                      : std::numeric_limits<double>::quiet_NaN();
  return out;
}

std::string_view to_string(Verdict v) {
  switch (v) {
    case Verdict::kHolds: return "holds";
    case Verdict::kFails: return "does not hold";
    case Verdict::kUntestable: return "not tested";
  }
  return "not tested";
}

std::vector<ClaimInfo> known_claims() { return claims(); }

ClaimVerdict evaluate_claim(std::string_view id, const StudyResult& result) {
  if (id == kMlEqual) return ml_equal(result);
  if (id == kMlGap) return ml_gap(result);
  if (id == kKfLowest) return kf_lowest(result);
  if (id == kKfD) return kf_d(result);
  if (id == kKfLag) return kf_lag(result);
  if (id == kRNorm) return r_norm(result);
  if (id == kNnBias) return nn_bias(result);
  if (id == kKfDRange) return kf_d_range(result);
  if (id == kMlCorr) return ml_corr(result);
  if (id == kDiagMlCorr) return diagonal_ml_corr(result);
  if (id == kKfLagR) return kf_lag_r(result);
  std::string message = "unknown claim '" + std::string(id) + "'; the known claims are:";
  for (const ClaimInfo& c : claims()) message += " " + std::string(c.id);
  throw std::invalid_argument(message);
}

}  // namespace redlab::estimators
