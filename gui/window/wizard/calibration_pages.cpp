#include "window/wizard/calibration_pages.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <stdexcept>
#include <utility>

#include <fmt/format.h>

#include <QCheckBox>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QFileDialog>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QHeaderView>
#include <QLabel>
#include <QLineEdit>
#include <QProgressBar>
#include <QPushButton>
#include <QSpinBox>
#include <QStackedWidget>
#include <QTableWidget>
#include <QTimer>
#include <QVBoxLayout>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/table_model.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::gui {

namespace {

using estimators::number_text;

/// How often the pages read the wizard's progress (ms).
constexpr int kWizardPoll_ms = 100;
/// Steps of the progress bar (its 0 … 1 fraction).
constexpr int kBarSteps = 1000;
/// The sample rate assumed for a session that was configured without one (Hz): calibrate's default.
constexpr double kDefaultWizardRate_Hz = 100.0;

const char* const kProblemStyle = "color: #b00020; font-weight: bold;";

QString qs(const std::string& s) { return QString::fromStdString(s); }

/// Decimals that show `se` with two significant digits (−1 when no uncertainty is known).
int wizard_decimals_for(double se) {
  if (!(se > 0.0) || !std::isfinite(se)) return -1;
  return std::max(0, 1 - static_cast<int>(std::floor(std::log10(se))));
}

/// "40.7721 ± 0.0012": the value to the precision of its standard error (as `redlab cal show`).
std::string wizard_with_se(double v, double se) {
  const int d = wizard_decimals_for(se);
  return d < 0 ? number_text(v) + " ± 0" : fmt::format("{:.{}f} ± {:.{}f}", v, d, se, d);
}

std::string wizard_duration_text(double s) {
  const long t = std::lround(std::max(0.0, s));
  return t >= 60 ? fmt::format("{}m{:02d}s", t / 60, t % 60) : fmt::format("{}s", t);
}

/// Name and unit of a parameter as `redlab cal diff` prints it, and the factor from the file's unit.
struct WizardShown {
  const char* name;
  double factor;
};
WizardShown wizard_shown(estimators::ChannelParameter p) {
  switch (p) {
    case estimators::kScale: return {"k (counts per m/s²)", 1.0};
    case estimators::kBias: return {"b (counts)", 1.0};
    case estimators::kTiltU: return {"tilt u (°)", kRadToDeg};
    case estimators::kTiltW: return {"tilt w (°)", kRadToDeg};
    case estimators::kQuadratic: return {"q (counts per (m/s²)²)", 1.0};
  }
  return {"?", 1.0};
}

/// `text` without the wizard's "position 3/12 '+x up': " prefix (the row says which position).
std::string without_position(const std::string& text) {
  if (text.rfind("position ", 0) != 0) return text;
  const std::size_t close = text.find("': ");
  return close == std::string::npos ? text : text.substr(close + 3);
}

bool ends_with(const std::string& s, const std::string& tail) {
  return s.size() >= tail.size() && s.compare(s.size() - tail.size(), tail.size(), tail) == 0;
}

QTableWidgetItem* cell(const QString& text) {
  auto* item = new QTableWidgetItem(text);
  item->setFlags(Qt::ItemIsEnabled | Qt::ItemIsSelectable);
  return item;
}

QTableWidget* make_table(QWidget* parent, const QStringList& headers) {
  auto* t = new QTableWidget(0, static_cast<int>(headers.size()), parent);
  t->setHorizontalHeaderLabels(headers);
  t->verticalHeader()->setVisible(false);
  t->horizontalHeader()->setSectionResizeMode(QHeaderView::ResizeToContents);
  t->horizontalHeader()->setStretchLastSection(true);
  t->setEditTriggers(QAbstractItemView::NoEditTriggers);
  return t;
}

bool terminal(rig::WizardState s) {
  return s == rig::WizardState::kDone || s == rig::WizardState::kAborted || s == rig::WizardState::kFailed;
}

}  // namespace

WizardBench wizard_bench(const rig::Session& session) {
  const rig::SessionConfig& c = session.config();
  WizardBench b;
  b.R_BtoT = c.table.R_BtoT;
  b.options.rig_name = c.table.rig_name;
  if (const auto* sim = std::get_if<rig::SimRigConfig>(&c.sim)) {
    b.limits = sim->table.limits;
  } else if (std::holds_alternative<rig::SimProcessSpec>(c.sim)) {
    b.limits = rig::TableModelConfig{}.limits;
  } else if (c.table.rig_table && c.table.rig_table->limits) {
    b.limits = *c.table.rig_table->limits;
  }
  // Calibrate moves a simulated table at its top speed; a real one at its link's default speed.
  b.options.speed_rad_s = b.limits ? b.limits->max_speed_rad_s : c.table.controller.default_speed_rad_s;
  b.expected = rig::expected_channels(c, c.rate_Hz > 0.0 ? c.rate_Hz : kDefaultWizardRate_Hz);
  return b;
}

CalibrationPages::CalibrationPages(rig::Session& session, WizardBench bench, QWidget* parent)
    : QWidget(parent), session_(session), bench_(std::move(bench)) {
  stack_ = new QStackedWidget(this);
  stack_->addWidget(make_plan_page());
  stack_->addWidget(make_progress_page());
  stack_->addWidget(make_results_page());
  stack_->addWidget(make_save_page());
  back_ = new QPushButton(tr("< Back"), this);
  next_ = new QPushButton(tr("Next >"), this);
  cancel_ = new QPushButton(tr("Cancel"), this);
  cancel_->setToolTip(tr("stop the calibration; the table stops where it is"));
  auto* buttons = new QHBoxLayout;
  buttons->addStretch(1);
  buttons->addWidget(back_);
  buttons->addWidget(next_);
  buttons->addWidget(cancel_);
  auto* layout = new QVBoxLayout(this);
  layout->addWidget(stack_, 1);
  layout->addLayout(buttons);
  connect(next_, &QPushButton::clicked, this, [this] { (void)next(); });
  connect(back_, &QPushButton::clicked, this, [this] { back(); });
  connect(cancel_, &QPushButton::clicked, this, [this] { cancel(); });
  timer_ = new QTimer(this);
  connect(timer_, &QTimer::timeout, this, [this] { poll(); });
  timer_->start(kWizardPoll_ms);
  recheck();
}

CalibrationPages::~CalibrationPages() = default;  // the wizard's destructor aborts and joins it

// ---------------------------------------------------------------------------------------------
// Page 1: the plan

QWidget* CalibrationPages::make_plan_page() {
  auto* page = new QWidget(this);
  plan_box_ = new QComboBox(page);
  plan_box_->addItem(tr("6 positions (tumble)"), QStringLiteral("6"));
  plan_box_->addItem(tr("12 positions (tumble)"), QStringLiteral("12"));
  plan_box_->addItem(tr("24 positions (tumble)"), QStringLiteral("24"));
  plan_box_->addItem(tr("optimal: N positions (D-optimal)"), QStringLiteral("optimal"));
  plan_box_->addItem(tr("plan file…"), QStringLiteral("file"));
  plan_box_->setCurrentIndex(1);
  optimal_n_ = new QSpinBox(page);
  optimal_n_->setRange(1, 200);
  optimal_n_->setValue(8);
  plan_file_ = new QLineEdit(page);
  plan_file_->setPlaceholderText(tr("plan file (rig/docs/plan-file.md)"));
  plan_file_button_ = new QPushButton(tr("Browse…"), page);
  auto* file_row = new QHBoxLayout;
  file_row->addWidget(plan_file_, 1);
  file_row->addWidget(plan_file_button_);
  seconds_ = new QDoubleSpinBox(page);
  seconds_->setRange(0.1, 3600.0);
  seconds_->setDecimals(2);
  seconds_->setValue(10.0);
  seconds_->setSuffix(tr(" s"));
  seconds_->setToolTip(tr("collected at each position (a plan file's own dwells are used for a plan file)"));
  offsets_ = new QCheckBox(tr("also fit the table's offsets (its base's tilt, its roll encoder's zero)"), page);
  quadratic_ = new QCheckBox(tr("also fit each channel's nonlinearity q"), page);
  check_label_ = new QLabel(page);
  check_label_->setWordWrap(true);
  check_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  prediction_ = make_table(page, {tr("channel"), tr("k: predicted SE"), tr("b: predicted SE"), tr("tilt u: SE (µrad)"),
                                  tr("tilt w: SE (µrad)")});
  auto* form = new QFormLayout;
  form->addRow(tr("Plan"), plan_box_);
  form->addRow(tr("N (optimal)"), optimal_n_);
  form->addRow(tr("Plan file"), file_row);
  form->addRow(tr("Time per position"), seconds_);
  form->addRow(QString(), offsets_);
  form->addRow(QString(), quadratic_);
  auto* v = new QVBoxLayout(page);
  v->addWidget(new QLabel(tr("<b>1. The plan and its check</b> — checked before the table moves"), page));
  v->addLayout(form);
  v->addWidget(check_label_);
  v->addWidget(prediction_, 1);
  connect(plan_box_, QOverload<int>::of(&QComboBox::currentIndexChanged), this, [this](int) { recheck(); });
  connect(optimal_n_, QOverload<int>::of(&QSpinBox::valueChanged), this, [this](int) { recheck(); });
  connect(plan_file_, &QLineEdit::editingFinished, this, [this] { recheck(); });
  connect(plan_file_button_, &QPushButton::clicked, this, [this] { choose_plan_file(); });
  connect(seconds_, QOverload<double>::of(&QDoubleSpinBox::valueChanged), this, [this](double) { recheck(); });
  connect(offsets_, &QCheckBox::toggled, this, [this](bool) { recheck(); });
  connect(quadratic_, &QCheckBox::toggled, this, [this](bool) { recheck(); });
  return page;
}

WizardPlanChoice CalibrationPages::plan_choice() const {
  WizardPlanChoice c;
  const QString kind = plan_box_->currentData().toString();
  if (kind == QStringLiteral("optimal")) {
    c.spec = fmt::format("optimal:{}", optimal_n_->value());
  } else if (kind == QStringLiteral("file")) {
    c.spec = plan_file_->text().trimmed().toStdString();
  } else {
    c.spec = kind.toStdString();
  }
  c.seconds = seconds_->value();
  c.seconds_given = kind != QStringLiteral("file");
  c.table_offsets = offsets_->isChecked();
  c.quadratic = quadratic_->isChecked();
  return c;
}

void CalibrationPages::set_plan_choice(const WizardPlanChoice& choice) {
  const QSignalBlocker b1(plan_box_), b2(optimal_n_), b3(plan_file_), b4(seconds_), b5(offsets_), b6(quadratic_);
  const std::string& s = choice.spec;
  if (s == "6" || s == "12" || s == "24") {
    plan_box_->setCurrentIndex(plan_box_->findData(qs(s)));
  } else if (s.rfind("optimal:", 0) == 0) {
    plan_box_->setCurrentIndex(plan_box_->findData(QStringLiteral("optimal")));
    optimal_n_->setValue(QString::fromStdString(s.substr(8)).toInt());
  } else {
    plan_box_->setCurrentIndex(plan_box_->findData(QStringLiteral("file")));
    plan_file_->setText(qs(s));
  }
  seconds_->setValue(choice.seconds);
  offsets_->setChecked(choice.table_offsets);
  quadratic_->setChecked(choice.quadratic);
  recheck();
}

void CalibrationPages::choose_plan_file() {
  const QString path = QFileDialog::getOpenFileName(this, tr("Choose a plan file"), QString(),
                                                    tr("Plan files (*.toml);;All files (*)"));
  if (path.isEmpty()) return;
  plan_file_->setText(path);
  plan_box_->setCurrentIndex(plan_box_->findData(QStringLiteral("file")));
  recheck();
}

void CalibrationPages::recheck() {
  if (wizard_) return;  // the plan of a running wizard stays
  const WizardPlanChoice c = plan_choice();
  const bool is_file = plan_box_->currentData().toString() == QStringLiteral("file");
  optimal_n_->setEnabled(plan_box_->currentData().toString() == QStringLiteral("optimal"));
  plan_file_->setEnabled(is_file);
  seconds_->setEnabled(!is_file);
  plan_.reset();
  check_.reset();
  plan_error_.clear();
  rig::PlanRig r;
  r.block = session_.block();
  r.R_BtoT = bench_.R_BtoT;
  r.limits = bench_.limits.value_or(rig::TableLimits{});
  r.seconds = c.seconds;
  r.seconds_given = c.seconds_given;
  r.noise = bench_.expected.noise;
  r.scale_counts_per_mps2 = bench_.expected.scale_counts_per_mps2;
  r.quadratic = c.quadratic;
  if (is_file && c.spec.empty()) {
    plan_error_ = tr("Choose a plan file (rig/docs/plan-file.md).");
  } else {
    try {
      plan_ = rig::make_calibration_plan(c.spec, r);
      check_ = rig::check_calibration_plan(*plan_, session_.block(), bench_.expected, bench_.limits, c.quadratic,
                                           c.table_offsets);
    } catch (const estimators::CalibrationPlanError& e) {
      plan_error_ = tr("Plan %1: %2").arg(qs(c.spec), qs(e.what()));
    } catch (const std::exception& e) {  // PlanSpecError, PlanFileError, inconsistent sizes
      plan_error_ = qs(e.what());
    }
  }
  show_check();
  update_buttons();
}

QString CalibrationPages::plan_refusal() const {
  if (!plan_error_.isEmpty()) return plan_error_;
  if (check_ && !check_->ok()) return qs(check_->refusal());
  return {};
}

void CalibrationPages::show_check() {
  prediction_->setRowCount(0);
  const QString refusal = plan_refusal();
  if (!refusal.isEmpty()) {
    check_label_->setText(tr("Refused before the table moves:\n%1").arg(refusal));
    check_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
    return;
  }
  if (!plan_ || !check_) return;
  const rig::PlanCheck& k = *check_;
  const rig::ExpectedChannels& e = bench_.expected;
  const double total_s = k.seconds_each * static_cast<double>(plan_->positions.size());
  // The mean of the dwells, to the digits a dwell is given with (0.3, not 0.29999999999999993).
  std::string text = fmt::format("Plan {}: {} positions, {:.4g} s each at {} Hz ({} samples); {} of collection.",
                                 plan_->name, plan_->positions.size(), k.seconds_each,
                                 number_text(e.noise.sample_rate_Hz), k.samples_each, wizard_duration_text(total_s));
  if (!bench_.limits) text += " The table's own limits are checked once it is connected.";
  if (k.prediction && k.prediction->table_offsets_se) {
    text += fmt::format(" Table offsets: predicted SE roll {:.2g}°, pitch {:.2g}°.",
                        (*k.prediction->table_offsets_se)[0] * kRadToDeg, (*k.prediction->table_offsets_se)[1] * kRadToDeg);
  }
  text += " Predicted standard errors (Cramér–Rao bound of the plan):";
  check_label_->setText(qs(text));
  check_label_->setStyleSheet(QString());
  if (!k.prediction) return;
  const estimators::Block& block = session_.block();
  prediction_->setRowCount(block.channel_count());
  for (int c = 0; c < block.channel_count(); ++c) {
    const std::vector<double>& se = k.prediction->se[static_cast<std::size_t>(c)];
    const double kn = e.scale_counts_per_mps2(c);
    prediction_->setItem(c, 0, cell(qs(block.channel_label(c))));
    prediction_->setItem(c, 1, cell(qs(fmt::format("{:.3f} counts/(m/s²) ({:.1f} ppm)", se[0], se[0] / kn * 1e6))));
    prediction_->setItem(c, 2, cell(qs(fmt::format("{:.3f} counts ({:.1f} µg)", se[1], se[1] / kn / kGravity * 1e6))));
    prediction_->setItem(c, 3, cell(qs(fmt::format("{:.1f}", se[2] * 1e6))));
    prediction_->setItem(c, 4, cell(qs(fmt::format("{:.1f}", se[3] * 1e6))));
  }
}

// ---------------------------------------------------------------------------------------------
// Page 2: progress

QWidget* CalibrationPages::make_progress_page() {
  auto* page = new QWidget(this);
  positions_ = make_table(page, {tr("position"), tr("table angles"), tr("state"), tr("attempts"), tr("reason for retry")});
  bar_ = new QProgressBar(page);
  bar_->setRange(0, kBarSteps);
  progress_label_ = new QLabel(page);
  progress_label_->setWordWrap(true);
  pause_ = new QPushButton(tr("Pause"), page);
  question_box_ = new QWidget(page);
  question_label_ = new QLabel(question_box_);
  question_label_->setWordWrap(true);
  question_label_->setSizePolicy(QSizePolicy::Preferred, QSizePolicy::MinimumExpanding);
  question_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
  retry_ = new QPushButton(tr("Retry"), question_box_);
  skip_ = new QPushButton(tr("Skip"), question_box_);
  abort_ = new QPushButton(tr("Abort"), question_box_);
  // The question above its answers, so that a long reason wraps instead of being cut.
  auto* q = new QVBoxLayout(question_box_);
  auto* answers = new QHBoxLayout;
  answers->addWidget(retry_);
  answers->addWidget(skip_);
  answers->addWidget(abort_);
  answers->addStretch(1);
  q->addWidget(question_label_);
  q->addLayout(answers);
  question_box_->setVisible(false);
  auto* row = new QHBoxLayout;
  row->addWidget(bar_, 1);
  row->addWidget(pause_);
  auto* v = new QVBoxLayout(page);
  v->addWidget(new QLabel(tr("<b>2. Progress</b> — each position: moving, settling, capturing, checked"), page));
  v->addLayout(row);
  v->addWidget(progress_label_);
  v->addWidget(question_box_);
  v->addWidget(positions_, 1);
  connect(pause_, &QPushButton::clicked, this, [this] {
    if (!wizard_) return;
    if (last_.state == rig::WizardState::kPaused) {
      wizard_->resume();
    } else {
      wizard_->pause();
    }
  });
  connect(retry_, &QPushButton::clicked, this, [this] {
    if (wizard_) wizard_->answer(rig::WizardDecision::kRetry);
  });
  connect(skip_, &QPushButton::clicked, this, [this] {
    if (wizard_) wizard_->answer(rig::WizardDecision::kSkip);
  });
  connect(abort_, &QPushButton::clicked, this, [this] {
    if (wizard_) wizard_->answer(rig::WizardDecision::kAbort);
  });
  return page;
}

bool CalibrationPages::start() {
  if (!plan_ || !check_ || !check_->ok()) return false;
  const WizardPlanChoice c = plan_choice();
  rig::CalibrationWizardOptions o = bench_.options;
  o.expected = bench_.expected;
  o.limits = bench_.limits;
  o.fit.quadratic = c.quadratic;
  o.fit.table_offsets = c.table_offsets;
  try {
    wizard_ = std::make_unique<rig::CalibrationWizard>(session_, *plan_, o);
  } catch (const rig::CalibrationRefusedError& e) {
    check_label_->setText(tr("Refused before the table moves:\n%1").arg(qs(e.what())));
    check_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
    return false;
  } catch (const std::invalid_argument& e) {
    check_label_->setText(qs(e.what()));
    check_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
    return false;
  }
  log_seen_ = 0;
  finished_signalled_ = false;
  cancelling_ = false;
  last_ = wizard_->progress();
  rows_.assign(plan_->positions.size(), RowLog{});
  fill_positions_table();
  wizard_->start();
  stack_->setCurrentIndex(kProgressPage);
  poll();
  return true;
}

void CalibrationPages::fill_positions_table() {
  positions_->setRowCount(static_cast<int>(plan_->positions.size()));
  for (std::size_t i = 0; i < plan_->positions.size(); ++i) {
    const int r = static_cast<int>(i);
    const rig::PlanPosition& p = plan_->positions[i];
    positions_->setItem(r, kPosName, cell(qs(fmt::format("{}  {}", i + 1, p.name))));
    positions_->setItem(r, kPosAngles, cell(qs(rig::angles_text(p.angles))));
    positions_->setItem(r, kPosState, cell(tr("waiting")));
    positions_->setItem(r, kPosAttempts, cell(QString()));
    positions_->setItem(r, kPosReason, cell(QString()));
  }
}

void CalibrationPages::update_rows(const rig::WizardProgress& p) {
  const bool running = !terminal(p.state);
  for (std::size_t i = 0; i < rows_.size(); ++i) {
    const int r = static_cast<int>(i);
    const RowLog& row = rows_[i];
    const bool current = running && r == p.position;
    QString state;
    QColor colour;
    int attempts = row.retries + (row.done ? 1 : 0);
    if (row.done) {
      state = tr("done");
      colour = QColor(200, 235, 200);
    } else if (row.skipped) {
      state = tr("skipped");
      colour = QColor(230, 230, 230);
    } else if (current) {
      attempts = p.attempt;
      switch (p.state) {
        case rig::WizardState::kMoving: state = tr("moving"); break;
        case rig::WizardState::kSettling: state = tr("settling"); break;
        case rig::WizardState::kCollecting:
          state = tr("capturing %1 / %2 s").arg(p.collected_s, 0, 'f', 1).arg(p.collect_s, 0, 'f', 1);
          break;
        case rig::WizardState::kAsking: state = tr("failed: asking"); break;
        case rig::WizardState::kPaused: state = tr("paused"); break;
        case rig::WizardState::kFaulted: state = tr("waiting: %1").arg(qs(p.message)); break;
        default: state = tr("waiting"); break;
      }
      if (p.attempt > 1 && p.state != rig::WizardState::kAsking) state = tr("retry %1: %2").arg(p.attempt - 1).arg(state);
      colour = p.attempt > 1 ? QColor(255, 226, 160) : QColor(210, 225, 250);
    } else {
      state = tr("waiting");
    }
    positions_->item(r, kPosState)->setText(state);
    positions_->item(r, kPosAttempts)->setText(attempts > 0 ? QString::number(attempts) : QString());
    positions_->item(r, kPosReason)->setText(qs(row.reason));
    positions_->item(r, kPosReason)->setToolTip(qs(row.reason));
    for (int col = 0; col < kPosColumns; ++col) positions_->item(r, col)->setBackground(colour.isValid() ? QBrush(colour) : QBrush());
  }
}

void CalibrationPages::poll() {
  if (!wizard_) return;
  const rig::WizardProgress p = wizard_->progress();
  std::vector<rig::WizardLogEntry> entries;
  log_seen_ = wizard_->log_since(log_seen_, entries);
  for (const rig::WizardLogEntry& e : entries) {
    if (e.position < 0 || e.position >= static_cast<int>(rows_.size())) continue;
    RowLog& row = rows_[static_cast<std::size_t>(e.position)];
    if (e.problem != rig::PositionProblem::kNone) {
      ++row.retries;
      row.reason = without_position(e.text);
    } else if (e.text.find(" samples kept") != std::string::npos) {
      row.done = true;
    } else if (ends_with(e.text, "skipped, as asked")) {
      row.skipped = true;
    }
  }
  last_ = p;
  update_rows(p);
  bar_->setValue(static_cast<int>(std::lround(std::clamp(p.fraction, 0.0, 1.0) * kBarSteps)));
  // While asking, the question is shown once, above its answers.
  std::string line = p.state == rig::WizardState::kAsking ? std::string("asking: a position failed its retries")
                                                          : fmt::format("{}: {}", rig::to_string(p.state), p.message);
  if (!terminal(p.state)) {
    line += fmt::format(" — {} of {} positions done, {} retries, about {} left", p.done, p.positions, p.retries,
                        wizard_duration_text(p.time_left_s));
  }
  progress_label_->setText(qs(line));
  progress_label_->setStyleSheet(p.state == rig::WizardState::kFailed || p.state == rig::WizardState::kFaulted
                                     ? QString::fromLatin1(kProblemStyle)
                                     : QString());
  question_box_->setVisible(p.state == rig::WizardState::kAsking);
  question_label_->setText(qs(p.question));
  skip_->setEnabled(p.skip_possible);
  pause_->setText(p.state == rig::WizardState::kPaused ? tr("Resume") : tr("Pause"));
  pause_->setEnabled(!terminal(p.state));
  if (wizard_->finished() && !finished_signalled_) {
    finished_signalled_ = true;
    wizard_->join();
    const bool done = result() != nullptr;
    if (done) fill_results();
    emit finished(done);
    if (cancelling_) {
      wizard_.reset();
      cancelling_ = false;
      stack_->setCurrentIndex(kPlanPage);
      recheck();
      check_label_->setText(tr("Cancelled: %1. Choose a plan and press Next to start again.").arg(qs(p.message)));
    }
  }
  update_buttons();
}

// ---------------------------------------------------------------------------------------------
// Page 3: results

QWidget* CalibrationPages::make_results_page() {
  auto* page = new QWidget(this);
  results_ = make_table(page, {tr("channel"), tr("scale k (counts per m/s²)"), tr("bias b (counts)"),
                               tr("misalignment (°)"), tr("tilt u (mrad)"), tr("tilt w (mrad)"),
                               tr("residual rms (counts)"), tr("outliers")});
  results_label_ = new QLabel(page);
  results_label_->setWordWrap(true);
  results_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  auto* v = new QVBoxLayout(page);
  v->addWidget(new QLabel(tr("<b>3. Results</b> — each parameter ± its standard error"), page));
  v->addWidget(results_, 1);
  v->addWidget(results_label_);
  return page;
}

const rig::CalibrationResult* CalibrationPages::result() const noexcept {
  return wizard_ && finished_signalled_ ? wizard_->result() : nullptr;
}

void CalibrationPages::fill_results() {
  const rig::CalibrationResult* r = result();
  if (r == nullptr) return;
  const estimators::CalibrationFit& fit = r->fit;
  const estimators::Block& block = session_.block();
  const int n = block.channel_count();
  results_->setRowCount(n);
  for (int c = 0; c < n; ++c) {
    const estimators::ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
    const rig::CalibrationChannel& fc = r->file.channels[static_cast<std::size_t>(c)];
    results_->setItem(c, 0, cell(qs(block.channel_label(c))));
    results_->setItem(c, 1, cell(qs(wizard_with_se(ch.scale_counts_per_mps2, ch.se[estimators::kScale]))));
    results_->setItem(c, 2, cell(qs(wizard_with_se(ch.bias_counts, ch.se[estimators::kBias]))));
    results_->setItem(c, 3, cell(qs(wizard_with_se(ch.misalignment_rad * kRadToDeg, rig::misalignment_se_rad(fc) * kRadToDeg))));
    results_->setItem(c, 4, cell(qs(wizard_with_se(ch.tilt_u_rad * 1e3, ch.se[estimators::kTiltU] * 1e3))));
    results_->setItem(c, 5, cell(qs(wizard_with_se(ch.tilt_w_rad * 1e3, ch.se[estimators::kTiltW] * 1e3))));
    results_->setItem(c, 6, cell(qs(fmt::format("{:.3g}", ch.residual_rms_counts))));
    results_->setItem(c, 7, cell(QString::number(static_cast<qulonglong>(ch.outliers.size()))));
  }
  // The fit's misfit test, the noise covariance and the table's offsets.
  std::string text = fmt::format("{} positions ({} skipped). Fit: χ² {:.2f} on {} degrees of freedom ({:.2f} per dof; "
                                 "misfit point {:.2f} per dof){}.",
                                 r->positions.size(), r->skipped.size(), fit.chi2, fit.dof,
                                 fit.dof > 0 ? fit.chi2 / fit.dof : 0.0, fit.chi2_per_dof_threshold,
                                 fit.se_inflation > 1.0 ? fmt::format("; standard errors × {:.2f}", fit.se_inflation)
                                                        : std::string());
  const MatNN& R = r->file.R_counts2;
  double lo = INFINITY;
  double hi = 0.0;
  double rho_max = 0.0;
  std::string pair = "-";
  for (int i = 0; i < n; ++i) {
    lo = std::min(lo, std::sqrt(R(i, i)));
    hi = std::max(hi, std::sqrt(R(i, i)));
    for (int j = i + 1; j < n; ++j) {
      const double rho = R(i, j) / std::sqrt(R(i, i) * R(j, j));
      if (std::abs(rho) > std::abs(rho_max)) {
        rho_max = rho;
        pair = block.channel_label(i) + ", " + block.channel_label(j);
      }
    }
  }
  text += fmt::format("\nNoise (from {} samples in {} positions, {} degrees of freedom): σ {:.3g} … {:.3g} counts per "
                      "sample; largest correlation between channels {:+.3f} ({}); c {:.3f} … {:.3f}.",
                      r->noise.samples, r->noise.segments, number_text(r->file.R_dof), lo, hi, rho_max, pair,
                      r->file.c.minCoeff(), r->file.c.maxCoeff());
  if (fit.table_offsets) {
    const auto& o = *fit.table_offsets;
    text += fmt::format("\nTable offsets: roll {} °, pitch {} ° (the base's tilt and the roll encoder's zero).",
                        wizard_with_se(o.value.roll_rad * kRadToDeg, o.se[0] * kRadToDeg),
                        wizard_with_se(o.value.pitch_rad * kRadToDeg, o.se[1] * kRadToDeg));
  }
  results_label_->setText(qs(text));
}

// ---------------------------------------------------------------------------------------------
// Page 4: compare with the previous file, and save

QWidget* CalibrationPages::make_save_page() {
  auto* page = new QWidget(this);
  previous_ = new QLineEdit(qs(bench_.previous_calibration), page);
  previous_->setPlaceholderText(tr("the previous calibration file of this block"));
  auto* browse = new QPushButton(tr("Browse…"), page);
  auto* compare = new QPushButton(tr("Compare"), page);
  auto* row = new QHBoxLayout;
  row->addWidget(new QLabel(tr("Previous file"), page));
  row->addWidget(previous_, 1);
  row->addWidget(browse);
  row->addWidget(compare);
  diff_ = make_table(page, {tr("channel"), tr("parameter"), tr("previous (A)"), tr("this (B)"), tr("B − A"), tr("z"),
                            QStringLiteral("!")});
  diff_label_ = new QLabel(page);
  diff_label_->setWordWrap(true);
  diff_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  auto* save = new QPushButton(tr("Save calibration…"), page);
  save_label_ = new QLabel(page);
  save_label_->setWordWrap(true);
  save_label_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  auto* save_row = new QHBoxLayout;
  save_row->addWidget(save);
  save_row->addWidget(save_label_, 1);
  auto* v = new QVBoxLayout(page);
  v->addWidget(new QLabel(tr("<b>4. Compare and save</b> — z = (B − A) / √(σ_A² + σ_B²); ! marks |z| > 3"), page));
  v->addLayout(row);
  v->addWidget(diff_, 1);
  v->addWidget(diff_label_);
  v->addLayout(save_row);
  connect(browse, &QPushButton::clicked, this, [this] { choose_previous(); });
  connect(compare, &QPushButton::clicked, this, [this] { (void)compare_with(previous_->text().trimmed()); });
  connect(previous_, &QLineEdit::returnPressed, this, [this] { (void)compare_with(previous_->text().trimmed()); });
  connect(save, &QPushButton::clicked, this, [this] { choose_save(); });
  return page;
}

void CalibrationPages::choose_previous() {
  const QString path = QFileDialog::getOpenFileName(this, tr("The previous calibration file"), previous_->text(),
                                                    tr("Calibration files (*.toml);;All files (*)"));
  if (path.isEmpty()) return;
  previous_->setText(path);
  (void)compare_with(path);
}

void CalibrationPages::choose_save() {
  const QString path = QFileDialog::getSaveFileName(this, tr("Save the calibration"), qs(bench_.save_path),
                                                    tr("Calibration files (*.toml);;All files (*)"));
  if (!path.isEmpty()) (void)save_to(path);
}

bool CalibrationPages::compare_with(const QString& path) {
  diff_->setRowCount(0);
  const rig::CalibrationResult* r = result();
  if (r == nullptr) {
    diff_label_->setText(tr("No calibration to compare yet."));
    return false;
  }
  previous_->setText(path);
  rig::CalibrationDiff d;
  rig::CalibrationFile a;
  try {
    a = rig::load_calibration_file(path.toStdString());
    d = rig::diff_calibrations(a, r->file);
  } catch (const rig::CalibrationFileError& e) {  // CalibrationMismatchError included
    diff_label_->setText(tr("Cannot compare with %1: %2").arg(path, qs(e.what())));
    diff_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
    return false;
  }
  diff_->setRowCount(static_cast<int>(d.changes.size()));
  const rig::ParameterChange* largest = nullptr;
  for (std::size_t i = 0; i < d.changes.size(); ++i) {
    const rig::ParameterChange& c = d.changes[i];
    const WizardShown s = wizard_shown(c.parameter);
    // Every figure to two significant digits of the combined uncertainty, as `cal diff` prints.
    const int digits = wizard_decimals_for(std::hypot(c.se_a, c.se_b) * s.factor);
    const auto fixed = [digits](double v, bool sign) {
      if (digits < 0) return (sign && v >= 0.0 ? "+" : "") + number_text(v);
      return sign ? fmt::format("{:+.{}f}", v, digits) : fmt::format("{:.{}f}", v, digits);
    };
    const int row = static_cast<int>(i);
    diff_->setItem(row, 0, cell(qs(c.label)));
    diff_->setItem(row, 1, cell(QString::fromUtf8(s.name)));
    diff_->setItem(row, 2, cell(qs(fixed(c.a * s.factor, false))));
    diff_->setItem(row, 3, cell(qs(fixed(c.b * s.factor, false))));
    diff_->setItem(row, 4, cell(qs(fixed(c.delta() * s.factor, true))));
    diff_->setItem(row, 5, cell(c.z ? qs(fmt::format("{:+.2f}", *c.z)) : QStringLiteral("-")));
    diff_->setItem(row, 6, cell(c.flagged ? QStringLiteral("!") : QString()));
    if (c.flagged) {
      for (int col = 0; col < diff_->columnCount(); ++col) diff_->item(row, col)->setBackground(QColor(255, 205, 205));
    }
    if (c.z && (largest == nullptr || std::abs(*c.z) > std::abs(*largest->z))) largest = &c;
  }
  std::string summary = fmt::format("A = {} ({}), B = this calibration. ", path.toStdString(), a.provenance.date_utc);
  if (d.flagged > 0) {
    summary += fmt::format("{} of {} changes beyond {}σ.", d.flagged, d.changes.size(), number_text(d.threshold_z));
  } else if (largest != nullptr) {
    summary += fmt::format("No change beyond {}σ among {} (largest |z| {:.2f}: {} {}).", number_text(d.threshold_z),
                           d.changes.size(), std::abs(*largest->z), largest->label, wizard_shown(largest->parameter).name);
  } else {
    summary += "No change can be judged: neither file states an uncertainty.";
  }
  diff_label_->setText(qs(summary));
  diff_label_->setStyleSheet(QString());
  return true;
}

bool CalibrationPages::save_to(const QString& path) {
  const rig::CalibrationResult* r = result();
  if (r == nullptr) {
    save_label_->setText(tr("No calibration to save yet."));
    return false;
  }
  try {
    rig::write_calibration_file(r->file, path.toStdString());
  } catch (const rig::CalibrationFileError& e) {
    save_label_->setText(tr("Cannot save %1: %2").arg(path, qs(e.what())));
    save_label_->setStyleSheet(QString::fromLatin1(kProblemStyle));
    return false;
  }
  save_label_->setText(tr("Saved %1").arg(path));
  save_label_->setStyleSheet(QString());
  emit saved(path);
  return true;
}

// ---------------------------------------------------------------------------------------------
// Navigation

int CalibrationPages::page() const noexcept { return stack_->currentIndex(); }

bool CalibrationPages::next() {
  switch (page()) {
    case kPlanPage: return start();
    case kProgressPage:
      if (result() == nullptr) return false;
      stack_->setCurrentIndex(kResultsPage);
      break;
    case kResultsPage:
      stack_->setCurrentIndex(kSavePage);
      if (!previous_->text().trimmed().isEmpty() && diff_->rowCount() == 0) (void)compare_with(previous_->text().trimmed());
      break;
    default: return false;
  }
  update_buttons();
  return true;
}

void CalibrationPages::back() {
  const int p = page();
  if (p == kProgressPage) {
    if (wizard_ && !wizard_->finished()) return;  // Cancel stops a running one
    wizard_.reset();
    stack_->setCurrentIndex(kPlanPage);
    recheck();
  } else if (p > kProgressPage) {
    stack_->setCurrentIndex(p - 1);
  }
  update_buttons();
}

void CalibrationPages::cancel() {
  if (wizard_ && !wizard_->finished()) {
    cancelling_ = true;
    wizard_->abort();  // poll() returns to the plan page once its thread has ended
  } else {
    wizard_.reset();
    stack_->setCurrentIndex(kPlanPage);
    recheck();
  }
  update_buttons();
}

void CalibrationPages::update_buttons() {
  const int p = page();
  const bool running = wizard_ && !wizard_->finished();
  back_->setEnabled(p > kPlanPage && !running);
  cancel_->setEnabled(running && !cancelling_);
  switch (p) {
    case kPlanPage: next_->setEnabled(!wizard_ && plan_ && check_ && check_->ok()); break;
    case kProgressPage: next_->setEnabled(result() != nullptr); break;
    case kResultsPage: next_->setEnabled(true); break;
    default: next_->setEnabled(false); break;
  }
  next_->setText(p == kPlanPage ? tr("Start >") : tr("Next >"));
}

}  // namespace redlab::gui
