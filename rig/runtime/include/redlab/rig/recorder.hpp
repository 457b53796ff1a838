#pragma once
/// The recorder: one more consumer of the Session (session.hpp) that writes the session to a
/// session file (session_file.hpp, rig/docs/session-file.md) on a thread of its own. It takes
/// every raw sample set from a SampleTap (sample_tap.hpp), the new events from events_since(),
/// every poll of the table with its stamp from the table's track (TableTrack, read lock-free),
/// the table's state and the link counters from snapshot(), and commits them in batches; the
/// pipeline's settings (SessionEstimation) go into the file when it is created, so that a replay
/// rebuilds the same pipeline and the same truth.
///
/// Promises:
///   - Every set the tap delivers is written, in order; a batch is committed at most
///     RecorderOptions::commit_period (≤ 200 ms) after the one before. A process killed at any
///     moment loses only the batch it had not committed (at most commit_period of sets, plus the
///     sets still waiting in the tap); what was committed stays intact (session_file.hpp).
///   - It never slows acquisition: it reads only the lock-free tap and the Session's snapshots and
///     log. When it falls behind (a slow or stalled disk), the tap's 16 384 sets (8 s at 2 kHz)
///     absorb it; beyond that the tap drops sets, which is counted (RecorderCounts::tap_dropped),
///     written as a recorder event, and kept in the link_stats rows. How full the tap got is
///     RecorderCounts::max_queue_depth.
///   - A write that fails (a full disk, the file-size limit, an I/O error, a lock another program
///     held too long) stops the recording, never the session: the open batch is rolled back, the
///     tap is closed, the state becomes kFailed, and RecorderStatus::message says so, e.g.
///     "recording stopped: disk full writing g3.sqlite after 12000 sets (No space left on device);
///     what was written is intact …". The committed batches stay readable.
///   - Constructing a Recorder ignores SIGXFSZ when it has its default disposition (which would
///     end the process): a file-size limit (ulimit -f, RLIMIT_FSIZE) then fails the write with
///     EFBIG, reported as a full disk.
///
/// Lifecycle: construct (creates the file and opens the tap; any time, before Session::start()
/// too, so that the recording holds the session's very first set) → start() (once the session
/// has started: starts the thread) → stop() (drains the tap and the log, writes the last table
/// state and link counters and the end time, commits, closes the file and the tap). Stop the
/// session before the recorder to record everything up to its end; stop the recorder before the
/// Session is destroyed. The destructor calls stop().
///
/// Threads: the recorder thread alone touches the file and the tap. status(), note() and log()
/// may be called from any thread: counts come through a SnapshotChannel (never torn, never
/// waiting), the state through an atomic (the message is written once, before the state that
/// announces it), notes through a queue under a mutex held for a push or a swap.
/// start()/stop() belong to one owning thread.

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "redlab/rig/sample_tap.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/snapshot_channel.hpp"

namespace redlab::rig {

/// What the front end knows about the recording that the Session does not.
struct RecordingInfo {
  std::string lab;
  std::string group;
  std::string operator_name;
  /// The rig file the session was made from (embedded in the file); "" for the simulated rig.
  std::string rig_file;
  /// The calibration file the session converts with (embedded); "" when it converts nominally.
  std::string calibration_file;
  /// The simulated rig's seed; none for a real rig.
  std::optional<std::uint64_t> seed;
  /// What started the recording ("redlab record --seconds 60 --out g3.sqlite"), for the record.
  std::string command_line;
};

/// Counts of one recording, as one consistent copy.
struct RecorderCounts {
  std::uint64_t sets{0};          ///< sets committed to the file
  std::uint64_t batches{0};       ///< batches (transactions) committed
  std::uint64_t events{0};        ///< events committed (Session events, notes, the recorder's own)
  std::uint64_t table_states{0};  ///< table states committed
  std::uint64_t link_stats{0};    ///< link statistics rows committed
  bool have_sets{false};
  std::uint32_t last_seq{0};      ///< sequence number of the last committed set
  std::int64_t last_host_ns{0};   ///< its host time (CLOCK_MONOTONIC ns)
  std::uint64_t tap_delivered{0};  ///< sets the tap took from the pipeline so far
  std::uint64_t tap_dropped{0};    ///< sets the tap refused because the recorder fell behind
  std::uint64_t max_queue_depth{0};  ///< most sets found waiting in the tap at one drain
  double last_commit_s{0.0};      ///< session time of the last commit (s)
};

enum class RecorderState : std::uint8_t {
  kReady,      ///< constructed, file created, not started
  kRecording,  ///< its thread runs
  kStopped,    ///< stop() closed the file
  kFailed,     ///< a write failed: the recording stopped (message), the session goes on
};
/// "ready", "recording", "stopped", "failed".
const char* to_string(RecorderState state) noexcept;

struct RecorderStatus {
  RecorderState state{RecorderState::kReady};
  RecorderCounts counts{};
  /// Why the recording stopped when kFailed ("recording stopped: disk full writing …"); "" otherwise.
  std::string message;
};

struct RecorderOptions {
  /// Longest time between two commits (1 … 200 ms): what a process kill may lose.
  std::chrono::milliseconds commit_period{200};
  /// How often the thread drains the tap, reads the log and samples the table's state (1 ms …
  /// commit_period). The table is polled every 50 ms, so a shorter period records every poll's
  /// state; a longer one records one in every period.
  std::chrono::milliseconds poll_period{50};
  /// How often a link_stats row is written (≥ poll_period); one more at the end.
  std::chrono::milliseconds link_stats_period{1000};
  /// Replace an existing file instead of refusing it (SessionFileWriter::Options::overwrite).
  bool overwrite{false};
  /// How long a write waits for a lock another program holds on the file (ms). The tap absorbs
  /// up to 8 s at 2 kHz, so keep it well below.
  int busy_timeout_ms{2000};
  /// Called on the recorder thread after each committed batch with the counts it committed.
  /// Must not block (it delays the next batch) and must not call stop().
  std::function<void(const RecorderCounts&)> on_commit;
};

class Recorder {
 public:
  /// Creates the session file `path` for `session` (metadata from the session's configuration and
  /// `info`; the calibration and rig files named there are embedded) and opens a tap. Throws
  /// SessionFileError when the file cannot be created (it exists, no such folder, …) or a file
  /// named in `info` cannot be read (kNotFound), std::invalid_argument for options out of range,
  /// and std::runtime_error when the session has no free tap.
  Recorder(Session& session, const std::filesystem::path& path, RecordingInfo info, RecorderOptions options = {});
  ~Recorder();
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  /// Starts the recorder thread; the session must have been started. Throws std::logic_error
  /// when it was not, or when the recorder was started before.
  void start();
  /// Stops the thread after a last batch (see the lifecycle), or closes the file of a recorder
  /// that was never started. Idempotent; never throws.
  void stop() noexcept;

  /// A note typed during the session, stamped now on the session clock (any thread).
  void note(std::string text);
  /// An event of another consumer (kWizard: a calibration wizard's step), stamped now (any thread).
  void log(RecordedEventKind kind, std::string source, std::string text);

  /// State, counts and message, from any thread.
  [[nodiscard]] RecorderStatus status() const;
  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }

 private:
  void run() noexcept;
  /// One pass: drain the tap, the log and the notes, sample the table, and write them into the
  /// open batch; `final` also writes a link_stats row whatever the time.
  void turn(bool final);
  void commit_batch();
  void publish();
  void finish(RecorderState state, std::string message) noexcept;

  Session& session_;
  std::filesystem::path path_;
  RecorderOptions options_;
  std::shared_ptr<SampleTap> tap_;
  std::unique_ptr<SessionFileWriter> writer_;
  bool from_start_{false};  ///< the tap was opened before the session started

  // Recorder thread only (and start()/stop() before and after it).
  std::vector<daq::RawSample> sets_;
  std::vector<SessionEvent> session_events_;
  std::vector<RecordedEvent> notes_taken_;
  SessionSnapshot snap_;
  std::uint64_t events_seen_{0};
  std::uint64_t dropped_reported_{0};
  std::uint64_t sets_added_{0};  ///< sets written into batches, committed or not
  std::vector<TablePoll> polls_;
  std::uint64_t next_poll_{0};  ///< the table track's next entry to write
  bool have_table_{false};
  std::uint64_t last_polls_{0};
  bool last_connected_{false};
  std::chrono::steady_clock::time_point next_link_{};
  RecorderCounts counts_{};

  // Shared.
  SnapshotChannel<RecorderCounts> published_;
  std::atomic<RecorderState> state_{RecorderState::kReady};
  std::string message_;  ///< written once, before state_ becomes kFailed
  std::atomic<bool> stop_requested_{false};
  mutable std::mutex notes_mutex_;
  std::vector<RecordedEvent> notes_;
  std::thread thread_;
  bool started_{false};
};

}  // namespace redlab::rig
