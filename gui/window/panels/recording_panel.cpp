#include "window/panels/recording_panel.hpp"

#include <QFileDialog>
#include <QFormLayout>
#include <QGroupBox>
#include <QHBoxLayout>
#include <QVBoxLayout>

#include <exception>
#include <filesystem>
#include <system_error>
#include <string>

#include <fmt/format.h>

#include "window/panels/panel_support.hpp"

namespace redlab::gui {

RecordingPanel::RecordingPanel(rig::Session& session, rig::RecordingInfo info, QWidget* parent)
    : QWidget(parent), session_(session), info_(std::move(info)) {
  auto* layout = new QVBoxLayout(this);

  auto* file_box = new QGroupBox("Session file", this);
  auto* form = new QFormLayout(file_box);
  auto* file_row = new QHBoxLayout();
  file_ = new QLineEdit(file_box);
  file_->setPlaceholderText("e.g. group3.sqlite");
  file_->setToolTip("The session file to record into (a new file; see rig/docs/session-file.md).");
  browse_ = new QPushButton("Browse…", file_box);
  browse_->setToolTip("Choose where to save the session file.");
  file_row->addWidget(file_);
  file_row->addWidget(browse_);
  form->addRow("File", file_row);
  lab_ = new QLineEdit(QString::fromStdString(info_.lab), file_box);
  lab_->setToolTip("The lab, kept in the file's metadata.");
  group_ = new QLineEdit(QString::fromStdString(info_.group), file_box);
  group_->setToolTip("Your group, kept in the file's metadata.");
  operator_ = new QLineEdit(QString::fromStdString(info_.operator_name), file_box);
  operator_->setToolTip("Who runs the bench, kept in the file's metadata.");
  form->addRow("Lab", lab_);
  form->addRow("Group", group_);
  form->addRow("Operator", operator_);
  replace_ = new QCheckBox("Replace the file if it exists", file_box);
  replace_->setToolTip("Unticked, a recording never overwrites a file that is already there.");
  form->addRow(replace_);
  layout->addWidget(file_box);

  auto* control_box = new QGroupBox("Recording", this);
  auto* control_col = new QVBoxLayout(control_box);
  auto* buttons = new QHBoxLayout();
  start_ = new QPushButton("Start recording", control_box);
  start_->setToolTip("Record every sample set, event and table poll from now on into the file.");
  stop_ = new QPushButton("Stop recording", control_box);
  stop_->setToolTip("Write the last batch and close the file; the session goes on.");
  buttons->addWidget(start_);
  buttons->addWidget(stop_);
  control_col->addLayout(buttons);
  status_ = new QLabel("not recording", control_box);
  status_->setWordWrap(true);
  status_->setToolTip("What the recorder has written so far.");
  problem_ = new QLabel(control_box);
  problem_->setObjectName("recording_problem");
  problem_->setWordWrap(true);
  problem_->setStyleSheet(QString("color: %1; font-weight: bold;").arg(kProblemColour));
  problem_->hide();
  control_col->addWidget(status_);
  control_col->addWidget(problem_);
  layout->addWidget(control_box);

  auto* note_box = new QGroupBox("Notes", this);
  auto* note_col = new QVBoxLayout(note_box);
  auto* note_row = new QHBoxLayout();
  note_ = new QLineEdit(note_box);
  note_->setPlaceholderText("what you just did or saw");
  note_->setToolTip("A note for the recording's event log, stamped with the session time (Enter adds it).");
  add_note_ = new QPushButton("Add note", note_box);
  add_note_->setToolTip("Put the note into the recording's event log.");
  note_row->addWidget(note_);
  note_row->addWidget(add_note_);
  notes_list_ = new QListWidget(note_box);
  notes_list_->setToolTip("The notes of this recording.");
  notes_list_->setMaximumHeight(90);
  note_col->addLayout(note_row);
  note_col->addWidget(notes_list_);
  layout->addWidget(note_box);
  layout->addStretch(1);

  connect(browse_, &QPushButton::clicked, this, [this] {
    const QString f = QFileDialog::getSaveFileName(this, "Record into", file_->text(), "Session files (*.sqlite)");
    if (!f.isEmpty()) file_->setText(f);
  });
  connect(start_, &QPushButton::clicked, this, [this] { (void)start_recording(); });
  connect(stop_, &QPushButton::clicked, this, [this] { stop_recording(); });
  connect(add_note_, &QPushButton::clicked, this, [this] { add_note(); });
  connect(note_, &QLineEdit::returnPressed, this, [this] { add_note(); });
  update_controls();
}

RecordingPanel::~RecordingPanel() {
  if (recorder_) recorder_->stop();
}

bool RecordingPanel::start_recording() {
  if (recorder_) {
    show_problem("A recording is already running: stop it first.");
    return false;
  }
  const std::string path = file_->text().trimmed().toStdString();
  if (path.empty()) {
    show_problem("Give a file name for the recording (e.g. group3.sqlite).");
    return false;
  }
  rig::RecordingInfo info = info_;
  info.lab = lab_->text().trimmed().toStdString();
  info.group = group_->text().trimmed().toStdString();
  info.operator_name = operator_->text().trimmed().toStdString();
  if (info.command_line.empty()) info.command_line = "redlab gui (recording panel)";
  rig::RecorderOptions options;
  options.overwrite = replace_->isChecked();
  std::unique_ptr<rig::Recorder> r;
  try {
    r = std::make_unique<rig::Recorder>(session_, path, info, options);
  } catch (const rig::SessionFileError& e) {
    show_problem(QString::fromStdString(fmt::format(
        "The recording did not start: {}{}", e.what(),
        e.problem() == rig::SessionFileError::Problem::kExists
            ? " (here: choose another file name, or tick \"Replace the file if it exists\")"
            : "")));
    return false;
  } catch (const std::exception& e) {
    show_problem(QString::fromStdString(fmt::format("The recording did not start: {}", e.what())));
    return false;
  }
  try {
    r->start();
  } catch (const std::exception& e) {
    // The file was just created and holds no sample set: nothing recorded is lost with it.
    r->stop();
    r.reset();
    std::error_code ec;
    std::filesystem::remove(path, ec);
    show_problem(QString::fromStdString(fmt::format("The recording did not start: {}", e.what())));
    return false;
  }
  recorder_ = std::move(r);
  problem_->clear();
  problem_->hide();
  notes_ = 0;
  notes_list_->clear();
  last_.reset();
  show_status(recorder_->status(), true);
  update_controls();
  emit recording_changed(true);
  return true;
}

void RecordingPanel::stop_recording() {
  if (!recorder_) return;
  recorder_->stop();
  last_ = recorder_->status();
  recorder_.reset();
  show_status(*last_, false);
  if (last_->state == rig::RecorderState::kFailed) show_problem(QString::fromStdString(last_->message));
  update_controls();
  emit recording_changed(false);
}

void RecordingPanel::add_note() {
  const QString text = note_->text().trimmed();
  if (text.isEmpty()) return;
  if (!recorder_) {
    show_problem("Notes go into a recording: start one first.");
    return;
  }
  const double t_s = session_.now_s();
  recorder_->note(text.toStdString());
  ++notes_;
  notes_list_->insertItem(0, QString::fromStdString(fmt::format("t = {:.1f} s: ", t_s)) + text);
  note_->clear();
}

void RecordingPanel::show_frame(const Frame& /*frame*/) {
  if (!recorder_) return;
  const rig::RecorderStatus st = recorder_->status();
  if (st.state == rig::RecorderState::kFailed) {
    // The recording stopped by itself (a full disk …); the session goes on. Close it here.
    stop_recording();
    return;
  }
  show_status(st, true);
}

void RecordingPanel::show_problem(const QString& text) {
  problem_->setText(text);
  problem_->setVisible(!text.isEmpty());
}

void RecordingPanel::update_controls() {
  const bool on = recorder_ != nullptr;
  start_->setEnabled(!on);
  stop_->setEnabled(on);
  for (QWidget* w : {static_cast<QWidget*>(file_), static_cast<QWidget*>(browse_), static_cast<QWidget*>(lab_),
                     static_cast<QWidget*>(group_), static_cast<QWidget*>(operator_), static_cast<QWidget*>(replace_)}) {
    w->setEnabled(!on);
  }
  note_->setEnabled(on);
  add_note_->setEnabled(on);
}

void RecordingPanel::show_status(const rig::RecorderStatus& st, bool running) {
  const std::string file = running ? recorder_->path().string() : file_->text().toStdString();
  const rig::RecorderCounts& c = st.counts;
  std::string text =
      running ? fmt::format("recording to {}: {} sample sets written, {} events (notes: {})", file, c.sets, c.events, notes_)
              : fmt::format("{} {}: {} sample sets, {} events (notes: {})", st.state == rig::RecorderState::kFailed
                                                                             ? "recording stopped early,"
                                                                             : "recorded",
                            file, c.sets, c.events, notes_);
  if (c.tap_dropped > 0) {
    text += fmt::format("; {} sets dropped because the disk was too slow", c.tap_dropped);
  }
  status_->setText(QString::fromStdString(text));
  status_->setStyleSheet(c.tap_dropped > 0 ? QString("color: %1;").arg(kWarningColour) : QString());
}

}  // namespace redlab::gui
