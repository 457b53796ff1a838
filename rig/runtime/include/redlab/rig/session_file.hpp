#pragma once
/// The session file: one SQLite 3 database per recorded session, the format the recorder
/// (recorder.hpp) writes and replay, reports and export read back. Its schema is documented for
/// readers with no RedLab installed in rig/docs/session-file.md; this header is the C++ side.
///
/// Promises:
///   - A session file either does not exist or is a complete session: it is created under a
///     hidden temporary name, with its schema, metadata, calibration and channels in one
///     transaction, then linked into place under its name (never over an existing file). A
///     process killed while creating it leaves no file under the name, only a hidden
///     ".NAME.creating-PID-N" beside it.
///   - While it is written it is in WAL mode with synchronous = NORMAL, in batches (one
///     transaction each, SessionFileWriter::commit). A process killed at any moment (SIGKILL
///     included) loses only the batch it had not committed: the file then opens, PRAGMA
///     integrity_check says ok, and every committed batch is there. A power loss or an
///     operating-system crash may also lose the batches committed since the last checkpoint
///     (about 4 MB of log), never the file's consistency (rig/docs/session-file.md, "What a crash
///     loses"). A recording that ends normally (finish()) leaves one file in rollback-journal
///     mode; one that was killed leaves its -wal beside it, which holds the last batches.
///   - Raw sample sets are stored field for field as the board sent them (daq::RawSample: seq,
///     device time, host time, status, temperature, channel count, counts), so that
///     SessionFileReader gives back the very sets that were recorded, bit for bit.
///   - A write that fails (a full disk, a file-size limit, an I/O error, a lock held too long by
///     another program) throws SessionFileError naming the file and what to do; the open batch is
///     rolled back and the batches committed before it stay intact.
///   - SessionFileReader opens read-only and refuses, with a SessionFileError that names the file
///     and says what to do, a file that is missing, not an SQLite database, an SQLite database of
///     another program, a session of a newer schema, or a damaged one. It never crashes on a file.
///
/// Threads: a writer or a reader belongs to one thread at a time (it may be handed to another, as
/// the recorder hands its writer to its own thread). Several readers, in this process or others,
/// may read a file while one writer writes it.
/// Set-up and consumer code: it allocates; never call it from an acquisition thread.

#include <cstdint>
#include <filesystem>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/table_offsets.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/table_model.hpp"

struct sqlite3;
struct sqlite3_stmt;

namespace redlab::rig {

/// The schema version this build writes and the newest it reads (PRAGMA user_version).
inline constexpr int kSessionSchemaVersion = 1;
/// PRAGMA application_id of a session file: "RDLB" as a big-endian 32-bit integer. It tells a
/// session file from any other SQLite database before a table is read.
inline constexpr std::int32_t kSessionApplicationId = 0x52444C42;
/// The metadata row `format` of a session file.
inline constexpr const char* kSessionFormat = "redlab session";

/// Why a session file could not be created, written or read. what() names the file, says what
/// happened and what to do.
class SessionFileError : public std::runtime_error {
 public:
  enum class Problem : std::uint8_t {
    kExists,        ///< create: the file (or its -wal/-shm companion) is already there
    kCannotCreate,  ///< create: no such folder, no permission, no file name
    kDiskFull,      ///< a write found the disk full or the file-size limit reached (ENOSPC, EFBIG, EDQUOT)
    kIo,            ///< any other failed read or write
    kLocked,        ///< another program held the file's lock for longer than the busy timeout
    kNotFound,      ///< read: no such file
    kNotSqlite,     ///< read: not an SQLite 3 database at all
    kNotSession,    ///< read: an SQLite database, but not a RedLab session
    kNewerSchema,   ///< read: a session of a schema newer than kSessionSchemaVersion
    kDamaged,       ///< read: a session whose tables or metadata are missing or unreadable
  };
  SessionFileError(Problem problem, const std::string& message, std::string detail = {})
      : std::runtime_error(message), problem_(problem), detail_(std::move(detail)) {}
  [[nodiscard]] Problem problem() const noexcept { return problem_; }
  /// The operating system's or SQLite's own words for a failed write ("File too large"); may be "".
  [[nodiscard]] const std::string& detail() const noexcept { return detail_; }

 private:
  Problem problem_;
  std::string detail_;
};
/// "exists", "cannot create", "disk full", "I/O error", "locked", "not found", "not SQLite",
/// "not a session", "newer schema", "damaged".
const char* to_string(SessionFileError::Problem problem) noexcept;

/// What the estimators, the detector and the truth were given beyond the `channels` table, so
/// that a replay rebuilds the very pipeline the session ran (replay_source.hpp): metadata keys
/// `nominal_sample_period_s`, `fdi_*`, `truth_*` and the table `channel_noise`. Written by the
/// recorder since the replay came; a file written before has none of them (schema 1 either way:
/// they add to it without changing any meaning).
struct SessionEstimation {
  /// The channel noise covariance R the estimators and the detector used ((m/s²)², n×n).
  MatNN noise_R_m2ps4;
  /// dt of the first set and whenever the board's clock does not advance (s).
  double nominal_sample_period_s{0.0};
  /// The detector's options (FdiOptions: p_fa, CUSUM, window, isolation, clearing, ρ).
  estimators::FdiOptions fdi{};
  /// BankOptions::fdi_excludes: an isolated sensor leaves the estimates.
  bool fdi_excludes{true};
  /// The truth's mounting (TableLinkConfig::R_BtoT) and table offsets (TableLinkConfig::offsets).
  Mat3 truth_R_BtoT{Mat3::Identity()};
  estimators::TableOffsets truth_offsets{};
};

/// The estimation settings of `config`'s pipeline and table: what SessionEstimation records.
SessionEstimation session_estimation(const SessionConfig& config);

/// Who, what and when: the `metadata` table (key, value).
struct SessionMetadata {
  std::string lab;
  std::string group;
  std::string operator_name;       ///< key `operator`
  std::string rig;                 ///< "simulated rig", or the rig file's name
  std::string rig_file;            ///< path of the rig file; "" for the simulated rig
  std::string rig_file_text;       ///< its text, embedded; "" without one
  std::string block;               ///< the block's name
  int channels{0};                 ///< channels per sample set (columns c0 … c<channels−1>)
  std::string software;            ///< "redlab 0.1.0" (software_version())
  std::optional<std::uint64_t> seed;  ///< the simulated rig's seed; none for a real rig
  double rate_Hz{0.0};             ///< configured sample rate (Hz); 0 when not known
  std::string source;              ///< SessionConfig::source_text
  std::string start_utc;           ///< ISO 8601 UTC when recording started, "2025-03-01T14:05:09Z"
  std::string end_utc;             ///< when it was closed; "" while recording or after a crash
  std::string end_reason;          ///< "stopped", or why the recording stopped early; "" as end_utc
  /// CLOCK_MONOTONIC (ns) at session time 0: host_time_ns − this = session time (ns).
  std::int64_t session_clock_zero_ns{0};
  /// The recording began before the session's first sample set (it holds every one of them).
  bool recorded_from_start{false};
  std::string command_line;        ///< what started the recording, for the record; may be ""
  /// The pipeline's settings (SessionEstimation); none in a file written before they were kept.
  std::optional<SessionEstimation> estimation;
};

/// The conversion the session used: the `calibration` table.
struct SessionCalibration {
  enum class Source : std::uint8_t {
    kFile,     ///< a calibration file, embedded in file_text
    kNominal,  ///< no calibration file: the nominal datasheet conversion (or the simulator's own)
  };
  Source source{Source::kNominal};
  double t_s{0.0};          ///< session time from which it was in force (0: the start)
  std::string path;         ///< the calibration file's path (kFile)
  std::string description;  ///< SessionConfig::calibration_text, "nominal datasheet conversion: …" for kNominal
  std::string file_text;    ///< the calibration file's whole text (kFile)
};
/// "file", "nominal".
const char* to_string(SessionCalibration::Source source) noexcept;

/// One channel of the block as the session converted it: the `channels` table.
struct SessionChannel {
  int channel{0};            ///< 0-based; column c<channel> of `samples`
  std::string label;         ///< "S2.b"
  int sensor{0};             ///< 0-based sensor index
  std::string sensor_name;   ///< "S2"
  Vec3 axis_inB{Vec3::Zero()};  ///< unit sensing axis in block axes
  NominalConversion conversion{};  ///< counts → m/s² in force at the start
};

/// The channels of `config`'s block with its conversion, in channel order.
std::vector<SessionChannel> session_channels(const SessionConfig& config);

/// Who wrote an event of the `events` table.
enum class RecordedEventKind : std::uint8_t {
  kCommand,    ///< a Session command's outcome (SessionEvent::Kind::kCommand)
  kTable,      ///< the table by itself
  kFdi,        ///< the fault detector: confirmed, isolated, blind
  kComponent,  ///< a component failed or recovered
  kSim,        ///< a line of the simulated rig
  kNote,       ///< a note typed during the session (Recorder::note)
  kWizard,     ///< a step of the calibration wizard
  kRecorder,   ///< the recorder itself: started, sets dropped, stopped
};
/// "command", "table", "fdi", "component", "sim", "note", "wizard", "recorder": the `kind` column.
const char* to_string(RecordedEventKind kind) noexcept;

/// One row of `events`.
struct RecordedEvent {
  double t_s{0.0};  ///< session clock (s)
  RecordedEventKind kind{RecordedEventKind::kNote};
  std::string source;
  std::string text;
  /// The Session's log position (SessionEvent::seq); 0 for note, wizard and recorder events.
  std::uint64_t session_seq{0};
  std::uint64_t command_id{0};                  ///< SessionEvent::command_id
  CommandStatus status{CommandStatus::kOk};     ///< SessionEvent::status
  std::optional<FdiEvent> fdi;                  ///< SessionEvent::fdi
};
/// The row of a Session event (every field of it).
RecordedEvent recorded_event(const SessionEvent& e);

/// One row of `table_states`: the table as the session's snapshot showed it.
struct RecordedTableState {
  double t_s{0.0};          ///< session clock when the recorder read it (s)
  std::uint64_t polls{0};   ///< the link's polls so far (TableView::polls)
  bool connected{false};
  bool have_status{false};  ///< status holds a polled state
  TableStatus status{};     ///< target (commanded) and actual angles, rates, flags, fault
};

/// One row of `link_stats`.
struct RecordedLinkStats {
  double t_s{0.0};                 ///< session clock (s)
  LinkStats link{};                ///< every counter, cumulative (columns named in link_stats_column())
  std::uint64_t tap_dropped{0};    ///< sets the recorder's tap dropped so far (a hole in `samples`)
  std::uint64_t max_queue_depth{0};  ///< most sets the recorder found waiting in its tap so far
};

/// The column of `link_stats` holding kLinkCounterFields[i]: its printed name in lower case with
/// '_' for spaces ("crc_errors", "missed", "can_socket_drops").
std::string link_stats_column(std::size_t i);

/// How many rows each table holds.
struct SessionCounts {
  std::uint64_t sets{0};
  std::uint64_t events{0};
  std::uint64_t table_states{0};
  std::uint64_t link_stats{0};
  std::uint64_t table_polls{0};  ///< 0 in a file written before polls were kept
};

/// The recorded sets' extent: first and last by recording order.
struct SetSpan {
  bool empty{true};
  std::uint32_t first_seq{0};
  std::uint32_t last_seq{0};
  std::int64_t first_host_ns{0};
  std::int64_t last_host_ns{0};
  /// Sets whose seq does not follow the one before (+1 modulo 2³²): holes or board restarts.
  std::uint64_t seq_breaks{0};
  /// Sequence numbers skipped over by forward breaks (sets the recording does not have).
  std::uint64_t seq_missing{0};
};

/// Writes one session file. Every write goes into the open batch (a transaction begun by the
/// first write after a commit); commit() makes the batch durable against a process kill.
class SessionFileWriter {
 public:
  struct Options {
    /// Replace an existing file (and its -wal and -shm) instead of refusing it.
    bool overwrite{false};
    /// How long a write waits for a lock another program holds on the file (a reader running a
    /// long query holds none in WAL mode), ms; then SessionFileError kLocked.
    int busy_timeout_ms{2000};
  };

  /// Creates `path` (see the header comment) and opens it for writing. `channels` gives the
  /// columns of `samples` (1 … daq::kMaxBoardChannels). Throws SessionFileError (kExists,
  /// kCannotCreate, kDiskFull, kIo) and std::invalid_argument for a channel count out of range.
  SessionFileWriter(const std::filesystem::path& path, const SessionMetadata& metadata,
                    const SessionCalibration& calibration, std::span<const SessionChannel> channels,
                    const Options& options);
  SessionFileWriter(const std::filesystem::path& path, const SessionMetadata& metadata,
                    const SessionCalibration& calibration, std::span<const SessionChannel> channels)
      : SessionFileWriter(path, metadata, calibration, channels, Options{}) {}
  ~SessionFileWriter();
  SessionFileWriter(const SessionFileWriter&) = delete;
  SessionFileWriter& operator=(const SessionFileWriter&) = delete;

  /// Appends sets in recording order. A set whose channel_count is not the file's throws
  /// std::invalid_argument naming it (nothing of the call is written).
  void add_sets(std::span<const daq::RawSample> sets);
  void add_event(const RecordedEvent& e);
  void add_table_state(const RecordedTableState& s);
  /// Appends the table link's polls (TableTrack entries: every poll and gap, in time order).
  void add_table_polls(std::span<const TablePoll> polls);
  void add_link_stats(const RecordedLinkStats& s);
  /// Sets (or replaces) one metadata value in the open batch, e.g. end_utc at the end.
  void set_metadata(const std::string& key, const std::string& value);
  void set_metadata(const std::string& key, std::int64_t value);
  /// Commits the open batch (nothing to do when none is open).
  void commit();
  /// The end of a recording: commits the open batch, then leaves the file as one self-contained
  /// file (the log folded in, rollback-journal mode), so that reading the closed file creates no
  /// -wal or -shm beside it; closes it. Throws as commit(). When another program has the file
  /// open the switch waits for nothing: the file stays in WAL mode, just as sound.
  void finish();
  /// Rolls back the open batch and closes the file; later calls throw. Never throws. Called by
  /// the destructor (which does not commit).
  void close() noexcept;
  [[nodiscard]] bool is_open() const noexcept { return db_ != nullptr; }

  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }
  [[nodiscard]] int channels() const noexcept { return channels_; }
  /// Rows committed so far, per table.
  [[nodiscard]] const SessionCounts& committed() const noexcept { return committed_; }
  /// Transactions committed so far (the creation's not counted).
  [[nodiscard]] std::uint64_t batches() const noexcept { return batches_; }

 private:
  void begin();
  [[noreturn]] void fail(const char* doing);
  void step(sqlite3_stmt* s, const char* doing);

  std::filesystem::path path_;
  int channels_{0};
  int busy_timeout_ms_{0};
  sqlite3* db_{nullptr};
  sqlite3_stmt* begin_{nullptr};
  sqlite3_stmt* commit_{nullptr};
  sqlite3_stmt* insert_set_{nullptr};
  sqlite3_stmt* insert_event_{nullptr};
  sqlite3_stmt* insert_table_{nullptr};
  sqlite3_stmt* insert_link_{nullptr};
  sqlite3_stmt* insert_poll_{nullptr};
  sqlite3_stmt* upsert_meta_{nullptr};
  bool in_batch_{false};
  SessionCounts pending_{};
  SessionCounts committed_{};
  std::uint64_t batches_{0};
};

/// Reads one session file, read-only. Any number may read a file while it is being written;
/// they see the batches committed when each query starts.
class SessionFileReader {
 public:
  /// Opens `path` and checks that it is a session this build reads (see the header comment).
  /// Throws SessionFileError (kNotFound, kNotSqlite, kNotSession, kNewerSchema, kDamaged).
  explicit SessionFileReader(const std::filesystem::path& path);
  ~SessionFileReader();
  SessionFileReader(const SessionFileReader&) = delete;
  SessionFileReader& operator=(const SessionFileReader&) = delete;

  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }
  [[nodiscard]] int schema_version() const noexcept { return schema_version_; }
  [[nodiscard]] const SessionMetadata& metadata() const noexcept { return metadata_; }
  [[nodiscard]] const std::vector<SessionCalibration>& calibrations() const noexcept { return calibrations_; }
  [[nodiscard]] const std::vector<SessionChannel>& channels() const noexcept { return channels_; }
  /// True when the recording closed the file (end_utc is set): it did not crash or stop on a full
  /// disk before its end.
  [[nodiscard]] bool closed() const noexcept { return !metadata_.end_utc.empty(); }

  [[nodiscard]] SessionCounts counts() const;
  [[nodiscard]] SetSpan set_span() const;
  /// PRAGMA integrity_check: {"ok"} for a sound file, else its findings (at most 20).
  [[nodiscard]] std::vector<std::string> integrity_check() const;

  /// Appends to `out` the sets recorded after row `after_row` (0: from the first), at most `max`,
  /// in recording order; returns the row of the last one appended (== after_row if none). Rows
  /// count from 1, one per set.
  std::uint64_t read_sets(std::uint64_t after_row, std::size_t max, std::vector<daq::RawSample>& out) const;
  [[nodiscard]] std::vector<RecordedEvent> events() const;
  [[nodiscard]] std::vector<RecordedTableState> table_states() const;
  /// Rows of `link_stats`. A counter the file predates (missing_link_counters()) reads as 0.
  [[nodiscard]] std::vector<RecordedLinkStats> link_stats() const;
  /// The `link_stats` counter columns (link_stats_column() names) this file lacks because it was
  /// written before the counter existed: the counters added within schema 1 ("duplicates"). Empty
  /// for a file of this build. A file that lacks any other column of `link_stats` is refused as
  /// damaged when it is opened.
  [[nodiscard]] const std::vector<std::string>& missing_link_counters() const noexcept {
    return missing_link_counters_;
  }
  /// False when kLinkCounterFields[i] is one of missing_link_counters().
  [[nodiscard]] bool has_link_counter(std::size_t i) const;
  /// Every poll of the table link with its stamp, in time order; empty for a file written before
  /// polls were kept (has_table_polls() false).
  [[nodiscard]] std::vector<TablePoll> table_polls() const;
  [[nodiscard]] bool has_table_polls() const noexcept { return has_polls_; }

 private:
  [[noreturn]] void fail(const char* doing) const;

  std::filesystem::path path_;
  sqlite3* db_{nullptr};
  int schema_version_{0};
  bool has_polls_{false};
  SessionMetadata metadata_;
  std::vector<SessionCalibration> calibrations_;
  std::vector<SessionChannel> channels_;
  std::vector<std::string> missing_link_counters_;
};

}  // namespace redlab::rig
