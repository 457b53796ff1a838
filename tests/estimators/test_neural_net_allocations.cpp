// The neural-net estimator's per-sample path must not touch the heap (estimator.hpp's
// real-time rule). Linked with redlab_test_alloc, which counts this thread's allocations.
#include <gtest/gtest.h>

#include "alloc_counter.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/levenberg_marquardt.hpp"
#include "redlab/estimators/neural_net.hpp"
#include "redlab/estimators/nn_training_data.hpp"

namespace redlab::estimators {
namespace {

/// A tansig/purelin net with scaling and random weights: the values do not change the work.
FeedForwardNet typical_net(const Block& block, std::vector<LayerSpec> layers) {
  TrainingDataSpec spec;
  spec.sample_count = 200;
  const int n = block.channel_count();
  const TrainingData data = make_training_data(block, MatNN::Identity(n, n) * 1e-4, spec);
  FeedForwardNet net(NetTopology{n, std::move(layers)});
  net.fit_scaling(data.Y, data.X);
  net.initialize_weights(7);
  return net;
}

TEST(NeuralNetAllocations, UpdateNeverAllocatesWithAllOrFailedChannels) {
  const Block block = make_preset("n4-octa");
  for (const auto& layers : {std::vector<LayerSpec>{{10, Activation::kTansig},
                                                    {3, Activation::kPurelin}},
                             std::vector<LayerSpec>{{8, Activation::kPurelin},
                                                    {8, Activation::kLogsig},
                                                    {3, Activation::kPurelin}}}) {
    NeuralNetEstimator estimator(block, typical_net(block, layers));
    const int failed[] = {1};
    for (const ChannelMask mask : {block.all_channels(), block.without_sensors(failed)}) {
      ASSERT_EQ(estimator.set_mask(mask), Status::kOk);
      Measurement m{VecN::Zero(8), mask};
      Estimate out;
      const test::AllocationScope scope;
      for (int k = 0; k < 1000; ++k) {
        m.y(k % 8) = 0.001 * k;
        ASSERT_EQ(estimator.update(m, 0.01, out), Status::kOk);
      }
      EXPECT_EQ(scope.count(), 0U) << "mask " << mask.bits();
      EXPECT_TRUE(out.valid);
    }
  }
}

}  // namespace
}  // namespace redlab::estimators
