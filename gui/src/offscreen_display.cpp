#include "redlab/gui/offscreen_display.hpp"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <thread>
#include <vector>

#include <X11/Xlib.h>

namespace redlab::gui {
namespace {

constexpr int kStartTimeoutMs = 10'000;            // Xvfb is ready in ~0.3 s; generous for CI
constexpr auto kStopGrace = std::chrono::seconds(2);  // SIGTERM → SIGKILL
constexpr const char* kInstallHint =
    "Xvfb not found: install it with `apt-get install xvfb`, or set DISPLAY to a local X display";

std::string find_in_path(const std::string& name) {
  const char* path = std::getenv("PATH");
  std::string dirs = path != nullptr && *path != '\0' ? path : "/usr/local/bin:/usr/bin:/bin";
  std::size_t start = 0;
  while (start <= dirs.size()) {
    std::size_t end = dirs.find(':', start);
    if (end == std::string::npos) end = dirs.size();
    std::string dir = dirs.substr(start, end - start);
    if (dir.empty()) dir = ".";
    std::string candidate = dir + "/" + name;
    if (::access(candidate.c_str(), X_OK) == 0) return candidate;
    start = end + 1;
  }
  return {};
}

std::string errno_text(int err) { return std::strerror(err); }

/// Last `max` bytes of what the server wrote to `fd` (a file), for an error message.
std::string read_tail(int fd, std::size_t max = 800) {
  off_t size = ::lseek(fd, 0, SEEK_END);
  if (size <= 0) return {};
  off_t from = size > static_cast<off_t>(max) ? size - static_cast<off_t>(max) : 0;
  std::string text(static_cast<std::size_t>(size - from), '\0');
  ssize_t got = ::pread(fd, text.data(), text.size(), from);
  text.resize(got > 0 ? static_cast<std::size_t>(got) : 0);
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return text;
}

/// A file for the server's stderr: kept open here, unlinked at once.
int make_log_file() {
  std::string templ = (std::filesystem::temp_directory_path() / "redlab-xvfb-XXXXXX").string();
  int fd = ::mkstemp(templ.data());
  if (fd >= 0) ::unlink(templ.c_str());
  return fd;
}

void stop_server(pid_t pid) {
  if (pid <= 0) return;
  ::kill(pid, SIGTERM);
  const auto deadline = std::chrono::steady_clock::now() + kStopGrace;
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    pid_t r = ::waitpid(pid, &status, WNOHANG);
    if (r == pid || (r < 0 && errno != EINTR)) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ::kill(pid, SIGKILL);
  while (::waitpid(pid, nullptr, 0) < 0 && errno == EINTR) {
  }
}

/// The Xauthority file format (libXau's AuWrite): per entry a big-endian 16-bit family, then
/// address, display number, protocol name and data, each a big-endian 16-bit length and bytes.
constexpr std::uint16_t kFamilyWild = 0xFFFF;  // matches any host (Xau.h FamilyWild)
constexpr const char* kCookieProtocol = "MIT-MAGIC-COOKIE-1";
constexpr std::size_t kCookieBytes = 16;

void put_counted(std::string& out, const std::string& bytes) {
  out.push_back(static_cast<char>((bytes.size() >> 8) & 0xFF));
  out.push_back(static_cast<char>(bytes.size() & 0xFF));
  out += bytes;
}

/// A private directory (mode 0700) with an Xauthority file (mode 0600) holding one fresh
/// MIT-MAGIC-COOKIE-1 for any display number (an empty number field matches every display, so
/// the file is written before Xvfb has chosen its number). Sets `dir` and returns the file.
std::string write_cookie_file(std::string& dir) {
  std::string cookie(kCookieBytes, '\0');
  std::size_t got = 0;
  while (got < cookie.size()) {
    const ssize_t n = ::getrandom(cookie.data() + got, cookie.size() - got, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw DisplayError("cannot make an auth cookie for Xvfb: getrandom() failed: " + errno_text(errno));
    got += static_cast<std::size_t>(n);
  }
  std::string templ = (std::filesystem::temp_directory_path() / "redlab-xauth-XXXXXX").string();
  if (::mkdtemp(templ.data()) == nullptr) {
    throw DisplayError("cannot make a private directory for Xvfb's auth cookie in " +
                       std::filesystem::temp_directory_path().string() + ": " + errno_text(errno) +
                       "; set TMPDIR to a writable folder");
  }
  dir = templ;
  const std::string file = dir + "/Xauthority";
  std::string entry;
  entry.push_back(static_cast<char>((kFamilyWild >> 8) & 0xFF));
  entry.push_back(static_cast<char>(kFamilyWild & 0xFF));
  put_counted(entry, "");  // address: any (FamilyWild)
  put_counted(entry, "");  // display number: any
  put_counted(entry, kCookieProtocol);
  put_counted(entry, cookie);
  const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, 0600);
  bool ok = fd >= 0 && ::fchmod(fd, 0600) == 0;
  const int err = errno;
  std::size_t written = 0;
  while (ok && written < entry.size()) {
    const ssize_t n = ::write(fd, entry.data() + written, entry.size() - written);
    if (n < 0 && errno == EINTR) continue;
    ok = n > 0;
    if (ok) written += static_cast<std::size_t>(n);
  }
  if (fd >= 0) ok = ::close(fd) == 0 && ok;
  if (!ok) {
    ::unlink(file.c_str());
    ::rmdir(dir.c_str());
    dir.clear();
    throw DisplayError("cannot write Xvfb's auth cookie to " + file + ": " + errno_text(err != 0 ? err : errno));
  }
  return file;
}

void remove_cookie_file(const std::string& dir, const std::string& file) {
  if (!file.empty()) ::unlink(file.c_str());
  if (!dir.empty()) ::rmdir(dir.c_str());
}

void restore_env(const char* name, const std::optional<std::string>& value) {
  if (value) {
    ::setenv(name, value->c_str(), 1);
  } else {
    ::unsetenv(name);
  }
}

struct Started {
  pid_t pid;
  std::string display;
};

/// Starts `Xvfb -displayfd -auth FILE` and waits until it has written its display number.
Started start_xvfb(const std::string& auth_file) {
  const std::string xvfb = find_in_path("Xvfb");
  if (xvfb.empty()) throw DisplayError(kInstallHint);

  int ready[2];
  if (::pipe2(ready, O_CLOEXEC) != 0) {
    throw DisplayError("cannot start Xvfb: pipe() failed: " + errno_text(errno));
  }
  const int log_fd = make_log_file();
  // Everything the child needs is prepared before fork(): after it, only async-signal-safe calls.
  constexpr int kChildReadyFd = 3;
  std::vector<std::string> args = {xvfb, "-displayfd", std::to_string(kChildReadyFd),
                                   "-screen", "0", "1280x1024x24", "-nolisten", "tcp", "-noreset",
                                   "-auth", auth_file};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t parent = ::getpid();

  const pid_t pid = ::fork();
  if (pid < 0) {
    const int err = errno;
    ::close(ready[0]);
    ::close(ready[1]);
    if (log_fd >= 0) ::close(log_fd);
    throw DisplayError("cannot start Xvfb: fork() failed: " + errno_text(err));
  }
  if (pid == 0) {
    ::prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (::getppid() != parent) ::_exit(127);  // the parent died before prctl took effect
    ::setpgid(0, 0);  // a terminal's Ctrl-C goes to RedLab, which then stops the server itself
    ::dup2(ready[1], kChildReadyFd);  // dup2 clears O_CLOEXEC on the copy
    const int devnull = ::open("/dev/null", O_RDWR);
    if (devnull >= 0) {
      ::dup2(devnull, STDIN_FILENO);
      ::dup2(devnull, STDOUT_FILENO);
    }
    if (log_fd >= 0) ::dup2(log_fd, STDERR_FILENO);
    ::execv(xvfb.c_str(), argv.data());
    ::_exit(127);
  }
  ::close(ready[1]);

  std::string number;
  bool done = false;
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::milliseconds(kStartTimeoutMs);
  while (!done) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) break;
    pollfd p{ready[0], POLLIN, 0};
    const int n = ::poll(&p, 1, static_cast<int>(left.count()));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    char buf[32];
    const ssize_t got = ::read(ready[0], buf, sizeof buf);
    if (got < 0 && errno == EINTR) continue;
    if (got <= 0) break;  // EOF: the server exited
    for (ssize_t i = 0; i < got; ++i) {
      if (buf[i] == '\n') done = true;
      else if (!done) number.push_back(buf[i]);
    }
  }
  ::close(ready[0]);

  if (!done || number.empty()) {
    stop_server(pid);
    std::string log = log_fd >= 0 ? read_tail(log_fd) : std::string();
    if (log_fd >= 0) ::close(log_fd);
    throw DisplayError("Xvfb (" + xvfb + ") did not start within " +
                       std::to_string(kStartTimeoutMs / 1000) + " s" +
                       (log.empty() ? std::string(".") : ": " + log) +
                       "\nSet DISPLAY to a local X display, or check that `Xvfb -displayfd 1` "
                       "runs on this machine.");
  }
  if (log_fd >= 0) ::close(log_fd);  // the server keeps its own copy
  return Started{pid, ":" + number};
}

}  // namespace

bool OffscreenDisplay::usable(const std::string& display_name) {
  // Local only: ":N", ":N.S", "unix:N". An ssh-forwarded "localhost:10" goes over TCP and GLX
  // through it is refused by modern X servers or is very slow.
  if (display_name.empty()) return false;
  if (display_name.front() != ':' && display_name.rfind("unix:", 0) != 0) return false;
  Display* dpy = XOpenDisplay(display_name.c_str());
  if (dpy == nullptr) return false;
  int opcode = 0;
  int event = 0;
  int error = 0;
  const bool glx = XQueryExtension(dpy, "GLX", &opcode, &event, &error) != 0;
  XCloseDisplay(dpy);
  return glx;
}

bool OffscreenDisplay::current_display_usable() {
  const char* current = std::getenv("DISPLAY");
  return current != nullptr && usable(current);
}

OffscreenDisplay::OffscreenDisplay(Mode mode) {
  if (const char* current = std::getenv("DISPLAY"); current != nullptr) {
    previous_display_ = current;
  }
  if (mode == Mode::kIfNeeded && previous_display_ && usable(*previous_display_)) {
    display_ = *previous_display_;
    return;
  }
  if (const char* xauth = std::getenv("XAUTHORITY"); xauth != nullptr) previous_xauthority_ = xauth;
  auth_file_ = write_cookie_file(auth_dir_);
  Started s{-1, {}};
  try {
    s = start_xvfb(auth_file_);
  } catch (...) {
    remove_cookie_file(auth_dir_, auth_file_);
    throw;
  }
  // This process's clients (the check below, Qt, VTK) present the cookie.
  ::setenv("XAUTHORITY", auth_file_.c_str(), 1);
  if (!usable(s.display)) {
    stop_server(s.pid);
    restore_env("XAUTHORITY", previous_xauthority_);
    remove_cookie_file(auth_dir_, auth_file_);
    throw DisplayError("Xvfb started on " + s.display +
                       " but it accepts no connection with GLX; install Mesa's software OpenGL "
                       "(`apt-get install libgl1-mesa-dri`), or set DISPLAY to a local X display");
  }
  server_pid_ = s.pid;
  display_ = s.display;
  ::setenv("DISPLAY", display_.c_str(), 1);
}

OffscreenDisplay::~OffscreenDisplay() {
  if (server_pid_ <= 0) return;
  restore_env("DISPLAY", previous_display_);
  restore_env("XAUTHORITY", previous_xauthority_);
  stop_server(server_pid_);
  remove_cookie_file(auth_dir_, auth_file_);
}

}  // namespace redlab::gui
