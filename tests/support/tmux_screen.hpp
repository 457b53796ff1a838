#pragma once
// A terminal program inside tmux, for the dashboard tests (`redlab run`, `redlab replay
// --dashboard`): a tmux server of the test's own (a socket in the test's temporary directory, no
// configuration file), detached, at COLUMNS × ROWS; keys go in with send-keys, the screen comes
// back with capture-pane, which shows what a user's terminal of that size shows.
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace redlab::test {

/// Runs `tmux ARGS...` (stdin and stderr on /dev/null); returns its stdout, and its exit status
/// through `status`.
inline std::string run_tmux(const std::vector<std::string>& args, int* status = nullptr) {
  int out[2] = {-1, -1};
  if (pipe2(out, O_CLOEXEC) != 0) return {};
  std::vector<std::string> argv_text = {"tmux"};
  argv_text.insert(argv_text.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& a : argv_text) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t pid = fork();
  if (pid == 0) {
    const int devnull = open("/dev/null", O_RDWR);
    dup2(devnull, 0);
    dup2(out[1], 1);
    dup2(devnull, 2);
    unsetenv("TMUX");  // a test run from inside tmux still gets a server of its own
    execvp(argv[0], argv.data());
    _exit(127);
  }
  close(out[1]);
  std::string text;
  char buf[4096];
  for (;;) {
    const ssize_t n = read(out[0], buf, sizeof buf);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    text.append(buf, static_cast<std::size_t>(n));
  }
  close(out[0]);
  int st = 0;
  waitpid(pid, &st, 0);
  if (status != nullptr) *status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return text;
}

inline bool have_tmux() {
  int status = -1;
  (void)run_tmux({"-V"}, &status);
  return status == 0;
}

/// The screen as rows of text (capture-pane: what the terminal shows, no escape sequences).
using Screen = std::vector<std::string>;

inline std::string screen_text(const Screen& s) {
  std::string all;
  for (const std::string& r : s) all += r + "\n";
  return all;
}

inline bool has_row_starting(const Screen& s, const std::string& prefix) {
  for (const std::string& r : s) {
    if (r.rfind(prefix, 0) == 0) return true;
  }
  return false;
}

inline bool on_screen(const Screen& s, const std::string& text) {
  return screen_text(s).find(text) != std::string::npos;
}

/// `BINARY ARGS` in the one window of a tmux server of the test's own, detached, at COLUMNS ×
/// ROWS. The shell that runs it writes its exit status to a file.
class TmuxDashboard {
 public:
  TmuxDashboard(const std::string& binary, const std::vector<std::string>& args, int columns, int rows) {
    static int count = 0;
    const std::string base =
        testing::TempDir() + "redlab_tmux_" + std::to_string(getpid()) + "_" + std::to_string(++count);
    socket_ = base + ".sock";
    status_path_ = base + ".status";
    std::remove(status_path_.c_str());
    std::vector<std::string> command = {"-S", socket_, "-f", "/dev/null", "new-session", "-d", "-s", "dash",
                                        "-x", std::to_string(columns), "-y", std::to_string(rows),
                                        "sh", "-c", "\"$0\" \"$@\"; echo $? > '" + status_path_ + "'", binary};
    command.insert(command.end(), args.begin(), args.end());
    int status = -1;
    (void)run_tmux(command, &status);
    started_ = status == 0;
  }
  ~TmuxDashboard() {
    if (started_ && !exited()) {
      keys("q");  // an orderly end, so a simulated rig goes with it before the next test
      int ignored = 0;
      (void)wait_exit(std::chrono::seconds(15), ignored);
    }
    (void)run_tmux({"-S", socket_, "kill-server"});
    std::remove(socket_.c_str());
    std::remove(status_path_.c_str());
  }
  TmuxDashboard(const TmuxDashboard&) = delete;
  TmuxDashboard& operator=(const TmuxDashboard&) = delete;

  [[nodiscard]] bool started() const { return started_; }

  [[nodiscard]] Screen screen() const {
    std::istringstream in(run_tmux({"-S", socket_, "capture-pane", "-p", "-t", "dash"}));
    Screen rows;
    for (std::string line; std::getline(in, line);) rows.push_back(line);
    return rows;
  }
  /// Waits until `pred(screen)` holds or `timeout` passes; `last` is the screen seen last.
  bool wait_screen(const std::function<bool(const Screen&)>& pred, std::chrono::milliseconds timeout, Screen& last) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      last = screen();
      if (pred(last)) return true;
      if (std::chrono::steady_clock::now() >= deadline || exited()) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));  // the polling period; the deadline is the bound
    }
  }
  /// Literal keys.
  void keys(const std::string& text) { (void)run_tmux({"-S", socket_, "send-keys", "-t", "dash", "-l", text}); }
  /// A named key: "Right", "Left", "Up", "Down".
  void key(const std::string& name) { (void)run_tmux({"-S", socket_, "send-keys", "-t", "dash", name}); }
  /// The terminal changes size: the program gets SIGWINCH.
  void resize(int columns, int rows) {
    (void)run_tmux({"-S", socket_, "resize-window", "-t", "dash", "-x", std::to_string(columns), "-y",
                    std::to_string(rows)});
  }
  [[nodiscard]] bool exited() const { return access(status_path_.c_str(), F_OK) == 0 && read_status() >= 0; }
  /// Waits for the program to end; its exit status goes to `code`.
  bool wait_exit(std::chrono::milliseconds timeout, int& code) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!exited()) {
      if (std::chrono::steady_clock::now() >= deadline) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    code = read_status();
    return true;
  }

 private:
  [[nodiscard]] int read_status() const {
    std::ifstream in(status_path_);
    int code = -1;
    return (in >> code) ? code : -1;
  }
  std::string socket_;
  std::string status_path_;
  bool started_{false};
};

}  // namespace redlab::test
