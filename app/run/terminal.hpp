#pragma once
// The terminal side of `redlab run`'s dashboard: signal catching, raw/no-echo mode with a
// guaranteed restore, and key decoding.
//
// Promises:
//   - SignalCatcher turns SIGINT, SIGTERM and SIGHUP into a flag the main loop polls (the
//     handler only stores the signal number: async-signal-safe), ignores SIGPIPE (a child that
//     died must not kill us through its stdin pipe), and puts every previous disposition back
//     when destroyed.
//   - RawTerminal switches the terminal to non-canonical, no-echo input (ISIG stays on, so the
//     tty still turns Ctrl-C into SIGINT), the alternate screen and a hidden cursor, and restores
//     the saved attributes and the normal screen in restore() and in its destructor, so every
//     way out of the program — normal end, a caught signal, an exception unwinding main — leaves
//     the terminal as it was. Only SIGKILL leaves it raw: `reset` (or `stty sane`) restores it.
//   - RawTerminal also catches SIGWINCH while it is active (the handler only sets a flag, and a
//     blocking poll() returns EINTR at once), so the caller redraws for the new size right away
//     (resized(), size()); the previous disposition is put back by restore().

#include <signal.h>
#include <termios.h>

#include <string>
#include <vector>

namespace redlab::app {

class SignalCatcher {
 public:
  SignalCatcher();
  ~SignalCatcher();
  SignalCatcher(const SignalCatcher&) = delete;
  SignalCatcher& operator=(const SignalCatcher&) = delete;
  /// The first caught signal, or 0.
  [[nodiscard]] static int caught() noexcept;

 private:
  struct sigaction old_int_{};
  struct sigaction old_term_{};
  struct sigaction old_hup_{};
  struct sigaction old_pipe_{};
};

class RawTerminal {
 public:
  /// Throws std::runtime_error if stdin or stdout is not a terminal.
  RawTerminal();
  ~RawTerminal();
  RawTerminal(const RawTerminal&) = delete;
  RawTerminal& operator=(const RawTerminal&) = delete;
  /// Restores the saved attributes and the screen. Idempotent.
  void restore() noexcept;
  /// Writes `frame` (a full screen of text with ANSI sequences) in one write.
  void draw(const std::string& frame) noexcept;
  /// Terminal size (columns, rows); 80×24 when unknown.
  void size(int& columns, int& rows) const noexcept;
  /// True once after each change of the terminal's size (SIGWINCH) since the last call.
  [[nodiscard]] static bool resized() noexcept;

 private:
  termios saved_{};
  struct sigaction old_winch_{};
  bool active_{false};
};

enum class Key : unsigned char {
  kNone, kUp, kDown, kLeft, kRight, kChar,
};
struct KeyPress {
  Key key{Key::kNone};
  char ch{0};  ///< with kChar
};

/// Reads what is waiting on stdin (non-blocking) and decodes it into key presses; arrow keys
/// arrive as ESC [ A…D (or ESC O A…D). Returns false on end of file.
bool read_keys(std::vector<KeyPress>& out);

}  // namespace redlab::app
