#pragma once
/// The interface every estimator of the specific-force vector shares.
///
/// Lifecycle: construct with the block (and options) → set_mask() (may allocate; call again
/// whenever the set of working channels changes) → reset() → update() once per sample.
/// Real-time rules: update() never allocates, never throws and returns a Status; set_mask() and
/// reset() are the only places where work proportional to a re-factorisation happens.
/// Threading: an estimator object is used by one thread at a time.
/// Units: readings in m/s², dt in s, estimates in m/s² in block axes, covariances in (m/s²)².

#include <string_view>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// What an update did; the caller's reaction is fixed per value.
enum class Status {
  kOk,             ///< estimate valid; use it
  kNotObservable,  ///< working channels do not span 3 axes; estimate invalid, keep last good one
  kNotReady,       ///< estimator not configured for this mask (e.g. net not trained); skip it
  kBadInput,       ///< a reading is not finite or the size is wrong; estimate invalid, count it
};

/// Text for a Status, for logs and dashboards.
std::string_view to_string(Status s);

/// One sample of calibrated readings.
struct Measurement {
  VecN y;            ///< reading of every channel (m/s²); entries of masked-out channels ignored
  ChannelMask mask;  ///< channels that are working at this sample
};

/// An estimate of specific force in block axes.
struct Estimate {
  Vec3 f_inB = Vec3::Zero();  ///< specific force in block axes (m/s²)
  Mat3 P_inB = Mat3::Zero();  ///< error covariance of f_inB ((m/s²)²), when has_covariance
  bool has_covariance{false};
  bool valid{false};
};

class Estimator {
 public:
  virtual ~Estimator() = default;
  Estimator() = default;
  Estimator(const Estimator&) = default;
  Estimator& operator=(const Estimator&) = default;
  Estimator(Estimator&&) = default;
  Estimator& operator=(Estimator&&) = default;

  /// Short stable identifier: "no-redundancy", "least-squares", "max-likelihood", "bayesian",
  /// "kalman", "neural-net".
  virtual std::string_view name() const = 0;
  /// Selects the working channels. May allocate. Returns kNotObservable if they do not span 3D.
  virtual Status set_mask(ChannelMask mask) = 0;
  /// Forgets any state (filters restart from their prior).
  virtual void reset() = 0;
  /// Processes one sample taken dt_s seconds after the previous one. Never allocates.
  /// A measurement whose mask differs from the configured one is handled by the caller calling
  /// set_mask() first; update() uses the configured mask and ignores m.mask.
  virtual Status update(const Measurement& m, double dt_s, Estimate& out) = 0;
};

}  // namespace redlab::estimators
