#include "study/report.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <optional>
#include <sstream>
#include <stdexcept>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "redlab/estimators/types.hpp"

#include "redlab/gui/line_plot.hpp"
#include "report/report_files.hpp"
#include "report/report_plots.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;

/// What a simulated study's page and a recorded session's page (write_session_study_report())
/// differ in. Everything else, the CSV tables, the plots, their order and their captions, is
/// the same code, so that the two are the same kind of page.
struct StudyPage {
  std::string title;
  std::string header;         ///< the line under the title (version and seed)
  std::string description;    ///< a paragraph under it, or ""
  std::string sweep_label;    ///< the swept variable with its unit, for the tables and the plots' x axes
  std::string setup_md;       ///< the "## Setup" section
  std::string results_intro;  ///< the first paragraph of "## Results"
  std::string systematic_heading;  ///< heading of the systematic error's table
  std::string systematic_note;     ///< the paragraph under it
  std::string bias_note;           ///< the paragraph under the bias table
  std::string after_results_md;    ///< sections after the result tables (the closed forms of a recording)
  std::string fdi_md;              ///< the "### Fault detection" section; "" for none
  /// False: fdi.csv's figures that need the injected fault (false alarms, correct and false
  /// isolations, their delay) are empty cells, as for a recording.
  bool fdi_truth_known{true};
  std::string verdict_md;     ///< the "## Where the method was right" section
  std::string reproduce_md;   ///< the list items after the files' in "## Files and reproduction"
  std::string variance_plot_title;
  std::string systematic_plot_title;
  std::string systematic_caption;
};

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

/// `sweep`: the swept variable's name with its unit (axis_label() of a simulated study's parameter).
std::string x_label(const estimators::StudyResult& r, const std::string& sweep) {
  std::string label = sweep;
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

/// One line per estimator of y over the sweep, with ± `se` as error bars when given.
gui::LinePlot per_estimator(const estimators::StudyResult& r, const std::string& sweep, std::string title, std::string y_label,
                            bool log_y, const std::function<double(const estimators::EstimatorStats&)>& y,
                            const std::function<double(const estimators::EstimatorStats&)>& se = nullptr) {
  gui::LinePlot plot;
  plot.title = std::move(title);
  plot.x_label = x_label(r, sweep);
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
      if (se) s.y_se.push_back(se(*all_stats(r.points[j])[e]));
    }
    plot.series.push_back(std::move(s));
  }
  return plot;
}

/// Standard error of the mean error variance over the three axes ((m/s²)²): the sum of the
/// axes' standard errors over 3, the bound that holds whatever the correlation between the axes'
/// variance estimates (they come from the same runs, and a skewed block couples the axes).
double mean_variance_se_m2ps4(const estimators::EstimatorStats& s) {
  double sum = 0.0;
  for (const estimators::AxisStats& a : s.axis) sum += a.variance_se_m2ps4;
  return sum / 3.0;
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
gui::LinePlot kalman_mse_plot(const estimators::StudyResult& r, const std::string& sweep, bool ratio) {
  gui::LinePlot plot;
  plot.x_label = x_label(r, sweep);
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
gui::LinePlot kalman_theory_plot(const estimators::StudyResult& r, const std::string& sweep) {
  gui::LinePlot plot;
  plot.title = "The Kalman filter against its closed-form steady state";
  plot.x_label = x_label(r, sweep);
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
std::string estimator_table(const estimators::StudyResult& r, const std::string& sweep, const std::string& heading,
                            const std::function<std::string(const estimators::EstimatorStats&)>& cell) {
  std::string md = "### " + heading + "\n\n| " + sweep + " |";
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

std::string results_table(const estimators::StudyResult& r, const StudyPage& page) {
  const std::string& sweep = page.sweep_label;
  std::string md = estimator_table(
      r, sweep, "Mean error variance ((m/s²)², mean over the three axes) and ratio to LS, each ± one standard error",
      [](const estimators::EstimatorStats& s) {
        return report_number(s.mean_variance_m2ps4) + " ± " + report_number(mean_variance_se_m2ps4(s)) + " (" +
               fmt::format("{:.3f} ± {:.3f}", s.variance_ratio_to_ls, s.variance_ratio_se) + ")";
      });
  md += estimator_table(r, sweep, page.systematic_heading,
                        [](const estimators::EstimatorStats& s) { return report_number(s.systematic_rms_mps2); });
  md += page.systematic_note + "\n\n";
  md += estimator_table(r, sweep, "Bias norm ‖mean error‖ (m/s²)", [](const estimators::EstimatorStats& s) {
    double se = 0.0;
    for (const estimators::AxisStats& a : s.axis) se = std::max(se, a.bias_se_mps2);
    return report_number(s.bias_norm_mps2) + " ± " + report_number(se);
  });
  return md + page.bias_note + "\n\n";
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
std::string kalman_theory_section(const estimators::StudyResult& r, const std::string& sweep) {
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
  md += "| " + sweep + " |";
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

/// `truth_known` false (a recording): the figures that need the injected fault are empty cells.
std::string csv_fdi(const estimators::StudyResult& r, bool truth_known) {
  std::string out = "point,x,label,samples,alarms,false_alarms,false_alarm_rate,runs_with_isolation,"
                    "correct_isolations,false_isolations,mean_isolation_delay_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    const estimators::FdiStats& f = p.fdi;
    const auto known = [truth_known](std::int64_t v) { return truth_known ? std::to_string(v) : std::string(); };
    out += fmt::format("{},{},{},{},{},{},{},{},{},{},{}\n", j, csv_number(p.x), csv_field(p.label), f.samples, f.alarms,
                       known(f.false_alarms), truth_known ? csv_number(f.false_alarm_rate) : std::string(),
                       f.runs_with_isolation, known(f.correct_isolations), known(f.false_isolations),
                       truth_known ? csv_number(f.mean_isolation_delay_s) : std::string());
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

/// The detector's table of a study with an injected fault.
std::string study_fdi_section(const estimators::StudyResult& result) {
  std::string md = "### Fault detection\n\n| point | false alarms | correct isolations | false isolations | mean delay (ms) |\n|---|---|---|---|---|\n";
  for (const estimators::StudyPoint& p : result.points) {
    md += fmt::format("| {} | {} | {} of {} runs | {} | {} |\n", p.label, p.fdi.false_alarms,
                      p.fdi.correct_isolations, result.runs, p.fdi.false_isolations,
                      report_number(p.fdi.mean_isolation_delay_s * 1e3));
  }
  return md + "\n";
}

// ---------------------------------------------------------------------------------------------
// A recorded session as a study (write_session_study_report)

std::string session_study_or_none(const std::string& s) { return s.empty() ? std::string("—") : s; }

std::string session_study_angles(const rig::TableAngles& a) {
  return fmt::format("roll {:.2f}°, pitch {:.2f}°", a.roll_rad * kRadToDeg, a.pitch_rad * kRadToDeg);
}

std::string session_study_setup(const rig::SessionReport& r, const StudyProvenance& prov) {
  const rig::SessionMetadata& m = r.metadata;
  std::string md = "## Setup\n\n| | |\n|---|---|\n";
  md += "| definition | " + prov.source + " |\n";
  md += "| lab, group, operator | " + session_study_or_none(m.lab) + ", " + session_study_or_none(m.group) + ", " +
        session_study_or_none(m.operator_name) + " |\n";
  md += "| rig | " + session_study_or_none(m.rig) + (m.rig_file.empty() ? "" : " (`" + m.rig_file + "`)") +
        ", recorded " + session_study_or_none(m.start_utc) + " with " + session_study_or_none(m.software) + " |\n";
  md += fmt::format("| block | {} ({} channels, {} sensors) |\n", session_study_or_none(m.block), r.axes_inB.size(),
                    r.sensor_names.size());
  md += fmt::format("| sampling | {} Hz configured, {} sets over {:.2f} s; counted: the {} sets at rest at a table "
                    "position ({} sets while the table moved, {} without a truth, are not) |\n",
                    m.rate_Hz, r.counts.sets, r.duration_s, r.sets_at_rest, r.sets_moving, r.sets_without_truth);
  md += fmt::format("| runs | none: a recording is one run. Each position is split into {} batches of equal duration, "
                    "which take the runs' place for the standard errors |\n",
                    rig::kReportBatches);
  double lo = std::numeric_limits<double>::infinity();
  double hi = 0.0;
  for (Eigen::Index c = 0; c < r.noise_R_m2ps4.rows(); ++c) {
    lo = std::min(lo, r.noise_R_m2ps4(c, c));
    hi = std::max(hi, r.noise_R_m2ps4(c, c));
  }
  if (r.noise_R_m2ps4.rows() > 0) {
    md += fmt::format("| channel noise | the recording's R, as the estimators were given it: σ {} to {} m/s², "
                      "diagonal spread {} |\n",
                      report_number(std::sqrt(lo)), report_number(std::sqrt(hi)), report_number(hi / lo));
  }
  std::string cal;
  for (const rig::SessionCalibration& c : r.calibrations) cal += (cal.empty() ? "" : "; ") + c.description;
  md += "| calibration | " + session_study_or_none(cal) + " |\n";
  md += "| process noise of the truth | none: the truth is the table's, at rest |\n";
  md += "| truth | the table's: at each position, the specific force a resting block measures at the polled "
        "attitude (the recorded table polls, mounting and table offsets) |\n";
  md += fmt::format("| fault detector | false-alarm probability {} per sample |\n", r.fdi_options.p_fa);
  md += "| injected fault | not known to a recording (see Fault detection) |\n";
  md += "| what-if | " +
        (r.changes.empty() ? std::string("none: replayed as recorded") : [&] {
          std::string t;
          for (const std::string& c : r.changes) t += (t.empty() ? "" : "; ") + c;
          return t;
        }()) +
        " |\n";
  md += fmt::format("| sweep | the table's positions ({}) |\n\n", r.positions.size());
  for (const std::string& c : r.caveats) md += "Caveat: " + c + ".\n\n";
  for (const std::string& n : r.notes) md += "Note: " + n + ".\n\n";

  if (r.positions.empty()) {
    md += "The table was never at rest: there is no truth to compare against, and no point in this study.\n\n";
    return md;
  }
  md += "### The positions\n\n| point | from – to (s) | attitude, polled | commanded | sets | truth f_inB (m/s²) |\n"
        "|---|---|---|---|---|---|\n";
  for (const rig::ReportPosition& p : r.positions) {
    md += fmt::format("| {} | {:.2f} – {:.2f} | {} | {} | {} | ({:.4f}, {:.4f}, {:.4f}) |\n", p.number, p.start_s,
                      p.end_s, session_study_angles(p.actual),
                      p.commanded ? session_study_angles(*p.commanded) : std::string("—"), p.sets, p.f_true_inB.x(),
                      p.f_true_inB.y(), p.f_true_inB.z());
  }
  return md + "\n";
}

/// Least squares and maximum likelihood against the closed forms of the recording's R and block.
std::string session_study_theory(const rig::SessionStudy& st, const StudyPage& page) {
  const estimators::StudyResult& r = st.result;
  const std::size_t ls = estimators::slot(estimators::BankEstimator::kLeastSquares);
  const std::size_t ml = estimators::slot(estimators::BankEstimator::kMaxLikelihood);
  std::string md = "### Least squares and maximum likelihood against their closed forms\n\n";
  md += "The closed forms take the recording's R (the channel noise the estimators were given) and its "
        "block's axes N over the working channels at the position's start: least squares' error "
        "covariance G·R·Gᵀ with G = (NᵀN)⁻¹Nᵀ, maximum likelihood's (NᵀR⁻¹N)⁻¹. They hold when R is what "
        "the channels' noise really is and successive sets are independent; a measured variance many "
        "standard errors away says otherwise (an R measured on another day or at another rate, noise "
        "correlated through the sensors' output filters, a table that vibrates). z is (measured − closed "
        "form) / SE.\n\n";
  md += "| " + page.sweep_label + " | axis | LS, measured ((m/s²)²) | LS, closed form | z | ML, measured | "
        "ML, closed form | z |\n|---|---|---|---|---|---|---|---|\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    const rig::SessionTheory& t = st.theory[j];
    for (Eigen::Index a = 0; a < 3; ++a) {
      const estimators::AxisStats& l = p.estimators[ls].axis[static_cast<std::size_t>(a)];
      const estimators::AxisStats& w = p.estimators[ml].axis[static_cast<std::size_t>(a)];
      const double lc = t.ls_P_inB(a, a);
      const double mc = t.ml_P_inB(a, a);
      md += fmt::format("| {} | {} | {} ± {} | {} | {:+.2f} | {} ± {} | {} | {:+.2f} |\n", p.label, "xyz"[a],
                        report_number(l.variance_m2ps4), report_number(l.variance_se_m2ps4), report_number(lc),
                        (l.variance_m2ps4 - lc) / l.variance_se_m2ps4, report_number(w.variance_m2ps4),
                        report_number(w.variance_se_m2ps4), report_number(mc),
                        (w.variance_m2ps4 - mc) / w.variance_se_m2ps4);
    }
  }
  return md + "\n";
}

std::string session_study_fdi(const rig::SessionReport& r, const estimators::StudyResult& result) {
  std::string md = "### Fault detection\n\n| point | sets tested | alarms raised | instantaneous alarms | isolations |\n"
                   "|---|---|---|---|---|\n";
  std::uint64_t tested = 0;
  for (std::size_t j = 0; j < r.positions.size(); ++j) {
    const rig::ReportFdiStats& f = r.positions[j].fdi;
    tested += f.samples;
    md += fmt::format("| {} | {} | {} | {} | {} |\n", result.points[j].label, f.samples, f.alarms, f.instant_alarms,
                      f.isolations);
  }
  const rig::ReportFdiStats& o = r.fdi_outside_positions;
  md += fmt::format("| (in no position: moving, no truth) | {} | {} | {} | {} |\n\n", o.samples, o.alarms,
                    o.instant_alarms, o.isolations);
  md += fmt::format("The detector ran with a false-alarm probability of {} per sample{}. A recording does not "
                    "know which sensor, if any, was faulty, so the study's false alarms, correct and false "
                    "isolations and their delay do not exist here: `fdi.csv` leaves those cells empty. On a "
                    "healthy block every alarm is a false one, and the instantaneous alarms at the positions come "
                    "at about p_fa per tested set ({} expected of the {} tested). The events themselves are in "
                    "`redlab report`'s page.\n\n",
                    r.fdi_options.p_fa, r.changes.empty() ? " (as recorded)" : " (see the what-if)",
                    report_number(r.fdi_options.p_fa * static_cast<double>(tested)), tested);
  return md;
}

/// Writes the page: the CSV tables, the plots, report.md (see write_study_report()).
std::vector<fs::path> write_study_page(const StudyPage& page, const estimators::StudyResult& result, const fs::path& dir) {
  make_report_dir(dir);
  std::vector<fs::path> written;
  const bool has_harmonics = !result.points.empty() && !result.points.front().estimators[0].harmonics.empty();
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
  write_report_file(dir / "fdi.csv", csv_fdi(result, page.fdi_truth_known));
  written.push_back(dir / "fdi.csv");

  // The plots.
  std::vector<ReportFigure> figures;
  figures.push_back({"variance.png",
                     per_estimator(result, page.sweep_label, page.variance_plot_title, "mean error variance ((m/s²)²)", true,
                                   [](const estimators::EstimatorStats& s) { return s.mean_variance_m2ps4; },
                                   mean_variance_se_m2ps4),
                     "Mean error variance of each estimator (log scale), with bars of ± one standard error (the "
                     "sum of the axes' standard errors over 3: a bound that holds however the axes correlate)."});
  figures.push_back({"variance-ratio.png",
                     per_estimator(result, page.sweep_label, "Error variance relative to least squares", "variance / LS variance (1)",
                                   false, [](const estimators::EstimatorStats& s) { return s.variance_ratio_to_ls; },
                                   [](const estimators::EstimatorStats& s) { return s.variance_ratio_se; }),
                     "Each estimator's variance divided by least squares' at the same point (1 = as good as LS), "
                     "with bars of ± one standard error from the spread of the per-run ratios."});
  figures.push_back({"systematic.png",
                     per_estimator(result, page.sweep_label, page.systematic_plot_title, "systematic error (m/s²)",
                                   true, [](const estimators::EstimatorStats& s) { return s.systematic_rms_mps2; }),
                     page.systematic_caption});
  if (has_harmonics) {
    figures.push_back({"gain.png",
                       per_estimator(result, page.sweep_label, "Gain at the input frequency", "estimate amplitude / input amplitude (1)",
                                     false, [](const estimators::EstimatorStats& s) { return s.harmonics.front().gain; },
                                     [](const estimators::EstimatorStats& s) { return s.harmonics.front().gain_se; }),
                       "Amplitude of each estimator's response to the harmonic input, over the input's amplitude "
                       "(bars: ± one standard error from the run-by-run fits)."});
    figures.push_back({"lag.png",
                       per_estimator(result, page.sweep_label, "Lag behind the input", "lag (ms)", false,
                                     [](const estimators::EstimatorStats& s) { return s.harmonics.front().lag_s * 1e3; },
                                     [](const estimators::EstimatorStats& s) { return s.harmonics.front().lag_se_s * 1e3; }),
                       "Delay of each estimator's response to the harmonic input (phase delay / ω; bars: ± one "
                       "standard error from the run-by-run fits)."});
  }
  if (has_steps) {
    figures.push_back({"step-response.png",
                       per_estimator(result, page.sweep_label, "Step response time", "time to within 10 % of the step (ms)", false,
                                     [](const estimators::EstimatorStats& s) { return s.steps.front().response_time_s * 1e3; },
                                     [](const estimators::EstimatorStats& s) { return s.steps.front().response_time_se_s * 1e3; }),
                       "Time from the step until each estimator's mean estimate is within 10 % of the step of "
                       "the new value (0: at once; bars: ± one standard error)."});
  }
  if (has_kalman_theory) {
    figures.push_back({"kalman-theory.png", kalman_theory_plot(result, page.sweep_label),
                       "The Kalman filter's lag and step response time as the runs measured them, and as the "
                       "closed-form steady state predicts."});
  }
  if (has_kalman_variants) {
    figures.push_back({"kalman-mse.png", kalman_mse_plot(result, page.sweep_label, false),
                       "Mean square error (variance + systematic², log scale) of the Kalman filter with the "
                       "study's D, of each Kalman filter with a fixed D, and of least squares."});
    figures.push_back({"kalman-mse-ratio.png", kalman_mse_plot(result, page.sweep_label, true),
                       "Each fixed-D Kalman filter's mean square error over that of the filter with the "
                       "study's D (1: as good; log scale)."});
  }
  const std::string plot_failure = render_report_figures(figures, dir, written);

  // The report.
  std::string md = "# " + page.title + "\n\n" + (page.header.empty() ? "" : page.header + "\n\n");
  if (!page.description.empty()) md += page.description + "\n\n";
  md += page.setup_md;
  md += "## Results\n\n";
  md += page.results_intro + "\n\n";
  md += results_table(result, page);
  if (has_harmonics) {
    md += estimator_table(result, page.sweep_label, "Response to the harmonic input: gain / lag (ms)", [](const estimators::EstimatorStats& s) {
      return fmt::format("{:.3f} / {:.2f}", s.harmonics.front().gain, s.harmonics.front().lag_s * 1e3);
    });
  }
  if (has_steps) {
    md += estimator_table(result, page.sweep_label, "Response to the step input: time to within 10 % (ms)", [](const estimators::EstimatorStats& s) {
      const estimators::StepResponse& st = s.steps.front();
      return fmt::format("{:.1f} ± {:.1f}", st.response_time_s * 1e3, st.response_time_se_s * 1e3);
    });
  }
  if (has_kalman_variants) {
    md += estimator_table(result, page.sweep_label, "Mean square error, variance + systematic² ((m/s²)², mean over the axes)",
                          [](const estimators::EstimatorStats& s) { return report_number(s.mse_m2ps4); });
  }
  if (has_kalman_theory) md += kalman_theory_section(result, page.sweep_label);
  md += page.after_results_md;
  md += page.fdi_md;
  md += report_figures_markdown(figures, plot_failure);
  md += page.verdict_md;
  md += "## Files and reproduction\n\n";
  md += "- `summary.csv`: per point and estimator; `axes.csv`: per axis, with standard errors;";
  md += has_harmonics ? " `harmonics.csv`: gain and lag;" : "";
  md += has_steps ? " `steps.csv`: step response times;" : "";
  md += has_kalman_theory ? " `kalman-theory.csv`: the Kalman filter's closed-form steady state;" : "";
  md += " `fdi.csv`: the detector.\n";
  md += page.reproduce_md;
  write_report_file(dir / "report.md", md);
  written.insert(written.begin(), dir / "report.md");
  if (!plot_failure.empty()) {
    throw std::runtime_error("the tables and report.md are written, but the plots are not: " + plot_failure);
  }
  return written;
}

}  // namespace

std::vector<fs::path> write_study_report(const estimators::StudyDefinition& study, const estimators::StudyResult& result,
                                         const std::vector<estimators::ClaimVerdict>& verdicts,
                                         const StudyProvenance& prov, const fs::path& dir) {
  StudyPage page;
  page.title = study.title;
  page.header = prov.header;
  page.description = study.description;
  page.sweep_label = std::string(axis_label(result.parameter));
  page.setup_md = setup_section(study, prov);
  page.results_intro = fmt::format("{} sample updates ({} points × {} runs), each through all six estimators and the "
                                   "fault detector, in {:.2f} s on {} thread(s).",
                                   result.sample_updates, result.points.size(), result.runs, prov.elapsed_s,
                                   prov.threads);
  page.systematic_heading = "Systematic error (m/s²): the part of the error every run repeats";
  page.systematic_note = "(A model error along a table profile, or a lag behind a deterministic input; the "
                         "noise's share, variance/runs, is taken off, so 0 means none beyond noise.)";
  page.bias_note = "(± the largest per-axis standard error, from the spread of the run means.)";
  page.fdi_md = study.base.fault.has_value() ? study_fdi_section(result) : std::string();
  page.verdict_md = verdict_section(verdicts);
  page.reproduce_md = "- The same numbers again, on any number of threads: `" + prov.command + "`\n";
  page.variance_plot_title = "Error variance: " + study.title;
  page.systematic_plot_title = "Systematic error: what every run repeats";
  page.systematic_caption = "The error every run repeats (log scale): a unit's model error, a lag behind a "
                            "deterministic input. Estimators with none beyond noise have no point here.";
  return write_study_page(page, result, dir);
}

std::vector<fs::path> write_session_study_report(const rig::SessionReport& report, const rig::SessionStudy& study,
                                                 const StudyProvenance& prov, const fs::path& dir) {
  const estimators::StudyResult& result = study.result;
  StudyPage page;
  page.title = "Study of a recorded session: " + report.file.filename().string();
  page.header = prov.header;
  page.description =
      "Each table position of the recording is one point of the study, the table's attitude the swept "
      "variable, and the truth the table's. The file was replayed through the same pipeline as the live "
      "session (the estimates are the live ones bit for bit unless a what-if or a caveat below says "
      "otherwise), and every estimator's error at every position reduced as `redlab report` reduces it. The "
      "tables, plots and files are a simulated study's, column for column.";
  page.sweep_label = "table position (polled attitude)";
  page.setup_md = session_study_setup(report, prov);
  page.results_intro = fmt::format(
      "{} sets at rest in {} position(s), of {} replayed, each through all six estimators and the fault "
      "detector, in {:.2f} s. The standard errors come from {} batches of equal duration per position, "
      "where a simulated study takes them from its runs.",
      report.sets_at_rest, result.points.size(), report.run.stats.samples, prov.elapsed_s, rig::kReportBatches);
  page.systematic_heading = "Systematic error (m/s²): the part of the error the position repeats";
  page.systematic_note = "(With one recording this is the bias's size per axis, √(bias² − SE²): a unit's "
                         "calibration error at that attitude, or a table offset; the noise's share of the "
                         "mean is taken off, so 0 means none beyond noise.)";
  page.bias_note = "(± the largest per-axis standard error, from the spread of the batch means.)";
  if (!result.points.empty()) page.after_results_md = session_study_theory(study, page);
  page.fdi_md = session_study_fdi(report, result);
  page.fdi_truth_known = study.fdi_truth_known;
  page.verdict_md =
      "## Where the method was right\n\n"
      "No verdict on the brief's conclusions is given for a recording. Their tests (fixed in "
      "`estimators/src/study_claims.cpp`) read a simulated sweep of R's diagonal, of ‖R‖, of D or of an "
      "input's frequency, with a known truth and many runs; a recording's table positions sweep none of "
      "those. What a recording does show is above: each estimator's variance against least squares' at "
      "every position, and the measured variances against the closed forms of the recording's R. The "
      "built-in studies that test the conclusions are named by `redlab study --list`.\n\n";
  page.reproduce_md = "- The same numbers again (a replay is deterministic): `" + prov.command + "`\n";
  page.variance_plot_title = "Error variance per table position";
  page.systematic_plot_title = "Systematic error: what the position repeats";
  page.systematic_caption = "The error each position repeats (log scale): the bias's size, with the noise's share "
                            "taken off. Estimators with none beyond noise have no point here.";
  return write_study_page(page, result, dir);
}

}  // namespace redlab::app
