#include "redlab/estimators/no_redundancy.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include <Eigen/LU>
#include <Eigen/SVD>

namespace redlab::estimators {
namespace {

/// Condition numbers within this relative distance of the best so far count as a tie, which
/// goes to the earlier (lower-index) triad. Rounding in the SVD of a 3×3 is ~1e-15, so exact
/// geometric ties resolve by index and real differences in geometry are never hidden.
constexpr double kTieRelative = 1e-9;

Mat3 triad_rows(const MatN3& N, const ChannelTriad& t) {
  Mat3 L;
  for (int r = 0; r < 3; ++r) {
    L.row(r) = N.row(t[static_cast<std::size_t>(r)]);
  }
  return L;
}

bool triad_working(const ChannelTriad& t, ChannelMask mask) {
  return mask.test(t[0]) && mask.test(t[1]) && mask.test(t[2]);
}

}  // namespace

double triad_condition_number(const MatN3& N, const ChannelTriad& triad) {
  const Eigen::JacobiSVD<Mat3> svd(triad_rows(N, triad));
  const Vec3 s = svd.singularValues();
  if (!(s(2) > kObservabilityRcond * s(0))) {
    return std::numeric_limits<double>::infinity();
  }
  return s(0) / s(2);
}

std::optional<ChannelTriad> choose_triad(const MatN3& N, ChannelMask mask,
                                         const std::optional<ChannelTriad>& configured) {
  const int n = static_cast<int>(N.rows());
  if (configured && triad_working(*configured, mask) &&
      std::isfinite(triad_condition_number(N, *configured))) {
    return configured;
  }
  const WorkingChannels w = WorkingChannels::of(mask, n);
  std::optional<ChannelTriad> best;
  double best_cond = std::numeric_limits<double>::infinity();
  for (int a = 0; a < w.count; ++a) {
    for (int b = a + 1; b < w.count; ++b) {
      for (int c = b + 1; c < w.count; ++c) {
        const ChannelTriad t{w.index[static_cast<std::size_t>(a)],
                             w.index[static_cast<std::size_t>(b)],
                             w.index[static_cast<std::size_t>(c)]};
        const double cond = triad_condition_number(N, t);
        if (std::isfinite(cond) && (!best || cond < best_cond * (1.0 - kTieRelative))) {
          best = t;
          best_cond = cond;
        }
      }
    }
  }
  return best;
}

TriadSolution solve_triad(const MatN3& N, const MatNN& R, const ChannelTriad& triad) {
  const Eigen::PartialPivLU<Mat3> lu(triad_rows(N, triad));
  TriadSolution s;
  s.G = lu.solve(Mat3::Identity());
  Mat3 R3;
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      R3(a, b) = R(triad[static_cast<std::size_t>(a)], triad[static_cast<std::size_t>(b)]);
    }
  }
  const Mat3 P = s.G * R3 * s.G.transpose();
  s.P_inB = 0.5 * (P + P.transpose());
  return s;
}

NoRedundancy::NoRedundancy(const Block& block, const ChannelNoise& noise,
                           const NoRedundancyOptions& options)
    : N_(block.N()), R_(noise.R()), configured_(options.triad) {
  require_matching_noise(block, noise, "no-redundancy estimator");
  if (configured_) {
    std::sort(configured_->begin(), configured_->end());
    const ChannelTriad& t = *configured_;
    const int n = block.channel_count();
    for (int c : t) {
      if (c < 0 || c >= n) {
        throw std::invalid_argument("no-redundancy estimator: configured triad channel " +
                                    std::to_string(c) + " is outside 0.." + std::to_string(n - 1) +
                                    " of block '" + block.name() + "'");
      }
    }
    if (t[0] == t[1] || t[0] == t[2] || t[1] == t[2]) {
      throw std::invalid_argument("no-redundancy estimator: configured triad {" +
                                  std::to_string(t[0]) + "," + std::to_string(t[1]) + "," +
                                  std::to_string(t[2]) + "} repeats a channel");
    }
    if (!std::isfinite(triad_condition_number(N_, t))) {
      throw std::invalid_argument("no-redundancy estimator: configured triad {" +
                                  std::to_string(t[0]) + "," + std::to_string(t[1]) + "," +
                                  std::to_string(t[2]) + "} of block '" + block.name() +
                                  "' does not span 3D");
    }
  }
  set_mask(block.all_channels());
}

Status NoRedundancy::set_mask(ChannelMask mask) {
  const int n = static_cast<int>(N_.rows());
  const std::optional<ChannelTriad> t = choose_triad(N_, mask, configured_);
  if (!t) {
    triad_ = {-1, -1, -1};
    uses_configured_ = false;
    readout_.set_not_observable(n, WorkingChannels::of(mask, n));
    return Status::kNotObservable;
  }
  triad_ = *t;
  uses_configured_ = configured_.has_value() && *configured_ == *t;
  WorkingChannels w;
  w.count = 3;
  for (std::size_t j = 0; j < 3; ++j) {
    w.index[j] = triad_[j];
  }
  const TriadSolution s = solve_triad(N_, R_, triad_);
  readout_.configure(n, w, s.G, Vec3::Zero(), s.P_inB);
  return Status::kOk;
}

Status NoRedundancy::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  return readout_.apply(m, out);
}

}  // namespace redlab::estimators
