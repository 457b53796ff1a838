// `redlab replay FILE`: a session file run through the same Session and pipeline as a live rig
// (rig/session_replay.hpp, rig/replay_source.hpp), as recorded or as a what-if with another
// calibration file, false-alarm probability or block, and what the what-if changed against the
// recording. Argument handling and presentation only. The page is app/docs/replay.md.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
#include "run/terminal.hpp"

namespace redlab::app {
namespace {

using estimators::number_text;

/// A progress line this often (s of wall clock) while the replay runs.
constexpr double kProgressEvery_s = 1.0;

struct ReplayArgs {
  std::string file;
  double speed{1.0};
  bool fast{false};
  std::string cal;
  double p_fa{0.0};
  std::string block;
  CLI::Option* p_fa_opt{nullptr};
};

std::string pace_text(const rig::ReplayPacing& p) {
  if (p.fast) return "as fast as possible (every set kept: the pipeline holds the file back when it is behind)";
  if (p.speed == 1.0) return "real time";
  return fmt::format("×{} (recorded seconds per second)", number_text(p.speed));
}

/// "S3" for a sensor index of `block`, "-" for none.
std::string sensor_name(const estimators::Block& block, int sensor) {
  return sensor >= 0 && sensor < block.sensor_count() ? block.sensor(sensor).name : std::string("-");
}

/// One FDI event as a line: "12.345 s  isolated S3 after 7 sets in alarm (‖p‖² 812.3, threshold 16.27)".
std::string event_text(const rig::FdiEvent& e, const estimators::Block& block, std::int64_t zero_ns) {
  const double t_s = static_cast<double>(e.time_ns - zero_ns) * 1e-9;
  const std::string what = e.kind == rig::FdiEvent::Kind::kIsolated
                               ? fmt::format("isolated {}", sensor_name(block, e.sensor))
                               : fmt::format("{} (candidate {})", to_string(e.kind), sensor_name(block, e.sensor));
  return fmt::format("{:10.3f} s  {} after {} sets in alarm (‖p‖² {:.4g}, threshold {:.4g})", t_s, what,
                     e.samples_in_alarm, e.statistic, e.threshold);
}

std::string fdi_line(const rig::RunStatsView& s) {
  return fmt::format("threshold {:.3f} (parity dimension {}), {} instant alarm{}, {} alarm{} ({} cleared), {} "
                     "isolation{}",
                     s.last_threshold, s.last_dof, s.instant_alarms, s.instant_alarms == 1 ? "" : "s",
                     s.alarms, s.alarms == 1 ? "" : "s", s.alarms_cleared, s.isolations, s.isolations == 1 ? "" : "s");
}

void print_errors(const rig::RunStatsView& s) {
  std::printf("errors against the table's truth (%llu sets with the table at rest, %llu without truth):\n",
              static_cast<unsigned long long>(s.samples_with_truth),
              static_cast<unsigned long long>(s.samples_without_truth));
  std::printf("  %-16s %14s %14s %8s\n", "estimator", "rms (m/s²)", "max (m/s²)", "sets");
  for (std::size_t k = 0; k < s.error_all.size(); ++k) {
    const rig::ErrorStats& e = s.error_all[k];
    std::printf("  %-16s %14.6g %14.6g %8llu\n", std::string(rig::kBankEstimatorNames[k]).c_str(), e.rms(), e.max,
                static_cast<unsigned long long>(e.n));
  }
}

void print_comparison(const rig::ReplayComparison& c, const estimators::Block& block, std::int64_t zero_ns) {
  std::printf("what changed against the recording (the pipeline as recorded, replayed first):\n");
  std::printf("  %-16s %14s %14s %9s %14s %14s\n", "estimator", "rms before", "rms after", "change", "max before",
              "max after");
  for (const rig::EstimatorChange& e : c.estimators) {
    const double b = e.before.rms();
    const double a = e.after.rms();
    const std::string change = b > 0.0 ? fmt::format("{:+.1f} %", 100.0 * (a - b) / b) : std::string("-");
    std::printf("  %-16s %14.6g %14.6g %9s %14.6g %14.6g\n", std::string(e.name).c_str(), b, a, change.c_str(),
                e.before.max, e.after.max);
  }
  std::printf("  sets with truth: %llu → %llu\n", static_cast<unsigned long long>(c.before.samples_with_truth),
              static_cast<unsigned long long>(c.after.samples_with_truth));
  std::printf("  FDI threshold %.3f → %.3f; instant alarms %llu → %llu; alarms %llu → %llu; isolations %llu → %llu\n",
              c.before.last_threshold, c.after.last_threshold,
              static_cast<unsigned long long>(c.before.instant_alarms),
              static_cast<unsigned long long>(c.after.instant_alarms), static_cast<unsigned long long>(c.before.alarms),
              static_cast<unsigned long long>(c.after.alarms), static_cast<unsigned long long>(c.before.isolations),
              static_cast<unsigned long long>(c.after.isolations));
  std::size_t only_before = 0;
  for (const rig::FdiChange& f : c.fdi_only) only_before += f.side == rig::FdiChange::Side::kBefore ? 1 : 0;
  std::printf("  FDI events: %zu the same (%zu identical in every field), %zu only in the recording, %zu only in the "
              "what-if\n",
              c.fdi_same, c.fdi_identical, only_before, c.fdi_only.size() - only_before);
  for (const rig::FdiChange& f : c.fdi_only) {
    std::printf("    %s %s\n", f.side == rig::FdiChange::Side::kBefore ? "only in the recording:" : "only in the what-if: ",
                event_text(f.event, block, zero_ns).c_str());
  }
}

/// Runs one replay session to its end, printing a progress line every kProgressEvery_s when asked.
rig::ReplayRun run_one(rig::Session& session, const rig::SessionReplay& replay, bool progress, bool& interrupted) {
  const auto t0 = std::chrono::steady_clock::now();
  double next_s = kProgressEvery_s;
  const std::shared_ptr<rig::ReplayFeed> feed = session.config().replay;
  return rig::run_replay(session, [&] {
    if (SignalCatcher::caught() != 0) {
      interrupted = true;
      return false;
    }
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (progress && elapsed >= next_s) {
      next_s += kProgressEvery_s;
      const rig::ReplayProgress p = feed->progress();
      std::printf("progress: %.2f of %.2f s recorded, %llu of %llu sets\n",
                  session.now_s() - static_cast<double>(replay.span().first_host_ns -
                                                        replay.metadata().session_clock_zero_ns) * 1e-9,
                  replay.duration_s(), static_cast<unsigned long long>(p.processed),
                  static_cast<unsigned long long>(p.total));
      std::fflush(stdout);
    }
    return true;
  });
}

ExitCode replay(const ReplayArgs& a) {
  rig::ReplayOptions o;
  o.pacing.fast = a.fast;
  o.pacing.speed = a.speed;
  o.calibration = a.cal;
  o.block = a.block;
  if (a.p_fa_opt->count() > 0) o.fdi_p_fa = a.p_fa;
  std::optional<rig::SessionReplay> prepared;
  try {
    prepared.emplace(a.file, o);  // a SessionFileError gets its status in run_subcommand()
  } catch (const rig::ReplayError& e) {
    throw UsageError(e.what());
  }
  const rig::SessionReplay& r = *prepared;
  const rig::SessionMetadata& m = r.metadata();
  SignalCatcher signals;

  std::printf("replay of %s: %llu sets, %.2f s recorded%s (block %s, %s%s%s%s)\n", a.file.c_str(),
              static_cast<unsigned long long>(r.counts().sets), r.duration_s(),
              m.rate_Hz > 0.0 ? fmt::format(" at {} Hz", number_text(m.rate_Hz)).c_str() : "", m.block.c_str(),
              m.rig.c_str(), m.group.empty() ? "" : fmt::format(", group {}", m.group).c_str(),
              m.lab.empty() ? "" : fmt::format(", {}", m.lab).c_str(),
              m.start_utc.empty() ? "" : fmt::format(", recorded {}", m.start_utc).c_str());
  for (const std::string& n : r.notes()) std::printf("note: %s\n", n.c_str());
  for (const std::string& c : r.caveats()) std::printf("caveat: %s\n", c.c_str());
  if (r.what_if()) {
    std::printf("what-if:\n");
    for (const std::string& c : r.changes()) std::printf("  - %s\n", c.c_str());
  } else {
    std::printf("pipeline: as recorded (the file's block, conversion, noise, detector settings and table polls)\n");
  }
  std::printf("pace: %s\n", pace_text(o.pacing).c_str());
  std::fflush(stdout);

  bool interrupted = false;
  std::optional<rig::ReplayRun> baseline;
  if (r.what_if()) {
    std::printf("replaying as recorded first, as fast as possible: the baseline of the comparison\n");
    std::fflush(stdout);
    rig::Session base(r.recorded_config(rig::ReplayPacing{1.0, true}));
    baseline = run_one(base, r, false, interrupted);
    if (interrupted) {
      std::printf("interrupted during the baseline\n");
      return kExitInterrupted;
    }
  }
  rig::Session session(r.session_config());
  const rig::ReplayRun run = run_one(session, r, true, interrupted);
  const estimators::Block& block = session.block();
  const std::int64_t zero = m.session_clock_zero_ns;

  const double speedup = run.wall_s > 0.0 ? r.duration_s() / run.wall_s : 0.0;
  std::printf("replayed: %llu of %llu sets in %.2f s (%.1f× real time), %llu dropped\n",
              static_cast<unsigned long long>(run.stats.samples), static_cast<unsigned long long>(r.counts().sets),
              run.wall_s, speedup, static_cast<unsigned long long>(run.link.queue_overflows));
  if (!run.failure.empty()) std::printf("the replay stopped early: %s\n", run.failure.c_str());
  if (interrupted) std::printf("interrupted: the statistics below cover the sets replayed so far\n");
  print_errors(run.stats);
  std::printf("FDI: %s\n", fdi_line(run.stats).c_str());
  std::printf("FDI events: %zu\n", run.fdi_events.size());
  for (const rig::FdiEvent& e : run.fdi_events) std::printf("  %s\n", event_text(e, block, zero).c_str());

  // The check: the pipeline as recorded reproduces the recording's FDI events, every field.
  const rig::ReplayRun& as_recorded = baseline ? *baseline : run;
  const std::vector<rig::FdiEvent>& recorded = r.recorded_fdi_events();
  bool reproduced = as_recorded.finished && as_recorded.fdi_events.size() == recorded.size();
  for (std::size_t i = 0; reproduced && i < recorded.size(); ++i) {
    reproduced = rig::identical(as_recorded.fdi_events[i], recorded[i]);
  }
  if (as_recorded.finished) {
    if (reproduced) {
      std::printf("check: the replay as recorded reproduces the recording's %zu FDI event%s exactly\n", recorded.size(),
                  recorded.size() == 1 ? "" : "s");
    } else {
      std::printf("check: the replay as recorded does NOT reproduce the recording's FDI events (%zu recorded, %zu "
                  "replayed)%s\n",
                  recorded.size(), as_recorded.fdi_events.size(),
                  r.caveats().empty() ? "" : "; the caveats above say why it may not");
    }
  }
  if (baseline) print_comparison(rig::compare_runs(*baseline, run), block, zero);
  std::fflush(stdout);
  if (interrupted) return kExitInterrupted;
  if (!run.failure.empty() || !run.finished) return kExitFailure;
  if (as_recorded.finished && !reproduced) return kExitFailure;
  return kExitOk;
}

}  // namespace

// -- replay --
void add_replay_command(CLI::App& app) {
  auto args = std::make_shared<ReplayArgs>();
  CLI::App* cmd = app.add_subcommand(
      "replay", "Replay a session file through the same pipeline as a live rig, as recorded or as a what-if "
                "(--cal, --p-fa, --block), and show what changed (app/docs/replay.md)");
  cmd->add_option("FILE", args->file, "a session file (redlab record --out)")->required();
  CLI::Option* speed = cmd->add_option("--speed", args->speed, "recorded seconds per second (default 1: real time)");
  CLI::Option* fast = cmd->add_flag("--fast", args->fast, "as fast as possible (no set is dropped)");
  speed->excludes(fast);
  cmd->add_option("--cal", args->cal,
                  "what-if: convert with this calibration file (rig/docs/calibration-file.md) instead of the recorded "
                  "conversion");
  args->p_fa_opt = cmd->add_option("--p-fa", args->p_fa,
                                   "what-if: the fault detector's per-sample false-alarm probability, 0 < P < 1");
  cmd->add_option("--block", args->block,
                  "what-if: a block preset or file whose axes replace the recorded ones (same channel count)");
  cmd->callback([args] { run_subcommand("replay", [&] { return replay(*args); }); });
}

}  // namespace redlab::app
