#include "redlab/estimators/bayesian.hpp"

#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>

namespace redlab::estimators {
namespace {

/// Relative tolerance on |C(i,j) − C(j,i)| against the largest |C| entry.
constexpr double kPriorSymmetryTolerance = 1e-12;

/// Bayesian gain K = (C⁻¹ + F)⁻¹H and (C⁻¹ + F)⁻¹, through C = L_C·L_Cᵀ.
struct BayesGain {
  Mat3N K;
  Mat3 P_inB;
};

BayesGain bayes_gain(const Mat3& C, const InformationTerms& t) {
  const Eigen::LLT<Mat3> llt_C(C);
  const Mat3 L = llt_C.matrixL();
  const Mat3 S = Mat3::Identity() + L.transpose() * t.F * L;
  const Eigen::LLT<Mat3> llt_S(S);
  BayesGain g;
  const Mat3 P = L * llt_S.solve(L.transpose());
  g.P_inB = 0.5 * (P + P.transpose());
  g.K.noalias() = g.P_inB * t.H;
  return g;
}

}  // namespace

Bayesian::Bayesian(const Block& block, const ChannelNoise& noise, const BayesianOptions& options)
    : N_(block.N()), R_(noise.R()), external_(options.prior),
      configured_triad_(options.prior_triad) {
  require_matching_noise(block, noise, "bayesian estimator");
  if (external_) {
    const Mat3& C = external_->C_inB;
    if (!external_->psi_inB.allFinite() || !C.allFinite()) {
      throw std::invalid_argument("bayesian estimator: the prior has a non-finite entry");
    }
    const double scale = C.cwiseAbs().maxCoeff();
    if ((C - C.transpose()).cwiseAbs().maxCoeff() > kPriorSymmetryTolerance * scale) {
      throw std::invalid_argument("bayesian estimator: prior covariance C is not symmetric");
    }
    external_->C_inB = 0.5 * (C + C.transpose());
    if (Eigen::LLT<Mat3>(external_->C_inB).info() != Eigen::Success) {
      throw std::invalid_argument(
          "bayesian estimator: prior covariance C is not positive definite (smallest diagonal "
          "entry " + number_text(external_->C_inB.diagonal().minCoeff()) + " (m/s²)²)");
    }
  } else if (configured_triad_) {
    // Reuse the no-redundancy estimator's validation of a configured triad.
    NoRedundancyOptions nr;
    nr.triad = configured_triad_;
    const NoRedundancy check(block, noise, nr);
    configured_triad_ = check.triad_in_use();
  }
  set_mask(block.all_channels());
}

Status Bayesian::set_mask(ChannelMask mask) {
  const int n = static_cast<int>(N_.rows());
  const WorkingChannels w = WorkingChannels::of(mask, n);
  const MatN3 N_w = select_rows(N_, w);
  triad_ = {-1, -1, -1};
  formula_P_inB_.setZero();
  std::optional<ChannelTriad> triad;
  if (spans_3d(N_w) && !external_) {
    triad = choose_triad(N_, mask, configured_triad_);
  }
  if (!spans_3d(N_w) || (!external_ && !triad)) {
    readout_.set_not_observable(n, w);
    return Status::kNotObservable;
  }
  const MatNN R_w = select_block(R_, w);
  const InformationTerms t = information_terms(N_w, R_w);

  if (external_) {
    const BayesGain g = bayes_gain(external_->C_inB, t);
    formula_P_inB_ = g.P_inB;
    Mat3 I_KN = Mat3::Identity();
    I_KN.noalias() -= g.K * N_w;
    const Vec3 c = I_KN * external_->psi_inB;
    readout_.configure(n, w, g.K, c, g.P_inB);
    return Status::kOk;
  }

  triad_ = *triad;
  const TriadSolution nr = solve_triad(N_, R_, triad_);
  const BayesGain g = bayes_gain(nr.P_inB, t);
  formula_P_inB_ = g.P_inB;
  // E: the no-redundancy gain written on the working-channel columns of the triad.
  Mat3N E = Mat3N::Zero(3, w.count);
  for (std::size_t r = 0; r < 3; ++r) {
    for (int j = 0; j < w.count; ++j) {
      if (w.index[static_cast<std::size_t>(j)] == triad_[r]) {
        E.col(j) = nr.G.col(static_cast<Eigen::Index>(r));
      }
    }
  }
  Mat3 I_KN = Mat3::Identity();
  I_KN.noalias() -= g.K * N_w;
  Mat3N G_B = g.K;
  G_B.noalias() += I_KN * E;
  readout_.configure(n, w, G_B, Vec3::Zero(), propagate_covariance(G_B, R_w));
  return Status::kOk;
}

Status Bayesian::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  return readout_.apply(m, out);
}

}  // namespace redlab::estimators
