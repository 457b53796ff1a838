#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "redlab/estimators/levenberg_marquardt.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
namespace {

/// Relative change of the mean squared error below which a step counts as no improvement.
constexpr double kRoundingRel = 1e-12;


/// Samples whose Jacobian rows are stacked before each rank update of JᵀJ: large enough for an
/// efficient matrix product, small enough that the block stays in cache.
constexpr Eigen::Index kSamplesPerBlock = 64;

void check_options(const LmOptions& o) {
  const bool ok = o.max_epochs >= 0 && o.goal_mse >= 0.0 && o.min_gradient >= 0.0 &&
                  o.mu_initial > 0.0 && o.mu_decrease > 0.0 && o.mu_decrease < 1.0 &&
                  o.mu_increase > 1.0 && o.mu_min >= 0.0 && o.mu_max >= o.mu_initial;
  if (!ok) {
    throw std::invalid_argument(
        "Levenberg–Marquardt options out of range: need max_epochs ≥ 0, goal_mse ≥ 0, "
        "min_gradient ≥ 0, mu_initial > 0, 0 < mu_decrease < 1, mu_increase > 1, mu_min ≥ 0, "
        "mu_max ≥ mu_initial; got mu_initial " + number_text(o.mu_initial) +
        ", mu_decrease " + number_text(o.mu_decrease) + ", mu_increase " +
        number_text(o.mu_increase) + ", mu_max " + number_text(o.mu_max));
  }
}

/// Buffers reused by every pass over the data.
class Passes {
 public:
  Passes(const FeedForwardNet& net, const TrainingData& data)
      : data_(data),
        ws_(net),
        y_(net.output_count()),
        m_(net.output_count()),
        J_block_(kSamplesPerBlock * m_, net.parameter_count()),
        e_block_(kSamplesPerBlock * m_) {}

  /// Sum of squared output errors over all samples ((m/s²)²).
  double sse(const FeedForwardNet& net) {
    double sum = 0.0;
    for (Eigen::Index k = 0; k < data_.sample_count(); ++k) {
      net.forward(data_.Y.col(k), ws_, y_);
      sum += (data_.X.col(k) - y_).squaredNorm();
    }
    return sum;
  }

  /// Accumulates the lower triangle of JᵀJ and Jᵀe at the net's weights; returns the SSE.
  double normal_equations(const FeedForwardNet& net, Eigen::MatrixXd& JtJ, Eigen::VectorXd& Jte) {
    JtJ.setZero();
    Jte.setZero();
    double sum = 0.0;
    const Eigen::Index count = data_.sample_count();
    for (Eigen::Index first = 0; first < count; first += kSamplesPerBlock) {
      const Eigen::Index samples = std::min(kSamplesPerBlock, count - first);
      for (Eigen::Index j = 0; j < samples; ++j) {
        const Eigen::Index k = first + j;
        net.jacobian(data_.Y.col(k), ws_, y_, J_block_.middleRows(j * m_, m_));
        e_block_.segment(j * m_, m_) = data_.X.col(k) - y_;
      }
      const Eigen::Index rows = samples * m_;
      const auto J = J_block_.topRows(rows);
      JtJ.selfadjointView<Eigen::Lower>().rankUpdate(J.transpose());
      Jte.noalias() += J.transpose() * e_block_.head(rows);
      sum += e_block_.head(rows).squaredNorm();
    }
    return sum;
  }

 private:
  const TrainingData& data_;
  NetWorkspace ws_;
  Eigen::VectorXd y_;
  Eigen::Index m_;
  Eigen::MatrixXd J_block_;
  Eigen::VectorXd e_block_;
};

}  // namespace

std::string_view to_string(StopReason r) {
  switch (r) {
    case StopReason::kGoalReached:
      return "goal reached";
    case StopReason::kMaxEpochs:
      return "max epochs";
    case StopReason::kMinGradient:
      return "min gradient";
    case StopReason::kMuMax:
      return "mu max";
  }
  return "unknown";
}

TrainingReport train_levenberg_marquardt(FeedForwardNet& net, const TrainingData& data,
                                         const LmOptions& options) {
  if (net.empty()) {
    throw std::invalid_argument("cannot train an empty net");
  }
  data.validate(net.input_count(), net.output_count());
  check_options(options);

  const auto P = static_cast<Eigen::Index>(net.parameter_count());
  const double element_count =
      static_cast<double>(data.sample_count()) * static_cast<double>(net.output_count());
  Passes passes(net, data);
  Eigen::MatrixXd JtJ(P, P);
  Eigen::VectorXd Jte(P);
  Eigen::MatrixXd A(P, P);
  Eigen::VectorXd delta(P);
  Eigen::LDLT<Eigen::MatrixXd> ldlt(P);
  Eigen::VectorXd p = net.parameters();
  Eigen::VectorXd trial(P);

  TrainingReport report;
  double mu = options.mu_initial;
  double mse = passes.normal_equations(net, JtJ, Jte) / element_count;
  report.initial_mse = mse;
  for (;;) {
    const double gradient = 2.0 * Jte.norm() / element_count;
    report.final_gradient = gradient;
    if (mse <= options.goal_mse) {
      report.stop_reason = StopReason::kGoalReached;
      break;
    }
    if (gradient < options.min_gradient) {
      report.stop_reason = StopReason::kMinGradient;
      break;
    }
    if (report.epochs >= options.max_epochs) {
      report.stop_reason = StopReason::kMaxEpochs;
      break;
    }
    bool accepted = false;
    while (mu <= options.mu_max) {
      A = JtJ;
      A.diagonal().array() += mu;
      ldlt.compute(A);  // reads the lower triangle, the one accumulated
      delta = ldlt.solve(Jte);
      if (ldlt.info() == Eigen::Success && delta.allFinite()) {
        trial = p + delta;
        net.set_parameters(trial);
        const double trial_mse = passes.sse(net) / element_count;
        // A step must lower the error by more than the rounding of the sum of squares; else
        // a solved problem would go on "improving" in the last bits, as long as the
        // compiler's rounding allows, before μ grows past its maximum.
        if (trial_mse < mse * (1.0 - kRoundingRel)) {
          p.swap(trial);
          mse = trial_mse;
          report.mse_history.push_back(mse);
          report.mu_history.push_back(mu);
          mu = std::max(mu * options.mu_decrease, options.mu_min);
          accepted = true;
          break;
        }
      }
      mu *= options.mu_increase;
    }
    if (!accepted) {
      net.set_parameters(p);
      report.stop_reason = StopReason::kMuMax;
      break;
    }
    ++report.epochs;
    passes.normal_equations(net, JtJ, Jte);
  }
  report.final_mse = mse;
  report.final_mu = mu;
  return report;
}

TrainedNet train_neural_net(const NetTopology& topology, const TrainingData& data,
                            const LmOptions& options, std::uint64_t init_seed) {
  TrainedNet result{FeedForwardNet(topology), {}};
  data.validate(result.net.input_count(), result.net.output_count());
  result.net.fit_scaling(data.Y, data.X);
  result.net.initialize_weights(init_seed);
  result.report = train_levenberg_marquardt(result.net, data, options);
  return result;
}

}  // namespace redlab::estimators
