#include "run/terminal.hpp"

#include <signal.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstring>
#include <stdexcept>

namespace redlab::app {
namespace {

volatile std::sig_atomic_t g_caught = 0;
volatile std::sig_atomic_t g_resized = 0;

extern "C" void on_signal(int sig) {
  if (g_caught == 0) {
    g_caught = sig;
  }
}

extern "C" void on_winch(int /*sig*/) { g_resized = 1; }

void write_all(const char* data, std::size_t size) noexcept {
  while (size > 0) {
    const ssize_t n = ::write(STDOUT_FILENO, data, size);
    if (n < 0 && errno == EINTR) {
      continue;
    }
    if (n <= 0) {
      return;
    }
    data += n;
    size -= static_cast<std::size_t>(n);
  }
}

constexpr char kEnterScreen[] = "\x1b[?1049h\x1b[?25l\x1b[H\x1b[2J";
constexpr char kLeaveScreen[] = "\x1b[0m\x1b[?25h\x1b[?1049l";

}  // namespace

SignalCatcher::SignalCatcher() {
  g_caught = 0;
  struct sigaction sa{};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = 0;  // no SA_RESTART: a blocking poll() returns EINTR at once
  ::sigaction(SIGINT, &sa, &old_int_);
  ::sigaction(SIGTERM, &sa, &old_term_);
  ::sigaction(SIGHUP, &sa, &old_hup_);
  struct sigaction ign{};
  ign.sa_handler = SIG_IGN;
  sigemptyset(&ign.sa_mask);
  ::sigaction(SIGPIPE, &ign, &old_pipe_);
}

SignalCatcher::~SignalCatcher() {
  ::sigaction(SIGINT, &old_int_, nullptr);
  ::sigaction(SIGTERM, &old_term_, nullptr);
  ::sigaction(SIGHUP, &old_hup_, nullptr);
  ::sigaction(SIGPIPE, &old_pipe_, nullptr);
}

int SignalCatcher::caught() noexcept { return g_caught; }

RawTerminal::RawTerminal() {
  if (::isatty(STDIN_FILENO) == 0 || ::isatty(STDOUT_FILENO) == 0) {
    throw std::runtime_error(
        "the dashboard needs a terminal on stdin and stdout; use --no-dashboard (with --duration) to run headless");
  }
  if (::tcgetattr(STDIN_FILENO, &saved_) != 0) {
    throw std::runtime_error(std::string("cannot read the terminal's settings: ") + std::strerror(errno));
  }
  termios raw = saved_;
  raw.c_lflag &= ~static_cast<tcflag_t>(ICANON | ECHO | ECHONL | IEXTEN);
  raw.c_lflag |= ISIG;
  raw.c_iflag &= ~static_cast<tcflag_t>(IXON | ICRNL);
  raw.c_cc[VMIN] = 0;
  raw.c_cc[VTIME] = 0;
  if (::tcsetattr(STDIN_FILENO, TCSANOW, &raw) != 0) {
    throw std::runtime_error(std::string("cannot switch the terminal to raw input: ") + std::strerror(errno));
  }
  active_ = true;
  g_resized = 0;
  struct sigaction sa{};
  sa.sa_handler = on_winch;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = 0;  // no SA_RESTART: the main loop's poll() returns at once and redraws
  ::sigaction(SIGWINCH, &sa, &old_winch_);
  write_all(kEnterScreen, sizeof kEnterScreen - 1);
}

RawTerminal::~RawTerminal() { restore(); }

void RawTerminal::restore() noexcept {
  if (!active_) {
    return;
  }
  active_ = false;
  ::sigaction(SIGWINCH, &old_winch_, nullptr);
  write_all(kLeaveScreen, sizeof kLeaveScreen - 1);
  ::tcsetattr(STDIN_FILENO, TCSANOW, &saved_);
}

bool RawTerminal::resized() noexcept {
  if (g_resized == 0) return false;
  g_resized = 0;
  return true;
}

void RawTerminal::draw(const std::string& frame) noexcept { write_all(frame.data(), frame.size()); }

void RawTerminal::size(int& columns, int& rows) const noexcept {
  winsize ws{};
  if (::ioctl(STDOUT_FILENO, TIOCGWINSZ, &ws) == 0 && ws.ws_col > 0 && ws.ws_row > 0) {
    columns = ws.ws_col;
    rows = ws.ws_row;
  } else {
    columns = 80;
    rows = 24;
  }
}

bool read_keys(std::vector<KeyPress>& out) {
  unsigned char buf[64];
  const ssize_t n = ::read(STDIN_FILENO, buf, sizeof buf);
  if (n == 0) {
    return false;
  }
  if (n < 0) {
    return true;  // EAGAIN/EINTR: nothing to read
  }
  const auto len = static_cast<std::size_t>(n);
  for (std::size_t i = 0; i < len; ++i) {
    const unsigned char c = buf[i];
    if (c == 0x1b && i + 2 < len && (buf[i + 1] == '[' || buf[i + 1] == 'O')) {
      const unsigned char code = buf[i + 2];
      Key k = Key::kNone;
      switch (code) {
        case 'A': k = Key::kUp; break;
        case 'B': k = Key::kDown; break;
        case 'C': k = Key::kRight; break;
        case 'D': k = Key::kLeft; break;
        default: break;
      }
      i += 2;
      if (k != Key::kNone) {
        out.push_back({k, 0});
      }
      continue;
    }
    out.push_back({Key::kChar, static_cast<char>(c)});
  }
  return true;
}

}  // namespace redlab::app
