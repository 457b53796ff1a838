#include "report/session_report_writer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <fmt/format.h>

#include "redlab/estimators/types.hpp"
#include "redlab/gui/line_plot.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "report/report_files.hpp"
#include "report/report_plots.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;
constexpr std::size_t kSessionEstimators = estimators::kBankEstimatorCount;
constexpr const char* kSessionAxes = "xyz";

/// "S3" for a sensor index, "-" for none.
std::string session_sensor_name(const rig::SessionReport& r, int sensor) {
  return sensor >= 0 && static_cast<std::size_t>(sensor) < r.sensor_names.size()
             ? r.sensor_names[static_cast<std::size_t>(sensor)]
             : std::string("-");
}

/// The channels of a mask as "0 1 2 3 5", for a CSV cell.
std::string session_mask_text(const estimators::ChannelMask& m) {
  std::string out;
  for (int c = 0; c < kMaxChannels; ++c) {
    if (m.test(c)) out += (out.empty() ? "" : " ") + std::to_string(c);
  }
  return out;
}

double session_t(std::int64_t time_ns, const rig::SessionReport& r) {
  return static_cast<double>(time_ns - r.metadata.session_clock_zero_ns) * 1e-9;
}

std::string session_duration_text(double s) {
  if (s < 60.0) return fmt::format("{:.2f} s", s);
  const auto total = static_cast<long long>(std::llround(s));
  if (total < 3600) return fmt::format("{} min {} s ({:.1f} s)", total / 60, total % 60, s);
  return fmt::format("{} h {} min ({:.0f} s)", total / 3600, (total % 3600) / 60, s);
}

std::string session_or_none(const std::string& s) { return s.empty() ? std::string("—") : s; }

/// "±" form of a value and its SE in a table cell: "1.23e-05 ± 4.5e-06".
std::string session_pm(double x, double se) { return report_number(x) + " ± " + report_number(se); }

// ---------------------------------------------------------------------------------------------
// CSV tables

std::string session_csv_positions(const rig::SessionReport& r) {
  std::string out = "position,start_s,end_s,roll_deg,pitch_deg,commanded_roll_deg,commanded_pitch_deg,"
                    "f_true_x_mps2,f_true_y_mps2,f_true_z_mps2,position_sets,estimator,sets,invalid_sets,batches";
  for (const char a : std::string(kSessionAxes)) {
    out += fmt::format(",bias_{0}_mps2,bias_{0}_se_mps2,variance_{0}_m2ps4,variance_{0}_se_m2ps4", a);
  }
  out += ",rms_mps2\n";
  for (const rig::ReportPosition& p : r.positions) {
    for (const rig::ReportEstimatorStats& e : p.estimators) {
      out += fmt::format("{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}", p.number, csv_number(p.start_s),
                         csv_number(p.end_s), csv_number(p.actual.roll_rad * kRadToDeg),
                         csv_number(p.actual.pitch_rad * kRadToDeg),
                         p.commanded ? csv_number(p.commanded->roll_rad * kRadToDeg) : std::string(),
                         p.commanded ? csv_number(p.commanded->pitch_rad * kRadToDeg) : std::string(),
                         csv_number(p.f_true_inB.x()), csv_number(p.f_true_inB.y()), csv_number(p.f_true_inB.z()),
                         p.sets, csv_field(std::string(e.name)), e.sets, e.invalid_sets, e.batches);
      for (const rig::ReportAxisStats& a : e.axis) {
        out += fmt::format(",{},{},{},{}", csv_number(a.bias_mps2), csv_number(a.bias_se_mps2),
                           csv_number(a.variance_m2ps4), csv_number(a.variance_se_m2ps4));
      }
      out += "," + csv_number(e.rms_mps2) + "\n";
    }
  }
  return out;
}

std::string session_csv_fdi(const rig::SessionReport& r) {
  std::string out = "t_s,kind,sensor,samples_in_alarm,statistic,threshold,glr_best,glr_second,working_channels\n";
  for (const rig::FdiEvent& e : r.run.fdi_events) {
    out += fmt::format("{},{},{},{},{},{},{},{},{}\n", csv_number(session_t(e.time_ns, r)), to_string(e.kind),
                       csv_field(e.sensor >= 0 ? session_sensor_name(r, e.sensor) : std::string()),
                       e.samples_in_alarm, csv_number(e.statistic), csv_number(e.threshold), csv_number(e.glr_best),
                       csv_number(e.glr_second), session_mask_text(e.mask));
  }
  return out;
}

/// Header of the link counters' columns: link_stats_column() of every kLinkCounterFields entry.
std::string session_link_columns() {
  std::string out;
  for (std::size_t i = 0; i < rig::kLinkCounterFields.size(); ++i) out += "," + rig::link_stats_column(i);
  return out;
}

std::string session_link_values(const rig::LinkStats& s) {
  std::string out;
  for (const rig::LinkCounterField& f : rig::kLinkCounterFields) out += fmt::format(",{}", s.*f.member);
  return out;
}

std::string session_csv_link_losses(const rig::SessionReport& r) {
  std::string out = "from_s,to_s" + session_link_columns() + ",recorder_dropped\n";
  for (const rig::ReportLinkLoss& l : r.link_losses) {
    out += csv_number(l.from_s) + "," + csv_number(l.to_s) + session_link_values(l.delta) +
           fmt::format(",{}\n", l.recorder_dropped);
  }
  return out;
}

std::string session_csv_link_stats(const rig::SessionReport& r) {
  std::string out = "t_s" + session_link_columns() + ",tap_dropped,max_queue_depth\n";
  for (const rig::RecordedLinkStats& l : r.link_stats) {
    out += csv_number(l.t_s) + session_link_values(l.link) + fmt::format(",{},{}\n", l.tap_dropped, l.max_queue_depth);
  }
  return out;
}

std::string session_csv_trace(const rig::SessionReport& r) {
  const rig::ReportTrace& t = r.trace;
  std::string out = "t_s,sets,truth_x_mps2,truth_y_mps2,truth_z_mps2";
  for (const std::string_view name : rig::kBankEstimatorNames) {
    for (const char a : std::string(kSessionAxes)) out += fmt::format(",{}_{}_mps2", name, a);
  }
  for (const std::string_view name : rig::kBankEstimatorNames) out += fmt::format(",{}_error_rms_mps2", name);
  out += ",parity_max,parity_mean,threshold\n";
  for (std::size_t i = 0; i < t.t_s.size(); ++i) {
    out += fmt::format("{},{},{},{},{}", csv_number(t.t_s[i]), t.sets[i], csv_number(t.truth_inB[i].x()),
                       csv_number(t.truth_inB[i].y()), csv_number(t.truth_inB[i].z()));
    for (std::size_t k = 0; k < kSessionEstimators; ++k) {
      for (int a = 0; a < 3; ++a) out += "," + csv_number(t.estimate_inB[k][i](a));
    }
    for (std::size_t k = 0; k < kSessionEstimators; ++k) out += "," + csv_number(t.error_rms_mps2[k][i]);
    out += "," + csv_number(t.parity_max[i]) + "," + csv_number(t.parity_mean[i]) + "," + csv_number(t.threshold[i]) +
           "\n";
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Plots

gui::PlotSeries session_series(std::string label, const std::vector<double>& x, const std::vector<double>& y) {
  gui::PlotSeries s;
  s.label = std::move(label);
  s.x = x;
  s.y = y;
  return s;
}

gui::LinePlot session_estimates_plot(const rig::SessionReport& r, int axis) {
  const rig::ReportTrace& t = r.trace;
  gui::LinePlot plot;
  plot.title = fmt::format("Estimates of f_{} against the table's truth", kSessionAxes[axis]);
  plot.x_label = "session time (s)";
  plot.y_label = fmt::format("specific force f_{} in block axes (m/s²)", kSessionAxes[axis]);
  std::vector<double> truth;
  for (const Vec3& v : t.truth_inB) truth.push_back(v(axis));
  plot.series.push_back(session_series("table's truth", t.t_s, truth));
  for (std::size_t k = 0; k < kSessionEstimators; ++k) {
    std::vector<double> y;
    for (const Vec3& v : t.estimate_inB[k]) y.push_back(v(axis));
    plot.series.push_back(session_series(kEstimatorDisplayNames[k], t.t_s, y));
  }
  return plot;
}

gui::LinePlot session_error_plot(const rig::SessionReport& r) {
  const rig::ReportTrace& t = r.trace;
  gui::LinePlot plot;
  plot.title = "Error of each estimator against the table's truth (table at rest)";
  plot.x_label = "session time (s)";
  plot.y_label = "rms of |f_est - f_true| over the bin (m/s²)";  // VTK's font has no ‖ or combining hat
  plot.log_y = true;
  for (std::size_t k = 0; k < kSessionEstimators; ++k) {
    plot.series.push_back(session_series(kEstimatorDisplayNames[k], t.t_s, t.error_rms_mps2[k]));
  }
  return plot;
}

gui::LinePlot session_parity_plot(const rig::SessionReport& r) {
  const rig::ReportTrace& t = r.trace;
  gui::LinePlot plot;
  plot.title = "Parity statistic |p|² and the detector's threshold";
  plot.x_label = "session time (s)";
  plot.y_label = "|p|² (1)";
  plot.log_y = true;
  plot.series.push_back(session_series("|p|², largest in the bin", t.t_s, t.parity_max));
  plot.series.push_back(session_series("|p|², mean over the bin", t.t_s, t.parity_mean));
  plot.series.push_back(session_series("threshold (chi² quantile)", t.t_s, t.threshold));
  return plot;
}

bool session_any_finite(const std::vector<double>& v) {
  return std::any_of(v.begin(), v.end(), [](double x) { return std::isfinite(x) && x > 0.0; });
}

// ---------------------------------------------------------------------------------------------
// report.md

std::string session_section(const rig::SessionReport& r) {
  const rig::SessionMetadata& m = r.metadata;
  std::string md = "## Session\n\n| | |\n|---|---|\n";
  md += "| file | `" + r.file.string() + "` |\n";
  md += "| lab | " + session_or_none(m.lab) + " |\n";
  md += "| group | " + session_or_none(m.group) + " |\n";
  md += "| operator | " + session_or_none(m.operator_name) + " |\n";
  md += "| rig | " + session_or_none(m.rig) + (m.rig_file.empty() ? "" : " (`" + m.rig_file + "`)") + " |\n";
  md += fmt::format("| block | {} ({} channels) |\n", session_or_none(m.block), m.channels);
  md += "| software | " + session_or_none(m.software) + " |\n";
  md += "| seed | " + (m.seed ? std::to_string(*m.seed) : std::string("— (a real rig)")) + " |\n";
  md += "| start | " + session_or_none(m.start_utc) + " |\n";
  md += "| end | " +
        (m.end_utc.empty() ? std::string("— (not closed: the recording crashed or is still running)")
                           : m.end_utc + (m.end_reason.empty() ? "" : " (" + m.end_reason + ")")) +
        " |\n";
  md += "| duration | " + session_duration_text(r.duration_s) + " of sample sets |\n";
  md += fmt::format("| sample sets | {}{} |\n", r.counts.sets,
                    m.rate_Hz > 0.0 ? fmt::format(" at {} Hz", m.rate_Hz) : std::string());
  if (r.calibrations.empty()) {
    md += "| calibration | — (none recorded) |\n";
  }
  for (const rig::SessionCalibration& c : r.calibrations) {
    const std::string what = c.source == rig::SessionCalibration::Source::kFile
                                 ? "calibration file `" + c.path + "`: " + c.description
                                 : c.description;
    md += fmt::format("| calibration{} | {} |\n", c.t_s > 0.0 ? fmt::format(" from {:.3f} s", c.t_s) : "", what);
  }
  if (!m.source.empty()) md += "| source | " + m.source + " |\n";
  md += "\n";
  return md;
}

std::string session_replay_section(const rig::SessionReport& r) {
  const rig::ReplayRun& run = r.run;
  std::string md = "## Replay\n\n";
  md += fmt::format("The file was replayed through the same pipeline as the live session, as recorded (the "
                    "file's block, conversion, noise, detector settings and table polls), as fast as possible: "
                    "{} of {} sets in {:.2f} s{}.\n\n",
                    run.stats.samples, r.counts.sets, run.wall_s,
                    run.wall_s > 0.0 ? fmt::format(" ({:.1f}× real time)", r.duration_s / run.wall_s) : "");
  if (!run.failure.empty()) md += "**The replay stopped early:** " + run.failure + "\n\n";
  bool same = run.fdi_events.size() == r.recorded_fdi_events.size();
  for (std::size_t i = 0; same && i < run.fdi_events.size(); ++i) {
    same = rig::identical(run.fdi_events[i], r.recorded_fdi_events[i]);
  }
  md += same ? fmt::format("The replay reproduces the live session's {} FDI event(s) exactly.\n\n",
                           r.recorded_fdi_events.size())
             : fmt::format("The replay does **not** reproduce the live session's FDI events ({} recorded, {} "
                           "replayed); the events below are the replay's.\n\n",
                           r.recorded_fdi_events.size(), run.fdi_events.size());
  for (const std::string& n : r.notes) md += "- note: " + n + "\n";
  for (const std::string& c : r.caveats) md += "- caveat: " + c + "\n";
  if (!r.notes.empty() || !r.caveats.empty()) md += "\n";
  return md;
}

std::string session_positions_section(const rig::SessionReport& r) {
  std::string md = "## Table positions\n\n";
  md += fmt::format("{} sets with the table at rest (they have a truth), {} with the table moving, {} without "
                    "a known table state.\n\n",
                    r.sets_at_rest, r.sets_moving, r.sets_without_truth);
  if (r.positions.empty()) {
    return md + "**There is no truth to compare against:** the table was never at rest at one attitude "
                "for two poll intervals in a row, so no estimator's bias or variance can be taken. The "
                "FDI events, the link and the plots of the estimates below still hold.\n\n";
  }
  md += "A position is a span of sets with the table at rest at one attitude (rig/session_report.hpp).\n\n";
  md += "| position | from (s) | to (s) | roll, pitch (°) | commanded (°) | f_true (m/s²) | sets |\n"
        "|---|---|---|---|---|---|---|\n";
  for (const rig::ReportPosition& p : r.positions) {
    md += fmt::format("| {} | {:.3f} | {:.3f} | {:.3f}, {:.3f} | {} | ({:.4f}, {:.4f}, {:.4f}) | {} |\n", p.number,
                      p.start_s, p.end_s, p.actual.roll_rad * kRadToDeg, p.actual.pitch_rad * kRadToDeg,
                      p.commanded ? fmt::format("{:.3f}, {:.3f}", p.commanded->roll_rad * kRadToDeg,
                                                p.commanded->pitch_rad * kRadToDeg)
                                  : std::string("—"),
                      p.f_true_inB.x(), p.f_true_inB.y(), p.f_true_inB.z(), p.sets);
  }
  md += "\n## Bias and variance against the truth\n\n";
  md += fmt::format("Per position, estimator and block axis, the error f̂ − f_true: its mean (bias, m/s²) and "
                    "variance ((m/s²)²), each ± one standard error taken from {} batches of equal duration (the "
                    "study's reduction, with batches in place of runs). rms is √(mean ‖f̂ − f_true‖²).\n\n",
                    rig::kReportBatches);
  for (const rig::ReportPosition& p : r.positions) {
    md += fmt::format("### Position {}: roll {:.3f}°, pitch {:.3f}°, {} sets\n\n", p.number,
                      p.actual.roll_rad * kRadToDeg, p.actual.pitch_rad * kRadToDeg, p.sets);
    md += "| estimator | bias x | bias y | bias z | variance x | variance y | variance z | rms (m/s²) |\n"
          "|---|---|---|---|---|---|---|---|\n";
    for (std::size_t k = 0; k < kSessionEstimators; ++k) {
      const rig::ReportEstimatorStats& e = p.estimators[k];
      md += "| " + std::string(kEstimatorDisplayNames[k]) + " |";
      for (const rig::ReportAxisStats& a : e.axis) md += " " + session_pm(a.bias_mps2, a.bias_se_mps2) + " |";
      for (const rig::ReportAxisStats& a : e.axis) md += " " + session_pm(a.variance_m2ps4, a.variance_se_m2ps4) + " |";
      md += " " + report_number(e.rms_mps2) + (e.invalid_sets > 0 ? fmt::format(" ({} sets without an estimate)", e.invalid_sets) : "") + " |\n";
    }
    md += "\n";
  }
  return md;
}

std::string session_fdi_section(const rig::SessionReport& r) {
  const rig::RunStatsView& s = r.run.stats;
  std::string md = "## Fault detection\n\n";
  md += fmt::format("Threshold {:.3f} (parity dimension {}); {} instant alarm(s), {} alarm(s) ({} cleared), {} "
                    "isolation(s); mean ‖p‖² {:.3f} while monitoring, largest {:.4g}.\n\n",
                    s.last_threshold, s.last_dof, s.instant_alarms, s.alarms, s.alarms_cleared, s.isolations,
                    s.mean_statistic(), s.statistic_max);
  if (r.run.fdi_events.empty()) return md + "No FDI event (no fault confirmed, no sensor isolated).\n\n";
  md += "| time (s) | event | sensor | sets in alarm | ‖p‖² | threshold |\n|---|---|---|---|---|---|\n";
  for (const rig::FdiEvent& e : r.run.fdi_events) {
    md += fmt::format("| {:.3f} | {} | {} | {} | {:.4g} | {:.4g} |\n", session_t(e.time_ns, r), to_string(e.kind),
                      session_sensor_name(r, e.sensor), e.samples_in_alarm, e.statistic, e.threshold);
  }
  return md + "\n";
}

std::string session_link_section(const rig::SessionReport& r) {
  std::string md = "## Link\n\n";
  if (r.link_final) {
    md += fmt::format("The live link at the end of the recording ({:.3f} s): {} sets lost; {}. The recorder's "
                      "tap dropped {} set(s) (its queue held {} at most).\n\n",
                      r.link_final->t_s, r.link_final->link.sets_lost(), rig::link_counters_text(r.link_final->link),
                      r.link_final->tap_dropped, r.link_final->max_queue_depth);
  } else {
    md += "The file holds no link statistics.\n\n";
  }
  if (r.span.seq_breaks > 0) {
    md += fmt::format("The recorded sets' sequence numbers break {} time(s), {} number(s) missing.\n\n",
                      r.span.seq_breaks, r.span.seq_missing);
  }
  if (r.link_losses.empty()) {
    md += "No link losses: no interval of the recorded link statistics lost a set, a frame or the device.\n\n";
  } else {
    md += "| from (s) | to (s) | sets missed | gaps | incomplete | queue overflows | CRC errors | malformed | "
          "disconnects | recorder dropped |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for (const rig::ReportLinkLoss& l : r.link_losses) {
      const rig::LinkStats& d = l.delta;
      md += fmt::format("| {:.3f} | {:.3f} | {} | {} | {} | {} | {} | {} | {} | {} |\n", l.from_s, l.to_s,
                        d.sets_missed, d.sequence_gaps, d.incomplete_sets, d.queue_overflows, d.crc_errors,
                        d.malformed, d.disconnects, l.recorder_dropped);
    }
    md += "\n";
  }
  if (!r.link_events.empty()) {
    md += "Component, table and recorder events:\n\n";
    for (const rig::RecordedEvent& e : r.link_events) {
      md += fmt::format("- {:.3f} s, {} ({}): {}\n", e.t_s, e.source, to_string(e.kind), e.text);
    }
    md += "\n";
  }
  return md;
}

}  // namespace

std::vector<fs::path> write_session_report(const rig::SessionReport& r, const std::string& command,
                                           const fs::path& dir) {
  make_report_dir(dir);
  std::vector<fs::path> written;
  const auto table = [&](const char* name, const std::string& text) {
    write_report_file(dir / name, text);
    written.push_back(dir / name);
  };
  // Tables first: they are the record, the plots only show it.
  table("positions.csv", session_csv_positions(r));
  table("fdi_events.csv", session_csv_fdi(r));
  table("link_losses.csv", session_csv_link_losses(r));
  table("link_stats.csv", session_csv_link_stats(r));
  table("trace.csv", session_csv_trace(r));

  const std::string bins = fmt::format(
      "Each point is one of at most {} bins of {:.3g} s over the recording", rig::kReportPlotBins, r.trace.bin_s);
  std::vector<ReportFigure> figures;
  if (!r.trace.t_s.empty()) {
    for (int a = 0; a < 3; ++a) {
      figures.push_back({fmt::format("estimates-{}.png", kSessionAxes[a]), session_estimates_plot(r, a),
                         fmt::format("The six estimates of f_{} and the table's truth (moving or at rest). {}: the "
                                     "mean estimate of the bin's sets.",
                                     kSessionAxes[a], bins)});
    }
    bool any_error = false;
    for (const std::vector<double>& e : r.trace.error_rms_mps2) any_error = any_error || session_any_finite(e);
    if (any_error) {
      figures.push_back({"error.png", session_error_plot(r),
                         bins + ": the rms error norm of the bin's sets with the table at rest (log scale; gaps "
                                "while the table moves)."});
    }
    if (session_any_finite(r.trace.parity_max)) {
      figures.push_back({"parity.png", session_parity_plot(r),
                         bins + ": the largest ‖p‖² of the bin (a single set above the threshold shows), its mean, "
                                "and the threshold in force (log scale)."});
    }
  }
  const std::string plot_failure = render_report_figures(figures, dir, written);

  std::string md = "# Session report: " + r.file.filename().string() + "\n\n";
  md += session_section(r);
  md += session_replay_section(r);
  md += session_positions_section(r);
  md += session_fdi_section(r);
  md += session_link_section(r);
  if (!figures.empty()) md += "## Plots\n\n" + report_figures_markdown(figures, plot_failure);
  md += "## Files and reproduction\n\n";
  md += "- `positions.csv`: per position and estimator, bias ± SE and variance ± SE per axis; `fdi_events.csv`: "
        "the detector's events; `link_losses.csv`: the intervals that lost sets; `link_stats.csv`: the live "
        "link's counters over time; `trace.csv`: the series of the plots.\n";
  md += "- The same report again (the replay is deterministic): `" + command + "`\n";
  write_report_file(dir / "report.md", md);
  written.insert(written.begin(), dir / "report.md");
  if (!plot_failure.empty()) {
    throw std::runtime_error("the tables and report.md are written, but the plots are not: " + plot_failure);
  }
  return written;
}

}  // namespace redlab::app
