#pragma once
/// Values that several estimator test files share, defined once so that the files of one test
/// executable can be compiled together (unity build).

#include "redlab/estimators/types.hpp"

namespace redlab::estimators::test_values {

/// A static specific force of a block tilted a few degrees from level (m/s²).
inline const Vec3 kTiltedGravity_inB(0.9, -1.4, 9.6);

/// Standard deviation of the equal white channel noise of the parity-space tests (m/s²).
inline constexpr double kSigma_mps2 = 0.01;

/// The channel noise covariance R of that noise on n channels ((m/s²)²).
inline MatNN equal_noise(int n) { return MatNN::Identity(n, n) * (kSigma_mps2 * kSigma_mps2); }

}  // namespace redlab::estimators::test_values
