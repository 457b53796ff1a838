// The window's frame rate and sample-to-screen latency (issue 11, "It never freezes"): a real
// Session of the in-process simulated rig at 2 kHz on 8 channels (n4-octa), all six estimators
// and the truth shown, the 3D view (SceneView) above the live charts (ChartView) in one
// 1280 × 900 window under a private Xvfb (Mesa's software rendering):
//   BM_WindowChartsHidden  baseline: the same scene with the charts hidden (their trace tap is
//                          still drained and decimated every frame; nothing of theirs is drawn).
//   BM_WindowCharts        the charts shown: every frame redraws all 37 series of 10 s decimated
//                          to 400 time buckets, and renders.
// A frame is what the window's timer does: the newest snapshot and the new events, show_frame()
// on both views (each renders its VTK window), Qt's events processed, then the GL work waited
// for. Frames run back to back, so fps is what the window could draw at most. Latency is, at the
// moment a frame has finished rendering, now − the host time (CLOCK_MONOTONIC) of the newest set
// the charts drew: the pipeline's processing, the wait in the trace tap until the frame, and the
// drawing. Counters: fps, latency_median_ms, latency_p99_ms, points (drawn per frame), and at the
// end the charts' fps over the baseline's. The charts' 10 s window is filled before measuring.
// Targets: ≥ 30 fps and ≤ 50 ms latency with the charts shown.
//
// Measured on the 2-core build machine (other helpers' builds running), 2026-12-17: see the
// closing note of issue 11.

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>

#include <QApplication>
#include <QSplitter>
#include <QSurfaceFormat>
#include <QVTKOpenGLNativeWidget.h>
#include <vtkGenericOpenGLRenderWindow.h>
#include <vtkOpenGLRenderWindow.h>

#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/table_link.hpp"
#include "window/chart_view.hpp"
#include "window/frame_view.hpp"
#include "window/scene_view.hpp"

namespace {

using namespace redlab;
using namespace std::chrono_literals;

/// The window of the benchmarks, built once and shared (the charts' window is filled once).
struct WindowBenchScene {
  WindowBenchScene() {
    rig::SimBenchOptions o;
    o.block = "n4-octa";
    o.rate_Hz = 2000.0;
    o.seed = 5;
    session = std::make_unique<rig::Session>(rig::simulated_session_config(o));
    splitter = std::make_unique<QSplitter>(Qt::Vertical);
    scene = new gui::SceneView(session->block(), session->config().table.R_BtoT, splitter.get());
    charts = new gui::ChartView(*session, splitter.get());
    splitter->addWidget(scene);
    splitter->addWidget(charts);
    splitter->resize(1280, 900);
    splitter->setSizes({400, 500});
    splitter->show();
    selection.shown.fill(true);
    selection.truth = true;
    const rig::Transition t = session->start();
    if (!t.ok()) std::fprintf(stderr, "bench_window: the session did not start: %s\n", t.message.c_str());
    // Fill the charts' 10 s window (and let the table home and the truth arrive).
    while (session->now_s() < gui::ChartView::kWindow_s + 0.5) frame();
  }
  ~WindowBenchScene() {
    splitter.reset();
    session->stop();
  }

  void frame() {
    const auto t0 = std::chrono::steady_clock::now();
    session->snapshot(snapshot);
    events.clear();
    last_event = session->events_since(last_event, events);
    const gui::Frame f{snapshot, events, selection};
    scene->show_frame(f);
    const auto t1 = std::chrono::steady_clock::now();
    charts->show_frame(f);
    const auto t2 = std::chrono::steady_clock::now();
    QApplication::processEvents();
    const auto t3 = std::chrono::steady_clock::now();
    // The frame is done when the GL work is: Mesa renders on the CPU, asynchronously to the calls.
    charts->vtk_widget()->renderWindow()->WaitForCompletion();
    scene->renderWindow()->WaitForCompletion();
    const auto t4 = std::chrono::steady_clock::now();
    const auto ms = [](auto a, auto b) { return std::chrono::duration<double, std::milli>(b - a).count(); };
    scene_ms += ms(t0, t1);
    charts_ms += ms(t1, t2);
    qt_ms += ms(t2, t3);
    wait_ms += ms(t3, t4);
  }
  void reset_times() { scene_ms = charts_ms = qt_ms = wait_ms = 0.0; }
  /// Milliseconds spent in each part of the frames since reset_times().
  double scene_ms{0.0};
  double charts_ms{0.0};
  double qt_ms{0.0};
  double wait_ms{0.0};

  std::unique_ptr<rig::Session> session;
  std::unique_ptr<QSplitter> splitter;
  gui::SceneView* scene{nullptr};
  gui::ChartView* charts{nullptr};
  gui::ViewSelection selection{};
  rig::SessionSnapshot snapshot{};
  std::vector<rig::SessionEvent> events;
  std::uint64_t last_event{0};
};

/// Made by the first benchmark, destroyed in main() before the QApplication and the display.
std::unique_ptr<WindowBenchScene> g_window_bench_scene;

WindowBenchScene& window_bench_scene() {
  if (!g_window_bench_scene) g_window_bench_scene = std::make_unique<WindowBenchScene>();
  return *g_window_bench_scene;
}

double g_fps_hidden = 0.0;
double g_fps_charts = 0.0;
double g_latency_median_ms = 0.0;
double g_latency_p99_ms = 0.0;

double window_bench_quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

void run_frames(benchmark::State& state, bool charts_shown) {
  WindowBenchScene& w = window_bench_scene();
  w.charts->setVisible(charts_shown);
  w.frame();
  std::vector<double> latency_ms;
  latency_ms.reserve(4096);
  double points = 0.0;
  w.reset_times();
  const auto start = std::chrono::steady_clock::now();
  for (auto _ : state) {
    w.frame();
    if (charts_shown) {
      latency_ms.push_back(static_cast<double>(rig::monotonic_now_ns() - w.charts->drawn_host_time_ns()) * 1e-6);
      points += static_cast<double>(w.charts->drawn_points());
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double fps = static_cast<double>(state.iterations()) / seconds;
  state.counters["fps"] = fps;
  state.counters["dropped"] = static_cast<double>(w.charts->trace_dropped());
  const double frames = static_cast<double>(std::max<benchmark::IterationCount>(state.iterations(), 1));
  state.counters["scene_ms"] = w.scene_ms / frames;
  state.counters["charts_ms"] = w.charts_ms / frames;
  state.counters["qt_ms"] = w.qt_ms / frames;
  state.counters["gl_wait_ms"] = w.wait_ms / frames;
  if (charts_shown) {
    g_fps_charts = fps;
    g_latency_median_ms = window_bench_quantile(latency_ms, 0.5);
    g_latency_p99_ms = window_bench_quantile(latency_ms, 0.99);
    state.counters["latency_median_ms"] = g_latency_median_ms;
    state.counters["latency_p99_ms"] = g_latency_p99_ms;
    state.counters["points"] = points / static_cast<double>(std::max<benchmark::IterationCount>(state.iterations(), 1));
  } else {
    g_fps_hidden = fps;
  }
}

void BM_WindowChartsHidden(benchmark::State& state) { run_frames(state, false); }
void BM_WindowCharts(benchmark::State& state) { run_frames(state, true); }

BENCHMARK(BM_WindowChartsHidden)->Iterations(150)->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_WindowCharts)->Iterations(150)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace

int main(int argc, char** argv) {
  // Always a private Xvfb: the figures are Xvfb's software rendering whatever display the user has.
  const redlab::gui::OffscreenDisplay display(redlab::gui::OffscreenDisplay::Mode::kAlways);
  if (std::getenv("REDLAB_BENCH_MSAA") == nullptr) vtkOpenGLRenderWindow::SetGlobalMaximumNumberOfMultiSamples(0);
  QSurfaceFormat::setDefaultFormat(QVTKOpenGLNativeWidget::defaultFormat());
  QApplication app(argc, argv);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  // The scene (its Session and widgets) goes before the QApplication and the display.
  g_window_bench_scene.reset();
  if (g_fps_hidden > 0.0 && g_fps_charts > 0.0) {
    std::printf("window: %.1f fps with the charts, %.1f fps hidden (ratio %.2f); latency median %.1f ms, p99 %.1f ms\n",
                g_fps_charts, g_fps_hidden, g_fps_charts / g_fps_hidden, g_latency_median_ms, g_latency_p99_ms);
  }
  return 0;
}
