// `redlab gui`: the bench's window (gui/window). Argument handling and wiring: the bench is a
// rig::Session made as `redlab run` makes it (the simulated rig in a child process, or a rig
// file), or a recording replayed (--replay FILE), shown by a gui::BenchWindow with its charts,
// pages and panels (gui::ReplayBench: the window and its replay panel). --at plays a schedule of
// commands as `redlab run --at` does. The page is app/docs/gui.md.
#include <unistd.h>

#include <cmath>
#include <algorithm>
#include <cstdio>
#include <functional>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <system_error>
#include <vector>

#include <QApplication>
#include <QImage>
#include <QPixmap>
#include <QSurfaceFormat>
#include <QTimer>
#include <QVTKOpenGLNativeWidget.h>
#include <vtkOpenGLRenderWindow.h>
#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_command.hpp"
#include "redlab/rig/session_setup.hpp"
#include "run/terminal.hpp"
#include "window/bench_views.hpp"
#include "window/bench_window.hpp"
#include "window/command_port.hpp"
#include "window/replay/replay_bench.hpp"
#include "window/replay/replay_panel.hpp"

namespace redlab::app {
namespace {

/// The OpenGL set-up of every window, before the QApplication: VTK's format, and no
/// multisampling. VTK asks for 8× by default; under Mesa's software rasteriser that made the
/// window draw 3 times slower (tests/bench/bench_window.cpp), for edges only a little smoother.
void gui_surface_format() {
  vtkOpenGLRenderWindow::SetGlobalMaximumNumberOfMultiSamples(0);
  QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
}


/// The window's size when it is not full screen (pixels): within the private Xvfb's 1280×1024
/// screen (OffscreenDisplay), so a screenshot shows the window as a 1280-wide screen does.
constexpr int kGuiWidth = 1260;
constexpr int kGuiHeight = 960;
/// The sizes --size takes (pixels): readable panels at least, and within the Xvfb's screen.
constexpr int kGuiMinWidth = 800;
constexpr int kGuiMinHeight = 600;
constexpr int kGuiMaxWidth = 1280;
constexpr int kGuiMaxHeight = 1024;
/// How often the window looks for a caught signal (ms).
constexpr int kGuiSignalPollMs = 100;
/// How often the --at schedule looks at the session clock (ms): a command is sent within about
/// this much of its time.
constexpr int kGuiSchedulePollMs = 20;
/// How often a --screenshot waits again for a --seek still on its way (ms).
constexpr int kGuiSeekPollMs = 50;

struct GuiArgs {
  std::string rig;
  std::string block{"n4-octa"};
  double rate_Hz{100.0};
  std::uint64_t seed{1};
  bool nominal{false};
  bool unit_spread{false};
  std::string cal;
  std::vector<double> table_tilt_deg;
  bool projector{false};
  bool offscreen{false};
  std::string screenshot;
  double after_s{3.0};
  double seconds{0.0};
  std::string lab, group, operator_name;
  std::vector<std::string> at;
  std::vector<int> size{kGuiWidth, kGuiHeight};
  std::string replay;
  double seek_s{0.0};
  bool play{false};
  double speed{1.0};
  CLI::Option* rig_opt{nullptr};
  CLI::Option* replay_opt{nullptr};
  CLI::Option* seek_opt{nullptr};
  CLI::Option* speed_opt{nullptr};
  CLI::Option* after_opt{nullptr};
  CLI::Option* seconds_opt{nullptr};
};

/// The bench, chosen as `redlab run` chooses it (bench_session_config, the same options).
rig::SessionConfig gui_session_config(const GuiArgs& a) {
  return bench_session_config({a.rig_opt->count() != 0, a.rig, a.block, a.rate_Hz, a.seed, a.unit_spread,
                               a.nominal, a.cal, a.table_tilt_deg});
}

/// The one sentence for a machine without a usable display.
std::string no_display_text() {
  const char* d = std::getenv("DISPLAY");
  const std::string which = d == nullptr || *d == '\0'
                                ? std::string("DISPLAY is not set")
                                : fmt::format("DISPLAY={} is not a local X display that accepts a connection with GLX", d);
  return which + ", so the window cannot open: give --offscreen to draw it on a private Xvfb (with --screenshot FILE), "
                 "or use `redlab run` for the terminal dashboard";
}

/// Grabs the whole window into `file` (PNG), through a temporary file in the same folder renamed
/// over it, so a reader never sees half a picture. Returns "" or what went wrong.
std::string save_screenshot(QWidget& window, const std::string& file) {
  const QImage img = window.grab().toImage();
  const std::filesystem::path target(file);
  const std::filesystem::path tmp =
      target.parent_path() / (target.filename().string() + ".tmp-" + std::to_string(::getpid()));
  if (!img.save(QString::fromStdString(tmp.string()), "PNG")) {
    std::error_code ec;
    std::filesystem::remove(tmp, ec);
    return fmt::format("cannot write the screenshot {}: check that its folder exists and can be written", file);
  }
  std::error_code ec;
  std::filesystem::rename(tmp, target, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    return fmt::format("cannot write the screenshot {}: {}", file, ec.message());
  }
  return {};
}

/// The --at entries as Session commands, sorted by time (as `redlab run --at` parses them).
std::vector<rig::ScheduledCommand> gui_schedule(const GuiArgs& a, int sensor_count) {
  std::vector<rig::ScheduledCommand> schedule;
  for (const std::string& entry : a.at) {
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

/// Plays a --at schedule into the window's Session (whichever it shows now: the live bench or the
/// replay, whose table refuses) and prints each command's outcome once it has one:
///   at 4.0 s: 'fault 3 bias-step 3' ok: sensor 3: bias step 3 m/s² on both axes
class GuiSchedule {
 public:
  explicit GuiSchedule(std::vector<rig::ScheduledCommand> schedule) : schedule_(std::move(schedule)) {}

  /// Sends what is due at the shown Session's clock and prints the outcomes that came.
  void step(gui::ReplayBench& bench) {
    const double t = bench.window().session().now_s();
    for (rig::ScheduledCommand& s : schedule_) {
      if (s.done || s.at_s > t) continue;
      s.done = true;
      const gui::SentCommand sent = bench.port().send(s.command.text);
      if (sent.id == 0) {
        print(s.at_s, s.command.text, "refused", sent.refusal);
      } else {
        pending_.push_back({s.at_s, sent.id, &bench.port()});
      }
    }
    std::erase_if(pending_, [&](const Pending& p) {
      if (p.port != &bench.port()) {
        return true;  // its Session was replaced (a replay's seek backward): no outcome will come
      }
      const std::optional<rig::CommandOutcome> o = p.port->outcome(p.id);
      if (!o || o->status == rig::CommandStatus::kPending) return false;
      print(p.at_s, o->command, rig::to_string(o->status), o->text);
      return true;
    });
  }

 private:
  struct Pending {
    double at_s;
    std::uint64_t id;
    gui::CommandPort* port;
  };
  static void print(double at_s, const std::string& command, const std::string& status, const std::string& text) {
    std::printf("at %.1f s: '%s' %s: %s\n", at_s, command.c_str(), status.c_str(), text.c_str());
    std::fflush(stdout);
  }

  std::vector<rig::ScheduledCommand> schedule_;
  std::vector<Pending> pending_;
};

/// Shows `bench`'s window and runs it until it is closed, --seconds, --screenshot or a signal.
void run_window(const GuiArgs& a, gui::ReplayBench& bench, GuiSchedule& schedule, ExitCode& code,
                std::string& failure) {
  gui::BenchWindow& window = bench.window();
  window.resize(a.size[0], a.size[1]);
  window.show();
  if (a.projector) window.set_projector(true);

  QTimer signal_poll;
  QObject::connect(&signal_poll, &QTimer::timeout, [&] {
    if (const int sig = SignalCatcher::caught(); sig != 0) {
      failure = fmt::format("stopped by signal {}", sig);
      code = kExitInterrupted;
      QApplication::quit();
    }
  });
  signal_poll.start(kGuiSignalPollMs);
  QTimer schedule_poll;
  QObject::connect(&schedule_poll, &QTimer::timeout, [&] { schedule.step(bench); });
  schedule_poll.start(kGuiSchedulePollMs);
  if (!a.screenshot.empty()) {
    // The picture once --after has passed and a --seek has arrived (a seek runs the replay to its
    // time as fast as the estimators go: its length depends on the machine).
    std::function<void()> shoot;
    shoot = [&] {
      if (bench.replay().seeking()) {
        QTimer::singleShot(kGuiSeekPollMs, &bench.window(), shoot);
        return;
      }
      bench.window().refresh();  // the newest snapshot in the picture
      bench.replay().refresh();  // and the replay's time label at it
      const std::string why = save_screenshot(bench.window(), a.screenshot);
      if (!why.empty()) {
        failure = why;
        code = kExitFailure;
      } else {
        std::printf("screenshot: %s\n", a.screenshot.c_str());
        std::fflush(stdout);
      }
      QApplication::quit();
    };
    QTimer::singleShot(static_cast<int>(std::lround(a.after_s * 1000.0)), &window, shoot);
  }
  if (a.seconds_opt->count() > 0) {
    QTimer::singleShot(static_cast<int>(std::lround(a.seconds * 1000.0)), &window, [] { QApplication::quit(); });
  }
  QApplication::exec();
  schedule.step(bench);  // the outcomes that came meanwhile
  bench.window().set_running(false);
}

ExitCode gui_replay(const GuiArgs& a);

ExitCode gui(const GuiArgs& a) {
  if (a.after_opt->count() > 0 && a.screenshot.empty()) {
    throw UsageError("--after says when to take the --screenshot; give --screenshot FILE");
  }
  if (!(a.after_s >= 0.0) || !std::isfinite(a.after_s)) {
    throw UsageError(fmt::format("--after {} must be a number of seconds, 0 or more", a.after_s));
  }
  if (a.seconds_opt->count() > 0 && !(a.seconds > 0.0 && std::isfinite(a.seconds))) {
    throw UsageError(fmt::format("--seconds {} must be a positive number of seconds", a.seconds));
  }
  if (a.size[0] < kGuiMinWidth || a.size[1] < kGuiMinHeight || a.size[0] > kGuiMaxWidth || a.size[1] > kGuiMaxHeight) {
    throw UsageError(fmt::format("--size {},{}: give WIDTH,HEIGHT in pixels, from {},{} to {},{} (the private Xvfb's "
                                 "screen)", a.size[0], a.size[1], kGuiMinWidth, kGuiMinHeight, kGuiMaxWidth,
                                 kGuiMaxHeight));
  }
  const bool replay = a.replay_opt->count() > 0;
  if (!replay && (a.seek_opt->count() > 0 || a.play || a.speed_opt->count() > 0)) {
    throw UsageError("--seek, --play and --speed act on a replay; give --replay FILE");
  }
  if (a.seek_opt->count() > 0 && !(a.seek_s >= 0.0 && std::isfinite(a.seek_s))) {
    throw UsageError(fmt::format("--seek {} must be a session time in seconds, 0 or more", a.seek_s));
  }
  if (a.speed_opt->count() > 0 && !(a.speed > 0.0 && std::isfinite(a.speed))) {
    throw UsageError(fmt::format("--speed {} must be a positive number (recorded seconds per second)", a.speed));
  }
  if (replay && !std::filesystem::exists(a.replay)) {
    throw UsageError(fmt::format("--replay {}: no such file; give a session file (redlab record, or the recording "
                                 "panel)", a.replay));
  }
  // The display first: nothing starts on a machine where the window cannot open.
  std::optional<gui::OffscreenDisplay> display;
  if (a.offscreen) {
    try {
      display.emplace(gui::OffscreenDisplay::Mode::kAlways);
    } catch (const gui::DisplayError& e) {
      throw CommandError(kExitFailure, e.what());
    }
  } else if (!gui::OffscreenDisplay::current_display_usable()) {
    throw UsageError(no_display_text());
  }
  if (replay) return gui_replay(a);  // on the display chosen here
  rig::SessionConfig config = gui_session_config(a);
  const bool simulated = a.rig_opt->count() == 0;
  GuiSchedule schedule(gui_schedule(a, config.pipeline.block.sensor_count()));

  SignalCatcher catcher;  // (not "signals": a Qt macro)
  gui_surface_format();
  int argc = 1;
  char name[] = "redlab";
  char* argv[] = {name, nullptr};
  QApplication app(argc, argv);

  rig::Session session(std::move(config));
  const rig::Transition started = session.start();
  if (session.sensors() == nullptr) throw LinkError(started.message);
  {
    rig::SessionSnapshot snap;
    session.snapshot(snap);
    for (const rig::ComponentView& c : snap.components) {
      if ((c.name == "simulated rig" || c.name == "sensor board") && c.state == rig::ComponentState::kError) {
        session.stop();
        throw LinkError(started.message);
      }
    }
  }
  // A table that did not come up is shown in the window's banner; the sensors stream.
  std::printf("source: %s\ncalibration: %s\n", session.config().source_text.c_str(),
              session.config().calibration_text.c_str());
  if (!started.ok()) std::printf("%s; the sensors stream, the table is retried every 2 s\n", started.message.c_str());
  std::fflush(stdout);

  ExitCode code = kExitOk;
  std::string failure;
  {
    gui::SessionCommandPort port(session);
    gui::BenchViewsOptions views;
    views.recording.lab = a.lab;
    views.recording.group = a.group;
    views.recording.operator_name = a.operator_name;
    if (simulated) {
      views.recording.seed = a.seed;
      views.recording.calibration_file = a.cal;
    } else {
      views.recording.rig_file = a.rig;
      views.recording.calibration_file = !a.cal.empty() ? a.cal : rig::load_rig_file(a.rig).calibration.string();
    }
    views.recording.command_line = "redlab gui";
    gui::ReplayBench bench(session, port, views);
    run_window(a, bench, schedule, code, failure);
  }
  session.stop();
  if (!failure.empty()) std::fprintf(stderr, "redlab gui: %s\n", failure.c_str());
  return code;
}

/// `redlab gui --replay FILE`: the window over the replay of FILE (no bench is started).
ExitCode gui_replay(const GuiArgs& a) {
  SignalCatcher catcher;  // (not "signals": a Qt macro)
  gui_surface_format();
  int argc = 1;
  char name[] = "redlab";
  char* argv[] = {name, nullptr};
  QApplication app(argc, argv);
  ExitCode code = kExitOk;
  std::string failure;
  {
    std::optional<gui::ReplayBench> bench;
    try {
      bench.emplace(QString::fromStdString(a.replay), gui::BenchViewsOptions{});
    } catch (const gui::ReplayOpenError& e) {
      throw UsageError(e.what());
    }
    gui::ReplayPanel& r = bench->replay();
    GuiSchedule schedule(gui_schedule(a, bench->window().session().block().sensor_count()));
    std::printf("source: %s\nreplay: %.2f s … %.2f s of session time\n",
                bench->window().session().config().source_text.c_str(), r.first_s(), r.last_s());
    std::fflush(stdout);
    if (a.speed_opt->count() > 0) (void)r.set_speed(a.speed);
    if (a.seek_opt->count() > 0) r.seek(a.seek_s);
    if (a.play) r.play();
    run_window(a, *bench, schedule, code, failure);
  }
  if (!failure.empty()) std::fprintf(stderr, "redlab gui: %s\n", failure.c_str());
  return code;
}

}  // namespace

// -- gui --
void add_gui_command(CLI::App& app) {
  auto args = std::make_shared<GuiArgs>();
  CLI::App* cmd = app.add_subcommand(
      "gui", "The bench's window: 3D view, live charts, panels, calibration; the simulated rig unless --rig "
             "(app/docs/gui.md)");
  args->rig_opt = cmd->add_option("--rig", args->rig, "rig file of a real bench (rig/docs/rig-file.md)");
  CLI::Option* block = cmd->add_option("--block", args->block, "simulated rig: block preset or file (default n4-octa)");
  CLI::Option* rate = cmd->add_option("--rate", args->rate_Hz, "simulated rig: sample sets per second, 10-2000 (default 100)");
  CLI::Option* seed = cmd->add_option("--seed", args->seed, "simulated rig: seed of its units and noise (default 1)");
  CLI::Option* spread = cmd->add_flag("--unit-spread", args->unit_spread,
                                      "simulated rig: units as manufactured, converted with the simulator's unit parameters");
  CLI::Option* nominal = cmd->add_flag("--nominal", args->nominal,
                                       "with --unit-spread: use the datasheet conversion instead of the unit parameters");
  nominal->needs(spread);
  cmd->add_option("--cal", args->cal,
                  "calibration file to convert with (rig/docs/calibration-file.md); with --rig it overrides the rig "
                  "file's calibration key");
  CLI::Option* tilt = cmd->add_option("--table-tilt", args->table_tilt_deg,
                                      "simulated rig: ROLL,PITCH, its table's offsets in ° (default 0,0)")
                          ->delimiter(',')
                          ->expected(2);
  cmd->add_option("--size", args->size, "WIDTH,HEIGHT: the window's size in pixels (default 1260,960; at most 1280,1024)")
      ->delimiter(',')
      ->expected(2);
  cmd->add_flag("--projector", args->projector, "start in projector mode: full screen, large fonts, thick lines (F11)");
  cmd->add_flag("--offscreen", args->offscreen, "draw on a private Xvfb instead of DISPLAY (for --screenshot)");
  cmd->add_option("--screenshot", args->screenshot, "grab the whole window into FILE (PNG) after --after seconds, then exit");
  args->after_opt = cmd->add_option("--after", args->after_s, "with --screenshot: seconds to run first (default 3)");
  args->seconds_opt = cmd->add_option("--seconds", args->seconds, "close the window after SECONDS");
  cmd->add_option("--at", args->at,
                  "\"T:COMMAND\": send COMMAND at T seconds of session time (repeatable; the commands of "
                  "`redlab run --at`, app/docs/run.md)");
  args->replay_opt = cmd->add_option("--replay", args->replay,
                                     "show a recorded session (a session file) instead of a bench, paused at its start");
  args->seek_opt = cmd->add_option("--seek", args->seek_s, "with --replay: stand at session time T (seconds), paused");
  cmd->add_flag("--play", args->play, "with --replay: play (from --seek, or from the start)");
  args->speed_opt = cmd->add_option("--speed", args->speed, "with --replay: recorded seconds per second (default 1)");
  cmd->add_option("--lab", args->lab, "the recording panel's lab, at first");
  cmd->add_option("--group", args->group, "the recording panel's group, at first");
  cmd->add_option("--operator", args->operator_name, "the recording panel's operator, at first");
  args->rig_opt->excludes(block)->excludes(rate)->excludes(seed)->excludes(spread)->excludes(nominal)->excludes(tilt);
  args->replay_opt->excludes(args->rig_opt)->excludes(block)->excludes(rate)->excludes(seed)->excludes(spread)
      ->excludes(nominal)->excludes(tilt);
  cmd->footer("Keys: F11 projector mode, Esc emergency stop, Ctrl+R reset the 3D view. Page: app/docs/gui.md");
  cmd->callback([args] { run_subcommand("gui", [&] { return gui(*args); }); });
}

}  // namespace redlab::app
