#include "redlab/estimators/linear_estimation.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/SVD>

namespace redlab::estimators {
namespace {

/// Relative tolerance on |R(i,j) − R(j,i)| against the largest |R| entry.
constexpr double kSymmetryTolerance = 1e-12;

void require_channel_count(int n, std::string_view what) {
  if (n < 1 || n > kMaxChannels) {
    throw std::invalid_argument(std::string(what) + ": channel count " + std::to_string(n) +
                                " is outside 1.." + std::to_string(kMaxChannels));
  }
}

}  // namespace

ChannelNoise ChannelNoise::white(int channel_count, double variance_m2ps4) {
  require_channel_count(channel_count, "white channel noise");
  if (!std::isfinite(variance_m2ps4) || variance_m2ps4 <= 0.0) {
    throw std::invalid_argument("white channel noise: variance " + number_text(variance_m2ps4) +
                                " (m/s²)² must be finite and > 0");
  }
  MatNN R = MatNN::Identity(channel_count, channel_count) * variance_m2ps4;
  return ChannelNoise(R);
}

ChannelNoise ChannelNoise::independent(const VecN& variances_m2ps4) {
  const int n = static_cast<int>(variances_m2ps4.size());
  require_channel_count(n, "independent channel noise");
  for (int i = 0; i < n; ++i) {
    const double v = variances_m2ps4(i);
    if (!std::isfinite(v) || v <= 0.0) {
      throw std::invalid_argument("independent channel noise: variance of channel " +
                                  std::to_string(i) + " is " + number_text(v) +
                                  " (m/s²)²; it must be finite and > 0");
    }
  }
  MatNN R = variances_m2ps4.asDiagonal();
  return ChannelNoise(R);
}

ChannelNoise ChannelNoise::correlated(const MatNN& R_m2ps4) {
  const int n = static_cast<int>(R_m2ps4.rows());
  if (R_m2ps4.cols() != n) {
    throw std::invalid_argument("channel noise covariance is " + std::to_string(n) + "×" +
                                std::to_string(R_m2ps4.cols()) + "; it must be square");
  }
  require_channel_count(n, "channel noise covariance");
  if (!R_m2ps4.allFinite()) {
    throw std::invalid_argument("channel noise covariance has a non-finite entry");
  }
  const double scale = R_m2ps4.cwiseAbs().maxCoeff();
  for (int i = 0; i < n; ++i) {
    for (int j = i + 1; j < n; ++j) {
      const double asym = std::abs(R_m2ps4(i, j) - R_m2ps4(j, i));
      if (asym > kSymmetryTolerance * scale) {
        throw std::invalid_argument("channel noise covariance is not symmetric: R(" +
                                    std::to_string(i) + "," + std::to_string(j) + ") = " +
                                    number_text(R_m2ps4(i, j)) + " but R(" + std::to_string(j) +
                                    "," + std::to_string(i) + ") = " +
                                    number_text(R_m2ps4(j, i)));
      }
    }
  }
  const MatNN R_sym = 0.5 * (R_m2ps4 + R_m2ps4.transpose());
  const Eigen::LLT<MatNN> llt(R_sym);
  if (llt.info() != Eigen::Success) {
    throw std::invalid_argument("channel noise covariance is not positive definite (Cholesky "
                                "factorisation failed); smallest diagonal entry " +
                                number_text(R_sym.diagonal().minCoeff()) + " (m/s²)²");
  }
  return ChannelNoise(R_sym);
}

void require_matching_noise(const Block& block, const ChannelNoise& noise, std::string_view who) {
  if (noise.channel_count() != block.channel_count()) {
    throw std::invalid_argument(std::string(who) + ": channel noise covariance is " +
                                std::to_string(noise.channel_count()) + "×" +
                                std::to_string(noise.channel_count()) + " but block '" +
                                block.name() + "' has " + std::to_string(block.channel_count()) +
                                " channels");
  }
}

WorkingChannels WorkingChannels::of(ChannelMask mask, int channel_count) {
  WorkingChannels w;
  const int n = std::min(channel_count, kMaxChannels);
  for (int i = 0; i < n; ++i) {
    if (mask.test(i)) {
      w.index[static_cast<std::size_t>(w.count)] = i;
      ++w.count;
    }
  }
  return w;
}

ChannelMask WorkingChannels::mask() const {
  ChannelMask m;
  for (int j = 0; j < count; ++j) {
    m.set(index[static_cast<std::size_t>(j)]);
  }
  return m;
}

MatN3 select_rows(const MatN3& N, const WorkingChannels& w) {
  MatN3 N_w(w.count, 3);
  for (int j = 0; j < w.count; ++j) {
    N_w.row(j) = N.row(w.index[static_cast<std::size_t>(j)]);
  }
  return N_w;
}

MatNN select_block(const MatNN& R, const WorkingChannels& w) {
  MatNN R_w(w.count, w.count);
  for (int a = 0; a < w.count; ++a) {
    for (int b = 0; b < w.count; ++b) {
      R_w(a, b) = R(w.index[static_cast<std::size_t>(a)], w.index[static_cast<std::size_t>(b)]);
    }
  }
  return R_w;
}

double reciprocal_condition(const MatN3& N_w) {
  if (N_w.rows() < 3) {
    return 0.0;
  }
  const Eigen::JacobiSVD<MatN3> svd(N_w);
  const Vec3 s = svd.singularValues();
  if (!(s(0) > 0.0)) {
    return 0.0;
  }
  return s(2) / s(0);
}

bool spans_3d(const MatN3& N_w) { return reciprocal_condition(N_w) > kObservabilityRcond; }

InformationTerms information_terms(const MatN3& N_w, const MatNN& R_w) {
  const Eigen::LLT<MatNN> llt_R(R_w);
  const MatN3 Rinv_N = llt_R.solve(N_w);  // R_w⁻¹ N_w
  InformationTerms t;
  t.H = Rinv_N.transpose();
  t.F.noalias() = N_w.transpose() * Rinv_N;
  t.F = 0.5 * (t.F + t.F.transpose()).eval();
  return t;
}

Mat3 propagate_covariance(const Mat3N& G, const MatNN& R_w) {
  const Mat3N GR = G * R_w;
  Mat3 P;
  P.noalias() = GR * G.transpose();
  return 0.5 * (P + P.transpose());
}

bool gather_working(const VecN& y, const WorkingChannels& w, VecN& y_w) {
  y_w.resize(w.count);
  for (int j = 0; j < w.count; ++j) {
    const double v = y(w.index[static_cast<std::size_t>(j)]);
    if (!std::isfinite(v)) {
      return false;
    }
    y_w(j) = v;
  }
  return true;
}

void LinearReadout::configure(int channel_count, const WorkingChannels& w, const Mat3N& G,
                              const Vec3& c, const Mat3& P_inB) {
  channel_count_ = channel_count;
  channels_ = w;
  G_ = G;
  c_ = c;
  P_inB_ = P_inB;
  observable_ = true;
}

void LinearReadout::set_not_observable(int channel_count, const WorkingChannels& w) {
  channel_count_ = channel_count;
  channels_ = w;
  G_.setZero(3, 0);
  c_.setZero();
  P_inB_.setZero();
  observable_ = false;
}

Status LinearReadout::apply(const Measurement& m, Estimate& out) const {
  out.valid = false;
  out.has_covariance = false;
  if (m.y.size() != channel_count_) {
    return Status::kBadInput;
  }
  if (!observable_) {
    return Status::kNotObservable;
  }
  Vec3 f = c_;
  for (int j = 0; j < channels_.count; ++j) {
    const double v = m.y(channels_.index[static_cast<std::size_t>(j)]);
    if (!std::isfinite(v)) {
      return Status::kBadInput;
    }
    f.noalias() += G_.col(j) * v;
  }
  out.f_inB = f;
  out.P_inB = P_inB_;
  out.has_covariance = true;
  out.valid = true;
  return Status::kOk;
}

}  // namespace redlab::estimators
