#pragma once
/// The plots of a report: each a PNG file with a caption, rendered offscreen with VTK
/// (redlab/gui/line_plot.hpp) under one X display for the whole report, and their Markdown. Shared
/// by the study's report and the session report, so that the two pages show plots the same way.

#include <filesystem>
#include <string>
#include <vector>

#include "redlab/gui/line_plot.hpp"

namespace redlab::app {

/// One plot of a report.
struct ReportFigure {
  std::string file;     ///< file name inside the report's directory, e.g. "variance.png"
  gui::LinePlot plot;
  std::string caption;  ///< one or two sentences under the image
};

/// Writes every figure into `dir` (one OffscreenDisplay for all) and appends each file written to
/// `written`. Returns "" when all were written, else why the plots stopped (the PlotError or
/// DisplayError text): a report without plots is still a report, so this never throws.
std::string render_report_figures(const std::vector<ReportFigure>& figures, const std::filesystem::path& dir,
                                  std::vector<std::filesystem::path>& written);

/// The figures as Markdown: each image with its title and caption, or, when `failure` is not
/// empty, one line saying the plots could not be rendered and why.
std::string report_figures_markdown(const std::vector<ReportFigure>& figures, const std::string& failure);

}  // namespace redlab::app
