// Neural-net estimator: backpropagation Jacobian, Levenberg–Marquardt training, text form,
// failed-channel substitution. Training sets come from make_training_data; test sets come from
// the independent ChannelSimulator of sim_support.hpp with their own seeds.
#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/levenberg_marquardt.hpp"
#include "redlab/estimators/neural_net.hpp"
#include "redlab/estimators/nn_training_data.hpp"
#include "sim_support.hpp"

namespace redlab::estimators {
namespace {

using test::ChannelSimulator;
using test::ErrorStats;

/// Per-channel noise of the noisy-data tests (m/s²): about 5 mg, an ADXL-203 at a few hundred Hz.
constexpr double kChannelSd_mps2 = 0.05;

MatNN isotropic_covariance(int n, double sd_mps2) {
  return MatNN::Identity(n, n) * (sd_mps2 * sd_mps2);
}

/// The least-squares gain (N_wᵀN_w)⁻¹N_wᵀ over the working channels, zero columns elsewhere.
Mat3N least_squares_gain(const Block& block, ChannelMask mask) {
  const MatN3 N = block.N();
  MatN3 N_w = N;
  for (int i = 0; i < block.channel_count(); ++i) {
    if (!mask.test(i)) {
      N_w.row(i).setZero();
    }
  }
  const Mat3 normal = N_w.transpose() * N_w;
  return normal.ldlt().solve(N_w.transpose());
}

/// A true specific force drawn like make_training_data's default sphere: uniform direction,
/// magnitude g·U[0.5, 1.5] (m/s²).
Vec3 draw_force(ChannelSimulator& sim) {
  std::uniform_real_distribution<double> scale(0.5, 1.5);
  Vec3 d;
  do {
    d = sim.standard_normal3();
  } while (d.norm() == 0.0);
  return kGravity * scale(sim.rng()) * d.normalized();
}

TrainingData noisy_training_data(const Block& block, int samples, std::uint64_t seed) {
  TrainingDataSpec spec;
  spec.sample_count = samples;
  spec.seed = seed;
  return make_training_data(block, isotropic_covariance(block.channel_count(), kChannelSd_mps2),
                            spec);
}

std::vector<LayerSpec> layers_of(std::vector<int> sizes, Activation hidden, Activation last) {
  std::vector<LayerSpec> layers;
  for (std::size_t l = 0; l < sizes.size(); ++l) {
    layers.push_back(LayerSpec{sizes[l], l + 1 == sizes.size() ? last : hidden});
  }
  return layers;
}

/// Mean squared error per output element of the LS estimate on a data set ((m/s²)²).
double least_squares_mse(const Block& block, const TrainingData& data) {
  const Mat3N G = least_squares_gain(block, block.all_channels());
  return (G * data.Y - data.X).squaredNorm() / static_cast<double>(data.X.size());
}

void report(const std::string& what, const TrainingReport& r) {
  std::cout << "[ report   ] " << what << ": " << r.epochs << " epochs, MSE " << r.initial_mse
            << " -> " << r.final_mse << " (m/s^2)^2, stop: " << to_string(r.stop_reason)
            << ", mu " << r.final_mu << '\n';
}

// ---------------------------------------------------------------------------------------------
// Backpropagation Jacobian

/// Central differences of the physical outputs with respect to the parameters.
Eigen::MatrixXd numerical_jacobian(FeedForwardNet net, const Eigen::VectorXd& x) {
  const Eigen::VectorXd p0 = net.parameters();
  Eigen::MatrixXd J(net.output_count(), p0.size());
  for (Eigen::Index k = 0; k < p0.size(); ++k) {
    // Step 1e-5 relative: truncation ~h²·|y'''| ≈ 1e-10 and rounding ~ε|y|/h ≈ 1e-10 relative,
    // both far below the 1e-6 asserted.
    const double h = 1e-5 * std::max(1.0, std::abs(p0(k)));
    Eigen::VectorXd p = p0;
    p(k) = p0(k) + h;
    net.set_parameters(p);
    const Eigen::VectorXd plus = net.evaluate(x);
    p(k) = p0(k) - h;
    net.set_parameters(p);
    const Eigen::VectorXd minus = net.evaluate(x);
    J.col(k) = (plus - minus) / (2.0 * h);
  }
  return J;
}

struct JacobianCase {
  std::string name;
  std::vector<LayerSpec> layers;
  friend void PrintTo(const JacobianCase& c, std::ostream* os) { *os << c.name; }
};

class NeuralNetJacobian : public ::testing::TestWithParam<JacobianCase> {};

TEST_P(NeuralNetJacobian, BackpropagationMatchesCentralDifferences) {
  const Block block = make_preset("n6-cone");
  const TrainingData data = noisy_training_data(block, 200, 11);
  FeedForwardNet net(NetTopology{block.channel_count(), GetParam().layers});
  net.fit_scaling(data.Y, data.X);  // non-trivial scaling, so the chain through it is checked
  net.initialize_weights(12);
  for (Eigen::Index k = 0; k < 5; ++k) {
    const Eigen::VectorXd x = data.Y.col(k);
    const Eigen::MatrixXd J = net.jacobian(x);
    const Eigen::MatrixXd J_num = numerical_jacobian(net, x);
    ASSERT_EQ(J.rows(), 3);
    ASSERT_EQ(J.cols(), net.parameter_count());
    EXPECT_LE((J - J_num).norm(), 1e-6 * J_num.norm()) << "sample " << k;
    // Every parameter must reach the output for these nets; a column of zeros would be a
    // missed term that the norm above could hide.
    for (Eigen::Index c = 0; c < J.cols(); ++c) {
      EXPECT_GT(J.col(c).norm(), 0.0) << "parameter " << c << " has no effect";
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    ActivationsAndDepths, NeuralNetJacobian,
    ::testing::Values(
        JacobianCase{"purelin2", layers_of({5, 3}, Activation::kPurelin, Activation::kPurelin)},
        JacobianCase{"tansig2", layers_of({5, 3}, Activation::kTansig, Activation::kTansig)},
        JacobianCase{"logsig2", layers_of({5, 3}, Activation::kLogsig, Activation::kLogsig)},
        JacobianCase{"purelin3", layers_of({5, 4, 3}, Activation::kPurelin, Activation::kPurelin)},
        JacobianCase{"tansig3", layers_of({5, 4, 3}, Activation::kTansig, Activation::kTansig)},
        JacobianCase{"logsig3", layers_of({5, 4, 3}, Activation::kLogsig, Activation::kLogsig)},
        JacobianCase{"mixed3", {{5, Activation::kTansig}, {4, Activation::kLogsig},
                                {3, Activation::kPurelin}}}),
    [](const auto& case_info) { return case_info.param.name; });

// ---------------------------------------------------------------------------------------------
// Levenberg–Marquardt training

TEST(NeuralNetTraining, LinearNetFitsNoiseFreeDataToATenthOfAPercentInAFewEpochs) {
  const Block block = make_preset("n6-cone");
  TrainingDataSpec spec;
  spec.sample_count = 500;
  spec.seed = 21;
  const TrainingData data = make_training_data(block, MatNN::Zero(6, 6), spec);
  const double mean_square_force = data.X.squaredNorm() / static_cast<double>(data.X.size());
  // 0.1% relative RMS error is MSE = 1e-6·mean(f_k²); aim a factor 4 below so the independent
  // test set below passes with margin.
  constexpr double kRelativeError = 1e-3;
  LmOptions options;
  options.goal_mse = 0.25 * kRelativeError * kRelativeError * mean_square_force;
  options.max_epochs = 100;
  const TrainedNet trained = train_neural_net(
      NetTopology{6, layers_of({6, 6, 3}, Activation::kPurelin, Activation::kPurelin)}, data,
      options, 22);
  report("6-6-6-3 purelin, noise-free n6-cone", trained.report);
  EXPECT_EQ(trained.report.stop_reason, StopReason::kGoalReached);
  // The thesis reports about 3 steps; a generous bound still shows quadratic-like convergence.
  EXPECT_LE(trained.report.epochs, 20);
  ASSERT_EQ(trained.report.mse_history.size(), static_cast<std::size_t>(trained.report.epochs));
  for (std::size_t k = 1; k < trained.report.mse_history.size(); ++k) {
    EXPECT_LT(trained.report.mse_history[k], trained.report.mse_history[k - 1]);
  }

  ChannelSimulator sim(block, isotropic_covariance(6, 1e-9), 23);  // noise 1e-9 m/s², negligible
  double error_sq = 0.0;
  double force_sq = 0.0;
  for (int k = 0; k < 2000; ++k) {
    const Vec3 f = draw_force(sim);
    const Eigen::VectorXd y = sim.readings(f);
    error_sq += (trained.net.evaluate(y) - f).squaredNorm();
    force_sq += f.squaredNorm();
  }
  EXPECT_LE(std::sqrt(error_sq / force_sq), kRelativeError);
}

struct BlockCase {
  std::string spec;
  std::string name;
  friend void PrintTo(const BlockCase& c, std::ostream* os) { *os << c.spec; }
};

class NeuralNetVersusLeastSquares : public ::testing::TestWithParam<BlockCase> {};

TEST_P(NeuralNetVersusLeastSquares, LinearNetOnNoisyDataMatchesLeastSquaresVarianceAndBias) {
  const Block block = make_preset(GetParam().spec);
  const int n = block.channel_count();
  constexpr int kTrainSamples = 5000;
  constexpr int kTestSamples = 20000;
  const TrainingData data = noisy_training_data(block, kTrainSamples, 31);
  LmOptions options;
  options.max_epochs = 30;
  const TrainedNet trained = train_neural_net(
      NetTopology{n, layers_of({4, 4, 3}, Activation::kPurelin, Activation::kPurelin)}, data,
      options, 32);
  report("4-4-3 purelin on noisy " + GetParam().spec, trained.report);
  // On its own training set the net is a linear regression, which no fixed linear map beats.
  EXPECT_LE(trained.report.final_mse, least_squares_mse(block, data) * (1.0 + 1e-9));

  const Mat3N G = least_squares_gain(block, block.all_channels());
  ChannelSimulator sim(block, isotropic_covariance(n, kChannelSd_mps2), 33);
  ErrorStats net_stats;
  ErrorStats ls_stats;
  for (int k = 0; k < kTestSamples; ++k) {
    const Vec3 f = draw_force(sim);
    const VecN y = sim.readings(f);
    const Eigen::VectorXd yd = y;
    net_stats.add(Vec3(trained.net.evaluate(yd)) - f);
    ls_stats.add(Vec3(G * y) - f);
  }
  const Mat3 C_net = net_stats.covariance();
  const Mat3 C_ls = ls_stats.covariance();
  for (int c = 0; c < 3; ++c) {
    // Each variance from 20000 samples has relative sd sqrt(2/20000) = 1%, so even for
    // independent errors the ratio's sd is 1.4%; the net's extra variance from learning ~3(n+1)
    // effective coefficients from 5000 samples is ~0.2%. [0.95, 1.08] is > 3.5 sd either way.
    const double ratio = C_net(c, c) / C_ls(c, c);
    std::cout << "[ report   ] " << GetParam().spec << " component " << c
              << ": variance net/LS = " << ratio << ", bias net " << net_stats.mean()(c)
              << " LS " << ls_stats.mean()(c) << " m/s^2\n";
    EXPECT_GE(ratio, 0.95) << "component " << c;
    EXPECT_LE(ratio, 1.08) << "component " << c;
    // The net's bias carries the test set's sampling error (sd σ/√N_test) and the error of
    // its learnt offset (sd σ/√N_train); 4 combined standard errors bound the excess.
    const double sd = std::sqrt(C_net(c, c));
    const double standard_error = sd * std::sqrt(1.0 / kTestSamples + 1.0 / kTrainSamples);
    EXPECT_LE(std::abs(net_stats.mean()(c)), std::abs(ls_stats.mean()(c)) + 4.0 * standard_error)
        << "component " << c;
  }
}

INSTANTIATE_TEST_SUITE_P(Blocks, NeuralNetVersusLeastSquares,
                         ::testing::Values(BlockCase{"n4-octa", "n4octa"},
                                           BlockCase{"n6-cone", "n6cone"}),
                         [](const auto& case_info) { return case_info.param.name; });

class NeuralNetNonlinear : public ::testing::TestWithParam<Activation> {};

TEST_P(NeuralNetNonlinear, SigmoidHiddenLayerConvergesToTheNoiseFloor) {
  const Block block = make_preset("n6-cone");
  const TrainingData data = noisy_training_data(block, 1500, 41);
  // The noise floor is LS's error on the same data; 10% above it means the net has learnt the
  // linear map to well within the noise (its approximation error is then < 1/3 of the noise sd).
  const double floor_mse = least_squares_mse(block, data);
  LmOptions options;
  options.goal_mse = 1.1 * floor_mse;
  options.max_epochs = 300;
  const TrainedNet trained = train_neural_net(
      NetTopology{6, layers_of({8, 3}, GetParam(), Activation::kPurelin)}, data, options, 42);
  report("8-3 " + std::string(to_string(GetParam())) + "/purelin on noisy n6-cone (floor " +
             std::to_string(floor_mse) + ")",
         trained.report);
  EXPECT_EQ(trained.report.stop_reason, StopReason::kGoalReached);

  // And on unseen data it stays near LS: test MSE within 25% of LS's (2000 samples give each
  // MSE a relative sd of sqrt(2/6000) = 1.8% over 3 components).
  const Mat3N G = least_squares_gain(block, block.all_channels());
  ChannelSimulator sim(block, isotropic_covariance(6, kChannelSd_mps2), 43);
  double net_sq = 0.0;
  double ls_sq = 0.0;
  for (int k = 0; k < 2000; ++k) {
    const Vec3 f = draw_force(sim);
    const VecN y = sim.readings(f);
    net_sq += (trained.net.evaluate(Eigen::VectorXd(y)) - f).squaredNorm();
    ls_sq += (G * y - f).squaredNorm();
  }
  std::cout << "[ report   ] test MSE net/LS = " << net_sq / ls_sq << '\n';
  EXPECT_LE(net_sq / ls_sq, 1.25);
}

INSTANTIATE_TEST_SUITE_P(Activations, NeuralNetNonlinear,
                         ::testing::Values(Activation::kTansig, Activation::kLogsig),
                         [](const auto& case_info) {
                           return std::string(to_string(case_info.param));
                         });

TEST(NeuralNetTraining, StopsForTheReasonTheOptionsSet) {
  const Block block = make_preset("n6-cone");
  const TrainingData data = noisy_training_data(block, 300, 51);
  const NetTopology topology{6, layers_of({5, 3}, Activation::kTansig, Activation::kPurelin)};

  LmOptions by_epochs;
  by_epochs.max_epochs = 3;
  const TrainedNet a = train_neural_net(topology, data, by_epochs, 52);
  EXPECT_EQ(a.report.stop_reason, StopReason::kMaxEpochs);
  EXPECT_EQ(a.report.epochs, 3);
  EXPECT_EQ(a.report.mse_history.size(), 3U);
  EXPECT_EQ(a.report.mu_history.size(), 3U);
  EXPECT_LT(a.report.final_mse, a.report.initial_mse);

  LmOptions by_goal;
  by_goal.goal_mse = a.report.initial_mse * 2.0;  // the initial weights already satisfy it
  const TrainedNet b = train_neural_net(topology, data, by_goal, 52);
  EXPECT_EQ(b.report.stop_reason, StopReason::kGoalReached);
  EXPECT_EQ(b.report.epochs, 0);

  LmOptions by_gradient;
  by_gradient.min_gradient = 1e300;
  const TrainedNet c = train_neural_net(topology, data, by_gradient, 52);
  EXPECT_EQ(c.report.stop_reason, StopReason::kMinGradient);
  EXPECT_EQ(c.report.epochs, 0);

  // A single purelin layer is linear least squares: one Gauss–Newton step solves it, after
  // which no step can lower the error, μ grows past mu_max and training stops on μ.
  LmOptions by_mu;
  by_mu.min_gradient = 0.0;
  by_mu.mu_initial = 1e-9;
  const TrainedNet d = train_neural_net(
      NetTopology{6, layers_of({3}, Activation::kPurelin, Activation::kPurelin)}, data, by_mu,
      53);
  EXPECT_EQ(d.report.stop_reason, StopReason::kMuMax);
  EXPECT_LE(d.report.epochs, 3);
  // It then is the regression of X on Y, which fits its own data at least as well as LS.
  EXPECT_LE(d.report.final_mse, least_squares_mse(block, data) * (1.0 + 1e-9));
}

TEST(NeuralNetTraining, AcceptsGivenMatricesAndRejectsMismatchedOnes) {
  const Block block = make_preset("n6-cone");
  TrainingData given = noisy_training_data(block, 100, 61);
  FeedForwardNet net(NetTopology{6, layers_of({3}, Activation::kPurelin, Activation::kPurelin)});
  net.fit_scaling(given.Y, given.X);
  EXPECT_NO_THROW(train_levenberg_marquardt(net, given, LmOptions{}));

  TrainingData short_x = given;
  short_x.X.conservativeResize(3, 99);
  EXPECT_THROW(train_levenberg_marquardt(net, short_x, LmOptions{}), std::invalid_argument);
  TrainingData nan = given;
  nan.Y(2, 7) = std::nan("");
  EXPECT_THROW(train_levenberg_marquardt(net, nan, LmOptions{}), std::invalid_argument);
  LmOptions bad;
  bad.mu_increase = 0.5;
  EXPECT_THROW(train_levenberg_marquardt(net, given, bad), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Training data

TEST(NeuralNetTrainingData, SimulatesReadingsWithTheGivenNoiseCovarianceAndForceRange) {
  const Block block = make_preset("n4-octa");
  VecN sd(8);
  sd << 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08;
  const MatNN R = test::exponential_correlation_covariance(sd, 0.5);
  TrainingDataSpec spec;
  spec.sample_count = 20000;
  spec.seed = 71;
  spec.force.scale_min = 0.8;
  spec.force.scale_max = 1.2;
  const TrainingData data = make_training_data(block, R, spec);
  ASSERT_EQ(data.Y.rows(), 8);
  ASSERT_EQ(data.X.rows(), 3);
  ASSERT_EQ(data.sample_count(), 20000);

  const Eigen::MatrixXd noise = data.Y - block.N() * data.X;
  const Eigen::MatrixXd C = noise * noise.transpose() / static_cast<double>(spec.sample_count);
  for (int i = 0; i < 8; ++i) {
    for (int j = 0; j < 8; ++j) {
      // Each entry of a sample covariance from 20000 draws has sd ≤ sqrt(2/20000)·σ_iσ_j
      // = 1% of σ_iσ_j; 5% is 5 sd.
      EXPECT_NEAR(C(i, j), R(i, j), 0.05 * sd(i) * sd(j)) << i << "," << j;
    }
  }
  for (Eigen::Index k = 0; k < data.X.cols(); ++k) {
    const double magnitude = data.X.col(k).norm();
    ASSERT_GE(magnitude, 0.8 * kGravity - 1e-12);
    ASSERT_LE(magnitude, 1.2 * kGravity + 1e-12);
  }
  // Uniform directions: the mean of the unit vectors has sd 1/sqrt(3·20000) = 0.4% per axis.
  Vec3 mean_direction = Vec3::Zero();
  for (Eigen::Index k = 0; k < data.X.cols(); ++k) {
    mean_direction += data.X.col(k).normalized() / static_cast<double>(data.X.cols());
  }
  EXPECT_LT(mean_direction.cwiseAbs().maxCoeff(), 0.02);

  const TrainingData again = make_training_data(block, R, spec);
  EXPECT_EQ(again.Y, data.Y);
  EXPECT_EQ(again.X, data.X);

  TrainingDataSpec box = spec;
  box.force.shape = ForceShape::kBox;
  box.force.half_width_mps2 = 3.0;
  const TrainingData in_box = make_training_data(block, MatNN::Zero(8, 8), box);
  EXPECT_LE(in_box.X.cwiseAbs().maxCoeff(), 3.0);
  EXPECT_GT(in_box.X.cwiseAbs().maxCoeff(), 2.9);
  EXPECT_EQ(in_box.Y, block.N() * in_box.X);  // zero R: exactly noise-free

  MatNN not_psd = R;
  not_psd(0, 0) = -1.0;
  EXPECT_THROW(make_training_data(block, not_psd, spec), std::invalid_argument);
  EXPECT_THROW(make_training_data(block, MatNN::Zero(6, 6), spec), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Text form

FeedForwardNet small_mixed_net() {
  const Block block = make_preset("n6-cone");
  const TrainingData data = noisy_training_data(block, 300, 81);
  LmOptions options;
  options.max_epochs = 5;
  return train_neural_net(NetTopology{6, {{4, Activation::kTansig}, {3, Activation::kLogsig},
                                          {3, Activation::kPurelin}}},
                          data, options, 82)
      .net;
}

TEST(NeuralNetText, RoundTripGivesBitIdenticalOutputs) {
  const FeedForwardNet net = small_mixed_net();
  const std::string text = net.to_text();
  const FeedForwardNet loaded = FeedForwardNet::from_text(text);
  EXPECT_EQ(loaded, net);
  EXPECT_EQ(loaded.to_text(), text);
  std::mt19937_64 rng(83);
  std::normal_distribution<double> normal(0.0, kGravity);
  for (int k = 0; k < 100; ++k) {
    Eigen::VectorXd y(6);
    for (int i = 0; i < 6; ++i) {
      y(i) = normal(rng);
    }
    const Eigen::VectorXd a = net.evaluate(y);
    const Eigen::VectorXd b = loaded.evaluate(y);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(std::bit_cast<std::uint64_t>(a(c)), std::bit_cast<std::uint64_t>(b(c)));
    }
  }
}

/// Replaces line `line` (1-based) of a text.
std::string with_line(const std::string& text, int line, const std::string& replacement) {
  std::vector<std::string> lines;
  std::size_t p = 0;
  while (p < text.size()) {
    const std::size_t nl = text.find('\n', p);
    lines.push_back(text.substr(p, nl - p));
    p = nl + 1;
  }
  lines.at(static_cast<std::size_t>(line - 1)) = replacement;
  std::string out;
  for (const std::string& l : lines) {
    out += l + '\n';
  }
  return out;
}

/// 1-based number of the first line starting with `prefix`.
int line_of(const std::string& text, const std::string& prefix) {
  int line = 1;
  std::size_t p = 0;
  while (p < text.size()) {
    if (text.compare(p, prefix.size(), prefix) == 0) {
      return line;
    }
    p = text.find('\n', p) + 1;
    ++line;
  }
  return -1;
}

void expect_rejected(const std::string& text, int line, const std::string& field) {
  try {
    (void)FeedForwardNet::from_text(text);
    ADD_FAILURE() << "accepted malformed text:\n" << text;
  } catch (const NetFormatError& e) {
    EXPECT_EQ(e.line(), line) << e.what();
    EXPECT_EQ(e.field(), field) << e.what();
    EXPECT_NE(std::string(e.what()).find("line " + std::to_string(line)), std::string::npos)
        << e.what();
  }
}

TEST(NeuralNetText, RejectsAnotherVersionNamingTheLine) {
  const std::string text = small_mixed_net().to_text();
  expect_rejected(with_line(text, 1, "redlab-neural-net 2"), 1, "version");
  expect_rejected(with_line(text, 1, "some-other-format 1"), 1, "header");
}

TEST(NeuralNetText, RejectsAWrongCountNamingTheLineAndField) {
  const std::string text = small_mixed_net().to_text();
  const int gain = line_of(text, "input_gain");
  expect_rejected(with_line(text, gain, "input_gain 1 2 3 4 5"), gain, "input_gain");
  const int w = line_of(text, "w 2 2");
  expect_rejected(with_line(text, w, "w 2 2 0.5 0.5 0.5"), w, "w");
  const int layers = line_of(text, "layers");
  expect_rejected(with_line(text, layers, "layers 2"), line_of(text, "layer 3"), "input_center");
}

TEST(NeuralNetText, RejectsANonNumberNamingTheLineAndField) {
  const std::string text = small_mixed_net().to_text();
  const int b = line_of(text, "b 1");
  expect_rejected(with_line(text, b, "b 1 0.1 0.2 zero 0.4"), b, "b");
  expect_rejected(with_line(text, b, "b 1 0.1 0.2 0.3x 0.4"), b, "b");
  expect_rejected(with_line(text, b, "b 1 0.1 0.2 nan 0.4"), b, "b");
  const int center = line_of(text, "output_center");
  expect_rejected(with_line(text, center, "output_center 1 2 inf"), center, "output_center");
}

TEST(NeuralNetText, RejectsStructuralDamageNamingTheLine) {
  const std::string text = small_mixed_net().to_text();
  const int layer2 = line_of(text, "layer 2");
  expect_rejected(with_line(text, layer2, "layer 2 3 relu"), layer2, "layer");
  expect_rejected(with_line(text, layer2, "layer 3 3 logsig"), layer2, "layer");
  const int out_gain = line_of(text, "output_gain");
  expect_rejected(with_line(text, out_gain, "output_gain 1 0 1"), out_gain, "output_gain");
  const int end = line_of(text, "end");
  // Truncated: the text stops before "end"; the error points one past the last line.
  expect_rejected(text.substr(0, text.find("end\n")), end, "end");
  expect_rejected(text + "w 1 1 0\n", end + 1, "end");
  // Comments and blank lines are allowed anywhere.
  EXPECT_NO_THROW((void)FeedForwardNet::from_text("# saved by a test\n\n" + text + "\n# done\n"));
}

// ---------------------------------------------------------------------------------------------
// Estimator

FeedForwardNet linear_net_for(const Block& block, std::uint64_t seed) {
  const TrainingData data = noisy_training_data(block, 5000, seed);
  LmOptions options;
  options.max_epochs = 30;
  return train_neural_net(NetTopology{block.channel_count(),
                                      layers_of({4, 4, 3}, Activation::kPurelin,
                                                Activation::kPurelin)},
                          data, options, seed + 1)
      .net;
}

struct FailureCase {
  std::string spec;
  int failed_sensor;
  std::string name;
  friend void PrintTo(const FailureCase& c, std::ostream* os) {
    *os << c.spec << " without sensor " << c.failed_sensor + 1;
  }
};

class NeuralNetFailedSensor : public ::testing::TestWithParam<FailureCase> {};

TEST_P(NeuralNetFailedSensor, StaysUnbiasedAndLsLikeBySubstitutingTheFailedInputs) {
  const Block block = make_preset(GetParam().spec);
  const int n = block.channel_count();
  NeuralNetEstimator estimator(block, linear_net_for(block, 91));
  const int failed[] = {GetParam().failed_sensor};
  const ChannelMask mask = block.without_sensors(failed);
  ASSERT_EQ(estimator.set_mask(mask), Status::kOk);

  // Noise-free readings are reconstructed exactly: S·N = N.
  const MatN3 N = block.N();
  EXPECT_LE((estimator.substitution() * N - N).cwiseAbs().maxCoeff(), 1e-12);

  constexpr int kTestSamples = 20000;
  constexpr int kTrainSamples = 5000;
  const Mat3N G_w = least_squares_gain(block, mask);
  ChannelSimulator sim(block, isotropic_covariance(n, kChannelSd_mps2), 92);
  ErrorStats net_stats;
  ErrorStats ls_stats;
  Measurement m;
  Estimate out;
  for (int k = 0; k < kTestSamples; ++k) {
    const Vec3 f = draw_force(sim);
    m.y = sim.readings(f);
    for (int i = 0; i < n; ++i) {
      if (!mask.test(i)) {
        m.y(i) = std::nan("");  // a dead channel's reading must not matter
      }
    }
    m.mask = mask;
    ASSERT_EQ(estimator.update(m, 0.01, out), Status::kOk);
    ASSERT_TRUE(out.valid);
    EXPECT_FALSE(out.has_covariance);
    net_stats.add(out.f_inB - f);
    VecN y_w = m.y;
    for (int i = 0; i < n; ++i) {
      if (!mask.test(i)) {
        y_w(i) = 0.0;
      }
    }
    ls_stats.add(G_w * y_w - f);
  }
  const Mat3 C_net = net_stats.covariance();
  const Mat3 C_ls = ls_stats.covariance();
  for (int c = 0; c < 3; ++c) {
    // Same tolerances and reasoning as LinearNetOnNoisyDataMatchesLeastSquaresVarianceAndBias:
    // variance ratio sd ≤ 1.4%, bias standard error from test and training sets.
    const double ratio = C_net(c, c) / C_ls(c, c);
    std::cout << "[ report   ] " << GetParam().spec << " without sensor "
              << GetParam().failed_sensor + 1 << ", component " << c
              << ": variance net/LS_w = " << ratio << ", bias " << net_stats.mean()(c)
              << " m/s^2\n";
    EXPECT_GE(ratio, 0.95) << "component " << c;
    EXPECT_LE(ratio, 1.08) << "component " << c;
    const double standard_error =
        std::sqrt(C_net(c, c) * (1.0 / kTestSamples + 1.0 / kTrainSamples));
    EXPECT_LE(std::abs(net_stats.mean()(c)), 4.0 * standard_error) << "component " << c;
  }
}

INSTANTIATE_TEST_SUITE_P(Blocks, NeuralNetFailedSensor,
                         ::testing::Values(FailureCase{"n6-cone", 2, "n6cone_s3"},
                                           FailureCase{"n4-octa", 1, "n4octa_s2"}),
                         [](const auto& case_info) { return case_info.param.name; });

TEST(NeuralNetEstimator, ReportsNotReadyUntilItHasANet) {
  const Block block = make_preset("n6-cone");
  NeuralNetEstimator estimator(block);
  EXPECT_EQ(estimator.name(), "neural-net");
  EXPECT_FALSE(estimator.has_net());
  Measurement m{VecN::Constant(6, 1.0), block.all_channels()};
  Estimate out;
  out.valid = true;
  EXPECT_EQ(estimator.update(m, 0.01, out), Status::kNotReady);
  EXPECT_FALSE(out.valid);

  FeedForwardNet net(NetTopology{6, layers_of({3}, Activation::kPurelin, Activation::kPurelin)});
  estimator.set_net(net);
  EXPECT_EQ(estimator.update(m, 0.01, out), Status::kOk);
  EXPECT_TRUE(out.valid);
}

TEST(NeuralNetEstimator, ReportsNotObservableWhenWorkingChannelsSpanLessThanThreeAxes) {
  const Block block = make_preset("n6-cone");
  NeuralNetEstimator estimator(block, FeedForwardNet(NetTopology{
                                          6, layers_of({3}, Activation::kPurelin,
                                                       Activation::kPurelin)}));
  EXPECT_EQ(estimator.set_mask(ChannelMask(0b000011)), Status::kNotObservable);
  Measurement m{VecN::Constant(6, 1.0), ChannelMask(0b000011)};
  Estimate out;
  EXPECT_EQ(estimator.update(m, 0.01, out), Status::kNotObservable);
  EXPECT_FALSE(out.valid);
  // Coplanar axes: x, y and x+y span only the xy plane.
  const Block planar("planar", {Vec3::UnitX(), Vec3::UnitY(), Vec3(1, 1, 0).normalized(),
                                Vec3::UnitZ()},
                     {{"S1", SensorKind::kSingleAxis, {0}}, {"S2", SensorKind::kSingleAxis, {1}},
                      {"S3", SensorKind::kSingleAxis, {2}}, {"S4", SensorKind::kSingleAxis, {3}}});
  NeuralNetEstimator planar_estimator(planar);
  EXPECT_EQ(planar_estimator.set_mask(ChannelMask(0b0111)), Status::kNotObservable);
  EXPECT_EQ(planar_estimator.set_mask(ChannelMask(0b1011)), Status::kOk);
}

TEST(NeuralNetEstimator, RejectsBadInputAndNetsOfTheWrongShape) {
  const Block block = make_preset("n6-cone");
  NeuralNetEstimator estimator(block, FeedForwardNet(NetTopology{
                                          6, layers_of({3}, Activation::kPurelin,
                                                       Activation::kPurelin)}));
  Estimate out;
  Measurement m{VecN::Constant(6, 1.0), block.all_channels()};
  m.y(4) = std::numeric_limits<double>::infinity();
  EXPECT_EQ(estimator.update(m, 0.01, out), Status::kBadInput);
  m.y = VecN::Constant(5, 1.0);
  EXPECT_EQ(estimator.update(m, 0.01, out), Status::kBadInput);
  EXPECT_THROW(
      estimator.set_net(FeedForwardNet(
          NetTopology{8, layers_of({3}, Activation::kPurelin, Activation::kPurelin)})),
      std::invalid_argument);
  EXPECT_THROW(
      estimator.set_net(FeedForwardNet(
          NetTopology{6, layers_of({2}, Activation::kPurelin, Activation::kPurelin)})),
      std::invalid_argument);
}

}  // namespace
}  // namespace redlab::estimators
