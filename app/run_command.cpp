// `redlab run`: the live view. Argument handling and wiring: the bench itself is a rig::Session
// (simulated rig as a child process, or a rig file; sensor board; tilt table), and this file shows
// it as the terminal dashboard (run/dashboard, driven by run/dashboard_view) or headless status
// lines and a summary. The page is app/docs/run.md.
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
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/table_profile.hpp"
#include "redlab/rig/table_text.hpp"
#include "run/dashboard.hpp"
#include "run/dashboard_view.hpp"
#include "run/terminal.hpp"
#include "version_line.hpp"

namespace redlab::app {
namespace {

/// A run that has processed no sample set this long after the board's link came up ends with
/// exit 3 (s). A board streams from power-up, and the simulated rig's first set comes one period
/// after it is ready (0.1 s at its slowest 10 Hz): 5 s is 50 periods at 10 Hz, and leaves room
/// for a machine so loaded that it schedules the reader late.
constexpr double kFirstSetTimeout_s = 5.0;

struct RunArgs {
  std::string rig;
  std::string block{"n4-octa"};
  double rate_Hz{100.0};
  double duration_s{0.0};
  bool no_dashboard{false};
  bool no_realtime{false};  ///< --no-realtime: the reader at normal priority (LivePipeline::Config::realtime_reader)
  std::vector<std::string> at;
  std::string profile;
  std::uint64_t seed{1};
  bool nominal{false};
  bool unit_spread{false};
  std::string cal;  ///< --cal FILE: calibration file; overrides the rig file's `calibration` key
  std::vector<double> table_tilt_deg;  ///< simulated rig: its table's offsets (roll, pitch) in degrees
  std::string record;  ///< --record FILE: the session file to record into (rig/docs/session-file.md)
  bool force{false};   ///< --force: replace an existing --record file
  std::string lab, group, operator_name;  ///< for the recording's metadata
  double p_fa{0.0};  ///< --p-fa P: the detector's per-sample false-alarm probability at the start
  CLI::Option* p_fa_opt{nullptr};
  CLI::Option* rig_opt{nullptr};
  CLI::Option* block_opt{nullptr};
  CLI::Option* rate_opt{nullptr};
  CLI::Option* duration_opt{nullptr};
  CLI::Option* seed_opt{nullptr};
  CLI::Option* profile_opt{nullptr};
};

/// The end of `redlab run --help`: the fault kinds of the command language (rig::kFaultWordList,
/// the list its parser refuses an unknown kind with) and the dashboard's keys with the `f` key's
/// cycle (run_dashboard_keys_help(), from the table the dashboard dispatches through).
std::string run_help_footer() {
  std::string text = fmt::format(
      "Fault kinds, for --at \"T:fault SENSOR KIND [VALUE]\" (the simulated rig; with --rig FILE, software faults "
      "on the board's readings):\n  {}\n\n",
      rig::kFaultWordList);
  text += run_dashboard_keys_help();
  return text + "\nCommands, output and exit statuses: app/docs/run.md";
}

/// "no sample sets received from DEVICE in N s: what arrived, what to check" (app/docs/run.md,
/// "Exit status"): the message of a run whose board sent no valid sample set, worded from the
/// link's counters. `rig_path` is the rig file (empty for the simulated rig).
std::string run_no_sets_text(const rig::SessionConfig& config, const std::string& rig_path, const rig::LinkStats& link,
                         double waited_s) {
  const estimators::Block& block = config.pipeline.block;
  const std::string in = fmt::format("in {:.1f} s", waited_s);
  if (!std::holds_alternative<std::monostate>(config.sim)) {
    return fmt::format("no sample sets received from the simulated rig's board {}: the rig started but sends nothing "
                       "the pipeline accepts (link: {}); its own messages above say why",
                       in, rig::link_counters_text(link));
  }
  if (link.frames > 0 && link.sets_rejected > 0) {
    return fmt::format("no sample sets received {}: {} sets arrived, all with another channel count than the {} "
                       "channels of block '{}'. Check the rig file's block ({}) against the board",
                       in, link.sets_rejected, block.channel_count(), block.name(), rig_path);
  }
  if (const auto* serial = std::get_if<daq::SerialConfig>(&config.board)) {
    if (link.bytes_read == 0) {
      return fmt::format("no sample sets received from {} {}: not a byte arrived. Check that the board is powered "
                         "and streaming, its cable, and that sensor_board.device in {} names its port",
                         serial->path, in, rig_path);
    }
    return fmt::format("no sample sets received from {} {}: {} bytes arrived, but no valid frame (crc errors {}, "
                       "malformed {}, oversize {}). Check that the board sends at sensor_board.baud = {} bit/s as {} "
                       "says, and that it speaks the serial protocol (daq/docs/serial-protocol.md)",
                       serial->path, in, link.bytes_read, link.crc_errors, link.malformed, link.oversize,
                       serial->baud, rig_path);
  }
  const auto& can = std::get<rig::CanSourceConfig>(config.board);
  if (link.can_frames_received == 0) {
    return fmt::format("no sample sets received from CAN interface {} {}: not a frame arrived. Check that the "
                       "interface is up at the board's bitrate (ip -details link show {}), the wiring and its "
                       "termination, and that the board is powered",
                       can.socket.interface, in, can.socket.interface);
  }
  return fmt::format("no sample sets received from CAN interface {} {}: {} CAN frames arrived, but no complete set "
                     "(malformed {}, incomplete {}). Check sensor_board.base_id in {} (0x{:X} here) against the "
                     "board's node, and that it speaks the CAN mapping (daq/docs/can-mapping.md)",
                     can.socket.interface, in, link.can_frames_received, link.malformed, link.incomplete_sets,
                     rig_path, can.base_id);
}

/// "reader: real-time (SCHED_FIFO 10), at most 0.4 ms behind the board" (app/docs/run.md,
/// "Real-time reader"): the scheduling the pipeline's reader got and its largest lag.
std::string reader_line(const rig::Session& session) {
  const rig::LivePipeline* pipe = session.sensors() != nullptr ? session.sensors()->pipeline() : nullptr;
  if (pipe == nullptr) return "reader: not started";
  const rig::ReaderTiming t = pipe->reader_timing();
  return fmt::format("reader: {}, at most {:.1f} ms behind the board", rig::reader_scheduling_text(t.scheduling),
                     static_cast<double>(t.lag_max_us) * 1e-3);
}

/// "sets lost: this PC is overloaded (the reader fell 40 ms behind)": why, when any were lost.
void print_loss_cause(const rig::Session& session, const rig::LinkStats& link) {
  if (link.sets_lost() == 0) return;
  const rig::LivePipeline* pipe = session.sensors() != nullptr ? session.sensors()->pipeline() : nullptr;
  const rig::ReaderTiming t = pipe != nullptr ? pipe->reader_timing() : rig::ReaderTiming{};
  std::printf("sets lost: %s\n", rig::loss_cause_text(link, t, session.simulated()).c_str());
}

/// Everything a run prints at the end. `seed`: the simulated rig's (none with a rig file).
void print_summary(const rig::RunStatsView& stats, const std::vector<rig::FdiEvent>& fdi, const rig::Session& session,
                   const rig::LinkStats& link, double elapsed_s, int commands_sent, int commands_failed,
                   std::optional<std::uint64_t> seed) {
  const estimators::Block& block = session.block();
  std::printf("version: %s\n", version_and_seed(seed).c_str());
  std::printf("summary: %.1f s, %llu sample sets processed (%s, %d channels, %g Hz)\n", elapsed_s,
              static_cast<unsigned long long>(link.sets_processed), block.name().c_str(), block.channel_count(),
              session.config().rate_Hz);
  if (link.sets_processed == 0) {
    // Figures over no sample would read as a perfect run (rms 0, a threshold at d = 0).
    std::printf("no sample set was processed: no estimates, errors, parity or fdi figures\n");
    std::printf("link: %s\n", rig::link_counters_text(link).c_str());
    std::printf("%s\n", reader_line(session).c_str());
    std::printf("commands: %d sent, %d failed\n", commands_sent, commands_failed);
    print_loss_cause(session, link);
    std::printf("lost samples: %llu\n", static_cast<unsigned long long>(link.sets_lost()));
    std::fflush(stdout);
    return;
  }
  std::printf("errors against the table's truth, over %llu samples with the table at rest:\n",
              static_cast<unsigned long long>(stats.samples_with_truth));
  static constexpr const char* kNames[estimators::kBankEstimatorCount] = {
      "no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};
  for (int k = 0; k < estimators::kBankEstimatorCount; ++k) {
    const rig::ErrorStats& all = stats.error_all[static_cast<std::size_t>(k)];
    const rig::ErrorStats& since = stats.error_since_isolation[static_cast<std::size_t>(k)];
    std::string after = "-";
    if (stats.isolations > 0) {
      after = since.n > 0 ? fmt::format("{:.4f} m/s² (n {})", since.rms(), since.n) : "no samples";
    }
    std::printf("estimator %-14s rms %.4f m/s²  max %.4f m/s²  since last isolation %s\n", kNames[k], all.rms(),
                all.max, after.c_str());
  }
  std::printf("parity: mean |p|² %.2f over %llu samples without an alarm, max %.1f, threshold %.2f at d = %d, %llu "
              "samples over it\n",
              stats.mean_statistic(), static_cast<unsigned long long>(stats.statistic_n), stats.statistic_max,
              stats.last_threshold, stats.last_dof, static_cast<unsigned long long>(stats.instant_alarms));
  std::printf("fdi: %llu alarms raised, %llu cleared without isolation, %llu isolations\n",
              static_cast<unsigned long long>(stats.alarms), static_cast<unsigned long long>(stats.alarms_cleared),
              static_cast<unsigned long long>(stats.isolations));
  std::string isolated;
  for (const rig::FdiEvent& e : fdi) {
    const double t_s = session.to_session_s(e.time_ns);
    const std::string who = e.sensor >= 0 ? block.sensor(e.sensor).name : "-";
    if (e.kind == rig::FdiEvent::Kind::kIsolated) {
      isolated += (isolated.empty() ? "" : " ") + who;
      std::printf("fdi event: t = %.3f s isolated %s after %d samples in alarm (|p|² %.1f, threshold %.2f, GLR %.1f "
                  "vs %.1f); mask %s (%d/%d)\n",
                  t_s, who.c_str(), e.samples_in_alarm, e.statistic, e.threshold, e.glr_best, e.glr_second,
                  mask_text(e.mask, block).c_str(), e.mask.count(), block.channel_count());
    } else {
      std::printf("fdi event: t = %.3f s %s (candidate %s, %d samples in alarm)\n", t_s, rig::to_string(e.kind),
                  who.c_str(), e.samples_in_alarm);
    }
  }
  if (stats.events_dropped > 0) {
    std::printf("fdi events not listed (the list is full): %llu\n",
                static_cast<unsigned long long>(stats.events_dropped));
  }
  std::printf("isolated: %s\n", isolated.empty() ? "none" : isolated.c_str());
  std::printf("link: %s\n", rig::link_counters_text(link).c_str());
  std::printf("%s\n", reader_line(session).c_str());
  std::printf("commands: %d sent, %d failed\n", commands_sent, commands_failed);
  print_loss_cause(session, link);
  std::printf("lost samples: %llu\n", static_cast<unsigned long long>(link.sets_lost()));
  std::fflush(stdout);
}

rig::SessionConfig session_config(const RunArgs& a) {
  return bench_session_config({a.rig_opt->count() != 0, a.rig, a.block, a.rate_Hz, a.seed, a.unit_spread,
                               a.nominal, a.cal, a.table_tilt_deg});
}

bool in_error(const rig::SessionSnapshot& s, const std::string& name, std::string& why) {
  for (const rig::ComponentView& c : s.components) {
    if (c.name == name && c.state == rig::ComponentState::kError) {
      why = c.error;
      return true;
    }
  }
  return false;
}

/// A note the --at list types into the recording's event log ("T:note TEXT").
struct ScheduledNote {
  double at_s{0.0};
  std::string text;
  bool done{false};
};

/// The --at entries that are notes, taken out of `a.at`'s list (the rest are Session commands).
std::vector<ScheduledNote> parse_notes(const RunArgs& a) {
  std::vector<ScheduledNote> notes;
  for (const std::string& entry : a.at) {
    const std::size_t colon = entry.find(':');
    if (colon == std::string::npos) continue;
    const std::string rest = entry.substr(colon + 1);
    if (rest.rfind("note ", 0) != 0 && rest != "note") continue;
    if (a.record.empty()) {
      throw UsageError(fmt::format("--at '{}': a note goes into the recording's event log; give --record FILE", entry));
    }
    ScheduledNote n;
    try {
      std::size_t used = 0;
      n.at_s = std::stod(entry.substr(0, colon), &used);
      if (used != colon || !(n.at_s >= 0.0) || !std::isfinite(n.at_s)) throw std::invalid_argument("time");
    } catch (const std::exception&) {
      throw UsageError(fmt::format("--at '{}': give the time in seconds before the colon, e.g. 12.5:note table level",
                                   entry));
    }
    n.text = rest.size() > 5 ? rest.substr(5) : std::string();
    if (n.text.empty()) throw UsageError(fmt::format("--at '{}': the note has no text", entry));
    notes.push_back(std::move(n));
  }
  return notes;
}

bool is_note_entry(const std::string& entry) {
  const std::size_t colon = entry.find(':');
  if (colon == std::string::npos) return false;
  const std::string rest = entry.substr(colon + 1);
  return rest.rfind("note ", 0) == 0 || rest == "note";
}

std::vector<rig::ScheduledCommand> parse_schedule(const RunArgs& a, int sensor_count) {
  std::vector<rig::ScheduledCommand> schedule;
  for (const std::string& entry : a.at) {
    if (is_note_entry(entry)) continue;
    try {
      schedule.push_back(rig::parse_scheduled_command(entry, sensor_count));
    } catch (const rig::SessionCommandError& e) {
      throw UsageError(e.what());
    }
  }
  std::stable_sort(schedule.begin(), schedule.end(),
                   [](const rig::ScheduledCommand& x, const rig::ScheduledCommand& y) { return x.at_s < y.at_s; });
  return schedule;
}

/// The --profile FILE player, its positions checked against the rig file's limits (or the simulated
/// table's) before anything starts; the table checks its own published limits on every move.
std::optional<rig::TableProfilePlayer> load_profile(const RunArgs& a, const rig::SessionConfig& config) {
  if (a.profile_opt->count() == 0) return std::nullopt;
  rig::PlanFile plan;
  try {
    plan = rig::load_plan_file(a.profile);
  } catch (const rig::PlanFileError& e) {
    throw UsageError(e.what());
  }
  const bool simulated = !std::holds_alternative<std::monostate>(config.sim);
  std::optional<rig::TableLimits> limits;
  if (simulated) limits = rig::TableModelConfig{}.limits;
  if (config.table.rig_table && config.table.rig_table->limits) limits = config.table.rig_table->limits;
  if (limits) {
    const std::vector<std::string> problems = rig::plan_limit_problems(plan.positions, *limits);
    if (!problems.empty()) {
      std::string all = "--profile: the table cannot play this profile:";
      for (const std::string& p : problems) all += "\n  " + p;
      throw UsageError(all);
    }
  }
  return rig::TableProfilePlayer(std::move(plan.positions));
}

/// The status line headless runs print once a second.
void print_status_line(const rig::Session& session, const rig::SessionSnapshot& snap) {
  std::string fdi = "no sample yet";
  std::string ls_err = "-";
  if (snap.have_sample) {
    const estimators::FdiResult& r = snap.sample.bank.fdi;
    fdi = fmt::format("fdi {} |p|² {:.1f}/{:.1f} mask {}/{}", to_string(r.state), r.statistic, r.threshold,
                      r.mask.count(), session.block().channel_count());
    const estimators::BankEstimate& ls = snap.sample.bank[estimators::BankEstimator::kLeastSquares];
    if (snap.truth.known && snap.truth.at_rest && ls.status == estimators::Status::kOk) {
      ls_err = fmt::format("{:.4f}", (ls.estimate.f_inB - snap.truth.f_inB).norm());
    }
  }
  std::printf("t = %4.1f s  sets %llu  lost %llu  %s  table %s  ls error %s m/s²\n", snap.t_s,
              static_cast<unsigned long long>(snap.link.sets_processed),
              static_cast<unsigned long long>(snap.link.sets_lost()), fdi.c_str(),
              snap.table.have_status ? rig::table_state_word(snap.table.status) : "unknown", ls_err.c_str());
  std::fflush(stdout);
}

ExitCode run(const RunArgs& a) {
  SignalCatcher signals;
  const bool simulated = a.rig_opt->count() == 0;
  rig::SessionConfig config = session_config(a);
  config.pipeline.realtime_reader = !a.no_realtime;
  if (a.p_fa_opt->count() > 0) {
    // The range of the command "p-fa P" (rig/session_command.hpp), which can change it later.
    if (!(a.p_fa > 0.0 && a.p_fa < 0.5)) {
      throw UsageError(fmt::format("--p-fa {} is not a probability in (0, 0.5); give the detector's per-sample "
                                   "false-alarm probability, e.g. 1e-4 (default 1e-3)",
                                   estimators::number_text(a.p_fa)));
    }
    // As FaultDetector::set_false_alarm_probability does: the CUSUM rate keeps its ratio to p_fa,
    // so --p-fa P starts the detector that "0:p-fa P" would switch to.
    estimators::FdiOptions& fdi = config.pipeline.bank.fdi;
    fdi.cusum_rate = fdi.cusum_rate / fdi.p_fa * a.p_fa;
    fdi.p_fa = a.p_fa;
  }
  if (a.duration_opt->count() > 0 && !(a.duration_s > 0.0 && std::isfinite(a.duration_s))) {
    throw UsageError(fmt::format("--duration {} must be a positive number of seconds", a.duration_s));
  }
  std::vector<rig::ScheduledCommand> schedule = parse_schedule(a, config.pipeline.block.sensor_count());
  std::vector<ScheduledNote> notes = parse_notes(a);
  std::optional<rig::TableProfilePlayer> profile = load_profile(a, config);
  rig::RecordingInfo info;
  if (!a.record.empty()) {
    info.lab = a.lab;
    info.group = a.group;
    info.operator_name = a.operator_name;
    if (simulated) {
      info.seed = a.seed;
      info.calibration_file = a.cal;
    } else {
      info.rig_file = a.rig;
      info.calibration_file = !a.cal.empty() ? a.cal : rig::load_rig_file(a.rig).calibration.string();
    }
    info.command_line = "redlab run --record " + a.record;
    if (a.p_fa_opt->count() > 0) info.command_line += " --p-fa " + estimators::number_text(a.p_fa);
  } else if (a.force || !a.lab.empty() || !a.group.empty() || !a.operator_name.empty()) {
    throw UsageError("--force, --lab, --group and --operator describe a recording; give --record FILE");
  }

  // The dashboard takes over the terminal before anything slow starts, so a Ctrl-C during
  // start-up already finds it in raw mode and restores it.
  std::optional<RawTerminal> terminal;
  if (!a.no_dashboard) {
    try {
      terminal.emplace();
    } catch (const std::runtime_error& e) {
      throw UsageError(e.what());
    }
  }

  rig::Session session(std::move(config));
  // The recorder before the session starts: the file is refused or created before the rig comes
  // up, and it holds the session's very first sample set (recorder.hpp).
  std::optional<rig::Recorder> recorder;
  if (!a.record.empty()) {
    rig::RecorderOptions ro;
    ro.overwrite = a.force;
    try {
      recorder.emplace(session, a.record, info, ro);
    } catch (const rig::SessionFileError&) {
      if (terminal) terminal->restore();
      throw;  // its status in run_subcommand()
    }
  }
  const rig::Transition started = session.start();
  rig::SessionSnapshot snap;
  session.snapshot(snap);
  std::string why;
  if (session.sensors() == nullptr || in_error(snap, "simulated rig", why) || in_error(snap, "sensor board", why)) {
    if (terminal) terminal->restore();
    if (recorder) {
      session.stop();
      recorder->stop();
      std::error_code ec;
      std::filesystem::remove(a.record, ec);  // it holds no sample set: nothing recorded is lost
    }
    throw LinkError(started.message);
  }
  if (recorder) recorder->start();
  if (!terminal) {
    std::printf("source: %s\ncalibration: %s\n", session.config().source_text.c_str(),
                session.config().calibration_text.c_str());
    if (!started.ok()) std::printf("%s; the sensors stream, the table is retried every 2 s\n", started.message.c_str());
    std::fflush(stdout);
  }

  ExitCode exit_code = kExitOk;
  std::string end_reason;
  int commands_sent = 0;
  RunLog log;
  log.dashboard = terminal.has_value();
  DashboardKeys keys(session.block().sensor_count());
  keys.recorder = recorder ? &*recorder : nullptr;
  bool recording_failed = false;
  if (recorder) log.show("recording to " + a.record + (terminal ? " (n: type a note)" : ""));
  double next_status_s = 1.0;
  std::optional<DashboardScreen> screen;
  if (terminal) screen.emplace(*terminal, session, log, keys);
  for (bool quit = false; !quit;) {
    const double t = session.now_s();
    if (const int sig = SignalCatcher::caught(); sig != 0) {
      end_reason = fmt::format("stopped by signal {}", sig);
      exit_code = kExitInterrupted;
      break;
    }
    if (a.duration_opt->count() > 0 && t >= a.duration_s) break;
    session.snapshot(snap);
    if (in_error(snap, "simulated rig", why) || in_error(snap, "sensor board", why)) {
      end_reason = why + "; stopping";
      exit_code = kExitLink;
      break;
    }
    if (snap.link.sets_processed == 0 && t >= kFirstSetTimeout_s) {
      end_reason = run_no_sets_text(session.config(), a.rig, snap.link, t);
      exit_code = kExitLink;
      break;
    }
    for (rig::ScheduledCommand& s : schedule) {
      if (!s.done && s.at_s <= t) {
        s.done = true;
        log.scheduled.push_back(session.submit(s.command));
        ++commands_sent;
      }
    }
    log.take(session);
    if (recorder) {
      for (ScheduledNote& n : notes) {
        if (!n.done && n.at_s <= t) {
          n.done = true;
          recorder->note(n.text);
          log.show("note: " + n.text);
        }
      }
      if (!recording_failed && recorder->status().state == rig::RecorderState::kFailed) {
        // The recording stops; the session goes on (recorder.hpp).
        recording_failed = true;
        log.show(recorder->status().message);
      }
    }
    if (profile) {
      std::vector<std::string> lines;
      profile->step(session, snap, lines);
      for (const std::string& l : lines) log.show(l);
      if (profile->status().phase == rig::TableProfilePlayer::Phase::kFailed) {
        end_reason = profile->status().message;
        exit_code = kExitFailure;
        break;
      }
      // Without --duration the run ends when the profile has played.
      if (profile->finished() && a.duration_opt->count() == 0) break;
    }

    if (!terminal) {
      if (t >= next_status_s) {
        next_status_s += 1.0;
        print_status_line(session, snap);
      }
    } else {
      const DashboardScreen::Turn turn = screen->turn(snap, t);
      if (turn == DashboardScreen::Turn::kTerminalClosed) {
        end_reason = "the terminal closed";
        quit = true;
      } else if (turn == DashboardScreen::Turn::kQuit) {
        quit = true;
      }
    }
    if (quit) break;
    // Sleep until the next thing to do, at most one frame; keys and signals end the wait early.
    int wait_ms = static_cast<int>(kDashboardFramePeriod.count());
    const double now_s = session.now_s();
    const auto until = [&](double at_s) { wait_ms = std::min(wait_ms, static_cast<int>(std::max(0.0, (at_s - now_s) * 1000.0))); };
    for (const rig::ScheduledCommand& s : schedule) {
      if (!s.done) until(s.at_s);
    }
    for (const ScheduledNote& n : notes) {
      if (!n.done) until(n.at_s);
    }
    if (!terminal) until(next_status_s);
    if (a.duration_opt->count() > 0) until(a.duration_s);
    pollfd in{terminal ? STDIN_FILENO : -1, POLLIN, 0};
    (void)::poll(&in, 1, wait_ms);
  }

  // Orderly shutdown: the Session brings the table, the board and the rig down in that order;
  // every command still in flight gets its outcome and every event enters the log.
  const double elapsed_s = session.now_s();
  session.stop();
  log.take(session);
  // The recorder after the session: the file then holds every set up to the session's end.
  std::optional<rig::RecorderStatus> recorded;
  if (recorder) {
    recorder->stop();
    recorded = recorder->status();
  }
  if (terminal) {
    terminal->restore();
    for (const std::string& m : log.messages) std::printf("%s\n", m.c_str());
  }
  session.snapshot(snap);
  // A run that ended (--duration, q, a profile played) before the first-set timeout, with no set.
  if (snap.link.sets_processed == 0 && end_reason.empty() && exit_code == kExitOk) {
    end_reason = run_no_sets_text(session.config(), a.rig, snap.link, elapsed_s);
    exit_code = kExitLink;
  }
  if (!end_reason.empty()) std::fprintf(stderr, "redlab run: %s\n", end_reason.c_str());
  print_summary(session.final_stats(), log.fdi_all, session, snap.link, elapsed_s, commands_sent, log.commands_failed,
                simulated ? std::optional<std::uint64_t>(a.seed) : std::nullopt);
  if (recorded) {
    if (recorded->state == rig::RecorderState::kFailed && !recording_failed) std::printf("%s\n", recorded->message.c_str());
    std::printf("recorded %s: %llu sets in %llu batches, %llu events; dropped by the recorder %llu (at most %llu of %zu "
                "waited in its queue)%s\n",
                a.record.c_str(), static_cast<unsigned long long>(recorded->counts.sets),
                static_cast<unsigned long long>(recorded->counts.batches),
                static_cast<unsigned long long>(recorded->counts.events),
                static_cast<unsigned long long>(recorded->counts.tap_dropped),
                static_cast<unsigned long long>(recorded->counts.max_queue_depth), rig::SampleTap::kCapacity,
                recorded->state == rig::RecorderState::kFailed ? "; the recording stopped early" : "");
    std::fflush(stdout);
  }
  if (exit_code == kExitOk && (snap.link.sets_lost() > 0 || log.commands_failed > 0)) exit_code = kExitFailure;
  if (exit_code == kExitOk && recorded &&
      (recorded->state == rig::RecorderState::kFailed || recorded->counts.tap_dropped > 0)) {
    exit_code = kExitFailure;
  }
  return exit_code;
}

}  // namespace

// -- run: run command --
rig::SessionConfig bench_session_config(const BenchChoice& b) {
  try {
    if (!b.rig_given) {
      rig::SimBenchOptions o;
      o.block = b.block;
      o.rate_Hz = b.rate_Hz;
      o.seed = b.seed;
      o.unit_spread = b.unit_spread;
      o.nominal = b.nominal;
      o.calibration = b.cal;
      o.exe = "/proc/self/exe";
      if (!b.table_tilt_deg.empty()) o.table_tilt = table_tilt(b.table_tilt_deg);
      return rig::simulated_session_config(o);
    }
    return rig::rig_session_config(rig::load_rig_file(b.rig), b.cal);
  } catch (const rig::SessionSetupError& e) {
    throw UsageError(e.what());
  } catch (const rig::RigFileError& e) {
    throw UsageError(e.what());
  }
}

void add_run_command(CLI::App& app) {
  auto args = std::make_shared<RunArgs>();
  CLI::App* cmd = app.add_subcommand(
      "run", "Live view: estimates, truth, FDI, link and table; the simulated rig unless --rig (app/docs/run.md)");
  args->rig_opt = cmd->add_option("--rig", args->rig, "rig file of a real bench (rig/docs/rig-file.md)");
  args->block_opt = cmd->add_option("--block", args->block, "simulated rig: block preset or file (default n4-octa)");
  args->rate_opt = cmd->add_option("--rate", args->rate_Hz, "simulated rig: sample sets per second, 10-2000 (default 100; see app/docs/run.md)");
  args->seed_opt = cmd->add_option("--seed", args->seed, "simulated rig: seed of its units and noise (default 1)");
  CLI::Option* spread = cmd->add_flag(
      "--unit-spread", args->unit_spread,
      "simulated rig: units as manufactured (own offset, sensitivity, misalignment), converted with the "
      "simulator's unit parameters");
  CLI::Option* nominal = cmd->add_flag(
      "--nominal", args->nominal, "with --unit-spread: use the datasheet conversion instead of the unit parameters");
  nominal->needs(spread);
  cmd->add_option("--cal", args->cal,
                  "calibration file to convert with (rig/docs/calibration-file.md); with --rig it overrides the rig "
                  "file's calibration key");
  CLI::Option* tilt = cmd->add_option("--table-tilt", args->table_tilt_deg,
                                      "simulated rig: ROLL,PITCH, its table's offsets in ° (default 0,0; see "
                                      "calibrate --table-offsets)")
                          ->delimiter(',')
                          ->expected(2);
  args->duration_opt = cmd->add_option("--duration", args->duration_s, "stop after SECONDS");
  cmd->add_flag("--no-dashboard", args->no_dashboard, "headless: a status line a second and a summary at the end");
  cmd->add_flag("--no-realtime", args->no_realtime,
                "read the board at normal priority, not SCHED_FIFO (see app/docs/run.md, \"Real-time reader\")");
  cmd->add_option("--at", args->at, "\"T:COMMAND\": run COMMAND at T seconds (repeatable; see app/docs/run.md)");
  args->p_fa_opt = cmd->add_option("--p-fa", args->p_fa,
                                   "the fault detector's per-sample false-alarm probability at the start, 0 < P < 0.5 "
                                   "(default 1e-3; the command \"p-fa P\" changes it while running)");
  cmd->add_option("--record", args->record,
                  "record the session into FILE (a session file, rig/docs/session-file.md); n types a note");
  cmd->add_flag("--force", args->force, "with --record: replace an existing file");
  cmd->add_option("--lab", args->lab, "with --record: the lab, for the file's metadata");
  cmd->add_option("--group", args->group, "with --record: the group");
  cmd->add_option("--operator", args->operator_name, "with --record: who ran it");
  args->profile_opt = cmd->add_option(
      "--profile", args->profile,
      "play a table profile: the positions and dwells of a plan file (rig/docs/plan-file.md); without --duration "
      "the run ends when it has played");
  args->rig_opt->excludes(args->block_opt)->excludes(args->rate_opt)->excludes(args->seed_opt)->excludes(spread)->excludes(nominal)->excludes(tilt);
  cmd->footer(run_help_footer());
  cmd->callback([args] { run_subcommand("run", [&] { return run(*args); }); });
}

}  // namespace redlab::app
