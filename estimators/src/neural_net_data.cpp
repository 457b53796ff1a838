#include <cmath>
#include <random>
#include <stdexcept>
#include <string>

#include "redlab/estimators/nn_training_data.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
namespace {

/// Relative tolerance on R's asymmetry and on its negative eigenvalues (rounding in a fit).
constexpr double kCovarianceTolerance = 1e-12;

/// A matrix L with L·Lᵀ = R for a symmetric positive semi-definite R.
MatNN covariance_square_root(const MatNN& R) {
  const double scale = R.cwiseAbs().maxCoeff();
  if ((R - R.transpose()).cwiseAbs().maxCoeff() > kCovarianceTolerance * scale) {
    throw std::invalid_argument("channel noise covariance R is not symmetric");
  }
  const Eigen::SelfAdjointEigenSolver<MatNN> eig(R);
  const double lowest = eig.eigenvalues().minCoeff();
  if (lowest < -kCovarianceTolerance * scale) {
    throw std::invalid_argument("channel noise covariance R is not positive semi-definite: "
                                "smallest eigenvalue " + number_text(lowest) + " (m/s²)²");
  }
  const VecN sd = eig.eigenvalues().cwiseMax(0.0).cwiseSqrt();
  return eig.eigenvectors() * sd.asDiagonal();
}

}  // namespace

void TrainingData::validate(Eigen::Index input_count, Eigen::Index output_count) const {
  if (Y.rows() != input_count || X.rows() != output_count || Y.cols() != X.cols() ||
      Y.cols() < 1) {
    throw std::invalid_argument(
        "training data: Y is " + std::to_string(Y.rows()) + "×" + std::to_string(Y.cols()) +
        " and X is " + std::to_string(X.rows()) + "×" + std::to_string(X.cols()) +
        "; expected " + std::to_string(input_count) + "×N and " + std::to_string(output_count) +
        "×N with N ≥ 1 (one column per sample)");
  }
  for (Eigen::Index k = 0; k < Y.cols(); ++k) {
    if (!Y.col(k).allFinite() || !X.col(k).allFinite()) {
      throw std::invalid_argument("training data: sample " + std::to_string(k) +
                                  " has a non-finite value");
    }
  }
}

TrainingData make_training_data(const Block& block, const MatNN& R_channels,
                                const TrainingDataSpec& spec) {
  const int n = block.channel_count();
  if (R_channels.rows() != n || R_channels.cols() != n) {
    throw std::invalid_argument("channel noise covariance R is " +
                                std::to_string(R_channels.rows()) + "×" +
                                std::to_string(R_channels.cols()) + ", the block has " +
                                std::to_string(n) + " channels");
  }
  if (spec.sample_count < 1) {
    throw std::invalid_argument("training data needs at least one sample, asked for " +
                                std::to_string(spec.sample_count));
  }
  const ForceSampling& f = spec.force;
  if (f.shape == ForceShape::kSphere &&
      !(f.radius_mps2 > 0.0 && f.scale_min >= 0.0 && f.scale_max >= f.scale_min)) {
    throw std::invalid_argument("sphere sampling needs radius > 0 and 0 ≤ scale_min ≤ scale_max, "
                                "got radius " + number_text(f.radius_mps2) + " m/s², scales " +
                                number_text(f.scale_min) + ".." + number_text(f.scale_max));
  }
  if (f.shape == ForceShape::kBox && !(f.half_width_mps2 > 0.0)) {
    throw std::invalid_argument("box sampling needs half_width > 0, got " +
                                number_text(f.half_width_mps2) + " m/s²");
  }

  const MatN3 N = block.N();
  const MatNN L = covariance_square_root(R_channels);
  std::mt19937_64 rng(spec.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> scale(f.scale_min, f.scale_max);
  std::uniform_real_distribution<double> box(-f.half_width_mps2, f.half_width_mps2);

  TrainingData data{Eigen::MatrixXd(n, spec.sample_count), Eigen::MatrixXd(3, spec.sample_count)};
  VecN z(n);
  for (int k = 0; k < spec.sample_count; ++k) {
    Vec3 f_inB;
    if (f.shape == ForceShape::kSphere) {
      Vec3 direction;
      do {
        direction = Vec3(normal(rng), normal(rng), normal(rng));
      } while (direction.norm() == 0.0);
      f_inB = f.radius_mps2 * scale(rng) * direction.normalized();
    } else {
      f_inB = Vec3(box(rng), box(rng), box(rng));
    }
    for (int i = 0; i < n; ++i) {
      z(i) = normal(rng);
    }
    data.X.col(k) = f_inB;
    data.Y.col(k).noalias() = N * f_inB;
    data.Y.col(k).noalias() += L * z;
  }
  return data;
}

}  // namespace redlab::estimators
