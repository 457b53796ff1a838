#include "window/chart_view.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <QColor>
#include <QHBoxLayout>
#include <QLabel>
#include <QPushButton>
#include <QVBoxLayout>
#include <QVTKOpenGLNativeWidget.h>
#include <fmt/format.h>
#include <vtkAxis.h>
#include <vtkBrush.h>
#include <vtkChart.h>
#include <vtkChartMatrix.h>
#include <vtkChartXY.h>
#include <vtkContextScene.h>
#include <vtkContextView.h>
#include <vtkDoubleArray.h>
#include <vtkGenericOpenGLRenderWindow.h>
#include <vtkPen.h>
#include <vtkPlot.h>
#include <vtkPlotPoints.h>
#include <vtkRenderer.h>
#include <vtkTable.h>
#include <vtkTextProperty.h>
#include <vtkVector.h>

#include "redlab/rig/session_replay.hpp"

namespace redlab::gui {

namespace est = redlab::estimators;

namespace {
// Decimator series: the components [axis × estimator], the truth per axis, the errors, the
// parity statistic and threshold, the raw channels.
constexpr int kChartForceSeries = 0;
constexpr int kChartTruthSeries = 3 * est::kBankEstimatorCount;
constexpr int kChartErrorSeries = kChartTruthSeries + 3;
constexpr int kChartStatisticSeries = kChartErrorSeries + est::kBankEstimatorCount;
constexpr int kChartThresholdSeries = kChartStatisticSeries + 1;
constexpr int kChartRawSeries = kChartThresholdSeries + 1;
constexpr int kChartSeriesCount = kChartRawSeries + kMaxChannels;

/// Floor of the parity chart's log axis: a blind detector's statistic is 0.
constexpr double kChartLogFloor = 1e-3;
/// Background of the charts and the colour of their axes and grid: the truth is drawn in white.
constexpr Rgb kChartBackground{0.11, 0.12, 0.14};
constexpr Rgb kChartAxisColour{0.80, 0.80, 0.82};
constexpr Rgb kChartGridColour{0.25, 0.26, 0.29};
constexpr Rgb kChartStatisticColour{0.55, 0.75, 1.00};


/// A channel's colour: hues spread round the circle, softer than the estimators' colours.
Rgb chart_channel_colour(int channel, int channels) {
  const QColor c = QColor::fromHsvF(std::fmod(0.08 + static_cast<double>(channel) / std::max(channels, 1), 1.0), 0.45,
                                    0.95);
  return {c.redF(), c.greenF(), c.blueF()};
}

void chart_style_axis(vtkAxis* axis, const char* title, int font_pt) {
  axis->SetTitle(title);
  axis->GetPen()->SetColorF(kChartAxisColour.r, kChartAxisColour.g, kChartAxisColour.b);
  axis->GetGridPen()->SetColorF(kChartGridColour.r, kChartGridColour.g, kChartGridColour.b);
  axis->GetLabelProperties()->SetColor(kChartAxisColour.r, kChartAxisColour.g, kChartAxisColour.b);
  axis->GetLabelProperties()->SetFontSize(font_pt);
  axis->GetTitleProperties()->SetColor(kChartAxisColour.r, kChartAxisColour.g, kChartAxisColour.b);
  axis->GetTitleProperties()->SetFontSize(font_pt);
  axis->GetTitleProperties()->SetBold(false);
}

QString chart_swatch(const Rgb& c, const QString& name) {
  return QString("<span style='color:%1'>&#9632;</span>&nbsp;%2&nbsp;&nbsp;").arg(c.qcolor().name(), name);
}
}  // namespace

ChartView::ChartView(rig::Session& session, QWidget* parent)
    : QWidget(parent),
      session_(session),
      tap_(session.open_trace_tap()),
      channels_(session.block().channel_count()),
      decimator_(kChartSeriesCount, kColumns, kWindow_s),
      waiting_(kTruthWait),
      scratch_t_(decimator_.max_points()),
      scratch_v_(decimator_.max_points()) {
  auto* top = new QVBoxLayout(this);
  top->setContentsMargins(0, 0, 0, 0);
  top->setSpacing(2);
  auto* bar = new QHBoxLayout;
  pause_button_ = new QPushButton(tr("Pause"), this);
  pause_button_->setCheckable(true);
  pause_button_->setToolTip(tr("Freeze the charts; acquisition goes on"));
  connect(pause_button_, &QPushButton::toggled, this, &ChartView::set_paused);
  legend_ = new QLabel(this);
  legend_->setTextFormat(Qt::RichText);
  status_ = new QLabel(this);
  bar->addWidget(pause_button_);
  bar->addWidget(legend_, 1);
  bar->addWidget(status_);
  top->addLayout(bar);
  vtk_ = new QVTKOpenGLNativeWidget(this);
  vtk_->setRenderWindow(window_);
  top->addWidget(vtk_, 1);
  view_->SetRenderWindow(window_);
  view_->GetRenderer()->SetBackground(kChartBackground.r, kChartBackground.g, kChartBackground.b);
  build_charts();
  update_status();
}

ChartView::~ChartView() {
  if (tap_) session_.close_trace_tap(tap_);
}

std::uint64_t ChartView::trace_dropped() const noexcept { return tap_ ? tap_->dropped() : 0; }

ChartView::Series ChartView::make_series(vtkChartXY* chart, int index, const Rgb& colour, int chart_type) {
  Series s;
  s.index = index;
  s.table = vtkSmartPointer<vtkTable>::New();
  s.t = vtkSmartPointer<vtkDoubleArray>::New();
  s.t->SetName("t");
  s.v = vtkSmartPointer<vtkDoubleArray>::New();
  s.v->SetName("v");
  // Room for the most points a series can have: later frames write in place.
  s.t->Allocate(static_cast<vtkIdType>(decimator_.max_points()));
  s.v->Allocate(static_cast<vtkIdType>(decimator_.max_points()));
  s.table->AddColumn(s.t);
  s.table->AddColumn(s.v);
  s.plot = chart->AddPlot(chart_type);
  s.plot->SetInputData(s.table, 0, 1);
  s.plot->SetColor(colour.r, colour.g, colour.b);
  s.plot->SetWidth(static_cast<float>(style_.line_width));
  s.plot->SetVisible(false);
  return s;
}

void ChartView::make_marks(MarkSeries& m, vtkChartXY* chart, const Rgb& colour, int marker_style) {
  m.table = vtkSmartPointer<vtkTable>::New();
  m.t = vtkSmartPointer<vtkDoubleArray>::New();
  m.t->SetName("t");
  m.v = vtkSmartPointer<vtkDoubleArray>::New();
  m.v->SetName("statistic");
  m.t->Allocate(static_cast<vtkIdType>(kMarks));
  m.v->Allocate(static_cast<vtkIdType>(kMarks));
  m.table->AddColumn(m.t);
  m.table->AddColumn(m.v);
  m.plot = chart->AddPlot(vtkChart::POINTS);
  m.plot->SetInputData(m.table, 0, 1);
  m.plot->SetColor(colour.r, colour.g, colour.b);
  if (auto* points = vtkPlotPoints::SafeDownCast(m.plot)) {
    points->SetMarkerStyle(marker_style);
    points->SetMarkerSize(static_cast<float>(4.0 * style_.line_width + 4.0));
  }
}

void ChartView::build_charts() {
  matrix_->SetSize(vtkVector2i(2, 3));
  matrix_->SetGutter(vtkVector2f(40.0F, 20.0F));
  matrix_->SetBorders(60, 40, 20, 10);
  view_->GetScene()->AddItem(matrix_);
  // vtkChartMatrix counts rows from the bottom: the x component on top of the left column.
  const std::array<vtkVector2i, kChartPanelCount> where{vtkVector2i(0, 2), vtkVector2i(0, 1), vtkVector2i(0, 0),
                                                        vtkVector2i(1, 2), vtkVector2i(1, 1), vtkVector2i(1, 0)};
  for (int i = 0; i < kChartPanelCount; ++i) {
    vtkChartXY* chart = vtkChartXY::SafeDownCast(matrix_->GetChart(where[static_cast<std::size_t>(i)]));
    charts_[static_cast<std::size_t>(i)] = chart;
    chart->SetShowLegend(false);
    chart->GetBackgroundBrush()->SetColorF(kChartBackground.r, kChartBackground.g, kChartBackground.b, 1.0);
    chart->SetActionToButton(vtkChart::PAN, -1);  // no mouse interaction: the window is for watching
    chart->SetActionToButton(vtkChart::ZOOM, -1);
    chart->SetActionToButton(vtkChart::SELECT, -1);
    vtkAxis* time = chart->GetAxis(vtkAxis::BOTTOM);
    time->SetBehavior(vtkAxis::FIXED);
    time->SetRange(0.0, kWindow_s);
  }
  // Plots are drawn in the order they were added. Least squares, maximum likelihood, Bayesian and
  // the net give nearly the same estimate (equal channel noise), so the one drawn last covers the
  // others; the Kalman filter's smooth line runs inside their band and is drawn after them, then
  // the truth.
  using B = est::BankEstimator;
  const std::array<int, est::kBankEstimatorCount> order{
      static_cast<int>(B::kNoRedundancy), static_cast<int>(B::kLeastSquares), static_cast<int>(B::kMaxLikelihood),
      static_cast<int>(B::kBayesian),     static_cast<int>(B::kNeuralNet),    static_cast<int>(B::kKalman)};
  for (int a = 0; a < 3; ++a) {
    vtkChartXY* chart = charts_[static_cast<std::size_t>(a)];
    for (const int e : order) {
      force_[static_cast<std::size_t>(a)][static_cast<std::size_t>(e)] =
          make_series(chart, kChartForceSeries + a * est::kBankEstimatorCount + e,
                      estimator_colour(static_cast<est::BankEstimator>(e)), vtkChart::LINE);
    }
    truth_[static_cast<std::size_t>(a)] = make_series(chart, kChartTruthSeries + a, truth_colour(), vtkChart::LINE);
  }
  for (const int e : order) {
    error_[static_cast<std::size_t>(e)] =
        make_series(charts_[static_cast<std::size_t>(ChartPanel::kError)], kChartErrorSeries + e,
                    estimator_colour(static_cast<est::BankEstimator>(e)), vtkChart::LINE);
  }
  vtkChartXY* parity = charts_[static_cast<std::size_t>(ChartPanel::kParity)];
  statistic_ = make_series(parity, kChartStatisticSeries, kChartStatisticColour, vtkChart::LINE);
  threshold_ = make_series(parity, kChartThresholdSeries, health_colour(AxisHealth::kSuspect), vtkChart::LINE);
  threshold_.plot->GetPen()->SetLineType(vtkPen::DASH_LINE);
  make_marks(alarms_, parity, health_colour(AxisHealth::kSuspect), vtkPlotPoints::CIRCLE);
  make_marks(isolations_, parity, health_colour(AxisHealth::kIsolated), vtkPlotPoints::CROSS);
  parity->GetAxis(vtkAxis::LEFT)->SetLogScale(true);
  for (int c = 0; c < kMaxChannels; ++c) {
    raw_[static_cast<std::size_t>(c)] = make_series(charts_[static_cast<std::size_t>(ChartPanel::kRaw)],
                                                    kChartRawSeries + c, chart_channel_colour(c, channels_),
                                                    vtkChart::LINE);
  }
  set_style(style_);
}

void ChartView::set_style(const WindowStyle& style) {
  style_ = style;
  const int chart_pt = style.font_pt + 2;
  const char* titles[kChartPanelCount] = {"f_x (m/s²)", "f_y (m/s²)", "f_z (m/s²)", "|f - f_true| (m/s²)",
                                          "parity ||p||²", "y (m/s²)"};
  for (int i = 0; i < kChartPanelCount; ++i) {
    vtkChartXY* chart = charts_[static_cast<std::size_t>(i)];
    chart_style_axis(chart->GetAxis(vtkAxis::LEFT), titles[i], chart_pt);
    chart_style_axis(chart->GetAxis(vtkAxis::BOTTOM), "t (s)", chart_pt);
  }
  const auto width = static_cast<float>(style.line_width);
  for (auto& axis : force_) {
    for (Series& s : axis) s.plot->SetWidth(width);
  }
  for (Series& s : truth_) s.plot->SetWidth(width);
  for (Series& s : error_) s.plot->SetWidth(width);
  for (Series& s : raw_) s.plot->SetWidth(width);
  statistic_.plot->SetWidth(width);
  threshold_.plot->SetWidth(width);
  for (MarkSeries* m : {&alarms_, &isolations_}) {
    if (auto* points = vtkPlotPoints::SafeDownCast(m->plot)) {
      points->SetMarkerSize(static_cast<float>(4.0 * style.line_width + 4.0));
    }
  }
  QFont f = font();
  f.setPointSize(style.font_pt);
  pause_button_->setFont(f);
  legend_->setFont(f);
  status_->setFont(f);
}

void ChartView::set_paused(bool paused) {
  if (paused == paused_) return;
  paused_ = paused;
  const QSignalBlocker block(pause_button_);
  pause_button_->setChecked(paused);
  pause_button_->setText(paused ? tr("Resume") : tr("Pause"));
  update_status();
  emit paused_changed(paused);
}

void ChartView::take(const rig::TracePoint& p) {
  ++taken_;
  newest_host_ns_ = std::max(newest_host_ns_, p.host_time_ns);
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    if (!p.valid(static_cast<est::BankEstimator>(e))) continue;
    for (int a = 0; a < 3; ++a) {
      decimator_.add(kChartForceSeries + a * est::kBankEstimatorCount + e, p.t_s,
                     p.f_inB[static_cast<std::size_t>(e)][static_cast<std::size_t>(a)]);
    }
  }
  decimator_.add(kChartStatisticSeries, p.t_s, std::max(p.statistic, kChartLogFloor));
  if (std::isfinite(p.threshold) && p.threshold > 0.0) decimator_.add(kChartThresholdSeries, p.t_s, p.threshold);
  for (int c = 0; c < std::min(p.channel_count, kMaxChannels); ++c) {
    decimator_.add(kChartRawSeries + c, p.t_s, p.y_mps2[static_cast<std::size_t>(c)]);
  }
  const Mark mark{p.t_s, std::max(p.statistic, kChartLogFloor)};
  if (p.in_alarm && !was_in_alarm_) alarms_.ring[alarms_.count++ % kMarks] = mark;
  was_in_alarm_ = p.in_alarm;
  if (p.isolated_sensor >= 0) isolations_.ring[isolations_.count++ % kMarks] = mark;

  WaitingSet w;
  w.host_time_ns = p.host_time_ns;
  w.t_s = p.t_s;
  w.f_inB = p.f_inB;
  w.valid_bits = p.valid_bits;
  if (p.truth_known) {
    add_truth(p.t_s, w, Vec3(p.truth_f_inB[0], p.truth_f_inB[1], p.truth_f_inB[2]));
    return;
  }
  if (waiting_count_ == kTruthWait) {  // full: the oldest goes without its truth
    waiting_head_ = (waiting_head_ + 1) % kTruthWait;
    --waiting_count_;
  }
  waiting_[(waiting_head_ + waiting_count_) % kTruthWait] = w;
  ++waiting_count_;
}

void ChartView::add_truth(double t_s, const WaitingSet& w, const Vec3& truth_inB) {
  for (int a = 0; a < 3; ++a) decimator_.add(kChartTruthSeries + a, t_s, truth_inB(a));
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    if (((w.valid_bits >> e) & 1U) == 0U) continue;
    const auto& f = w.f_inB[static_cast<std::size_t>(e)];
    decimator_.add(kChartErrorSeries + e, t_s, (Vec3(f[0], f[1], f[2]) - truth_inB).norm());
  }
}

void ChartView::resolve_truth(bool flush_all) {
  // The sets wait in time order; the first whose truth is not known yet stops the pass (the
  // poll after it has not arrived). One older than the window's whole span never will.
  while (waiting_count_ > 0) {
    const WaitingSet& w = waiting_[waiting_head_];
    const rig::TableTruth truth = session_.truth_at(w.host_time_ns);
    if (truth.known) {
      add_truth(w.t_s, w, truth.f_inB);
    } else if (!flush_all && static_cast<double>(newest_host_ns_ - w.host_time_ns) * 1e-9 < 1.0) {
      break;
    }
    waiting_head_ = (waiting_head_ + 1) % kTruthWait;
    --waiting_count_;
  }
}


void ChartView::fill(Series& s, bool shown) {
  const std::size_t n = shown ? decimator_.write(s.index, scratch_t_, scratch_v_) : 0;
  // A line needs two points (VTK complains about fewer): a series just begun waits for its second.
  s.plot->SetVisible(n >= 2);
  if (n < 2) return;
  s.t->SetNumberOfTuples(static_cast<vtkIdType>(n));
  s.v->SetNumberOfTuples(static_cast<vtkIdType>(n));
  std::copy_n(scratch_t_.data(), n, s.t->GetPointer(0));
  std::copy_n(scratch_v_.data(), n, s.v->GetPointer(0));
  s.t->Modified();
  s.v->Modified();
  s.table->Modified();
  drawn_points_ += n;
}

void ChartView::fill(MarkSeries& m, double from_s) {
  const std::size_t held = std::min(m.count, kMarks);
  vtkIdType n = 0;
  m.t->SetNumberOfTuples(static_cast<vtkIdType>(held));
  m.v->SetNumberOfTuples(static_cast<vtkIdType>(held));
  for (std::size_t i = m.count - held; i < m.count; ++i) {
    const Mark& k = m.ring[i % kMarks];
    if (k.t_s < from_s) continue;
    m.t->SetValue(n, k.t_s);
    m.v->SetValue(n, k.statistic);
    ++n;
  }
  m.t->SetNumberOfTuples(n);
  m.v->SetNumberOfTuples(n);
  m.t->Modified();
  m.v->Modified();
  m.table->Modified();
  m.plot->SetVisible(n > 0);
}

void ChartView::redraw(const ViewSelection& selection) {
  drawn_points_ = 0;
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    const bool shown = selection.is_shown(static_cast<est::BankEstimator>(e));
    for (auto& axis : force_) fill(axis[static_cast<std::size_t>(e)], shown);
    fill(error_[static_cast<std::size_t>(e)], shown);
  }
  for (Series& s : truth_) fill(s, selection.truth);
  fill(statistic_, true);
  fill(threshold_, true);
  for (int c = 0; c < kMaxChannels; ++c) fill(raw_[static_cast<std::size_t>(c)], c < channels_);
  const double end = std::max(decimator_.window_end(), kWindow_s);
  fill(alarms_, end - kWindow_s);
  fill(isolations_, end - kWindow_s);
  for (vtkChartXY* chart : charts_) {
    chart->GetAxis(vtkAxis::BOTTOM)->SetRange(end - kWindow_s, end);
    chart->RecalculateBounds();
  }
  drawn_host_ns_ = newest_host_ns_;
}

void ChartView::update_legend(const ViewSelection& selection) {
  if (have_legend_ && selection.shown == last_selection_.shown && selection.truth == last_selection_.truth) return;
  QString html;
  for (int e = 0; e < est::kBankEstimatorCount; ++e) {
    const auto which = static_cast<est::BankEstimator>(e);
    if (!selection.is_shown(which)) continue;
    const std::string_view name = rig::kBankEstimatorNames[static_cast<std::size_t>(e)];
    html += chart_swatch(estimator_colour(which), QString::fromUtf8(name.data(), static_cast<int>(name.size())));
  }
  if (selection.truth) html += chart_swatch(truth_colour(), "truth");
  html += chart_swatch(health_colour(AxisHealth::kSuspect), "alarm");
  html += chart_swatch(health_colour(AxisHealth::kIsolated), "isolation");
  legend_->setText(html);
  last_selection_ = selection;
  have_legend_ = true;
}

void ChartView::update_status() {
  QString text;
  if (!tap_) {
    text = tr("charts: no trace tap free (%1 open)").arg(rig::TraceTaps::kSlots);
  } else if (trace_dropped() > 0) {
    text = tr("charts missed %1 sets").arg(static_cast<qulonglong>(trace_dropped()));
  }
  if (paused_) text = text.isEmpty() ? tr("paused") : tr("paused; ") + text;
  if (status_->text() != text) status_->setText(text);
}

void ChartView::show_frame(const Frame& frame) {
  if (tap_) {
    rig::TracePoint p;
    while (tap_->pop(p)) take(p);
  }
  resolve_truth(false);
  update_status();
  update_legend(frame.selection);
  if (paused_ || !isVisible()) return;
  redraw(frame.selection);
  window_->Render();
}

QRect ChartView::chart_area(ChartPanel panel) const {
  vtkChartXY* chart = charts_[static_cast<std::size_t>(panel)];
  const int* p1 = chart->GetPoint1();  // bottom-left of the plot area, scene pixels from the bottom
  const int* p2 = chart->GetPoint2();  // top-right
  const int h = vtk_->height();
  const QPoint origin = vtk_->geometry().topLeft();
  return QRect(QPoint(origin.x() + p1[0], origin.y() + h - p2[1]), QPoint(origin.x() + p2[0], origin.y() + h - p1[1]));
}

}  // namespace redlab::gui
