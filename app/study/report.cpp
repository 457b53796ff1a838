#include "study/report.hpp"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <optional>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>

#include "redlab/gui/line_plot.hpp"
#include "redlab/gui/offscreen_display.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;

/// Display names of the estimators, in bank order.
const std::array<const char*, estimators::kBankEstimatorCount> kDisplay{
    "no redundancy (4)", "least squares (5)", "max likelihood (6)",
    "Bayesian (7)",      "Kalman (8)-(9)",    "neural net"};

std::string sci(double x) {
  if (std::isnan(x)) return "n/a";
  if (std::isinf(x)) return x > 0 ? "∞" : "−∞";
  return fmt::format("{:.3g}", x);
}

/// CSV numbers: full precision, empty for NaN (spreadsheets read an empty cell as missing).
std::string csv(double x) {
  if (std::isnan(x)) return "";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  return fmt::format("{}", x);
}

std::string csv_text(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

/// Writes `text` to `path` through a temporary file and a rename.
void write_file(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) {
      throw std::runtime_error(path.string() + ": cannot create the file (" + std::strerror(errno) +
                               "); check that the directory is writable");
    }
    out << text;
    out.flush();
    if (!out) {
      const std::string why = std::strerror(errno);
      out.close();
      std::error_code ec;
      fs::remove(tmp, ec);
      throw std::runtime_error(path.string() + ": writing failed (" + why +
                               "); is the disk full? Nothing was replaced");
    }
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw std::runtime_error(path.string() + ": cannot rename the finished file into place (" +
                             ec.message() + ")");
  }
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
  for (std::size_t e = 0; e < estimators::kBankEstimatorCount; ++e) {
    gui::PlotSeries s;
    s.label = kDisplay[e];
    for (std::size_t j = 0; j < r.points.size(); ++j) {
      s.x.push_back(plot_x(r, j));
      s.y.push_back(y(r.points[j].estimators[e]));
    }
    plot.series.push_back(std::move(s));
  }
  return plot;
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
  md += fmt::format("| process noise of the truth | ‖D‖ = {} (m/s²)² per step |\n", c.D.norm());
  md += "| Kalman filter's D | " +
        (c.kalman_D ? fmt::format("{} (m/s²)² per step", c.kalman_D->norm())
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
  for (const char* name : kDisplay) md += std::string(" ") + name + " |";
  md += "\n|---|";
  for (std::size_t e = 0; e < estimators::kBankEstimatorCount; ++e) md += "---|";
  md += "\n";
  for (const estimators::StudyPoint& p : r.points) {
    md += "| " + p.label + " |";
    for (const estimators::EstimatorStats& s : p.estimators) md += " " + cell(s) + " |";
    md += "\n";
  }
  return md + "\n";
}

std::string results_table(const estimators::StudyResult& r) {
  std::string md = estimator_table(
      r, "Mean error variance ((m/s²)², mean over the three axes) and ratio to LS",
      [](const estimators::EstimatorStats& s) {
        return sci(s.mean_variance_m2ps4) + " (" + fmt::format("{:.3f}", s.variance_ratio_to_ls) + ")";
      });
  md += estimator_table(r, "Systematic error (m/s²): the part of the error every run repeats",
                        [](const estimators::EstimatorStats& s) { return sci(s.systematic_rms_mps2); });
  md += "(A model error along a table profile, or a lag behind a deterministic input; the "
        "noise's share, variance/runs, is taken off, so 0 means none beyond noise.)\n\n";
  md += estimator_table(r, "Bias norm ‖mean error‖ (m/s²)", [](const estimators::EstimatorStats& s) {
    double se = 0.0;
    for (const estimators::AxisStats& a : s.axis) se = std::max(se, a.bias_se_mps2);
    return sci(s.bias_norm_mps2) + " ± " + sci(se);
  });
  return md + "(± the largest per-axis standard error, from the spread of the run means.)\n\n";
}

std::string csv_summary(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,mean_variance_m2ps4,variance_ratio_to_ls,variance_ratio_se,"
                    "bias_norm_mps2,bias_ratio_to_ls,systematic_rms_mps2,samples,invalid_samples\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats& s : p.estimators) {
      out += fmt::format("{},{},{},{},{},{},{},{},{},{},{},{}\n", j, csv(p.x), csv_text(p.label), s.name,
                         csv(s.mean_variance_m2ps4), csv(s.variance_ratio_to_ls), csv(s.variance_ratio_se),
                         csv(s.bias_norm_mps2), csv(s.bias_ratio_to_ls), csv(s.systematic_rms_mps2), s.samples,
                         s.invalid_samples);
    }
  }
  return out;
}

std::string csv_axes(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,axis,bias_mps2,bias_se_mps2,variance_m2ps4,variance_se_m2ps4,"
                    "systematic_rms_mps2,rms_mps2\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats& s : p.estimators) {
      for (std::size_t a = 0; a < 3; ++a) {
        const estimators::AxisStats& x = s.axis[a];
        out += fmt::format("{},{},{},{},{},{},{},{},{},{},{}\n", j, csv(p.x), csv_text(p.label), s.name, "xyz"[a],
                           csv(x.bias_mps2), csv(x.bias_se_mps2), csv(x.variance_m2ps4),
                           csv(x.variance_se_m2ps4), csv(x.systematic_rms_mps2), csv(x.rms_mps2));
      }
    }
  }
  return out;
}

std::string csv_harmonics(const estimators::StudyResult& r) {
  std::string out = "point,x,label,estimator,axis,frequency_hz,gain,lag_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    for (const estimators::EstimatorStats& s : p.estimators) {
      for (const estimators::HarmonicResponse& h : s.harmonics) {
        out += fmt::format("{},{},{},{},{},{},{},{}\n", j, csv(p.x), csv_text(p.label), s.name, "xyz"[h.axis],
                           csv(h.frequency_hz), csv(h.gain), csv(h.lag_s));
      }
    }
  }
  return out;
}

std::string csv_fdi(const estimators::StudyResult& r) {
  std::string out = "point,x,label,samples,alarms,false_alarms,false_alarm_rate,runs_with_isolation,"
                    "correct_isolations,false_isolations,mean_isolation_delay_s\n";
  for (std::size_t j = 0; j < r.points.size(); ++j) {
    const estimators::StudyPoint& p = r.points[j];
    const estimators::FdiStats& f = p.fdi;
    out += fmt::format("{},{},{},{},{},{},{},{},{},{},{}\n", j, csv(p.x), csv_text(p.label), f.samples, f.alarms,
                       f.false_alarms, csv(f.false_alarm_rate), f.runs_with_isolation, f.correct_isolations,
                       f.false_isolations, csv(f.mean_isolation_delay_s));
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
    md += "  - numbers: " + v.evidence + "\n";
  }
  return md + "\n";
}

}  // namespace

std::vector<fs::path> write_study_report(const estimators::StudyDefinition& study, const estimators::StudyResult& result,
                                         const std::vector<estimators::ClaimVerdict>& verdicts,
                                         const StudyProvenance& prov, const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) {
    throw std::runtime_error(dir.string() + ": cannot create the output directory (" +
                             (ec ? ec.message() : std::string("a file of that name exists")) +
                             "); give --out a directory you can write");
  }
  std::vector<fs::path> written;
  const bool has_harmonics = !result.points.empty() && !result.points.front().estimators[0].harmonics.empty();
  const bool has_fdi = study.base.fault.has_value();

  // Tables first: they are the record, the plots only show it.
  write_file(dir / "summary.csv", csv_summary(result));
  written.push_back(dir / "summary.csv");
  write_file(dir / "axes.csv", csv_axes(result));
  written.push_back(dir / "axes.csv");
  if (has_harmonics) {
    write_file(dir / "harmonics.csv", csv_harmonics(result));
    written.push_back(dir / "harmonics.csv");
  }
  write_file(dir / "fdi.csv", csv_fdi(result));
  written.push_back(dir / "fdi.csv");

  // The plots.
  struct Figure {
    std::string file;
    gui::LinePlot plot;
    std::string caption;
  };
  std::vector<Figure> figures;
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
  std::string plot_failure;
  try {
    const gui::OffscreenDisplay display;  // one X server for all plots (a private Xvfb if needed)
    for (const Figure& f : figures) {
      gui::write_png(f.plot, dir / f.file);
      written.push_back(dir / f.file);
    }
  } catch (const std::exception& e) {
    plot_failure = e.what();
  }

  // The report.
  std::string md = "# " + study.title + "\n\n";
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
  if (has_fdi) {
    md += "### Fault detection\n\n| point | false alarms | correct isolations | false isolations | mean delay (ms) |\n|---|---|---|---|---|\n";
    for (const estimators::StudyPoint& p : result.points) {
      md += fmt::format("| {} | {} | {} of {} runs | {} | {} |\n", p.label, p.fdi.false_alarms,
                        p.fdi.correct_isolations, result.runs, p.fdi.false_isolations,
                        sci(p.fdi.mean_isolation_delay_s * 1e3));
    }
    md += "\n";
  }
  if (plot_failure.empty()) {
    for (const Figure& f : figures) md += "![" + f.plot.title + "](" + f.file + ")\n\n" + f.caption + "\n\n";
  } else {
    md += "**The plots could not be rendered:** " + plot_failure + "\n\n";
  }
  md += verdict_section(verdicts);
  md += "## Files and reproduction\n\n";
  md += "- `summary.csv`: per point and estimator; `axes.csv`: per axis, with standard errors;";
  md += has_harmonics ? " `harmonics.csv`: gain and lag;" : "";
  md += " `fdi.csv`: the detector.\n";
  md += "- The same numbers again, on any number of threads: `" + prov.command + "`\n";
  write_file(dir / "report.md", md);
  written.insert(written.begin(), dir / "report.md");
  if (!plot_failure.empty()) {
    throw std::runtime_error("the tables and report.md are written, but the plots are not: " + plot_failure);
  }
  return written;
}

}  // namespace redlab::app
