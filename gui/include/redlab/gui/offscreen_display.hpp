#pragma once
/// An X display to render on when the process has none (a student running `redlab study` over
/// ssh, CI, a cron job).
///
/// Why it exists: Debian 12's VTK 9.1 is built for X11 only (vtkXOpenGLRenderWindow; no EGL, no
/// OSMesa). Even with SetOffScreenRendering(1) it opens the display named by DISPLAY, and with
/// none it crashes (SIGSEGV in XSync from the interactor, or abort() after "bad X server
/// connection"). So a usable display must exist before VTK renders anything.
///
/// What it promises:
/// - Construction makes DISPLAY name a usable display for this process. A display is usable
///   when it is local (":N" or "unix:N"; an ssh-forwarded "host:N" is not: GLX over ssh is
///   refused or slow), the X server accepts a connection, and it offers GLX. If DISPLAY is
///   usable (Mode::kIfNeeded) nothing is started. Otherwise a private `Xvfb` is started, which
///   chooses a free display number itself (`-displayfd`), and DISPLAY is set to it.
/// - The Xvfb it starts admits only clients that hold its own auth cookie: 16 random bytes
///   (getrandom), written as an MIT-MAGIC-COOKIE-1 entry (family FamilyWild, any display
///   number) into an Xauthority file of mode 0600 in a private directory (mkdtemp, mode 0700),
///   given to the server with `-auth`. XAUTHORITY is set to that file for this process (and the
///   children it starts) while the object lives, so its own clients (Qt, VTK) connect and
///   another local user cannot.
/// - Destruction stops that Xvfb (SIGTERM, then SIGKILL after 2 s), reaps it, removes the cookie's
///   file and directory, and restores DISPLAY and XAUTHORITY to their previous values (or unsets
///   them). The server is also asked to die with the thread that
///   started it (PR_SET_PDEATHSIG), so a crashed RedLab leaves no Xvfb behind; create it in
///   `main` or in a thread that outlives it.
/// - Errors are DisplayError, with a message saying what to install or set.
///
/// Threading: it changes the process environment (setenv), which is not thread-safe: create and
/// destroy it while no other thread reads the environment (in practice, early in `main`).
/// Instances nest (an inner one finds the outer display usable and does nothing), destroyed in
/// reverse order of creation.

#include <stdexcept>
#include <string>
#include <optional>
#include <sys/types.h>

namespace redlab::gui {

/// No X display could be found or started. what() says what to install or set.
class DisplayError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class OffscreenDisplay {
 public:
  enum class Mode {
    kIfNeeded,  ///< use DISPLAY when it is usable; start Xvfb otherwise
    kAlways,    ///< always start a private Xvfb (identical pixels whatever the user's X server)
  };

  explicit OffscreenDisplay(Mode mode = Mode::kIfNeeded);
  ~OffscreenDisplay();
  OffscreenDisplay(const OffscreenDisplay&) = delete;
  OffscreenDisplay& operator=(const OffscreenDisplay&) = delete;
  OffscreenDisplay(OffscreenDisplay&&) = delete;
  OffscreenDisplay& operator=(OffscreenDisplay&&) = delete;

  /// The display in use, e.g. ":0" (equal to DISPLAY while this object lives).
  const std::string& display() const noexcept { return display_; }
  /// Whether this object started an Xvfb (false: an existing display was usable).
  bool started_server() const noexcept { return server_pid_ > 0; }
  /// Process id of the Xvfb this object started, or -1.
  pid_t server_pid() const noexcept { return server_pid_; }
  /// The Xauthority file holding the started Xvfb's cookie (equal to XAUTHORITY while this
  /// object lives), or "" when no server was started.
  const std::string& auth_file() const noexcept { return auth_file_; }

  /// Whether `display_name` (a DISPLAY value) is usable for rendering, as defined above.
  static bool usable(const std::string& display_name);
  /// Whether the current DISPLAY is set and usable.
  static bool current_display_usable();

 private:
  std::string display_;
  std::optional<std::string> previous_display_;  ///< DISPLAY before construction (nullopt: unset)
  std::optional<std::string> previous_xauthority_;  ///< XAUTHORITY before construction
  std::string auth_dir_;   ///< the private directory of auth_file_ ("" when none)
  std::string auth_file_;
  pid_t server_pid_{-1};
};

}  // namespace redlab::gui
