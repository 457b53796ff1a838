#pragma once
/// Parity space of a redundant block: the part of the channel readings that no specific force
/// can produce, whitened by the channel noise so that it is N(0, I) when nothing is wrong.
///
/// For the working channels w (n_w of them) with axes N_w (n_w×3) and noise covariance R_w
/// ((m/s²)²), let L be the Cholesky factor of R_w (R_w = L·Lᵀ). The whitened readings are
/// ỹ = L⁻¹·y_w and the whitened geometry Ñ = L⁻¹·N_w. The parity matrix V ((n_w−3)×n_w) spans
/// the left null space of Ñ with orthonormal rows: V·Ñ = 0, V·Vᵀ = I (it is taken from the full
/// SVD of Ñ). The parity vector p = V·ỹ = T·y_w (T = V·L⁻¹) does not depend on the specific
/// force and is N(0, I_{n_w−3}) without a fault. A bias b (m/s²) on channel j moves p by
/// b·T·e_j, the channel's fault signature; a sensor's signature subspace is spanned by the
/// signatures of its working channels (2-dimensional for a dual-axis sensor).
///
/// Units: readings in m/s², R in (m/s²)², p dimensionless (units of noise sigma).
/// Storage is fixed-capacity (kMaxChannels), so rebuild() and project() never allocate; the
/// throwing constructor and capability() are for set-up code.

#include <array>
#include <limits>
#include <span>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// What the parity space of a set of working channels can do about one further failure.
struct FdiCapability {
  /// Working channels − 3 (0 when exactly 3); −1 if the working axes are not observable.
  int parity_dim{-1};
  /// The working axes have rank 3.
  bool observable{false};
  /// A further failure of any remaining sensor, with any bias on its channels, moves the parity
  /// vector (is detectable). False when parity_dim ≤ 0.
  bool detectable{false};
  /// ... and no such failure can be mistaken for a failure of another remaining sensor: the
  /// signature subspaces of every two sensors meet only at 0 (isolable).
  bool isolable{false};
  /// Per channel of the block: minimum detectable bias, in units of that channel's sigma
  /// (√R_ii), for the per-sample chi-square test on ‖p‖² with the given false-alarm and
  /// missed-detection probabilities. NaN for channels outside the working mask (and for every
  /// channel when parity_dim ≤ 0), +inf for a working channel whose bias is invisible.
  std::vector<double> mdb_inSigma;
  /// Largest mdb_inSigma over working channels (+inf if some channel fault is invisible, NaN
  /// when parity_dim ≤ 0).
  double worst_mdb_inSigma{std::numeric_limits<double>::quiet_NaN()};
  /// Largest cosine of the smallest principal angle between the signature subspaces of two
  /// remaining sensors (1 = some faults of two sensors look alike; 0 = orthogonal signatures).
  /// NaN when fewer than two sensors have a visible signature.
  double max_signature_cosine{std::numeric_limits<double>::quiet_NaN()};
};

/// What the detector can do with the current geometry; see FdiCapability.
enum class FdiMode {
  kDetectAndIsolate,  ///< any single further sensor failure is detected and isolated
  kDetectOnly,        ///< every failure is detected, but some cannot be told apart
  kNone,              ///< not observable, no parity space, or some failure would be invisible
};

/// Mode implied by a capability.
FdiMode fdi_mode(const FdiCapability& cap);

/// Relative tolerances used to decide rank, detectability and isolability.
struct ParityTolerances {
  /// Singular values of Ñ below this times the largest count as zero (rank test).
  double rank = 1e-9;
  /// A signature subspace direction whose gain is below this (units of p per sigma of bias)
  /// counts as invisible.
  double detect = 1e-6;
  /// Two sensors are indistinguishable if their principal-angle cosine exceeds 1 − this.
  double isolate = 1e-6;
};

/// The parity space for one working mask.
class ParitySpace {
 public:
  /// An empty space: no working channels, not observable.
  ParitySpace() = default;
  /// Builds the space for `working`. `R` is the full n×n channel noise covariance of the block
  /// ((m/s²)²); only the working submatrix is used. Throws std::invalid_argument naming the
  /// offending size or channel if R does not match the block, is not symmetric, or its working
  /// part is not positive definite, or if `working` names channels the block does not have.
  ParitySpace(const Block& block, ChannelMask working, const MatNN& R,
              const ParityTolerances& tol = {});

  /// Rebuilds in place for another mask of the same block, without allocating or throwing.
  /// Returns false (and leaves an empty, unobservable space) if the working part of R is not
  /// positive definite; R must otherwise satisfy the constructor's preconditions.
  bool rebuild(const Block& block, ChannelMask working, const MatNN& R) noexcept;

  ChannelMask mask() const { return mask_; }
  /// Number of working channels.
  int working_count() const { return nw_; }
  /// Dimension of the parity vector: working − 3 when observable, else 0.
  int dim() const { return dim_; }
  bool observable() const { return observable_; }
  /// Working channel indices, ascending; slot i of every per-working-channel quantity.
  std::span<const int> channels() const { return {channels_.data(), static_cast<std::size_t>(nw_)}; }
  /// Slot of a block channel among the working ones, or −1.
  int slot_of(int channel) const { return slot_[static_cast<std::size_t>(channel)]; }

  /// Parity matrix V (dim × working_count) acting on whitened working readings.
  const MatNN& V() const { return V_; }
  /// Whitened geometry Ñ = L⁻¹·N_w (working_count × 3).
  const MatN3& N_white() const { return N_white_; }
  /// T = V·L⁻¹ (dim × working_count; units of p per m/s²): p = T·y_w.
  const MatNN& T() const { return T_; }
  /// Unit fault directions (dim × working_count): column i is T's column i normalised, or zero
  /// when that channel's bias is invisible.
  const MatNN& unit_signatures() const { return U_; }
  /// Gain of a 1-sigma bias on working slot i: σ_i·‖T e_i‖ (0 when invisible).
  double signature_gain(int slot) const { return gain_(slot); }

  /// p = T·y_w, picking the working entries from the full reading vector y (m/s², one entry per
  /// block channel). p is resized to dim() within its fixed capacity. Never allocates.
  void project(const VecN& y, VecN& p) const;

  /// Number of sensors with at least one working channel.
  int sensor_count() const { return ns_; }
  /// Block index of the i-th remaining sensor.
  int sensor(int i) const { return sensor_ids_[static_cast<std::size_t>(i)]; }
  /// Orthonormal basis (dim × k, k ≤ 2; 0 columns if the sensor is invisible) of the signature
  /// subspace of the i-th remaining sensor.
  MatNN::ConstColsBlockXpr signature_basis(int i) const {
    const auto k = static_cast<std::size_t>(i);
    return basis_.middleCols(basis_offset_[k], basis_offset_[k + 1] - basis_offset_[k]);
  }
  /// Every remaining sensor's basis side by side (dim × signature_columns()): sensor i's is the
  /// signature_rank(i) columns from signature_offset(i).
  MatNN::ConstColsBlockXpr signature_bases() const { return basis_.leftCols(basis_offset_[static_cast<std::size_t>(ns_)]); }
  int signature_columns() const { return basis_offset_[static_cast<std::size_t>(ns_)]; }
  int signature_offset(int i) const { return basis_offset_[static_cast<std::size_t>(i)]; }
  /// Dimension of sensor i's signature subspace (rank found).
  int signature_rank(int i) const {
    const auto k = static_cast<std::size_t>(i);
    return basis_offset_[k + 1] - basis_offset_[k];
  }

  /// Every remaining sensor's faults move p (false when dim() == 0).
  bool detectable() const { return detectable_; }
  /// Every two remaining sensors' signature subspaces meet only at 0.
  bool isolable() const { return isolable_; }
  /// See FdiCapability::max_signature_cosine.
  double max_signature_cosine() const { return max_cosine_; }
  FdiMode mode() const;

  /// Detect / isolate / MDB for one further failure (see FdiCapability). Allocates.
  FdiCapability capability(double p_fa, double p_md) const;

 private:
  void clear() noexcept;

  ChannelMask mask_{};
  int block_channels_{0};
  int nw_{0};
  int dim_{0};
  bool observable_{false};
  bool detectable_{false};
  bool isolable_{false};
  double max_cosine_{std::numeric_limits<double>::quiet_NaN()};
  std::array<int, kMaxChannels> channels_{};
  std::array<int, kMaxChannels> slot_{};
  MatNN V_;
  MatN3 N_white_;
  MatNN T_;
  MatNN U_;
  VecN gain_;
  int ns_{0};
  std::array<int, kMaxChannels> sensor_ids_{};
  std::array<int, kMaxChannels + 1> basis_offset_{};
  MatNN basis_;
  ParityTolerances tol_{};
};

/// Capability of the parity-space test for `working` channels of `block` with channel noise
/// covariance R (full n×n, (m/s²)²; only the working submatrix is used), per-sample chi-square
/// test on ‖p‖² with false-alarm probability p_fa and missed-detection probability p_md.
/// Throws std::invalid_argument like ParitySpace, or naming p_fa / p_md outside (0, 1).
FdiCapability fdi_capability(const Block& block, ChannelMask working, const MatNN& R, double p_fa,
                             double p_md);

}  // namespace redlab::estimators
