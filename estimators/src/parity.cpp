#include "redlab/estimators/parity.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <stdexcept>
#include <string>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::estimators {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
/// Relative asymmetry of R tolerated as rounding (R from a fit or a file).
constexpr double kSymmetryTolerance = 1e-9;

/// At most 2×2: the cross-Gram matrix of two sensors' signature bases.
using Mat22Max = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, 2, 2>;
/// dim × (≤2): one sensor's signature columns.
using MatN2Max = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxChannels, 2>;

/// Largest singular value of a matrix of at most 2×2, from the eigenvalues of MᵀM.
double largest_singular_value(const Mat22Max& M) {
  if (M.size() == 0) {
    return 0.0;
  }
  const Mat22Max G = M.transpose() * M;
  if (G.rows() == 1) {
    return std::sqrt(std::max(G(0, 0), 0.0));
  }
  const double half_trace = 0.5 * (G(0, 0) + G(1, 1));
  const double half_diff = 0.5 * (G(0, 0) - G(1, 1));
  const double lambda_max = half_trace + std::sqrt(half_diff * half_diff + G(0, 1) * G(1, 0));
  return std::sqrt(std::max(lambda_max, 0.0));
}

std::string mask_text(const Block& block, ChannelMask mask) {
  std::string text = "{";
  bool first = true;
  for (int c = 0; c < block.channel_count(); ++c) {
    if (mask.test(c)) {
      text += (first ? "" : ", ") + block.channel_label(c);
      first = false;
    }
  }
  return text + "}";
}

}  // namespace

FdiMode fdi_mode(const FdiCapability& cap) {
  if (!cap.observable || cap.parity_dim <= 0 || !cap.detectable) {
    return FdiMode::kNone;
  }
  return cap.isolable ? FdiMode::kDetectAndIsolate : FdiMode::kDetectOnly;
}

ParitySpace::ParitySpace(const Block& block, ChannelMask working, const MatNN& R,
                         const ParityTolerances& tol)
    : tol_(tol) {
  const int n = block.channel_count();
  if (R.rows() != n || R.cols() != n) {
    throw std::invalid_argument("noise covariance R is " + std::to_string(R.rows()) + "x" +
                                std::to_string(R.cols()) + " but block '" + block.name() +
                                "' has " + std::to_string(n) + " channels");
  }
  if (working.minus(block.all_channels()).count() != 0) {
    throw std::invalid_argument("working mask names channel " +
                                std::to_string(std::countr_zero(working.minus(block.all_channels()).bits())) +
                                ", beyond the " + std::to_string(n) +
                                " of block '" + block.name() + "'");
  }
  const double scale = R.cwiseAbs().maxCoeff();
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < i; ++j) {
      if (std::abs(R(i, j) - R(j, i)) > kSymmetryTolerance * scale) {
        throw std::invalid_argument("noise covariance R is not symmetric: R(" + std::to_string(i) +
                                    "," + std::to_string(j) + ") = " + number_text(R(i, j)) +
                                    " but R(" + std::to_string(j) + "," + std::to_string(i) +
                                    ") = " + number_text(R(j, i)));
      }
    }
  }
  if (!rebuild(block, working, R)) {
    throw std::invalid_argument("noise covariance R restricted to the working channels " +
                                mask_text(block, working) + " of block '" + block.name() +
                                "' is not positive definite");
  }
}

void ParitySpace::clear() noexcept {
  mask_ = ChannelMask{};
  nw_ = 0;
  dim_ = 0;
  ns_ = 0;
  observable_ = false;
  detectable_ = false;
  isolable_ = false;
  max_cosine_ = kNaN;
  slot_.fill(-1);
  basis_offset_.fill(0);
  V_.resize(0, 0);
  N_white_.resize(0, 3);
  T_.resize(0, 0);
  U_.resize(0, 0);
  gain_.resize(0);
  basis_.resize(0, 0);
}

bool ParitySpace::rebuild(const Block& block, ChannelMask working, const MatNN& R) noexcept {
  clear();
  block_channels_ = block.channel_count();
  working = working & block.all_channels();
  for (int c = 0; c < block_channels_; ++c) {
    if (working.test(c)) {
      slot_[static_cast<std::size_t>(c)] = nw_;
      channels_[static_cast<std::size_t>(nw_)] = c;
      ++nw_;
    }
  }
  if (nw_ == 0) {
    return true;
  }

  MatNN R_w(nw_, nw_);
  MatN3 N_w(nw_, 3);
  for (int i = 0; i < nw_; ++i) {
    const int ci = channels_[static_cast<std::size_t>(i)];
    N_w.row(i) = block.axis_inB(ci).transpose();
    for (int j = 0; j < nw_; ++j) {
      R_w(i, j) = R(ci, channels_[static_cast<std::size_t>(j)]);
    }
  }
  const Eigen::LLT<MatNN> llt(R_w);
  if (llt.info() != Eigen::Success) {
    clear();
    return false;
  }
  mask_ = working;
  N_white_ = N_w;
  llt.matrixL().solveInPlace(N_white_);

  // Sensors that keep at least one working channel.
  for (int s = 0; s < block.sensor_count(); ++s) {
    bool any = false;
    for (int c : block.sensor(s).channels) {
      any = any || working.test(c);
    }
    if (any) {
      sensor_ids_[static_cast<std::size_t>(ns_)] = s;
      ++ns_;
    }
  }

  if (nw_ < 3) {
    return true;
  }
  const Eigen::JacobiSVD<MatN3> svd(N_white_, Eigen::ComputeFullU);
  const Vec3 sv = svd.singularValues();
  observable_ = sv(2) > tol_.rank * sv(0);
  if (!observable_) {
    return true;
  }
  dim_ = nw_ - 3;
  if (dim_ == 0) {
    return true;
  }
  V_ = svd.matrixU().rightCols(dim_).transpose();
  // T = V·L⁻¹, i.e. Tᵀ = L⁻ᵀ·Vᵀ: one triangular solve with Lᵀ.
  MatNN T_t = V_.transpose();
  llt.matrixU().solveInPlace(T_t);
  T_ = T_t.transpose();

  U_.setZero(dim_, nw_);
  gain_.setZero(nw_);
  detectable_ = true;
  for (int i = 0; i < nw_; ++i) {
    const double norm = T_.col(i).norm();
    const double sigma = std::sqrt(R_w(i, i));
    if (norm * sigma > tol_.detect) {
      U_.col(i) = T_.col(i) / norm;
      gain_(i) = norm * sigma;
    } else {
      detectable_ = false;
    }
  }

  // Orthonormal basis of each sensor's signature subspace: the left singular vectors of its
  // sigma-scaled signature columns with non-negligible singular values.
  basis_.setZero(dim_, nw_);
  int col = 0;
  for (int k = 0; k < ns_; ++k) {
    basis_offset_[static_cast<std::size_t>(k)] = col;
    const Sensor& sensor = block.sensor(sensor_ids_[static_cast<std::size_t>(k)]);
    MatN2Max M(dim_, 0);
    for (int c : sensor.channels) {
      const int slot = slot_[static_cast<std::size_t>(c)];
      if (slot >= 0) {
        M.conservativeResize(Eigen::NoChange, M.cols() + 1);
        M.col(M.cols() - 1) = T_.col(slot) * std::sqrt(R_w(slot, slot));
      }
    }
    if (M.cols() == 1) {
      const double norm = M.col(0).norm();
      if (norm > tol_.detect) {
        basis_.col(col++) = M.col(0) / norm;
      }
    } else {
      // min(dim, 2) singular values: a one-dimensional parity space has only one.
      const Eigen::JacobiSVD<MatN2Max> msvd(M, Eigen::ComputeThinU);
      for (Eigen::Index j = 0; j < msvd.singularValues().size(); ++j) {
        if (msvd.singularValues()(j) > tol_.detect) {
          basis_.col(col++) = msvd.matrixU().col(j);
        }
      }
    }
  }
  basis_offset_[static_cast<std::size_t>(ns_)] = col;

  // Isolability: the smallest principal angle between every two signature subspaces.
  double max_cos = ns_ >= 2 ? 0.0 : kNaN;
  bool all_visible = true;
  for (int i = 0; i < ns_; ++i) {
    all_visible = all_visible && signature_rank(i) > 0;
    for (int j = 0; j < i; ++j) {
      if (signature_rank(i) == 0 || signature_rank(j) == 0) {
        continue;
      }
      const Mat22Max C = signature_basis(i).transpose() * signature_basis(j);
      max_cos = std::max(max_cos, largest_singular_value(C));
    }
  }
  max_cosine_ = max_cos;
  isolable_ = detectable_ && all_visible && !(max_cos > 1.0 - tol_.isolate);
  return true;
}

void ParitySpace::project(const VecN& y, VecN& p) const {
  VecN y_w(nw_);
  for (int i = 0; i < nw_; ++i) {
    y_w(i) = y(channels_[static_cast<std::size_t>(i)]);
  }
  p.resize(dim_);
  if (dim_ > 0) {
    p.noalias() = T_ * y_w;
  }
}

FdiMode ParitySpace::mode() const {
  if (!observable_ || dim_ <= 0 || !detectable_) {
    return FdiMode::kNone;
  }
  return isolable_ ? FdiMode::kDetectAndIsolate : FdiMode::kDetectOnly;
}

FdiCapability ParitySpace::capability(double p_fa, double p_md) const {
  FdiCapability cap;
  cap.observable = observable_;
  cap.parity_dim = observable_ ? dim_ : -1;
  cap.detectable = detectable_;
  cap.isolable = isolable_;
  cap.max_signature_cosine = max_cosine_;
  cap.mdb_inSigma.assign(static_cast<std::size_t>(block_channels_), kNaN);
  if (dim_ <= 0) {
    return cap;
  }
  const double lambda = stats::detectable_noncentrality(p_fa, p_md, static_cast<double>(dim_));
  double worst = 0.0;
  for (int i = 0; i < nw_; ++i) {
    const double mdb = gain_(i) > 0.0 ? std::sqrt(lambda) / gain_(i) : kInf;
    cap.mdb_inSigma[static_cast<std::size_t>(channels_[static_cast<std::size_t>(i)])] = mdb;
    worst = std::max(worst, mdb);
  }
  cap.worst_mdb_inSigma = worst;
  return cap;
}

FdiCapability fdi_capability(const Block& block, ChannelMask working, const MatNN& R, double p_fa,
                             double p_md) {
  if (!(p_fa > 0.0 && p_fa < 1.0)) {
    throw std::invalid_argument("false-alarm probability p_fa = " + number_text(p_fa) +
                                " is outside (0, 1)");
  }
  if (!(p_md > 0.0 && p_md < 1.0)) {
    throw std::invalid_argument("missed-detection probability p_md = " + number_text(p_md) +
                                " is outside (0, 1)");
  }
  return ParitySpace(block, working, R).capability(p_fa, p_md);
}

}  // namespace redlab::estimators
