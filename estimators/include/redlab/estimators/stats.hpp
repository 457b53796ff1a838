#pragma once
/// Distribution functions the detector and the configuration analysis need: normal, central and
/// non-central chi-square. Pure functions, double precision, no allocation.
/// Accuracy target: relative error ≤ 1e-10 on CDFs in [1e-300, 1 − 1e-12]; quantiles by
/// safeguarded Newton/bisection to the same tolerance.

namespace redlab::estimators::stats {

/// Standard normal CDF Φ(x).
double normal_cdf(double x);
/// Standard normal quantile Φ⁻¹(p), 0 < p < 1.
double normal_quantile(double p);
/// Regularised lower incomplete gamma P(a, x).
double gamma_p(double a, double x);
/// Regularised upper incomplete gamma Q(a, x) = 1 − P(a, x), computed without cancellation.
double gamma_q(double a, double x);
/// Chi-square CDF with k degrees of freedom.
double chi2_cdf(double x, double k);
/// Upper tail 1 − chi2_cdf, computed without cancellation.
double chi2_sf(double x, double k);
/// x such that chi2_sf(x, k) = alpha (the test threshold for false-alarm probability alpha).
double chi2_threshold(double alpha, double k);
/// Chi-square density with k degrees of freedom.
double chi2_pdf(double x, double k);
/// Non-central chi-square CDF, k degrees of freedom, non-centrality lambda ≥ 0.
double ncchi2_cdf(double x, double k, double lambda);
/// The non-centrality λ at which a chi-square test with false-alarm probability p_fa and k
/// degrees of freedom misses with probability p_md: ncchi2_cdf(threshold, k, λ) = p_md.
double detectable_noncentrality(double p_fa, double p_md, double k);

}  // namespace redlab::estimators::stats
