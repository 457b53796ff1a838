#include "redlab/estimators/estimator_bank.hpp"

#include <stdexcept>
#include <string>
#include <utility>

namespace redlab::estimators {
namespace {

NetTopology bank_topology(int channel_count, const BankNetTraining& training) {
  if (training.layer_sizes.empty()) {
    throw std::invalid_argument("estimator bank: net_training.layer_sizes is empty; give at least "
                                "the output layer (3)");
  }
  if (training.layer_sizes.back() != 3) {
    throw std::invalid_argument("estimator bank: net_training.layer_sizes must end with the 3 "
                                "outputs of f_inB, got " +
                                std::to_string(training.layer_sizes.back()));
  }
  NetTopology topology{channel_count, {}};
  for (std::size_t i = 0; i < training.layer_sizes.size(); ++i) {
    const int size = training.layer_sizes[i];
    if (size < 1) {
      throw std::invalid_argument("estimator bank: net_training.layer_sizes[" + std::to_string(i) +
                                  "] = " + std::to_string(size) + "; every layer needs ≥ 1 neuron");
    }
    topology.layers.push_back(LayerSpec{size, Activation::kPurelin});
  }
  return topology;
}

}  // namespace

TrainedNet train_bank_net(const Block& block, const ChannelNoise& noise,
                          const BankNetTraining& training) {
  require_matching_noise(block, noise, "estimator bank (neural-net training)");
  if (training.sample_count < 1) {
    throw std::invalid_argument("estimator bank: net_training.sample_count = " +
                                std::to_string(training.sample_count) + "; needs ≥ 1 sample");
  }
  TrainingDataSpec spec;
  spec.sample_count = training.sample_count;
  spec.seed = training.data_seed;
  return train_bank_net(make_training_data(block, noise.R(), spec), block.channel_count(),
                        training);
}

TrainedNet train_bank_net(const TrainingData& data, int channel_count,
                          const BankNetTraining& training) {
  const NetTopology topology = bank_topology(channel_count, training);
  if (training.max_epochs < 1) {
    throw std::invalid_argument("estimator bank: net_training.max_epochs = " +
                                std::to_string(training.max_epochs) + "; needs ≥ 1 epoch");
  }
  data.validate(channel_count);
  LmOptions lm;
  lm.max_epochs = training.max_epochs;
  return train_neural_net(topology, data, lm, training.init_seed);
}

namespace {

NeuralNetEstimator make_net_estimator(const Block& block, const ChannelNoise& noise,
                                      const BankOptions& options,
                                      std::optional<TrainingReport>& report) {
  if (options.net.has_value()) {
    return NeuralNetEstimator(block, *options.net);
  }
  TrainedNet trained = train_bank_net(block, noise, options.net_training);
  report = std::move(trained.report);
  return NeuralNetEstimator(block, std::move(trained.net));
}

}  // namespace

EstimatorBank::EstimatorBank(const Block& block, const ChannelNoise& noise,
                             const BankOptions& options)
    : block_(block),
      no_redundancy_(block, noise, options.no_redundancy),
      least_squares_(block, noise),
      max_likelihood_(block, noise),
      bayesian_(block, noise, options.bayesian),
      kalman_(block, noise, options.kalman),
      neural_net_(make_net_estimator(block, noise, options, training_report_)),
      fdi_(block, noise.R(), options.fdi),
      fdi_excludes_(options.fdi_excludes) {
  apply_mask(block_.all_channels());
}

Estimator& EstimatorBank::at(int index) {
  switch (static_cast<BankEstimator>(index)) {
    case BankEstimator::kNoRedundancy: return no_redundancy_;
    case BankEstimator::kLeastSquares: return least_squares_;
    case BankEstimator::kMaxLikelihood: return max_likelihood_;
    case BankEstimator::kBayesian: return bayesian_;
    case BankEstimator::kKalman: return kalman_;
    case BankEstimator::kNeuralNet: break;
  }
  return neural_net_;
}

const Estimator& EstimatorBank::estimator(BankEstimator e) const {
  return const_cast<EstimatorBank*>(this)->at(static_cast<int>(e));
}

void EstimatorBank::apply_mask(ChannelMask mask) {
  mask_ = mask;
  for (int i = 0; i < kBankEstimatorCount; ++i) {
    mask_status_[static_cast<std::size_t>(i)] = at(i).set_mask(mask);
  }
}

Status EstimatorBank::set_mask(ChannelMask mask) {
  const ChannelMask extra = mask.minus(block_.all_channels());
  if (extra.bits() != 0U) {
    std::string channels;
    for (int c = 0; c < 32; ++c) {
      if (((extra.bits() >> c) & 1U) != 0U) {
        channels += (channels.empty() ? "" : ", ") + std::to_string(c);
      }
    }
    throw std::invalid_argument("estimator bank for block '" + block_.name() +
                                "': the mask names channel(s) " + channels +
                                " (0-based) but the block has " +
                                std::to_string(block_.channel_count()) +
                                " channels; use channels 0.." +
                                std::to_string(block_.channel_count() - 1));
  }
  fdi_.set_mask(mask);
  apply_mask(mask);
  return mask_status_[slot(BankEstimator::kLeastSquares)];
}

void EstimatorBank::reset() {
  for (int i = 0; i < kBankEstimatorCount; ++i) {
    at(i).reset();
  }
  fdi_.reset();
}

void EstimatorBank::update(const Measurement& m, double dt_s, BankResult& out) noexcept {
  out.mask_changed = false;
  // Channels the caller reports absent are failed from now on: the detector and the estimators
  // drop them before this sample is used.
  const ChannelMask present = m.mask & block_.all_channels();
  if ((mask_ & present) != mask_) {
    const ChannelMask narrowed = mask_ & present;
    fdi_.set_mask(narrowed);
    apply_mask(narrowed);
    out.mask_changed = true;
  }

  out.fdi = fdi_.update(m.y);
  if (out.fdi.mask != mask_ && !fdi_excludes_) {
    fdi_.set_mask(mask_);  // monitor only: re-arm on the channels the estimators keep
  } else if (out.fdi.mask != mask_) {
    apply_mask(out.fdi.mask);
    out.mask_changed = true;
  }
  out.mask = mask_;

  for (int i = 0; i < kBankEstimatorCount; ++i) {
    BankEstimate& e = out.estimators[static_cast<std::size_t>(i)];
    Estimator& est = at(i);
    e.name = est.name();
    e.status = est.update(m, dt_s, e.estimate);
  }
}

}  // namespace redlab::estimators
