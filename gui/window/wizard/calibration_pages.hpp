#pragma once
// The calibration wizard as pages: the window's face of the very state machine `redlab
// calibrate` drives (rig/calibration_wizard.hpp), on the window's Session.
//   1. Plan: a preset plan as calibrate offers it (6, 12, 24, optimal:N, or a plan file), the
//      collection time per position, the table's offsets fitted or not, the nonlinearity fitted
//      or not; the plan is resolved (rig::make_calibration_plan) and checked
//      (rig::check_calibration_plan: reachability and observability, the check calibrate runs
//      before the table moves) at every change. A refusal shows its reason and keeps Next off;
//      an accepted plan shows its positions and its predicted standard errors.
//   2. Progress: Next on the plan page makes and starts the CalibrationWizard. One row per
//      position with its state (waiting, moving, settling, capturing, done, skipped, retry with
//      the reason, asking), an overall progress bar and the wizard's message; pause, resume and
//      the question of a position that failed its retries (retry, skip, abort).
//   3. Results: per channel the scale factor, the bias, the misalignment and the axis' two tilts,
//      each ± its standard error, and the residual rms; the fit's χ² against its misfit point,
//      the noise covariance's summary (σ range, the strongest correlation between channels, c)
//      and the table's offsets when they were fitted.
//   4. Compare and save: rig::diff_calibrations (what `redlab cal diff` prints) of the previous
//      calibration file against this one, each change in units of its combined uncertainty,
//      |z| > 3 flagged; Save writes through rig::write_calibration_file (calibrate's writer) to
//      the file the dialog chose (cal.toml by default); a failure names the file and the reason.
// Cancel aborts the wizard (which stops a moving table) and goes back to the plan page once its
// thread has ended.
//
// Threads: GUI thread only. The wizard runs on its own thread; the pages poll its progress()
// and log_since() from a QTimer (every 100 ms) and send pause/resume/abort/answer, which never
// wait. Nothing here sleeps or blocks on the Session.

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <QString>
#include <QWidget>

#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/calibration_plan.hpp"
#include "redlab/rig/calibration_wizard.hpp"
#include "redlab/rig/session.hpp"

class QCheckBox;
class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QLineEdit;
class QProgressBar;
class QPushButton;
class QSpinBox;
class QStackedWidget;
class QTableWidget;
class QTimer;

namespace redlab::gui {

/// What a calibration of the window's bench needs to know besides its Session.
struct WizardBench {
  /// How the block is mounted on the table (v_inT = R_BtoT·v_inB).
  Mat3 R_BtoT{Mat3::Identity()};
  /// The table's limits (the rig's within the device's); nullopt when not known before the table
  /// is connected (a rig file without [table.limits]: the wizard checks the device's then).
  std::optional<rig::TableLimits> limits;
  /// What the calibration expects of the channels (rig::expected_channels).
  rig::ExpectedChannels expected;
  /// The wizard's options besides the plan's (speeds, settling, retries); the pages set fit's
  /// quadratic and table_offsets, expected and limits from the page and from this bench.
  rig::CalibrationWizardOptions options;
  /// The calibration file to compare with on the last page ("" none: the user may choose one).
  std::string previous_calibration;
  /// The save dialog's default file.
  std::string save_path{"cal.toml"};
};

/// The bench of `session` as `redlab calibrate` sets it up: the simulated rig's table limits (its
/// top speed for every move) or the rig file's, the mounting and rig name of its table link, and
/// the expected channels at its configured rate (100 Hz when it has none).
WizardBench wizard_bench(const rig::Session& session);

/// The plan page's choice, as calibrate's options.
struct WizardPlanChoice {
  std::string spec{"12"};  ///< "6", "12", "24", "optimal:N" or a plan file's path (--plan)
  double seconds{10.0};     ///< --seconds (s), > 0
  bool seconds_given{false};  ///< replaces a plan file's dwells
  bool table_offsets{false};  ///< --table-offsets
  bool quadratic{false};      ///< --quadratic
};

class CalibrationPages : public QWidget {
  Q_OBJECT

 public:
  enum Page : int { kPlanPage = 0, kProgressPage = 1, kResultsPage = 2, kSavePage = 3 };

  /// `session` (started by the window) must outlive the pages.
  CalibrationPages(rig::Session& session, WizardBench bench, QWidget* parent = nullptr);
  ~CalibrationPages() override;
  CalibrationPages(const CalibrationPages&) = delete;
  CalibrationPages& operator=(const CalibrationPages&) = delete;

  /// Sets the plan page's controls and checks the plan (what a change of a control does).
  void set_plan_choice(const WizardPlanChoice& choice);
  [[nodiscard]] WizardPlanChoice plan_choice() const;
  /// The check of the chosen plan; nullopt when it could not even be resolved (plan_refusal() says why).
  [[nodiscard]] const std::optional<rig::PlanCheck>& plan_check() const noexcept { return check_; }
  /// Why the chosen plan is refused ("" when it is accepted).
  [[nodiscard]] QString plan_refusal() const;

  [[nodiscard]] int page() const noexcept;
  /// Next: on the plan page starts the wizard (false, with the reason shown, when refused).
  bool next();
  void back();
  /// Aborts a running wizard (the table stops), then returns to the plan page.
  void cancel();

  /// The running or finished wizard (null before Next on the plan page, and after Cancel).
  [[nodiscard]] const rig::CalibrationWizard* wizard() const noexcept { return wizard_.get(); }
  /// The result once the wizard is done and the pages have shown it (finished() emitted); null before.
  [[nodiscard]] const rig::CalibrationResult* result() const noexcept;

  /// Compares the result with the calibration file at `path` (the last page's table). False with
  /// the reason shown (a file that does not read, or one for another block).
  bool compare_with(const QString& path);
  /// Writes the result to `path` with calibrate's writer. False with the file and the reason shown.
  bool save_to(const QString& path);

  /// Reads the wizard's progress and log into the progress page (the timer calls it).
  void poll();

  // The controls and tables, for the window's layout and for tests.
  [[nodiscard]] QPushButton* next_button() const noexcept { return next_; }
  [[nodiscard]] QPushButton* back_button() const noexcept { return back_; }
  [[nodiscard]] QPushButton* cancel_button() const noexcept { return cancel_; }
  [[nodiscard]] QLabel* check_label() const noexcept { return check_label_; }
  [[nodiscard]] QTableWidget* positions_table() const noexcept { return positions_; }
  [[nodiscard]] QProgressBar* progress_bar() const noexcept { return bar_; }
  [[nodiscard]] QLabel* progress_label() const noexcept { return progress_label_; }
  [[nodiscard]] QTableWidget* results_table() const noexcept { return results_; }
  [[nodiscard]] QLabel* results_label() const noexcept { return results_label_; }
  [[nodiscard]] QTableWidget* diff_table() const noexcept { return diff_; }
  [[nodiscard]] QLabel* diff_label() const noexcept { return diff_label_; }
  [[nodiscard]] QLabel* save_label() const noexcept { return save_label_; }

  /// Columns of the positions table.
  enum PositionColumn : int { kPosName = 0, kPosAngles, kPosState, kPosAttempts, kPosReason, kPosColumns };

 signals:
  /// The wizard finished: done (a result), aborted or failed.
  void finished(bool done);
  /// A calibration file was written.
  void saved(const QString& path);

 private:
  /// Per position, what the log said of it.
  struct RowLog {
    bool done{false};
    bool skipped{false};
    int retries{0};
    std::string reason;  ///< the newest retry's or failure's reason
  };

  QWidget* make_plan_page();
  QWidget* make_progress_page();
  QWidget* make_results_page();
  QWidget* make_save_page();
  void recheck();
  void show_check();
  bool start();
  void fill_positions_table();
  void update_rows(const rig::WizardProgress& p);
  void fill_results();
  void update_buttons();
  void choose_plan_file();
  void choose_previous();
  void choose_save();

  rig::Session& session_;
  WizardBench bench_;
  std::optional<rig::CalibrationPlan> plan_;
  std::optional<rig::PlanCheck> check_;
  QString plan_error_;  ///< why the plan could not be resolved
  std::unique_ptr<rig::CalibrationWizard> wizard_;
  std::uint64_t log_seen_{0};
  std::vector<RowLog> rows_;
  bool finished_signalled_{false};
  bool cancelling_{false};
  rig::WizardProgress last_{};

  QStackedWidget* stack_{nullptr};
  QPushButton* back_{nullptr};
  QPushButton* next_{nullptr};
  QPushButton* cancel_{nullptr};
  // plan page
  QComboBox* plan_box_{nullptr};
  QSpinBox* optimal_n_{nullptr};
  QLineEdit* plan_file_{nullptr};
  QPushButton* plan_file_button_{nullptr};
  QDoubleSpinBox* seconds_{nullptr};
  QCheckBox* offsets_{nullptr};
  QCheckBox* quadratic_{nullptr};
  QLabel* check_label_{nullptr};
  QTableWidget* prediction_{nullptr};
  // progress page
  QTableWidget* positions_{nullptr};
  QProgressBar* bar_{nullptr};
  QLabel* progress_label_{nullptr};
  QPushButton* pause_{nullptr};
  QWidget* question_box_{nullptr};
  QLabel* question_label_{nullptr};
  QPushButton* retry_{nullptr};
  QPushButton* skip_{nullptr};
  QPushButton* abort_{nullptr};
  // results page
  QTableWidget* results_{nullptr};
  QLabel* results_label_{nullptr};
  // compare and save page
  QLineEdit* previous_{nullptr};
  QTableWidget* diff_{nullptr};
  QLabel* diff_label_{nullptr};
  QLabel* save_label_{nullptr};
  QTimer* timer_{nullptr};
};

}  // namespace redlab::gui
