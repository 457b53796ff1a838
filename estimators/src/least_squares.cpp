#include "redlab/estimators/least_squares.hpp"

#include <Eigen/Cholesky>

namespace redlab::estimators {

LinearSolution solve_least_squares(const MatN3& N_w, const MatNN& R_w) {
  Mat3 NtN;
  NtN.noalias() = N_w.transpose() * N_w;
  const Eigen::LLT<Mat3> llt(NtN);
  LinearSolution s;
  s.G = llt.solve(N_w.transpose());
  s.P_inB = propagate_covariance(s.G, R_w);
  return s;
}

LinearSolution solve_weighted_least_squares(const MatN3& N_w, const MatNN& R_w) {
  const InformationTerms t = information_terms(N_w, R_w);
  const Eigen::LLT<Mat3> llt(t.F);
  LinearSolution s;
  s.G = llt.solve(t.H);
  const Mat3 P = llt.solve(Mat3::Identity());
  s.P_inB = 0.5 * (P + P.transpose());
  return s;
}

namespace {

/// The mask change both estimators share: the working rows of N and block of R, then the gain
/// and covariance from `solve`, or "not observable" when the rows do not span 3D.
Status configure_for_mask(const MatN3& N, const MatNN& R, ChannelMask mask,
                          LinearSolution (*solve)(const MatN3&, const MatNN&), LinearReadout& readout) {
  const int n = static_cast<int>(N.rows());
  const WorkingChannels w = WorkingChannels::of(mask, n);
  const MatN3 N_w = select_rows(N, w);
  if (!spans_3d(N_w)) {
    readout.set_not_observable(n, w);
    return Status::kNotObservable;
  }
  const LinearSolution s = solve(N_w, select_block(R, w));
  readout.configure(n, w, s.G, Vec3::Zero(), s.P_inB);
  return Status::kOk;
}

}  // namespace

LeastSquares::LeastSquares(const Block& block, const ChannelNoise& noise)
    : N_(block.N()), R_(noise.R()) {
  require_matching_noise(block, noise, "least-squares estimator");
  set_mask(block.all_channels());
}

Status LeastSquares::set_mask(ChannelMask mask) {
  return configure_for_mask(N_, R_, mask, solve_least_squares, readout_);
}

Status LeastSquares::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  return readout_.apply(m, out);
}

MaxLikelihood::MaxLikelihood(const Block& block, const ChannelNoise& noise)
    : N_(block.N()), R_(noise.R()) {
  require_matching_noise(block, noise, "max-likelihood estimator");
  set_mask(block.all_channels());
}

Status MaxLikelihood::set_mask(ChannelMask mask) {
  return configure_for_mask(N_, R_, mask, solve_weighted_least_squares, readout_);
}

Status MaxLikelihood::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  return readout_.apply(m, out);
}

}  // namespace redlab::estimators
