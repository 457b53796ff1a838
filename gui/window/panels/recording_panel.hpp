#pragma once
// The recording panel: starts and stops a recording of the running Session into a session file
// (rig/recorder.hpp, rig/docs/session-file.md) with the lab, group and operator in its metadata,
// and shows the recorder's status: sets written, the file, and why it stopped if it did (a full
// disk, a file that exists) in plain words. Notes typed while recording go into the recording's
// event log (Recorder::note), as the dashboard's `n` key does.
//
// The Recorder is the same headless consumer `redlab run --record` and `redlab record` use; it
// writes on its own thread and never slows the Session. The panel only creates, starts and stops
// it (on the GUI thread: creating the file and the final commit are short disk writes) and reads
// its status each frame. The Session must be started before a recording starts and must outlive
// the panel (the panel stops its recording when destroyed). GUI thread only.

#include <memory>
#include <optional>

#include <QCheckBox>
#include <QLabel>
#include <QLineEdit>
#include <QListWidget>
#include <QPushButton>
#include <QWidget>

#include "redlab/rig/recorder.hpp"
#include "window/frame_view.hpp"

namespace redlab::gui {

class RecordingPanel final : public QWidget, public FrameView {
  Q_OBJECT
 public:
  /// `info`: what the front end knows about the bench (rig_file, calibration_file, seed,
  /// command_line; lab, group and operator_name fill the fields at first).
  RecordingPanel(rig::Session& session, rig::RecordingInfo info, QWidget* parent = nullptr);
  ~RecordingPanel() override;

  void show_frame(const Frame& frame) override;

  /// Starts a recording into the file field's path with the fields' lab, group and operator.
  /// False (and the reason shown) when it cannot: no file name, a file that exists (unless
  /// "replace" is ticked), no such folder, a session not started, a recording already running.
  bool start_recording();
  /// Stops the recording (the last batch is committed and the file closed). Nothing when none runs.
  void stop_recording();
  [[nodiscard]] bool recording() const noexcept { return recorder_ != nullptr; }
  /// The recorder while a recording runs (e.g. for a wizard's steps: Recorder::log), else null.
  [[nodiscard]] rig::Recorder* recorder() noexcept { return recorder_.get(); }
  /// The last recording's final status, once it stopped.
  [[nodiscard]] const std::optional<rig::RecorderStatus>& last_status() const noexcept { return last_; }

  [[nodiscard]] QLineEdit* file_edit() const noexcept { return file_; }
  [[nodiscard]] QLineEdit* lab_edit() const noexcept { return lab_; }
  [[nodiscard]] QLineEdit* group_edit() const noexcept { return group_; }
  [[nodiscard]] QLineEdit* operator_edit() const noexcept { return operator_; }
  [[nodiscard]] QCheckBox* replace_box() const noexcept { return replace_; }
  [[nodiscard]] QPushButton* start_button() const noexcept { return start_; }
  [[nodiscard]] QPushButton* stop_button() const noexcept { return stop_; }
  [[nodiscard]] QLineEdit* note_edit() const noexcept { return note_; }
  [[nodiscard]] QPushButton* note_button() const noexcept { return add_note_; }
  /// "recording to g3.sqlite: 1234 sets written, …".
  [[nodiscard]] QString status_text() const { return status_->text(); }
  /// Why the last start or recording failed, in red ("" when nothing went wrong).
  [[nodiscard]] QString problem_text() const { return problem_->text(); }

 signals:
  /// A recording started (true) or stopped (false), by the user or by a failed write.
  void recording_changed(bool recording);

 private:
  void add_note();
  void show_problem(const QString& text);
  void update_controls();
  void show_status(const rig::RecorderStatus& st, bool running);

  rig::Session& session_;
  rig::RecordingInfo info_;
  std::unique_ptr<rig::Recorder> recorder_;
  std::optional<rig::RecorderStatus> last_;
  int notes_{0};
  QLineEdit* file_;
  QPushButton* browse_;
  QLineEdit* lab_;
  QLineEdit* group_;
  QLineEdit* operator_;
  QCheckBox* replace_;
  QPushButton* start_;
  QPushButton* stop_;
  QLabel* status_;
  QLabel* problem_;
  QLineEdit* note_;
  QPushButton* add_note_;
  QListWidget* notes_list_;
};

}  // namespace redlab::gui
