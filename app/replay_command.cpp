// `redlab replay FILE`: a session file run through the same Session and pipeline as a live rig
// (rig/session_replay.hpp, rig/replay_source.hpp), as recorded or as a what-if with another
// calibration file, false-alarm probability or block, and what the what-if changed against the
// recording. The replayed Session is consumed as a live one is: by `redlab run`'s dashboard
// (--dashboard, run/dashboard_view) and by the recorder (--record OUT, rig/recorder.hpp).
// Argument handling and presentation only. The page is app/docs/replay.md.
#include <poll.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
#include "run/dashboard_view.hpp"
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
  bool dashboard{false};  ///< --dashboard: `redlab run`'s dashboard over the replayed session
  std::string record;     ///< --record OUT: record the replayed session into a new session file
  bool force{false};      ///< --force: replace an existing OUT
  CLI::Option* p_fa_opt{nullptr};
  CLI::Option* speed_opt{nullptr};
};

std::string pace_text(const rig::ReplayPacing& p) {
  if (p.fast) return "as fast as possible (every set kept: the pipeline holds the file back when it is behind)";
  if (p.speed == 1.0) return "real time";
  return fmt::format("×{} (recorded seconds per second)", number_text(p.speed));
}

/// The pace in the dashboard's title: "×1" (real time), "×4".
std::string replay_pace_word(const rig::ReplayPacing& p) { return fmt::format("×{}", number_text(p.speed)); }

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

/// The lines before the run: what the file is, its notes and caveats, the pipeline, the pace.
void print_replay_header(const ReplayArgs& a, const rig::SessionReplay& r) {
  const rig::SessionMetadata& m = r.metadata();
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
  std::printf("pace: %s\n", pace_text(r.options().pacing).c_str());
  std::fflush(stdout);
}

/// The metadata of the recording of a replay (rig/docs/session-file.md): the lab, group,
/// operator and seed of the recording replayed (its sets are that session's), the calibration
/// file of a --cal what-if (embedded), and a command line that names FILE and the what-if.
rig::RecordingInfo replay_recording_info(const ReplayArgs& a, const rig::SessionReplay& r) {
  const rig::SessionMetadata& m = r.metadata();
  rig::RecordingInfo info;
  info.lab = m.lab;
  info.group = m.group;
  info.operator_name = m.operator_name;
  info.seed = m.seed;
  info.calibration_file = a.cal;
  info.command_line = "redlab replay " + a.file + " --record " + a.record;
  if (a.speed_opt->count() > 0) info.command_line += " --speed " + number_text(a.speed);
  if (!a.cal.empty()) info.command_line += " --cal " + a.cal;
  if (a.p_fa_opt->count() > 0) info.command_line += " --p-fa " + number_text(a.p_fa);
  if (!a.block.empty()) info.command_line += " --block " + a.block;
  return info;
}

/// The recorder's first event after its own: which recording this one replays, and how.
std::string replay_recording_event(const ReplayArgs& a, const rig::SessionReplay& r) {
  const rig::SessionMetadata& m = r.metadata();
  std::string text = fmt::format("a replay of {}{}", a.file,
                                 m.start_utc.empty() ? std::string() : fmt::format(" (recorded {})", m.start_utc));
  if (!r.what_if()) return text + ", as recorded";
  text += ", what-if:";
  for (std::size_t i = 0; i < r.changes().size(); ++i) text += (i == 0 ? " " : "; ") + r.changes()[i];
  return text;
}

/// How a replay on the dashboard ended.
struct ReplayDashboardEnd {
  bool interrupted{false};  ///< a signal
  bool quit_early{false};   ///< q (or the terminal closed) before the end of the recording
  std::string reason;       ///< "the terminal closed", or ""
  int readmits{0};          ///< `a`/`A` presses: the pipeline was changed on the dashboard
};

/// Runs `session` (a replay) with `redlab run`'s dashboard on `terminal` until q, the terminal's
/// end or a signal. At the end of the recording the dashboard stays, on the last set, until q.
rig::ReplayRun run_replay_dashboard(rig::Session& session, const rig::SessionReplay& r, RawTerminal& terminal,
                                    rig::Recorder* recorder, RunLog& log, ReplayDashboardEnd& end) {
  DashboardKeys keys(session.block().sensor_count());
  keys.recorder = recorder;
  keys.table_refusal =
      fmt::format("refused: a recording cannot be moved (the table is played back from {})", r.path().string());
  DashboardScreen screen(terminal, session, log, keys);
  screen.replay = true;
  const rig::SessionMetadata& m = r.metadata();
  screen.source = fmt::format("{} {}{}", r.path().filename().string(), replay_pace_word(r.options().pacing),
                              m.start_utc.empty() ? std::string() : " (recorded " + m.start_utc + ")");
  const std::shared_ptr<rig::ReplayFeed> feed = session.config().replay;
  bool recording_failed = false;
  rig::SessionSnapshot snap;
  // One turn of the dashboard; false when it ends (q, the terminal closed, a signal).
  const auto turn = [&]() {
    if (SignalCatcher::caught() != 0) {
      end.interrupted = true;
      return false;
    }
    session.snapshot(snap);
    log.take(session);
    if (recorder != nullptr && !recording_failed && recorder->status().state == rig::RecorderState::kFailed) {
      recording_failed = true;  // the recording stops; the replay goes on (recorder.hpp)
      log.show(recorder->status().message);
    }
    const DashboardScreen::Turn t = screen.turn(snap, session.now_s());
    if (t == DashboardScreen::Turn::kTerminalClosed) end.reason = "the terminal closed";
    return t == DashboardScreen::Turn::kGoOn;
  };
  rig::ReplayRun run = rig::run_replay(session, [&] {
    if (turn()) return true;
    end.quit_early = !end.interrupted;
    return false;
  });
  end.readmits = keys.readmits;
  if (!run.finished || end.interrupted || !end.reason.empty()) return run;
  // The end of the recording: run_replay has stopped the session, whose snapshot keeps the last
  // set, the statistics and the played-back table. The last frame stays until q.
  log.show(fmt::format("end of {}: every one of its {} sets replayed; q quits and prints the summary",
                       r.path().filename().string(), feed->progress().total));
  while (turn()) {
    pollfd in{STDIN_FILENO, POLLIN, 0};
    (void)::poll(&in, 1, static_cast<int>(kDashboardFramePeriod.count()));
  }
  end.readmits = keys.readmits;
  return run;
}

ExitCode replay(const ReplayArgs& a) {
  if (a.dashboard && a.fast) {
    throw UsageError("--dashboard shows the replay as it goes, paced by the recorded times; --fast hands the sets "
                     "over as fast as the pipeline takes them, far faster than a screen can follow. Give --speed X "
                     "instead (e.g. --speed 4)");
  }
  if (!a.record.empty() && a.fast) {
    throw UsageError(fmt::format("--record takes the replayed sets as the recorder takes a live rig's, from a queue of "
                                 "{} sets and a track of {} table polls it empties every 50 ms; --fast would outrun "
                                 "it on a long file. Give --speed X instead (e.g. --speed 20)",
                                 rig::SampleTap::kCapacity, rig::TableTrack::kCapacity));
  }
  if (a.record.empty() && a.force) throw UsageError("--force replaces an existing --record file; give --record OUT");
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
  if (!a.record.empty()) {
    std::error_code ec;
    if (std::filesystem::equivalent(a.record, a.file, ec)) {
      throw UsageError(fmt::format("--record {} is the file being replayed: record the replay into a new file",
                                   a.record));
    }
  }
  SignalCatcher signals;

  // The dashboard takes over the terminal before anything slow starts (as `redlab run`'s); the
  // lines before the run are printed when it closes, with the summary.
  std::optional<RawTerminal> terminal;
  if (a.dashboard) {
    try {
      terminal.emplace();
    } catch (const std::runtime_error&) {
      throw UsageError("--dashboard needs a terminal on stdin and stdout; leave it out to replay headless (a "
                       "progress line a second and the summary)");
    }
  }
  rig::Session session(r.session_config());
  // The recorder before the session starts, as `redlab run --record` makes it: OUT is refused or
  // created before anything runs, and it holds the replay's very first set.
  std::optional<rig::Recorder> recorder;
  if (!a.record.empty()) {
    rig::RecorderOptions ro;
    ro.overwrite = a.force;
    try {
      recorder.emplace(session, a.record, replay_recording_info(a, r), ro);
    } catch (const rig::SessionFileError&) {
      if (terminal) terminal->restore();
      throw;  // its status in run_subcommand()
    }
  }
  if (!terminal) print_replay_header(a, r);

  bool interrupted = false;
  std::optional<rig::ReplayRun> baseline;
  if (r.what_if()) {
    if (!terminal) {
      std::printf("replaying as recorded first, as fast as possible: the baseline of the comparison\n");
      std::fflush(stdout);
    }
    rig::Session base(r.recorded_config(rig::ReplayPacing{1.0, true}));
    baseline = run_one(base, r, false, interrupted);
    if (interrupted) {
      if (terminal) terminal->restore();
      std::printf("interrupted during the baseline\n");
      return kExitInterrupted;
    }
  }
  if (recorder) {
    const rig::Transition started = session.start();
    if (session.sensors() == nullptr || session.sensors()->state() != rig::ComponentState::kActive) {
      session.stop();
      recorder->stop();
      std::error_code ec;
      std::filesystem::remove(a.record, ec);  // it holds no sample set: nothing recorded is lost
      if (terminal) terminal->restore();
      throw std::runtime_error(started.message.empty() ? "the replay's sensor board did not start" : started.message);
    }
    recorder->start();
    recorder->log(rig::RecordedEventKind::kRecorder, "recorder", replay_recording_event(a, r));
  }
  RunLog log;
  log.dashboard = terminal.has_value();
  ReplayDashboardEnd dash;
  rig::ReplayRun run;
  if (terminal) {
    run = run_replay_dashboard(session, r, *terminal, recorder ? &*recorder : nullptr, log, dash);
    interrupted = dash.interrupted;
  } else {
    run = run_one(session, r, true, interrupted);
  }
  // The recorder after the session (run_replay stopped it): the file holds every set replayed.
  std::optional<rig::RecorderStatus> recorded;
  if (recorder) {
    recorder->stop();
    recorded = recorder->status();
  }
  if (terminal) {
    terminal->restore();
    print_replay_header(a, r);
    if (baseline) std::printf("replayed as recorded first, as fast as possible: the baseline of the comparison\n");
    for (const std::string& line : log.messages) std::printf("%s\n", line.c_str());
    if (!dash.reason.empty()) std::fprintf(stderr, "redlab replay: %s\n", dash.reason.c_str());
  }
  const estimators::Block& block = session.block();
  const std::int64_t zero = m.session_clock_zero_ns;

  const double speedup = run.wall_s > 0.0 ? r.duration_s() / run.wall_s : 0.0;
  std::printf("replayed: %llu of %llu sets in %.2f s (%.1f× real time), %llu dropped\n",
              static_cast<unsigned long long>(run.stats.samples), static_cast<unsigned long long>(r.counts().sets),
              run.wall_s, speedup, static_cast<unsigned long long>(run.link.queue_overflows));
  if (!run.failure.empty()) std::printf("the replay stopped early: %s\n", run.failure.c_str());
  if (interrupted) std::printf("interrupted: the statistics below cover the sets replayed so far\n");
  if (dash.quit_early) {
    std::printf("stopped on the dashboard at %.2f s: the statistics below cover the sets replayed so far\n",
                session.now_s());
  }
  print_errors(run.stats);
  std::printf("FDI: %s\n", fdi_line(run.stats).c_str());
  std::printf("FDI events: %zu\n", run.fdi_events.size());
  for (const rig::FdiEvent& e : run.fdi_events) std::printf("  %s\n", event_text(e, block, zero).c_str());

  // The check: the pipeline as recorded reproduces the recording's FDI events, every field.
  const rig::ReplayRun& as_recorded = baseline ? *baseline : run;
  const std::vector<rig::FdiEvent>& recorded_fdi = r.recorded_fdi_events();
  bool reproduced = as_recorded.finished && as_recorded.fdi_events.size() == recorded_fdi.size();
  for (std::size_t i = 0; reproduced && i < recorded_fdi.size(); ++i) {
    reproduced = rig::identical(as_recorded.fdi_events[i], recorded_fdi[i]);
  }
  // A readmit on the dashboard changed the pipeline: the replay no longer follows the recording.
  const bool changed_on_dashboard = dash.readmits > 0 && !baseline;
  if (as_recorded.finished && changed_on_dashboard) {
    std::printf("check: not made: the pipeline was changed on the dashboard (readmit), so the replay no longer "
                "follows the recording\n");
  } else if (as_recorded.finished) {
    if (reproduced) {
      std::printf("check: the replay as recorded reproduces the recording's %zu FDI event%s exactly\n",
                  recorded_fdi.size(), recorded_fdi.size() == 1 ? "" : "s");
    } else {
      std::printf("check: the replay as recorded does NOT reproduce the recording's FDI events (%zu recorded, %zu "
                  "replayed)%s\n",
                  recorded_fdi.size(), as_recorded.fdi_events.size(),
                  r.caveats().empty() ? "" : "; the caveats above say why it may not");
    }
  }
  if (baseline) print_comparison(rig::compare_runs(*baseline, run), block, zero);
  bool recording_complete = true;
  if (recorded) {
    if (recorded->state == rig::RecorderState::kFailed) std::printf("%s\n", recorded->message.c_str());
    std::printf("recorded %s: %llu sets in %llu batches, %llu events; dropped by the recorder %llu (at most %llu of "
                "%zu waited in its queue)%s\n",
                a.record.c_str(), static_cast<unsigned long long>(recorded->counts.sets),
                static_cast<unsigned long long>(recorded->counts.batches),
                static_cast<unsigned long long>(recorded->counts.events),
                static_cast<unsigned long long>(recorded->counts.tap_dropped),
                static_cast<unsigned long long>(recorded->counts.max_queue_depth), rig::SampleTap::kCapacity,
                recorded->state == rig::RecorderState::kFailed ? "; the recording stopped early" : "");
    // A recording of a replay is replayable as it: it must hold every set and every table poll
    // the replay went through (a --speed the recorder cannot keep up with loses some).
    if (recorded->state == rig::RecorderState::kStopped) {
      const rig::SessionCounts out = rig::SessionFileReader(a.record).counts();
      const std::uint64_t polls = run.finished ? r.truth_polls().size() : out.table_polls;
      recording_complete = out.sets == run.stats.samples && out.table_polls == polls;
      if (recording_complete) {
        std::printf("recording: every one of the %llu sets and %llu table polls the replay went through%s\n",
                    static_cast<unsigned long long>(out.sets), static_cast<unsigned long long>(out.table_polls),
                    run.finished ? "; it replays as this replay" : "");
      } else {
        std::printf("recording: INCOMPLETE, %llu of %llu sets and %llu of %llu table polls: the recorder fell behind; "
                    "record at a lower --speed\n",
                    static_cast<unsigned long long>(out.sets), static_cast<unsigned long long>(run.stats.samples),
                    static_cast<unsigned long long>(out.table_polls), static_cast<unsigned long long>(polls));
      }
    }
  }
  std::fflush(stdout);
  if (interrupted) return kExitInterrupted;
  if (!run.failure.empty()) return kExitFailure;
  if (!run.finished && !dash.quit_early) return kExitFailure;
  if (as_recorded.finished && !reproduced && !changed_on_dashboard) return kExitFailure;
  if (recorded && (recorded->state == rig::RecorderState::kFailed || recorded->counts.tap_dropped > 0 ||
                   !recording_complete)) {
    return kExitFailure;
  }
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
  args->speed_opt = cmd->add_option("--speed", args->speed, "recorded seconds per second (default 1: real time)");
  CLI::Option* fast = cmd->add_flag("--fast", args->fast, "as fast as possible (no set is dropped)");
  args->speed_opt->excludes(fast);
  cmd->add_option("--cal", args->cal,
                  "what-if: convert with this calibration file (rig/docs/calibration-file.md) instead of the recorded "
                  "conversion");
  args->p_fa_opt = cmd->add_option("--p-fa", args->p_fa,
                                   "what-if: the fault detector's per-sample false-alarm probability, 0 < P < 1");
  cmd->add_option("--block", args->block,
                  "what-if: a block preset or file whose axes replace the recorded ones (same channel count)");
  cmd->add_flag("--dashboard", args->dashboard,
                "show the replay on `redlab run`'s dashboard (paced replays only: not with --fast); q quits");
  cmd->add_option("--record", args->record,
                  "record the replayed session into OUT, a new session file that replays as this replay "
                  "(not with --fast)");
  cmd->add_flag("--force", args->force, "with --record: replace an existing OUT");
  cmd->callback([args] { run_subcommand("replay", [&] { return replay(*args); }); });
}

}  // namespace redlab::app
