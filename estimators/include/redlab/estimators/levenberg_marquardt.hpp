#pragma once
/// Levenberg–Marquardt training of a FeedForwardNet, as MATLAB's trainlm.
///
/// Each epoch: the per-sample output errors e = x − net(y) (m/s²) and their Jacobian J with
/// respect to all weights and biases (by backpropagation, through the output scaling, so the
/// error is in physical units) give the step δ solving (JᵀJ + μI)δ = Jᵀe by LDLT. A step that
/// lowers the mean squared error is taken and μ shrinks by mu_decrease; otherwise μ grows by
/// mu_increase and the step is retried, until μ exceeds mu_max.
/// JᵀJ is accumulated sample block by sample block, so memory is O(parameters²), not O(samples).

#include <cstdint>
#include <string_view>
#include <vector>

#include "redlab/estimators/neural_net.hpp"
#include "redlab/estimators/nn_training_data.hpp"

namespace redlab::estimators {

struct LmOptions {
  int max_epochs{1000};
  /// Stop when the mean squared error (over samples and outputs) is at or below this ((m/s²)²).
  double goal_mse{0.0};
  /// Stop when ‖∇MSE‖ = ‖2Jᵀe‖/(samples·outputs) is below this ((m/s²)² per unit parameter).
  double min_gradient{1e-10};
  double mu_initial{1e-3};   ///< damping μ, in the units of JᵀJ ((m/s²)² per unit parameter²)
  double mu_decrease{0.1};   ///< factor on μ after a successful step (< 1)
  double mu_increase{10.0};  ///< factor on μ after a rejected step (> 1)
  double mu_min{1e-20};      ///< μ never goes below this
  double mu_max{1e10};       ///< training stops once μ would exceed this
};

enum class StopReason {
  kGoalReached,  ///< MSE ≤ goal_mse
  kMaxEpochs,    ///< max_epochs steps taken
  kMinGradient,  ///< gradient norm < min_gradient
  kMuMax,        ///< no improving step found with μ ≤ mu_max
};

/// "goal reached", "max epochs", "min gradient", "mu max".
std::string_view to_string(StopReason r);

struct TrainingReport {
  int epochs{0};             ///< accepted steps taken
  double initial_mse{0.0};   ///< MSE of the initial weights ((m/s²)²)
  double final_mse{0.0};     ///< MSE of the returned weights ((m/s²)²)
  double final_gradient{0.0};  ///< ‖∇MSE‖ at the returned weights
  double final_mu{0.0};
  StopReason stop_reason{StopReason::kMaxEpochs};
  /// MSE after each accepted step: mse_history[k] is after epoch k+1 ((m/s²)²).
  std::vector<double> mse_history;
  /// μ used by each accepted step.
  std::vector<double> mu_history;
};

/// Trains `net` in place on `data` (samples as columns; data.Y rows = net inputs, data.X rows =
/// net outputs), from the net's current weights and scaling. Throws std::invalid_argument on
/// mismatched data or options.
TrainingReport train_levenberg_marquardt(FeedForwardNet& net, const TrainingData& data,
                                         const LmOptions& options = {});

/// A trained net and how training went.
struct TrainedNet {
  FeedForwardNet net;
  TrainingReport report;
};

/// The whole recipe: builds a net of `topology`, fits its scaling to `data`, draws initial
/// weights from `init_seed` (FeedForwardNet::initialize_weights) and trains it.
TrainedNet train_neural_net(const NetTopology& topology, const TrainingData& data,
                            const LmOptions& options, std::uint64_t init_seed);

}  // namespace redlab::estimators
