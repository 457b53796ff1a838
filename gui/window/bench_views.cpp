#include "window/bench_views.hpp"

#include "window/chart_view.hpp"
#include "window/panels/connection_panel.hpp"
#include "window/panels/estimators_panel.hpp"
#include "window/panels/fault_injection_panel.hpp"
#include "window/panels/fdi_panel.hpp"
#include "window/panels/recording_panel.hpp"
#include "window/panels/table_panel.hpp"
#include "window/wizard/calibration_pages.hpp"

namespace redlab::gui {

void add_bench_views(BenchWindow& window, rig::Session& session, CommandPort& port,
                     const BenchViewsOptions& options) {
  if (options.charts) {
    auto* charts = new ChartView(session);
    charts->setObjectName("chart_view");
    QObject::connect(&window, &BenchWindow::style_changed, charts, &ChartView::set_style);
    charts->set_style(window.style());
    window.add_view(charts, charts, ViewPlace::kBelow, "Charts");
  }
  if (options.wizard && !options.replay) {
    auto* pages = new CalibrationPages(session, wizard_bench(session));
    pages->setObjectName("calibration_pages");
    window.add_view(nullptr, pages, ViewPlace::kBelow, "Calibration");
  }
  auto* connection = new ConnectionPanel(port, describe_rig(session));
  window.add_view(connection, connection, ViewPlace::kSide, "Connection");
  auto* table = new TablePanel(port);
  window.add_view(table, table, ViewPlace::kSide,
                  options.replay ? "Tilt table (as recorded; takes no commands)" : "Tilt table");
  auto* est = new EstimatorsPanel(window.selection());
  window.add_view(est, est, ViewPlace::kSide, "Estimators");
  auto* fdi = new FdiPanel(port, session.block(), session.config().pipeline.bank.fdi.p_fa);
  window.add_view(fdi, fdi, ViewPlace::kSide, "Fault detection");
  if (options.replay) return;
  auto* faults = new FaultInjectionPanel(port, session.block(), session.simulated());
  window.add_view(faults, faults, ViewPlace::kSide, session.simulated() ? "Fault injection (simulated rig)"
                                                                        : "Fault injection (software, real rig)");
  auto* recording = new RecordingPanel(session, options.recording);
  window.add_view(recording, recording, ViewPlace::kSide, "Recording");
}

}  // namespace redlab::gui
