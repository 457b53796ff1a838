#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

#include "redlab/estimators/neural_net.hpp"

namespace redlab::estimators {

NeuralNetEstimator::NeuralNetEstimator(const Block& block)
    : N_inB_(block.N()), n_(block.channel_count()), masked_y_(VecN::Zero(n_)) {
  set_mask(block.all_channels());
}

NeuralNetEstimator::NeuralNetEstimator(const Block& block, FeedForwardNet net)
    : NeuralNetEstimator(block) {
  set_net(std::move(net));
}

void NeuralNetEstimator::check_net(const FeedForwardNet& net) const {
  if (net.empty() || net.input_count() != n_ || net.output_count() != 3) {
    throw std::invalid_argument("neural-net estimator needs a net with " + std::to_string(n_) +
                                " inputs (one per channel) and 3 outputs, got " +
                                std::to_string(net.input_count()) + " inputs and " +
                                std::to_string(net.output_count()) + " outputs");
  }
}

void NeuralNetEstimator::set_net(FeedForwardNet net) {
  check_net(net);
  net_ = std::move(net);
  workspace_ = NetWorkspace(net_);
  input_ = Eigen::VectorXd::Zero(n_);
  output_ = Eigen::VectorXd::Zero(3);
}

Status NeuralNetEstimator::set_mask(ChannelMask mask) {
  mask_ = mask & ChannelMask::all(n_);
  substitution_.setZero(n_, n_);
  observable_ = false;
  const int working = mask_.count();
  if (working < 3) {
    return Status::kNotObservable;
  }
  MatN3 N_w(working, 3);
  for (int i = 0, row = 0; i < n_; ++i) {
    if (mask_.test(i)) {
      N_w.row(row++) = N_inB_.row(i);
    }
  }
  const Eigen::JacobiSVD<MatN3> svd(N_w);
  const Vec3 sv = svd.singularValues();
  if (!(sv(2) > BlockTolerances{}.rank * sv(0))) {
    return Status::kNotObservable;
  }
  // G = (N_wᵀN_w)⁻¹N_wᵀ maps the working readings to x̂_LS; a failed channel j gets n_jᵀG.
  const Mat3 normal = N_w.transpose() * N_w;
  const Mat3N G = normal.ldlt().solve(N_w.transpose());
  for (int i = 0, col = 0; i < n_; ++i) {
    if (mask_.test(i)) {
      for (int j = 0; j < n_; ++j) {
        if (!mask_.test(j)) {
          substitution_(j, i) = N_inB_.row(j).dot(G.col(col));
        }
      }
      substitution_(i, i) = 1.0;
      ++col;
    }
  }
  observable_ = true;
  return Status::kOk;
}

Status NeuralNetEstimator::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  out.valid = false;
  out.has_covariance = false;
  if (!has_net()) {
    return Status::kNotReady;
  }
  if (!observable_) {
    return Status::kNotObservable;
  }
  if (m.y.size() != n_) {
    return Status::kBadInput;
  }
  for (int i = 0; i < n_; ++i) {
    if (mask_.test(i)) {
      if (!std::isfinite(m.y(i))) {
        return Status::kBadInput;
      }
      masked_y_(i) = m.y(i);
    } else {
      masked_y_(i) = 0.0;  // its column of the substitution is zero; a NaN would still spread
    }
  }
  input_.noalias() = substitution_ * masked_y_;
  net_.forward(input_, workspace_, output_);
  out.f_inB = output_;
  out.P_inB.setZero();
  out.valid = true;
  return Status::kOk;
}

}  // namespace redlab::estimators
