#include "study/report.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <optional>
#include <sstream>
#include <stdexcept>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "redlab/gui/line_plot.hpp"
#include "report/report_files.hpp"
#include "report/report_plots.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;

/// Every estimator of a point, the bank's six in slot order and then the variants.
std::vector<const estimators::EstimatorStats*> all_stats(const estimators::StudyPoint& p) {
  std::vector<const estimators::EstimatorStats*> out;
  for (const estimators::EstimatorStats& s : p.estimators) out.push_back(&s);
  for (const estimators::EstimatorStats& s : p.variants) out.push_back(&s);
  return out;
}

/// Display names in all_stats() order: the bank's, then the variants' names.
std::vector<std::string> display_names(const estimators::StudyResult& r) {
  std::vector<std::string> out(kEstimatorDisplayNames.begin(), kEstimatorDisplayNames.end());
  for (const estimators::EstimatorVariant& v : r.variants) out.push_back(v.name);
  return out;
}

bool numeric_sweep(estimators::SweepParameter p) {
  return p != estimators::SweepParameter::kNone && p != estimators::SweepParameter::kBlock &&
         p != estimators::SweepParameter::kFailedSensors;
}

/// A log x axis when the sweep's values are positive and span more than a decade.
bool log_x(const estimators::StudyResult& r) {
  if (!numeric_sweep(r.parameter) || r.points.size() < 2) return false;
  double lo = r.points.front().x;
  double hi = lo;
  for (const estimators::StudyPoint& p : r.points) {
    lo = std::min(lo, p.x);
    hi = std::max(hi, p.x);
  }
  return lo > 0.0 && hi / lo > 10.0;
}

std::string x_label(const estimators::StudyResult& r) {
  std::string label(axis_label(r.parameter));
  if (!numeric_sweep(r.parameter)) {
    label += " (";
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      label += (j ? ", " : "") + std::to_string(j + 1) + " = " + r.points[j].label;
    }
    label += ")";
  }
  return label;
}

double plot_x(const estimators::StudyResult& r, std::size_t j) {
  return numeric_sweep(r.parameter) ? r.points[j].x : static_cast<double>(j + 1);
}

gui::LinePlot per_estimator(const estimators::StudyResult& r, std::string title, std::string y_label,
                            bool log_y, const std::function<double(const estimators::EstimatorStats&)>& y) {
  gui::LinePlot plot;
  plot.title = std::move(title);
  plot.x_label = x_label(r);
  plot.y_label = std::move(y_label);
  plot.log_x = log_x(r);
  plot.log_y = log_y;
  const std::vector<std::string> names = display_names(r);
  for (std::size_t e = 0; e < names.size(); ++e) {
    gui::PlotSeries s;
    s.label = names[e];
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      s.x.push_back(plot_x(r, j));
      s.y.push_back(y(*all_stats(r.points[j])[e]));
    }
    plot.series.push_back(std::move(s));
  }
  return plot;
}

/// Indices (into StudyResult::variants) of the Kalman variants.
std::vector<std::size_t> kalman_variants(const estimators::StudyResult& r) {
  std::vector<std::size_t> out;
  for (std::size_t i = 0; i < r.variants.size(); ++i) {
    if (r.variants[i].kind == estimators::VariantKind::kKalman) out.push_back(i);
  }
  return out;
}

/// The bank's Kalman filter and every Kalman variant: their mean square error (ratio = false),
/// or each variant's over the bank filter's (ratio = true).
gui::LinePlot kalman_mse_plot(const estimators::StudyResult& r, bool ratio) {
  gui::LinePlot plot;
  plot.x_label = x_label(r);
  plot.log_x = log_x(r);
  plot.log_y = true;
  const std::size_t kf = slot(estimators::BankEstimator::kKalman);
  if (ratio) {
    plot.title = "Kalman filters with a fixed D against the one given the study's D";
    plot.y_label = "mean square error / that of the filter with the study's D (1)";
  } else {
    plot.title = "Mean square error of the Kalman filters";
    plot.y_label = "variance + systematic² ((m/s²)²)";
    gui::PlotSeries bank;
    bank.label = std::string(kEstimatorDisplayNames[kf]) + ", the study's D";
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      bank.x.push_back(plot_x(r, j));
      bank.y.push_back(r.points[j].estimators[kf].mse_m2ps4);
    }
    plot.series.push_back(std::move(bank));
  }
  for (const std::size_t i : kalman_variants(r)) {
    gui::PlotSeries s;
    s.label = r.variants[i].name;
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      const estimators::StudyPoint& p = r.points[j];
      s.x.push_back(plot_x(r, j));
      s.y.push_back(ratio ? p.variants[i].mse_m2ps4 / p.estimators[kf].mse_m2ps4 : p.variants[i].mse_m2ps4);
    }
    plot.series.push_back(std::move(s));
  }
  if (!ratio) {
    gui::PlotSeries ls;
    ls.label = kEstimatorDisplayNames[slot(estimators::BankEstimator::kLeastSquares)];
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      ls.x.push_back(plot_x(r, j));
      ls.y.push_back(r.points[j].estimators[slot(estimators::BankEstimator::kLeastSquares)].mse_m2ps4);
    }
    plot.series.push_back(std::move(ls));
  }
  return plot;
}

/// The bank's Kalman filter, measured and in closed form: the lag at the first harmonic's
/// frequency and the first step's response time (ms).
gui::LinePlot kalman_theory_plot(const estimators::StudyResult& r) {
  gui::LinePlot plot;
  plot.title = "The Kalman filter against its closed-form steady state";
  plot.x_label = x_label(r);
  plot.y_label = "time (ms)";
  plot.log_x = log_x(r);
  const std::size_t kf = slot(estimators::BankEstimator::kKalman);
  const auto series = [&](std::string label, const std::function<double(const estimators::StudyPoint&)>& y) {
    gui::PlotSeries s;
    s.label = std::move(label);
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      s.x.push_back(plot_x(r, j));
      s.y.push_back(y(r.points[j]));
    }
    plot.series.push_back(std::move(s));
  };
  const auto predicted = [](const estimators::StudyPoint& p) { return p.kalman_prediction.has_value(); };
  const estimators::StudyPoint& first = r.points.front();
  if (!first.estimators[kf].harmonics.empty()) {
    series("lag at the input frequency, measured", [&](const estimators::StudyPoint& p) {
      return p.estimators[kf].harmonics.front().lag_s * 1e3;
    });
    series("lag, closed form", [&](const estimators::StudyPoint& p) {
      return predicted(p) ? p.kalman_prediction->harmonics.front().lag_s * 1e3 : std::nan("");
    });
  }
  if (!first.estimators[kf].steps.empty()) {
    series("step response time, measured", [&](const estimators::StudyPoint& p) {
      return p.estimators[kf].steps.front().response_time_s * 1e3;
    });
    series("step response time, closed form", [&](const estimators::StudyPoint& p) {
      return predicted(p) ? p.kalman_prediction->steps.front().response_time_s * 1e3 : std::nan("");
    });
  }
  return plot;
}

/// A process-noise covariance as text: "d·I" with d when it is a multiple of I, else its
/// largest eigenvalue ‖D‖₂.
std::string d_text(const Mat3& D) {
  if (D == Mat3(D(0, 0) * Mat3::Identity())) return fmt::format("{}·I", D(0, 0));
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(D, Eigen::EigenvaluesOnly);
  return fmt::format("a matrix of ‖D‖₂ = {}", eig.eigenvalues().maxCoeff());
}

std::string setup_section(const estimators::StudyDefinition& d, const StudyProvenance& prov) {
  const estimators::StudyCase& c = d.base;
  std::string md = "## Setup\n\n";
  md += "| | |\n|---|---|\n";
  md += "| definition | " + prov.source + " |\n";
  md += "| block | " + c.block.name() + " (" + std::to_string(c.block.channel_count()) +
        " channels, " + std::to_string(c.block.sensor_count()) + " sensors) |\n";
  if (!c.failed_sensors.empty()) {
    std::string failed;
    for (const int s : c.failed_sensors) failed += (failed.empty() ? "" : ", ") + c.block.sensor(s).name;
    md += "| failed sensors | " + failed + " |\n";
  }
  md += fmt::format("| sampling | {} Hz, {} samples a run, the first {} not counted |\n", c.rate_hz,
                    c.samples_per_run, c.warmup_samples);
  md += fmt::format("| runs | {} per point, seed {} |\n", d.runs, d.seed);
  const estimators::ChannelNoiseSpec& n = c.noise_spec;
  if (n.R_m2ps4) {
    md += "| channel noise | explicit R |\n";
  } else {
    md += fmt::format("| channel noise | σ = {} m/s² (geometric mean), diagonal spread {}, correlation {}{}, {} |\n",
                      n.sigma_mps2, n.diag_spread, n.correlation,
                      n.r_norm_m2ps4 ? fmt::format(", scaled to ‖R‖ = {} (m/s²)²", *n.r_norm_m2ps4) : "",
                      c.noise == estimators::NoiseDistribution::kNormal ? "normal" : "uniform");
  }
  md += "| process noise of the truth | D = " + d_text(c.D) + " (m/s²)² per step" +
        (d.sweep.parameter == estimators::SweepParameter::kDNorm ? " (the sweep sets d)" : "") + " |\n";
  if (!c.variants.empty()) {
    std::string names;
    for (const estimators::EstimatorVariant& v : c.variants) names += (names.empty() ? "" : ", ") + v.name;
    md += "| variants beside the bank | " + names + " |\n";
  }
  md += "| Kalman filter's D | " +
        (c.kalman_D ? "D = " + d_text(*c.kalman_D) + " (m/s²)² per step"
                    : std::string("the truth's D (at least 1e-8 (m/s²)² per step)")) +
        (c.kalman_closure ? ", input closure (9) on" : "") + " |\n";
  const estimators::SensorErrors& e = c.sensor_errors;
  if (e.scale_rms > 0 || e.misalignment_rms_rad > 0 || e.bias_rms_mps2 > 0) {
    md += fmt::format("| unit's sensor errors | scale {} rms, misalignment {}° rms, bias {} m/s² rms |\n",
                      e.scale_rms, e.misalignment_rms_rad * kRadToDeg, e.bias_rms_mps2);
  }
  std::string truth = fmt::format("constant ({}, {}, {}) m/s²", c.input.constant_inB.x(),
                                  c.input.constant_inB.y(), c.input.constant_inB.z());
  for (const estimators::HarmonicInput& h : c.input.harmonics) {
    truth += fmt::format("; {} m/s² sinusoid on {} at {} Hz", h.amplitude_mps2, "xyz"[h.axis],
                         h.frequency_hz);
  }
  if (!c.input.random.empty()) truth += fmt::format("; {} shaped random process(es)", c.input.random.size());
  if (c.input.piecewise) {
    truth += fmt::format("; a piecewise {} profile of {} points", c.input.piecewise->linear ? "linear" : "step",
                         c.input.piecewise->t_s.size());
  }
  md += "| truth | " + truth + " |\n";
  if (c.fault) {
    md += fmt::format("| injected fault | {} bias step of {}σ at {} s |\n",
                      c.block.sensor(c.fault->sensor).name, c.fault->step_sigma, c.fault->onset_s);
  }
  md += "| sweep | " + std::string(to_string(d.sweep.parameter)) + " |\n\n";
  return md;
}

/// A Markdown table under `heading`: one row per point, one column per estimator, `cell` each.
std::string estimator_table(const estimators::StudyResult& r, const std::string& heading,
                            const std::function<std::string(const estimators::EstimatorStats&)>& cell) {
  std::string md = "### " + heading + "\n\n| " + std::string(axis_label(r.parameter)) + " |";
  const std::vector<std::string> names = display_names(r);
  for (const std::string& name : names) md += " " + name + " |";
  md += "\n|---|";
  for (std::size_t e = 0; e < names.size(); ++e) md += "---|";
  md += "\n";
  for (const estimators::StudyPoint& p : r.points) {
    md += "| " + p.label + " |";
    for (const estimators::EstimatorStats* s : all_stats(p)) md += " " + cell(*s) + " |";
    md += "\n";
  }
  return md + "\n";
}

std::string results_table(const estimators::StudyResult& r) {
  std::string md = estimator_table(
      r, "Mean error variance ((m/s²)², mean over the three axes) and ratio to LS",
      [](const estimators::EstimatorStats& s) {
        return report_number(s.mean_variance_m2ps4) + " (" + fmt::format("{:.3f}", s.variance_ratio_to_ls) + ")";
      });
  md += estimator_table(r, "Systematic error (m/s²): the part of the error every run repeats",
                        [](const estimators::EstimatorStats& s) { return report_number(s.systematic_rms_mps2); });
  md += "(A model error along a table profile, or a lag behind a deterministic input; the "
        "noise's share, variance/runs, is taken off, so 0 means none beyond noise.)\n\n";
  md += estimator_table(r, "Bias norm ‖mean error‖ (m/s²)", [](const estimators::EstimatorStats& s) {
    double se = 0.0;
    for (const estimators::AxisStats& a : s.axis) se = std::max(se, a.bias_se_mps2);
    return report_number(s.bias_norm_mps2) + " ± " + report_number(se);
  });
  return md + "(± the largest per-axis standard error, from the spread of the run means.)\n\n";
}

std::string csv_summary(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,mean_variance_m2ps4,variance_ratio_to_ls,variance_ratio_se,"
                    "bias_norm_mps2,bias_ratio_to_ls,systematic_rms_mps2,samples,invalid_samples,mse_m2ps4\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats* sp : all_stats(p)) {
      const estimators::EstimatorStats& s = *sp;
      out += fmt::format("{},{},{},{},{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label),
                         csv_field(s.name), csv_number(s.mean_variance_m2ps4), csv_number(s.variance_ratio_to_ls),
                         csv_number(s.variance_ratio_se), csv_number(s.bias_norm_mps2), csv_number(s.bias_ratio_to_ls),
                         csv_number(s.systematic_rms_mps2), s.samples, s.invalid_samples, csv_number(s.mse_m2ps4));
    }
  }
  return out;
}

std::string csv_axes(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,axis,bias_mps2,bias_se_mps2,variance_m2ps4,variance_se_m2ps4,"
                    "systematic_rms_mps2,rms_mps2\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats* sp : all_stats(p)) {
      const estimators::EstimatorStats& s = *sp;
      for (std::size_t a = 0; a < 3; ++a) {
        const estimators::AxisStats& x = s.axis[a];
        out += fmt::format("{},{},{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), csv_field(s.name), "xyz"[a],
                           csv_number(x.bias_mps2), csv_number(x.bias_se_mps2), csv_number(x.variance_m2ps4),
                           csv_number(x.variance_se_m2ps4), csv_number(x.systematic_rms_mps2), csv_number(x.rms_mps2));
      }
    }
  }
  return out;
}

std::string csv_harmonics(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,axis,frequency_hz,gain,lag_s,gain_se,lag_se_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats* s : all_stats(p)) {
      for (const estimators::HarmonicResponse& h : s->harmonics) {
        out += fmt::format("{},{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), csv_field(s->name),
                           "xyz"[h.axis], csv_number(h.frequency_hz), csv_number(h.gain), csv_number(h.lag_s), csv_number(h.gain_se),
                           csv_number(h.lag_se_s));
      }
    }
  }
  return out;
}

std::string csv_steps(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,axis,t_step_s,step_mps2,response_time_s,response_time_se_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats* s : all_stats(p)) {
      for (const estimators::StepResponse& st : s->steps) {
        out += fmt::format("{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), csv_field(s->name),
                           "xyz"[st.axis], csv_number(st.t_step_s), csv_number(st.step_mps2), csv_number(st.response_time_s),
                           csv_number(st.response_time_se_s));
      }
    }
  }
  return out;
}

/// The bank's Kalman filter in closed form: one row per point and axis, with the first harmonic
/// and the first step on that axis where there are any (empty cells otherwise).
std::string csv_kalman_theory(const estimators::StudyResult& r) {
  std::string out = "point,x,label,axis,steady_gain,low_frequency_lag_s,frequency_hz,gain,lag_s,response_time_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    if (!p.kalman_prediction) continue;
    const estimators::KalmanPrediction& kp = *p.kalman_prediction;
    for (int a = 0; a < 3; ++a) {
      std::string harmonic = ",,";
      for (const estimators::HarmonicResponse& h : kp.harmonics) {
        if (h.axis != a) continue;
        harmonic = fmt::format("{},{},{}", csv_number(h.frequency_hz), csv_number(h.gain), csv_number(h.lag_s));
        break;
      }
      std::string step;
      for (const estimators::StepResponse& st : kp.steps) {
        if (st.axis != a) continue;
        step = csv_number(st.response_time_s);
        break;
      }
      out += fmt::format("{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), "xyz"[a],
                         csv_number(kp.steady_gain(a)), csv_number(kp.low_frequency_lag_s(a)), harmonic, step);
    }
  }
  return out;
}

/// The measured Kalman filter beside its closed form, per point: the steady gain on the axes
/// of the first harmonic and the first step, the lag and gain there, the step response time.
std::string kalman_theory_section(const estimators::StudyResult& r) {
  const std::size_t kf = slot(estimators::BankEstimator::kKalman);
  const estimators::EstimatorStats& first = r.points.front().estimators[kf];
  const bool harmonic = !first.harmonics.empty();
  const bool step = !first.steps.empty();
  std::string md = "### The Kalman filter against its closed-form steady state\n\n";
  md += "The filter's Riccati equation solved for its fixed point (the nominal unit, the point's R and "
        "the filter's D, no input closure) gives the steady gain K; with it the filter is a fixed "
        "linear system whose lag and step response follow in closed form "
        "(`estimators/include/redlab/estimators/study_theory.hpp`). k is the diagonal of K·N on the "
        "axis in question: for a decoupled axis the low-frequency lag is (1 − k)/k samples.\n\n";
  md += "| " + std::string(axis_label(r.parameter)) + " |";
  if (harmonic) {
    md += fmt::format(" k ({}) | lag at the input frequency, measured (ms) | closed form (ms) | gain, measured | closed form |",
                      "xyz"[first.harmonics.front().axis]);
  }
  if (step) {
    md += fmt::format(" k ({}) | step response, measured (ms) | closed form (ms) |", "xyz"[first.steps.front().axis]);
  }
  md += "\n|---|";
  md += harmonic ? "---|---|---|---|---|" : "";
  md += step ? "---|---|---|" : "";
  md += "\n";
  for (const estimators::StudyPoint& p : r.points) {
    const estimators::EstimatorStats& s = p.estimators[kf];
    const estimators::KalmanPrediction* kp = p.kalman_prediction ? &*p.kalman_prediction : nullptr;
    md += "| " + p.label + " |";
    if (harmonic) {
      const estimators::HarmonicResponse& h = s.harmonics.front();
      md += fmt::format(" {} | {:.2f} ± {} | {} | {:.4f} ± {} | {} |",
                        kp ? report_number(kp->steady_gain(h.axis)) : "n/a", h.lag_s * 1e3, report_number(h.lag_se_s * 1e3),
                        kp ? fmt::format("{:.2f}", kp->harmonics.front().lag_s * 1e3) : "n/a", h.gain, report_number(h.gain_se),
                        kp ? fmt::format("{:.4f}", kp->harmonics.front().gain) : "n/a");
    }
    if (step) {
      const estimators::StepResponse& st = s.steps.front();
      md += fmt::format(" {} | {:.1f} ± {} | {} |", kp ? report_number(kp->steady_gain(st.axis)) : "n/a",
                        st.response_time_s * 1e3, report_number(st.response_time_se_s * 1e3),
                        kp ? fmt::format("{:.1f}", kp->steps.front().response_time_s * 1e3) : "n/a");
    }
    md += "\n";
  }
  return md + "\n(± one standard error: the lag's and gain's from the run-by-run fits, the response "
              "time's from the ensemble mean's noise at the 10 % crossing.)\n\n";
}

std::string csv_fdi(const estimators::StudyResult& r) {
  std::string out = "point,x,label,samples,alarms,false_alarms,false_alarm_rate,runs_with_isolation,"
                    "correct_isolations,false_isolations,mean_isolation_delay_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    const estimators::FdiStats& f = p.fdi;
    out += fmt::format("{},{},{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), f.samples, f.alarms,
                       f.false_alarms, csv_number(f.false_alarm_rate), f.runs_with_isolation, f.correct_isolations,
                       f.false_isolations, csv_number(f.mean_isolation_delay_s));
  }
  return out;
}

std::string verdict_section(const std::vector<estimators::ClaimVerdict>& verdicts) {
  std::string md = "## Where the method was right\n\n";
  if (verdicts.empty()) {
    return md + "This study does not test any of the brief's conclusions.\n\n";
  }
  md += "Each conclusion of the brief this study bears on, the test decided before the study was "
        "run, and what the numbers say. A conclusion that does not hold is reported as such.\n\n";
  for (const estimators::ClaimVerdict& v : verdicts) {
    md += "- **" + std::string(to_string(v.verdict)) + "**: " + v.claim + "\n";
    md += "  - test: " + v.test + "\n";
    if (!v.reading.empty()) md += "  - reading: " + v.reading + "\n";
    md += "  - numbers: " + v.evidence + "\n";
  }
  return md + "\n";
}

}  // namespace

std::vector<fs::path> write_study_report(const estimators::StudyDefinition& study, const estimators::StudyResult& result,
                                         const std::vector<estimators::ClaimVerdict>& verdicts,
                                         const StudyProvenance& prov, const fs::path& dir) {
  make_report_dir(dir);
  std::vector<fs::path> written;
  const bool has_harmonics = !result.points.empty() && !result.points.front().estimators[0].harmonics.empty();
  const bool has_fdi = study.base.fault.has_value();
  const bool has_steps = !result.points.empty() && !result.points.front().estimators[0].steps.empty();
  const bool has_kalman_variants = !kalman_variants(result).empty();
  const bool has_kalman_theory = (has_harmonics || has_steps) && !result.points.empty() &&
                                 std::any_of(result.points.begin(), result.points.end(),
                                             [](const estimators::StudyPoint& p) { return p.kalman_prediction.has_value(); });

  // Tables first: they are the record, the plots only show it.
  write_report_file(dir / "summary.csv", csv_summary(result));
  written.push_back(dir / "summary.csv");
  write_report_file(dir / "axes.csv", csv_axes(result));
  written.push_back(dir / "axes.csv");
  if (has_harmonics) {
    write_report_file(dir / "harmonics.csv", csv_harmonics(result));
    written.push_back(dir / "harmonics.csv");
  }
  if (has_steps) {
    write_report_file(dir / "steps.csv", csv_steps(result));
    written.push_back(dir / "steps.csv");
  }
  if (has_kalman_theory) {
    write_report_file(dir / "kalman-theory.csv", csv_kalman_theory(result));
    written.push_back(dir / "kalman-theory.csv");
  }
  write_report_file(dir / "fdi.csv", csv_fdi(result));
  written.push_back(dir / "fdi.csv");

  // The plots.
  std::vector<ReportFigure> figures;
  figures.push_back({"variance.png",
                     per_estimator(result, "Error variance: " + study.title, "mean error variance ((m/s²)²)", true,
                                   [](const estimators::EstimatorStats& s) { return s.mean_variance_m2ps4; }),
                     "Mean error variance of each estimator (log scale)."});
  figures.push_back({"variance-ratio.png",
                     per_estimator(result, "Error variance relative to least squares", "variance / LS variance (1)",
                                   false, [](const estimators::EstimatorStats& s) { return s.variance_ratio_to_ls; }),
                     "Each estimator's variance divided by least squares' at the same point (1 = as good as LS)."});
  figures.push_back({"systematic.png",
                     per_estimator(result, "Systematic error: what every run repeats", "systematic error (m/s²)",
                                   true, [](const estimators::EstimatorStats& s) { return s.systematic_rms_mps2; }),
                     "The error every run repeats (log scale): a unit's model error, a lag behind a "
                     "deterministic input. Estimators with none beyond noise have no point here."});
  if (has_harmonics) {
    figures.push_back({"gain.png",
                       per_estimator(result, "Gain at the input frequency", "estimate amplitude / input amplitude (1)",
                                     false, [](const estimators::EstimatorStats& s) { return s.harmonics.front().gain; }),
                       "Amplitude of each estimator's response to the harmonic input, over the input's amplitude."});
    figures.push_back({"lag.png",
                       per_estimator(result, "Lag behind the input", "lag (ms)", false,
                                     [](const estimators::EstimatorStats& s) { return s.harmonics.front().lag_s * 1e3; }),
                       "Delay of each estimator's response to the harmonic input (phase delay / ω)."});
  }
  if (has_steps) {
    figures.push_back({"step-response.png",
                       per_estimator(result, "Step response time", "time to within 10 % of the step (ms)", false,
                                     [](const estimators::EstimatorStats& s) { return s.steps.front().response_time_s * 1e3; }),
                       "Time from the step until each estimator's mean estimate is within 10 % of the step of "
                       "the new value (0: at once)."});
  }
  if (has_kalman_theory) {
    figures.push_back({"kalman-theory.png", kalman_theory_plot(result),
                       "The Kalman filter's lag and step response time as the runs measured them, and as the "
                       "closed-form steady state predicts."});
  }
  if (has_kalman_variants) {
    figures.push_back({"kalman-mse.png", kalman_mse_plot(result, false),
                       "Mean square error (variance + systematic², log scale) of the Kalman filter with the "
                       "study's D, of each Kalman filter with a fixed D, and of least squares."});
    figures.push_back({"kalman-mse-ratio.png", kalman_mse_plot(result, true),
                       "Each fixed-D Kalman filter's mean square error over that of the filter with the "
                       "study's D (1: as good; log scale)."});
  }
  const std::string plot_failure = render_report_figures(figures, dir, written);

  // The report.
  std::string md = "# " + study.title + "\n\n" + (prov.header.empty() ? "" : prov.header + "\n\n");
  if (!study.description.empty()) md += study.description + "\n\n";
  md += setup_section(study, prov);
  md += "## Results\n\n";
  md += fmt::format("{} sample updates ({} points × {} runs), each through all six estimators and the "
                    "fault detector, in {:.2f} s on {} thread(s).\n\n",
                    result.sample_updates, result.points.size(), result.runs, prov.elapsed_s, prov.threads);
  md += results_table(result);
  if (has_harmonics) {
    md += estimator_table(result, "Response to the harmonic input: gain / lag (ms)", [](const estimators::EstimatorStats& s) {
      return fmt::format("{:.3f} / {:.2f}", s.harmonics.front().gain, s.harmonics.front().lag_s * 1e3);
    });
  }
  if (has_steps) {
    md += estimator_table(result, "Response to the step input: time to within 10 % (ms)", [](const estimators::EstimatorStats& s) {
      const estimators::StepResponse& st = s.steps.front();
      return fmt::format("{:.1f} ± {:.1f}", st.response_time_s * 1e3, st.response_time_se_s * 1e3);
    });
  }
  if (has_kalman_variants) {
    md += estimator_table(result, "Mean square error, variance + systematic² ((m/s²)², mean over the axes)",
                          [](const estimators::EstimatorStats& s) { return report_number(s.mse_m2ps4); });
  }
  if (has_kalman_theory) md += kalman_theory_section(result);
  if (has_fdi) {
    md += "### Fault detection\n\n| point | false alarms | correct isolations | false isolations | mean delay (ms) |\n|---|---|---|---|---|\n";
    for (const estimators::StudyPoint& p : result.points) {
      md += fmt::format("| {} | {} | {} of {} runs | {} | {} |\n", p.label, p.fdi.false_alarms,
                        p.fdi.correct_isolations, result.runs, p.fdi.false_isolations,
                        report_number(p.fdi.mean_isolation_delay_s * 1e3));
    }
    md += "\n";
  }
  md += report_figures_markdown(figures, plot_failure);
  md += verdict_section(verdicts);
  md += "## Files and reproduction\n\n";
  md += "- `summary.csv`: per point and estimator; `axes.csv`: per axis, with standard errors;";
  md += has_harmonics ? " `harmonics.csv`: gain and lag;" : "";
  md += has_steps ? " `steps.csv`: step response times;" : "";
  md += has_kalman_theory ? " `kalman-theory.csv`: the Kalman filter's closed-form steady state;" : "";
  md += " `fdi.csv`: the detector.\n";
  md += "- The same numbers again, on any number of threads: `" + prov.command + "`\n";
  write_report_file(dir / "report.md", md);
  written.insert(written.begin(), dir / "report.md");
  if (!plot_failure.empty()) {
    throw std::runtime_error("the tables and report.md are written, but the plots are not: " + plot_failure);
  }
  return written;
}

}  // namespace redlab::app
