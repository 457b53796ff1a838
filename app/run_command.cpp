// `redlab run`: the live view. Argument handling and wiring: the bench itself is a rig::Session
// (simulated rig as a child process, or a rig file; sensor board; tilt table), and this file shows
// it as the terminal dashboard (run/dashboard) or headless status lines and a summary. The page
// is app/docs/run.md.
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/table_profile.hpp"
#include "redlab/rig/table_text.hpp"
#include "run/dashboard.hpp"
#include "run/terminal.hpp"

namespace redlab::app {
namespace {

/// Dashboard redraw period (~10 Hz).
constexpr std::chrono::milliseconds kFramePeriod{100};
/// Table step of an arrow key (rad).
constexpr double kKeyStep_rad = 5.0 * kDegToRad;

struct RunArgs {
  std::string rig;
  std::string block{"n4-octa"};
  double rate_Hz{100.0};
  double duration_s{0.0};
  bool no_dashboard{false};
  std::vector<std::string> at;
  std::string profile;
  std::uint64_t seed{1};
  bool nominal{false};
  bool unit_spread{false};
  std::string cal;  ///< --cal FILE: calibration file; overrides the rig file's `calibration` key
  std::vector<double> table_tilt_deg;  ///< simulated rig: its table's offsets (roll, pitch) in degrees
  CLI::Option* rig_opt{nullptr};
  CLI::Option* block_opt{nullptr};
  CLI::Option* rate_opt{nullptr};
  CLI::Option* duration_opt{nullptr};
  CLI::Option* seed_opt{nullptr};
  CLI::Option* profile_opt{nullptr};
};

/// The fault kinds the dashboard's `f` key cycles through, with the value it uses for each.
struct FaultPreset {
  const char* kind;
  const char* value;  ///< "" for kinds without a value
};
constexpr FaultPreset kFaultCycle[] = {
    {"bias-step", "1.0"}, {"bias-ramp", "0.5"}, {"stuck", ""}, {"dead-zero", ""},
    {"dead-rail", ""},    {"noise", "20"},      {"scale", "1.2"}, {"dropout", "0.05"},
};
constexpr std::size_t kFaultCycleSize = sizeof(kFaultCycle) / sizeof(kFaultCycle[0]);

/// One line of the log as `redlab run` prints it ("t = 2.04 s: home: homing (table)").
std::string event_line(const rig::Session& session, const rig::SessionEvent& e) {
  if (e.kind == rig::SessionEvent::Kind::kCommand) {
    const std::optional<rig::CommandOutcome> o = session.outcome(e.command_id);
    const std::string command = o ? o->command : std::string("?");
    if (e.source == "table") return fmt::format("t = {:.2f} s: {}: {} (table)", e.t_s, command, e.text);
    if (e.source == "simulated rig") return fmt::format("t = {:.2f} s: {} (simulated rig): {}", e.t_s, command, e.text);
    return fmt::format("t = {:.2f} s: {}: {} ({})", e.t_s, command, e.text, rig::to_string(e.status));
  }
  if (e.kind == rig::SessionEvent::Kind::kSim) return "sim: " + e.text;
  return fmt::format("t = {:.2f} s: {} ({})", e.t_s, e.text, e.source);
}

/// Everything a run prints at the end.
void print_summary(const rig::RunStatsView& stats, const std::vector<rig::FdiEvent>& fdi, const rig::Session& session,
                   const rig::LinkStats& link, double elapsed_s, int commands_sent, int commands_failed) {
  const estimators::Block& block = session.block();
  std::printf("summary: %.1f s, %llu sample sets processed (%s, %d channels, %g Hz)\n", elapsed_s,
              static_cast<unsigned long long>(link.sets_processed), block.name().c_str(), block.channel_count(),
              session.config().rate_Hz);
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
  std::printf("commands: %d sent, %d failed\n", commands_sent, commands_failed);
  std::printf("lost samples: %llu\n", static_cast<unsigned long long>(link.sets_lost()));
  std::fflush(stdout);
}

rig::SessionConfig session_config(const RunArgs& a) {
  try {
    if (a.rig_opt->count() == 0) {
      rig::SimBenchOptions o;
      o.block = a.block;
      o.rate_Hz = a.rate_Hz;
      o.seed = a.seed;
      o.unit_spread = a.unit_spread;
      o.nominal = a.nominal;
      o.calibration = a.cal;
      o.exe = "/proc/self/exe";
      if (!a.table_tilt_deg.empty()) o.table_tilt = table_tilt(a.table_tilt_deg);
      return rig::simulated_session_config(o);
    }
    return rig::rig_session_config(rig::load_rig_file(a.rig), a.cal);
  } catch (const rig::SessionSetupError& e) {
    throw UsageError(e.what());
  } catch (const rig::RigFileError& e) {
    throw UsageError(e.what());
  }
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

std::vector<rig::ScheduledCommand> parse_schedule(const RunArgs& a, int sensor_count, bool simulated) {
  std::vector<rig::ScheduledCommand> schedule;
  for (const std::string& entry : a.at) {
    try {
      schedule.push_back(rig::parse_scheduled_command(entry, sensor_count));
    } catch (const rig::SessionCommandError& e) {
      throw UsageError(e.what());
    }
    if (schedule.back().command.kind == rig::SessionCommand::Kind::kSim && !simulated) {
      throw UsageError(fmt::format("--at '{}': fault, clear and noise act on the simulated rig; with --rig FILE only "
                                   "table commands (move, home, stop, estop, reset) and readmit are available",
                                   entry));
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

/// What the run has taken from the session's log: the lines it shows, the FDI events for the
/// dashboard and the summary, and the failures of the scheduled commands (which decide exit 1).
struct RunLog {
  bool dashboard{false};
  std::deque<std::string> messages;        ///< dashboard: the newest four lines
  std::deque<rig::SessionEvent> fdi_recent;  ///< dashboard: the newest four FDI events
  std::vector<rig::FdiEvent> fdi_all;      ///< summary
  std::vector<std::uint64_t> scheduled;    ///< ids of the --at commands
  int commands_failed{0};
  std::uint64_t seen{0};

  void show(const std::string& m) {
    if (dashboard) {
      messages.push_back(m);
      while (messages.size() > 4) messages.pop_front();
    } else {
      std::printf("%s\n", m.c_str());
      std::fflush(stdout);
    }
  }

  void take(const rig::Session& session) {
    std::vector<rig::SessionEvent> events;
    seen = session.events_since(seen, events);
    for (const rig::SessionEvent& e : events) {
      if (e.kind == rig::SessionEvent::Kind::kFdi) {
        if (e.fdi) fdi_all.push_back(*e.fdi);
        fdi_recent.push_back(e);
        while (fdi_recent.size() > 4) fdi_recent.pop_front();
        continue;  // listed in the summary and on the dashboard's FDI line
      }
      if (e.kind == rig::SessionEvent::Kind::kComponent && e.status == rig::CommandStatus::kOk && e.text == "active") {
        continue;  // the bring-up went as planned
      }
      if (e.kind == rig::SessionEvent::Kind::kCommand && e.status != rig::CommandStatus::kOk &&
          std::find(scheduled.begin(), scheduled.end(), e.command_id) != scheduled.end()) {
        ++commands_failed;
      }
      if (e.kind == rig::SessionEvent::Kind::kSim && !dashboard) {
        std::fprintf(stderr, "%s\n", event_line(session, e).c_str());
        continue;
      }
      show(event_line(session, e));
    }
  }
};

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

/// The dashboard's keys, turned into Session commands. Returns false on `q`.
struct Keys {
  int selected_sensor{0};
  std::size_t fault_cycle{0};

  bool handle(const KeyPress& k, rig::Session& session, RunLog& log) {
    const auto submit = [&](const std::string& text) {
      try {
        (void)session.submit(rig::session_command(session, text));
      } catch (const rig::SessionCommandError& e) {
        log.show(e.what());
      }
    };
    const auto move_by = [&](double droll, double dpitch, const char* name) {
      rig::SessionCommand c;
      c.kind = rig::SessionCommand::Kind::kTable;
      c.table.kind = rig::TableRequest::Kind::kMoveBy;
      c.table.angles = {droll, dpitch};
      c.text = std::string("key ") + name;
      c.table.label = c.text;
      (void)session.submit(std::move(c));
    };
    switch (k.key) {
      case Key::kLeft: move_by(-kKeyStep_rad, 0.0, "←"); break;
      case Key::kRight: move_by(kKeyStep_rad, 0.0, "→"); break;
      case Key::kUp: move_by(0.0, kKeyStep_rad, "↑"); break;
      case Key::kDown: move_by(0.0, -kKeyStep_rad, "↓"); break;
      case Key::kChar: {
        const char c = k.ch;
        if (c == 'q' || c == 'Q') return false;
        if (c == 'h' || c == 's' || c == 'e' || c == 'r') {
          submit(c == 'h' ? "home" : c == 's' ? "stop" : c == 'e' ? "estop" : "reset");
        } else if (c >= '1' && c <= '9' && c - '1' < session.block().sensor_count()) {
          selected_sensor = c - '1';
        } else if (c == 'f' && session.simulated()) {
          const FaultPreset& p = kFaultCycle[fault_cycle];
          fault_cycle = (fault_cycle + 1) % kFaultCycleSize;
          submit(fmt::format("clear {}", selected_sensor + 1));
          submit(fmt::format("fault {} {} {}", selected_sensor + 1, p.kind, p.value));
        } else if (c == 'c' && session.simulated()) {
          submit(fmt::format("clear {}", selected_sensor + 1));
        } else if (c == 'a') {
          submit("readmit all");
        }
        break;
      }
      default: break;
    }
    return true;
  }

  [[nodiscard]] std::string next_fault(const rig::Session& session) const {
    const FaultPreset& p = kFaultCycle[fault_cycle];
    return session.simulated() ? fmt::format("{} {}", p.kind, p.value) : "(faults need the simulated rig)";
  }
};

ExitCode run(const RunArgs& a) {
  SignalCatcher signals;
  const bool simulated = a.rig_opt->count() == 0;
  rig::SessionConfig config = session_config(a);
  if (a.duration_opt->count() > 0 && !(a.duration_s > 0.0 && std::isfinite(a.duration_s))) {
    throw UsageError(fmt::format("--duration {} must be a positive number of seconds", a.duration_s));
  }
  std::vector<rig::ScheduledCommand> schedule = parse_schedule(a, config.pipeline.block.sensor_count(), simulated);
  std::optional<rig::TableProfilePlayer> profile = load_profile(a, config);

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
  const rig::Transition started = session.start();
  rig::SessionSnapshot snap;
  session.snapshot(snap);
  std::string why;
  if (session.sensors() == nullptr || in_error(snap, "simulated rig", why) || in_error(snap, "sensor board", why)) {
    if (terminal) terminal->restore();
    throw LinkError(started.message);
  }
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
  Keys keys;
  double next_status_s = 1.0;
  auto next_frame = std::chrono::steady_clock::now();
  std::vector<KeyPress> pressed;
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
    for (rig::ScheduledCommand& s : schedule) {
      if (!s.done && s.at_s <= t) {
        s.done = true;
        log.scheduled.push_back(session.submit(s.command));
        ++commands_sent;
      }
    }
    log.take(session);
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
      pressed.clear();
      pollfd in{STDIN_FILENO, POLLIN, 0};
      if (::poll(&in, 1, 0) > 0 && (in.revents & (POLLIN | POLLHUP)) != 0 && !read_keys(pressed)) {
        end_reason = "the terminal closed";
        quit = true;
      }
      for (const KeyPress& k : pressed) quit = !keys.handle(k, session, log) || quit;
      const auto now = std::chrono::steady_clock::now();
      if (now >= next_frame) {
        next_frame = now + kFramePeriod;
        DashboardData d;
        d.source = session.config().source_text;
        d.calibration = session.config().calibration_text;
        d.block = &session.block();
        d.rate_Hz = session.config().rate_Hz;
        d.t_s = t;
        d.session = &snap;
        d.fdi_events.assign(log.fdi_recent.begin(), log.fdi_recent.end());
        d.selected_sensor = keys.selected_sensor;
        d.next_fault = keys.next_fault(session);
        d.messages = log.messages;
        terminal->size(d.columns, d.rows);
        terminal->draw(render_dashboard(d));
      }
    }
    if (quit) break;
    // Sleep until the next thing to do, at most one frame; keys and signals end the wait early.
    int wait_ms = static_cast<int>(kFramePeriod.count());
    const double now_s = session.now_s();
    const auto until = [&](double at_s) { wait_ms = std::min(wait_ms, static_cast<int>(std::max(0.0, (at_s - now_s) * 1000.0))); };
    for (const rig::ScheduledCommand& s : schedule) {
      if (!s.done) until(s.at_s);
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
  if (terminal) {
    terminal->restore();
    for (const std::string& m : log.messages) std::printf("%s\n", m.c_str());
  }
  if (!end_reason.empty()) std::fprintf(stderr, "redlab run: %s\n", end_reason.c_str());
  session.snapshot(snap);
  print_summary(session.final_stats(), log.fdi_all, session, snap.link, elapsed_s, commands_sent, log.commands_failed);
  if (exit_code == kExitOk && (snap.link.sets_lost() > 0 || log.commands_failed > 0)) exit_code = kExitFailure;
  return exit_code;
}

}  // namespace

// -- run: run command --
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
  cmd->add_option("--at", args->at, "\"T:COMMAND\": run COMMAND at T seconds (repeatable; see app/docs/run.md)");
  args->profile_opt = cmd->add_option(
      "--profile", args->profile,
      "play a table profile: the positions and dwells of a plan file (rig/docs/plan-file.md); without --duration "
      "the run ends when it has played");
  args->rig_opt->excludes(args->block_opt)->excludes(args->rate_opt)->excludes(args->seed_opt)->excludes(spread)->excludes(nominal)->excludes(tilt);
  cmd->callback([args] { run_subcommand("run", [&] { return run(*args); }); });
}

}  // namespace redlab::app
