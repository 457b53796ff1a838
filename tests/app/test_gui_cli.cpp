// `redlab gui` as a user runs it: on a machine without a display it says so in one sentence
// and exits 2 without starting anything; with --offscreen it draws the window on a private Xvfb
// and --screenshot writes the whole window to a PNG (atomically: no temporary file is left),
// which is read back here and must be a picture, not a blank.
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

#include <QImage>
#include <QString>

#include <gtest/gtest.h>

#include "redlab_cli.hpp"

namespace {

namespace fs = std::filesystem;
using redlab::test::expect_has;
using redlab::test::fresh_dir;
using redlab::test::q;
using redlab::test::run_cli;

/// Runs the test with DISPLAY unset (CI, ssh without -X), restoring it afterwards.
class GuiCli : public ::testing::Test {
 protected:
  void SetUp() override {
    if (const char* d = std::getenv("DISPLAY"); d != nullptr) saved_ = d;
    ::unsetenv("DISPLAY");
  }
  void TearDown() override {
    if (saved_) ::setenv("DISPLAY", saved_->c_str(), 1);
  }
  std::optional<std::string> saved_;
};

TEST_F(GuiCli, WithoutADisplayItSaysSoAndSuggestsOffscreenOrTheTerminalDashboard) {
  const auto r = run_cli(REDLAB_BINARY, "gui");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  expect_has(r.err, "redlab gui: DISPLAY is not set");
  expect_has(r.err, "--offscreen");
  expect_has(r.err, "redlab run");
  EXPECT_EQ(r.out, "") << "nothing started";
}

TEST_F(GuiCli, AfterWithoutAScreenshotIsAUsageError) {
  const auto r = run_cli(REDLAB_BINARY, "gui --offscreen --after 2");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  expect_has(r.err, "--screenshot FILE");
}

TEST_F(GuiCli, OffscreenScreenshotWritesTheWholeWindowAsAPicture) {
  const fs::path dir = fresh_dir("gui_cli_screenshot");
  const fs::path png = dir / "window.png";
  const auto r = run_cli(REDLAB_BINARY, "gui --offscreen --screenshot " + q(png) + " --after 2");
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  expect_has(r.out, "screenshot: " + png.string());
  QImage img(QString::fromStdString(png.string()));
  ASSERT_FALSE(img.isNull()) << png << " is not a readable PNG";
  // The window's size (app/gui_command.cpp: 1260×960, within the private Xvfb's screen).
  EXPECT_GE(img.width(), 1000);
  EXPECT_GE(img.height(), 700);
  // Not blank: the 3D view, the charts and the panels spread the grey levels widely.
  double sum = 0.0;
  double sum2 = 0.0;
  int estop_red = 0;
  for (int y = 0; y < img.height(); ++y) {
    for (int x = 0; x < img.width(); ++x) {
      const QColor c = img.pixelColor(x, y);
      const double g = qGray(c.rgb());
      sum += g;
      sum2 += g * g;
      // The emergency-stop button's red (#d00000), always visible.
      estop_red += (c.red() > 180 && c.green() < 40 && c.blue() < 40) ? 1 : 0;
    }
  }
  const double n = static_cast<double>(img.width()) * img.height();
  EXPECT_GT(std::sqrt(sum2 / n - (sum / n) * (sum / n)), 20.0);
  EXPECT_GT(estop_red, 2000) << "the e-stop button (about 220×40 pixels of red)";
  int entries = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++entries;
    EXPECT_EQ(e.path(), png) << "left behind: " << e.path();
  }
  EXPECT_EQ(entries, 1);
}

}  // namespace
