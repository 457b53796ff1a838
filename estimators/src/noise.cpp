#include "redlab/estimators/noise.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::estimators {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
/// Above this many degrees of freedom the χ² quantiles come from Wilson–Hilferty's cube-root
/// normal approximation (relative error < 1e-6 there), below it from stats::chi2_threshold.
constexpr double kWilsonHilfertyDof = 1e4;
/// Samples whose mean is the offset removed before the running sums of the Allan deviation. It
/// is within ~σ·√(c/65536) ≈ σ/140 of the record's mean for a still capture, so |S| stays below
/// ~σ·(√N + N/140): 3e4·σ for 3.6 M samples, costing ~4 of double's 16 digits at m = 1, and the
/// record is read once.
constexpr long long kOffsetSamples = 65536;
/// Doubles of running sums per block of the Allan accumulation (32 KiB: the block and the
/// blocks at the offsets of the small factors stay in L1/L2 while every factor visits it).
constexpr long long kAllanBlockDoubles = 4096;
/// Lags of the first autocovariance round; each further round doubles the total.
constexpr int kFirstLagRound = 32;
/// Squared correlation of Hann-windowed periodogram bins at lag 1 and 2 (white noise).
constexpr double kHannBinCorrelation1 = 4.0 / 9.0;
constexpr double kHannBinCorrelation2 = 1.0 / 36.0;
/// Default Welch segment length cap of characterise_noise (samples).
constexpr int kMaxAutoSegment = 65536;

std::string channel_text(int c) { return "channel " + std::to_string(c); }

void check_rate(const char* function, double sample_rate_Hz) {
  if (!(sample_rate_Hz > 0.0) || !std::isfinite(sample_rate_Hz)) {
    throw std::invalid_argument(std::string(function) + ": sample_rate_Hz = " +
                                number_text(sample_rate_Hz) + " (Hz) must be positive and finite");
  }
}

/// Quantile of χ²_ν/ν at lower-tail probability p.
double chi2_over_nu_quantile(double nu, double p) {
  if (nu <= kWilsonHilfertyDof) {
    return stats::chi2_threshold(1.0 - p, nu) / nu;
  }
  const double h = 2.0 / (9.0 * nu);
  const double z = stats::normal_quantile(p);
  return std::pow(1.0 - h + z * std::sqrt(h), 3.0);
}

/// [low, high] multipliers of an estimated standard deviation for the kNoiseConfidence interval
/// of a variance estimated with ν degrees of freedom: σ ∈ σ̂·[1/√q_hi, 1/√q_lo].
std::pair<double, double> sd_interval_factors(double nu) {
  if (!(nu > 0.0) || !std::isfinite(nu)) {
    return {kNaN, kNaN};
  }
  const double tail = 0.5 * (1.0 - kNoiseConfidence);
  const double q_lo = chi2_over_nu_quantile(nu, tail);
  const double q_hi = chi2_over_nu_quantile(nu, 1.0 - tail);
  return {1.0 / std::sqrt(q_hi), 1.0 / std::sqrt(q_lo)};
}

// ---- fast Allan sums -------------------------------------------------------------------------

/// Lanes of one step: the C channels of one sample (C ≥ 3), or J consecutive samples of every
/// channel (C = 1: 4, C = 2: 2), so that Eigen's SSE2 packets are full. Lane l is channel l % C.
template <int C>
inline constexpr int kSamplesPerStep = C == 1 ? 4 : (C == 2 ? 2 : 1);

template <int C>
struct AllanSums {
  static constexpr int J = kSamplesPerStep<C>;
  static constexpr int L = C * J;
  using Lanes = Eigen::Array<double, L, 1>;
  using Channels = Eigen::Array<double, C, 1>;

  /// Sample i of channel c is y[i·stride + c]. Writes S[k·C + c] = Σ_{i<k}(y_ic − o_c), k = 0..n,
  /// in one pass, o_c the mean of the first kOffsetSamples samples, each channel's running sum
  /// added with TwoSum and its rounding errors carried, so that S_k is the exact sum rounded
  /// once. Returns false if a sample is not finite (S is then unusable).
  [[gnu::flatten]] static bool running_sums(const double* y, Eigen::Index stride, long long n, double* S) {
    const long long head = std::min(n, kOffsetSamples);
    Channels offset = Channels::Zero();
    for (long long k = 0; k < head; ++k) {
      offset += Eigen::Map<const Channels>(y + k * stride);
    }
    offset /= static_cast<double>(head);
    Channels sum = Channels::Zero();
    Channels carry = Channels::Zero();
    Eigen::Map<Channels>(S).setZero();
    for (long long k = 0; k < n; ++k) {
      const Channels v = Eigen::Map<const Channels>(y + k * stride) - offset;
      const Channels t = sum + v;
      const Channels v_part = t - sum;  // TwoSum: t + error = sum + v exactly
      carry += (sum - (t - v_part)) + (v - v_part);
      sum = t;
      Eigen::Map<Channels>(S + (k + 1) * C) = sum + carry;
    }
    // A non-finite sample leaves the running sum non-finite from there on.
    return Eigen::Map<const Channels>(S + n * C).allFinite();
  }

  /// Adds Σ_{j∈[j0,j1)} t_j², t_j = (S_{j+2m} − S_{j+m}) − (S_{j+m} − S_j), to sums[c].
  [[gnu::flatten]] static void add_terms(const double* S, long long m, long long j0, long long j1, double* sums) {
    const double* p0 = S + j0 * C;
    const double* p1 = p0 + m * C;
    const double* p2 = p1 + m * C;
    const long long n = j1 - j0;
    using In = Eigen::Map<const Lanes>;
    Lanes a0 = Lanes::Zero();
    Lanes a1 = Lanes::Zero();
    long long j = 0;
    // With ≤ 2 packets of lanes, a second accumulator hides the add latency; from 4 packets on
    // the lanes are enough independent chains (and more would spill the 16 SSE registers).
    if constexpr (L <= 4) {
      for (; j + 2 * J <= n; j += 2 * J) {
        const long long i = j * C;
        const long long k = (j + J) * C;
        const Lanes t0 = (In(p2 + i) - In(p1 + i)) - (In(p1 + i) - In(p0 + i));
        const Lanes t1 = (In(p2 + k) - In(p1 + k)) - (In(p1 + k) - In(p0 + k));
        a0 += t0.square();
        a1 += t1.square();
      }
    }
    for (; j + J <= n; j += J) {
      const long long i = j * C;
      const Lanes t0 = (In(p2 + i) - In(p1 + i)) - (In(p1 + i) - In(p0 + i));
      a0 += t0.square();
    }
    a0 += a1;
    for (int l = 0; l < L; ++l) {
      sums[l % C] += a0[l];
    }
    for (; j < n; ++j) {  // fewer than J samples left (C ≤ 2 only)
      for (int c = 0; c < C; ++c) {
        const double t = (p2[j * C + c] - p1[j * C + c]) - (p1[j * C + c] - p0[j * C + c]);
        sums[c] += t * t;
      }
    }
  }

  /// The same for the octave pair m and 2m at once, j ∈ [j0, j1) (j1 ≤ n − 4m + 1): with
  /// d_k = S_{j+km} − S_j, t_m = d₂ − 2d₁ and t_2m = d₄ − 2d₂ share their loads (4 for two
  /// terms instead of 6), summed as ¼t² = (½d − d′)² and scaled back by 4 (exact).
  [[gnu::flatten]] static void add_octave_pair(const double* S, long long m, long long j0, long long j1,
                                               double* sums_m, double* sums_2m) {
    const double* p0 = S + j0 * C;
    const double* p1 = p0 + m * C;
    const double* p2 = p1 + m * C;
    const double* p4 = p2 + 2 * m * C;
    const long long n = j1 - j0;
    using In = Eigen::Map<const Lanes>;
    Lanes a = Lanes::Zero();
    Lanes b = Lanes::Zero();
    long long j = 0;
    for (; j + J <= n; j += J) {
      const long long i = j * C;
      const Lanes s0 = In(p0 + i);
      const Lanes d1 = In(p1 + i) - s0;
      const Lanes d2 = In(p2 + i) - s0;
      const Lanes d4 = In(p4 + i) - s0;
      const Lanes u = 0.5 * d2 - d1;
      const Lanes v = 0.5 * d4 - d2;
      a += u.square();
      b += v.square();
    }
    for (int l = 0; l < L; ++l) {
      sums_m[l % C] += 4.0 * a[l];
      sums_2m[l % C] += 4.0 * b[l];
    }
    for (; j < n; ++j) {  // fewer than J samples left (C ≤ 2 only)
      for (int c = 0; c < C; ++c) {
        const double s0 = p0[j * C + c];
        const double d1 = p1[j * C + c] - s0;
        const double d2 = p2[j * C + c] - s0;
        const double d4 = p4[j * C + c] - s0;
        sums_m[c] += (d2 - 2.0 * d1) * (d2 - 2.0 * d1);
        sums_2m[c] += (d4 - 2.0 * d2) * (d4 - 2.0 * d2);
      }
    }
  }

  /// sums[p·C + c] = Σ_j t_j² of factor p for channel c. S holds (n + 1)·C doubles. Within each
  /// block of j, consecutive octave factors go in pairs (add_octave_pair); the j that only the
  /// smaller one of a pair has (n − 4m < j ≤ n − 2m) and unpaired factors go singly.
  static bool run(const double* y, Eigen::Index stride, long long n, std::span<const long long> factors,
                  double* S, double* sums) {
    if (!running_sums(y, stride, n, S)) {
      return false;
    }
    std::fill(sums, sums + factors.size() * C, 0.0);
    const long long block = std::max<long long>(2 * J, kAllanBlockDoubles / C / (2 * J) * (2 * J));
    for (long long j0 = 0; j0 < n; j0 += block) {
      for (std::size_t p = 0; p < factors.size();) {
        const long long m = factors[p];
        long long j_single = j0;  // first j left for m alone
        const bool pair = p + 1 < factors.size() && factors[p + 1] == 2 * m;
        if (pair) {
          const long long j_pair = std::min(j0 + block, n - 4 * m + 1);
          if (j_pair > j0) {
            add_octave_pair(S, m, j0, j_pair, sums + p * C, sums + (p + 1) * C);
            j_single = j_pair;
          }
        }
        const long long j1 = std::min(j0 + block, n - 2 * m + 1);
        if (j1 > j_single) {
          add_terms(S, m, j_single, j1, sums + p * C);
        }
        p += pair ? 2 : 1;
      }
    }
    return true;
  }
};

using AllanRun = bool (*)(const double*, Eigen::Index, long long, std::span<const long long>, double*, double*);

template <std::size_t... I>
constexpr std::array<AllanRun, sizeof...(I)> allan_runs(std::index_sequence<I...>) {
  return {&AllanSums<static_cast<int>(I) + 1>::run...};
}
constexpr std::array<AllanRun, kMaxChannels> kAllanRuns =
    allan_runs(std::make_index_sequence<kMaxChannels>{});

/// The curve of one channel from its sums of squared terms (Σ_j t_j², factor order).
AllanCurve make_curve(double sample_rate_Hz, long long n, const std::vector<long long>& factors,
                      const std::vector<double>& term_square_sums) {
  AllanCurve c;
  c.sample_rate_Hz = sample_rate_Hz;
  c.samples = n;
  c.factor = factors;
  const std::size_t K = factors.size();
  c.tau_s.resize(K);
  c.adev.resize(K);
  c.terms.resize(K);
  c.edf.resize(K);
  c.adev_low.resize(K);
  c.adev_high.resize(K);
  for (std::size_t p = 0; p < K; ++p) {
    const long long m = factors[p];
    const double md = static_cast<double>(m);
    c.terms[p] = n - 2 * m + 1;
    c.tau_s[p] = md / sample_rate_Hz;
    const double avar = term_square_sums[p] / (2.0 * md * md * static_cast<double>(c.terms[p]));
    c.adev[p] = std::sqrt(avar);
    c.edf[p] = allan_edf_white(n, m);
    const auto [lo, hi] = sd_interval_factors(c.edf[p]);
    c.adev_low[p] = c.adev[p] * lo;
    c.adev_high[p] = c.adev[p] * hi;
  }
  return c;
}

void check_allan_input(const char* function, long long n, double sample_rate_Hz) {
  check_rate(function, sample_rate_Hz);
  if (n < 4) {
    throw std::invalid_argument(std::string(function) + ": " + std::to_string(n) +
                                " samples; the Allan deviation needs at least 4 (m = 1 needs 4m ≤ N)");
  }
}

// ---- reading the curve: the two-parameter −1/2 line -------------------------------------

/// ν-weighted least squares of y_k = a − β·x_k (x_k = 1/τ_k) over points [first, last]: the
/// two-parameter −1/2 line. Returns false when the normal equations are singular.
struct WhiteLine {
  double level{0.0};  ///< a = N² (units²·s)
  double beta{0.0};   ///< β (units²·s²)
  /// g_k with a = Σ g_k y_k, k = first..last (for the standard-error bound).
  std::vector<double> level_weights;
};

bool fit_white_line(const std::vector<double>& y, const std::vector<double>& x, const std::vector<double>& nu,
                    std::size_t first, std::size_t last, WhiteLine& out) {
  double sw = 0.0;
  double sx = 0.0;
  for (std::size_t k = first; k <= last; ++k) {
    sw += nu[k];
    sx += nu[k] * x[k];
  }
  const double xm = sx / sw;
  double sxx = 0.0;
  for (std::size_t k = first; k <= last; ++k) {
    sxx += nu[k] * (x[k] - xm) * (x[k] - xm);
  }
  if (!(sxx > 0.0)) {
    return false;
  }
  // Centred: y = ȳ_w + s·(x − x̄_w), slope s = −β, level a = ȳ_w − s·x̄_w. As weights on y:
  // s = Σ ν_k (x_k − x̄) y_k / Sxx, ȳ_w = Σ ν_k y_k / Σν, so g_k = ν_k/Σν − x̄·ν_k (x_k − x̄)/Sxx.
  out.level_weights.resize(last + 1 - first);
  double level = 0.0;
  double slope = 0.0;
  for (std::size_t k = first; k <= last; ++k) {
    const double g = nu[k] / sw - xm * nu[k] * (x[k] - xm) / sxx;
    out.level_weights[k - first] = g;
    level += g * y[k];
    slope += nu[k] * (x[k] - xm) * y[k] / sxx;
  }
  out.level = level;
  out.beta = -slope;
  return true;
}

/// First non-finite sample of row-major-by-sample data, as "channel c, sample k".
std::string first_non_finite(const double* y, Eigen::Index stride, long long n, int channels) {
  for (long long k = 0; k < n; ++k) {
    for (int c = 0; c < channels; ++c) {
      if (!std::isfinite(y[k * stride + c])) {
        return channel_text(c) + ", sample " + std::to_string(k) + " is " + number_text(y[k * stride + c]);
      }
    }
  }
  return "the samples' sum overflows";
}

}  // namespace

// ---- R and c -------------------------------------------------------------------------------------

NoiseEstimate estimate_noise(std::span<const Eigen::MatrixXd> segments, double sample_rate_Hz,
                             const NoiseEstimateOptions& options) {
  check_rate("estimate_noise", sample_rate_Hz);
  if (segments.empty()) {
    throw std::invalid_argument("estimate_noise: no segment; give at least one still segment");
  }
  if (!(options.window_factor > 0.0) || !std::isfinite(options.window_factor)) {
    throw std::invalid_argument("estimate_noise: window_factor = " + number_text(options.window_factor) +
                                " must be positive and finite (Sokal's C, typically 4 to 8)");
  }
  if (options.max_lag < 1) {
    throw std::invalid_argument("estimate_noise: max_lag = " + std::to_string(options.max_lag) +
                                " must be at least 1 (samples)");
  }
  const Eigen::Index C = segments[0].rows();
  if (C < 1 || C > kMaxChannels) {
    throw std::invalid_argument("estimate_noise: segment 0 has " + std::to_string(C) +
                                " rows (channels); 1 to " + std::to_string(kMaxChannels) + " are supported");
  }
  constexpr Eigen::Index kMinSegment = 8;
  long long N = 0;
  Eigen::Index shortest = segments[0].cols();
  for (std::size_t s = 0; s < segments.size(); ++s) {
    const Eigen::MatrixXd& X = segments[s];
    if (X.rows() != C) {
      throw std::invalid_argument("estimate_noise: segment " + std::to_string(s) + " has " +
                                  std::to_string(X.rows()) + " rows, segment 0 has " + std::to_string(C) +
                                  ": every segment needs one row per channel");
    }
    if (X.cols() < kMinSegment) {
      throw std::invalid_argument("estimate_noise: segment " + std::to_string(s) + " has " +
                                  std::to_string(X.cols()) + " samples; at least " +
                                  std::to_string(kMinSegment) + " are needed");
    }
    if (!X.allFinite()) {
      for (Eigen::Index k = 0; k < X.cols(); ++k) {
        for (Eigen::Index c = 0; c < C; ++c) {
          if (!std::isfinite(X(c, k))) {
            throw std::invalid_argument("estimate_noise: segment " + std::to_string(s) + ", " +
                                        channel_text(static_cast<int>(c)) + ", sample " + std::to_string(k) +
                                        " is " + number_text(X(c, k)));
          }
        }
      }
    }
    N += X.cols();
    shortest = std::min(shortest, X.cols());
  }
  const int S = static_cast<int>(segments.size());
  const double dof = static_cast<double>(N - S);
  const int lag_cap = static_cast<int>(std::min<Eigen::Index>(options.max_lag, std::max<Eigen::Index>(1, shortest / 4)));

  // Pooled cross-products (lag 0) and lag products per channel, in rounds of lags until every
  // channel's window has converged or reached the cap.
  MatNN products = MatNN::Zero(C, C);
  Eigen::MatrixXd lag_sums = Eigen::MatrixXd::Zero(C, lag_cap + 1);  // [channel, lag]
  std::vector<double> pairs(static_cast<std::size_t>(lag_cap) + 1, 0.0);  // Σ_s (n_s − k)
  for (int k = 0; k <= lag_cap; ++k) {
    for (const Eigen::MatrixXd& X : segments) {
      pairs[static_cast<std::size_t>(k)] += static_cast<double>(X.cols() - k);
    }
  }
  std::vector<int> window(static_cast<std::size_t>(C), 0);  // 0: not yet converged
  std::vector<double> gamma0(static_cast<std::size_t>(C), 0.0);
  int computed = 0;  // lags 1..computed are in lag_sums
  int target = std::min(kFirstLagRound, lag_cap);
  bool first_round = true;
  for (;;) {
    for (const Eigen::MatrixXd& X : segments) {
      const Eigen::VectorXd mean = X.rowwise().mean();
      const Eigen::MatrixXd Xc = (X.colwise() - mean).transpose();  // samples × channels
      if (first_round) {
        products.noalias() += Xc.transpose() * Xc;
      }
      const Eigen::Index n = Xc.rows();
      for (Eigen::Index c = 0; c < C; ++c) {
        if (window[static_cast<std::size_t>(c)] != 0) {
          continue;
        }
        for (int k = computed + 1; k <= target; ++k) {
          lag_sums(c, k) += Xc.col(c).head(n - k).dot(Xc.col(c).tail(n - k));
        }
      }
    }
    if (first_round) {
      for (Eigen::Index c = 0; c < C; ++c) {
        if (!(products(c, c) > 0.0)) {
          throw std::invalid_argument("estimate_noise: " + channel_text(static_cast<int>(c)) +
                                      " is constant over every segment (stuck, disconnected, or its noise is "
                                      "below one count): its noise cannot be characterised");
        }
        gamma0[static_cast<std::size_t>(c)] = products(c, c) / static_cast<double>(N);
      }
      first_round = false;
    }
    computed = target;
    bool all_done = true;
    for (Eigen::Index c = 0; c < C; ++c) {
      const std::size_t ci = static_cast<std::size_t>(c);
      if (window[ci] != 0) {
        continue;
      }
      double tau = 0.5;
      for (int M = 1; M <= computed; ++M) {
        tau += lag_sums(c, M) / pairs[static_cast<std::size_t>(M)] / gamma0[ci];
        if (static_cast<double>(M) >= options.window_factor * tau) {
          window[ci] = M;
          break;
        }
      }
      all_done = all_done && window[ci] != 0;
    }
    if (all_done || computed == lag_cap) {
      break;
    }
    target = std::min(2 * computed, lag_cap);
  }

  NoiseEstimate out;
  out.segments = S;
  out.samples = N;
  out.model.R = products / dof;
  out.model.c.resize(C);
  out.model.sample_rate_Hz = sample_rate_Hz;
  out.model.dof = dof;
  out.correlation.resize(C, C);
  out.R_se.resize(C, C);
  out.c_se.resize(C);
  out.effective_dof.resize(C);
  out.window.resize(static_cast<std::size_t>(C));
  out.autocorrelation.resize(static_cast<std::size_t>(C));
  const double mean_removal = static_cast<double>(S) / static_cast<double>(N);
  for (Eigen::Index c = 0; c < C; ++c) {
    const std::size_t ci = static_cast<std::size_t>(c);
    if (window[ci] == 0) {
      window[ci] = computed;
      out.unconverged_channels.push_back(static_cast<int>(c));
    }
    const int M = window[ci];
    out.window[ci] = M;
    std::vector<double>& rho = out.autocorrelation[ci];
    rho.resize(static_cast<std::size_t>(M) + 1);
    rho[0] = 1.0;
    double c_raw = 1.0;
    for (int k = 1; k <= M; ++k) {
      rho[static_cast<std::size_t>(k)] = lag_sums(c, k) / pairs[static_cast<std::size_t>(k)] / gamma0[ci];
      c_raw += 2.0 * rho[static_cast<std::size_t>(k)];
    }
    const double denominator = 1.0 - (2.0 * M + 1.0 - c_raw) * mean_removal;
    const double cc = c_raw / denominator;
    if (!(c_raw > 0.0) || !(denominator > 0.0) || !std::isfinite(cc)) {
      throw std::invalid_argument("estimate_noise: " + channel_text(static_cast<int>(c)) +
                                  ": the integrated autocorrelation comes out as " + number_text(c_raw) +
                                  " over a window of " + std::to_string(M) +
                                  " lags: the samples are anti-correlated, which a still low-pass sensor "
                                  "does not produce (differenced or high-passed data?)");
    }
    out.model.c(c) = cc;
    out.c_se(c) = cc * std::sqrt(2.0 * (2.0 * M + 1.0) / static_cast<double>(N));
  }
  for (Eigen::Index i = 0; i < C; ++i) {
    for (Eigen::Index j = 0; j < C; ++j) {
      const std::vector<double>& ri = out.autocorrelation[static_cast<std::size_t>(i)];
      const std::vector<double>& rj = out.autocorrelation[static_cast<std::size_t>(j)];
      const std::size_t M = std::min(ri.size(), rj.size());
      double kappa = 1.0;
      for (std::size_t k = 1; k < M; ++k) {
        kappa += 2.0 * ri[k] * rj[k];
      }
      const double Rij = out.model.R(i, j);
      const double Rii = out.model.R(i, i);
      const double Rjj = out.model.R(j, j);
      out.correlation(i, j) = i == j ? 1.0 : Rij / std::sqrt(Rii * Rjj);
      out.R_se(i, j) = std::sqrt((Rij * Rij + Rii * Rjj) * kappa / dof);
      if (i == j) {
        out.effective_dof(i) = dof / kappa;
      }
    }
  }
  return out;
}

NoiseEstimate estimate_noise(const Eigen::MatrixXd& segment, double sample_rate_Hz,
                             const NoiseEstimateOptions& options) {
  return estimate_noise(std::span<const Eigen::MatrixXd>(&segment, 1), sample_rate_Hz, options);
}

// ---- Allan deviation -------------------------------------------------------------------------

std::vector<long long> allan_octave_factors(long long samples, long long max_factor) {
  std::vector<long long> factors;
  for (long long m = 1; 4 * m <= samples && (max_factor <= 0 || m <= max_factor); m *= 2) {
    factors.push_back(m);
  }
  return factors;
}

double allan_edf_white(long long samples, long long m) {
  const double Nx = static_cast<double>(samples) + 1.0;
  const double md = static_cast<double>(m);
  return (3.0 * (Nx - 1.0) / (2.0 * md) - 2.0 * (Nx - 2.0) / Nx) * 4.0 * md * md / (4.0 * md * md + 5.0);
}

std::vector<AllanCurve> allan_deviation(const Eigen::Ref<const Eigen::MatrixXd>& samples,
                                        double sample_rate_Hz, long long max_factor) {
  const long long n = samples.cols();
  const int C = static_cast<int>(samples.rows());
  check_allan_input("allan_deviation", n, sample_rate_Hz);
  if (C < 1 || C > kMaxChannels) {
    throw std::invalid_argument("allan_deviation: " + std::to_string(C) + " rows (channels); 1 to " +
                                std::to_string(kMaxChannels) + " are supported");
  }
  const std::vector<long long> factors = allan_octave_factors(n, max_factor);
  const std::size_t K = factors.size();
  // One buffer per call: the running sums of every channel, interleaved like the input.
  const auto S = std::make_unique_for_overwrite<double[]>(static_cast<std::size_t>((n + 1) * C));
  std::vector<double> sums(K * static_cast<std::size_t>(C));
  if (!kAllanRuns[static_cast<std::size_t>(C - 1)](samples.data(), samples.outerStride(), n, factors,
                                                   S.get(), sums.data())) {
    throw std::invalid_argument("allan_deviation: " +
                                first_non_finite(samples.data(), samples.outerStride(), n, C) +
                                "; every sample must be finite");
  }
  std::vector<AllanCurve> curves;
  curves.reserve(static_cast<std::size_t>(C));
  std::vector<double> channel_sums(K);
  for (int c = 0; c < C; ++c) {
    for (std::size_t p = 0; p < K; ++p) {
      channel_sums[p] = sums[p * static_cast<std::size_t>(C) + static_cast<std::size_t>(c)];
    }
    curves.push_back(make_curve(sample_rate_Hz, n, factors, channel_sums));
  }
  return curves;
}

AllanCurve allan_deviation(std::span<const double> y, double sample_rate_Hz, long long max_factor) {
  const long long n = static_cast<long long>(y.size());
  check_allan_input("allan_deviation", n, sample_rate_Hz);
  const Eigen::Map<const Eigen::MatrixXd> row(y.data(), 1, static_cast<Eigen::Index>(n));
  return allan_deviation(row, sample_rate_Hz, max_factor).front();
}

AllanCurve allan_deviation_direct(std::span<const double> y, double sample_rate_Hz, long long max_factor) {
  const long long n = static_cast<long long>(y.size());
  check_allan_input("allan_deviation_direct", n, sample_rate_Hz);
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (!std::isfinite(y[i])) {
      throw std::invalid_argument("allan_deviation_direct: sample " + std::to_string(i) + " is " +
                                  number_text(y[i]) + "; every sample must be finite");
    }
  }
  const std::vector<long long> factors = allan_octave_factors(n, max_factor);
  std::vector<double> sums(factors.size(), 0.0);
  for (std::size_t p = 0; p < factors.size(); ++p) {
    const long long m = factors[p];
    double sum = 0.0;
    for (long long j = 0; j + 2 * m <= n; ++j) {
      double w = 0.0;
      for (long long i = j; i < j + m; ++i) {
        w += y[static_cast<std::size_t>(i + m)] - y[static_cast<std::size_t>(i)];
      }
      sum += w * w;
    }
    sums[p] = sum;
  }
  return make_curve(sample_rate_Hz, n, factors, sums);
}

// ---- reading the curve ---------------------------------------------------------------------------

AllanReadout read_allan(const AllanCurve& curve, double white_alpha) {
  const std::size_t K = curve.tau_s.size();
  if (curve.adev.size() != K || curve.edf.size() != K) {
    throw std::invalid_argument("read_allan: the curve has " + std::to_string(K) + " τ, " +
                                std::to_string(curve.adev.size()) + " deviations and " +
                                std::to_string(curve.edf.size()) + " degrees of freedom; they must match");
  }
  if (!(white_alpha > 0.0 && white_alpha < 1.0)) {
    throw std::invalid_argument("read_allan: white_alpha = " + number_text(white_alpha) + " must be in (0, 1)");
  }
  AllanReadout r;
  r.white_line.assign(K, kNaN);
  r.white_model_line.assign(K, kNaN);
  const auto usable = [&](std::size_t k) {
    return curve.adev[k] > 0.0 && std::isfinite(curve.adev[k]) && curve.edf[k] > 0.0 && curve.tau_s[k] > 0.0 &&
           std::isfinite(curve.edf[k]) && std::isfinite(curve.tau_s[k]);
  };
  if (K >= 2) {
    r.local_slope.resize(K - 1);
    for (std::size_t k = 0; k + 1 < K; ++k) {
      r.local_slope[k] = usable(k) && usable(k + 1)
                             ? std::log(curve.adev[k + 1] / curve.adev[k]) / std::log(curve.tau_s[k + 1] / curve.tau_s[k])
                             : kNaN;
    }
  }
  // Bias instability: the minimum.
  for (std::size_t k = 0; k < K; ++k) {
    if (usable(k) && (r.bias_instability_index < 0 ||
                      curve.adev[k] < curve.adev[static_cast<std::size_t>(r.bias_instability_index)])) {
      r.bias_instability_index = static_cast<int>(k);
    }
  }
  if (r.bias_instability_index >= 0) {
    const std::size_t k = static_cast<std::size_t>(r.bias_instability_index);
    r.bias_instability = curve.adev[k] / kBiasInstabilityFactor;
    r.bias_instability_tau_s = curve.tau_s[k];
    r.bias_instability_is_bound = k + 1 == K;
  }
  // The −1/2 range: the longest run of ≥ 4 points that the two-parameter line fits.
  std::vector<double> lo(K, kNaN);
  std::vector<double> hi(K, kNaN);
  std::vector<double> y(K, kNaN);  // σ̂²τ
  std::vector<double> x(K, kNaN);  // 1/τ
  std::vector<double> log_tau(K, kNaN);
  for (std::size_t k = 0; k < K; ++k) {
    if (usable(k)) {
      lo[k] = chi2_over_nu_quantile(curve.edf[k], 0.5 * white_alpha);
      hi[k] = chi2_over_nu_quantile(curve.edf[k], 1.0 - 0.5 * white_alpha);
      y[k] = curve.adev[k] * curve.adev[k] * curve.tau_s[k];
      x[k] = 1.0 / curve.tau_s[k];
      log_tau[k] = std::log(curve.tau_s[k]);
    }
  }
  constexpr std::size_t kMinRun = 4;
  constexpr double kMaxSlopeSe = 0.1;
  // Largest relative bend |β|/(N²τ) inside a range. The two-term form drops the filter's
  // faster terms, ∝ e^{−τ/τ_filter}; with bend = 1.5·τ_filter they are below (4/3)·e^{−6}·¼ =
  // 0.08 % of σ² at τ ≥ 4·bend, where they would otherwise pull the short end of the line up
  // (and the level down). It also keeps two parameters from turning a flat stretch into a line
  // that bends throughout.
  constexpr double kMaxBend = 0.25;
  // Standard error of a ν-weighted slope of ln σ̂ (variance 1/(2ν)) on ln τ over [a, b].
  const auto slope_se = [&](std::size_t a, std::size_t b) {
    double sw = 0.0;
    double sx = 0.0;
    for (std::size_t k = a; k <= b; ++k) {
      sw += 2.0 * curve.edf[k];
      sx += 2.0 * curve.edf[k] * log_tau[k];
    }
    double sxx = 0.0;
    for (std::size_t k = a; k <= b; ++k) {
      sxx += 2.0 * curve.edf[k] * (log_tau[k] - sx / sw) * (log_tau[k] - sx / sw);
    }
    return 1.0 / std::sqrt(sxx);
  };
  std::size_t best_a = 0;
  std::size_t best_b = 0;
  double best_weight = -1.0;
  bool found = false;
  WhiteLine line;
  for (std::size_t a = 0; a < K; ++a) {
    double weight = 0.0;
    for (std::size_t b = a; b < K; ++b) {
      if (!usable(b)) {
        break;
      }
      weight += curve.edf[b];
      if (b + 1 - a < kMinRun || slope_se(a, b) > kMaxSlopeSe || !fit_white_line(y, x, curve.edf, a, b, line)) {
        continue;
      }
      bool ok = line.level > 0.0;
      for (std::size_t k = a; k <= b && ok; ++k) {
        const double model = line.level - line.beta * x[k];
        ok = std::abs(line.beta * x[k]) <= kMaxBend * line.level && y[k] / model >= lo[k] && y[k] / model <= hi[k];
      }
      if (!ok) {
        continue;
      }
      const std::size_t length = b + 1 - a;
      const std::size_t best_length = best_b + 1 - best_a;
      if (!found || length > best_length || (length == best_length && weight > best_weight)) {
        found = true;
        best_a = a;
        best_b = b;
        best_weight = weight;
      }
    }
  }
  if (!found) {
    return r;
  }
  fit_white_line(y, x, curve.edf, best_a, best_b, line);
  r.white_found = true;
  r.white_first = static_cast<int>(best_a);
  r.white_last = static_cast<int>(best_b);
  double sd_bound = 0.0;
  for (std::size_t k = best_a; k <= best_b; ++k) {
    sd_bound += std::abs(line.level_weights[k - best_a]) * y[k] * std::sqrt(2.0 / curve.edf[k]);
  }
  r.white_sigma_1s = std::sqrt(line.level);
  r.white_sigma_1s_se = 0.5 * sd_bound / r.white_sigma_1s;  // d√a = da/(2√a)
  r.white_density = std::sqrt(2.0) * r.white_sigma_1s;
  r.white_bend_s = line.beta / line.level;
  for (std::size_t k = 0; k < K; ++k) {
    const double tau = curve.tau_s[k];
    if (tau > 0.0) {
      r.white_line[k] = r.white_sigma_1s / std::sqrt(tau);
      const double model = line.level - line.beta / tau;
      r.white_model_line[k] = model > 0.0 ? std::sqrt(model / tau) : kNaN;
    }
  }
  // Free slope of the bend-corrected points, weights 2ν (1/Var(ln σ̂)). ln σ̂ is biased by
  // ½E[ln(χ²_ν/ν)] = −1/(2ν) − 1/(6ν²) + O(ν⁻³), most at the long-τ end: that is added back,
  // or the slope would come out steeper than −1/2 by a third of its standard error.
  double sw = 0.0;
  double sx = 0.0;
  double sy = 0.0;
  std::vector<double> corrected(K, kNaN);
  for (std::size_t k = best_a; k <= best_b; ++k) {
    const double nu = curve.edf[k];
    corrected[k] = std::log(curve.adev[k]) + 0.5 / nu + 1.0 / (6.0 * nu * nu) -
                   0.5 * std::log1p(-r.white_bend_s * x[k]);
    const double w = 2.0 * curve.edf[k];
    sw += w;
    sx += w * log_tau[k];
    sy += w * corrected[k];
  }
  double sxx = 0.0;
  double sxy = 0.0;
  for (std::size_t k = best_a; k <= best_b; ++k) {
    const double w = 2.0 * curve.edf[k];
    const double dx = log_tau[k] - sx / sw;
    sxx += w * dx * dx;
    sxy += w * dx * (corrected[k] - sy / sw);
  }
  r.white_slope = sxy / sxx;
  r.white_slope_se = 1.0 / std::sqrt(sxx);
  return r;
}

// ---- PSD density ---------------------------------------------------------------------------

PsdDensity psd_density(std::span<const double> y, double sample_rate_Hz, int segment_length,
                       double band_low_Hz, double band_high_Hz, double overlap) {
  check_rate("psd_density", sample_rate_Hz);
  if (!(band_low_Hz >= 0.0) || !(band_high_Hz > band_low_Hz) || !(band_high_Hz <= 0.5 * sample_rate_Hz)) {
    throw std::invalid_argument("psd_density: band [" + number_text(band_low_Hz) + ", " +
                                number_text(band_high_Hz) + "] Hz must satisfy 0 ≤ low < high ≤ fs/2 = " +
                                number_text(0.5 * sample_rate_Hz) + " Hz");
  }
  PsdDensity out;
  out.psd = welch_psd(y, sample_rate_Hz, segment_length, overlap);
  const std::size_t L = static_cast<std::size_t>(segment_length);
  double sum = 0.0;
  int M = 0;
  for (std::size_t k = 2; k < L / 2; ++k) {
    const double f = out.psd.frequency_hz[k];
    if (f < band_low_Hz || f > band_high_Hz) {
      continue;
    }
    if (M == 0) {
      out.band_low_Hz = f;
    }
    out.band_high_Hz = f;
    sum += out.psd.psd[k];
    ++M;
  }
  if (M == 0) {
    throw std::invalid_argument("psd_density: the band [" + number_text(band_low_Hz) + ", " +
                                number_text(band_high_Hz) + "] Hz holds no usable bin at a resolution of " +
                                number_text(out.psd.resolution_hz) +
                                " Hz (bins 0, 1 and Nyquist are excluded): widen the band or lengthen the segments");
  }
  out.bins = M;
  out.mean_psd = sum / M;
  out.density = std::sqrt(out.mean_psd);
  const double nu = out.psd.degrees_of_freedom[2];
  const double Md = static_cast<double>(M);
  const double spread = Md + 2.0 * std::max(0.0, Md - 1.0) * kHannBinCorrelation1 +
                        2.0 * std::max(0.0, Md - 2.0) * kHannBinCorrelation2;
  out.dof = nu * Md * Md / spread;
  const auto [lo, hi] = sd_interval_factors(out.dof);
  out.density_low = out.density * lo;
  out.density_high = out.density * hi;
  return out;
}

// ---- everything, per channel ---------------------------------------------------------------

double to_micro_g(double value_counts, double scale_counts_per_mps2) {
  return value_counts / scale_counts_per_mps2 / kGravity * 1e6;
}

NoiseCharacterisation characterise_noise(const Eigen::MatrixXd& capture, double sample_rate_Hz,
                                         const VecN& scale_counts_per_mps2,
                                         const NoiseCharacterisationOptions& options) {
  const Eigen::Index C = capture.rows();
  if (scale_counts_per_mps2.size() != C) {
    throw std::invalid_argument("characterise_noise: " + std::to_string(scale_counts_per_mps2.size()) +
                                " scale factors for " + std::to_string(C) + " channels; give one per channel");
  }
  for (Eigen::Index c = 0; c < C; ++c) {
    const double k = scale_counts_per_mps2(c);
    if (!(k > 0.0) || !std::isfinite(k)) {
      throw std::invalid_argument("characterise_noise: scale_counts_per_mps2[" + std::to_string(c) + "] = " +
                                  number_text(k) + " must be positive and finite (counts per m/s²)");
    }
  }
  if (!(options.band_high_Hz > 0.0)) {
    throw std::invalid_argument("characterise_noise: band_high_Hz = " + number_text(options.band_high_Hz) +
                                " must be set (Hz): the top of the flat band for the PSD density, well below "
                                "the sensors' filter corner (e.g. f_−3dB/10)");
  }
  int L = options.psd_segment_length;
  if (L == 0) {
    L = 4;
    while (2 * static_cast<Eigen::Index>(L) <= capture.cols() / 8 && 2 * L <= kMaxAutoSegment) {
      L *= 2;
    }
  }
  NoiseCharacterisation out;
  out.noise = estimate_noise(capture, sample_rate_Hz, options.noise);
  std::vector<AllanCurve> curves = allan_deviation(capture, sample_rate_Hz);
  std::vector<double> row(static_cast<std::size_t>(capture.cols()));
  out.channels.resize(static_cast<std::size_t>(C));
  for (Eigen::Index c = 0; c < C; ++c) {
    ChannelNoiseFigures& f = out.channels[static_cast<std::size_t>(c)];
    f.allan = std::move(curves[static_cast<std::size_t>(c)]);
    f.allan_readout = read_allan(f.allan, options.white_alpha);
    Eigen::Map<Eigen::RowVectorXd>(row.data(), capture.cols()) = capture.row(c);
    f.psd = psd_density(row, sample_rate_Hz, L, options.band_low_Hz, options.band_high_Hz, options.psd_overlap);
    const double k = scale_counts_per_mps2(c);
    f.scale_counts_per_mps2 = k;
    f.density_allan_ug_rtHz = to_micro_g(f.allan_readout.white_density, k);
    f.density_psd_ug_rtHz = to_micro_g(f.psd.density, k);
    f.white_sigma_1s_ug = to_micro_g(f.allan_readout.white_sigma_1s, k);
    f.bias_instability_ug = to_micro_g(f.allan_readout.bias_instability, k);
    f.noise_rms_ug = to_micro_g(std::sqrt(out.noise.model.R(c, c)), k);
  }
  return out;
}

}  // namespace redlab::estimators
