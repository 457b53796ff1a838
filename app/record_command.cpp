// `redlab record`: a session recorded into a session file (rig/recorder.hpp, rig/session_file.hpp)
// on the simulated rig or a rig file; `redlab session info FILE` and `redlab session list DIR`:
// what a session file holds, read back with rig::SessionFileReader. Argument handling and
// presentation only. The page is app/docs/record.md; the file's schema rig/docs/session-file.md.
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_setup.hpp"
#include "run/terminal.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;
using estimators::number_text;
using rig::SessionFileError;

/// Longest recording (s): a day; 8 channels at 2 kHz are then about 10 GB.
constexpr double kMaxSeconds = 86400.0;
/// How often the main loop looks at the recorder, the session and the signals.
constexpr std::chrono::milliseconds kLoopPeriod{100};
/// A progress line every this often (s): sparse enough for a log, often enough to see it live.
constexpr double kProgressEvery_s = 10.0;

struct RecordArgs {
  std::string rig;
  std::string block{"n4-octa"};
  std::uint64_t seed{1};
  double rate_Hz{100.0};
  std::string cal;
  double seconds{0.0};
  std::string group;
  std::string lab;
  std::string operator_name;
  std::string out;
  bool force{false};
  CLI::Option* rig_opt{nullptr};
  CLI::Option* seconds_opt{nullptr};
};

/// "12.3 kB", "4.56 MB": a file's size for people.
std::string size_text(std::uintmax_t bytes) {
  if (bytes < 1000) return fmt::format("{} B", bytes);
  if (bytes < 1'000'000) return fmt::format("{:.1f} kB", static_cast<double>(bytes) / 1e3);
  if (bytes < 1'000'000'000) return fmt::format("{:.2f} MB", static_cast<double>(bytes) / 1e6);
  return fmt::format("{:.2f} GB", static_cast<double>(bytes) / 1e9);
}

/// The session file and its log (a recording in progress, or one that was killed).
std::uintmax_t file_bytes(const fs::path& path) {
  std::uintmax_t total = 0;
  for (const char* suffix : {"", "-wal"}) {
    std::error_code ec;
    const std::uintmax_t n = fs::file_size(fs::path(path.string() + suffix), ec);
    if (!ec) total += n;
  }
  return total;
}

std::string quoted_arg(const std::string& s) {
  const bool plain = !s.empty() && std::all_of(s.begin(), s.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) != 0 || std::string_view("-_./:=,+").find(c) != std::string_view::npos;
  });
  if (plain) return s;
  std::string q = "'";
  for (const char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

/// The command line as given, for the file's metadata.
std::string command_line(const RecordArgs& a) {
  std::string c = "redlab record";
  const auto add = [&c](const char* option, const std::string& v) {
    if (!v.empty()) c += std::string(" ") + option + " " + quoted_arg(v);
  };
  if (a.rig_opt->count() > 0) {
    add("--rig", a.rig);
  } else {
    add("--block", a.block);
    add("--rate", number_text(a.rate_Hz));
    add("--seed", std::to_string(a.seed));
  }
  add("--cal", a.cal);
  if (a.seconds_opt->count() > 0) add("--seconds", number_text(a.seconds));
  add("--lab", a.lab);
  add("--group", a.group);
  add("--operator", a.operator_name);
  add("--out", a.out);
  if (a.force) c += " --force";
  return c;
}

ExitCode record(const RecordArgs& a) {
  const bool timed = a.seconds_opt->count() > 0;
  if (timed && (!(a.seconds > 0.0) || a.seconds > kMaxSeconds)) {
    throw UsageError(fmt::format("--seconds {} is out of range; give the recording's length in seconds, above 0 and "
                                 "at most {}",
                                 number_text(a.seconds), number_text(kMaxSeconds)));
  }
  std::optional<rig::SessionConfig> config;
  rig::RecordingInfo info;
  try {
    if (a.rig_opt->count() == 0) {
      rig::SimBenchOptions o;
      o.block = a.block;
      o.rate_Hz = a.rate_Hz;
      o.seed = a.seed;
      o.calibration = a.cal;
      o.exe = "/proc/self/exe";
      config = rig::simulated_session_config(o);
      info.seed = a.seed;
      info.calibration_file = a.cal;
    } else {
      const rig::RigFile rig = rig::load_rig_file(a.rig);
      config = rig::rig_session_config(rig, a.cal);
      info.rig_file = a.rig;
      info.calibration_file = !a.cal.empty() ? a.cal : rig.calibration.string();
    }
  } catch (const rig::SessionSetupError& e) {
    throw UsageError(e.what());
  }
  info.group = a.group;
  info.lab = a.lab;
  info.operator_name = a.operator_name;
  info.command_line = command_line(a);

  SignalCatcher signals;
  rig::Session session(std::move(*config));
  config.reset();
  rig::RecorderOptions ro;
  ro.overwrite = a.force;
  std::optional<rig::Recorder> recorder;
  // Before the session starts: the file is refused or created before the rig comes up, and the
  // recording holds the session's very first sample set. A SessionFileError gets its status in
  // run_subcommand() (command_errors.hpp).
  recorder.emplace(session, a.out, info, ro);
  const fs::path out = a.out;
  const rig::Transition started = session.start();
  rig::SessionSnapshot snap;
  session.snapshot(snap);
  for (const rig::ComponentView& c : snap.components) {
    if ((c.name == "simulated rig" || c.name == "sensor board") && c.state == rig::ComponentState::kError) {
      session.stop();
      recorder->stop();
      // The file holds no sample set: nothing of a recording would be lost with it.
      std::error_code ec;
      fs::remove(out, ec);
      throw LinkError(started.message + "; no session file written");
    }
  }
  recorder->start();
  std::printf("recording to %s\nsource: %s\ncalibration: %s\n", out.string().c_str(),
              session.config().source_text.c_str(), session.config().calibration_text.c_str());
  if (!started.ok()) std::printf("%s; recording the sensors meanwhile\n", started.message.c_str());
  std::printf("%s\n", timed ? fmt::format("for {} s", number_text(a.seconds)).c_str()
                            : "until Ctrl-C (SIGINT), SIGTERM or SIGHUP");
  std::fflush(stdout);

  const auto t0 = std::chrono::steady_clock::now();
  const auto elapsed_s = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
  double next_progress_s = kProgressEvery_s;
  ExitCode code = kExitOk;
  std::string failure;
  int signal_caught = 0;
  for (;;) {
    std::this_thread::sleep_for(kLoopPeriod);
    if ((signal_caught = SignalCatcher::caught()) != 0) break;
    if (timed && elapsed_s() >= a.seconds) break;
    const rig::RecorderStatus st = recorder->status();
    if (st.state == rig::RecorderState::kFailed) {
      failure = st.message;
      code = kExitFailure;
      break;
    }
    session.snapshot(snap);
    bool link_failed = false;
    for (const rig::ComponentView& c : snap.components) {
      if ((c.name == "simulated rig" || c.name == "sensor board") && c.state == rig::ComponentState::kError) {
        failure = fmt::format("the {} failed: {}; the recording ends here", c.name, c.error);
        link_failed = true;
      }
    }
    if (link_failed) {
      code = kExitLink;
      break;
    }
    if (elapsed_s() >= next_progress_s) {
      next_progress_s += kProgressEvery_s;
      std::printf("progress: %.0f s, %llu sets, %llu events, %llu dropped, %s\n", elapsed_s(),
                  static_cast<unsigned long long>(st.counts.sets), static_cast<unsigned long long>(st.counts.events),
                  static_cast<unsigned long long>(st.counts.tap_dropped), size_text(file_bytes(out)).c_str());
      std::fflush(stdout);
    }
  }
  // The session first, so that the recording holds every set up to its end.
  session.stop();
  recorder->stop();
  const rig::RecorderStatus st = recorder->status();
  if (st.state == rig::RecorderState::kFailed && failure.empty()) {
    failure = st.message;
    code = kExitFailure;
  }
  if (!failure.empty()) std::printf("%s\n", failure.c_str());
  const rig::LinkStats link = session.sensors() != nullptr && session.sensors()->pipeline() != nullptr
                                  ? session.sensors()->pipeline()->link_stats()
                                  : rig::LinkStats{};
  try {
    const rig::SessionFileReader r(out);
    const rig::SessionCounts n = r.counts();
    const rig::SetSpan span = r.set_span();
    const double duration_s = span.empty ? 0.0 : static_cast<double>(span.last_host_ns - span.first_host_ns) * 1e-9;
    std::printf("recorded %s: %llu sets over %.2f s, %llu events, %llu table states, %llu link rows, %s\n",
                out.string().c_str(), static_cast<unsigned long long>(n.sets), duration_s,
                static_cast<unsigned long long>(n.events), static_cast<unsigned long long>(n.table_states),
                static_cast<unsigned long long>(n.link_stats), size_text(file_bytes(out)).c_str());
  } catch (const SessionFileError& e) {
    std::printf("the session file cannot be read back: %s\n", e.what());
    if (code == kExitOk) code = kExitFailure;
  }
  std::printf("dropped by the recorder: %llu (at most %llu of %zu sets waited in its queue); lost on the link: %llu\n",
              static_cast<unsigned long long>(st.counts.tap_dropped),
              static_cast<unsigned long long>(st.counts.max_queue_depth), rig::SampleTap::kCapacity,
              static_cast<unsigned long long>(link.sets_lost()));
  std::fflush(stdout);
  if (code == kExitOk && (st.counts.tap_dropped > 0 || link.sets_lost() > 0)) code = kExitFailure;
  if (code == kExitOk && signal_caught != 0 && timed) code = kExitInterrupted;
  return code;
}

// ---------------------------------------------------------------------------------------------
// session info, session list
// ---------------------------------------------------------------------------------------------

/// What one session file holds, read once.
struct SessionSummary {
  rig::SessionMetadata meta;
  rig::SessionCounts counts;
  rig::SetSpan span;
  std::vector<std::string> integrity;
  std::uintmax_t bytes{0};
  bool closed{false};
  std::string calibration;
  /// link_stats counters the file predates (SessionFileReader::missing_link_counters()).
  std::vector<std::string> missing_counters;
  [[nodiscard]] bool sound() const { return integrity == std::vector<std::string>{"ok"}; }
  [[nodiscard]] double duration_s() const {
    return span.empty ? 0.0 : static_cast<double>(span.last_host_ns - span.first_host_ns) * 1e-9;
  }
};

SessionSummary summarise(const fs::path& path) {
  const rig::SessionFileReader r(path);
  SessionSummary s;
  s.meta = r.metadata();
  s.counts = r.counts();
  s.span = r.set_span();
  s.integrity = r.integrity_check();
  s.bytes = file_bytes(path);
  s.closed = r.closed();
  s.missing_counters = r.missing_link_counters();
  if (!r.calibrations().empty()) {
    const rig::SessionCalibration& c = r.calibrations().front();
    s.calibration = c.source == rig::SessionCalibration::Source::kFile
                        ? fmt::format("{} (embedded, {} bytes): {}", c.path, c.file_text.size(), c.description)
                        : c.description;
  }
  return s;
}

std::string or_dash(const std::string& s) { return s.empty() ? "-" : s; }

std::string integrity_text(const SessionSummary& s) {
  if (s.sound()) return "ok";
  std::string t = "FAILED:";
  for (const std::string& line : s.integrity) t += " " + line + ";";
  return t;
}

std::string sets_text(const SessionSummary& s) {
  if (s.span.empty) return "0";
  std::string t = fmt::format("{} (seq {} … {}", s.counts.sets, s.span.first_seq, s.span.last_seq);
  if (s.span.seq_breaks == 0) return t + ", contiguous)";
  return t + fmt::format(", {} breaks, {} missing)", s.span.seq_breaks, s.span.seq_missing);
}

ExitCode session_info(const std::string& file) {
  const SessionSummary s = summarise(file);  // a SessionFileError: its status in run_subcommand()
  const rig::SessionMetadata& m = s.meta;
  std::printf("file: %s (%s)\n", file.c_str(), size_text(s.bytes).c_str());
  std::printf("format: RedLab session, schema %d, written by %s\n", rig::kSessionSchemaVersion, or_dash(m.software).c_str());
  std::printf("lab: %s  group: %s  operator: %s\n", or_dash(m.lab).c_str(), or_dash(m.group).c_str(),
              or_dash(m.operator_name).c_str());
  std::printf("rig: %s%s%s\n", m.rig.c_str(), m.seed ? fmt::format(" (seed {})", *m.seed).c_str() : "",
              m.rig_file.empty() ? "" : fmt::format(", rig file {} (embedded)", m.rig_file).c_str());
  std::printf("block: %s, %d channels, %s\n", m.block.c_str(), m.channels,
              m.rate_Hz > 0.0 ? fmt::format("{} Hz configured", number_text(m.rate_Hz)).c_str() : "rate not configured");
  std::printf("calibration: %s\n", or_dash(s.calibration).c_str());
  std::printf("start: %s\n", or_dash(m.start_utc).c_str());
  if (s.closed) {
    std::printf("end: %s (%s)\n", m.end_utc.c_str(), or_dash(m.end_reason).c_str());
  } else {
    std::printf("end: not closed: the recording was killed or stopped on a full disk; every batch it committed is "
                "below\n");
  }
  std::printf("duration: %.2f s of sample sets\n", s.duration_s());
  std::printf("sets: %s\n", sets_text(s).c_str());
  std::printf("events: %llu  table states: %llu  link stats: %llu\n", static_cast<unsigned long long>(s.counts.events),
              static_cast<unsigned long long>(s.counts.table_states),
              static_cast<unsigned long long>(s.counts.link_stats));
  if (!s.missing_counters.empty()) {
    std::string names;
    for (const std::string& c : s.missing_counters) names += (names.empty() ? "'" : ", '") + c + "'";
    std::printf("note: written before the link counter%s %s existed: absent, read as 0\n",
                s.missing_counters.size() == 1 ? "" : "s", names.c_str());
  }
  std::printf("integrity: %s\n", integrity_text(s).c_str());
  std::fflush(stdout);
  return s.sound() ? kExitOk : kExitFailure;
}

/// A file beside a session that belongs to it (its log, its shared memory, a creation's leftover).
bool companion_file(const fs::path& p) {
  const std::string name = p.filename().string();
  if (!name.empty() && name[0] == '.') return true;
  for (const std::string suffix : {"-wal", "-shm", "-journal"}) {
    if (name.size() > suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0) {
      std::error_code ec;
      if (fs::exists(fs::path(p.string().substr(0, p.string().size() - suffix.size())), ec)) return true;
    }
  }
  return false;
}

/// `message` without the path it starts with: the reason alone, for a one-line listing.
std::string reason_of(const std::string& message, const std::string& path) {
  std::string r = message.rfind(path, 0) == 0 ? message.substr(path.size()) : message;
  while (!r.empty() && (r.front() == ':' || r.front() == ' ')) r.erase(0, 1);
  return r;
}

ExitCode session_list(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    throw UsageError(fmt::format("{}: {}; give the folder that holds the session files", dir,
                                 fs::exists(dir, ec) ? "is not a folder" : "no such folder"));
  }
  std::vector<fs::path> files;
  for (const fs::directory_entry& e : fs::directory_iterator(dir, ec)) {
    if (e.is_regular_file(ec) && !companion_file(e.path())) files.push_back(e.path());
  }
  std::sort(files.begin(), files.end());
  int sessions = 0;
  int others = 0;
  int damaged = 0;
  for (const fs::path& p : files) {
    const std::string name = p.filename().string();
    try {
      const SessionSummary s = summarise(p);
      ++sessions;
      damaged += s.sound() ? 0 : 1;
      std::printf("%s  lab %s  group %s  operator %s  start %s  %.1f s  %llu sets%s  %llu events  %s  integrity %s\n",
                  name.c_str(), or_dash(s.meta.lab).c_str(), or_dash(s.meta.group).c_str(),
                  or_dash(s.meta.operator_name).c_str(), or_dash(s.meta.start_utc).c_str(), s.duration_s(),
                  static_cast<unsigned long long>(s.counts.sets),
                  s.span.seq_breaks == 0 ? "" : fmt::format(" ({} missing)", s.span.seq_missing).c_str(),
                  static_cast<unsigned long long>(s.counts.events), s.closed ? "closed" : "not closed",
                  integrity_text(s).c_str());
    } catch (const SessionFileError& e) {
      ++others;
      std::printf("%s  not a session: %s\n", name.c_str(), reason_of(e.what(), p.string()).c_str());
    }
  }
  std::printf("%d session file%s, %d other file%s in %s\n", sessions, sessions == 1 ? "" : "s", others,
              others == 1 ? "" : "s", dir.c_str());
  std::fflush(stdout);
  return damaged == 0 ? kExitOk : kExitFailure;
}

}  // namespace

// -- record --
void add_record_command(CLI::App& app) {
  auto args = std::make_shared<RecordArgs>();
  CLI::App* cmd = app.add_subcommand(
      "record", "Record a session into a session file (SQLite, rig/docs/session-file.md); the simulated rig unless "
                "--rig (app/docs/record.md)");
  args->rig_opt = cmd->add_option("--rig", args->rig, "rig file of a real bench (rig/docs/rig-file.md)");
  CLI::Option* block = cmd->add_option("--block", args->block, "simulated rig: block preset or file (default n4-octa)");
  CLI::Option* seed = cmd->add_option("--seed", args->seed, "simulated rig: seed of its units and noise (default 1)");
  CLI::Option* rate = cmd->add_option("--rate", args->rate_Hz, "simulated rig: sample sets per second, 10-2000 "
                                                               "(default 100)");
  cmd->add_option("--cal", args->cal,
                  "calibration file to convert with, embedded in the recording (rig/docs/calibration-file.md); with "
                  "--rig it overrides the rig file's calibration key");
  args->seconds_opt = cmd->add_option("--seconds", args->seconds, "stop after SECONDS (default: at Ctrl-C)");
  cmd->add_option("--group", args->group, "the students' group, e.g. 3");
  cmd->add_option("--lab", args->lab, "the lab exercise, e.g. \"Lab 2: noise\"");
  cmd->add_option("--operator", args->operator_name, "who ran the bench");
  cmd->add_option("--out", args->out, "the session file to write (never overwritten without --force), e.g. "
                                      "group3.sqlite")
      ->required();
  cmd->add_flag("--force", args->force, "replace --out if it exists (its recording is lost)");
  args->rig_opt->excludes(block)->excludes(seed)->excludes(rate);
  cmd->callback([args] { run_subcommand("record", [&] { return record(*args); }); });
}

void add_session_command(CLI::App& app) {
  CLI::App* cmd = app.add_subcommand("session", "What session files hold: session info FILE, session list DIR "
                                                "(app/docs/record.md)");
  cmd->require_subcommand(1);
  auto file = std::make_shared<std::string>();
  CLI::App* info = cmd->add_subcommand("info", "metadata, duration, rows per table and integrity of a session file");
  info->add_option("FILE", *file, "a session file (redlab record --out)")->required();
  info->callback([file] { run_subcommand("session info", [&] { return session_info(*file); }); });
  auto dir = std::make_shared<std::string>();
  CLI::App* list = cmd->add_subcommand("list", "one line per session file of a folder (an instructor's ten groups)");
  list->add_option("DIR", *dir, "the folder")->required();
  list->callback([dir] { run_subcommand("session list", [&] { return session_list(*dir); }); });
}

}  // namespace redlab::app
