#include "redlab/estimators/study.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/nn_training_data.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/running_moments.hpp"
#include "redlab/estimators/study_theory.hpp"

namespace redlab::estimators {
namespace {

// At most this many tasks (blocks of consecutive runs) per sweep point: bounds the memory of the
// per-time-step ensemble accumulators (samples × 18 × 24 bytes a block).
constexpr int kMaxBlocksPerPoint = 12;

// Sub-stream numbers of derive_seed(): fixed, so a study's numbers never change with the code
// around them.
constexpr std::uint64_t kStreamUnit = 1;      // the unit's sensor errors (per point)
constexpr std::uint64_t kStreamTraining = 2;  // the net's calibration readings (per point)
constexpr std::uint64_t kStreamRun = 3;       // a run (per point and run)
constexpr std::uint64_t kStreamTruth = 4;     // within a run: process noise and random inputs
constexpr std::uint64_t kStreamNoise = 5;     // within a run: measurement noise

[[noreturn]] void fail(const StudyDefinition& s, const std::string& what) {
  throw std::invalid_argument("study \"" + s.name + "\": " + what);
}

const std::array<std::pair<SweepParameter, std::string_view>, 8> kParameterNames{{
    {SweepParameter::kNone, "none"},
    {SweepParameter::kRDiagSpread, "r-diag-spread"},
    {SweepParameter::kRNorm, "r-norm"},
    {SweepParameter::kCorrelation, "correlation"},
    {SweepParameter::kDNorm, "d-norm"},
    {SweepParameter::kInputFrequency, "input-frequency"},
    {SweepParameter::kBlock, "block"},
    {SweepParameter::kFailedSensors, "failed-sensors"},
}};

/// Estimator::name() of each bank slot, in BankEstimator order.
const std::array<const char*, kBankEstimatorCount> kEstimatorNames{
    "no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};

bool is_list_sweep(SweepParameter p) {
  return p == SweepParameter::kBlock || p == SweepParameter::kFailedSensors;
}

/// A step of a held piecewise input that falls inside the counted samples.
struct StepSpec {
  int axis{0};
  double t_s{0.0};
  double step{0.0};   // the jump on `axis` (m/s²)
  int first{0};       // counted index of the first sample that carries the new value
  int end{0};         // counted index one past the last sample before the next step or the end
};

/// First sample k whose time k·dt (as run_one computes it) is at or after t_s; `cap` if that is
/// at or beyond sample `cap` (the run's length).
int first_sample_at(double t_s, double dt, int cap) {
  if (!(t_s / dt < cap)) return cap;
  int k = std::max(0, static_cast<int>(std::floor(t_s / dt)) - 1);
  while (k < cap && k * dt < t_s) ++k;
  return k;
}

/// The steps of c's held piecewise input whose first sample is counted.
std::vector<StepSpec> counted_steps(const StudyCase& c) {
  std::vector<StepSpec> out;
  if (!c.input.piecewise || c.input.piecewise->linear) return out;
  const PiecewiseInput& p = *c.input.piecewise;
  const double dt = 1.0 / c.rate_hz;
  std::vector<std::pair<std::size_t, int>> changes;  // (point index, first sample)
  for (std::size_t i = 1; i < p.t_s.size(); ++i) {
    if (p.f_inB[i] != p.f_inB[i - 1]) changes.emplace_back(i, first_sample_at(p.t_s[i], dt, c.samples_per_run));
  }
  for (std::size_t j = 0; j < changes.size(); ++j) {
    const auto [i, k] = changes[j];
    const int k_end = j + 1 < changes.size() ? std::min(changes[j + 1].second, c.samples_per_run)
                                             : c.samples_per_run;
    if (k < c.warmup_samples || k >= k_end) continue;
    const Vec3 jump = p.f_inB[i] - p.f_inB[i - 1];
    StepSpec st;
    jump.cwiseAbs().maxCoeff(&st.axis);
    st.t_s = p.t_s[i];
    st.step = jump(st.axis);
    st.first = k - c.warmup_samples;
    st.end = k_end - c.warmup_samples;
    out.push_back(st);
  }
  return out;
}

/// Everything a run of one point needs that does not change from run to run.
struct PointSetup {
  explicit PointSetup(StudyCase c) : study_case(std::move(c)) {}
  StudyCase study_case;
  MatNN R;
  MatNN L_R;               // lower Cholesky factor of R
  Mat3 L_D = Mat3::Zero();  // of D (zero when D is)
  bool has_process_noise{false};
  MatN3 N_true;            // the unit's sensing axes with scale errors (rows)
  VecN b_true;             // the unit's biases (m/s²)
  ChannelMask mask;        // working channels from the start
  std::vector<ShapingFilter> filters;  // one per random input, discretised at dt
  std::optional<FeedForwardNet> net;
  std::vector<StepSpec> steps;         // counted steps of a held piecewise input
  std::uint64_t seed{0};
  int fault_channels[2]{-1, -1};
  double fault_step[2]{0.0, 0.0};
};

/// Accumulated over one run: Welford per estimator and axis, the harmonic fits' normal
/// equations, and the detector's events.
struct RunAccum {
  using Axis = RunningMoments;
  struct Fit {
    Mat3 A = Mat3::Zero();  // Σ φφᵀ, φ = (1, sin ωt, cos ωt)
    Vec3 b = Vec3::Zero();  // Σ φ·z
  };
  struct Estimator {
    std::array<Axis, 3> axis{};
    std::vector<Fit> fits;
    std::int64_t invalid{0};
  };
  std::vector<Estimator> est;  // the bank's six in slot order, then the variants
  std::int64_t fdi_samples_before_onset{0};
  std::int64_t alarms{0};
  std::int64_t false_alarms{0};
  int first_isolated{-1};
  double isolation_time_s{0.0};
  std::string error;  // non-empty: the run failed with this message
};

/// Mean over the three axes of one run's error variance for estimator slot e (NaN if empty).
double run_mean_variance(const RunAccum& acc, std::size_t e) {
  double sum = 0.0;
  for (const RunAccum::Axis& a : acc.est[e].axis) {
    if (a.n < 2) return std::numeric_limits<double>::quiet_NaN();
    sum += a.m2 / static_cast<double>(a.n - 1);
  }
  return sum / 3.0;
}

/// A small rotation tilting `axis` by `angle_a`, `angle_b` about two directions orthogonal to it.
Vec3 tilt(const Vec3& axis, double angle_a, double angle_b) {
  const Vec3 helper = std::abs(axis.x()) < 0.9 ? Vec3::UnitX() : Vec3::UnitY();
  const Vec3 u = axis.cross(helper).normalized();
  const Vec3 v = axis.cross(u);
  return (axis + angle_a * u + angle_b * v).normalized();
}

double standard_draw(SimRng& rng, NoiseDistribution d) {
  if (d == NoiseDistribution::kNormal) return rng.normal();
  return (2.0 * rng.uniform() - 1.0) * std::sqrt(3.0);  // U[−√3, √3]: unit variance
}

Vec3 piecewise_value(const PiecewiseInput& p, double t, std::size_t& cursor) {
  while (cursor + 1 < p.t_s.size() && p.t_s[cursor + 1] <= t) ++cursor;
  if (t <= p.t_s.front()) return p.f_inB.front();
  if (cursor + 1 >= p.t_s.size() || !p.linear) return p.f_inB[cursor];
  const double a = (t - p.t_s[cursor]) / (p.t_s[cursor + 1] - p.t_s[cursor]);
  return (1.0 - a) * p.f_inB[cursor] + a * p.f_inB[cursor + 1];
}

double harmonic_value(const HarmonicInput& h, double t) {
  return h.amplitude_mps2 * std::sin(2.0 * kPi * h.frequency_hz * t + h.phase_rad);
}

PointSetup make_setup(const StudyDefinition& study, int point) {
  PointSetup s(point_case(study, point));
  const StudyCase& c = s.study_case;
  const int n = c.block.channel_count();
  s.seed = derive_seed(study.seed, static_cast<std::uint64_t>(point));
  s.R = channel_covariance(c.noise_spec, n);
  s.L_R = Eigen::LLT<MatNN>(s.R).matrixL();
  if (c.D.norm() > 0.0) {
    const Eigen::LDLT<Mat3> ldlt(c.D);
    // D is positive semidefinite (validated): L·√diag from the pivoted LDLᵀ.
    const Mat3 P = ldlt.transpositionsP() * Mat3::Identity();
    const Mat3 L = ldlt.matrixL();
    const Vec3 sq = ldlt.vectorD().cwiseMax(0.0).cwiseSqrt();
    s.L_D = P.transpose() * L * sq.asDiagonal();
    s.has_process_noise = true;
  }
  s.mask = c.block.without_sensors(c.failed_sensors);

  // The unit: scale factor, misalignment and bias errors, drawn once per point.
  SimRng unit(derive_seed(s.seed, kStreamUnit));
  s.N_true = c.block.N();
  s.b_true = VecN::Zero(n);
  for (int i = 0; i < n; ++i) {
    const double scale = 1.0 + c.sensor_errors.scale_rms * unit.normal();
    const double ta = c.sensor_errors.misalignment_rms_rad * unit.normal();
    const double tb = c.sensor_errors.misalignment_rms_rad * unit.normal();
    s.N_true.row(i) = scale * tilt(c.block.axis_inB(i), ta, tb).transpose();
    s.b_true(i) = c.sensor_errors.bias_rms_mps2 * unit.normal();
  }

  const double dt = 1.0 / c.rate_hz;
  for (const RandomInput& r : c.input.random) s.filters.push_back(ShapingFilter(r.psd, dt));

  if (c.fault) {
    const Sensor& sensor = c.block.sensor(c.fault->sensor);
    for (std::size_t k = 0; k < sensor.channels.size() && k < 2; ++k) {
      const int ch = sensor.channels[k];
      s.fault_channels[k] = ch;
      s.fault_step[k] = c.fault->step_sigma * std::sqrt(s.R(ch, ch));
    }
  }

  // The net learns the unit from its calibration readings at known inputs (the bank's default
  // input distribution: directions uniform on the sphere, |f| from 0.5 g to 1.5 g).
  SimRng cal(derive_seed(s.seed, kStreamTraining));
  TrainingData data;
  const int m = c.net_training.sample_count;
  data.X.resize(3, m);
  data.Y.resize(n, m);
  VecN z(n);
  for (int k = 0; k < m; ++k) {
    Vec3 dir(cal.normal(), cal.normal(), cal.normal());
    while (dir.norm() < 1e-9) dir = Vec3(cal.normal(), cal.normal(), cal.normal());
    const Vec3 f = kGravity * (0.5 + cal.uniform()) * dir.normalized();
    for (int i = 0; i < n; ++i) z(i) = standard_draw(cal, c.noise);
    data.X.col(k) = f;
    data.Y.col(k) = s.N_true * f + s.b_true + s.L_R * z;
  }
  s.net = train_bank_net(data, n, c.net_training).net;
  s.steps = counted_steps(c);
  return s;
}

/// Ensemble accumulators of a block of runs: one Welford per counted time step, estimator and
/// axis, at index (k·E + e)·3 + a, E the point's estimator count (the bank's six and the variants).
using Ensemble = std::vector<RunAccum::Axis>;

std::size_t estimator_count(const StudyCase& c) {
  return kBankEstimatorCount + c.variants.size();
}

std::size_t ensemble_index(int k, std::size_t estimators, std::size_t e, std::size_t a) {
  return (static_cast<std::size_t>(k) * estimators + e) * 3 + a;
}

/// The bank of a point, built once per block of runs (construction factorises and trains
/// nothing, the net comes trained, but it does set up every mask's parity space).
std::unique_ptr<EstimatorBank> make_bank(const PointSetup& s) {
  const StudyCase& c = s.study_case;
  BankOptions options;
  options.fdi = c.fdi;
  options.fdi_excludes = c.fdi_excludes;
  options.net = s.net;
  options.kalman.D_inB = bank_kalman_D(c);
  options.kalman.input_closure = c.kalman_closure;
  return std::make_unique<EstimatorBank>(c.block, ChannelNoise::correlated(s.R), options);
}

/// The point's variants, built once per block of runs like the bank.
using Variants = std::vector<std::unique_ptr<Estimator>>;
Variants make_variants(const PointSetup& s) {
  const StudyCase& c = s.study_case;
  Variants out;
  for (const EstimatorVariant& v : c.variants) {
    switch (v.kind) {
      case VariantKind::kKalman: {
        KalmanOptions options;
        options.D_inB = v.kalman_D;
        options.input_closure = v.kalman_closure;
        out.push_back(std::make_unique<Kalman>(c.block, ChannelNoise::correlated(s.R), options));
        break;
      }
      case VariantKind::kDiagonalMl:
        out.push_back(std::make_unique<MaxLikelihood>(c.block, ChannelNoise::independent(s.R.diagonal())));
        break;
    }
  }
  return out;
}

/// Error of one estimate into the run's and the ensemble's accumulators, and into the fits.
void accumulate(const StudyCase& c, const Estimate& est, Status status, const Vec3& f, double t, int kc,
                std::size_t e, RunAccum& acc, Ensemble& ensemble) {
  RunAccum::Estimator& ae = acc.est[e];
  if (status != Status::kOk || !est.valid) {
    ++ae.invalid;
    return;
  }
  const Vec3& fe = est.f_inB;
  const std::size_t estimators = acc.est.size();
  for (std::size_t a = 0; a < 3; ++a) {
    const double err = fe(static_cast<Eigen::Index>(a)) - f(static_cast<Eigen::Index>(a));
    welford_add(ae.axis[a], err);
    welford_add(ensemble[ensemble_index(kc, estimators, e, a)], err);
  }
  for (std::size_t h = 0; h < c.input.harmonics.size(); ++h) {
    const HarmonicInput& hi = c.input.harmonics[h];
    const double w = 2.0 * kPi * hi.frequency_hz * t;
    const Vec3 phi(1.0, std::sin(w), std::cos(w));
    // The estimate with the rest of the truth taken off: what is left is the estimator's
    // response to this harmonic, plus its error.
    const double z = fe(hi.axis) - (f(hi.axis) - harmonic_value(hi, t));
    ae.fits[h].A.noalias() += phi * phi.transpose();
    ae.fits[h].b += phi * z;
  }
}

void run_one(const PointSetup& s, std::uint64_t run_seed, RunAccum& acc, Ensemble& ensemble,
             EstimatorBank& bank, Variants& variants) {
  const StudyCase& c = s.study_case;
  const int n = c.block.channel_count();
  const double dt = 1.0 / c.rate_hz;

  // Every run starts from the point's mask (an earlier run may have excluded a sensor) with the
  // filters and the detector restarted; the variants likewise.
  if (bank.mask() != s.mask) bank.set_mask(s.mask);
  bank.reset();
  ChannelMask variant_mask = s.mask;
  for (auto& v : variants) {
    v->set_mask(s.mask);
    v->reset();
  }
  acc.est.assign(estimator_count(c), {});

  SimRng truth_rng(derive_seed(run_seed, kStreamTruth));
  SimRng noise_rng(derive_seed(run_seed, kStreamNoise));
  std::vector<ShapingFilter> filters = s.filters;
  for (ShapingFilter& f : filters) {
    std::array<double, kMaxShapingOrder> w{};
    for (int i = 0; i < f.order(); ++i) w[static_cast<std::size_t>(i)] = truth_rng.normal();
    f.reset_stationary(std::span<const double>(w.data(), static_cast<std::size_t>(f.order())));
  }
  for (RunAccum::Estimator& e : acc.est) e.fits.assign(c.input.harmonics.size(), {});

  Vec3 walk = Vec3::Zero();
  std::size_t cursor = 0;
  Measurement m{VecN::Zero(n), s.mask};
  VecN v(n);
  BankResult out;
  Estimate variant_out;
  FdiState previous = FdiState::kMonitoring;
  const double onset = c.fault ? c.fault->onset_s : std::numeric_limits<double>::infinity();
  for (int k = 0; k < c.samples_per_run; ++k) {
    const double t = k * dt;
    Vec3 f = c.input.constant_inB + walk;
    for (const HarmonicInput& h : c.input.harmonics) f(h.axis) += harmonic_value(h, t);
    for (std::size_t r = 0; r < filters.size(); ++r) {
      f(c.input.random[r].axis) += filters[r].step(truth_rng.normal());
    }
    if (c.input.piecewise) f += piecewise_value(*c.input.piecewise, t, cursor);
    if (s.has_process_noise) {
      walk += s.L_D * Vec3(truth_rng.normal(), truth_rng.normal(), truth_rng.normal());
    }

    for (int i = 0; i < n; ++i) v(i) = standard_draw(noise_rng, c.noise);
    m.y.noalias() = s.N_true * f;
    m.y += s.b_true;
    m.y.noalias() += s.L_R * v;
    if (t >= onset) {
      for (int j = 0; j < 2; ++j) {
        if (s.fault_channels[j] >= 0) m.y(s.fault_channels[j]) += s.fault_step[j];
      }
    }
    bank.update(m, dt, out);
    // The variants see the bank's working channels (the detector's exclusions included).
    if (out.mask != variant_mask) {
      variant_mask = out.mask;
      for (auto& vr : variants) vr->set_mask(variant_mask);
    }

    // The detector's events.
    const FdiState state = out.fdi.state;
    const bool raised = previous == FdiState::kMonitoring &&
                        (state == FdiState::kAlarm || state == FdiState::kConfirmed ||
                         state == FdiState::kIsolated);
    if (raised) {
      ++acc.alarms;
      if (t < onset) ++acc.false_alarms;
    }
    if (t < onset) ++acc.fdi_samples_before_onset;
    if (out.fdi.isolated_sensor >= 0 && acc.first_isolated < 0) {
      acc.first_isolated = out.fdi.isolated_sensor;
      acc.isolation_time_s = t;
    }
    previous = state;

    if (k < c.warmup_samples) {
      for (auto& vr : variants) vr->update(m, dt, variant_out);
      continue;
    }
    const int kc = k - c.warmup_samples;
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
      const BankEstimate& be = out.estimators[e];
      accumulate(c, be.estimate, be.status, f, t, kc, e, acc, ensemble);
    }
    for (std::size_t j = 0; j < variants.size(); ++j) {
      const Status st = variants[j]->update(m, dt, variant_out);
      accumulate(c, variant_out, st, f, t, kc, kBankEstimatorCount + j, acc, ensemble);
    }
  }
}

/// Gain and lag (s) of the fit c + p·sin + q·cos of response to `hi` (coef = (c, p, q)).
std::pair<double, double> gain_and_lag(const HarmonicInput& hi, const Vec3& coef) {
  const double amplitude = std::hypot(coef(1), coef(2));
  const double gain = std::abs(hi.amplitude_mps2) > 0.0 ? amplitude / std::abs(hi.amplitude_mps2)
                                                        : std::numeric_limits<double>::quiet_NaN();
  // sin(ωt + θ) = sin ωt·cos θ + cos ωt·sin θ: the fitted phase is atan2(q, p).
  double delay = hi.phase_rad - std::atan2(coef(2), coef(1));
  if (hi.amplitude_mps2 < 0.0) delay += kPi;
  delay = std::remainder(delay, 2.0 * kPi);
  return {gain, delay / (2.0 * kPi * hi.frequency_hz)};
}

}  // namespace

std::string_view to_string(SweepParameter p) {
  for (const auto& [param, name] : kParameterNames) {
    if (param == p) return name;
  }
  return "none";
}

std::optional<SweepParameter> sweep_parameter_from_string(std::string_view name) {
  for (const auto& [param, text] : kParameterNames) {
    if (text == name) return param;
  }
  return std::nullopt;
}

std::string_view axis_label(SweepParameter p) {
  switch (p) {
    case SweepParameter::kNone: return "point";
    case SweepParameter::kRDiagSpread: return "spread of diag R, max/min (1)";
    case SweepParameter::kRNorm: return "norm of R, ‖R‖₂ ((m/s²)²)";
    case SweepParameter::kCorrelation: return "correlation between channels (1)";
    case SweepParameter::kDNorm: return "norm of D ((m/s²)² per step)";
    case SweepParameter::kInputFrequency: return "input frequency (Hz)";
    case SweepParameter::kBlock: return "block";
    case SweepParameter::kFailedSensors: return "failed sensors";
  }
  return "point";
}

std::string default_variant_name(const EstimatorVariant& v) {
  switch (v.kind) {
    case VariantKind::kKalman: {
      const double d = v.kalman_D(0, 0);
      const bool isotropic = v.kalman_D == Mat3(d * Mat3::Identity());
      return "kalman(" + (isotropic ? "d=" + number_text(d) : std::string("D")) +
             (v.kalman_closure ? "+closure" : "") + ")";
    }
    case VariantKind::kDiagonalMl: return "max-likelihood(diagonal)";
  }
  return "variant";
}

Mat3 bank_kalman_D(const StudyCase& c) {
  const double floor = kMinKalmanProcessNoise_m2ps4;
  return c.kalman_D.value_or(c.D.norm() >= floor ? c.D : Mat3(floor * Mat3::Identity()));
}

double step_response_time(std::span<const double> remaining, double dt_s, int* crossing) {
  if (crossing != nullptr) *crossing = -1;
  for (std::size_t j = 0; j < remaining.size(); ++j) {
    if (!(remaining[j] <= kStepSettledFraction)) continue;
    if (crossing != nullptr) *crossing = static_cast<int>(j);
    if (j == 0) return 0.0;
    const double before = remaining[j - 1];
    const double fraction = (before - kStepSettledFraction) / (before - remaining[j]);
    return (static_cast<double>(j) - 1.0 + fraction) * dt_s;
  }
  return std::numeric_limits<double>::quiet_NaN();
}

int Sweep::point_count() const {
  switch (parameter) {
    case SweepParameter::kNone: return 1;
    case SweepParameter::kBlock: return static_cast<int>(blocks.size());
    case SweepParameter::kFailedSensors: return static_cast<int>(failed_sets.size());
    default: return static_cast<int>(values.size());
  }
}

MatNN channel_covariance(const ChannelNoiseSpec& spec, int n) {
  if (spec.R_m2ps4) {
    const MatNN& R = *spec.R_m2ps4;
    if (R.rows() != n || R.cols() != n) {
      throw std::invalid_argument("noise.R is " + std::to_string(R.rows()) + "×" +
                                  std::to_string(R.cols()) + " but the block has " +
                                  std::to_string(n) + " channels");
    }
    ChannelNoise::correlated(R);  // throws naming the entry that breaks symmetry or PD-ness
    return R;
  }
  if (!(std::isfinite(spec.sigma_mps2) && spec.sigma_mps2 > 0.0)) {
    throw std::invalid_argument("noise.sigma = " + number_text(spec.sigma_mps2) +
                                " m/s²; needs a finite value > 0");
  }
  if (!(std::isfinite(spec.diag_spread) && spec.diag_spread >= 1.0)) {
    throw std::invalid_argument("noise.diag_spread = " + number_text(spec.diag_spread) +
                                "; the max/min ratio of R's diagonal is ≥ 1");
  }
  const double rho_min = n > 1 ? -1.0 / (n - 1) : -1.0;
  if (!(std::isfinite(spec.correlation) && spec.correlation > rho_min && spec.correlation < 1.0)) {
    throw std::invalid_argument("noise.correlation = " + number_text(spec.correlation) + "; for " +
                                std::to_string(n) + " channels it must lie in (" + number_text(rho_min) +
                                ", 1) for R to be positive definite");
  }
  VecN sd(n);
  for (int i = 0; i < n; ++i) {
    const double e = n > 1 ? static_cast<double>(i) / (n - 1) - 0.5 : 0.0;
    sd(i) = spec.sigma_mps2 * std::sqrt(std::pow(spec.diag_spread, e));
  }
  MatNN R(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) R(i, j) = (i == j ? 1.0 : spec.correlation) * sd(i) * sd(j);
  }
  if (spec.r_norm_m2ps4) {
    const double target = *spec.r_norm_m2ps4;
    if (!(std::isfinite(target) && target > 0.0)) {
      throw std::invalid_argument("noise.r_norm = " + number_text(target) +
                                  " (m/s²)²; needs a finite value > 0");
    }
    const double norm = Eigen::SelfAdjointEigenSolver<MatNN>(R, Eigen::EigenvaluesOnly)
                            .eigenvalues()
                            .maxCoeff();
    R *= target / norm;
  }
  return R;
}

StudyCase point_case(const StudyDefinition& study, int index) {
  StudyCase c = study.base;
  const Sweep& sw = study.sweep;
  const auto i = static_cast<std::size_t>(index);
  switch (sw.parameter) {
    case SweepParameter::kNone: break;
    case SweepParameter::kRDiagSpread: c.noise_spec.diag_spread = sw.values[i]; break;
    case SweepParameter::kRNorm: c.noise_spec.r_norm_m2ps4 = sw.values[i]; break;
    case SweepParameter::kCorrelation: c.noise_spec.correlation = sw.values[i]; break;
    case SweepParameter::kDNorm: c.D = sw.values[i] * Mat3::Identity(); break;
    case SweepParameter::kInputFrequency:
      for (HarmonicInput& h : c.input.harmonics) h.frequency_hz = sw.values[i];
      break;
    case SweepParameter::kBlock: c.block = sw.blocks[i]; break;
    case SweepParameter::kFailedSensors: c.failed_sensors = sw.failed_sets[i]; break;
  }
  return c;
}

double point_x(const StudyDefinition& study, int index) {
  if (is_list_sweep(study.sweep.parameter) || study.sweep.parameter == SweepParameter::kNone) {
    return index;
  }
  return study.sweep.values[static_cast<std::size_t>(index)];
}

std::string point_label(const StudyDefinition& study, int index) {
  const Sweep& sw = study.sweep;
  const auto i = static_cast<std::size_t>(index);
  switch (sw.parameter) {
    case SweepParameter::kNone: return study.base.block.name();
    case SweepParameter::kBlock: return sw.blocks[i].name();
    case SweepParameter::kFailedSensors: {
      if (sw.failed_sets[i].empty()) return "none";
      std::string text;
      for (const int s : sw.failed_sets[i]) {
        if (!text.empty()) text += "+";
        text += study.base.block.sensor(s).name;
      }
      return text;
    }
    default: return number_text(sw.values[i]);
  }
}

void validate(const StudyDefinition& study) {
  const StudyCase& b = study.base;
  if (study.name.empty()) fail(study, "name is empty");
  if (study.runs < 2) {
    fail(study, "runs = " + std::to_string(study.runs) +
                    "; needs ≥ 2 (the variance is taken across runs)");
  }
  if (!(std::isfinite(b.rate_hz) && b.rate_hz > 0.0)) {
    fail(study, "rate_hz = " + number_text(b.rate_hz) + "; needs a finite rate > 0");
  }
  if (b.samples_per_run < 2) {
    fail(study, "samples_per_run = " + std::to_string(b.samples_per_run) + "; needs ≥ 2");
  }
  if (b.warmup_samples < 0 || b.warmup_samples >= b.samples_per_run) {
    fail(study, "warmup_samples = " + std::to_string(b.warmup_samples) +
                    "; needs 0 ≤ warmup < samples_per_run (" +
                    std::to_string(b.samples_per_run) + ")");
  }
  const Sweep& sw = study.sweep;
  if (sw.point_count() < 1) fail(study, "the sweep over " + std::string(to_string(sw.parameter)) +
                                            " has no values");
  const double nyquist = b.rate_hz / 2.0;
  for (const HarmonicInput& h : b.input.harmonics) {
    if (h.axis < 0 || h.axis > 2) fail(study, "input.harmonic axis = " + std::to_string(h.axis));
    if (!(std::isfinite(h.frequency_hz) && h.frequency_hz > 0.0 && h.frequency_hz < nyquist)) {
      fail(study, "input.harmonic frequency = " + number_text(h.frequency_hz) +
                      " Hz; needs 0 < f < rate/2 = " + number_text(nyquist) + " Hz");
    }
    if (!std::isfinite(h.amplitude_mps2) || !std::isfinite(h.phase_rad)) {
      fail(study, "input.harmonic amplitude and phase must be finite");
    }
  }
  for (const RandomInput& r : b.input.random) {
    if (r.axis < 0 || r.axis > 2) fail(study, "input.random axis = " + std::to_string(r.axis));
  }
  if (const auto& p = b.input.piecewise) {
    if (p->t_s.empty() || p->t_s.size() != p->f_inB.size()) {
      fail(study, "input.piecewise needs as many values as times, and at least one");
    }
    for (std::size_t k = 1; k < p->t_s.size(); ++k) {
      if (!(p->t_s[k] > p->t_s[k - 1])) {
        fail(study, "input.piecewise times must increase: t[" + std::to_string(k) + "] = " +
                        number_text(p->t_s[k]) + " s after " + number_text(p->t_s[k - 1]) + " s");
      }
    }
  }
  const Eigen::SelfAdjointEigenSolver<Mat3> d_eig(b.D, Eigen::EigenvaluesOnly);
  if (!b.D.allFinite() || !b.D.isApprox(b.D.transpose()) ||
      d_eig.eigenvalues().minCoeff() < -1e-12 * std::max(1e-300, b.D.norm())) {
    fail(study, "process_noise D must be finite, symmetric and positive semidefinite");
  }
  const SensorErrors& e = b.sensor_errors;
  for (const double x : {e.scale_rms, e.misalignment_rms_rad, e.bias_rms_mps2}) {
    if (!(std::isfinite(x) && x >= 0.0)) fail(study, "sensor_errors must be finite and ≥ 0");
  }
  if (b.net_training.sample_count < 1) fail(study, "neural_net.samples must be ≥ 1");
  for (std::size_t i = 0; i < b.variants.size(); ++i) {
    const EstimatorVariant& v = b.variants[i];
    const std::string field = "variant[" + std::to_string(i) + "]";
    if (v.name.empty()) fail(study, field + " has no name");
    for (const char* bank_name : kEstimatorNames) {
      if (v.name == bank_name) fail(study, field + " name = " + v.name + " is a bank estimator's; give another");
    }
    for (std::size_t k = 0; k < i; ++k) {
      if (b.variants[k].name == v.name) {
        fail(study, field + " name = " + v.name + " is taken by variant[" + std::to_string(k) + "]");
      }
    }
    if (v.kind == VariantKind::kKalman) {
      const Eigen::SelfAdjointEigenSolver<Mat3> eig(v.kalman_D, Eigen::EigenvaluesOnly);
      if (!v.kalman_D.allFinite() || !v.kalman_D.isApprox(v.kalman_D.transpose()) ||
          eig.eigenvalues().minCoeff() < -1e-12 * std::max(1e-300, v.kalman_D.norm())) {
        fail(study, field + " (" + v.name + "): its D must be finite, symmetric and positive semidefinite");
      }
    }
  }

  if (sw.parameter == SweepParameter::kInputFrequency && b.input.harmonics.empty()) {
    fail(study, "the sweep over input-frequency needs at least one harmonic input");
  }
  if (!is_list_sweep(sw.parameter) && sw.parameter != SweepParameter::kNone) {
    for (const double v : sw.values) {
      if (!std::isfinite(v)) fail(study, "sweep value " + number_text(v) + " is not finite");
      if (sw.parameter == SweepParameter::kDNorm && v < 0.0) {
        fail(study, "sweep d-norm value " + number_text(v) + "; needs ≥ 0");
      }
    }
  }
  // Every point must build: R, the mask and the fault.
  for (int i = 0; i < sw.point_count(); ++i) {
    const StudyCase c = point_case(study, i);
    const std::string where = sw.point_count() > 1 ? " (sweep point " + point_label(study, i) + ")" : "";
    try {
      channel_covariance(c.noise_spec, c.block.channel_count());
    } catch (const std::invalid_argument& err) {
      fail(study, std::string(err.what()) + where);
    }
    for (const int s : c.failed_sensors) {
      if (s < 0 || s >= c.block.sensor_count()) {
        fail(study, "failed sensor " + std::to_string(s + 1) + where + " is not in block " +
                        c.block.name() + " (" + std::to_string(c.block.sensor_count()) +
                        " sensors)");
      }
    }
    const ChannelMask mask = c.block.without_sensors(c.failed_sensors);
    if (!spans_3d(select_rows(c.block.N(), WorkingChannels::of(mask, c.block.channel_count())))) {
      fail(study, "with " + point_label(study, i) + " failed" + where +
                      " the working channels of " + c.block.name() +
                      " do not span 3 axes: nothing is observable");
    }
    if (c.fault) {
      const int s = c.fault->sensor;
      if (s < 0 || s >= c.block.sensor_count()) {
        fail(study, "fault.sensor " + std::to_string(s + 1) + where + " is not in block " +
                        c.block.name());
      }
      if (std::find(c.failed_sensors.begin(), c.failed_sensors.end(), s) !=
          c.failed_sensors.end()) {
        fail(study, "fault.sensor " + c.block.sensor(s).name + where + " is already failed");
      }
    }
  }
}

void serial_for(int count, const std::function<void(int)>& task) {
  for (int i = 0; i < count; ++i) task(i);
}

namespace {

/// The statistics of estimator e (a bank slot, or kBankEstimatorCount + a variant's index) at
/// a point, from its runs (`accums`, in run order) and the combined ensemble. The ratios to LS
/// are filled in afterwards, when LS's statistics exist.
EstimatorStats reduce_estimator(const PointSetup& s, std::span<const RunAccum> accums,
                                const Ensemble& ensemble, std::size_t e, std::string name) {
  const StudyCase& c = s.study_case;
  const std::size_t estimators = estimator_count(c);
  const int counted_steps = c.samples_per_run - c.warmup_samples;
  const double dt = 1.0 / c.rate_hz;
  EstimatorStats st;
  st.name = std::move(name);
  double variance_sum = 0.0;
  double systematic_sq = 0.0;
  double mse_sum = 0.0;
  Vec3 bias = Vec3::Zero();
  for (std::size_t a = 0; a < 3; ++a) {
    RunAccum::Axis total;
    RunAccum::Axis run_means;  // Welford over the runs' means, for the bias's SE
    RunAccum::Axis run_variances;
    for (const RunAccum& acc : accums) {
      const RunAccum::Axis& ra = acc.est[e].axis[a];
      welford_combine(total, ra);
      if (ra.n > 0) welford_add(run_means, ra.mean);
      if (ra.n > 1) welford_add(run_variances, ra.m2 / static_cast<double>(ra.n - 1));
    }
    // Across runs at each time step: the within-step variance pooled over the steps, and
    // the squared ensemble mean with its expected noise part (variance / runs) taken off.
    double m2_within = 0.0;
    std::int64_t dof = 0;
    for (int k = 0; k < counted_steps; ++k) {
      const RunAccum::Axis& ek = ensemble[ensemble_index(k, estimators, e, a)];
      if (ek.n < 2) continue;
      m2_within += ek.m2;
      dof += ek.n - 1;
    }
    const double var_within = dof > 0 ? m2_within / static_cast<double>(dof)
                                       : std::numeric_limits<double>::quiet_NaN();
    double sys_sum = 0.0;
    std::int64_t sys_n = 0;
    for (int k = 0; k < counted_steps; ++k) {
      const RunAccum::Axis& ek = ensemble[ensemble_index(k, estimators, e, a)];
      if (ek.n < 2) continue;
      sys_sum += static_cast<double>(ek.n) * (ek.mean * ek.mean - var_within / static_cast<double>(ek.n));
      sys_n += ek.n;
    }
    AxisStats& as = st.axis[a];
    as.variance_se_m2ps4 = standard_error(run_variances);
    as.bias_mps2 = total.mean;
    as.variance_m2ps4 = var_within;
    as.systematic_rms_mps2 = sys_n > 0 ? std::sqrt(std::max(0.0, sys_sum / static_cast<double>(sys_n)))
                                       : std::numeric_limits<double>::quiet_NaN();
    systematic_sq += as.systematic_rms_mps2 * as.systematic_rms_mps2;
    mse_sum += as.variance_m2ps4 + as.systematic_rms_mps2 * as.systematic_rms_mps2;
    as.bias_se_mps2 = standard_error(run_means);
    const double pooled = total.n > 1 ? total.m2 / static_cast<double>(total.n - 1) : 0.0;
    as.rms_mps2 = std::sqrt(as.bias_mps2 * as.bias_mps2 + pooled);
    variance_sum += as.variance_m2ps4;
    bias(static_cast<Eigen::Index>(a)) = as.bias_mps2;
    st.samples = total.n;
  }
  st.mean_variance_m2ps4 = variance_sum / 3.0;
  st.bias_norm_mps2 = bias.norm();
  st.systematic_rms_mps2 = std::sqrt(systematic_sq);
  st.mse_m2ps4 = mse_sum / 3.0;
  for (const RunAccum& acc : accums) {
    st.invalid_samples += acc.est[e].invalid;
    double run_mse = 0.0;
    for (const RunAccum::Axis& ra : acc.est[e].axis) {
      run_mse += ra.n > 0 ? ra.m2 / static_cast<double>(ra.n) + ra.mean * ra.mean
                          : std::numeric_limits<double>::quiet_NaN();
    }
    st.run_mse_m2ps4.push_back(run_mse / 3.0);
  }

  for (std::size_t h = 0; h < c.input.harmonics.size(); ++h) {
    const HarmonicInput& hi = c.input.harmonics[h];
    Mat3 A = Mat3::Zero();
    Vec3 b = Vec3::Zero();
    RunAccum::Axis run_gains;
    RunAccum::Axis run_lags;
    for (const RunAccum& acc : accums) {
      const RunAccum::Fit& f = acc.est[e].fits[h];
      A += f.A;
      b += f.b;
      if (f.A(0, 0) < 3.0) continue;  // fewer than three samples: no fit of three coefficients
      const auto [gain, lag] = gain_and_lag(hi, f.A.ldlt().solve(f.b));
      welford_add(run_gains, gain);
      welford_add(run_lags, lag);
    }
    HarmonicResponse resp;
    resp.axis = hi.axis;
    resp.frequency_hz = hi.frequency_hz;
    std::tie(resp.gain, resp.lag_s) = gain_and_lag(hi, A.ldlt().solve(b));
    resp.gain_se = standard_error(run_gains);
    resp.lag_se_s = standard_error(run_lags);
    st.harmonics.push_back(resp);
  }

  for (const StepSpec& sp : s.steps) {
    StepResponse sr;
    sr.axis = sp.axis;
    sr.t_step_s = sp.t_s;
    sr.step_mps2 = sp.step;
    // The estimate's error is estimate − new value; before the step it was the old − new value,
    // −step: the remaining fraction is the ensemble-mean error over −step.
    std::vector<double> remaining;
    for (int k = sp.first; k < sp.end; ++k) {
      remaining.push_back(ensemble[ensemble_index(k, estimators, e, static_cast<std::size_t>(sp.axis))].mean /
                          -sp.step);
    }
    int j = -1;
    sr.response_time_s = step_response_time(remaining, dt, &j);
    if (j == 0) {
      sr.response_time_se_s = 0.0;  // settled at the first sample: 0 by the rule
    } else if (j > 0) {
      const RunAccum::Axis& ek =
          ensemble[ensemble_index(sp.first + j, estimators, e, static_cast<std::size_t>(sp.axis))];
      const double slope = remaining[static_cast<std::size_t>(j) - 1] - remaining[static_cast<std::size_t>(j)];
      sr.response_time_se_s = standard_error(ek) / std::abs(sp.step) / slope * dt;
    }
    st.steps.push_back(sr);
  }
  return st;
}

/// The closed-form steady state of the bank's Kalman filter at the point (study_theory.hpp), or
/// nullopt when there is none to compare with (input closure on, or a D that is not positive
/// definite).
std::optional<KalmanPrediction> predict_kalman(const PointSetup& s) {
  const StudyCase& c = s.study_case;
  if (c.kalman_closure) return std::nullopt;
  const Mat3 D = bank_kalman_D(c);
  if (Eigen::SelfAdjointEigenSolver<Mat3>(D, Eigen::EigenvaluesOnly).eigenvalues().minCoeff() <= 0.0) {
    return std::nullopt;
  }
  const WorkingChannels w = WorkingChannels::of(s.mask, c.block.channel_count());
  const KalmanSteadyState ss = kalman_steady_state(select_rows(c.block.N(), w), select_block(s.R, w), D);
  const double dt = 1.0 / c.rate_hz;
  KalmanPrediction kp;
  kp.steady_gain = ss.KM.diagonal();
  kp.low_frequency_lag_s = steady_state_low_frequency_lag(ss, dt);
  for (const HarmonicInput& h : c.input.harmonics) {
    kp.harmonics.push_back(steady_state_harmonic(ss, h.axis, h.frequency_hz, dt));
  }
  for (const StepSpec& sp : s.steps) {
    StepResponse sr;
    sr.axis = sp.axis;
    sr.t_step_s = sp.t_s;
    sr.step_mps2 = sp.step;
    sr.response_time_s = steady_state_step_response_time(ss, sp.axis, dt, sp.end - sp.first);
    kp.steps.push_back(sr);
  }
  return kp;
}

double largest_eigenvalue(const MatNN& m) {
  return Eigen::SelfAdjointEigenSolver<MatNN>(m, Eigen::EigenvaluesOnly).eigenvalues().maxCoeff();
}

}  // namespace

StudyResult run_study(const StudyDefinition& study, const ParallelFor& parallel_for) {
  validate(study);
  const int points = study.sweep.point_count();
  const int runs = study.runs;

  // Phase 1, per point: the case, the unit, the filters and the trained net.
  std::vector<std::optional<PointSetup>> setups(static_cast<std::size_t>(points));
  std::vector<std::string> setup_errors(static_cast<std::size_t>(points));
  parallel_for(points, [&](int j) {
    try {
      setups[static_cast<std::size_t>(j)].emplace(make_setup(study, j));
    } catch (const std::exception& e) {
      setup_errors[static_cast<std::size_t>(j)] = e.what();
    }
  });
  for (int j = 0; j < points; ++j) {
    if (!setup_errors[static_cast<std::size_t>(j)].empty()) {
      throw std::runtime_error("study \"" + study.name + "\", point " + point_label(study, j) +
                               ": " + setup_errors[static_cast<std::size_t>(j)]);
    }
  }

  // Phase 2: the runs, in blocks of consecutive runs of one point, one task a block. The block
  // size depends on the run count only (never on the threads), so the reduction below sees the
  // same partial sums whatever ran where.
  const int block_runs = std::max(1, (runs + kMaxBlocksPerPoint - 1) / kMaxBlocksPerPoint);
  const int blocks = (runs + block_runs - 1) / block_runs;
  std::vector<RunAccum> accums(static_cast<std::size_t>(points) * static_cast<std::size_t>(runs));
  std::vector<Ensemble> ensembles(static_cast<std::size_t>(points) * static_cast<std::size_t>(blocks));
  parallel_for(points * blocks, [&](int task) {
    const int j = task / blocks;
    const int b = task % blocks;
    const PointSetup& s = *setups[static_cast<std::size_t>(j)];
    const int counted_steps = s.study_case.samples_per_run - s.study_case.warmup_samples;
    Ensemble& ensemble = ensembles[static_cast<std::size_t>(task)];
    ensemble.assign(static_cast<std::size_t>(counted_steps) * estimator_count(s.study_case) * 3, {});
    std::unique_ptr<EstimatorBank> bank;
    Variants variants;
    for (int r = b * block_runs; r < std::min(runs, (b + 1) * block_runs); ++r) {
      RunAccum& acc = accums[static_cast<std::size_t>(j) * static_cast<std::size_t>(runs) +
                             static_cast<std::size_t>(r)];
      try {
        if (!bank) {
          bank = make_bank(s);
          variants = make_variants(s);
        }
        run_one(s, derive_seed(s.seed, kStreamRun, static_cast<std::uint64_t>(r)), acc, ensemble, *bank,
                variants);
      } catch (const std::exception& e) {
        acc.error = e.what();
      }
    }
  });

  // Phase 3: reduce in run order.
  StudyResult result;
  result.name = study.name;
  result.parameter = study.sweep.parameter;
  result.runs = runs;
  result.seed = study.seed;
  result.variants = study.base.variants;
  for (int j = 0; j < points; ++j) {
    const PointSetup& s = *setups[static_cast<std::size_t>(j)];
    const StudyCase& c = s.study_case;
    StudyPoint pt;
    pt.x = point_x(study, j);
    pt.label = point_label(study, j);
    pt.diag_spread = c.noise_spec.R_m2ps4 ? std::numeric_limits<double>::quiet_NaN()
                                          : c.noise_spec.diag_spread;
    pt.correlation = c.noise_spec.R_m2ps4 ? std::numeric_limits<double>::quiet_NaN()
                                          : c.noise_spec.correlation;
    pt.r_norm_m2ps4 = largest_eigenvalue(s.R);
    pt.d_norm_m2ps4 = largest_eigenvalue(c.D);
    pt.kalman_d_norm_m2ps4 = largest_eigenvalue(bank_kalman_D(c));
    const auto first = static_cast<std::size_t>(j) * static_cast<std::size_t>(runs);
    const std::span<const RunAccum> point_accums(accums.data() + first, static_cast<std::size_t>(runs));
    for (int r = 0; r < runs; ++r) {
      const RunAccum& a = point_accums[static_cast<std::size_t>(r)];
      if (!a.error.empty()) {
        throw std::runtime_error("study \"" + study.name + "\", point " + pt.label + ", run " +
                                 std::to_string(r) + ": " + a.error);
      }
    }
    // The ensemble at every counted time step: the blocks' accumulators combined in order.
    Ensemble ensemble = std::move(ensembles[static_cast<std::size_t>(j) * static_cast<std::size_t>(blocks)]);
    for (int b = 1; b < blocks; ++b) {
      const Ensemble& other = ensembles[static_cast<std::size_t>(j) * static_cast<std::size_t>(blocks) +
                                        static_cast<std::size_t>(b)];
      for (std::size_t i = 0; i < ensemble.size(); ++i) welford_combine(ensemble[i], other[i]);
    }
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
      pt.estimators[e] = reduce_estimator(s, point_accums, ensemble, e, kEstimatorNames[e]);
    }
    for (std::size_t v = 0; v < c.variants.size(); ++v) {
      pt.variants.push_back(reduce_estimator(s, point_accums, ensemble, kBankEstimatorCount + v,
                                             c.variants[v].name));
    }
    // Ratios to least squares at the same point, the ratio's SE from the per-run ratios.
    const EstimatorStats& ls = pt.estimators[slot(BankEstimator::kLeastSquares)];
    const auto ratios_to_ls = [&](EstimatorStats& st, std::size_t e) {
      RunAccum::Axis ratios;
      for (const RunAccum& a : point_accums) {
        const double ratio = run_mean_variance(a, e) /
                             run_mean_variance(a, slot(BankEstimator::kLeastSquares));
        if (std::isfinite(ratio)) welford_add(ratios, ratio);
      }
      st.variance_ratio_se = standard_error(ratios);
      st.variance_ratio_to_ls = st.mean_variance_m2ps4 / ls.mean_variance_m2ps4;
      st.bias_ratio_to_ls = ls.bias_norm_mps2 > 0.0 ? st.bias_norm_mps2 / ls.bias_norm_mps2
                                                     : std::numeric_limits<double>::infinity();
    };
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) ratios_to_ls(pt.estimators[e], e);
    for (std::size_t v = 0; v < pt.variants.size(); ++v) ratios_to_ls(pt.variants[v], kBankEstimatorCount + v);
    pt.kalman_prediction = predict_kalman(s);

    FdiStats& fd = pt.fdi;
    double delay_sum = 0.0;
    for (const RunAccum& a : point_accums) {
      fd.samples += c.samples_per_run;
      fd.alarms += a.alarms;
      fd.false_alarms += a.false_alarms;
      if (a.first_isolated >= 0) {
        ++fd.runs_with_isolation;
        const bool correct = c.fault && a.first_isolated == c.fault->sensor &&
                             a.isolation_time_s >= c.fault->onset_s;
        if (correct) {
          ++fd.correct_isolations;
          delay_sum += a.isolation_time_s - c.fault->onset_s;
        } else {
          ++fd.false_isolations;
        }
      }
      fd.false_alarm_rate += static_cast<double>(a.fdi_samples_before_onset);
    }
    fd.false_alarm_rate = fd.false_alarm_rate > 0.0
                              ? static_cast<double>(fd.false_alarms) / fd.false_alarm_rate
                              : 0.0;
    fd.mean_isolation_delay_s = fd.correct_isolations > 0
                                    ? delay_sum / static_cast<double>(fd.correct_isolations)
                                    : std::numeric_limits<double>::quiet_NaN();
    result.sample_updates += static_cast<std::int64_t>(runs) * c.samples_per_run;
    result.points.push_back(std::move(pt));
  }
  return result;
}

}  // namespace redlab::estimators
