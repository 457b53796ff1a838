// Line plots are rendered, written, read back and checked pixel by pixel: size, where each
// series' colour lies, text in the title and axis-label bands, the legend; then the refusals.
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "png_image.hpp"
#include "redlab/gui/line_plot.hpp"
#include "redlab/gui/offscreen_display.hpp"

namespace fs = std::filesystem;
using redlab::gui::LinePlot;
using redlab::gui::PlotError;
using redlab::gui::PlotSeries;
using redlab::gui::Rgb;
using redlab::gui::series_colour;
using redlab::gui::write_png;
using namespace redlab::gui::test;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kW = 800;
constexpr int kH = 500;

/// One display for the whole test process, as `redlab study` does (write_png alone would start
/// an Xvfb per call when the machine has no display).
class DisplayEnvironment : public ::testing::Environment {
 public:
  void SetUp() override { display_ = std::make_unique<redlab::gui::OffscreenDisplay>(); }
  void TearDown() override { display_.reset(); }

 private:
  std::unique_ptr<redlab::gui::OffscreenDisplay> display_;
};
const auto* const kDisplayEnv = ::testing::AddGlobalTestEnvironment(new DisplayEnvironment);

class LinePlotTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("redlab-gui-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::permissions(dir_, fs::perms::owner_all, fs::perm_options::add, ec);
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

std::vector<double> range(int n, double step = 1.0) {
  std::vector<double> v;
  for (int i = 0; i < n; ++i) v.push_back(i * step);
  return v;
}

/// Series 0 rises (y = x), series 1 is flat at y = 2, over x in [0, 10].
LinePlot rising_and_flat() {
  LinePlot p;
  p.title = "Rising and flat";
  p.x_label = "x (s)";
  p.y_label = "y (m/s²)";
  PlotSeries rising{"rising", range(11), range(11)};
  PlotSeries flat{"flat", range(11), std::vector<double>(11, 2.0)};
  p.series = {rising, flat};
  return p;
}

auto is_colour(std::size_t series) {
  const Rgb c = series_colour(series);
  return [c](Rgb px) { return near(px, c); };
}

/// Mean row of the pixels of `pred` in column `col` (rows in [row0, row1)), or NaN if none.
template <class Pred>
double mean_row(const Image& img, int col, int row0, int row1, Pred pred) {
  double sum = 0.0;
  int n = 0;
  for (int row = row0; row < row1; ++row) {
    if (pred(img.at(col, row))) {
      sum += row;
      ++n;
    }
  }
  return n > 0 ? sum / n : kNaN;
}

/// Columns in which `pred` has pixels, in [col0, col1), rows [row0, row1).
template <class Pred>
std::vector<int> columns_with(const Image& img, Region r, Pred pred) {
  std::vector<int> cols;
  for (int col = r.col0; col < r.col1; ++col) {
    if (count_in(img, Region{col, r.row0, col + 1, r.row1}, pred) > 0) cols.push_back(col);
  }
  return cols;
}

std::string slurp(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

std::vector<std::string> names_in(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

TEST(SeriesColour, IsOkabeItoByIndexAndRepeatsAfterEight) {
  EXPECT_EQ(series_colour(0), (Rgb{0, 114, 178}));
  EXPECT_EQ(series_colour(1), (Rgb{213, 94, 0}));
  EXPECT_EQ(series_colour(2), (Rgb{0, 158, 115}));
  EXPECT_EQ(series_colour(8), series_colour(0));
  for (std::size_t i = 0; i < 8; ++i) {
    for (std::size_t j = i + 1; j < 8; ++j) EXPECT_NE(series_colour(i), series_colour(j));
  }
}

TEST_F(LinePlotTest, WritesAnRgbPngOfTheRequestedSize) {
  const fs::path file = dir_ / "size.png";
  write_png(rising_and_flat(), file, kW, kH);
  const Image img = read_png(file);
  EXPECT_EQ(img.width, kW);
  EXPECT_EQ(img.height, kH);
  EXPECT_EQ(img.components, 3);
  EXPECT_EQ(img.at(2, 2), (Rgb{255, 255, 255})) << "background is white";
}

TEST_F(LinePlotTest, RisingSeriesClimbsAndCrossesTheFlatOneWhereTheDataSay) {
  const fs::path file = dir_ / "geometry.png";
  write_png(rising_and_flat(), file, kW, kH);
  const Image img = read_png(file);
  ASSERT_GT(count_in(img, Region{0, 0, kW, kH}, is_colour(0)), 200) << "series 0's colour is drawn";
  ASSERT_GT(count_in(img, Region{0, 0, kW, kH}, is_colour(1)), 200) << "series 1's colour is drawn";

  // The data area: the columns where the flat series is drawn (it spans x = 0..10). The
  // legend sits at the top right, so rows come from the lower 80 % of the image only.
  const Region plot_rows{0, kH / 5, kW, kH};
  const auto flat_cols = columns_with(img, plot_rows, is_colour(1));
  ASSERT_GT(flat_cols.size(), static_cast<std::size_t>(kW / 2));
  const int left = flat_cols.front();
  const int right = flat_cols.back();
  auto col_at = [&](double x) {
    return left + static_cast<int>(std::lround((right - left) * x / 10.0));
  };

  // Flat: one row everywhere (within the 2.5 px line width plus antialiasing).
  std::vector<double> flat_rows;
  for (double x = 0.5; x < 10.0; x += 1.0) {
    flat_rows.push_back(mean_row(img, col_at(x), plot_rows.row0, kH, is_colour(1)));
  }
  const auto [lo, hi] = std::minmax_element(flat_rows.begin(), flat_rows.end());
  EXPECT_LT(*hi - *lo, 3.0) << "the flat series stays on one row";

  // Rising: rows go up (decrease) from left to right, by about the same step per unit of x.
  double previous = std::numeric_limits<double>::infinity();
  for (double x = 0.5; x < 7.0; x += 1.0) {  // x > 7: under the legend
    const double row = mean_row(img, col_at(x), 0, kH, is_colour(0));
    ASSERT_FALSE(std::isnan(row)) << "rising series drawn at x = " << x;
    EXPECT_LT(row, previous - 5.0) << "rising series higher at x = " << x;
    previous = row;
  }
  // y = x crosses y = 2 at x = 2: below the flat line at x = 1, above it at x = 3, and (at x = 2
  // the flat line, drawn later, covers it) the straight line through both meets it there.
  const double flat_row = flat_rows.front();
  const double row1 = mean_row(img, col_at(1.0), 0, kH, is_colour(0));
  const double row3 = mean_row(img, col_at(3.0), 0, kH, is_colour(0));
  EXPECT_GT(row1, flat_row + 10.0);
  EXPECT_LT(row3, flat_row - 10.0);
  EXPECT_NEAR((row1 + row3) / 2.0, flat_row, 4.0);
}

TEST_F(LinePlotTest, ErrorBarsSpanPlusMinusOneStandardErrorWhereGiven) {
  // A flat series at y = 2 with a bar of ± 1 at x = 5 only, and a second flat series at y = 0
  // without bars, so the y axis spans about 0..3 and one y unit is a known number of rows.
  LinePlot p;
  p.title = "Error bars";
  p.x_label = "x (s)";
  p.y_label = "y (m/s²)";
  PlotSeries barred{"barred", range(11), std::vector<double>(11, 2.0)};
  barred.y_se.assign(11, kNaN);
  barred.y_se[5] = 1.0;
  PlotSeries floor{"floor", range(11), std::vector<double>(11, 0.0)};
  p.series = {barred, floor};
  const fs::path file = dir_ / "bars.png";
  write_png(p, file, kW, kH);
  const Image img = read_png(file);

  const Region plot_rows{0, kH / 5, kW, kH};
  const auto cols = columns_with(img, plot_rows, is_colour(1));
  ASSERT_GT(cols.size(), static_cast<std::size_t>(kW / 2));
  const int left = cols.front();
  const int right = cols.back();
  auto col_at = [&](double x) { return left + static_cast<int>(std::lround((right - left) * x / 10.0)); };
  // Rows per y unit, from the two flat lines (y = 2 and y = 0) away from the bar.
  const double row_y2 = mean_row(img, col_at(2.5), plot_rows.row0, kH, is_colour(0));
  const double row_y0 = mean_row(img, col_at(2.5), plot_rows.row0, kH, is_colour(1));
  ASSERT_FALSE(std::isnan(row_y2));
  ASSERT_FALSE(std::isnan(row_y0));
  const double rows_per_unit = (row_y0 - row_y2) / 2.0;
  ASSERT_GT(rows_per_unit, 50.0);

  auto extent = [&](int centre) {  // rows covered by series 0's colour within ±2 columns
    int top = kH;
    int bottom = -1;
    for (int col = centre - 2; col <= centre + 2; ++col) {
      for (int row = 0; row < kH; ++row) {  // the legend is at the right, away from these columns
        if (is_colour(0)(img.at(col, row))) {
          top = std::min(top, row);
          bottom = std::max(bottom, row);
        }
      }
    }
    return bottom - top;
  };
  // At x = 5 the bar reaches 1 unit above and below the line (2 units, less antialiasing at its
  // ends); where no standard error is given only the line's width is drawn.
  EXPECT_NEAR(extent(col_at(5.0)), 2.0 * rows_per_unit, 6.0);
  EXPECT_LT(extent(col_at(3.5)), 8);
  EXPECT_LT(extent(col_at(6.5)), 8);
}

TEST_F(LinePlotTest, RefusesStandardErrorsThatDoNotMatchThePoints) {
  LinePlot p = rising_and_flat();
  p.series[0].y_se = {0.1, 0.2};
  const fs::path file = dir_ / "bad-se.png";
  try {
    write_png(p, file, kW, kH);
    FAIL() << "expected a PlotError";
  } catch (const PlotError& e) {
    EXPECT_NE(std::string(e.what()).find("'rising') has 11 y values but 2 standard errors"), std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(file));
}

TEST_F(LinePlotTest, TitleAndAxisLabelsAreDrawnInTheirBands) {
  LinePlot with = rising_and_flat();
  LinePlot without = with;
  without.title.clear();
  without.x_label.clear();
  without.y_label.clear();
  write_png(with, dir_ / "with.png", kW, kH);
  write_png(without, dir_ / "without.png", kW, kH);
  const Image a = read_png(dir_ / "with.png");
  const Image b = read_png(dir_ / "without.png");

  const Region title{kW / 4, 0, 3 * kW / 4, kH / 14};      // centred above the chart
  const Region x_title{kW / 4, kH - kH / 20, 3 * kW / 4, kH};  // below the tick labels
  const Region y_title{0, kH / 4, kW / 32, 3 * kH / 4};    // left of the tick labels
  EXPECT_GT(count_in(a, title, dark), 40) << "title text";
  EXPECT_GT(count_in(a, x_title, dark), 20) << "x axis title text";
  EXPECT_GT(count_in(a, y_title, dark), 20) << "y axis title text";
  // The same bands hold no text when the strings are empty: the checks above see the labels.
  EXPECT_EQ(count_in(b, title, dark), 0);
  EXPECT_EQ(count_in(b, x_title, dark), 0);
  EXPECT_EQ(count_in(b, y_title, dark), 0);
}

TEST_F(LinePlotTest, LegendShowsEverySeriesColourIncludingOneWithNothingToDraw) {
  // Falling lines leave the top-right corner, where the legend is, free of data.
  LinePlot p;
  p.title = "Legend";
  p.x_label = "x";
  p.y_label = "y";
  std::vector<double> falling;
  for (double x : range(11)) falling.push_back(10.0 - x);
  std::vector<double> lower;
  for (double x : range(11)) lower.push_back(7.0 - x);
  p.series = {{"first", range(11), falling},
              {"second", range(11), lower},
              {"unobservable", range(11), std::vector<double>(11, kNaN)}};
  const fs::path file = dir_ / "legend.png";
  write_png(p, file, kW, kH);
  const Image img = read_png(file);

  const Region corner{kW / 2, 0, kW, kH / 4};  // the legend box; the data stay below it
  for (std::size_t s = 0; s < 2; ++s) {
    // A legend entry is a short horizontal stroke of the series' colour beside its label.
    EXPECT_GE(longest_row_run(img, corner, is_colour(s)), 10) << "legend stroke of series " << s;
  }
  // An empty series' entry is its marker alone (a filled 8 px circle).
  EXPECT_GE(count_in(img, corner, is_colour(2)), 20) << "legend marker of the empty series";
  EXPECT_GT(count_in(img, corner, dark), 50) << "legend labels";
  // The all-NaN series is in the legend only: no pixel of its colour below the legend.
  EXPECT_EQ(count_in(img, Region{0, kH / 4, kW, kH}, is_colour(2)), 0);
  EXPECT_EQ(count_in(img, Region{0, 0, kW / 2, kH}, is_colour(2)), 0);
}

TEST_F(LinePlotTest, NonFiniteValuesBreakTheLineInsteadOfBeingDrawn) {
  LinePlot p = rising_and_flat();
  p.series.resize(1);
  p.series[0].y = std::vector<double>(11, 5.0);
  p.series[0].y[4] = kNaN;
  p.series[0].y[5] = std::numeric_limits<double>::infinity();
  p.series[0].y[6] = kNaN;
  p.series.push_back({"reference", range(11), std::vector<double>(11, 1.0)});
  // One point at the top left lifts the y range, so the legend (top right) covers no line.
  p.series.push_back({"range", {0.0}, {10.0}});
  const fs::path file = dir_ / "gap.png";
  write_png(p, file, kW, kH);
  const Image img = read_png(file);

  const Region plot_rows{0, kH / 5, kW, kH};
  const auto ref_cols = columns_with(img, plot_rows, is_colour(1));
  ASSERT_FALSE(ref_cols.empty());
  const int left = ref_cols.front();
  const int right = ref_cols.back();
  auto col_at = [&](double x) {
    return left + static_cast<int>(std::lround((right - left) * x / 10.0));
  };
  auto drawn_at = [&](double x) {
    return count_in(img, Region{col_at(x), plot_rows.row0, col_at(x) + 1, kH}, is_colour(0)) > 0;
  };
  EXPECT_TRUE(drawn_at(1.5));
  EXPECT_TRUE(drawn_at(3.0));
  EXPECT_FALSE(drawn_at(4.5)) << "no line from x = 3 to x = 7 across the NaN/inf points";
  EXPECT_FALSE(drawn_at(5.0));
  EXPECT_FALSE(drawn_at(5.5));
  EXPECT_TRUE(drawn_at(7.0));
  EXPECT_TRUE(drawn_at(8.5));
}

TEST_F(LinePlotTest, LogAxesSkipZeroAndNegativeValues) {
  LinePlot p;
  p.title = "Error variance against the spread of R's diagonal";
  p.x_label = "spread of diag R (max/min)";
  p.y_label = "error variance ((m/s²)²)";
  p.log_x = true;
  p.log_y = true;
  p.series = {{"least squares", {0.0, 1.0, 10.0, 100.0, 1000.0}, {1e-4, 2e-4, -1.0, 8e-4, 1.6e-3}},
              {"bayesian", {1.0, 10.0, 100.0, 1000.0}, {1e-4, 1.5e-4, 0.0, 9e-4}}};
  const fs::path file = dir_ / "log.png";
  write_png(p, file, kW, kH);
  const Image img = read_png(file);
  EXPECT_GT(count_in(img, Region{0, kH / 5, kW, kH}, is_colour(0)), 50);
  EXPECT_GT(count_in(img, Region{0, kH / 5, kW, kH}, is_colour(1)), 50);

  LinePlot nothing = p;
  nothing.series = {{"zeros", {1.0, 2.0}, {0.0, -1.0}}};
  EXPECT_THROW(write_png(nothing, dir_ / "nothing.png", kW, kH), PlotError);
  EXPECT_FALSE(fs::exists(dir_ / "nothing.png"));
}

/// Runs write_png and returns the PlotError's message ("" if none was thrown).
std::string error_of(const LinePlot& p, const fs::path& file, int w = kW, int h = kH) {
  try {
    write_png(p, file, w, h);
  } catch (const PlotError& e) {
    return e.what();
  }
  return {};
}

TEST_F(LinePlotTest, RefusesBadInputNamingTheFile) {
  const fs::path file = dir_ / "bad.png";
  LinePlot mismatch = rising_and_flat();
  mismatch.series[1].y.pop_back();
  std::string msg = error_of(mismatch, file);
  EXPECT_NE(msg.find(file.string()), std::string::npos) << msg;
  EXPECT_NE(msg.find("series 1 ('flat')"), std::string::npos) << msg;
  EXPECT_NE(msg.find("11 x values but 10 y values"), std::string::npos) << msg;

  msg = error_of(LinePlot{}, file);
  EXPECT_NE(msg.find(file.string()), std::string::npos) << msg;
  EXPECT_NE(msg.find("no series"), std::string::npos) << msg;

  for (auto [w, h] : {std::pair{0, 100}, std::pair{100, -1}, std::pair{100000, 100}}) {
    msg = error_of(rising_and_flat(), file, w, h);
    EXPECT_NE(msg.find(file.string()), std::string::npos) << msg;
    EXPECT_NE(msg.find("outside 1.."), std::string::npos) << msg;
  }
  EXPECT_TRUE(names_in(dir_).empty()) << "nothing written";
}

TEST_F(LinePlotTest, RefusesAMissingOrNonDirectoryParent) {
  const fs::path missing = dir_ / "no-such-dir" / "plot.png";
  std::string msg = error_of(rising_and_flat(), missing);
  EXPECT_NE(msg.find(missing.string()), std::string::npos) << msg;
  EXPECT_NE(msg.find("does not exist"), std::string::npos) << msg;

  std::ofstream(dir_ / "file.txt") << "x";
  const fs::path under_file = dir_ / "file.txt" / "plot.png";
  msg = error_of(rising_and_flat(), under_file);
  EXPECT_NE(msg.find(under_file.string()), std::string::npos) << msg;
  EXPECT_NE(msg.find("not a directory"), std::string::npos) << msg;
}

TEST_F(LinePlotTest, RefusesAnUnwritableDirectory) {
  if (::geteuid() == 0) {
    GTEST_SKIP() << "skipped: running as root, which may write to a read-only directory";
  }
  const fs::path ro = dir_ / "read-only";
  fs::create_directory(ro);
  fs::permissions(ro, fs::perms::owner_read | fs::perms::owner_exec);
  const std::string msg = error_of(rising_and_flat(), ro / "plot.png");
  EXPECT_NE(msg.find((ro / "plot.png").string()), std::string::npos) << msg;
  EXPECT_NE(msg.find("Permission denied"), std::string::npos) << msg;
}

TEST_F(LinePlotTest, AFailedWriteLeavesNoPartialFileAndKeepsThePreviousImage) {
  // Rendering succeeds, then the final rename fails (the target is a non-empty directory).
  const fs::path blocked = dir_ / "blocked.png";
  fs::create_directories(blocked / "inside");
  const std::string msg = error_of(rising_and_flat(), blocked);
  EXPECT_NE(msg.find(blocked.string()), std::string::npos) << msg;
  EXPECT_EQ(names_in(dir_), std::vector<std::string>{"blocked.png"}) << "no temporary file left";

  // A good image survives a later failed attempt unchanged.
  const fs::path file = dir_ / "keep.png";
  write_png(rising_and_flat(), file, kW, kH);
  const std::string before = slurp(file);
  LinePlot bad = rising_and_flat();
  bad.series[0].x.pop_back();
  EXPECT_THROW(write_png(bad, file, kW, kH), PlotError);
  EXPECT_EQ(slurp(file), before);
  EXPECT_EQ(names_in(dir_), (std::vector<std::string>{"blocked.png", "keep.png"}));
}

}  // namespace
