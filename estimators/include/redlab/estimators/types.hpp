#pragma once
/// Eigen aliases and physical constants shared by the whole estimation library.
///
/// Sizes: kernels use fixed sizes; where the channel count varies at run time the types below are
/// dynamic with a compile-time upper bound (kMaxChannels), so they live on the stack or inline in
/// their owner and never touch the heap.

#include <limits>

#include <Eigen/Core>
#include <Eigen/Dense>

namespace redlab {

/// Largest number of sensing channels a block may have.
inline constexpr int kMaxChannels = 16;

/// Standard gravity (m/s²).
inline constexpr double kGravity = 9.80665;

/// Angle conversions.
inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kTwoPi = 2.0 * kPi;
inline constexpr double kDegToRad = kPi / 180.0;
inline constexpr double kRadToDeg = 180.0 / kPi;
inline constexpr double kInf = std::numeric_limits<double>::infinity();

template <int N>
using Vec = Eigen::Matrix<double, N, 1>;
template <int R, int C>
using Mat = Eigen::Matrix<double, R, C>;

using Vec3 = Vec<3>;
using Mat3 = Mat<3, 3>;

/// A vector with one entry per channel (≤ kMaxChannels), heap-free.
using VecN = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxChannels, 1>;
/// Channel-by-channel matrix (e.g. a noise covariance R), heap-free.
using MatNN = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxChannels,
                            kMaxChannels>;
/// n×3 direction-cosine matrix: row i is the sensing axis n_i_inB, heap-free.
using MatN3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::ColMajor, kMaxChannels, 3>;
/// 3×n gain matrix mapping channel readings to block axes, heap-free.
using Mat3N = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::ColMajor, 3, kMaxChannels>;

}  // namespace redlab
