// Per-sample cost of NeuralNetEstimator::update() for the 6-channel cone and the 8-channel
// half-octahedron, for a typical n-10-3 tansig/purelin net and an all-linear n-8-8-3 net, against
// a naive baseline in the same run: the same substitution and forward pass written with
// dynamic-size Eigen temporaries (a fresh vector per layer, per sample), which is what the
// preallocated buffers of update() avoid. Both cycle through the same pre-generated readings.
// Args: {channel count, net: 0 = n-10-3 tansig/purelin, 1 = n-8-8-3 purelin}.

#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/neural_net.hpp"
#include "redlab/estimators/nn_training_data.hpp"

namespace redlab::estimators {
namespace {

constexpr int kSampleRing = 256;
/// Channel noise sd of the simulated readings (m/s²).
constexpr double kNoiseSd_mps2 = 0.01;

const char* preset_of(std::int64_t channels) { return channels == 6 ? "n6-cone" : "n4-octa"; }

std::vector<LayerSpec> layers_of(std::int64_t kind) {
  if (kind == 0) {
    return {{10, Activation::kTansig}, {3, Activation::kPurelin}};
  }
  return {{8, Activation::kPurelin}, {8, Activation::kPurelin}, {3, Activation::kPurelin}};
}

/// Readings and a net with fitted scaling and random weights (the values do not change the work).
struct Setup {
  Block block;
  TrainingData data;
  FeedForwardNet net;

  explicit Setup(const benchmark::State& state)
      : block(make_preset(preset_of(state.range(0)))),
        data(make_training_data(
            block,
            MatNN::Identity(block.channel_count(), block.channel_count()) *
                (kNoiseSd_mps2 * kNoiseSd_mps2),
            TrainingDataSpec{kSampleRing, {}, 0x5eedbe7c})),
        net(NetTopology{block.channel_count(), layers_of(state.range(1))}) {
    net.fit_scaling(data.Y, data.X);
    net.initialize_weights(1);
  }
};

void BM_NeuralNetUpdate(benchmark::State& state) {
  const Setup s(state);
  NeuralNetEstimator estimator(s.block, s.net);
  std::vector<Measurement> samples(kSampleRing);
  for (int k = 0; k < kSampleRing; ++k) {
    samples[static_cast<std::size_t>(k)] = Measurement{s.data.Y.col(k), s.block.all_channels()};
  }
  Estimate out;
  std::size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(estimator.update(samples[k], 0.01, out));
    benchmark::DoNotOptimize(out.f_inB.data());
    k = (k + 1) % kSampleRing;
  }
  state.SetItemsProcessed(state.iterations());
}

Eigen::VectorXd activate(Activation a, const Eigen::VectorXd& v) {
  switch (a) {
    case Activation::kTansig:
      return v.array().tanh();
    case Activation::kLogsig:
      return (1.0 + (-v.array()).exp()).inverse();
    case Activation::kPurelin:
      break;
  }
  return v;
}

void BM_NaiveForward(benchmark::State& state) {
  const Setup s(state);
  const NeuralNetEstimator estimator(s.block, s.net);
  const Eigen::MatrixXd S = estimator.substitution();
  std::vector<Eigen::VectorXd> samples;
  for (int k = 0; k < kSampleRing; ++k) {
    samples.emplace_back(s.data.Y.col(k));
  }
  const FeedForwardNet& net = s.net;
  std::size_t k = 0;
  for (auto _ : state) {
    const Eigen::VectorXd u = S * samples[k];
    Eigen::VectorXd a = net.input_scaling().gain.cwiseProduct(u - net.input_scaling().center);
    for (int l = 0; l < net.layer_count(); ++l) {
      const Eigen::VectorXd v = net.weights(l) * a + net.bias(l);
      a = activate(net.topology().layers[static_cast<std::size_t>(l)].activation, v);
    }
    const Eigen::VectorXd y =
        a.cwiseQuotient(net.output_scaling().gain) + net.output_scaling().center;
    benchmark::DoNotOptimize(y.data());
    k = (k + 1) % kSampleRing;
  }
  state.SetItemsProcessed(state.iterations());
}

BENCHMARK(BM_NeuralNetUpdate)->ArgNames({"ch", "linear"})->ArgsProduct({{6, 8}, {0, 1}});
BENCHMARK(BM_NaiveForward)->ArgNames({"ch", "linear"})->ArgsProduct({{6, 8}, {0, 1}});

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
