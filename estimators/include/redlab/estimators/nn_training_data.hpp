#pragma once
/// Training data for the neural-net estimator: pairs of channel readings Y and true specific
/// force X, either simulated from a block's geometry and a channel noise covariance, or given
/// (e.g. from a recording). Pure math; the generator is deterministic for a given seed.

#include <cstdint>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// Samples as columns, MATLAB-style: Y is n × N readings (m/s²), X is 3 × N true f_inB (m/s²).
struct TrainingData {
  Eigen::MatrixXd Y;
  Eigen::MatrixXd X;
  Eigen::Index sample_count() const { return Y.cols(); }
  /// Throws std::invalid_argument, with the sizes or the offending column, unless Y and X have
  /// the same number of columns (≥ 1), X has `output_count` rows and every entry is finite.
  void validate(Eigen::Index input_count, Eigen::Index output_count = 3) const;
};

/// How true specific-force vectors are drawn.
enum class ForceShape {
  kSphere,  ///< direction uniform on the unit sphere, magnitude radius·s with s ~ U[scale_min, scale_max]
  kBox,     ///< each component ~ U[−half_width, half_width]
};

struct ForceSampling {
  ForceShape shape{ForceShape::kSphere};
  double radius_mps2{kGravity};  ///< sphere radius before scaling (m/s²)
  double scale_min{0.5};         ///< sphere: smallest magnitude factor (dimensionless, ≥ 0)
  double scale_max{1.5};         ///< sphere: largest magnitude factor (dimensionless, ≥ scale_min)
  double half_width_mps2{kGravity};  ///< box: half width of every component (m/s²)
};

struct TrainingDataSpec {
  int sample_count{2000};
  ForceSampling force{};
  std::uint64_t seed{1};
};

/// Simulates y = N·f_inB + δ for sample_count true vectors f_inB, with δ ~ N(0, R_channels)
/// drawn through R's symmetric square root, so a singular or zero R (noise-free data) is fine.
/// R_channels is n × n in (m/s²)². Throws std::invalid_argument if R's size is wrong, R is not
/// symmetric or not positive semi-definite, or the sampling parameters are out of range.
TrainingData make_training_data(const Block& block, const MatNN& R_channels,
                                const TrainingDataSpec& spec);

}  // namespace redlab::estimators
