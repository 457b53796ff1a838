#pragma once
/// Line plots written to PNG files, for study reports (`redlab study` writes Markdown with these).
///
/// What it promises:
/// - `write_png` renders offscreen with VTK's charts (Mesa's software OpenGL under an X server)
///   and either writes the whole PNG or leaves the target untouched: the image goes to a
///   temporary file in the target's directory, which is renamed over the target only when
///   complete. On any failure it throws PlotError and removes the temporary file.
/// - It works with or without DISPLAY: when there is no usable local X display it starts a
///   private Xvfb for the call (see offscreen_display.hpp). A caller writing many plots creates
///   one `OffscreenDisplay` for the whole run instead, so every plot shares one server.
/// - Points that cannot be drawn are skipped and the line is broken there, never joined across
///   the gap: non-finite x or y (an estimator not observable at that point), and on a log-scale
///   axis values ≤ 0. A series with no drawable point keeps its legend entry, labelled
///   "(no drawable points)".
/// - Series colours come from a fixed colour-blind-safe palette (Okabe–Ito), by series index:
///   the same plot always gets the same colours. After eight series the colours repeat with a
///   different marker shape.
///
/// Threading: VTK's rendering and the process environment (DISPLAY) are process-wide; call
/// `write_png` from one thread at a time. No VTK type appears in this header.

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

namespace redlab::gui {

/// A plot that cannot be written. what() names the file, says what is wrong and what to do.
class PlotError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// One line of a plot (with a marker at each point), listed in the legend under `label`.
struct PlotSeries {
  std::string label;
  std::vector<double> x;  ///< in the units of LinePlot::x_label; same length as y
  std::vector<double> y;  ///< in the units of LinePlot::y_label; NaN/inf: a gap in the line
  /// ± one standard error of each y, drawn as a vertical bar through the point (same units as
  /// y, same length as y). Empty: no bars. A NaN or a value ≤ 0 draws no bar for that point;
  /// on a log axis a bar reaching down to 0 or below is drawn from the point up only.
  std::vector<double> y_se{};
};

struct LinePlot {
  std::string title;    ///< e.g. "Error variance against the spread of R's diagonal"
  std::string x_label;  ///< with units, e.g. "spread of diag R (max/min)"
  std::string y_label;  ///< with units, e.g. "error variance ((m/s²)²)"
  bool log_x{false};    ///< log10 x axis; points with x ≤ 0 are skipped
  bool log_y{false};    ///< log10 y axis; points with y ≤ 0 are skipped
  std::vector<PlotSeries> series;  ///< one line per series, in the legend in this order
};

/// An 8-bit sRGB colour.
struct Rgb {
  std::uint8_t r{0}, g{0}, b{0};
  friend bool operator==(const Rgb&, const Rgb&) = default;
};

/// The colour of series `index` (Okabe–Ito: blue, vermillion, bluish green, reddish purple,
/// orange, sky blue, yellow, black; then again from the start).
Rgb series_colour(std::size_t index) noexcept;

/// Largest accepted width or height (pixels).
inline constexpr int kMaxPlotSidePx = 8192;

/// Renders `plot` offscreen and writes it as an RGB PNG of width_px × height_px to `file`,
/// replacing an existing file atomically (the directory must exist and be writable).
/// Throws PlotError naming `file` and the reason: no series, a series whose x and y sizes
/// differ (or whose y_se is neither empty nor of y's size), no drawable point in any series, a size outside 1..kMaxPlotSidePx, a directory that
/// does not exist or cannot be written, or a rendering failure. Throws DisplayError
/// (offscreen_display.hpp) when no X display is usable and Xvfb cannot be started.
void write_png(const LinePlot& plot, const std::filesystem::path& file, int width_px = 960,
               int height_px = 600);

}  // namespace redlab::gui
