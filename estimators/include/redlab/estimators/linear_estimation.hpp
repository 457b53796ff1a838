#pragma once
/// Pieces shared by the estimators of the method (no-redundancy, least squares, maximum
/// likelihood, Bayesian, Kalman): the channel noise model, the selection of working channels,
/// the observability test, the information-form terms of a weighted linear model and the
/// per-sample affine read-out f_inB = G·y_w + c.
///
/// Set-up functions (everything except gather_working() and LinearReadout::apply()) may allocate
/// and run when the channel mask changes. gather_working() and LinearReadout::apply() never
/// allocate and never throw.
/// Units: readings in m/s², covariances in (m/s²)², N and M dimensionless (direction cosines).

#include <array>
#include <string>
#include <string_view>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// Smallest σ_min/σ_max of the working rows of N for which they count as spanning 3D. The
/// default rank tolerance of block validation; below it the estimators report kNotObservable
/// rather than emit numbers from a (numerically) singular matrix.
inline constexpr double kObservabilityRcond = 1e-9;

/// Measurement noise of a block's channels: zero-mean, with covariance R ((m/s²)²), n×n,
/// symmetric positive definite. Built only through the factories, which validate.
class ChannelNoise {
 public:
  /// Independent channels of equal variance: R = D·I. Throws std::invalid_argument unless
  /// 1 ≤ channel_count ≤ kMaxChannels and D is finite and > 0.
  static ChannelNoise white(int channel_count, double variance_m2ps4);
  /// Independent channels: R = diag(variances). Throws std::invalid_argument naming the first
  /// variance that is not finite and > 0.
  static ChannelNoise independent(const VecN& variances_m2ps4);
  /// A full covariance. Throws std::invalid_argument naming the entry that breaks symmetry
  /// (relative tolerance 1e-12 of the largest entry) or saying it is not positive definite.
  static ChannelNoise correlated(const MatNN& R_m2ps4);

  /// Channel noise covariance R ((m/s²)²).
  const MatNN& R() const { return R_; }
  int channel_count() const { return static_cast<int>(R_.rows()); }

 private:
  explicit ChannelNoise(const MatNN& R_m2ps4) : R_(R_m2ps4) {}
  MatNN R_;
};


/// Throws std::invalid_argument naming `who` when the noise model does not have one entry per
/// channel of the block.
void require_matching_noise(const Block& block, const ChannelNoise& noise, std::string_view who);

/// The working channels of a mask, in increasing channel order.
struct WorkingChannels {
  std::array<int, kMaxChannels> index{};  ///< channel numbers, first `count` entries valid
  int count{0};

  /// Channels set in `mask` among 0..channel_count−1 (bits beyond the block are ignored).
  static WorkingChannels of(ChannelMask mask, int channel_count);
  /// The same set as a mask.
  ChannelMask mask() const;
};

/// Rows of N (n×3) for the working channels, in their order.
MatN3 select_rows(const MatN3& N, const WorkingChannels& w);
/// The block of R for the working channels (rows and columns), in their order.
MatNN select_block(const MatNN& R, const WorkingChannels& w);

/// σ_min/σ_max of an m×3 matrix (0 when m < 3 or the matrix is zero).
double reciprocal_condition(const MatN3& N_w);
/// True when the rows span 3D: reciprocal_condition() > kObservabilityRcond.
bool spans_3d(const MatN3& N_w);

/// Information-form terms of the linear model y_w = N_w·f + v, v ~ (0, R_w):
/// H = N_wᵀR_w⁻¹ (3×m, (m/s²)⁻²) and F = N_wᵀR_w⁻¹N_w (3×3, (m/s²)⁻²), formed by one Cholesky
/// factorisation of R_w and a solve (R_w is never inverted).
struct InformationTerms {
  Mat3N H;
  Mat3 F;
};
InformationTerms information_terms(const MatN3& N_w, const MatNN& R_w);

/// Covariance G·R_w·Gᵀ ((m/s²)²) of the linear estimate G·y_w when y_w has noise covariance R_w.
Mat3 propagate_covariance(const Mat3N& G, const MatNN& R_w);

/// Copies the readings of the working channels into y_w (resized to w.count, within its fixed
/// capacity). Returns false, leaving y_w partly written, if one of them is not finite.
/// Never allocates.
bool gather_working(const VecN& y, const WorkingChannels& w, VecN& y_w);

/// The per-sample part of an affine estimator f_inB = G·y_w + c with a covariance fixed per mask.
/// Holds everything update() needs so that it is a gather and one 3×m product.
class LinearReadout {
 public:
  /// Configures for `w` with gain G (3×w.count), offset c (m/s²) and the covariance P_inB to
  /// report ((m/s²)²). `channel_count` is the block's, the size every Measurement must have.
  void configure(int channel_count, const WorkingChannels& w, const Mat3N& G, const Vec3& c,
                 const Mat3& P_inB);
  /// Marks the current mask as not observable: apply() then returns kNotObservable.
  void set_not_observable(int channel_count, const WorkingChannels& w);

  /// Estimate from one sample. On kOk fills all of `out`. On any other status sets
  /// out.valid = out.has_covariance = false and leaves out.f_inB and out.P_inB as they were,
  /// so nothing computed from a singular matrix or a bad reading escapes. Never allocates.
  Status apply(const Measurement& m, Estimate& out) const;

  bool observable() const { return observable_; }
  const WorkingChannels& channels() const { return channels_; }
  /// Gain (3×m) mapping working-channel readings to f_inB.
  const Mat3N& gain() const { return G_; }
  /// Offset of the affine map (m/s²); zero for the purely linear estimators.
  const Vec3& offset() const { return c_; }
  /// Error covariance reported with every estimate ((m/s²)²).
  const Mat3& covariance() const { return P_inB_; }

 private:
  int channel_count_{0};
  WorkingChannels channels_;
  Mat3N G_ = Mat3N::Zero(3, 0);
  Vec3 c_ = Vec3::Zero();
  Mat3 P_inB_ = Mat3::Zero();
  bool observable_{false};
};

}  // namespace redlab::estimators
