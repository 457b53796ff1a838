#pragma once
// The window's live charts (VTK charts in one QVTKOpenGLNativeWidget, six stacked in a
// vtkChartMatrix of two columns): on the left the specific force's x, y and z components in block
// axes (m/s²) of each shown estimator and the table's truth; on the right each shown estimator's
// error against the truth as the norm ‖f̂ − f_true‖ (m/s²), the parity statistic ‖p‖² against its
// threshold on a log axis with the detector's alarms (amber dots where an alarm is raised) and
// isolations (red crosses), and the raw channels' readings y (m/s²). The time axis is the
// session clock (s), the last kWindow_s seconds.
//
// Data: every processed set, from the view's own trace tap (rig/trace_tap.hpp), drained at each
// frame into a ChartDecimator (min/max per time bucket: at most 2 points per bucket per series,
// spikes kept). The table's truth of a live set is known only after the next poll (≤ 50 ms), so
// sets without it wait in a small ring and get it from Session::truth_at() at a later frame.
// Pause freezes what is drawn while the tap is still drained into the decimator (nothing stalls
// or overflows); resuming shows the present.
//
// Per frame only the plots' arrays (preallocated vtkDoubleArrays, written in place), the axes'
// ranges and the visibilities change. GUI thread only; never waits on the Session.

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include <QRect>
#include <QWidget>
#include <vtkNew.h>
#include <vtkSmartPointer.h>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/trace_tap.hpp"
#include "window/chart_decimator.hpp"
#include "window/frame_view.hpp"
#include "window/window_style.hpp"

class QLabel;
class QPushButton;
class QVTKOpenGLNativeWidget;
class vtkChartMatrix;
class vtkChartXY;
class vtkContextView;
class vtkDoubleArray;
class vtkGenericOpenGLRenderWindow;
class vtkPlot;
class vtkTable;

namespace redlab::gui {

/// The six charts, in the order chart_area() takes them.
enum class ChartPanel : int { kForceX = 0, kForceY, kForceZ, kError, kParity, kRaw };
inline constexpr int kChartPanelCount = 6;

class ChartView final : public QWidget, public FrameView {
  Q_OBJECT

 public:
  /// Seconds of history the charts show, and the time buckets they are decimated into (50 ms
  /// each, a minimum and a maximum per bucket: two points per 2 pixel columns of a chart about
  /// 400 pixels wide). 400 buckets drew 26,000 points a frame, which Mesa's software rasteriser
  /// took most of a frame over (tests/bench/bench_window.cpp); a spike still shows, as its
  /// bucket's extreme.
  static constexpr double kWindow_s = 10.0;
  static constexpr int kColumns = 200;
  /// Sets waiting for the table's truth at most (2 s at 2 kHz); older ones are drawn without it.
  static constexpr std::size_t kTruthWait = 4096;
  /// Alarm and isolation marks kept (each kind).
  static constexpr std::size_t kMarks = 64;

  /// Opens a trace tap on `session` (which must outlive the view). With no tap free the charts
  /// stay empty and say so.
  explicit ChartView(rig::Session& session, QWidget* parent = nullptr);
  ~ChartView() override;
  ChartView(const ChartView&) = delete;
  ChartView& operator=(const ChartView&) = delete;

  /// Drains the trace tap; unless paused or hidden, redraws the charts and renders them.
  void show_frame(const Frame& frame) override;
  /// Line widths and text sizes of the normal or the projector style.
  void set_style(const WindowStyle& style);

  [[nodiscard]] bool paused() const noexcept { return paused_; }
  /// Trace points taken from the tap so far, and those the tap had to drop (it was full).
  [[nodiscard]] std::uint64_t trace_points() const noexcept { return taken_; }
  [[nodiscard]] std::uint64_t trace_dropped() const noexcept;
  /// Host time (CLOCK_MONOTONIC ns) of the newest set in the charts as last drawn; 0 before.
  [[nodiscard]] std::int64_t drawn_host_time_ns() const noexcept { return drawn_host_ns_; }
  /// Points in the arrays of the last redraw (all shown series).
  [[nodiscard]] std::size_t drawn_points() const noexcept { return drawn_points_; }
  /// Where chart `panel`'s plot area (inside its axes) was last drawn, in this widget's
  /// coordinates (pixels from the top-left corner).
  [[nodiscard]] QRect chart_area(ChartPanel panel) const;
  /// The VTK widget (for a grab of its framebuffer).
  [[nodiscard]] QVTKOpenGLNativeWidget* vtk_widget() const noexcept { return vtk_; }

 public slots:
  /// Freezes (true) or unfreezes the charts; the intake goes on either way.
  void set_paused(bool paused);

 signals:
  void paused_changed(bool paused);

 private:
  struct Series {
    int index{0};   ///< series of the decimator
    vtkSmartPointer<vtkTable> table;
    vtkSmartPointer<vtkDoubleArray> t;
    vtkSmartPointer<vtkDoubleArray> v;
    vtkPlot* plot{nullptr};  ///< owned by its chart
  };
  struct Mark {
    double t_s{0.0};
    double statistic{0.0};
  };
  struct MarkSeries {
    std::array<Mark, kMarks> ring{};
    std::size_t count{0};  ///< marks ever added (ring index = count % kMarks)
    vtkSmartPointer<vtkTable> table;
    vtkSmartPointer<vtkDoubleArray> t;
    vtkSmartPointer<vtkDoubleArray> v;
    vtkPlot* plot{nullptr};
  };
  /// A set waiting for the table's truth.
  struct WaitingSet {
    std::int64_t host_time_ns{0};
    double t_s{0.0};
    std::array<std::array<double, 3>, estimators::kBankEstimatorCount> f_inB{};
    std::uint8_t valid_bits{0};
  };

  void build_charts();
  Series make_series(vtkChartXY* chart, int index, const Rgb& colour, int chart_type);
  void make_marks(MarkSeries& m, vtkChartXY* chart, const Rgb& colour, int marker_style);
  void take(const rig::TracePoint& p);
  void add_truth(double t_s, const WaitingSet& w, const Vec3& truth_inB);
  void resolve_truth(bool flush_all);
  void redraw(const ViewSelection& selection);
  void fill(Series& s, bool shown);
  void fill(MarkSeries& m, double from_s);
  void update_legend(const ViewSelection& selection);
  void update_status();

  rig::Session& session_;
  std::shared_ptr<rig::TraceTap> tap_;
  int channels_{0};
  WindowStyle style_{normal_style()};
  bool paused_{false};

  ChartDecimator decimator_;
  std::uint64_t taken_{0};
  std::int64_t newest_host_ns_{0};
  std::int64_t drawn_host_ns_{0};
  std::size_t drawn_points_{0};
  bool was_in_alarm_{false};
  std::vector<WaitingSet> waiting_;  ///< a ring of kTruthWait
  std::size_t waiting_head_{0};      ///< oldest
  std::size_t waiting_count_{0};
  std::vector<double> scratch_t_;
  std::vector<double> scratch_v_;

  QPushButton* pause_button_{nullptr};
  QLabel* legend_{nullptr};
  QLabel* status_{nullptr};
  QVTKOpenGLNativeWidget* vtk_{nullptr};
  vtkNew<vtkGenericOpenGLRenderWindow> window_;
  vtkNew<vtkContextView> view_;
  vtkNew<vtkChartMatrix> matrix_;
  std::array<vtkChartXY*, kChartPanelCount> charts_{};
  /// Components: [axis][estimator slot], and the truth per axis.
  std::array<std::array<Series, estimators::kBankEstimatorCount>, 3> force_;
  std::array<Series, 3> truth_;
  std::array<Series, estimators::kBankEstimatorCount> error_;
  Series statistic_;
  Series threshold_;
  MarkSeries alarms_;
  MarkSeries isolations_;
  std::array<Series, kMaxChannels> raw_;
  ViewSelection last_selection_{};
  bool have_legend_{false};
};

}  // namespace redlab::gui
