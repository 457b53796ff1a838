#include "redlab/rig/session_file.hpp"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <string_view>
#include <variant>

#include <fmt/format.h>

namespace redlab::rig {

namespace fs = std::filesystem;
using Problem = SessionFileError::Problem;

namespace {

/// The tables every session file of schema 1 has.
constexpr std::array<const char*, 7> kTables{"metadata", "calibration", "channels", "samples",
                                             "events", "table_states", "link_stats"};
/// Counters added to `link_stats` within schema 1, after files had been written without them
/// (link_stats_column() names): a file may lack their columns, and reads them as 0. Any other
/// column of `link_stats` missing is damage.
constexpr std::array<std::string_view, 1> kLinkCountersAddedWithinSchema1{"duplicates"};
/// What an SQLite 3 database file starts with.
constexpr char kSqliteMagic[] = "SQLite format 3";  // 16 bytes with its NUL
/// Page cache of the writer (KiB): a 200 ms batch of 2 kHz sets is ~30 KiB, so batches never spill
/// into the log before their commit; the benchmark's 20 000-set batches fit too.
constexpr int kWriterCacheKiB = 8192;
/// Findings PRAGMA integrity_check reports at most.
constexpr int kIntegrityFindings = 20;

/// `path` with a suffix: its companions -wal, -shm, -journal.
fs::path companion(const fs::path& path, const char* suffix) { return fs::path(path.string() + suffix); }

// ---------------------------------------------------------------------------------------------
// Statements
// ---------------------------------------------------------------------------------------------

/// A prepared statement owned by scope (the reader's queries).
class Stmt {
 public:
  Stmt(sqlite3* db, const std::string& sql) { rc_ = sqlite3_prepare_v2(db, sql.c_str(), -1, &s_, nullptr); }
  ~Stmt() { sqlite3_finalize(s_); }
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  [[nodiscard]] bool ok() const { return rc_ == SQLITE_OK && s_ != nullptr; }
  sqlite3_stmt* get() const { return s_; }
  /// SQLITE_ROW, SQLITE_DONE, or an error code.
  int step() { return sqlite3_step(s_); }

 private:
  sqlite3_stmt* s_{nullptr};
  int rc_{SQLITE_ERROR};
};

std::int64_t as_i64(std::uint64_t v) { return static_cast<std::int64_t>(v); }
std::uint64_t as_u64(std::int64_t v) { return static_cast<std::uint64_t>(v); }

std::string column_text(sqlite3_stmt* s, int i) {
  const unsigned char* t = sqlite3_column_text(s, i);
  return t != nullptr ? std::string(reinterpret_cast<const char*>(t),
                                    static_cast<std::size_t>(sqlite3_column_bytes(s, i)))
                      : std::string();
}
bool column_null(sqlite3_stmt* s, int i) { return sqlite3_column_type(s, i) == SQLITE_NULL; }
/// A REAL column that may hold NULL: SQLite stores a NaN as NULL, so NULL reads back as NaN.
double column_real(sqlite3_stmt* s, int i) {
  return column_null(s, i) ? std::numeric_limits<double>::quiet_NaN() : sqlite3_column_double(s, i);
}

void bind_text(sqlite3_stmt* s, int i, const std::string& v) {
  sqlite3_bind_text(s, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
}
void bind_text_or_null(sqlite3_stmt* s, int i, const std::string& v) {
  if (v.empty()) {
    sqlite3_bind_null(s, i);
  } else {
    bind_text(s, i, v);
  }
}

// ---------------------------------------------------------------------------------------------
// Schema 1 (rig/docs/session-file.md)
// ---------------------------------------------------------------------------------------------

std::string samples_columns(int channels) {
  std::string c = "seq, device_time_us, host_time_ns, status, temperature_cC, channel_count";
  for (int i = 0; i < channels; ++i) c += fmt::format(", c{}", i);
  return c;
}

std::string link_columns() {
  std::string c = "t_s";
  for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) c += ", " + link_stats_column(i);
  return c + ", tap_dropped, max_queue_depth";
}

std::string placeholders(int n) {
  std::string p;
  for (int i = 0; i < n; ++i) p += i == 0 ? "?" : ", ?";
  return p;
}

std::string schema_sql(int channels) {
  std::string s;
  s += "CREATE TABLE metadata (key TEXT PRIMARY KEY NOT NULL, value);\n";
  s += "CREATE TABLE calibration (id INTEGER PRIMARY KEY, t_s REAL NOT NULL, source TEXT NOT NULL, path TEXT, "
       "description TEXT NOT NULL, file_text TEXT);\n";
  s += "CREATE TABLE channels (channel INTEGER PRIMARY KEY, label TEXT NOT NULL, sensor INTEGER NOT NULL, "
       "sensor_name TEXT NOT NULL, axis_x REAL NOT NULL, axis_y REAL NOT NULL, axis_z REAL NOT NULL, "
       "offset_counts REAL NOT NULL, scale_mps2_per_count REAL NOT NULL, quadratic_per_mps2 REAL NOT NULL);\n";
  s += "CREATE TABLE samples (id INTEGER PRIMARY KEY, seq INTEGER NOT NULL, device_time_us INTEGER NOT NULL, "
       "host_time_ns INTEGER NOT NULL, status INTEGER NOT NULL, temperature_cC INTEGER NOT NULL, "
       "channel_count INTEGER NOT NULL";
  for (int i = 0; i < channels; ++i) s += fmt::format(", c{} INTEGER NOT NULL", i);
  s += ");\n";
  s += "CREATE TABLE events (id INTEGER PRIMARY KEY, t_s REAL NOT NULL, kind TEXT NOT NULL, source TEXT NOT NULL, "
       "text TEXT NOT NULL, session_seq INTEGER, command_id INTEGER, status TEXT, fdi_kind TEXT, "
       "fdi_host_time_ns INTEGER, fdi_sensor INTEGER, fdi_samples_in_alarm INTEGER, fdi_statistic REAL, "
       "fdi_threshold REAL, fdi_glr_best REAL, fdi_glr_second REAL, fdi_mask INTEGER);\n";
  s += "CREATE TABLE table_states (id INTEGER PRIMARY KEY, t_s REAL NOT NULL, polls INTEGER NOT NULL, "
       "connected INTEGER NOT NULL, have_status INTEGER NOT NULL, target_roll_rad REAL, target_pitch_rad REAL, "
       "actual_roll_rad REAL, actual_pitch_rad REAL, rate_roll_rad_s REAL, rate_pitch_rad_s REAL, "
       "in_position INTEGER, moving INTEGER, homing INTEGER, homed INTEGER, estop INTEGER, fault_code INTEGER, "
       "fault TEXT, fault_axis TEXT);\n";
  s += "CREATE TABLE link_stats (id INTEGER PRIMARY KEY, t_s REAL NOT NULL";
  for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) s += ", " + link_stats_column(i) + " INTEGER NOT NULL";
  s += ", tap_dropped INTEGER NOT NULL, max_queue_depth INTEGER NOT NULL);\n";
  // Added within schema 1 for replay (files written before lack them; readers take them as optional).
  s += "CREATE TABLE table_polls (id INTEGER PRIMARY KEY, host_time_ns INTEGER NOT NULL, polled INTEGER NOT NULL, "
       "at_rest INTEGER NOT NULL, actual_roll_rad REAL NOT NULL, actual_pitch_rad REAL NOT NULL);\n";
  s += "CREATE TABLE channel_noise (row INTEGER NOT NULL, col INTEGER NOT NULL, r_m2ps4 REAL NOT NULL, "
       "PRIMARY KEY (row, col));\n";
  return s;
}

/// True when `db` has a table `name` (the optional tables of a file written before they were added).
bool has_table(sqlite3* db, const char* name) {
  Stmt s(db, "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?");
  if (!s.ok()) return false;
  sqlite3_bind_text(s.get(), 1, name, -1, SQLITE_STATIC);
  return s.step() == SQLITE_ROW;
}

/// The 9 entries of a 3×3 matrix, row by row, each in the shortest text that reads back as it.
std::string matrix_text(const Mat3& m) {
  std::string t;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) t += fmt::format("{}{}", t.empty() ? "" : " ", m(r, c));
  }
  return t;
}

/// matrix_text() read back; nullopt unless it holds exactly 9 finite numbers.
std::optional<Mat3> matrix_from_text(const std::string& text) {
  Mat3 m;
  const char* p = text.c_str();
  for (int i = 0; i < 9; ++i) {
    char* end = nullptr;
    const double v = std::strtod(p, &end);
    if (end == p || !std::isfinite(v)) return std::nullopt;
    m(i / 3, i % 3) = v;
    p = end;
  }
  while (*p == ' ') ++p;
  if (*p != '\0') return std::nullopt;
  return m;
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// The errno behind the last failure, as text ("" when there is none).
std::string errno_text(sqlite3* db) {
  const int e = db != nullptr ? sqlite3_system_errno(db) : 0;
  return e != 0 ? std::string(std::strerror(e)) : std::string();
}

/// Why a write of `path` (or its -wal) failed when the disk is full or the file-size limit is
/// reached; nullopt otherwise. SQLite reports a write that hit RLIMIT_FSIZE as a plain
/// SQLITE_IOERR_WRITE, and its sqlite3_system_errno() is often 0 by then, so the cause is looked
/// for where it is: the limit against the files' sizes, the free space of the folder.
std::optional<std::string> full_disk_reason(const fs::path& path, int primary, int sys) {
  if (sys == EDQUOT) return std::string(std::strerror(EDQUOT));
  rlimit limit{};
  if (::getrlimit(RLIMIT_FSIZE, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY) {
    // A write past the limit is one page of the log or the file (with its frame header).
    constexpr std::uintmax_t kWriteSlack = 2 * (65536 + 24);
    std::uintmax_t largest = 0;
    for (const char* suffix : {"", "-wal", "-journal"}) {
      std::error_code ec;
      const std::uintmax_t size = fs::file_size(companion(path, suffix), ec);
      if (!ec) largest = std::max(largest, size);
    }
    if (sys == EFBIG || largest + kWriteSlack > static_cast<std::uintmax_t>(limit.rlim_cur)) {
      return fmt::format("{}, the file-size limit of {} bytes is reached", std::strerror(EFBIG),
                         static_cast<std::uintmax_t>(limit.rlim_cur));
    }
  }
  struct statvfs fs_info {};
  const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
  constexpr std::uintmax_t kNearlyFull = 1 << 20;  // bytes: less than this left counts as full
  const bool nearly_full = ::statvfs(dir.c_str(), &fs_info) == 0 &&
                           static_cast<std::uintmax_t>(fs_info.f_bavail) * fs_info.f_frsize < kNearlyFull;
  if (primary == SQLITE_FULL || sys == ENOSPC || nearly_full) return std::string(std::strerror(ENOSPC));
  return std::nullopt;
}

/// The error of a failed write on `db`, classified.
SessionFileError write_error(sqlite3* db, const fs::path& path, const std::string& doing, int busy_timeout_ms) {
  const int rc = db != nullptr ? sqlite3_extended_errcode(db) : SQLITE_CANTOPEN;
  const int primary = rc & 0xff;
  const int sys = db != nullptr ? sqlite3_system_errno(db) : 0;
  const std::string why = db != nullptr ? sqlite3_errmsg(db) : "cannot open";
  const std::string os = errno_text(db);
  const std::string detail = os.empty() || why.find(os) != std::string::npos ? why : why + ": " + os;
  const std::optional<std::string> full =
      primary == SQLITE_FULL || primary == SQLITE_IOERR ? full_disk_reason(path, primary, sys) : std::nullopt;
  if (full) {
    const std::string& reason = *full;
    return {Problem::kDiskFull,
            fmt::format("disk full writing {} while {} ({}): free some space, raise the file-size limit "
                        "(ulimit -f) or record to another disk",
                        path.string(), doing, reason),
            reason};
  }
  if (primary == SQLITE_BUSY || primary == SQLITE_LOCKED) {
    return {Problem::kLocked,
            fmt::format("{} was locked by another program for more than {} ms while {} ({}): close the program that "
                        "writes to it",
                        path.string(), busy_timeout_ms, doing, detail),
            detail};
  }
  return {Problem::kIo,
          fmt::format("I/O error writing {} while {} ({}): check the disk and the file's permissions", path.string(),
                      doing, detail),
          detail};
}

/// Runs `sql` (several statements) on `db`; a failure throws write_error.
void exec(sqlite3* db, const std::string& sql, const fs::path& path, const std::string& doing, int busy_ms) {
  char* err = nullptr;
  const int rc = sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err);
  sqlite3_free(err);
  if (rc != SQLITE_OK) throw write_error(db, path, doing, busy_ms);
}

/// A prepared statement of the writer; a failure to prepare it is a bug in this file, but it is
/// reported as an I/O error naming the file rather than crashing.
sqlite3_stmt* prepare(sqlite3* db, const std::string& sql, const fs::path& path, int busy_ms) {
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) {
    throw write_error(db, path, "preparing its statements", busy_ms);
  }
  return s;
}

/// fsync of a file or folder; false on failure (errno set).
bool sync_path(const fs::path& p, bool directory) {
  const int fd = ::open(p.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDONLY) | O_CLOEXEC);
  if (fd < 0) return false;
  const bool ok = ::fsync(fd) == 0;
  ::close(fd);
  return ok;
}

void remove_quietly(const fs::path& p) {
  std::error_code ec;
  fs::remove(p, ec);
  fs::remove(companion(p, "-journal"), ec);
  fs::remove(companion(p, "-wal"), ec);
  fs::remove(companion(p, "-shm"), ec);
}

// ---------------------------------------------------------------------------------------------
// Metadata rows
// ---------------------------------------------------------------------------------------------

using MetaValue = std::variant<std::string, std::int64_t, double>;

std::vector<std::pair<std::string, MetaValue>> metadata_rows(const SessionMetadata& m) {
  std::vector<std::pair<std::string, MetaValue>> rows{
      {"format", std::string(kSessionFormat)},
      {"schema_version", std::int64_t{kSessionSchemaVersion}},
      {"lab", m.lab},
      {"group", m.group},
      {"operator", m.operator_name},
      {"rig", m.rig},
      {"rig_file", m.rig_file},
      {"rig_file_text", m.rig_file_text},
      {"block", m.block},
      {"channels", std::int64_t{m.channels}},
      {"software", m.software},
      {"rate_Hz", m.rate_Hz},
      {"source", m.source},
      {"start_utc", m.start_utc},
      {"session_clock_zero_ns", m.session_clock_zero_ns},
      {"recorded_from_start", std::int64_t{m.recorded_from_start ? 1 : 0}},
      {"command_line", m.command_line},
  };
  if (m.seed) rows.emplace_back("seed", static_cast<std::int64_t>(*m.seed));
  if (m.estimation) {
    const SessionEstimation& e = *m.estimation;
    const estimators::FdiOptions& f = e.fdi;
    rows.emplace_back("nominal_sample_period_s", e.nominal_sample_period_s);
    rows.emplace_back("fdi_p_fa", f.p_fa);
    rows.emplace_back("fdi_cusum_drift", f.cusum_drift);
    rows.emplace_back("fdi_cusum_rate", f.cusum_rate);
    rows.emplace_back("fdi_window", std::int64_t{f.window});
    rows.emplace_back("fdi_p_isolate", f.p_isolate);
    rows.emplace_back("fdi_isolation_margin", f.isolation_margin);
    rows.emplace_back("fdi_p_clear", f.p_clear);
    rows.emplace_back("fdi_confirm_samples", std::int64_t{f.confirm_samples});
    rows.emplace_back("fdi_noise_correlation", f.noise_correlation);
    rows.emplace_back("fdi_excludes", std::int64_t{e.fdi_excludes ? 1 : 0});
    rows.emplace_back("truth_R_BtoT", matrix_text(e.truth_R_BtoT));
    rows.emplace_back("truth_offset_roll_rad", e.truth_offsets.roll_rad);
    rows.emplace_back("truth_offset_pitch_rad", e.truth_offsets.pitch_rad);
  }
  if (!m.end_utc.empty()) rows.emplace_back("end_utc", m.end_utc);
  if (!m.end_reason.empty()) rows.emplace_back("end_reason", m.end_reason);
  return rows;
}

void bind_meta(sqlite3_stmt* s, const std::string& key, const MetaValue& v) {
  bind_text(s, 1, key);
  if (const auto* t = std::get_if<std::string>(&v)) {
    bind_text(s, 2, *t);
  } else if (const auto* i = std::get_if<std::int64_t>(&v)) {
    sqlite3_bind_int64(s, 2, *i);
  } else {
    sqlite3_bind_double(s, 2, std::get<double>(v));
  }
}

/// The whole creation transaction: schema, metadata, calibration, channels.
void write_creation(sqlite3* db, const fs::path& shown, const SessionMetadata& m, const SessionCalibration& cal,
                    std::span<const SessionChannel> channels, int busy_ms) {
  const auto step_done = [&](sqlite3_stmt* s, const char* doing) {
    const int rc = sqlite3_step(s);
    sqlite3_reset(s);
    sqlite3_clear_bindings(s);
    if (rc != SQLITE_DONE) {
      SessionFileError e = write_error(db, shown, doing, busy_ms);
      sqlite3_finalize(s);
      throw e;
    }
  };
  exec(db,
       fmt::format("PRAGMA application_id = {}; PRAGMA user_version = {}; BEGIN;", kSessionApplicationId,
                   kSessionSchemaVersion),
       shown, "creating it", busy_ms);
  exec(db, schema_sql(static_cast<int>(channels.size())), shown, "creating its tables", busy_ms);
  sqlite3_stmt* s = prepare(db, "INSERT INTO metadata (key, value) VALUES (?, ?)", shown, busy_ms);
  for (const auto& [key, value] : metadata_rows(m)) {
    bind_meta(s, key, value);
    step_done(s, "writing its metadata");
  }
  sqlite3_finalize(s);
  s = prepare(db, "INSERT INTO calibration (t_s, source, path, description, file_text) VALUES (?, ?, ?, ?, ?)", shown,
              busy_ms);
  sqlite3_bind_double(s, 1, cal.t_s);
  bind_text(s, 2, to_string(cal.source));
  bind_text_or_null(s, 3, cal.path);
  bind_text(s, 4, cal.description);
  bind_text_or_null(s, 5, cal.file_text);
  step_done(s, "writing its calibration");
  sqlite3_finalize(s);
  s = prepare(db,
              "INSERT INTO channels (channel, label, sensor, sensor_name, axis_x, axis_y, axis_z, offset_counts, "
              "scale_mps2_per_count, quadratic_per_mps2) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
              shown, busy_ms);
  for (const SessionChannel& c : channels) {
    sqlite3_bind_int(s, 1, c.channel);
    bind_text(s, 2, c.label);
    sqlite3_bind_int(s, 3, c.sensor);
    bind_text(s, 4, c.sensor_name);
    sqlite3_bind_double(s, 5, c.axis_inB.x());
    sqlite3_bind_double(s, 6, c.axis_inB.y());
    sqlite3_bind_double(s, 7, c.axis_inB.z());
    sqlite3_bind_double(s, 8, c.conversion.offset_counts);
    sqlite3_bind_double(s, 9, c.conversion.scale_mps2_per_count);
    sqlite3_bind_double(s, 10, c.conversion.quadratic_per_mps2);
    step_done(s, "writing its channels");
  }
  sqlite3_finalize(s);
  if (m.estimation) {
    const MatNN& R = m.estimation->noise_R_m2ps4;
    s = prepare(db, "INSERT INTO channel_noise (row, col, r_m2ps4) VALUES (?, ?, ?)", shown, busy_ms);
    for (Eigen::Index r = 0; r < R.rows(); ++r) {
      for (Eigen::Index c = 0; c < R.cols(); ++c) {
        sqlite3_bind_int64(s, 1, r);
        sqlite3_bind_int64(s, 2, c);
        sqlite3_bind_double(s, 3, R(r, c));
        step_done(s, "writing its channel noise");
      }
    }
    sqlite3_finalize(s);
  }
  exec(db, "COMMIT; PRAGMA journal_mode = WAL;", shown, "creating it", busy_ms);
}

std::atomic<unsigned> g_creation_counter{0};

/// Creates the complete file at a hidden temporary name beside `path` and links it into place
/// (see the header comment). Throws SessionFileError.
void create_file(const fs::path& path, const SessionMetadata& m, const SessionCalibration& cal,
                 std::span<const SessionChannel> channels, const SessionFileWriter::Options& o) {
  if (path.empty() || !path.has_filename()) {
    throw SessionFileError(Problem::kCannotCreate,
                           fmt::format("'{}': no file name given; give one, e.g. group3.sqlite", path.string()));
  }
  const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    throw SessionFileError(Problem::kCannotCreate,
                           fmt::format("cannot create {}: the folder '{}' does not exist; create it or choose another "
                                       "path",
                                       path.string(), dir.string()));
  }
  if (fs::is_directory(path, ec)) {
    throw SessionFileError(Problem::kCannotCreate, fmt::format("cannot create {}: it is a folder; give a file name, "
                                                               "e.g. {}",
                                                               path.string(), (path / "group3.sqlite").string()));
  }
  for (const char* suffix : {"", "-wal", "-shm", "-journal"}) {
    const fs::path p = companion(path, suffix);
    if (!fs::exists(fs::symlink_status(p, ec))) continue;
    if (!o.overwrite) {
      throw SessionFileError(Problem::kExists,
                             fmt::format("{} already exists: a session file is never overwritten, so that no "
                                         "recording is lost; choose another name, or give --force to replace it",
                                         p.string()));
    }
    if (!fs::remove(p, ec)) {
      throw SessionFileError(Problem::kCannotCreate,
                             fmt::format("cannot replace {} ({}); remove it yourself or choose another name", p.string(),
                                         ec.message()));
    }
  }
  const fs::path tmp =
      dir / fmt::format(".{}.creating-{}-{}", path.filename().string(), ::getpid(), g_creation_counter.fetch_add(1));
  remove_quietly(tmp);
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(tmp.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) != SQLITE_OK) {
    const std::string why = db != nullptr ? sqlite3_errmsg(db) : "out of memory";
    const std::string os = errno_text(db);
    sqlite3_close(db);
    remove_quietly(tmp);
    throw SessionFileError(Problem::kCannotCreate,
                           fmt::format("cannot create {} in the folder '{}' ({}{}); choose a folder you can write to",
                                       path.string(), dir.string(), why, os.empty() ? "" : ": " + os));
  }
  sqlite3_extended_result_codes(db, 1);
  sqlite3_busy_timeout(db, o.busy_timeout_ms);
  try {
    write_creation(db, path, m, cal, channels, o.busy_timeout_ms);
  } catch (...) {
    sqlite3_close(db);
    remove_quietly(tmp);
    throw;
  }
  if (sqlite3_close(db) != SQLITE_OK || !sync_path(tmp, false)) {
    const std::string why = std::strerror(errno);
    remove_quietly(tmp);
    throw SessionFileError(Problem::kIo, fmt::format("cannot finish creating {} ({}); check the disk", path.string(), why));
  }
  // link() never replaces an existing file; a file system without hard links gets a rename
  // after the check above (a file created there in between would be replaced: a race a user
  // cannot make by accident).
  if (::link(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    if (err == EEXIST) {
      remove_quietly(tmp);
      throw SessionFileError(Problem::kExists, fmt::format("{} appeared while it was being created (another "
                                                           "recording?); choose another name",
                                                           path.string()));
    }
    if (::rename(tmp.c_str(), path.c_str()) != 0) {
      const std::string why = std::strerror(errno);
      remove_quietly(tmp);
      throw SessionFileError(Problem::kCannotCreate,
                             fmt::format("cannot create {} ({}); choose another folder", path.string(), why));
    }
  } else {
    ::unlink(tmp.c_str());
  }
  (void)sync_path(dir, true);
}

// ---------------------------------------------------------------------------------------------
// Text forms
// ---------------------------------------------------------------------------------------------

std::optional<CommandStatus> command_status_from(const std::string& s) {
  for (const CommandStatus c : {CommandStatus::kPending, CommandStatus::kOk, CommandStatus::kRefused,
                                CommandStatus::kFailed}) {
    if (s == to_string(c)) return c;
  }
  return std::nullopt;
}

std::optional<FdiEvent::Kind> fdi_kind_from(const std::string& s) {
  for (const FdiEvent::Kind k : {FdiEvent::Kind::kConfirmed, FdiEvent::Kind::kIsolated, FdiEvent::Kind::kBlind}) {
    if (s == to_string(k)) return k;
  }
  return std::nullopt;
}

std::optional<RecordedEventKind> event_kind_from(const std::string& s) {
  for (int k = 0; k <= static_cast<int>(RecordedEventKind::kRecorder); ++k) {
    const auto kind = static_cast<RecordedEventKind>(k);
    if (s == to_string(kind)) return kind;
  }
  return std::nullopt;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Names
// ---------------------------------------------------------------------------------------------

const char* to_string(SessionFileError::Problem problem) noexcept {
  switch (problem) {
    case Problem::kExists: return "exists";
    case Problem::kCannotCreate: return "cannot create";
    case Problem::kDiskFull: return "disk full";
    case Problem::kIo: return "I/O error";
    case Problem::kLocked: return "locked";
    case Problem::kNotFound: return "not found";
    case Problem::kNotSqlite: return "not SQLite";
    case Problem::kNotSession: return "not a session";
    case Problem::kNewerSchema: return "newer schema";
    case Problem::kDamaged: return "damaged";
  }
  return "unknown";
}

const char* to_string(SessionCalibration::Source source) noexcept {
  return source == SessionCalibration::Source::kFile ? "file" : "nominal";
}

const char* to_string(RecordedEventKind kind) noexcept {
  switch (kind) {
    case RecordedEventKind::kCommand: return "command";
    case RecordedEventKind::kTable: return "table";
    case RecordedEventKind::kFdi: return "fdi";
    case RecordedEventKind::kComponent: return "component";
    case RecordedEventKind::kSim: return "sim";
    case RecordedEventKind::kNote: return "note";
    case RecordedEventKind::kWizard: return "wizard";
    case RecordedEventKind::kRecorder: return "recorder";
  }
  return "unknown";
}

std::string link_stats_column(std::size_t i) {
  std::string c(kLinkCounterFields.at(i).name);
  for (char& ch : c) ch = ch == ' ' ? '_' : static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return c;
}

std::vector<SessionChannel> session_channels(const SessionConfig& config) {
  const estimators::Block& b = config.pipeline.block;
  std::vector<SessionChannel> out;
  for (int i = 0; i < b.channel_count(); ++i) {
    SessionChannel c;
    c.channel = i;
    c.label = b.channel_label(i);
    c.sensor = b.sensor_of(i);
    c.sensor_name = b.sensor(c.sensor).name;
    c.axis_inB = b.axis_inB(i);
    if (static_cast<std::size_t>(i) < config.pipeline.conversion.size()) {
      c.conversion = config.pipeline.conversion[static_cast<std::size_t>(i)];
    }
    out.push_back(std::move(c));
  }
  return out;
}

SessionEstimation session_estimation(const SessionConfig& config) {
  SessionEstimation e;
  e.noise_R_m2ps4 = config.pipeline.noise.R();
  e.nominal_sample_period_s = config.pipeline.nominal_sample_period_s;
  e.fdi = config.pipeline.bank.fdi;
  e.fdi_excludes = config.pipeline.bank.fdi_excludes;
  e.truth_R_BtoT = config.table.R_BtoT;
  e.truth_offsets = config.table.offsets;
  return e;
}

RecordedEvent recorded_event(const SessionEvent& e) {
  RecordedEvent r;
  r.t_s = e.t_s;
  switch (e.kind) {
    case SessionEvent::Kind::kCommand: r.kind = RecordedEventKind::kCommand; break;
    case SessionEvent::Kind::kTable: r.kind = RecordedEventKind::kTable; break;
    case SessionEvent::Kind::kFdi: r.kind = RecordedEventKind::kFdi; break;
    case SessionEvent::Kind::kComponent: r.kind = RecordedEventKind::kComponent; break;
    case SessionEvent::Kind::kSim: r.kind = RecordedEventKind::kSim; break;
  }
  r.source = e.source;
  r.text = e.text;
  r.session_seq = e.seq;
  r.command_id = e.command_id;
  r.status = e.status;
  r.fdi = e.fdi;
  return r;
}

// ---------------------------------------------------------------------------------------------
// Writer
// ---------------------------------------------------------------------------------------------

SessionFileWriter::SessionFileWriter(const fs::path& path, const SessionMetadata& metadata,
                                     const SessionCalibration& calibration, std::span<const SessionChannel> channels,
                                     const Options& options)
    : path_(path), channels_(static_cast<int>(channels.size())), busy_timeout_ms_(options.busy_timeout_ms) {
  if (channels_ < 1 || channels_ > daq::kMaxBoardChannels) {
    throw std::invalid_argument(fmt::format("session file {}: {} channels; a session has 1 … {}", path.string(),
                                            channels_, daq::kMaxBoardChannels));
  }
  create_file(path, metadata, calibration, channels, options);
  const int busy = options.busy_timeout_ms;
  if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE, nullptr) != SQLITE_OK) {
    const SessionFileError e = write_error(db_, path, "opening it for writing", busy);
    sqlite3_close(db_);
    db_ = nullptr;
    throw e;
  }
  sqlite3_extended_result_codes(db_, 1);
  sqlite3_busy_timeout(db_, busy);
  try {
    exec(db_, fmt::format("PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; PRAGMA cache_size = -{};",
                          kWriterCacheKiB),
         path, "opening it for writing", busy);
    begin_ = prepare(db_, "BEGIN", path, busy);
    commit_ = prepare(db_, "COMMIT", path, busy);
    insert_set_ = prepare(db_,
                          fmt::format("INSERT INTO samples ({}) VALUES ({})", samples_columns(channels_),
                                      placeholders(6 + channels_)),
                          path, busy);
    insert_event_ = prepare(db_,
                            "INSERT INTO events (t_s, kind, source, text, session_seq, command_id, status, fdi_kind, "
                            "fdi_host_time_ns, fdi_sensor, fdi_samples_in_alarm, fdi_statistic, fdi_threshold, "
                            "fdi_glr_best, fdi_glr_second, fdi_mask) VALUES (" +
                                placeholders(16) + ")",
                            path, busy);
    insert_table_ = prepare(db_,
                            "INSERT INTO table_states (t_s, polls, connected, have_status, target_roll_rad, "
                            "target_pitch_rad, actual_roll_rad, actual_pitch_rad, rate_roll_rad_s, rate_pitch_rad_s, "
                            "in_position, moving, homing, homed, estop, fault_code, fault, fault_axis) VALUES (" +
                                placeholders(18) + ")",
                            path, busy);
    insert_link_ = prepare(db_,
                           fmt::format("INSERT INTO link_stats ({}) VALUES ({})", link_columns(),
                                       placeholders(static_cast<int>(kLinkCounterFields.size()) + 3)),
                           path, busy);
    insert_poll_ = prepare(db_,
                           "INSERT INTO table_polls (host_time_ns, polled, at_rest, actual_roll_rad, actual_pitch_rad) "
                           "VALUES (?, ?, ?, ?, ?)",
                           path, busy);
    upsert_meta_ = prepare(db_, "INSERT OR REPLACE INTO metadata (key, value) VALUES (?, ?)", path, busy);
  } catch (...) {
    close();
    throw;
  }
}

SessionFileWriter::~SessionFileWriter() { close(); }

void SessionFileWriter::close() noexcept {
  if (db_ == nullptr) return;
  if (in_batch_) (void)sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  in_batch_ = false;
  pending_ = {};
  for (sqlite3_stmt* s :
       {begin_, commit_, insert_set_, insert_event_, insert_table_, insert_link_, insert_poll_, upsert_meta_}) {
    sqlite3_finalize(s);
  }
  begin_ = commit_ = insert_set_ = insert_event_ = insert_table_ = insert_link_ = insert_poll_ = upsert_meta_ =
      nullptr;
  // The last connection's close folds the log into the file and removes -wal and -shm; when that
  // fails (a full disk) they stay, holding the committed batches, and the next open reads them.
  sqlite3_close_v2(db_);
  db_ = nullptr;
}

void SessionFileWriter::fail(const char* doing) {
  const SessionFileError e = write_error(db_, path_, doing, busy_timeout_ms_);
  close();
  throw e;
}

void SessionFileWriter::step(sqlite3_stmt* s, const char* doing) {
  const int rc = sqlite3_step(s);
  sqlite3_reset(s);
  if (rc != SQLITE_DONE) fail(doing);
}

void SessionFileWriter::begin() {
  if (db_ == nullptr) {
    throw SessionFileError(Problem::kIo, fmt::format("{} is closed: nothing more can be written to it", path_.string()));
  }
  if (in_batch_) return;
  step(begin_, "starting a batch");
  in_batch_ = true;
}

void SessionFileWriter::add_sets(std::span<const daq::RawSample> sets) {
  for (const daq::RawSample& x : sets) {
    if (x.channel_count != channels_) {
      throw std::invalid_argument(fmt::format("session file {}: set {} has {} channels, the file {}", path_.string(),
                                              x.seq, static_cast<int>(x.channel_count), channels_));
    }
  }
  if (sets.empty()) return;
  begin();
  sqlite3_stmt* s = insert_set_;
  for (const daq::RawSample& x : sets) {
    sqlite3_bind_int64(s, 1, x.seq);
    sqlite3_bind_int64(s, 2, as_i64(x.device_time_us));
    sqlite3_bind_int64(s, 3, x.host_time_ns);
    sqlite3_bind_int(s, 4, x.status);
    sqlite3_bind_int(s, 5, x.temperature_cC);
    sqlite3_bind_int(s, 6, x.channel_count);
    for (int i = 0; i < channels_; ++i) sqlite3_bind_int(s, 7 + i, x.counts[static_cast<std::size_t>(i)]);
    step(s, "writing sample sets");
  }
  pending_.sets += sets.size();
}

void SessionFileWriter::add_event(const RecordedEvent& e) {
  begin();
  sqlite3_stmt* s = insert_event_;
  sqlite3_bind_double(s, 1, e.t_s);
  bind_text(s, 2, to_string(e.kind));
  bind_text(s, 3, e.source);
  bind_text(s, 4, e.text);
  const bool from_session = e.session_seq != 0;
  for (int i = 5; i <= 16; ++i) sqlite3_bind_null(s, i);
  if (from_session) {
    sqlite3_bind_int64(s, 5, as_i64(e.session_seq));
    sqlite3_bind_int64(s, 6, as_i64(e.command_id));
    bind_text(s, 7, to_string(e.status));
  }
  if (e.fdi) {
    const FdiEvent& f = *e.fdi;
    bind_text(s, 8, to_string(f.kind));
    sqlite3_bind_int64(s, 9, f.time_ns);
    sqlite3_bind_int(s, 10, f.sensor);
    sqlite3_bind_int(s, 11, f.samples_in_alarm);
    sqlite3_bind_double(s, 12, f.statistic);
    sqlite3_bind_double(s, 13, f.threshold);
    sqlite3_bind_double(s, 14, f.glr_best);
    sqlite3_bind_double(s, 15, f.glr_second);
    sqlite3_bind_int64(s, 16, f.mask.bits());
  }
  step(s, "writing an event");
  ++pending_.events;
}

void SessionFileWriter::add_table_state(const RecordedTableState& t) {
  begin();
  sqlite3_stmt* s = insert_table_;
  const TableStatus& st = t.status;
  sqlite3_bind_double(s, 1, t.t_s);
  sqlite3_bind_int64(s, 2, as_i64(t.polls));
  sqlite3_bind_int(s, 3, t.connected ? 1 : 0);
  sqlite3_bind_int(s, 4, t.have_status ? 1 : 0);
  if (t.have_status) {
    sqlite3_bind_double(s, 5, st.target.roll_rad);
    sqlite3_bind_double(s, 6, st.target.pitch_rad);
    sqlite3_bind_double(s, 7, st.actual.roll_rad);
    sqlite3_bind_double(s, 8, st.actual.pitch_rad);
    sqlite3_bind_double(s, 9, st.rate.roll_rad_s);
    sqlite3_bind_double(s, 10, st.rate.pitch_rad_s);
    sqlite3_bind_int(s, 11, st.in_position ? 1 : 0);
    sqlite3_bind_int(s, 12, st.moving ? 1 : 0);
    sqlite3_bind_int(s, 13, st.homing ? 1 : 0);
    sqlite3_bind_int(s, 14, st.homed ? 1 : 0);
    sqlite3_bind_int(s, 15, st.estop ? 1 : 0);
    sqlite3_bind_int(s, 16, static_cast<int>(st.fault));
    bind_text(s, 17, to_string(st.fault));
    bind_text(s, 18, to_string(st.fault_axis));
  } else {
    for (int i = 5; i <= 18; ++i) sqlite3_bind_null(s, i);
  }
  step(s, "writing a table state");
  ++pending_.table_states;
}

void SessionFileWriter::add_link_stats(const RecordedLinkStats& l) {
  begin();
  sqlite3_stmt* s = insert_link_;
  sqlite3_bind_double(s, 1, l.t_s);
  int i = 2;
  for (const LinkCounterField& f : kLinkCounterFields) sqlite3_bind_int64(s, i++, as_i64(l.link.*f.member));
  sqlite3_bind_int64(s, i++, as_i64(l.tap_dropped));
  sqlite3_bind_int64(s, i, as_i64(l.max_queue_depth));
  step(s, "writing link statistics");
  ++pending_.link_stats;
}

void SessionFileWriter::add_table_polls(std::span<const TablePoll> polls) {
  if (polls.empty()) return;
  begin();
  sqlite3_stmt* s = insert_poll_;
  for (const TablePoll& p : polls) {
    sqlite3_bind_int64(s, 1, p.time_ns);
    sqlite3_bind_int(s, 2, p.gap ? 0 : 1);
    sqlite3_bind_int(s, 3, p.at_rest ? 1 : 0);
    sqlite3_bind_double(s, 4, p.roll_rad);
    sqlite3_bind_double(s, 5, p.pitch_rad);
    step(s, "writing table polls");
  }
  pending_.table_polls += polls.size();
}

void SessionFileWriter::set_metadata(const std::string& key, const std::string& value) {
  begin();
  bind_meta(upsert_meta_, key, value);
  step(upsert_meta_, "writing its metadata");
}

void SessionFileWriter::set_metadata(const std::string& key, std::int64_t value) {
  begin();
  bind_meta(upsert_meta_, key, value);
  step(upsert_meta_, "writing its metadata");
}

void SessionFileWriter::commit() {
  if (!in_batch_) return;
  const int rc = sqlite3_step(commit_);
  sqlite3_reset(commit_);
  if (rc != SQLITE_DONE) {
    // A failed COMMIT may leave the transaction open (SQLITE_BUSY) or rolled back (SQLITE_FULL,
    // an I/O error): close() rolls back what is still open; the committed batches are untouched.
    fail("committing a batch");
  }
  in_batch_ = false;
  committed_.sets += pending_.sets;
  committed_.events += pending_.events;
  committed_.table_states += pending_.table_states;
  committed_.link_stats += pending_.link_stats;
  committed_.table_polls += pending_.table_polls;
  pending_ = {};
  ++batches_;
}

void SessionFileWriter::finish() {
  commit();
  if (db_ == nullptr) return;
  for (sqlite3_stmt* s :
       {begin_, commit_, insert_set_, insert_event_, insert_table_, insert_link_, insert_poll_, upsert_meta_}) {
    sqlite3_reset(s);
  }
  // Needs the file to itself: with a reader attached it fails (busy), and the file stays in WAL
  // mode; a failed checkpoint (a full disk) leaves the batches in the log, where readers find them.
  sqlite3_busy_timeout(db_, 0);
  (void)sqlite3_exec(db_, "PRAGMA journal_mode = DELETE", nullptr, nullptr, nullptr);
  close();
}

// ---------------------------------------------------------------------------------------------
// Reader
// ---------------------------------------------------------------------------------------------

SessionFileReader::SessionFileReader(const fs::path& path) : path_(path) {
  const std::string p = path.string();
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (!fs::exists(st)) {
    throw SessionFileError(Problem::kNotFound, fmt::format("{}: no such file; give the path of a session file (redlab "
                                                           "record --out FILE writes one)",
                                                           p));
  }
  if (fs::is_directory(st)) {
    throw SessionFileError(Problem::kNotFound, fmt::format("{} is a folder, not a session file; redlab session list {} "
                                                           "lists the sessions in it",
                                                           p, p));
  }
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) {
      throw SessionFileError(Problem::kNotFound,
                             fmt::format("{}: cannot read it ({}); check its permissions", p, std::strerror(errno)));
    }
    std::array<char, sizeof(kSqliteMagic)> head{};
    in.read(head.data(), static_cast<std::streamsize>(head.size()));
    if (in.gcount() != static_cast<std::streamsize>(head.size()) ||
        std::memcmp(head.data(), kSqliteMagic, sizeof(kSqliteMagic)) != 0) {
      throw SessionFileError(Problem::kNotSqlite,
                             fmt::format("{} is not a RedLab session file: it is not an SQLite database (it does not "
                                         "start with \"SQLite format 3\"); give a file written by redlab record",
                                         p));
    }
  }
  // A reader belongs to one thread at a time (the header's Threads): SQLite's per-call mutex is
  // not needed, and reading a set's columns one call each spent a fifth of the replay's reading in it.
  if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READONLY | SQLITE_OPEN_NOMUTEX, nullptr) != SQLITE_OK) {
    const std::string why = db_ != nullptr ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    db_ = nullptr;
    throw SessionFileError(Problem::kDamaged, fmt::format("{}: cannot open it ({}); check its permissions", p, why));
  }
  sqlite3_extended_result_codes(db_, 1);
  sqlite3_busy_timeout(db_, 2000);
  try {
    const auto pragma_int = [&](const char* pragma) {
      Stmt s(db_, std::string("PRAGMA ") + pragma);
      if (!s.ok() || s.step() != SQLITE_ROW) {
        const std::string why = sqlite3_errmsg(db_);
        const std::string os = errno_text(db_);
        throw SessionFileError(
            Problem::kDamaged,
            fmt::format("{} is an SQLite database that cannot be read ({}{}): it is damaged, or its -wal file is "
                        "missing or cannot be read beside it; give a session file redlab record wrote",
                        p, why, os.empty() ? "" : ": " + os));
      }
      return sqlite3_column_int64(s.get(), 0);
    };
    const std::int64_t app = pragma_int("application_id");
    const std::int64_t version = pragma_int("user_version");
    if (app != kSessionApplicationId) {
      std::string tables;
      int n = 0;
      Stmt s(db_, "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name LIMIT 6");
      while (s.ok() && s.step() == SQLITE_ROW) {
        const std::string name = n < 5 ? column_text(s.get(), 0) : std::string("…");
        tables += (n == 0 ? "" : ", ") + name;
        ++n;
      }
      throw SessionFileError(Problem::kNotSession,
                             fmt::format("{} is an SQLite database of another program, not a RedLab session "
                                         "(application_id {:#x}, {}); give a file written by redlab record",
                                         p, static_cast<std::uint32_t>(app),
                                         n == 0 ? std::string("no tables") : "tables " + tables));
    }
    if (version > kSessionSchemaVersion) {
      std::string software;
      Stmt s(db_, "SELECT value FROM metadata WHERE key = 'software'");
      if (s.ok() && s.step() == SQLITE_ROW) software = column_text(s.get(), 0);
      throw SessionFileError(Problem::kNewerSchema,
                             fmt::format("{} is a RedLab session of schema version {}, newer than the version {} this "
                                         "redlab reads; read it with a newer redlab{}",
                                         p, version, kSessionSchemaVersion,
                                         software.empty() ? std::string() : " (it was written by " + software + ")"));
    }
    if (version < 1) {
      throw SessionFileError(Problem::kDamaged, fmt::format("{} has no schema version (user_version {}): it is not a "
                                                            "complete session file; record the session again",
                                                            p, version));
    }
    schema_version_ = static_cast<int>(version);
    for (const char* table : kTables) {
      Stmt s(db_, "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?");
      if (s.ok()) sqlite3_bind_text(s.get(), 1, table, -1, SQLITE_STATIC);
      if (!s.ok() || s.step() != SQLITE_ROW) {
        throw SessionFileError(Problem::kDamaged,
                               fmt::format("{} lacks the table '{}' of a session file of schema {}: it is damaged or "
                                           "was changed by another program",
                                           p, table, schema_version_));
      }
    }
    // Metadata.
    std::map<std::string, int> seen;
    std::map<std::string, double> estimation_value;
    std::map<std::string, std::string> estimation_text;
    Stmt m(db_, "SELECT key, value FROM metadata");
    if (!m.ok()) fail("reading its metadata");
    int rc = 0;
    std::string format;
    while ((rc = m.step()) == SQLITE_ROW) {
      const std::string key = column_text(m.get(), 0);
      const std::string text = column_text(m.get(), 1);
      const std::int64_t i = sqlite3_column_int64(m.get(), 1);
      SessionMetadata& d = metadata_;
      if (key == "format") format = text;
      else if (key == "lab") d.lab = text;
      else if (key == "group") d.group = text;
      else if (key == "operator") d.operator_name = text;
      else if (key == "rig") d.rig = text;
      else if (key == "rig_file") d.rig_file = text;
      else if (key == "rig_file_text") d.rig_file_text = text;
      else if (key == "block") d.block = text;
      else if (key == "channels") d.channels = static_cast<int>(i);
      else if (key == "software") d.software = text;
      else if (key == "seed") d.seed = as_u64(i);
      else if (key == "rate_Hz") d.rate_Hz = sqlite3_column_double(m.get(), 1);
      else if (key == "source") d.source = text;
      else if (key == "start_utc") d.start_utc = text;
      else if (key == "end_utc") d.end_utc = text;
      else if (key == "end_reason") d.end_reason = text;
      else if (key == "session_clock_zero_ns") d.session_clock_zero_ns = i;
      else if (key == "recorded_from_start") d.recorded_from_start = i != 0;
      else if (key == "command_line") d.command_line = text;
      else if (key == "truth_R_BtoT") estimation_text[key] = text;
      else if (key.rfind("fdi_", 0) == 0 || key.rfind("truth_", 0) == 0 || key == "nominal_sample_period_s") {
        estimation_value[key] = sqlite3_column_double(m.get(), 1);
      }
    }
    if (rc != SQLITE_DONE) fail("reading its metadata");
    if (format != kSessionFormat) {
      throw SessionFileError(Problem::kDamaged, fmt::format("{}: its metadata has format '{}', not '{}': it is damaged "
                                                            "or was changed by another program",
                                                            p, format, kSessionFormat));
    }
    if (metadata_.channels < 1 || metadata_.channels > daq::kMaxBoardChannels) {
      throw SessionFileError(Problem::kDamaged, fmt::format("{}: its metadata gives {} channels (1 … {}): it is "
                                                            "damaged",
                                                            p, metadata_.channels, daq::kMaxBoardChannels));
    }
    // Channels.
    Stmt c(db_,
           "SELECT channel, label, sensor, sensor_name, axis_x, axis_y, axis_z, offset_counts, scale_mps2_per_count, "
           "quadratic_per_mps2 FROM channels ORDER BY channel");
    if (!c.ok()) fail("reading its channels");
    while ((rc = c.step()) == SQLITE_ROW) {
      SessionChannel ch;
      ch.channel = sqlite3_column_int(c.get(), 0);
      ch.label = column_text(c.get(), 1);
      ch.sensor = sqlite3_column_int(c.get(), 2);
      ch.sensor_name = column_text(c.get(), 3);
      ch.axis_inB = Vec3(sqlite3_column_double(c.get(), 4), sqlite3_column_double(c.get(), 5),
                         sqlite3_column_double(c.get(), 6));
      ch.conversion.offset_counts = sqlite3_column_double(c.get(), 7);
      ch.conversion.scale_mps2_per_count = sqlite3_column_double(c.get(), 8);
      ch.conversion.quadratic_per_mps2 = sqlite3_column_double(c.get(), 9);
      channels_.push_back(std::move(ch));
    }
    if (rc != SQLITE_DONE) fail("reading its channels");
    if (static_cast<int>(channels_.size()) != metadata_.channels) {
      throw SessionFileError(Problem::kDamaged, fmt::format("{}: its channels table has {} rows, its metadata says {} "
                                                            "channels: it is damaged",
                                                            p, channels_.size(), metadata_.channels));
    }
    // The pipeline's settings (written since replay came): all of them, or the file is damaged.
    if (!estimation_value.empty() || !estimation_text.empty()) {
      const auto value = [&](const char* key) {
        const auto it = estimation_value.find(key);
        if (it == estimation_value.end()) {
          throw SessionFileError(Problem::kDamaged, fmt::format("{}: its metadata has the pipeline's settings without "
                                                                "'{}': it is damaged or was changed by another program",
                                                                p, key));
        }
        return it->second;
      };
      SessionEstimation e;
      e.nominal_sample_period_s = value("nominal_sample_period_s");
      e.fdi.p_fa = value("fdi_p_fa");
      e.fdi.cusum_drift = value("fdi_cusum_drift");
      e.fdi.cusum_rate = value("fdi_cusum_rate");
      e.fdi.window = static_cast<int>(value("fdi_window"));
      e.fdi.p_isolate = value("fdi_p_isolate");
      e.fdi.isolation_margin = value("fdi_isolation_margin");
      e.fdi.p_clear = value("fdi_p_clear");
      e.fdi.confirm_samples = static_cast<int>(value("fdi_confirm_samples"));
      e.fdi.noise_correlation = value("fdi_noise_correlation");
      e.fdi_excludes = value("fdi_excludes") != 0.0;
      e.truth_offsets.roll_rad = value("truth_offset_roll_rad");
      e.truth_offsets.pitch_rad = value("truth_offset_pitch_rad");
      const std::optional<Mat3> R_BtoT = matrix_from_text(estimation_text["truth_R_BtoT"]);
      if (!R_BtoT) {
        throw SessionFileError(Problem::kDamaged, fmt::format("{}: its metadata 'truth_R_BtoT' is '{}', not 9 numbers: "
                                                              "it is damaged or was changed by another program",
                                                              p, estimation_text["truth_R_BtoT"]));
      }
      e.truth_R_BtoT = *R_BtoT;
      const int n = metadata_.channels;
      e.noise_R_m2ps4 = MatNN::Constant(n, n, std::numeric_limits<double>::quiet_NaN());
      int entries = 0;
      if (has_table(db_, "channel_noise")) {
        Stmt q(db_, "SELECT row, col, r_m2ps4 FROM channel_noise");
        if (!q.ok()) fail("reading its channel noise");
        while ((rc = q.step()) == SQLITE_ROW) {
          const std::int64_t r = sqlite3_column_int64(q.get(), 0);
          const std::int64_t col = sqlite3_column_int64(q.get(), 1);
          if (r >= 0 && r < n && col >= 0 && col < n) {
            e.noise_R_m2ps4(r, col) = column_real(q.get(), 2);
            ++entries;
          }
        }
        if (rc != SQLITE_DONE) fail("reading its channel noise");
      }
      if (entries != n * n || !e.noise_R_m2ps4.allFinite()) {
        throw SessionFileError(Problem::kDamaged, fmt::format("{}: its channel_noise table holds {} of the {} entries "
                                                              "of R for {} channels: it is damaged",
                                                              p, entries, n * n, n));
      }
      metadata_.estimation = std::move(e);
    }
    has_polls_ = has_table(db_, "table_polls");
    // The columns of link_stats: a counter added within schema 1 may be missing (the file predates
    // it); any other column missing is damage.
    {
      std::vector<std::string> have;
      Stmt t(db_, "PRAGMA table_info(link_stats)");
      if (!t.ok()) fail("reading the columns of its link statistics");
      while ((rc = t.step()) == SQLITE_ROW) have.push_back(column_text(t.get(), 1));
      if (rc != SQLITE_DONE) fail("reading the columns of its link statistics");
      const auto has_column = [&](const std::string& name) {
        return std::find(have.begin(), have.end(), name) != have.end();
      };
      std::vector<std::string> required{"t_s", "tap_dropped", "max_queue_depth"};
      for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) {
        const std::string column = link_stats_column(i);
        const bool optional = std::find(kLinkCountersAddedWithinSchema1.begin(), kLinkCountersAddedWithinSchema1.end(),
                                        column) != kLinkCountersAddedWithinSchema1.end();
        if (!optional) {
          required.push_back(column);
        } else if (!has_column(column)) {
          missing_link_counters_.push_back(column);
        }
      }
      for (const std::string& column : required) {
        if (!has_column(column)) {
          throw SessionFileError(Problem::kDamaged,
                                 fmt::format("{}: its table link_stats lacks the column '{}' of a session file of "
                                             "schema {}: it is damaged or was changed by another program",
                                             p, column, schema_version_));
        }
      }
    }
    // Calibrations.
    Stmt k(db_, "SELECT t_s, source, path, description, file_text FROM calibration ORDER BY id");
    if (!k.ok()) fail("reading its calibration");
    while ((rc = k.step()) == SQLITE_ROW) {
      SessionCalibration cal;
      cal.t_s = sqlite3_column_double(k.get(), 0);
      cal.source = column_text(k.get(), 1) == "file" ? SessionCalibration::Source::kFile
                                                     : SessionCalibration::Source::kNominal;
      cal.path = column_text(k.get(), 2);
      cal.description = column_text(k.get(), 3);
      cal.file_text = column_text(k.get(), 4);
      calibrations_.push_back(std::move(cal));
    }
    if (rc != SQLITE_DONE) fail("reading its calibration");
  } catch (...) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw;
  }
}

SessionFileReader::~SessionFileReader() { sqlite3_close(db_); }

void SessionFileReader::fail(const char* doing) const {
  const std::string why = sqlite3_errmsg(db_);
  const std::string os = errno_text(db_);
  throw SessionFileError(Problem::kDamaged, fmt::format("{}: cannot read it while {} ({}{}): it is damaged",
                                                        path_.string(), doing, why, os.empty() ? "" : ": " + os));
}

SessionCounts SessionFileReader::counts() const {
  SessionCounts n;
  const auto count = [&](const char* table) {
    Stmt s(db_, std::string("SELECT count(*) FROM ") + table);
    if (!s.ok() || s.step() != SQLITE_ROW) fail("counting its rows");
    return as_u64(sqlite3_column_int64(s.get(), 0));
  };
  n.sets = count("samples");
  n.events = count("events");
  n.table_states = count("table_states");
  n.link_stats = count("link_stats");
  n.table_polls = has_polls_ ? count("table_polls") : 0;
  return n;
}

SetSpan SessionFileReader::set_span() const {
  SetSpan span;
  Stmt s(db_, "SELECT seq, host_time_ns FROM samples ORDER BY id");
  if (!s.ok()) fail("reading its sample sets");
  int rc = 0;
  std::uint32_t previous = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    const auto seq = static_cast<std::uint32_t>(sqlite3_column_int64(s.get(), 0));
    const std::int64_t host = sqlite3_column_int64(s.get(), 1);
    if (span.empty) {
      span.empty = false;
      span.first_seq = seq;
      span.first_host_ns = host;
    } else if (seq != previous + 1U) {
      ++span.seq_breaks;
      const std::uint32_t step = seq - previous;  // modulo 2³²
      if (step < (1U << 31)) span.seq_missing += step - 1U;
    }
    previous = seq;
    span.last_seq = seq;
    span.last_host_ns = host;
  }
  if (rc != SQLITE_DONE) fail("reading its sample sets");
  return span;
}

std::vector<std::string> SessionFileReader::integrity_check() const {
  std::vector<std::string> out;
  Stmt s(db_, fmt::format("PRAGMA integrity_check({})", kIntegrityFindings));
  if (!s.ok()) return {std::string("cannot run the check: ") + sqlite3_errmsg(db_)};
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) out.push_back(column_text(s.get(), 0));
  if (rc != SQLITE_DONE) out.push_back(std::string("the check stopped: ") + sqlite3_errmsg(db_));
  return out;
}

std::uint64_t SessionFileReader::read_sets(std::uint64_t after_row, std::size_t max,
                                           std::vector<daq::RawSample>& out) const {
  const int n = metadata_.channels;
  Stmt s(db_, fmt::format("SELECT id, {} FROM samples WHERE id > ? ORDER BY id LIMIT ?", samples_columns(n)));
  if (!s.ok()) fail("reading its sample sets");
  sqlite3_bind_int64(s.get(), 1, as_i64(after_row));
  sqlite3_bind_int64(s.get(), 2, static_cast<std::int64_t>(max));
  std::uint64_t last = after_row;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    sqlite3_stmt* q = s.get();
    daq::RawSample x;
    last = as_u64(sqlite3_column_int64(q, 0));
    x.seq = static_cast<std::uint32_t>(sqlite3_column_int64(q, 1));
    x.device_time_us = as_u64(sqlite3_column_int64(q, 2));
    x.host_time_ns = sqlite3_column_int64(q, 3);
    x.status = static_cast<std::uint16_t>(sqlite3_column_int(q, 4));
    x.temperature_cC = static_cast<std::int16_t>(sqlite3_column_int(q, 5));
    x.channel_count = static_cast<std::uint8_t>(sqlite3_column_int(q, 6));
    for (int i = 0; i < n; ++i) x.counts[static_cast<std::size_t>(i)] = sqlite3_column_int(q, 7 + i);
    out.push_back(x);
  }
  if (rc != SQLITE_DONE) fail("reading its sample sets");
  return last;
}

std::vector<RecordedEvent> SessionFileReader::events() const {
  std::vector<RecordedEvent> out;
  Stmt s(db_,
         "SELECT t_s, kind, source, text, session_seq, command_id, status, fdi_kind, fdi_host_time_ns, fdi_sensor, "
         "fdi_samples_in_alarm, fdi_statistic, fdi_threshold, fdi_glr_best, fdi_glr_second, fdi_mask FROM events "
         "ORDER BY id");
  if (!s.ok()) fail("reading its events");
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    sqlite3_stmt* q = s.get();
    RecordedEvent e;
    e.t_s = sqlite3_column_double(q, 0);
    e.kind = event_kind_from(column_text(q, 1)).value_or(RecordedEventKind::kNote);
    e.source = column_text(q, 2);
    e.text = column_text(q, 3);
    e.session_seq = column_null(q, 4) ? 0 : as_u64(sqlite3_column_int64(q, 4));
    e.command_id = column_null(q, 5) ? 0 : as_u64(sqlite3_column_int64(q, 5));
    e.status = command_status_from(column_text(q, 6)).value_or(CommandStatus::kOk);
    if (const auto k = fdi_kind_from(column_text(q, 7))) {
      FdiEvent f;
      f.kind = *k;
      f.time_ns = sqlite3_column_int64(q, 8);
      f.sensor = sqlite3_column_int(q, 9);
      f.samples_in_alarm = sqlite3_column_int(q, 10);
      f.statistic = column_real(q, 11);
      f.threshold = column_real(q, 12);
      f.glr_best = column_real(q, 13);
      f.glr_second = column_real(q, 14);
      f.mask = estimators::ChannelMask(static_cast<std::uint32_t>(sqlite3_column_int64(q, 15)));
      e.fdi = f;
    }
    out.push_back(std::move(e));
  }
  if (rc != SQLITE_DONE) fail("reading its events");
  return out;
}

std::vector<RecordedTableState> SessionFileReader::table_states() const {
  std::vector<RecordedTableState> out;
  Stmt s(db_,
         "SELECT t_s, polls, connected, have_status, target_roll_rad, target_pitch_rad, actual_roll_rad, "
         "actual_pitch_rad, rate_roll_rad_s, rate_pitch_rad_s, in_position, moving, homing, homed, estop, fault_code, "
         "fault_axis FROM table_states ORDER BY id");
  if (!s.ok()) fail("reading its table states");
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    sqlite3_stmt* q = s.get();
    RecordedTableState t;
    t.t_s = sqlite3_column_double(q, 0);
    t.polls = as_u64(sqlite3_column_int64(q, 1));
    t.connected = sqlite3_column_int(q, 2) != 0;
    t.have_status = sqlite3_column_int(q, 3) != 0;
    if (t.have_status) {
      TableStatus& st = t.status;
      st.target = {column_real(q, 4), column_real(q, 5)};
      st.actual = {column_real(q, 6), column_real(q, 7)};
      st.rate = {column_real(q, 8), column_real(q, 9)};
      st.in_position = sqlite3_column_int(q, 10) != 0;
      st.moving = sqlite3_column_int(q, 11) != 0;
      st.homing = sqlite3_column_int(q, 12) != 0;
      st.homed = sqlite3_column_int(q, 13) != 0;
      st.estop = sqlite3_column_int(q, 14) != 0;
      st.fault = static_cast<TableFault>(sqlite3_column_int(q, 15));
      st.fault_axis = column_text(q, 16) == to_string(TableAxis::kPitch) ? TableAxis::kPitch : TableAxis::kRoll;
    }
    out.push_back(t);
  }
  if (rc != SQLITE_DONE) fail("reading its table states");
  return out;
}

std::vector<TablePoll> SessionFileReader::table_polls() const {
  std::vector<TablePoll> out;
  if (!has_polls_) return out;
  Stmt s(db_, "SELECT host_time_ns, polled, at_rest, actual_roll_rad, actual_pitch_rad FROM table_polls ORDER BY id");
  if (!s.ok()) fail("reading its table polls");
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    sqlite3_stmt* q = s.get();
    TablePoll p;
    p.time_ns = sqlite3_column_int64(q, 0);
    p.gap = sqlite3_column_int(q, 1) == 0;
    p.at_rest = sqlite3_column_int(q, 2) != 0;
    p.roll_rad = sqlite3_column_double(q, 3);
    p.pitch_rad = sqlite3_column_double(q, 4);
    out.push_back(p);
  }
  if (rc != SQLITE_DONE) fail("reading its table polls");
  return out;
}

bool SessionFileReader::has_link_counter(std::size_t i) const {
  const std::string column = link_stats_column(i);
  return std::find(missing_link_counters_.begin(), missing_link_counters_.end(), column) ==
         missing_link_counters_.end();
}

std::vector<RecordedLinkStats> SessionFileReader::link_stats() const {
  std::vector<RecordedLinkStats> out;
  // The counters the file has (a file written before a counter existed lacks its column: it stays 0).
  std::vector<std::size_t> present;
  std::string columns = "t_s";
  for (std::size_t k = 0; k < kLinkCounterFields.size(); ++k) {
    if (!has_link_counter(k)) continue;
    present.push_back(k);
    columns += ", " + link_stats_column(k);
  }
  columns += ", tap_dropped, max_queue_depth";
  Stmt s(db_, fmt::format("SELECT {} FROM link_stats ORDER BY id", columns));
  if (!s.ok()) fail("reading its link statistics");
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    sqlite3_stmt* q = s.get();
    RecordedLinkStats l;
    l.t_s = sqlite3_column_double(q, 0);
    int i = 1;
    for (const std::size_t k : present) l.link.*kLinkCounterFields[k].member = as_u64(sqlite3_column_int64(q, i++));
    l.tap_dropped = as_u64(sqlite3_column_int64(q, i++));
    l.max_queue_depth = as_u64(sqlite3_column_int64(q, i));
    out.push_back(l);
  }
  if (rc != SQLITE_DONE) fail("reading its link statistics");
  return out;
}

}  // namespace redlab::rig
