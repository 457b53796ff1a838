// The private X display: started when DISPLAY is missing or unusable, shared when one exists,
// gone (process reaped, DISPLAY restored) afterwards; its own auth cookie, which a client must
// present to connect; and write_png with DISPLAY unset.
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

#include <gtest/gtest.h>

#include "redlab/gui/line_plot.hpp"
#include "redlab/gui/offscreen_display.hpp"

// Last: Xlib defines macros (None, Bool, Status) that GTest's headers would trip over.
#include <X11/Xlib.h>

namespace fs = std::filesystem;
using redlab::gui::DisplayError;
using redlab::gui::OffscreenDisplay;

namespace {

std::optional<std::string> env(const char* name) {
  const char* v = std::getenv(name);
  return v != nullptr ? std::optional<std::string>(v) : std::nullopt;
}

void set_env(const char* name, const std::optional<std::string>& value) {
  if (value) {
    ::setenv(name, value->c_str(), 1);
  } else {
    ::unsetenv(name);
  }
}

bool process_gone(pid_t pid) { return ::kill(pid, 0) != 0 && errno == ESRCH; }

/// No child of this process is left, running or unreaped.
bool no_children() { return ::waitpid(-1, nullptr, WNOHANG) < 0 && errno == ECHILD; }

/// A display number with no X server: its socket does not exist.
std::string free_display() {
  for (int n = 90; n < 200; ++n) {
    if (!fs::exists("/tmp/.X11-unix/X" + std::to_string(n)) &&
        !fs::exists("/tmp/.X" + std::to_string(n) + "-lock")) {
      return ":" + std::to_string(n);
    }
  }
  return ":199";
}

/// Each test starts with DISPLAY unset (a machine reached over ssh, or CI) and restores the
/// environment afterwards, so the tests also pass when run in one process.
class OffscreenDisplayTest : public ::testing::Test {
 protected:
  void SetUp() override {
    saved_display_ = env("DISPLAY");
    saved_path_ = env("PATH");
    saved_xauthority_ = env("XAUTHORITY");
    ::unsetenv("DISPLAY");
    dir_ = fs::temp_directory_path() / ("redlab-gui-display-" + std::to_string(::getpid()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    set_env("DISPLAY", saved_display_);
    set_env("PATH", saved_path_);
    set_env("XAUTHORITY", saved_xauthority_);
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  redlab::gui::LinePlot plot() const {
    return {"t", "x", "y", false, false, {{"s", {0.0, 1.0, 2.0}, {1.0, 3.0, 2.0}}}};
  }
  std::optional<std::string> saved_display_;
  std::optional<std::string> saved_path_;
  std::optional<std::string> saved_xauthority_;
  fs::path dir_;
};

TEST_F(OffscreenDisplayTest, WritePngWorksWithDisplayUnsetAndLeavesNothingRunning) {
  ASSERT_FALSE(OffscreenDisplay::current_display_usable());
  const fs::path file = dir_ / "no-display.png";
  redlab::gui::write_png(plot(), file, 320, 200);
  EXPECT_GT(fs::file_size(file), 1000U);
  EXPECT_FALSE(env("DISPLAY").has_value()) << "DISPLAY is unset again afterwards";
  EXPECT_TRUE(no_children()) << "the private Xvfb was stopped and reaped";
}

TEST_F(OffscreenDisplayTest, StartsAPrivateXvfbWhenThereIsNoDisplayAndStopsIt) {
  pid_t pid = -1;
  {
    OffscreenDisplay display;
    ASSERT_TRUE(display.started_server());
    pid = display.server_pid();
    EXPECT_EQ(env("DISPLAY"), display.display());
    EXPECT_EQ(display.display().front(), ':');
    EXPECT_TRUE(OffscreenDisplay::usable(display.display()));
    EXPECT_TRUE(OffscreenDisplay::current_display_usable());
  }
  EXPECT_FALSE(env("DISPLAY").has_value());
  EXPECT_TRUE(process_gone(pid));
  EXPECT_TRUE(no_children());
}

/// Whether an X client with the current XAUTHORITY is admitted to `display`.
bool client_admitted(const std::string& display) {
  Display* dpy = XOpenDisplay(display.c_str());
  if (dpy == nullptr) return false;
  XCloseDisplay(dpy);
  return true;
}

unsigned mode_of(const fs::path& p) {
  struct stat st {};
  return ::stat(p.c_str(), &st) == 0 ? static_cast<unsigned>(st.st_mode & 07777) : 0U;
}

TEST_F(OffscreenDisplayTest, ItsXvfbAdmitsOnlyClientsThatHoldItsOwnCookie) {
  ::setenv("XAUTHORITY", (dir_ / "users-own-xauthority").c_str(), 1);
  fs::path file;
  {
    OffscreenDisplay display(OffscreenDisplay::Mode::kAlways);
    ASSERT_TRUE(display.started_server());
    file = display.auth_file();
    ASSERT_FALSE(file.empty());
    EXPECT_EQ(env("XAUTHORITY"), file.string()) << "this process's clients present the cookie";
    EXPECT_EQ(mode_of(file), 0600U) << "only its user can read the cookie";
    EXPECT_EQ(mode_of(file.parent_path()), 0700U) << "in a private directory";
    // MIT-MAGIC-COOKIE-1 entry: family (2) + address (2 + 0) + number (2 + 0) + name (2 + 18) + data (2 + 16).
    EXPECT_EQ(fs::file_size(file), 2U + 2U + 2U + 2U + 18U + 2U + 16U);

    EXPECT_TRUE(client_admitted(display.display())) << "with the cookie";
    // Another user's client: no cookie (an Xauthority file that does not exist), then a file of
    // its own with another cookie of the same size.
    ::setenv("XAUTHORITY", (dir_ / "no-such-file").c_str(), 1);
    EXPECT_FALSE(client_admitted(display.display())) << "without the cookie the server refuses";
    const fs::path forged = dir_ / "forged";
    {
      std::string bytes;
      std::FILE* in = std::fopen(file.c_str(), "rb");
      ASSERT_NE(in, nullptr);
      char buf[64];
      const std::size_t n = std::fread(buf, 1, sizeof buf, in);
      std::fclose(in);
      bytes.assign(buf, n);
      bytes.back() = static_cast<char>(bytes.back() ^ 0x5A);  // one byte of the cookie differs
      std::FILE* out = std::fopen(forged.c_str(), "wb");
      ASSERT_NE(out, nullptr);
      std::fwrite(bytes.data(), 1, bytes.size(), out);
      std::fclose(out);
    }
    ::setenv("XAUTHORITY", forged.c_str(), 1);
    EXPECT_FALSE(client_admitted(display.display())) << "a wrong cookie is refused";
    ::setenv("XAUTHORITY", file.c_str(), 1);
    EXPECT_TRUE(client_admitted(display.display()));
  }
  EXPECT_FALSE(fs::exists(file)) << "the cookie is removed with the server";
  EXPECT_FALSE(fs::exists(file.parent_path()));
  EXPECT_EQ(env("XAUTHORITY"), (dir_ / "users-own-xauthority").string()) << "XAUTHORITY restored";
  EXPECT_TRUE(no_children());
}

TEST_F(OffscreenDisplayTest, UsesAnExistingUsableDisplayInsteadOfStartingAnother) {
  OffscreenDisplay outer(OffscreenDisplay::Mode::kAlways);
  ASSERT_TRUE(outer.started_server());
  {
    OffscreenDisplay inner;
    EXPECT_FALSE(inner.started_server());
    EXPECT_EQ(inner.display(), outer.display());
    // write_png renders on the existing display: still only the outer Xvfb is a child.
    redlab::gui::write_png(plot(), dir_ / "shared.png", 320, 200);
    EXPECT_EQ(::waitpid(-1, nullptr, WNOHANG), 0) << "one child, still running";
  }
  EXPECT_EQ(env("DISPLAY"), outer.display()) << "the inner one changed nothing";
  EXPECT_TRUE(fs::exists(dir_ / "shared.png"));
}

TEST_F(OffscreenDisplayTest, ADisplayWithNoServerOrARemoteOneIsNotUsedAndIsRestored) {
  const std::string dead = free_display();
  EXPECT_FALSE(OffscreenDisplay::usable(dead));
  EXPECT_FALSE(OffscreenDisplay::usable("localhost:10.0")) << "ssh -X forwarding";
  EXPECT_FALSE(OffscreenDisplay::usable(""));

  ::setenv("DISPLAY", dead.c_str(), 1);
  {
    OffscreenDisplay display;
    EXPECT_TRUE(display.started_server());
    EXPECT_NE(display.display(), dead);
  }
  EXPECT_EQ(env("DISPLAY"), dead);
  redlab::gui::write_png(plot(), dir_ / "dead-display.png", 320, 200);  // would crash VTK
  EXPECT_TRUE(fs::exists(dir_ / "dead-display.png"));
  EXPECT_EQ(env("DISPLAY"), dead);
}

TEST_F(OffscreenDisplayTest, WithoutXvfbTheErrorSaysWhatToInstall) {
  ::setenv("PATH", dir_.c_str(), 1);  // a directory with no Xvfb in it
  try {
    OffscreenDisplay display;
    FAIL() << "expected DisplayError";
  } catch (const DisplayError& e) {
    EXPECT_NE(std::string(e.what()).find("apt-get install xvfb"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(env("DISPLAY").has_value());
  // write_png passes the same error on, and writes nothing.
  EXPECT_THROW(redlab::gui::write_png(plot(), dir_ / "x.png", 320, 200), DisplayError);
  EXPECT_FALSE(fs::exists(dir_ / "x.png"));
  for (const auto& e : fs::directory_iterator(dir_)) ADD_FAILURE() << "left behind: " << e.path();
}

}  // namespace
