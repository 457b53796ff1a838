#pragma once
// The replay panel: a session file (rig/docs/session-file.md) played back through a Session and
// the same pipeline as a live bench (rig/session_replay.hpp), with a player's controls: open,
// play, pause, speed (0.25× … 8×, or as fast as the pipeline goes), and seek to a session time.
// The panel owns the replay's Session and says so with sessionChanged(): the window then shows
// that Session as it would a live one (its snapshots, its events, its clock).
//
// What the controls promise (they act on the replay's feed, rig/replay_source.hpp):
// - Pause stops the feed handing out sets; the pipeline drains what it has, so the session
//   clock, the time label and every view stop at the last set processed. Play goes on with the
//   next set: nothing is skipped or played twice.
// - Seek is exact, not approximate: the estimators have memory (the Kalman filters' state, the
//   detector's CUSUM), so standing at time T means having processed every set before T. A seek
//   forward lets the running replay go as fast as the pipeline takes the sets up to the last
//   set before T; a seek backward starts a new replay of the file (a new Session, from the first
//   set) that does the same. Either way the replay then pauses with the first set at or after T
//   next, and from there every estimate is, bit for bit, what an unpaused replay gives at that
//   set (tests/rig/test_replay_control.cpp). While a seek runs, seeking() is true: the window
//   may skip drawing; the estimates it would draw are on their way to T.
// - A file that is not a readable session, or a damaged one, is refused in plain words (the
//   reader's message, naming the file) in the panel's message line; a replay that stops on a
//   damaged set says so there too. Nothing is hidden in a log.
//
// Threads: GUI thread only. It never waits on the pipeline: a QTimer polls the feed and the
// Session (about 20 times a second). Opening a file and a seek backward start a Session on the
// GUI thread (as the window's live Session is started), which reads the file's header and polls.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include <QString>
#include <QWidget>

#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_replay.hpp"

class QComboBox;
class QLabel;
class QPushButton;
class QSlider;
class QTimer;

namespace redlab::gui {

/// The speeds the speed box offers (recorded seconds per second); "fast" is the last entry.
inline constexpr double kReplaySpeeds[] = {0.25, 0.5, 1.0, 2.0, 4.0, 8.0};

class ReplayPanel : public QWidget {
  Q_OBJECT

 public:
  explicit ReplayPanel(QWidget* parent = nullptr);
  ~ReplayPanel() override;
  ReplayPanel(const ReplayPanel&) = delete;
  ReplayPanel& operator=(const ReplayPanel&) = delete;

  /// Opens `path` and starts its replay paused at its first set (press play, or play()). True
  /// when it replays; false when refused, with the reason in message() (the replay that ran
  /// before, if any, goes on).
  bool open_file(const QString& path);
  /// The open button's dialog, then open_file().
  void choose_file();

  /// Plays from where it stands (from the start again once the replay has ended).
  void play();
  void pause();
  /// Recorded seconds per wall-clock second (> 0, finite; false otherwise and nothing changes).
  bool set_speed(double speed);
  /// As fast as the pipeline takes the sets.
  void set_fast();
  /// Seeks to session time `t_s` (clamped to the recording's first and last set) and pauses there.
  void seek(double t_s);

  /// The replay's Session (null before a file is open). It lives until sessionChanged() names another.
  [[nodiscard]] rig::Session* session() const noexcept { return session_.get(); }
  [[nodiscard]] bool is_open() const noexcept { return session_ != nullptr; }
  /// The player is paused (by pause(), a seek, or at the start), or nothing is open.
  [[nodiscard]] bool paused() const noexcept;
  /// A seek is running towards its time.
  [[nodiscard]] bool seeking() const noexcept;
  /// Every set of the file has been replayed.
  [[nodiscard]] bool at_end() const noexcept;
  /// Session seconds of the replay clock (the newest set processed), and of the recording's first
  /// and last sets (0 with nothing open).
  [[nodiscard]] double clock_s() const noexcept;
  [[nodiscard]] double first_s() const noexcept { return first_s_; }
  [[nodiscard]] double last_s() const noexcept { return last_s_; }
  /// The message line: why a file was refused or a replay stopped, or what is open ("" at first).
  [[nodiscard]] QString message() const;
  /// The time label's text: "12.34 s / 60.00 s".
  [[nodiscard]] QString time_text() const;

  // The controls, for the window's layout and for tests.
  [[nodiscard]] QPushButton* open_button() const noexcept { return open_button_; }
  [[nodiscard]] QPushButton* play_button() const noexcept { return play_button_; }
  [[nodiscard]] QComboBox* speed_box() const noexcept { return speed_box_; }
  [[nodiscard]] QSlider* seek_slider() const noexcept { return slider_; }
  [[nodiscard]] QLabel* time_label() const noexcept { return time_label_; }
  [[nodiscard]] QLabel* file_label() const noexcept { return file_label_; }
  [[nodiscard]] QLabel* message_label() const noexcept { return message_label_; }

  /// Updates the labels, the slider and the play button from the feed (the timer calls it).
  void refresh();

 signals:
  /// The replay's Session changed (a file opened, a seek backward): the window shows `session`
  /// from now on. The previous Session is stopped and destroyed right after this returns.
  void sessionChanged(redlab::rig::Session* session);

 private:
  /// A new replay of the open file, paused before `t_s` (its first set when t_s ≤ first_s_).
  /// False with the reason in the message line when its Session does not start.
  bool restart_at(double t_s);
  void show_message(const QString& text, bool problem);
  void on_speed_chosen(int index);
  void apply_pacing(rig::ReplayFeed& feed) const;
  [[nodiscard]] double slider_to_s(int value) const noexcept;
  [[nodiscard]] int s_to_slider(double t_s) const noexcept;

  std::unique_ptr<rig::SessionReplay> replay_;
  std::unique_ptr<rig::Session> session_;
  std::shared_ptr<rig::ReplayFeed> feed_;
  double first_s_{0.0};
  double last_s_{0.0};
  double speed_{1.0};
  bool fast_{false};
  bool failed_{false};  ///< the replay stopped on a damaged set (shown until the next open or seek)

  QPushButton* open_button_{nullptr};
  QLabel* file_label_{nullptr};
  QPushButton* play_button_{nullptr};
  QComboBox* speed_box_{nullptr};
  QSlider* slider_{nullptr};
  QLabel* time_label_{nullptr};
  QLabel* message_label_{nullptr};
  QTimer* timer_{nullptr};
};

}  // namespace redlab::gui
