// `redlab calibrate`: the calibration wizard (rig/calibration_wizard.hpp) on the simulated rig or
// a rig file, shown on the terminal. Argument handling and presentation only: the plan is
// resolved by rig::make_calibration_plan, checked and predicted by the wizard, and the bench is a
// rig::Session. The page is app/docs/calibrate.md.
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <system_error>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/calibration_plan.hpp"
#include "redlab/rig/calibration_wizard.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/table_free_run.hpp"
#include "redlab/rig/table_text.hpp"
#include "redlab/rig/toml_writing.hpp"
#include "run/terminal.hpp"
#include "version_line.hpp"

namespace redlab::app {
namespace {

using estimators::number_text;

/// Progress redraw period on a terminal; plain output prints a line per change of position.
constexpr std::chrono::milliseconds kFramePeriod{200};
/// Width of the progress bar (characters).
constexpr int kBarWidth = 24;

struct CalibrateArgs {
  std::string plan{"12"};
  double seconds{10.0};
  std::string rig;
  std::string block{"n4-octa"};
  std::uint64_t seed{1};
  double rate_Hz{100.0};
  bool no_unit_spread{false};
  double table_speed_deg_s{30.0};
  std::string out;
  std::string write_plan;
  bool predict{false};
  std::string on_failure{"ask"};
  int max_retries{2};
  bool table_free{false};
  bool quadratic{false};
  bool table_offsets{false};
  std::string record;      ///< --record FILE: the session file the wizard's session is recorded into
  bool force{false};       ///< --force: replace an existing --record file
  bool no_record{false};   ///< --no-record: do not record the wizard's session
  std::vector<double> table_tilt_deg;  ///< simulated rig: its table's offsets (roll, pitch) in degrees
  std::string from;
  CLI::Option* rig_opt{nullptr};
  CLI::Option* seconds_opt{nullptr};
  CLI::Option* rate_opt{nullptr};
};

/// `v` with `decimals` digits after the point, for the tables.
std::string fixed(double v, int decimals) { return fmt::format("{:.{}f}", v, decimals); }

std::string duration_text(double s) {
  const long t = std::lround(std::max(0.0, s));
  return t >= 60 ? fmt::format("{}m{:02d}s", t / 60, t % 60) : fmt::format("{}s", t);
}

/// Everything the command works with before the table moves.
struct Bench {
  std::optional<rig::SessionConfig> session;
  bool simulated{true};
  std::string rig_name;
  Mat3 R_BtoT{Mat3::Identity()};
  rig::TableLimits limits{};
  bool limits_known{true};
  rig::ExpectedChannels expected;
  double speed_rad_s{0.0};
};

Bench make_bench(const CalibrateArgs& a) {
  if (!(a.rate_Hz > 0.0)) throw UsageError(fmt::format("--rate {} must be a positive number of sample sets per second", number_text(a.rate_Hz)));
  Bench b;
  try {
    if (a.rig_opt->count() == 0) {
      if (!(a.table_speed_deg_s > 0.0) || a.table_speed_deg_s > 600.0) {
        throw UsageError(fmt::format("--table-speed {} is out of range; give the simulated table's top speed in °/s, "
                                     "above 0 and at most 600",
                                     number_text(a.table_speed_deg_s)));
      }
      rig::SimBenchOptions o;
      o.block = a.block;
      o.rate_Hz = a.rate_Hz;
      o.seed = a.seed;
      // The simulated units carry their seeded spread, so there is something to find; the
      // session converts with the datasheet figures, what is known before a calibration.
      o.unit_spread = !a.no_unit_spread;
      o.nominal = o.unit_spread;
      o.exe = "/proc/self/exe";
      if (!a.table_tilt_deg.empty()) o.table_tilt = table_tilt(a.table_tilt_deg);
      b.session = rig::simulated_session_config(o);
      auto& spec = std::get<rig::SimProcessSpec>(b.session->sim);
      spec.args.push_back("--table-speed");
      spec.args.push_back(number_text(a.table_speed_deg_s));
      b.rig_name = "simulated rig";
      b.limits = rig::TableModelConfig{}.limits;
      b.limits.max_speed_rad_s = a.table_speed_deg_s * kDegToRad;
      b.speed_rad_s = b.limits.max_speed_rad_s;
    } else {
      const rig::RigFile rig = rig::load_rig_file(a.rig);
      b.session = rig::rig_session_config(rig);
      b.session->rate_Hz = a.rate_Hz;
      // The board's rate makes the sensors' filters correlate successive samples: the expected
      // noise (and the detector) take that from the sensor models at --rate.
      b.session->pipeline.bank.fdi.noise_correlation =
          rig::nominal_noise_correlation(rig.block, rig.sensor_board.models, a.rate_Hz);
      b.simulated = false;
      b.rig_name = rig.name;
      b.R_BtoT = rig.R_BtoT;
      b.limits_known = rig.table.limits.has_value();
      if (rig.table.limits) b.limits = *rig.table.limits;
      b.speed_rad_s = b.limits_known ? b.limits.max_speed_rad_s : b.session->table.controller.default_speed_rad_s;
    }
    b.expected = rig::expected_channels(*b.session, a.rate_Hz);
  } catch (const rig::SessionSetupError& e) {
    throw UsageError(e.what());
  } catch (const rig::RigFileError& e) {
    throw UsageError(e.what());
  }
  return b;
}

rig::CalibrationPlan make_plan(const CalibrateArgs& a, const Bench& b) {
  rig::PlanRig r;
  r.block = b.session->pipeline.block;
  r.R_BtoT = b.R_BtoT;
  r.limits = b.limits;
  r.seconds = a.seconds;
  r.seconds_given = a.seconds_opt->count() > 0;
  r.noise = b.expected.noise;
  r.scale_counts_per_mps2 = b.expected.scale_counts_per_mps2;
  r.quadratic = a.quadratic;
  try {
    return rig::make_calibration_plan(a.plan, r);
  } catch (const rig::PlanSpecError& e) {
    throw UsageError(e.what());
  } catch (const rig::PlanFileError& e) {
    throw UsageError(e.what());
  } catch (const estimators::CalibrationPlanError& e) {
    throw UsageError(fmt::format("--plan {}: {}", a.plan, e.what()));
  }
}

bool se_has_quadratic(const estimators::PlanPrediction& p) { return !p.se.empty() && p.se.front().size() > 4; }

/// The plan, its positions and what it predicts, before anything moves.
void print_prediction(const rig::CalibrationPlan& plan, const rig::PlanCheck& check, const estimators::Block& block,
                      const rig::ExpectedChannels& e, const Bench& b) {
  std::printf("plan %s: %zu positions, %s s each at %s Hz (%d samples)\n", plan.name.c_str(), plan.positions.size(),
              number_text(check.seconds_each).c_str(), number_text(e.noise.sample_rate_Hz).c_str(),
              check.samples_each);
  for (std::size_t i = 0; i < plan.positions.size(); ++i) {
    const rig::PlanPosition& p = plan.positions[i];
    const Vec3& f = plan.f_inB[i];
    std::printf("  %2zu  %-22s %-30s f_inB (%+.3f, %+.3f, %+.3f) m/s²\n", i + 1, p.name.c_str(),
                rig::angles_text(p.angles).c_str(), f.x(), f.y(), f.z());
  }
  if (!b.limits_known) {
    std::printf("the rig file gives no [table.limits]: the table's own limits are checked once it is connected\n");
  }
  double lo = INFINITY;
  double hi = 0.0;
  for (int c = 0; c < block.channel_count(); ++c) {
    lo = std::min(lo, std::sqrt(e.noise.R(c, c)));
    hi = std::max(hi, std::sqrt(e.noise.R(c, c)));
  }
  std::printf("expected noise: %s … %s counts rms per sample, c = %s (the sensors' datasheet figures)\n",
              fixed(lo, 2).c_str(), fixed(hi, 2).c_str(), fixed(e.noise.c(0), 3).c_str());
  if (!check.prediction) return;
  std::printf("predicted standard errors (Cramér–Rao bound of the plan):\n");
  std::printf("  %-7s %-22s %-22s %-14s %-14s%s\n", "channel", "k (counts per m/s²)", "b (counts)", "tilt u (µrad)",
              "tilt w (µrad)", se_has_quadratic(*check.prediction) ? " q (counts per (m/s²)²)" : "");
  for (int c = 0; c < block.channel_count(); ++c) {
    const std::vector<double>& se = check.prediction->se[static_cast<std::size_t>(c)];
    const double k = e.scale_counts_per_mps2(c);
    const std::string ks = fmt::format("{} ({} ppm)", fixed(se[0], 3), fixed(se[0] / k * 1e6, 1));
    const std::string bs = fmt::format("{} ({} µg)", fixed(se[1], 3), fixed(se[1] / k / kGravity * 1e6, 1));
    std::printf("  %-7s %-22s %-22s %-14s %-14s%s\n", block.channel_label(c).c_str(), ks.c_str(), bs.c_str(),
                fixed(se[2] * 1e6, 1).c_str(), fixed(se[3] * 1e6, 1).c_str(),
                se.size() > 4 ? (" " + fmt::format("{:.3g}", se[4])).c_str() : "");
  }
  if (check.prediction->table_offsets_se) {
    std::printf("  table offsets (°): roll %s, pitch %s\n", fmt::format("{:.2g}", (*check.prediction->table_offsets_se)[0] * kRadToDeg).c_str(),
                fmt::format("{:.2g}", (*check.prediction->table_offsets_se)[1] * kRadToDeg).c_str());
  }
  std::fflush(stdout);
}

/// The fit's table: one line per channel with k, b, misalignment, tilts (± SE), residual rms, outliers.
void print_fit(const estimators::CalibrationFit& fit, const estimators::Block& block) {
  std::printf("  %-7s %-24s %-24s %-13s %-20s %-20s %-9s %s\n", "channel", "k (counts per m/s²)", "b (counts)",
              "misalign (°)", "tilt u (mrad)", "tilt w (mrad)", "rms (cts)", "outliers");
  for (int c = 0; c < block.channel_count(); ++c) {
    const estimators::ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
    const auto pm = [](double v, double se, int decimals) {
      return fmt::format("{} ± {}", fixed(v, decimals), fixed(se, decimals));
    };
    std::printf("  %-7s %-24s %-24s %-13s %-20s %-20s %-9s %zu%s\n", block.channel_label(c).c_str(),
                pm(ch.scale_counts_per_mps2, ch.se[0], 3).c_str(), pm(ch.bias_counts, ch.se[1], 2).c_str(),
                fixed(ch.misalignment_rad * kRadToDeg, 3).c_str(),
                pm(ch.tilt_u_rad * 1e3, ch.se[2] * 1e3, 3).c_str(), pm(ch.tilt_w_rad * 1e3, ch.se[3] * 1e3, 3).c_str(),
                fixed(ch.residual_rms_counts, 2).c_str(), ch.outliers.size(),
                fit.quadratic ? fmt::format("   q {:.4g} ± {:.2g} counts per (m/s²)²", ch.quadratic_counts_per_mps2_2,
                                            ch.se[4]).c_str()
                              : "");
  }
  if (fit.table_offsets) {
    const auto& o = *fit.table_offsets;
    const double corr = o.cov(0, 1) / std::sqrt(o.cov(0, 0) * o.cov(1, 1));
    std::printf("table offsets: roll %s ± %s °, pitch %s ± %s ° (correlation %s): the base's tilt (and the roll "
                "encoder's zero)\n",
                fixed(o.value.roll_rad * kRadToDeg, 4).c_str(), fixed(o.se[0] * kRadToDeg, 4).c_str(),
                fixed(o.value.pitch_rad * kRadToDeg, 4).c_str(), fixed(o.se[1] * kRadToDeg, 4).c_str(),
                fixed(corr, 2).c_str());
  }
  std::fflush(stdout);
}

void print_result(const rig::CalibrationResult& r, const estimators::Block& block) {
  const estimators::CalibrationFit& fit = r.fit;
  std::printf("calibration: %zu positions (%zu skipped), χ² %s on %d dof (misfit point %s per dof)%s\n", r.positions.size(),
              r.skipped.size(), fixed(fit.chi2, 2).c_str(), fit.dof,
              fixed(fit.chi2_per_dof_threshold, 2).c_str(),
              fit.se_inflation > 1.0 ? fmt::format("; standard errors × {}", fixed(fit.se_inflation, 2)).c_str() : "");
  std::printf("noise: from %lld samples in %d positions (dof %s)\n", r.noise.samples, r.noise.segments,
              number_text(r.noise.model.dof).c_str());
  print_fit(fit, block);
}

/// Where the wizard's session is recorded without --record: beside the calibration file, its stem
/// with "-session.sqlite" (cal.toml → cal-session.sqlite). An existing recording is never replaced:
/// the first of cal-session-2.sqlite, cal-session-3.sqlite … that does not exist is taken.
std::string calibrate_default_session_path(const std::string& out) {
  const std::filesystem::path p(out);
  const std::filesystem::path stem = p.parent_path() / p.stem();
  std::filesystem::path candidate = stem.string() + "-session.sqlite";
  for (int n = 2; std::filesystem::exists(candidate); ++n) {
    candidate = stem.string() + "-session-" + std::to_string(n) + ".sqlite";
  }
  return candidate.string();
}

/// `--table-free --from FILE`: a recording of still orientations of unknown attitude.
ExitCode calibrate_table_free(const CalibrateArgs& a) {
  if (a.from.empty()) {
    throw UsageError("--table-free needs --from FILE: a recording (time, then one column per channel; rig/docs/sample-file.md)");
  }
  if (a.out.empty()) throw UsageError("--out FILE is needed: the calibration file to write");
  const estimators::Block block = [&] {
    try {
      return rig::resolve_block(a.block);
    } catch (const std::exception& e) {
      throw UsageError(fmt::format("--block: {}", e.what()));
    }
  }();
  rig::SampleRecording rec = [&] {
    try {
      return rig::load_sample_file(a.from);
    } catch (const rig::SampleFileError& e) {
      throw UsageError(e.what());
    }
  }();
  std::printf("recording: %s: %d samples of %d channels at %s Hz (%s s)\n", a.from.c_str(), rec.sample_count(),
              rec.channel_count(), fixed(rec.sample_rate_Hz, 3).c_str(),
              fixed(rec.sample_count() / rec.sample_rate_Hz, 1).c_str());
  rig::TableFreeRun run = [&] {
    try {
      return rig::calibrate_table_free(rec, block);
    } catch (const estimators::CalibrationPlanError& e) {
      throw CommandError(kExitFailure, e.what());
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
  }();
  const estimators::CalibrationFit& fit = run.fit.calibration;
  std::printf("still intervals: %zu found in %d windows of %d samples\n", run.detection.intervals.size(),
              run.detection.windows, run.detection.window_samples);
  std::printf("calibration: table-free, %zu intervals, χ² %s on %d dof (misfit point %s per dof)%s; %s after %d steps\n",
              run.detection.intervals.size(), fixed(fit.chi2, 2).c_str(), fit.dof,
              fixed(fit.chi2_per_dof_threshold, 2).c_str(),
              fit.se_inflation > 1.0 ? fmt::format("; standard errors × {}", fixed(fit.se_inflation, 2)).c_str() : "",
              run.fit.converged ? "converged" : "NOT converged", run.fit.iterations);
  std::printf("gauge: %s's axis along its nominal direction, %s's in the plane of the two nominal axes "
              "(the block's orientation is not observable without a table)\n",
              block.channel_label(run.fit.gauge_channels[0]).c_str(), block.channel_label(run.fit.gauge_channels[1]).c_str());
  print_fit(fit, block);
  if (!run.fit.converged) {
    throw CommandError(kExitFailure, fmt::format("{}: the fit did not converge; no calibration written. Check that the "
                                                 "columns are the block's channels in order",
                                                 a.from));
  }
  try {
    rig::write_calibration_file(run.file, a.out);
  } catch (const rig::CalibrationFileError& e) {
    throw CommandError(kExitFailure, e.what());
  }
  std::printf("wrote %s\n", a.out.c_str());
  std::fflush(stdout);
  return kExitOk;
}

/// One line of the wizard's state: "[#####-----]  42%  position 3/12 '+y up' collecting 4.2/10 s  1m12s left".
std::string progress_line(const rig::WizardProgress& p, bool bar) {
  std::string line;
  if (bar) {
    const int filled = static_cast<int>(std::lround(p.fraction * kBarWidth));
    line = "[" + std::string(static_cast<std::size_t>(filled), '#') + std::string(static_cast<std::size_t>(kBarWidth - filled), '-') + "] ";
  }
  line += fmt::format("{:3d}%  ", static_cast<int>(std::lround(p.fraction * 100.0)));
  if (p.position < p.positions && !p.label.empty()) {
    line += fmt::format("position {}/{} '{}' {}", p.position + 1, p.positions, p.label, rig::to_string(p.state));
    if (p.state == rig::WizardState::kCollecting) {
      line += fmt::format(" {}/{} s", fixed(p.collected_s, 1), fixed(p.collect_s, 1));
    }
    if (p.attempt > 1) line += fmt::format(" (attempt {})", p.attempt);
  } else {
    line += rig::to_string(p.state);
  }
  line += fmt::format("  {} left", duration_text(p.time_left_s));
  return line;
}

/// A line typed on a terminal's stdin, if one is complete (the terminal stays in canonical mode).
std::optional<std::string> typed_line() {
  pollfd in{STDIN_FILENO, POLLIN, 0};
  if (::poll(&in, 1, 0) <= 0 || (in.revents & POLLIN) == 0) return std::nullopt;
  char buf[256];
  const ssize_t n = ::read(STDIN_FILENO, buf, sizeof buf - 1);
  if (n <= 0) return std::nullopt;
  std::string s(buf, static_cast<std::size_t>(n));
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
  return s;
}

ExitCode calibrate(const CalibrateArgs& a) {
  if (a.table_free) return calibrate_table_free(a);
  if (a.on_failure != "ask" && a.on_failure != "retry" && a.on_failure != "skip" && a.on_failure != "abort") {
    throw UsageError(fmt::format("--on-failure {}: give ask, retry, skip or abort", a.on_failure));
  }
  if (!a.predict && a.write_plan.empty() && a.out.empty()) {
    throw UsageError("--out FILE is needed: the calibration file to write (or --predict to compare plans only)");
  }
  SignalCatcher signals;
  Bench bench = make_bench(a);
  const estimators::Block block = bench.session->pipeline.block;
  const rig::CalibrationPlan plan = make_plan(a, bench);
  const rig::PlanCheck check = rig::check_calibration_plan(
      plan, block, bench.expected, bench.limits_known ? std::optional<rig::TableLimits>(bench.limits) : std::nullopt,
      a.quadratic, a.table_offsets);
  print_prediction(plan, check, block, bench.expected, bench);
  if (!check.ok()) throw UsageError("--plan " + a.plan + ": refused before the table moves:\n" + check.refusal());
  if (!a.write_plan.empty()) {
    rig::PlanFile file;
    file.name = plan.name;
    file.description = fmt::format("calibration plan {} for block {}, written by redlab calibrate", plan.name, block.name());
    file.positions = plan.positions;
    try {
      rig::write_file_atomically(a.write_plan, rig::plan_toml(file));
    } catch (const rig::FileWriteError& e) {
      throw CommandError(kExitFailure, fmt::format("--write-plan {}: cannot write the plan file: {}", a.write_plan, e.what()));
    }
    std::printf("wrote the plan to %s\n", a.write_plan.c_str());
  }
  if (a.predict || a.out.empty()) return kExitOk;

  rig::CalibrationWizardOptions options;
  options.max_retries = a.max_retries;
  options.speed_rad_s = bench.speed_rad_s;
  options.expected = bench.expected;
  if (bench.limits_known) options.limits = bench.limits;
  options.rig_name = bench.rig_name;
  options.fit.quadratic = a.quadratic;
  options.fit.table_offsets = a.table_offsets;

  const bool tty_out = ::isatty(STDOUT_FILENO) != 0;
  const bool tty_in = ::isatty(STDIN_FILENO) != 0;
  rig::Session session(std::move(*bench.session));
  std::optional<rig::CalibrationWizard> wizard;
  try {
    wizard.emplace(session, plan, options);
  } catch (const rig::CalibrationRefusedError& e) {
    throw UsageError(std::string("refused before the table moves:\n") + e.what());
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  // The recorder once the plan is accepted and before the session starts, so that the file holds
  // every set the wizard saw (recorder.hpp); a SessionFileError gets its status in run_subcommand().
  std::optional<rig::Recorder> recorder;
  std::string record = a.record;
  if (record.empty() && !a.no_record) record = calibrate_default_session_path(a.out);
  if (!record.empty()) {
    rig::RecordingInfo info;
    info.lab = "calibration";
    if (a.rig_opt->count() == 0) {
      info.seed = a.seed;
    } else {
      info.rig_file = a.rig;
    }
    info.command_line = "redlab calibrate --plan " + a.plan + " --record " + record + " --out " + a.out;
    rig::RecorderOptions ro;
    ro.overwrite = a.force;
    recorder.emplace(session, record, info, ro);
  }
  const rig::Transition started = session.start();
  rig::SessionSnapshot snap;
  session.snapshot(snap);
  for (const rig::ComponentView& c : snap.components) {
    if ((c.name == "simulated rig" || c.name == "sensor board") && c.state == rig::ComponentState::kError) {
      if (recorder) {
        session.stop();
        recorder->stop();
        std::error_code ec;
        std::filesystem::remove(record, ec);  // it holds no sample set: nothing recorded is lost
      }
      throw LinkError(started.message);
    }
  }
  if (!started.ok()) std::printf("%s; the wizard waits for the table\n", started.message.c_str());
  std::printf("source: %s\n", session.config().source_text.c_str());
  std::printf("version: %s\n",
              version_and_seed(a.rig_opt->count() == 0 ? std::optional<std::uint64_t>(a.seed) : std::nullopt).c_str());
  if (recorder) {
    recorder->start();
    std::printf("recording the calibration's session to %s%s\n", record.c_str(),
                a.record.empty() ? " (--no-record to leave it out)" : "");
  }
  if (tty_in) std::printf("type p (pause), r (resume), q (abort) and Enter at any time\n");
  std::fflush(stdout);

  wizard->start();
  std::uint64_t seen = 0;
  std::string last_plain;
  bool asked = false;
  bool interrupted = false;
  std::vector<rig::WizardLogEntry> entries;
  while (!wizard->finished()) {
    if (SignalCatcher::caught() != 0 && !interrupted) {
      interrupted = true;
      wizard->abort();
    }
    const rig::WizardProgress p = wizard->progress();
    entries.clear();
    seen = wizard->log_since(seen, entries);
    if (tty_out) std::printf("\r\033[K");
    for (const rig::WizardLogEntry& e : entries) {
      std::printf("t = %.2f s: %s\n", e.t_s, e.text.c_str());
      if (recorder) recorder->log(rig::RecordedEventKind::kWizard, "calibration wizard", e.text);
      if (e.text.find("cannot skip") != std::string::npos) asked = false;  // the question stands: ask again
    }
    if (tty_out) {
      std::printf("%s", progress_line(p, true).c_str());
    } else {
      // Plain lines: one each time the position, its attempt or the state changes.
      const std::string key = fmt::format("{} {} {}", p.position, p.attempt, rig::to_string(p.state));
      if (key != last_plain && p.state != rig::WizardState::kReady && p.state != rig::WizardState::kStarting) {
        last_plain = key;
        std::printf("progress: %s\n", progress_line(p, false).c_str());
      }
    }
    std::fflush(stdout);
    if (p.state != rig::WizardState::kAsking) asked = false;
    if (p.state == rig::WizardState::kAsking && !asked) {
      asked = true;
      if (a.on_failure == "ask" && tty_in) {
        std::printf("%s%s\n[r]etry, [s]kip or [a]bort, then Enter: ", tty_out ? "\r\033[K" : "", p.question.c_str());
        std::fflush(stdout);
      } else {
        const std::string d = a.on_failure == "ask" ? "abort" : a.on_failure;
        std::printf("%s%s\n--on-failure %s%s\n", tty_out ? "\r\033[K" : "", p.question.c_str(), d.c_str(),
                    a.on_failure == "ask" ? " (stdin is not a terminal)" : "");
        wizard->answer(d == "retry" ? rig::WizardDecision::kRetry
                       : d == "skip" ? rig::WizardDecision::kSkip
                                     : rig::WizardDecision::kAbort);
        if (d == "skip" && !p.skip_possible) wizard->abort();  // nothing else would end the question
      }
    }
    if (tty_in) {
      if (const std::optional<std::string> line = typed_line()) {
        const char c = line->empty() ? ' ' : (*line)[0];
        if (p.state == rig::WizardState::kAsking) {
          if (c == 'r') wizard->answer(rig::WizardDecision::kRetry);
          if (c == 's') wizard->answer(rig::WizardDecision::kSkip);
          if (c == 'a' || c == 'q') wizard->answer(rig::WizardDecision::kAbort);
          if (c != 'r' && c != 's' && c != 'a' && c != 'q') asked = false;  // not an answer: ask again
        } else if (c == 'p') {
          wizard->pause();
        } else if (c == 'r') {
          wizard->resume();
        } else if (c == 'q' || c == 'a') {
          wizard->abort();
        }
      }
    }
    std::this_thread::sleep_for(kFramePeriod);
  }
  wizard->join();
  entries.clear();
  (void)wizard->log_since(seen, entries);
  if (tty_out) std::printf("\r\033[K");
  for (const rig::WizardLogEntry& e : entries) {
    std::printf("t = %.2f s: %s\n", e.t_s, e.text.c_str());
    if (recorder) recorder->log(rig::RecordedEventKind::kWizard, "calibration wizard", e.text);
  }
  const rig::WizardProgress p = wizard->progress();
  session.stop();
  bool recording_failed = false;
  if (recorder) {
    recorder->stop();
    const rig::RecorderStatus st = recorder->status();
    recording_failed = st.state == rig::RecorderState::kFailed || st.counts.tap_dropped > 0;
    if (st.state == rig::RecorderState::kFailed) std::printf("%s\n", st.message.c_str());
    std::printf("recorded %s: %llu sets, %llu events; dropped by the recorder %llu\n", record.c_str(),
                static_cast<unsigned long long>(st.counts.sets), static_cast<unsigned long long>(st.counts.events),
                static_cast<unsigned long long>(st.counts.tap_dropped));
  }
  if (p.state == rig::WizardState::kAborted) {
    std::printf("aborted: no calibration written\n");
    std::fflush(stdout);
    return interrupted ? kExitInterrupted : kExitFailure;
  }
  if (p.state != rig::WizardState::kDone || wizard->result() == nullptr) {
    const bool link = p.message.find("simulated rig failed") != std::string::npos;
    throw CommandError(link ? kExitLink : kExitFailure, p.message);
  }
  const rig::CalibrationResult& r = *wizard->result();
  print_result(r, block);
  try {
    rig::write_calibration_file(r.file, a.out);
  } catch (const rig::CalibrationFileError& e) {
    throw CommandError(kExitFailure, e.what());
  }
  std::printf("wrote %s\n", a.out.c_str());
  std::fflush(stdout);
  // The calibration stands; a recording that stopped early or dropped sets still makes it exit 1.
  return recording_failed ? kExitFailure : kExitOk;
}

}  // namespace

void add_calibrate_command(CLI::App& app) {
  auto args = std::make_shared<CalibrateArgs>();
  CLI::App* cmd = app.add_subcommand(
      "calibrate", "Calibrate the block on the tilt table: plan, predicted errors, the wizard, the fit, a calibration "
                   "file; the simulated rig unless --rig (app/docs/calibrate.md)");
  cmd->add_option("--plan", args->plan, "6, 12 or 24 (tumble plans), optimal:N, or a plan file (default 12)");
  args->seconds_opt = cmd->add_option("--seconds", args->seconds,
                                      "seconds collected per position (default 10; replaces a plan file's dwells)");
  args->rig_opt = cmd->add_option("--rig", args->rig, "rig file of a real bench (rig/docs/rig-file.md)");
  CLI::Option* block = cmd->add_option("--block", args->block, "simulated rig: block preset or file (default n4-octa)");
  CLI::Option* seed = cmd->add_option("--seed", args->seed, "simulated rig: seed of its units and noise (default 1)");
  args->rate_opt = cmd->add_option("--rate", args->rate_Hz,
                                   "sample sets per second: the simulated rig's, or a real board's (default 100)");
  CLI::Option* spread = cmd->add_flag("--no-unit-spread", args->no_unit_spread,
                                      "simulated rig: datasheet-typical units (nothing to find)");
  CLI::Option* speed = cmd->add_option("--table-speed", args->table_speed_deg_s,
                                       "simulated rig: the table's top speed, used for every move (default 30 °/s)");
  cmd->add_option("--out", args->out, "the calibration file to write (rig/docs/calibration-file.md)");
  cmd->add_flag("--predict", args->predict, "print the plan and its predicted standard errors, and exit");
  cmd->add_option("--write-plan", args->write_plan, "write the resolved plan as a plan file (rig/docs/plan-file.md)");
  cmd->add_option("--on-failure", args->on_failure,
                  "when a position fails its retries: ask (on a terminal; else abort), retry, skip or abort");
  cmd->add_option("--max-retries", args->max_retries, "retries of a failed position before --on-failure (default 2)")
      ->check(CLI::Range(0, 100));
  cmd->add_flag("--quadratic", args->quadratic,
                "also fit each channel's nonlinearity q (y = k·s + q·s² + b); the plan must give every axis at least 3 "
                "distinct specific forces");
  CLI::Option* record = cmd->add_option(
      "--record", args->record,
      "also record the calibration's session (every raw set, the table, the wizard's steps) into this session file "
      "(rig/docs/session-file.md)");
  cmd->add_flag("--force", args->force, "with --record: replace an existing file")->needs(record);
  CLI::Option* no_record = cmd->add_flag(
      "--no-record", args->no_record,
      "do not record the wizard's session (by default it goes beside --out: cal.toml's into cal-session.sqlite)");
  no_record->excludes(record);
  CLI::Option* offsets = cmd->add_flag(
      "--table-offsets", args->table_offsets,
      "also fit the table's offsets: its base's tilt and its roll encoder's zero (the plan must move both axes; "
      "not with --quadratic)");
  CLI::Option* tilt = cmd->add_option("--table-tilt", args->table_tilt_deg,
                                      "simulated rig: ROLL,PITCH, its table's offsets in ° (default 0,0)")
                          ->delimiter(',')
                          ->expected(2);
  CLI::Option* table_free = cmd->add_flag(
      "--table-free", args->table_free,
      "calibrate from a recording of still orientations of unknown attitude (--from), without the table");
  CLI::Option* from = cmd->add_option("--from", args->from,
                                      "with --table-free: the recording, time then one column per channel "
                                      "(rig/docs/sample-file.md)");
  from->needs(table_free);
  table_free->excludes(args->rig_opt)->excludes(seed)->excludes(spread)->excludes(speed)->excludes(offsets)->excludes(tilt)->excludes(record)->excludes(no_record);
  args->rig_opt->excludes(block)->excludes(seed)->excludes(spread)->excludes(speed)->excludes(tilt);
  cmd->callback([args] { run_subcommand("calibrate", [&] { return calibrate(*args); }); });
}

}  // namespace redlab::app
