#include "redlab/gui/line_plot.hpp"

#include <dlfcn.h>
#include <fcntl.h>
#include <link.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <system_error>
#include <utility>
#include <vector>

#include <vtkAxis.h>
#include <vtkBrush.h>
#include <vtkChartLegend.h>
#include <vtkChartXY.h>
#include <vtkCommand.h>
#include <vtkContextScene.h>
#include <vtkContextView.h>
#include <vtkDoubleArray.h>
#include <vtkImageData.h>
#include <vtkNew.h>
#include <vtkPNGWriter.h>
#include <vtkPen.h>
#include <vtkPlot.h>
#include <vtkPlotPoints.h>
#include <vtkRenderWindow.h>
#include <vtkRenderer.h>
#include <vtkTable.h>
#include <vtkTextProperty.h>
#include <vtkUnsignedCharArray.h>
#include <vtkWindowToImageFilter.h>

#include "redlab/gui/offscreen_display.hpp"
#include "palette.hpp"

namespace redlab::gui {
namespace fs = std::filesystem;
namespace {

constexpr std::array<int, 4> kMarkers{vtkPlotPoints::CIRCLE, vtkPlotPoints::SQUARE,
                                      vtkPlotPoints::DIAMOND, vtkPlotPoints::CROSS};

// Sizes in points at VTK's 72 dpi, i.e. pixels: readable at the default 960 × 600.
constexpr int kTitleFontPx = 20;
constexpr int kAxisTitleFontPx = 16;
constexpr int kTickLabelFontPx = 14;
constexpr int kLegendFontPx = 14;
constexpr float kLineWidthPx = 2.5F;
constexpr float kMarkerSizePx = 8.0F;
// Space beside the hidden top and right axes: the title's line (vtkChartXY does not reserve it)
// and half of the last tick label, which is centred on the plot area's edge.
constexpr int kOpenSideBorderPx = 48;

std::string quoted(const fs::path& p) { return "'" + p.string() + "'"; }

[[noreturn]] void fail(const fs::path& file, const std::string& reason) {
  throw PlotError("cannot write plot " + quoted(file) + ": " + reason);
}

/// A contiguous run of drawable points of one series.
struct Run {
  std::vector<double> x, y;
};

/// Splits a series where a point cannot be drawn (non-finite, or ≤ 0 on a log axis).
std::vector<Run> drawable_runs(const PlotSeries& s, bool log_x, bool log_y) {
  std::vector<Run> runs;
  bool open = false;
  for (std::size_t i = 0; i < s.x.size(); ++i) {
    const double x = s.x[i];
    const double y = s.y[i];
    const bool ok =
        std::isfinite(x) && std::isfinite(y) && (!log_x || x > 0.0) && (!log_y || y > 0.0);
    if (!ok) {
      open = false;
      continue;
    }
    if (!open) runs.emplace_back();
    open = true;
    runs.back().x.push_back(x);
    runs.back().y.push_back(y);
  }
  return runs;
}

/// The error bars of a series: a two-point run from y − se to y + se at each drawable point
/// with a finite se > 0 (from y up only where y − se is not drawable on a log axis).
std::vector<Run> error_bar_runs(const PlotSeries& s, bool log_x, bool log_y) {
  std::vector<Run> bars;
  for (std::size_t i = 0; i < s.y_se.size(); ++i) {
    const double x = s.x[i];
    const double y = s.y[i];
    const double se = s.y_se[i];
    const bool drawable =
        std::isfinite(x) && std::isfinite(y) && (!log_x || x > 0.0) && (!log_y || y > 0.0);
    if (!drawable || !std::isfinite(se) || se <= 0.0) continue;
    const double low = (log_y && y - se <= 0.0) ? y : y - se;
    bars.push_back(Run{{x, x}, {low, y + se}});
  }
  return bars;
}

/// Collects VTK error events of the objects it observes, so they become a PlotError instead of
/// a line on stderr and a silently blank image.
class ErrorCollector : public vtkCommand {
 public:
  static ErrorCollector* New() { return new ErrorCollector; }
  void Execute(vtkObject* /*caller*/, unsigned long /*event*/, void* data) override {
    if (message.empty() && data != nullptr) message = static_cast<const char*>(data);
  }
  std::string message;
};

void style_text(vtkTextProperty* t, int size_px, bool bold) {
  t->SetFontFamilyToArial();  // VTK's embedded FreeType font: no fontconfig, same on every machine
  t->SetFontSize(size_px);
  t->SetBold(bold);
  t->SetColor(0.0, 0.0, 0.0);
}

void style_axis(vtkAxis* axis, const std::string& title, bool log) {
  axis->SetTitle(title);
  style_text(axis->GetTitleProperties(), kAxisTitleFontPx, false);
  style_text(axis->GetLabelProperties(), kTickLabelFontPx, false);
  axis->GetGridPen()->SetColor(220, 220, 220, 255);
  axis->GetPen()->SetColor(0, 0, 0, 255);
  axis->SetLogScale(log);
}

/// Range of an axis over the drawable points, padded by 5 % of its span on each side (in log10
/// units on a log axis) so that markers and lines on the extremes are not cut by the frame.
std::pair<double, double> padded_range(const std::vector<std::vector<Run>>& runs, bool use_x,
                                       bool log) {
  double lo = std::numeric_limits<double>::infinity();
  double hi = -lo;
  for (const auto& series : runs) {
    for (const auto& run : series) {
      for (double v : use_x ? run.x : run.y) {
        const double t = log ? std::log10(v) : v;
        lo = std::min(lo, t);
        hi = std::max(hi, t);
      }
    }
  }
  constexpr double kPadFraction = 0.05;
  if (hi - lo > 1e-12 * std::max(1.0, std::abs(hi))) {
    const double pad = kPadFraction * (hi - lo);
    lo -= pad;
    hi += pad;
  } else {  // a single value: centre it (one decade on a log axis)
    const double half = log ? 0.5 : std::max(0.5, 0.1 * std::abs(lo));
    lo -= half;
    hi += half;
  }
  return log ? std::pair{std::pow(10.0, lo), std::pow(10.0, hi)} : std::pair{lo, hi};
}

void set_range(vtkAxis* axis, std::pair<double, double> range) {
  axis->SetBehavior(vtkAxis::FIXED);
  axis->SetUnscaledRange(range.first, range.second);  // data units, log axis or not
}

/// Width of an error bar (pixels): thinner than the line, so the line stays readable.
constexpr float kErrorBarWidthPx = 2.0F;

/// One run as a line (with markers) of series `index`; `bar`: an error bar instead (thinner, no
/// markers, never in the legend).
void add_run(vtkChartXY& chart, const Run& run, const std::string& label, std::size_t index,
             bool in_legend, bool bar = false) {
  vtkNew<vtkTable> table;
  vtkNew<vtkDoubleArray> xs;
  xs->SetName("x");
  vtkNew<vtkDoubleArray> ys;
  ys->SetName("y");
  xs->SetNumberOfValues(static_cast<vtkIdType>(run.x.size()));
  ys->SetNumberOfValues(static_cast<vtkIdType>(run.y.size()));
  for (std::size_t i = 0; i < run.x.size(); ++i) {
    xs->SetValue(static_cast<vtkIdType>(i), run.x[i]);
    ys->SetValue(static_cast<vtkIdType>(i), run.y[i]);
  }
  table->AddColumn(xs);
  table->AddColumn(ys);

  // A run of one point (or the legend-only entry of an empty series) is a marker alone: a line
  // plot of fewer than two points makes VTK print an error on every frame.
  vtkPlot* line = chart.AddPlot(run.x.size() >= 2 ? vtkChart::LINE : vtkChart::POINTS);
  line->SetInputData(table, 0, 1);
  const Rgb c = series_colour(index);
  line->SetColor(c.r, c.g, c.b, 255);
  line->SetWidth(bar ? kErrorBarWidthPx : kLineWidthPx);
  line->SetLabel(label);
  line->SetLegendVisibility(in_legend && !bar);
  if (auto* points = vtkPlotPoints::SafeDownCast(line); bar && points != nullptr) {
    points->SetMarkerStyle(vtkPlotPoints::NONE);
  } else if (points != nullptr) {
    points->SetMarkerStyle(kMarkers[(index / kPalette.size()) % kMarkers.size()]);
    points->SetMarkerSize(kMarkerSizePx);
  }
}

/// Keeps Mesa's DRI driver (swrast_dri.so: llvmpipe) loaded for the rest of the process.
/// libGLX_mesa dlopens it for each GLX display connection and dlcloses it when VTK closes the
/// connection after every plot. That reloads the driver (and re-initialises its LLVM JIT) for
/// each plot. It also unmaps the driver's globals while heap blocks they point to are still
/// allocated, which LeakSanitizer reports as leaks from an "<unknown module>" in the
/// sanitizer build (a false positive: with the driver kept loaded there is no report).
/// dlopen(RTLD_NOLOAD | RTLD_NODELETE) marks the already-loaded driver as never unloaded.
void pin_dri_driver() {
  static bool pinned = false;
  if (pinned) return;
  dl_iterate_phdr(
      [](dl_phdr_info* info, std::size_t /*size*/, void* data) -> int {
        const std::string_view name = info->dlpi_name != nullptr ? info->dlpi_name : "";
        constexpr std::string_view kSuffix = "_dri.so";
        if (name.size() > kSuffix.size() && name.substr(name.size() - kSuffix.size()) == kSuffix &&
            ::dlopen(info->dlpi_name, RTLD_LAZY | RTLD_NOLOAD | RTLD_NODELETE) != nullptr) {
          *static_cast<bool*>(data) = true;
        }
        return 0;
      },
      &pinned);
}

/// Renders the chart and returns the PNG file's bytes.
std::vector<unsigned char> render_png(const LinePlot& plot,
                                      const std::vector<std::vector<Run>>& runs,
                                      const std::vector<std::vector<Run>>& bars,
                                      const fs::path& file, int width_px, int height_px) {
  vtkNew<ErrorCollector> errors;
  vtkNew<vtkContextView> view;
  vtkRenderWindow* window = view->GetRenderWindow();
  window->SetInteractor(nullptr);  // nothing to interact with; saves an X input connection
  window->SetOffScreenRendering(1);
  // Multisampling off: with it, Mesa's llvmpipe under VTK 9.1 leaves a second, clipped copy of
  // the x axis title below the real one at some sizes (seen at 800 × 500). The chart's own line
  // smoothing is enough, and the pixels stay identical from run to run.
  window->SetMultiSamples(0);
  window->SetSize(width_px, height_px);
  window->AddObserver(vtkCommand::ErrorEvent, errors);
  view->GetRenderer()->SetBackground(1.0, 1.0, 1.0);

  vtkNew<vtkChartXY> chart;
  view->GetScene()->AddItem(chart);
  chart->SetTitle(plot.title);
  chart->SetHiddenAxisBorder(kOpenSideBorderPx);
  style_text(chart->GetTitleProperties(), kTitleFontPx, true);
  style_axis(chart->GetAxis(vtkAxis::BOTTOM), plot.x_label, plot.log_x);
  style_axis(chart->GetAxis(vtkAxis::LEFT), plot.y_label, plot.log_y);

  for (std::size_t i = 0; i < plot.series.size(); ++i) {
    const auto& label = plot.series[i].label;
    if (runs[i].empty()) {
      // Keeps the legend entry, so a reader sees the series exists but had nothing to draw.
      add_run(*chart, Run{}, label + " (no drawable points)", i, true);
      continue;
    }
    for (std::size_t r = 0; r < runs[i].size(); ++r) add_run(*chart, runs[i][r], label, i, r == 0);
    for (const Run& b : bars[i]) add_run(*chart, b, label, i, false, true);
  }

  // The axes take in the bars' ends too, so no bar is cut by the frame.
  std::vector<std::vector<Run>> extent = runs;
  extent.insert(extent.end(), bars.begin(), bars.end());
  set_range(chart->GetAxis(vtkAxis::BOTTOM), padded_range(extent, true, plot.log_x));
  set_range(chart->GetAxis(vtkAxis::LEFT), padded_range(extent, false, plot.log_y));

  chart->SetShowLegend(true);
  vtkChartLegend* legend = chart->GetLegend();
  legend->SetLabelSize(kLegendFontPx);
  legend->SetHorizontalAlignment(vtkChartLegend::RIGHT);
  legend->SetVerticalAlignment(vtkChartLegend::TOP);
  legend->GetBrush()->SetColor(255, 255, 255, 230);
  legend->GetPen()->SetColor(128, 128, 128, 255);

  window->Render();  // the first frame computes the layout (borders from the labels' sizes)
  pin_dri_driver();   // loaded by now
  vtkNew<vtkWindowToImageFilter> grab;  // renders once more, with the layout settled
  grab->SetInput(window);
  grab->SetInputBufferTypeToRGB();
  grab->ReadFrontBufferOff();
  grab->AddObserver(vtkCommand::ErrorEvent, errors);
  grab->Update();

  vtkNew<vtkPNGWriter> writer;
  writer->WriteToMemoryOn();
  writer->SetInputConnection(grab->GetOutputPort());
  writer->AddText("Title", plot.title.c_str());
  writer->AddText("Software", "RedLab (redlab::gui)");
  writer->AddObserver(vtkCommand::ErrorEvent, errors);
  writer->Write();

  if (!errors->message.empty()) fail(file, "VTK could not render it: " + errors->message);
  int dims[3] = {0, 0, 0};
  grab->GetOutput()->GetDimensions(dims);
  if (dims[0] != width_px || dims[1] != height_px) {
    fail(file, "the renderer returned a " + std::to_string(dims[0]) + "×" +
                   std::to_string(dims[1]) + " image instead of " + std::to_string(width_px) +
                   "×" + std::to_string(height_px) + "; try a smaller size");
  }
  vtkUnsignedCharArray* bytes = writer->GetResult();
  if (bytes == nullptr || bytes->GetNumberOfValues() == 0) {
    fail(file, "VTK's PNG encoder produced no data");
  }
  const unsigned char* begin = bytes->GetPointer(0);
  return {begin, begin + bytes->GetNumberOfValues()};
}

/// A temporary file next to the target, removed unless committed by rename.
class TempFile {
 public:
  TempFile(const fs::path& target) : target_(target) {
    static std::atomic<unsigned> counter{0};
    fs::path dir = target.parent_path().empty() ? fs::path(".") : target.parent_path();
    for (int attempt = 0; attempt < 100; ++attempt) {
      path_ = dir / ("." + target.filename().string() + ".tmp-" + std::to_string(::getpid()) +
                     "-" + std::to_string(counter++));
      fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
      if (fd_ >= 0 || errno != EEXIST) break;
    }
    if (fd_ < 0) {
      const int err = errno;
      fail(target, "cannot create a file in " + quoted(dir) + " (" + std::strerror(err) +
                       "); choose a directory you can write to");
    }
  }
  ~TempFile() {
    if (fd_ >= 0) ::close(fd_);
    if (!committed_) ::unlink(path_.c_str());
  }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;

  void write_and_commit(const std::vector<unsigned char>& data) {
    std::size_t done = 0;
    while (done < data.size()) {
      const ssize_t n = ::write(fd_, data.data() + done, data.size() - done);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) fail_errno("cannot write " + quoted(path_));
      done += static_cast<std::size_t>(n);
    }
    if (::fsync(fd_) != 0) fail_errno("cannot flush " + quoted(path_));
    const int fd = fd_;
    fd_ = -1;
    if (::close(fd) != 0) fail_errno("cannot close " + quoted(path_));
    if (::rename(path_.c_str(), target_.c_str()) != 0) {
      fail_errno("cannot replace it with the finished image");
    }
    committed_ = true;
  }

 private:
  [[noreturn]] void fail_errno(const std::string& what) {
    const int err = errno;
    fail(target_, what + " (" + std::strerror(err) + "); check the disk space and the path");
  }

  fs::path target_;
  fs::path path_;
  int fd_{-1};
  bool committed_{false};
};

}  // namespace

Rgb series_colour(std::size_t index) noexcept { return kPalette[index % kPalette.size()]; }

void write_png(const LinePlot& plot, const fs::path& file, int width_px, int height_px) {
  if (file.empty() || !file.has_filename()) {
    fail(file, "no file name given; pass a path such as 'report/variance.png'");
  }
  if (width_px < 1 || height_px < 1 || width_px > kMaxPlotSidePx || height_px > kMaxPlotSidePx) {
    fail(file, "size " + std::to_string(width_px) + "×" + std::to_string(height_px) +
                   " px is outside 1.." + std::to_string(kMaxPlotSidePx) + "; pass a sensible size");
  }
  if (plot.series.empty()) fail(file, "the plot has no series; add at least one PlotSeries");
  std::vector<std::vector<Run>> runs;
  std::vector<std::vector<Run>> bars;
  bool anything = false;
  for (std::size_t i = 0; i < plot.series.size(); ++i) {
    const auto& s = plot.series[i];
    if (s.x.size() != s.y.size()) {
      fail(file, "series " + std::to_string(i) + " ('" + s.label + "') has " +
                     std::to_string(s.x.size()) + " x values but " + std::to_string(s.y.size()) +
                     " y values; give every point one x and one y");
    }
    if (!s.y_se.empty() && s.y_se.size() != s.y.size()) {
      fail(file, "series " + std::to_string(i) + " ('" + s.label + "') has " +
                     std::to_string(s.y.size()) + " y values but " + std::to_string(s.y_se.size()) +
                     " standard errors; give one per point, or none");
    }
    runs.push_back(drawable_runs(s, plot.log_x, plot.log_y));
    bars.push_back(error_bar_runs(s, plot.log_x, plot.log_y));
    anything = anything || !runs.back().empty();
  }
  if (!anything) {
    fail(file, std::string("no series has a drawable point (every point is non-finite") +
                   (plot.log_x || plot.log_y ? ", or ≤ 0 on a log axis" : "") +
                   "); check the data, or turn the log scale off");
  }
  const fs::path dir = file.parent_path().empty() ? fs::path(".") : file.parent_path();
  std::error_code ec;
  const auto status = fs::status(dir, ec);
  if (!fs::exists(status)) {
    fail(file, "directory " + quoted(dir) + " does not exist; create it first");
  }
  if (!fs::is_directory(status)) fail(file, quoted(dir) + " is not a directory");

  TempFile temp(file);  // before rendering: an unwritable directory fails fast
  std::optional<OffscreenDisplay> display;
  if (!OffscreenDisplay::current_display_usable()) display.emplace();
  temp.write_and_commit(render_png(plot, runs, bars, file, width_px, height_px));
}

}  // namespace redlab::gui
