#include "redlab/estimators/fdi.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::estimators {
namespace {

/// Siegmund's correction of the CUSUM threshold for the overshoot of a normal random walk.
constexpr double kSiegmundOvershoot = 1.166;

/// CUSUM threshold h at which a one-sided CUSUM of N(0,1) increments with reference κ has
/// in-control average run length `arl` (samples), by Siegmund's approximation
/// ARL ≈ (e^{2κb} − 2κb − 1) / (2κ²), b = h + 1.166.
double cusum_threshold_for_arl(double kappa, double arl) noexcept {
  const double two_k = 2.0 * kappa;
  const double target = 2.0 * kappa * kappa * arl;
  // f(b) = e^{2κb} − 2κb − 1 − target is convex and increasing for b > 0: Newton converges from
  // any start right of the root; start at the root of e^{2κb} = target + 1 + 2κb's upper bound.
  double b = std::log(target + 1.0) / two_k + 1.0;
  for (int it = 0; it < 100; ++it) {
    const double e = std::exp(two_k * b);
    const double f = e - two_k * b - 1.0 - target;
    const double df = two_k * (e - 1.0);
    const double step = f / df;
    b -= step;
    if (std::abs(step) < 1e-12 * b) {
      break;
    }
  }
  return std::max(b - kSiegmundOvershoot, 0.0);
}

void check_open_unit(double v, const char* name) {
  if (!(v > 0.0 && v < 1.0)) {
    throw std::invalid_argument(std::string("FDI option ") + name + " = " + number_text(v) +
                                " is outside (0, 1)");
  }
}

void check_options(const FdiOptions& o) {
  check_open_unit(o.p_fa, "p_fa");
  check_open_unit(o.cusum_rate, "cusum_rate");
  check_open_unit(o.p_isolate, "p_isolate");
  check_open_unit(o.p_clear, "p_clear");
  if (!(o.cusum_drift > 0.0) || !std::isfinite(o.cusum_drift)) {
    throw std::invalid_argument("FDI option cusum_drift = " + number_text(o.cusum_drift) +
                                " must be a positive number");
  }
  if (!(o.noise_correlation >= 0.0 && o.noise_correlation < 1.0)) {
    throw std::invalid_argument("FDI option noise_correlation = " + number_text(o.noise_correlation) +
                                " is outside [0, 1)");
  }
  if (o.window < 2 || o.window > kMaxFdiWindow) {
    throw std::invalid_argument("FDI option window = " + std::to_string(o.window) +
                                " is outside 2.." + std::to_string(kMaxFdiWindow));
  }
  if (!(o.isolation_margin >= 0.0) || !std::isfinite(o.isolation_margin)) {
    throw std::invalid_argument("FDI option isolation_margin = " +
                                number_text(o.isolation_margin) + " must be ≥ 0");
  }
  if (o.confirm_samples < 1) {
    throw std::invalid_argument("FDI option confirm_samples = " +
                                std::to_string(o.confirm_samples) + " must be ≥ 1");
  }
}

}  // namespace

std::string_view to_string(FdiState s) {
  switch (s) {
    case FdiState::kMonitoring:
      return "monitoring";
    case FdiState::kAlarm:
      return "alarm";
    case FdiState::kConfirmed:
      return "confirmed";
    case FdiState::kIsolated:
      return "isolated";
    case FdiState::kBlind:
      return "blind";
  }
  return "unknown";
}

std::string_view to_string(FdiMode m) {
  switch (m) {
    case FdiMode::kDetectAndIsolate:
      return "detect-and-isolate";
    case FdiMode::kDetectOnly:
      return "detect-only";
    case FdiMode::kNone:
      return "none";
  }
  return "unknown";
}

FaultDetector::FaultDetector(const Block& block, const MatNN& R, const FdiOptions& options)
    : FaultDetector(block, R, options, block.all_channels()) {}

FaultDetector::FaultDetector(const Block& block, const MatNN& R, const FdiOptions& options,
                             ChannelMask working)
    : block_(block), R_(R), options_(options), parity_(block, working, R) {
  check_options(options_);
  const double rho = options_.noise_correlation;
  sum_variance_factor_ = (1.0 + rho) / (1.0 - rho);
  cusum_scale_ = 1.0 / std::sqrt(sum_variance_factor_);
  cusum_rate_per_p_fa_ = options_.cusum_rate / options_.p_fa;
  configure();
}

FdiMode FaultDetector::set_mask(ChannelMask working) {
  if (working.minus(block_.all_channels()).count() != 0) {
    throw std::invalid_argument("FDI mask names channels beyond the " +
                                std::to_string(block_.channel_count()) + " of block '" +
                                block_.name() + "'");
  }
  // The full R was checked at construction; every principal submatrix of an SPD matrix is SPD.
  parity_.rebuild(block_, working, R_);
  excluded_count_ = 0;
  configure();
  return parity_.mode();
}

void FaultDetector::reset() { restart_detection(); }

void FaultDetector::set_false_alarm_probability(double p_fa) {
  check_open_unit(p_fa, "p_fa");
  const double cusum_rate = cusum_rate_per_p_fa_ * p_fa;
  if (!(cusum_rate > 0.0 && cusum_rate < 1.0)) {
    throw std::invalid_argument("FDI option cusum_rate = " + number_text(cusum_rate) + " (" +
                                number_text(cusum_rate_per_p_fa_) + " × p_fa = " +
                                number_text(p_fa) + ") is outside (0, 1); choose a smaller p_fa");
  }
  options_.p_fa = p_fa;
  options_.cusum_rate = cusum_rate;
  configure();  // scalar root finds and fixed-capacity resets: nothing allocates
}

void FaultDetector::configure() noexcept {
  const int d = parity_.dim();
  if (d > 0) {
    const auto dof = static_cast<double>(d);
    chi2_threshold_ = stats::chi2_threshold(options_.p_fa, dof);
    clear_threshold_ = stats::chi2_threshold(options_.p_clear, dof);
    isolation_threshold_[0] = kInf;
    isolation_threshold_[1] = stats::chi2_threshold(options_.p_isolate, 1.0);
    isolation_threshold_[2] = stats::chi2_threshold(options_.p_isolate, 2.0);
    int visible = 0;
    for (int i = 0; i < parity_.working_count(); ++i) {
      visible += parity_.signature_gain(i) > 0.0 ? 1 : 0;
    }
    const double arl = 2.0 * static_cast<double>(std::max(visible, 1)) / options_.cusum_rate;
    cusum_h_ = cusum_threshold_for_arl(options_.cusum_drift, arl);
  } else {
    chi2_threshold_ = kInf;
    clear_threshold_ = kInf;
    isolation_threshold_.fill(kInf);
    cusum_h_ = kInf;
  }
  restart_detection();
}

void FaultDetector::restart_detection() noexcept {
  const int d = parity_.dim();
  state_ = d > 0 ? FdiState::kMonitoring : FdiState::kBlind;
  g_pos_.fill(0.0);
  g_neg_.fill(0.0);
  ring_.setZero(d, options_.window);
  ring_q_.setZero(parity_.signature_columns(), options_.window);
  q_sum_.setZero(parity_.signature_columns());
  q_residual_.setZero(parity_.signature_columns());
  ring_head_ = 0;
  ring_count_ = 0;
  since_alarm_.setZero(d);
  since_alarm_largest_.setZero(d);
  since_alarm_largest_norm2_ = -1.0;
  residual_sum_.setZero(d);
  ring_norm2_.fill(0.0);
  samples_in_alarm_ = 0;
}

int FaultDetector::evaluate_isolation(double& best, double& second) noexcept {
  const int ns = parity_.sensor_count();
  // Per-sensor maximum over windows of ‖B_sᵀ S‖² / L.
  std::array<double, kMaxChannels> g_max{};
  const auto consider = [&](const VecN& S, int L) {
    const double inv_L = 1.0 / (static_cast<double>(L) * sum_variance_factor_);
    for (int i = 0; i < ns; ++i) {
      if (parity_.signature_rank(i) == 0) {
        continue;
      }
      projection_.noalias() = parity_.signature_basis(i).transpose() * S;
      const auto k = static_cast<std::size_t>(i);
      g_max[k] = std::max(g_max[k], projection_.squaredNorm() * inv_L);
    }
  };
  // Suffix windows of the ring, newest first. Each window leaves out its largest sample (by
  // ‖p‖²): a single outlier (the sample that raised a false alarm, or a one-sample glitch) can
  // then never carry the evidence, at the cost of one sample of a real fault's evidence.
  // B_sᵀ(Σp − p_max) = Σ B_sᵀp − B_sᵀp_max: the sums run over the stored projections.
  const int w = options_.window;
  q_sum_.setZero();
  int largest_col = -1;
  double largest = -1.0;
  for (int age = 0; age < ring_count_; ++age) {
    const int col = ((ring_head_ - age) % w + w) % w;
    q_sum_ += ring_q_.col(col);
    const double norm2 = ring_norm2_[static_cast<std::size_t>(col)];
    if (norm2 > largest) {
      largest = norm2;
      largest_col = col;
    }
    if (age >= 1) {
      q_residual_ = q_sum_ - ring_q_.col(largest_col);
      const double inv_L = 1.0 / (static_cast<double>(age) * sum_variance_factor_);
      for (int i = 0; i < ns; ++i) {
        const int rank = parity_.signature_rank(i);
        if (rank == 0) {
          continue;
        }
        const auto k = static_cast<std::size_t>(i);
        g_max[k] = std::max(g_max[k], q_residual_.segment(parity_.signature_offset(i), rank).squaredNorm() * inv_L);
      }
    }
  }
  // A long alarm: the whole evidence since the alarm sample as one more window, again without
  // its largest sample.
  if (samples_in_alarm_ > ring_count_) {
    residual_sum_ = since_alarm_ - since_alarm_largest_;
    consider(residual_sum_, samples_in_alarm_ - 1);
  }
  int best_i = -1;
  best = 0.0;
  second = 0.0;
  for (int i = 0; i < ns; ++i) {
    const double g = g_max[static_cast<std::size_t>(i)];
    if (g > best) {
      second = best;
      best = g;
      best_i = i;
    } else if (g > second) {
      second = g;
    }
  }
  return best_i;
}

void FaultDetector::exclude(int sensor) noexcept {
  const ChannelMask reduced = parity_.mask().minus(block_.channels_of(sensor));
  parity_.rebuild(block_, reduced, R_);
  if (excluded_count_ < kMaxChannels) {
    excluded_[static_cast<std::size_t>(excluded_count_++)] = sensor;
  }
  configure();
}

FdiResult FaultDetector::update(const VecN& y) noexcept {
  FdiResult r;
  r.mask = parity_.mask();
  r.mode = parity_.mode();
  r.state = state_;
  r.threshold = chi2_threshold_;
  r.p_fa = options_.p_fa;
  r.cusum_threshold = cusum_h_;
  if (y.size() < block_.channel_count()) {
    r.input_ok = false;
    return r;
  }
  for (int c : parity_.channels()) {
    if (!std::isfinite(y(c))) {
      r.input_ok = false;
      return r;
    }
  }
  const int d = parity_.dim();
  if (d == 0) {
    return r;  // blind
  }

  parity_.project(y, p_);
  r.statistic = p_.squaredNorm();
  r.instant_alarm = r.statistic > chi2_threshold_;

  // Channel CUSUMs.
  const int nw = parity_.working_count();
  x_.noalias() = cusum_scale_ * (parity_.unit_signatures().transpose() * p_);
  const double kappa = options_.cusum_drift;
  double g_top = 0.0;
  for (int i = 0; i < nw; ++i) {
    if (parity_.signature_gain(i) <= 0.0) {
      continue;
    }
    const auto k = static_cast<std::size_t>(i);
    g_pos_[k] = std::max(0.0, g_pos_[k] + x_(i) - kappa);
    g_neg_[k] = std::max(0.0, g_neg_[k] - x_(i) - kappa);
    g_top = std::max({g_top, g_pos_[k], g_neg_[k]});
  }
  r.cusum = g_top;
  r.cusum_alarm = g_top > cusum_h_;
  if (r.cusum_alarm) {
    g_pos_.fill(0.0);
    g_neg_.fill(0.0);
  }

  // Onset window.
  ring_head_ = (ring_head_ + 1) % options_.window;
  ring_.col(ring_head_) = p_;
  ring_q_.col(ring_head_).noalias() = parity_.signature_bases().transpose() * p_;
  ring_norm2_[static_cast<std::size_t>(ring_head_)] = r.statistic;
  ring_count_ = std::min(ring_count_ + 1, options_.window);

  if (state_ == FdiState::kMonitoring && (r.instant_alarm || r.cusum_alarm)) {
    state_ = FdiState::kAlarm;
    samples_in_alarm_ = 0;
    since_alarm_.setZero(d);
    since_alarm_largest_.setZero(d);
    since_alarm_largest_norm2_ = -1.0;
  }
  if (state_ == FdiState::kAlarm || state_ == FdiState::kConfirmed) {
    // Everything since (and including) the alarm sample, and its largest sample.
    since_alarm_ += p_;
    if (r.statistic > since_alarm_largest_norm2_) {
      since_alarm_largest_norm2_ = r.statistic;
      since_alarm_largest_ = p_;
    }
    ++samples_in_alarm_;
    double best = 0.0;
    double second = 0.0;
    const int best_i = evaluate_isolation(best, second);
    r.glr_best = best;
    r.glr_second = second;
    r.candidate_sensor = best_i >= 0 ? parity_.sensor(best_i) : -1;
    r.samples_in_alarm = samples_in_alarm_;
    const bool may_isolate = parity_.mode() == FdiMode::kDetectAndIsolate && best_i >= 0;
    if (may_isolate &&
        best >= isolation_threshold_[static_cast<std::size_t>(parity_.signature_rank(best_i))] &&
        best - second >= options_.isolation_margin) {
      const int sensor = parity_.sensor(best_i);
      exclude(sensor);
      r.state = FdiState::kIsolated;
      r.isolated_sensor = sensor;
      r.mask = parity_.mask();
      r.mode = parity_.mode();
      return r;
    }
    // Mean evidence since the alarm without its largest sample (normally the one that raised it).
    const int rest = samples_in_alarm_ - 1;
    const bool evidence_gone =
        rest >= 1 && (since_alarm_ - since_alarm_largest_).squaredNorm() /
                                 (static_cast<double>(rest) * sum_variance_factor_) <
                             clear_threshold_;
    if (evidence_gone && !r.instant_alarm && !r.cusum_alarm) {
      state_ = FdiState::kMonitoring;
      samples_in_alarm_ = 0;
    } else if (samples_in_alarm_ >= options_.confirm_samples) {
      state_ = FdiState::kConfirmed;
    }
  }
  r.state = state_;
  return r;
}

}  // namespace redlab::estimators
