#include "report/report_plots.hpp"

#include <exception>

#include "redlab/gui/offscreen_display.hpp"

namespace redlab::app {

std::string render_report_figures(const std::vector<ReportFigure>& figures, const std::filesystem::path& dir,
                                  std::vector<std::filesystem::path>& written) {
  if (figures.empty()) return {};
  try {
    const gui::OffscreenDisplay display;  // one X server for all plots (a private Xvfb if needed)
    for (const ReportFigure& f : figures) {
      gui::write_png(f.plot, dir / f.file);
      written.push_back(dir / f.file);
    }
  } catch (const std::exception& e) {
    return e.what();
  }
  return {};
}

std::string report_figures_markdown(const std::vector<ReportFigure>& figures, const std::string& failure) {
  if (!failure.empty()) return "**The plots could not be rendered:** " + failure + "\n\n";
  std::string md;
  for (const ReportFigure& f : figures) md += "![" + f.plot.title + "](" + f.file + ")\n\n" + f.caption + "\n\n";
  return md;
}

}  // namespace redlab::app
