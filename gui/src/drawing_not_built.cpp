// redlab::gui in a build configured with REDLAB_WITH_GUI=OFF: no VTK and no X11, so nothing
// is drawn. Every call that would draw throws the error its header documents, with a message
// that says why and what to do; the reports and commands already catch those and carry on
// without their plots (app/report/report_plots.hpp).

#include "palette.hpp"
#include "redlab/gui/line_plot.hpp"
#include "redlab/gui/offscreen_display.hpp"

namespace redlab::gui {
namespace {

constexpr const char* kNotBuilt =
    "this redlab was built without drawing (REDLAB_WITH_GUI=OFF), so it writes no plots; "
    "rebuild with -DREDLAB_WITH_GUI=ON (it needs VTK: scripts/install-deps) to get them";

}  // namespace

Rgb series_colour(std::size_t index) noexcept { return kPalette[index % kPalette.size()]; }

void write_png(const LinePlot& /*plot*/, const std::filesystem::path& file, int /*width_px*/, int /*height_px*/) {
  throw PlotError("cannot write plot '" + file.string() + "': " + kNotBuilt);
}

OffscreenDisplay::OffscreenDisplay(Mode /*mode*/) { throw DisplayError(kNotBuilt); }
OffscreenDisplay::~OffscreenDisplay() = default;
bool OffscreenDisplay::usable(const std::string& /*display_name*/) { return false; }
bool OffscreenDisplay::current_display_usable() { return false; }

}  // namespace redlab::gui
