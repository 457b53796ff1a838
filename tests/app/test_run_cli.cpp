// `redlab run` as a user runs it: headless with the simulated rig as its child process (a real
// pty for the board, real Modbus TCP on loopback for the table), the dashboard inside a pty of
// the test's own (openpty + fork/exec), driven by keys and stopped with Ctrl-C, and the dashboard
// inside tmux, whose screen (capture-pane) shows what a user's terminal of that size shows.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <sys/ioctl.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <functional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

#include "tmux_screen.hpp"

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

/// A `redlab` process with its stdout and stderr on pipes (or a pty), read without blocking.
class Process {
 public:
  /// `pty_slave` ≥ 0: stdin/stdout/stderr are that pty slave, which becomes the controlling terminal.
  Process(const std::vector<std::string>& args, int pty_slave = -1) {
    int out_pipe[2] = {-1, -1};
    int err_pipe[2] = {-1, -1};
    if (pty_slave < 0) {
      EXPECT_EQ(pipe2(out_pipe, O_CLOEXEC), 0);
      EXPECT_EQ(pipe2(err_pipe, O_CLOEXEC), 0);
    }
    std::vector<std::string> argv_text = {REDLAB_BINARY};
    argv_text.insert(argv_text.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : argv_text) {
      argv.push_back(a.data());
    }
    argv.push_back(nullptr);
    pid_ = fork();
    if (pid_ == 0) {
      if (pty_slave >= 0) {
        setsid();
        ioctl(pty_slave, TIOCSCTTY, 0);
        dup2(pty_slave, 0);
        dup2(pty_slave, 1);
        dup2(pty_slave, 2);
      } else {
        const int devnull = open("/dev/null", O_RDONLY);
        dup2(devnull, 0);
        dup2(out_pipe[1], 1);
        dup2(err_pipe[1], 2);
      }
      execv(argv[0], argv.data());
      _exit(127);
    }
    pidfd_ = static_cast<int>(syscall(SYS_pidfd_open, pid_, 0));
    if (pty_slave < 0) {
      close(out_pipe[1]);
      close(err_pipe[1]);
      out_fd_ = out_pipe[0];
      err_fd_ = err_pipe[0];
      fcntl(out_fd_, F_SETFL, O_NONBLOCK);
      fcntl(err_fd_, F_SETFL, O_NONBLOCK);
    }
  }
  ~Process() {
    if (!reaped_ && pid_ > 0) {
      kill(pid_, SIGKILL);
      int status = 0;
      waitpid(pid_, &status, 0);
    }
    for (int fd : {out_fd_, err_fd_, pidfd_}) {
      if (fd >= 0) {
        close(fd);
      }
    }
  }
  /// Reads what is available from fd into `text`.
  static void drain(int fd, std::string& text) {
    char buf[4096];
    for (;;) {
      const ssize_t n = read(fd, buf, sizeof buf);
      if (n <= 0) {
        return;
      }
      text.append(buf, static_cast<std::size_t>(n));
    }
  }
  void drain() {
    if (out_fd_ >= 0) {
      drain(out_fd_, out);
    }
    if (err_fd_ >= 0) {
      drain(err_fd_, err);
    }
  }
  /// Waits (draining `extra_fd` into `extra` too) until `pred()` holds or `timeout` passes.
  template <typename Pred>
  bool wait_for(Pred pred, std::chrono::milliseconds timeout, int extra_fd = -1, std::string* extra = nullptr) {
    const auto deadline = Clock::now() + timeout;
    for (;;) {
      drain();
      if (extra_fd >= 0) {
        drain(extra_fd, *extra);
      }
      if (pred()) {
        return true;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
      if (left <= 0) {
        return false;
      }
      pollfd fds[4] = {{out_fd_, POLLIN, 0}, {err_fd_, POLLIN, 0}, {extra_fd, POLLIN, 0}, {pidfd_, POLLIN, 0}};
      poll(fds, 4, static_cast<int>(std::min<long long>(left, 200)));
    }
  }
  /// Waits for the exit; returns false on timeout. Keeps draining the outputs.
  bool wait_exit(std::chrono::milliseconds timeout, int extra_fd = -1, std::string* extra = nullptr) {
    return wait_for(
        [this] {
          if (!reaped_) {
            int status = 0;
            if (waitpid(pid_, &status, WNOHANG) == pid_) {
              reaped_ = true;
              status_ = status;
            }
          }
          return reaped_;
        },
        timeout, extra_fd, extra);
  }
  int exit_code() const { return WIFEXITED(status_) ? WEXITSTATUS(status_) : 128 + WTERMSIG(status_); }
  pid_t pid() const { return pid_; }

  std::string out;
  std::string err;

 private:
  pid_t pid_{-1};
  int pidfd_{-1};
  int out_fd_{-1};
  int err_fd_{-1};
  bool reaped_{false};
  int status_{0};
};

bool process_gone(pid_t pid) { return kill(pid, 0) != 0 && errno == ESRCH; }

/// The pid of the simulated rig, as `redlab run` names it ("simulated rig (pid N, ...").
pid_t sim_pid_in(const std::string& text) {
  std::smatch m;
  static const std::regex re(R"(simulated rig \(pid (\d+))");
  return std::regex_search(text, m, re) ? static_cast<pid_t>(std::stol(m[1])) : -1;
}

/// "estimator NAME rms R m/s²  max M m/s²  since last isolation S m/s² (n N)": S and N.
bool since_isolation(const std::string& out, const std::string& name, double& rms, long& n) {
  std::smatch m;
  const std::regex re("estimator " + name + R"( +rms [0-9.]+ m/s²  max [0-9.]+ m/s²  since last isolation ([0-9.]+) m/s² \(n (\d+)\))");
  if (!std::regex_search(out, m, re)) {
    return false;
  }
  rms = std::stod(m[1]);
  n = std::stol(m[2]);
  return true;
}

/// The counter NAME of the summary's "link: frames F  …  gaps G (missed M)  …" line; -1 if absent.
long long run_link_counter(const std::string& out, const std::string& name) {
  std::smatch line;
  if (!std::regex_search(out, line, std::regex(R"((^|\n)link: ([^\n]*))"))) {
    return -1;
  }
  const std::string fields = "  " + line[2].str();
  std::smatch m;
  if (!std::regex_search(fields, m, std::regex("(  | \\()" + name + " (\\d+)"))) {
    return -1;
  }
  return std::stoll(m[2]);
}

/// The summary's "lost samples: L"; -1 if absent.
long long run_lost_samples(const std::string& out) {
  std::smatch m;
  return std::regex_search(out, m, std::regex(R"((^|\n)lost samples: (\d+)\n)")) ? std::stoll(m[2]) : -1;
}

/// What a run promises on a loaded machine as well: it may lose sample sets, never uncounted.
/// Every set the board numbered while the run listened (the frames decoded, the sequence numbers
/// their gaps skipped, the CAN sets that lost a frame) went through the estimators or is in
/// "lost samples" (LinkStats::sets_lost: missed + incomplete + ring overflows + rejected +
/// discarded; the summary is taken after the pipeline drained its ring). And exit 1 is exactly
/// "samples were lost" when no command failed (app/docs/run.md, "Exit status"). Returns the loss.
long long expect_every_set_processed_or_lost(const std::string& out, int exit_code) {
  const long long frames = run_link_counter(out, "frames");
  const long long missed = run_link_counter(out, "missed");
  const long long incomplete = run_link_counter(out, "incomplete");
  const long long processed = run_link_counter(out, "processed");
  const long long lost = run_lost_samples(out);
  EXPECT_GE(frames, 0) << out;
  EXPECT_GE(missed, 0) << out;
  EXPECT_GE(incomplete, 0) << out;
  EXPECT_GT(processed, 0) << out;
  EXPECT_GE(lost, 0) << out;
  EXPECT_EQ(run_link_counter(out, "restarts"), 0) << out;  // one board run: numbers only go up
  EXPECT_EQ(processed + lost, frames + missed + incomplete) << out;
  EXPECT_EQ(exit_code, lost > 0 ? 1 : 0) << out;
  return lost;
}

/// True once `out` holds a headless status line ("t = T s  sets N  lost …") with N > 0: the run
/// streams. T is whenever the run's loop got round to it after each second: 1.0 unloaded, 1.1 or
/// later on a loaded machine, so waiting for the text "t =  1.0 s" could wait for ever.
bool run_is_streaming(const std::string& out) {
  static const std::regex re(R"((^|\n)t = +[0-9]+\.[0-9] s  sets [1-9])");
  return std::regex_search(out, re);
}

TEST(RunCli, HeadlessBiasStepOnSensorTwoIsIsolatedAndEveryLostSetIsCounted) {
  Process p({"run", "--no-dashboard", "--duration", "4", "--at", "1.5:fault 2 bias-step 2.0"});
  // 4 s of run plus start-up (the child binds, the bank trains its net): 60 s is a hang.
  ASSERT_TRUE(p.wait_exit(60s)) << p.out << p.err;
  // Unloaded nothing is lost (exit 0); a loaded machine may lose sets, which must be counted
  // (and then make the exit 1): the isolation below is the claim, zero loss is not.
  const long long lost = expect_every_set_processed_or_lost(p.out, p.exit_code());
  EXPECT_NE(p.out.find("isolated: S2\n"), std::string::npos) << p.out;
  // The isolation comes after the injection, and promptly after the fault took effect. When the
  // command reaches the child depends on the scheduler, so "promptly" is measured from the log
  // line of the rig's reply (sent once the fault is applied, so after its effect began): the
  // isolation is 2 samples (20 ms) after the effect, plus however far the reader lags behind the
  // board (milliseconds; a few hundred on a loaded machine). 1 s covers that, and is still far
  // below the end of the run.
  std::smatch reply;
  ASSERT_TRUE(std::regex_search(p.out, reply, std::regex(R"((^|\n)t = ([0-9.]+) s: fault 2 bias-step 2.0 \(simulated rig\): ok)")))
      << p.out;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(p.out, m, std::regex(R"(fdi event: t = ([0-9.]+) s isolated S2)"))) << p.out;
  const double t_isolated = std::stod(m[1]);
  EXPECT_GE(t_isolated, 1.5);
  EXPECT_LT(t_isolated, std::stod(reply[2]) + 1.0) << p.out;
  std::smatch summary;
  ASSERT_TRUE(std::regex_search(p.out, summary, std::regex(R"((^|\n)summary: ([0-9.]+) s, )"))) << p.out;
  // Sets due from the isolation to the end at 100 Hz (unloaded: 1.53 s to 4.0 s, 247 due,
  // n = 245). The error figures count only sets with the table's truth at rest; a loaded machine
  // leaves more sets without it (a late table status), and those are no error sample either.
  const double due_after = 100.0 * (std::stod(summary[2]) - t_isolated);
  std::smatch truth;
  ASSERT_TRUE(std::regex_search(p.out, truth, std::regex(R"(errors against the table's truth, over (\d+) samples with the table at rest)")))
      << p.out;
  const long long at_rest = std::stoll(truth[1]);
  const long long processed = run_link_counter(p.out, "processed");
  const long long without_truth = processed - at_rest;
  ASSERT_GE(without_truth, 0) << p.out;
  // Sets processed before the fault existed: the last status line printed before the rig's
  // reply came (the reply follows the command, which follows the status line's count).
  long long before_fault = -1;
  {
    const std::string head = p.out.substr(0, static_cast<std::size_t>(reply.position(0)));
    static const std::regex status_line(R"((^|\n)t = +[0-9]+\.[0-9] s  sets (\d+))");
    for (auto it = std::sregex_iterator(head.begin(), head.end(), status_line); it != std::sregex_iterator(); ++it) {
      before_fault = std::stoll((*it)[2]);
    }
  }
  ASSERT_GE(before_fault, 0) << "no status line before the fault\n" << p.out;
  // After the exclusion, the estimators that use every working channel are back to noise
  // level. The channel noise is σ = 0.0096 m/s² rms (ADXL-203: 110 µg/√Hz through its 50 Hz
  // filter). The half-octahedron is isotropic, NᵀN = (8/3)·I; without one dual sensor (two
  // orthogonal axes) NᵀN has eigenvalues 5/3, 5/3, 8/3, so the least-squares error is
  // √trace((NᵀN)⁻¹)·σ = √1.575·σ = 0.012 m/s² rms (ML and Bayes are the same to within their
  // prior). The bound 0.05 m/s² is four times that, yet twenty times below the 1.06 m/s² that
  // least squares keeps with the faulty sensor still in (2.0 m/s² on two orthogonal channels,
  // each weighted 3/8 by the pseudo-inverse: 0.375 · 2.0 · √2).
  for (const char* name : {"least-squares", "max-likelihood", "bayesian"}) {
    double rms = 0.0;
    long n = 0;
    ASSERT_TRUE(since_isolation(p.out, name, rms, n)) << name << "\n" << p.out;
    EXPECT_LT(rms, 0.05) << name;
    // n counts the sets processed after the isolation, and none before it: every set due in
    // that time is in n, lost (each in `lost`), processed without the truth at rest (at most
    // `without_truth`, which includes the start-up's), or still unread when the run stopped
    // (what the reader lagged behind at the end: 20 sets = 200 ms is generous). The isolation's
    // time is when its set was read, so a reader lagging behind makes `due_after` smaller, never
    // larger. And n holds none of the sets processed before the fault.
    EXPECT_GE(static_cast<double>(n + lost + without_truth), due_after - 20.0) << name << "\n" << p.out;
    EXPECT_LE(n, processed - before_fault) << name << "\n" << p.out;
    EXPECT_LE(n, at_rest) << name;
    // Enough samples for the rms bound to mean something: 20 give the rms a relative standard
    // error of 1/√(2·20) = 16 %, so 0.05 m/s² is some 20 SE above 0.012 and the faulty 1.06 far
    // beyond. Unloaded n is about 245; a stall of two seconds would still leave this many.
    EXPECT_GE(n, 20) << name << "\n" << p.out;
  }
  EXPECT_TRUE(p.err.find("redlab run:") == std::string::npos) << p.err;
  // The summary's header names the software and the simulated rig's seed (default 1).
  EXPECT_TRUE(std::regex_search(p.out, std::regex(R"((^|\n)version: redlab [0-9][^ ,\n]*, seed 1\nsummary: )")))
      << p.out;
}

/// A "board" on a pty pair that the test holds: `redlab run --rig` opens the slave as the board's
/// serial port, and the test writes on the master what the board sends (or nothing).
class PtyBoard {
 public:
  PtyBoard() {
    EXPECT_EQ(openpty(&master_, &slave_, nullptr, nullptr, nullptr), 0);
    termios t{};
    tcgetattr(slave_, &t);
    cfmakeraw(&t);  // no echo back to the master before redlab sets the port up itself
    tcsetattr(slave_, TCSANOW, &t);
    fcntl(master_, F_SETFL, O_NONBLOCK);
    path_ = ttyname(slave_);
  }
  ~PtyBoard() {
    stop_writing();
    close(master_);
    close(slave_);
  }
  PtyBoard(const PtyBoard&) = delete;
  PtyBoard& operator=(const PtyBoard&) = delete;
  const std::string& path() const { return path_; }
  /// Sends `bytes` every 20 ms until stop_writing(): a board that streams something.
  void keep_writing(std::string bytes) {
    writer_ = std::thread([this, b = std::move(bytes)] {
      while (!stop_) {
        (void)!write(master_, b.data(), b.size());  // a full buffer (EAGAIN) is dropped, as on a wire
        std::this_thread::sleep_for(20ms);
      }
    });
  }
  void stop_writing() {
    stop_ = true;
    if (writer_.joinable()) writer_.join();
  }

 private:
  int master_{-1};
  int slave_{-1};
  std::string path_;
  std::atomic<bool> stop_{false};
  std::thread writer_;
};

/// A rig file with the board on `device` and the table on loopback port 1, where nothing listens
/// (the table is retried by itself and plays no part here).
std::string write_board_rig(const std::string& name, const std::string& device) {
  const std::string path = testing::TempDir() + name + "_" + std::to_string(getpid()) + ".toml";
  std::ofstream(path) << "name = \"" << name << "\"\nblock = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\n"
                      << "device = \"" << device << "\"\nmodel = \"adxl203\"\nrate_hz = 100\n"
                      << "[table]\nmodbus = \"tcp\"\nhost = \"127.0.0.1\"\nport = 1\n";
  return path;
}

TEST(RunCli, ABoardThatSendsNoValidSampleSetEndsTheRunWithExitThreeSayingWhatToCheck) {
  // Two boards at once: one sends nothing (the run has --duration 2), the other sends bytes
  // that are no frame (COBS runs too short for a header) and the run has no --duration: it ends
  // by itself, 5 s after the link came up.
  PtyBoard silent;
  PtyBoard noisy;
  const std::string silent_rig = write_board_rig("silent-board", silent.path());
  const std::string noisy_rig = write_board_rig("noisy-board", noisy.path());
  noisy.keep_writing(std::string("\x01\x02\x03\x00\x02\x07\x00", 7));
  Process quiet({"run", "--rig", silent_rig, "--no-dashboard", "--duration", "2"});
  Process garbled({"run", "--rig", noisy_rig, "--no-dashboard"});
  ASSERT_TRUE(quiet.wait_exit(30s)) << quiet.out << quiet.err;
  ASSERT_TRUE(garbled.wait_exit(30s)) << "still running without a sample set:\n" << garbled.out << garbled.err;
  noisy.stop_writing();

  EXPECT_EQ(quiet.exit_code(), 3) << quiet.out << quiet.err;
  // --duration 2 ends the loop at the first look at or after 2 s (they are at most 100 ms apart,
  // later on a loaded machine): only the seconds are pinned.
  EXPECT_TRUE(std::regex_search(quiet.err, std::regex("redlab run: no sample sets received from " + silent.path() +
                                                      R"( in 2\.\d s: not a byte arrived\. Check that the board )"
                                                      R"(is powered and streaming, its cable, and that )"
                                                      "sensor_board.device in " + silent_rig + " names its port")))
      << quiet.err;
  // No figures over no sample: they would read as a perfect run (rms 0, a threshold at d = 0).
  EXPECT_TRUE(std::regex_search(
      quiet.out, std::regex(R"(version: redlab [^ ,]+, no seed \(a real rig\)\nsummary: 2\.\d s, 0 sample sets )")))
      << quiet.out;
  EXPECT_NE(quiet.out.find("no sample set was processed: no estimates, errors, parity or fdi figures\n"),
            std::string::npos)
      << quiet.out;
  EXPECT_EQ(quiet.out.find("estimator least-squares"), std::string::npos) << quiet.out;

  EXPECT_EQ(garbled.exit_code(), 3) << garbled.out << garbled.err;
  // The first-set timeout is 5 s; the main loop looks at least every 100 ms, and a loaded machine
  // may see it later still, so only the second's digit is pinned.
  std::smatch m;
  EXPECT_TRUE(std::regex_search(
      garbled.err, m,
      std::regex("redlab run: no sample sets received from " + noisy.path() +
                 R"( in [5-9]\.\d s: (\d+) bytes arrived, but no valid frame \(crc errors \d+, malformed (\d+), )"
                 R"(oversize \d+\)\. Check that the board sends at sensor_board\.baud = 115200 bit/s)")))
      << garbled.err;
  if (m.size() == 3) {
    EXPECT_GT(std::stol(m[1]), 0);
    EXPECT_GT(std::stol(m[2]), 0) << "the runs of junk are malformed frames";
  }
  std::remove(silent_rig.c_str());
  std::remove(noisy_rig.c_str());
}

// At 2 kHz the ADXL-203's 50 Hz filter correlates successive samples' noise (ρ = 0.85), which
// without the detector's correction raised CUSUM alarms several times a second and isolated a
// healthy sensor within 20 ms. With it, no healthy sensor is isolated in 3 s (6000 samples), and
// a 10σ bias step (0.1 m/s²) is still isolated, on the right sensor.
TEST(RunCli, AtTwoKilohertzNoHealthySensorIsIsolatedAndASmallBiasStillIs) {
  // 2 kHz is where a loaded machine loses sets (the reader falls behind); that is counted and
  // makes the exit 1, and it is not what this test is about: the isolations are.
  Process quiet({"run", "--no-dashboard", "--duration", "3", "--rate", "2000"});
  ASSERT_TRUE(quiet.wait_exit(60s)) << quiet.out << quiet.err;
  expect_every_set_processed_or_lost(quiet.out, quiet.exit_code());
  EXPECT_NE(quiet.out.find("isolated: none\n"), std::string::npos) << quiet.out;

  Process faulty({"run", "--no-dashboard", "--duration", "3", "--rate", "2000", "--at", "1.5:fault 3 bias-step 0.1"});
  ASSERT_TRUE(faulty.wait_exit(60s)) << faulty.out << faulty.err;
  expect_every_set_processed_or_lost(faulty.out, faulty.exit_code());
  EXPECT_NE(faulty.out.find("fault 3 bias-step 0.1 (simulated rig): ok"), std::string::npos) << faulty.out;
  EXPECT_NE(faulty.out.find("isolated: S3\n"), std::string::npos) << faulty.out;
}

TEST(RunCli, HeadlessStopsTheChildOnSigtermAndExitsInterrupted) {
  Process p({"run", "--no-dashboard"});
  // Wait until it streams (start-up takes seconds under load; 60 s is a hang).
  ASSERT_TRUE(p.wait_for([&] { return run_is_streaming(p.out); }, 60s)) << p.out << p.err;
  const pid_t sim = sim_pid_in(p.out);
  ASSERT_GT(sim, 0) << p.out;
  kill(p.pid(), SIGTERM);
  ASSERT_TRUE(p.wait_exit(15s));
  EXPECT_EQ(p.exit_code(), 130);
  EXPECT_TRUE(process_gone(sim)) << "the simulated rig (pid " << sim << ") is still there";
  EXPECT_NE(p.out.find("lost samples:"), std::string::npos);  // the summary is still printed
}

TEST(RunCli, ChildThatDiesIsReportedAndTheRunExitsThree) {
  Process p({"run", "--no-dashboard", "--duration", "60"});
  ASSERT_TRUE(p.wait_for([&] { return run_is_streaming(p.out); }, 60s)) << p.out << p.err;
  const pid_t sim = sim_pid_in(p.out);
  ASSERT_GT(sim, 0);
  kill(sim, SIGKILL);
  ASSERT_TRUE(p.wait_exit(15s));
  EXPECT_EQ(p.exit_code(), 3);
  EXPECT_NE(p.err.find("the simulated rig (pid " + std::to_string(sim) + ") was killed by signal 9"), std::string::npos)
      << p.err;
}

TEST(RunCli, CommandTheSimulatedRigRefusesMakesTheRunExitOne) {
  // A negative noise factor passes run's syntax check (it is a number) but the rig refuses it.
  Process p({"run", "--no-dashboard", "--duration", "2", "--at", "0.5:fault 1 noise -1"});
  ASSERT_TRUE(p.wait_exit(60s)) << p.out << p.err;
  EXPECT_EQ(p.exit_code(), 1) << p.out << p.err;
  EXPECT_NE(p.out.find("fault 1 noise -1 (simulated rig): error: "), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("commands: 1 sent, 1 failed"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("lost samples: 0\n"), std::string::npos) << p.out;
}

TEST(RunCli, BadArgumentsAreUsageErrorsNamingTheEntry) {
  {
    Process p({"run", "--no-dashboard", "--duration", "1", "--at", "1:fault 9 stuck"});
    ASSERT_TRUE(p.wait_exit(30s));
    EXPECT_EQ(p.exit_code(), 2);
    EXPECT_NE(p.err.find("--at '1:fault 9 stuck': 'fault 9 stuck': sensor '9' is not a sensor of this block; give 1 … 4"),
              std::string::npos)
        << p.err;
  }
  {
    Process p({"run", "--no-dashboard", "--duration", "1", "--at", "soon:home"});
    ASSERT_TRUE(p.wait_exit(30s));
    EXPECT_EQ(p.exit_code(), 2);
    EXPECT_NE(p.err.find("time 'soon' is not a number of seconds"), std::string::npos) << p.err;
  }
  {
    Process p({"run", "--no-dashboard", "--duration", "1", "--at", "1:fault 1 wobble"});
    ASSERT_TRUE(p.wait_exit(30s));
    EXPECT_EQ(p.exit_code(), 2);
    EXPECT_NE(p.err.find("unknown fault kind 'wobble'"), std::string::npos) << p.err;
  }
  {
    Process p({"run", "--rig", "/nonexistent/rig.toml", "--no-dashboard"});
    ASSERT_TRUE(p.wait_exit(30s));
    EXPECT_EQ(p.exit_code(), 2);
    EXPECT_NE(p.err.find("/nonexistent/rig.toml: cannot open the rig file"), std::string::npos) << p.err;
  }
  {
    // The dashboard needs a terminal; stdin here is /dev/null.
    Process p({"run", "--duration", "1"});
    ASSERT_TRUE(p.wait_exit(30s));
    EXPECT_EQ(p.exit_code(), 2);
    EXPECT_NE(p.err.find("use --no-dashboard"), std::string::npos) << p.err;
  }
}

TEST(RunCli, HelpListsTheFaultKindsTheParserTakesAndEveryDashboardKey) {
  Process help({"run", "--help"});
  ASSERT_TRUE(help.wait_exit(30s));
  EXPECT_EQ(help.exit_code(), 0) << help.err;
  // The kinds as the parser lists them when it refuses one.
  Process refused({"run", "--no-dashboard", "--duration", "1", "--at", "1:fault 1 wobble"});
  ASSERT_TRUE(refused.wait_exit(30s));
  std::smatch m;
  ASSERT_TRUE(std::regex_search(refused.err, m, std::regex(R"(unknown fault kind 'wobble'; use one of ([^\n]+))")))
      << refused.err;
  EXPECT_NE(help.out.find("Fault kinds, for --at \"T:fault SENSOR KIND [VALUE]\" (the simulated rig; with --rig FILE, "
                          "software faults on the board's readings):\n  " +
                          m[1].str() + "\n"),
            std::string::npos)
      << help.out;
  // Every key of run.md's table, with what it does.
  for (const char* key : {"  ←     roll", "  →     roll", "  ↑     pitch", "  ↓     pitch", "  h     home",
                          "  s     stop", "  e     latch the table's emergency stop", "  r     reset",
                          "  1-9   select a sensor", "  f     clear the selected sensor, then inject",
                          "  c     clear the selected sensor's faults, simulated or software", "  a     re-admit the selected sensor",
                          "  A     re-admit every excluded sensor", "  p     show or hide the readings panel",
                          "  n     with --record: type a note", "  q     quit"}) {
    EXPECT_NE(help.out.find(std::string("\n") + key), std::string::npos) << "no '" << key << "' in:\n" << help.out;
  }
  // What `f` cycles through, in its order (run.md).
  EXPECT_NE(help.out.find("(bias-step 1.0, bias-ramp 0.5, stuck, dead-zero, dead-rail, noise 20, scale 1.2, "
                          "dropout 0.05)"),
            std::string::npos)
      << help.out;
  EXPECT_NE(help.out.find("Dashboard keys (a table step is 5°):"), std::string::npos) << help.out;
}

TEST(RunCli, RigFileRunsAgainstASeparatelyStartedSimAndExecutesTableCommands) {
  // `redlab sim` stands in for a real bench: a pty behind a stable link, Modbus TCP on a free port.
  const std::string dir = testing::TempDir();
  const std::string link = dir + "run_cli_board_" + std::to_string(getpid());
  Process sim({"sim", "--modbus-port", "0", "--rate", "100", "--link", link});
  std::smatch m;
  ASSERT_TRUE(sim.wait_for([&] { return sim.out.find("ready\n") != std::string::npos; }, 30s)) << sim.out << sim.err;
  ASSERT_TRUE(std::regex_search(sim.out, m, std::regex(R"(modbus-tcp: 127\.0\.0\.1:(\d+))"))) << sim.out;
  const std::string rig_path = dir + "run_cli_rig_" + std::to_string(getpid()) + ".toml";
  {
    std::FILE* f = std::fopen(rig_path.c_str(), "w");
    ASSERT_NE(f, nullptr);
    std::fprintf(f,
                 "name = \"cli-bench\"\nblock = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\ndevice = \"%s\"\n"
                 "model = \"adxl203\"\n[table]\nmodbus = \"tcp\"\nhost = \"127.0.0.1\"\nport = %s\n"
                 "[table.limits]\nroll_deg = [-30, 30]\npitch_deg = [-30, 30]\nmax_speed_deg_s = 20\n",
                 link.c_str(), m[1].str().c_str());
    std::fclose(f);
  }
  Process p({"run", "--rig", rig_path, "--no-dashboard", "--duration", "3", "--at", "0.1:home", "--at",
             "1.5:move 5 0 20", "--at", "1.6:move 40 0"});
  ASSERT_TRUE(p.wait_exit(60s)) << p.out << p.err;
  // The 40° move is outside the rig's ±30° roll: refused before sending, so one command failed.
  EXPECT_EQ(p.exit_code(), 1) << p.out << p.err;
  EXPECT_NE(p.out.find("source: rig cli-bench"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("calibration: nominal conversion"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("home: homing (table)"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("move 5 0 20: moving to roll 5.000° pitch 0.000° (table)"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("move 40 0: roll 40° is outside the limits of rig 'cli-bench'"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("commands: 3 sent, 1 failed"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("lost samples: 0\n"), std::string::npos) << p.out;
  std::remove(rig_path.c_str());
  kill(sim.pid(), SIGTERM);
  EXPECT_TRUE(sim.wait_exit(15s));
}

// With --rig FILE the fault commands act on the board's readings in software (the board here is a
// separately started `redlab sim`, which is never told of the fault): a sensor stuck at 2 s holds
// its reading while the table rolls 10° at 2.5 s, 1.7 m/s² away from the truth on a 45° axis of
// the half-octahedron, and the detector isolates it; the run's log marks the fault as software.
TEST(RunCli, RigFileRunTakesFaultsAsSoftwareFaultsOnTheBoardsReadingsAndIsolatesTheSensor) {
  const std::string dir = testing::TempDir();
  const std::string link = dir + "run_cli_soft_board_" + std::to_string(getpid());
  Process sim({"sim", "--modbus-port", "0", "--rate", "100", "--link", link});
  std::smatch m;
  ASSERT_TRUE(sim.wait_for([&] { return sim.out.find("ready\n") != std::string::npos; }, 30s)) << sim.out << sim.err;
  ASSERT_TRUE(std::regex_search(sim.out, m, std::regex(R"(modbus-tcp: 127\.0\.0\.1:(\d+))"))) << sim.out;
  const std::string rig_path = dir + "run_cli_soft_rig_" + std::to_string(getpid()) + ".toml";
  std::ofstream(rig_path) << "name = \"soft-bench\"\nblock = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\n"
                          << "device = \"" << link << "\"\nmodel = \"adxl203\"\nrate_hz = 100\n"
                          << "[table]\nmodbus = \"tcp\"\nhost = \"127.0.0.1\"\nport = " << m[1].str() << "\n";
  Process p({"run", "--rig", rig_path, "--no-dashboard", "--duration", "5", "--at", "0.1:home", "--at",
             "2:fault 3 stuck", "--at", "2.5:move 10 0 20"});
  ASSERT_TRUE(p.wait_exit(60s)) << p.out << p.err;
  EXPECT_EQ(p.exit_code(), 0) << p.out << p.err;
  EXPECT_TRUE(std::regex_search(p.out, std::regex(R"(t = 2\.\d\d s: fault 3 stuck: software fault on the board's )"
                                                  R"(readings: S3 stuck, from the next sample set \(ok\))")))
      << p.out;
  EXPECT_NE(p.out.find("isolated: S3\n"), std::string::npos) << p.out;
  EXPECT_NE(p.out.find("source: rig soft-bench"), std::string::npos) << p.out;
  // The simulator was not asked: it reports no fault of its own.
  EXPECT_EQ(sim.out.find("fault 3"), std::string::npos) << sim.out;
  std::remove(rig_path.c_str());
  kill(sim.pid(), SIGTERM);
  EXPECT_TRUE(sim.wait_exit(15s));
}

bool same_attributes(const termios& a, const termios& b) {
  return a.c_iflag == b.c_iflag && a.c_oflag == b.c_oflag && a.c_cflag == b.c_cflag && a.c_lflag == b.c_lflag &&
         std::memcmp(a.c_cc, b.c_cc, sizeof a.c_cc) == 0;
}

/// A pty whose slave is the dashboard's terminal.
struct Pty {
  Pty() {
    winsize ws{};
    ws.ws_col = 132;
    ws.ws_row = 50;
    ok = openpty(&master, &slave, nullptr, nullptr, &ws) == 0;
    if (ok) {
      fcntl(master, F_SETFL, O_NONBLOCK);
    }
  }
  ~Pty() {
    close(master);
    close(slave);
  }
  int master{-1};
  int slave{-1};
  bool ok{false};
};

TEST(RunCli, DashboardKeysMoveTheTableAndInjectAFault) {
  Pty pty;
  ASSERT_TRUE(pty.ok);
  std::string screen;
  Process p({"run"}, pty.slave);
  ASSERT_TRUE(p.wait_for([&] { return screen.find("least-squares") != std::string::npos &&
                                      screen.find("in-position") != std::string::npos; },
                         60s, pty.master, &screen))
      << screen;
  ASSERT_EQ(write(pty.master, "\x1b[C", 3), 3);  // → : roll +5°
  EXPECT_TRUE(p.wait_for([&] { return screen.find("key →: moving to roll 5.000° pitch 0.000°") != std::string::npos; },
                         20s, pty.master, &screen))
      << screen;
  ASSERT_EQ(write(pty.master, "3f", 2), 2);  // sensor 3, inject the first fault of the cycle
  EXPECT_TRUE(p.wait_for([&] { return screen.find("fault 3 bias-step 1.0 (simulated rig): ok") != std::string::npos; },
                         20s, pty.master, &screen))
      << screen;
  ASSERT_EQ(write(pty.master, "q", 1), 1);
  ASSERT_TRUE(p.wait_exit(15s, pty.master, &screen));
  EXPECT_EQ(p.exit_code(), 0) << screen;
}

TEST(RunCli, CtrlCInTheDashboardRestoresTheTerminalAndStopsTheChild) {
  Pty pty;
  ASSERT_TRUE(pty.ok);
  termios before{};
  ASSERT_EQ(tcgetattr(pty.master, &before), 0);
  std::string screen;
  Process p({"run"}, pty.slave);
  // Wait for a full frame with estimates: the terminal is in raw mode by then.
  ASSERT_TRUE(p.wait_for([&] { return screen.find("least-squares") != std::string::npos &&
                                      sim_pid_in(screen) > 0; },
                         60s, pty.master, &screen))
      << screen;
  termios during{};
  ASSERT_EQ(tcgetattr(pty.master, &during), 0);
  EXPECT_FALSE(same_attributes(before, during));  // the dashboard did change the terminal
  EXPECT_EQ(during.c_lflag & ECHO, 0U);
  const pid_t sim = sim_pid_in(screen);
  ASSERT_EQ(write(pty.master, "\x03", 1), 1);  // Ctrl-C: the tty sends SIGINT to the foreground group
  ASSERT_TRUE(p.wait_exit(15s, pty.master, &screen)) << "no exit after Ctrl-C";
  EXPECT_EQ(p.exit_code(), 130);
  EXPECT_TRUE(process_gone(sim)) << "the simulated rig (pid " << sim << ") is still there";
  termios after{};
  ASSERT_EQ(tcgetattr(pty.master, &after), 0);
  EXPECT_TRUE(same_attributes(before, after));
  // The normal screen and the cursor are back.
  EXPECT_NE(screen.find("\x1b[?25h\x1b[?1049l"), std::string::npos);
}

using redlab::test::has_row_starting;
using redlab::test::have_tmux;
using redlab::test::on_screen;
using redlab::test::Screen;
using redlab::test::screen_text;

/// `redlab ARGS` in a tmux window of its own (tests/support/tmux_screen.hpp).
class TmuxDashboard : public redlab::test::TmuxDashboard {
 public:
  TmuxDashboard(const std::vector<std::string>& args, int columns, int rows)
      : redlab::test::TmuxDashboard(REDLAB_BINARY, args, columns, rows) {}
};

/// The dashboard is up: the title on the first row, the estimates, the table homed and idle.
bool dashboard_ready(const Screen& s) {
  return !s.empty() && s[0].rfind("RedLab live", 0) == 0 && has_row_starting(s, "least-squares") &&
         on_screen(s, "in-position") && on_screen(s, "table: in position at roll 0.000° pitch 0.000° (table)");
}

// Start-up (the child binds, the bank trains its net) within 60 s, every reaction within 20 s:
// those are hangs, not slowness, even on a loaded machine.
constexpr auto kStartUp = 60s;
constexpr auto kReaction = 20s;

TEST(RunCli, DashboardFitsEightyByTwentyFourAndFollowsTheTerminalToOneSixtyByFortyEight) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 80, 24);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  // 80×24: nothing wrapped or scrolled away. The title is the first row, the column headers and
  // the keys are there, and the command log holds the bottom rows.
  EXPECT_EQ(s.size(), 24U);
  EXPECT_EQ(s[0].rfind("RedLab live  t = ", 0), 0U) << screen_text(s);
  EXPECT_TRUE(has_row_starting(s, "estimator         f_x m/s²   f_y m/s²   f_z m/s²   |error| m/s²  status"))
      << screen_text(s);
  // (The FDI state, the mask and the lost count are the bench's own business: not asserted.)
  for (const char* row : {"no-redundancy", "neural-net", "truth", "FDI ", "    mask ", "link  lost ",
                          "table in-position", "sensor [1] S1:", "q quit"}) {
    EXPECT_TRUE(has_row_starting(s, row)) << row << "\n" << screen_text(s);
  }
  EXPECT_TRUE(has_row_starting(s, "  t = ")) << screen_text(s);  // the log

  // 160×48: the window grows; the program redraws for it (SIGWINCH). Now the source fits in the
  // title, the keys have their long form, and every link counter is shown.
  t.resize(160, 48);
  ASSERT_TRUE(t.wait_screen(
      [](const Screen& x) { return x.size() == 48 && has_row_starting(x, "keys: ←/→ roll −/+5°"); }, kReaction, s))
      << screen_text(s);
  EXPECT_EQ(s[0].rfind("RedLab live  t = ", 0), 0U) << screen_text(s);
  EXPECT_NE(s[0].find("simulated rig (pid "), std::string::npos) << screen_text(s);
  EXPECT_TRUE(has_row_starting(s, "estimator ")) << screen_text(s);
  EXPECT_TRUE(on_screen(s, "CAN frames 0")) << screen_text(s);
  EXPECT_TRUE(has_row_starting(s, "  t = ")) << screen_text(s);

  // Below 80×24 the screen says so instead of scrolling; back at 80×24 the dashboard returns.
  // The message is broken into lines at spaces: read it as one text.
  const auto said = [](const Screen& x) {
    std::string text;
    for (const std::string& r : x) text += r + " ";
    return text;
  };
  t.resize(70, 20);
  ASSERT_TRUE(t.wait_screen([&](const Screen& x) { return said(x).find("needs at least 80 × 24.") != std::string::npos; },
                            kReaction, s))
      << screen_text(s);
  EXPECT_EQ(said(s).rfind("RedLab live: this terminal is 70 × 20 characters;", 0), 0U) << screen_text(s);
  t.resize(80, 24);
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kReaction, s)) << screen_text(s);

  t.keys("q");
  int code = -1;
  ASSERT_TRUE(t.wait_exit(15s, code));
  EXPECT_EQ(code, 0);
}

TEST(RunCli, DashboardReadmitKeysBringBackTheSelectedSensorOrEveryOne) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 160, 48);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  // S2 gets a 1 m/s² bias step (100 σ): the detector excludes it. Clearing the fault alone
  // leaves it out; `a` re-admits the selected sensor, S2.
  t.keys("2f");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "excluded: S2 "); }, kReaction, s))
      << screen_text(s);
  t.keys("c");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "clear 2 (simulated rig): ok"); }, kReaction, s))
      << screen_text(s);
  EXPECT_TRUE(on_screen(s, "excluded: S2 ")) << screen_text(s);
  t.keys("a");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, ": readmit "); }, kReaction, s))
      << screen_text(s);
  EXPECT_TRUE(on_screen(s, ": readmit 2: S2 back in the estimates")) << screen_text(s);
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "(8/8)  excluded: none"); }, kReaction, s))
      << screen_text(s);
  // S3 out, and `A` re-admits every excluded sensor.
  t.keys("3f");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "excluded: S3 "); }, kReaction, s))
      << screen_text(s);
  t.keys("c");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "clear 3 (simulated rig): ok"); }, kReaction, s))
      << screen_text(s);
  t.keys("A");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, ": readmit all: every sensor back in the estimates"); },
                            kReaction, s))
      << screen_text(s);
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "(8/8)  excluded: none"); }, kReaction, s))
      << screen_text(s);
}

TEST(RunCli, DashboardFaultKeyCyclesTheFaultKindsOfEachSensorOnItsOwn) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 160, 48);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  const auto injected = [](int sensor) {
    return [sensor](const Screen& x) {
      return std::regex_search(screen_text(x), std::regex(": fault " + std::to_string(sensor) + " [a-z-]+ [0-9.]* ?\\(simulated rig\\): ok"));
    };
  };
  t.keys("1f");
  ASSERT_TRUE(t.wait_screen(injected(1), kReaction, s)) << screen_text(s);
  EXPECT_TRUE(on_screen(s, ": fault 1 bias-step 1.0 (simulated rig): ok")) << screen_text(s);
  // Sensor 2 starts its own cycle at the first kind, not where sensor 1's left off.
  t.keys("2");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return has_row_starting(x, "sensor [2] S2   f: inject bias-step 1.0"); },
                            kReaction, s))
      << screen_text(s);
  t.keys("f");
  ASSERT_TRUE(t.wait_screen(injected(2), kReaction, s)) << screen_text(s);
  EXPECT_TRUE(on_screen(s, ": fault 2 bias-step 1.0 (simulated rig): ok")) << screen_text(s);
  // Back on sensor 1, `f` goes on with its second kind.
  t.keys("1");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return has_row_starting(x, "sensor [1] S1   f: inject bias-ramp 0.5"); },
                            kReaction, s))
      << screen_text(s);
  t.keys("f");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, ": fault 1 bias-ramp 0.5 (simulated rig): ok"); },
                            kReaction, s))
      << screen_text(s);
}

TEST(RunCli, DashboardReadingsPanelShowsEveryChannelInCountsAndMetresPerSecondSquared) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 80, 24);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  EXPECT_FALSE(has_row_starting(s, "channel ")) << screen_text(s);  // off until `p`
  // "S1.a  40334  5.6608  5.6619  -0.0011  in": label, counts, m/s², axis · truth, difference.
  static const std::regex row(R"(^(S[1-4]\.[ab]) +(-?\d+) +(-?\d+\.\d{4}) +(-?\d+\.\d{4}) +([+-]\d+\.\d{4})  in$)");
  const auto rows_of = [](const Screen& x) {
    std::vector<std::smatch> found;
    for (const std::string& r : x) {
      std::smatch m;
      if (std::regex_match(r, m, row)) found.push_back(m);
    }
    return found;
  };
  t.keys("p");
  ASSERT_TRUE(t.wait_screen([&](const Screen& x) { return has_row_starting(x, "channel ") && rows_of(x).size() == 8; },
                            kReaction, s))
      << screen_text(s);
  EXPECT_TRUE(has_row_starting(s, "channel    counts       m/s²   expected difference  state")) << screen_text(s);
  EXPECT_EQ(s[0].rfind("RedLab live", 0), 0U);
  EXPECT_TRUE(has_row_starting(s, "  t = ")) << screen_text(s);  // the log stays
  // The simulated units are datasheet-typical and the table is level: every axis of the
  // half-octahedron is on the 54.74° cone, so each expects g/√3 = 5.6619 m/s², and each reading
  // is that plus its noise, σ = 0.0096 m/s² (run.md): 0.1 m/s² is over 10 σ.
  const double g_over_sqrt3_mps2 = 9.80665 / std::sqrt(3.0);
  for (const std::smatch& m : rows_of(s)) {
    const double y = std::stod(m[3]);
    const double expected = std::stod(m[4]);
    EXPECT_NEAR(expected, g_over_sqrt3_mps2, 1e-3) << m[0];
    EXPECT_NEAR(y, expected, 0.1) << m[0];
    EXPECT_NEAR(std::stod(m[5]), y - expected, 2e-4) << m[0];
    EXPECT_GT(std::stol(m[2]), 0) << m[0];  // the ADC's counts, a positive reading at 0.58 g
  }
  t.keys("p");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return !has_row_starting(x, "channel ") && has_row_starting(x, "estimator "); },
                            kReaction, s))
      << screen_text(s);
}

TEST(RunCli, DashboardDropsTheStartUpHomingLineOnceTheTableIsInPosition) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 160, 48);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  EXPECT_FALSE(on_screen(s, "start-up: homing")) << screen_text(s);
}

TEST(RunCli, DashboardKeyRefusedDuringTheEStopLeavesTheExitStatusZero) {
  ASSERT_TRUE(have_tmux()) << "these tests need tmux (apt-get install tmux)";
  TmuxDashboard t({"run"}, 160, 48);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(dashboard_ready, kStartUp, s)) << screen_text(s);
  t.keys("e");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "estop: emergency stop latched (table)"); },
                            kReaction, s))
      << screen_text(s);
  t.key("Right");
  t.keys("h");
  ASSERT_TRUE(t.wait_screen(
      [](const Screen& x) {
        return on_screen(x, "key →: tilt table: move: the device refused") &&
               on_screen(x, "home: tilt table: home: the device refused");
      },
      kReaction, s))
      << screen_text(s);
  // Exit 1 is for lost samples and failed --at commands (exit-codes.md), not for keys.
  t.keys("q");
  int code = -1;
  ASSERT_TRUE(t.wait_exit(15s, code));
  EXPECT_EQ(code, 0);
}

TEST(RunCli, TableStatusDoesNotShowARefusalWhoseCauseHasCleared) {
  Process sim({"sim", "--modbus-port", "0"});
  std::smatch m;
  ASSERT_TRUE(sim.wait_for([&] { return sim.out.find("ready\n") != std::string::npos; }, 30s)) << sim.out << sim.err;
  ASSERT_TRUE(std::regex_search(sim.out, m, std::regex(R"(modbus-tcp: 127\.0\.0\.1:(\d+))"))) << sim.out;
  const std::string port = m[1].str();
  const auto table = [&](std::vector<std::string> args) {
    args.insert(args.begin(), {"table", "--port", port});
    Process p(args);
    EXPECT_TRUE(p.wait_exit(30s)) << p.out << p.err;
    return std::make_pair(p.exit_code(), p.out + p.err);
  };
  // A move before homing is refused, and status says why while the table is still not homed.
  EXPECT_EQ(table({"move", "5", "0"}).first, 1);
  auto [code, text] = table({"status"});
  EXPECT_EQ(code, 0) << text;
  EXPECT_NE(text.find("last refusal: refused: the table is not homed (home it first)\n"), std::string::npos) << text;
  // Homed and moved: that refusal is history.
  EXPECT_EQ(table({"home", "--wait", "30"}).first, 0);
  EXPECT_EQ(table({"move", "5", "0", "--wait", "30"}).first, 0);
  std::tie(code, text) = table({"status"});
  EXPECT_EQ(code, 0) << text;
  EXPECT_NE(text.find("state: in-position\n"), std::string::npos) << text;
  std::smatch refusal;
  ASSERT_TRUE(std::regex_search(text, refusal, std::regex("last refusal: [^\n]*"))) << text;
  EXPECT_EQ(refusal[0].str().find("not homed"), std::string::npos) << text;
  EXPECT_EQ(refusal[0].str().rfind("last refusal: none in force", 0), 0U) << text;
  kill(sim.pid(), SIGTERM);
  EXPECT_TRUE(sim.wait_exit(15s));
}

}  // namespace
