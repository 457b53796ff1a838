#pragma once
/// Export of a session file (session_file.hpp) for tools that do not read SQLite: one CSV file per
/// table of the session, for spreadsheets, PlotJuggler and MATLAB's readtable, and a MATLAB .mat
/// file (level 5, zlib-compressed, written with libmatio) holding one struct per table.
/// app/docs/export.md documents the files, their columns and the units in their names.
///
/// The tables are flattened once (session_export_tables(): typed columns, row by row) and the two
/// writers are consumers of that one flattening, so the CSV and the .mat file hold the same values.
///
/// Promises:
///   - Values are exported as stored: integers as integers (ADC counts, sequence numbers, ns and µs
///     stamps), reals in the shortest text that reads back as the very same double, the session
///     time of a sample set or a table poll exactly from its nanoseconds (9 decimals in the CSV; in
///     the .mat file the double nearest to it, which is what the CSV's text reads back as).
///   - Every file is written under a hidden temporary name in the folder it goes to and renamed
///     into place only when all of the export's files are complete: an export that fails (a full
///     disk, a file-size limit, an I/O error) removes its temporary files and leaves the folder as
///     it was; a process killed meanwhile leaves only hidden ".NAME.exporting-PID" files.
///   - Nothing is overwritten without `force`.
///   - A file-size limit fails the write (SessionExportError kDiskFull) instead of ending the
///     process: the export ignores SIGXFSZ when it has its default disposition, as the recorder does.
///
/// Threads: one export at a time per reader (the reader belongs to one thread at a time). The .mat
/// export installs its own log function in matio (process-wide: matio has one) so that matio's
/// messages become the export's error text instead of lines on stderr.
/// Consumer code: it allocates and does I/O; never call it from an acquisition thread.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

#include "redlab/rig/session_file.hpp"

namespace redlab::rig {

/// Why an export could not be written. what() names the file or folder, says what happened and
/// what to do. (A session file that cannot be read throws SessionFileError, from its reader.)
class SessionExportError : public std::runtime_error {
 public:
  enum class Problem : std::uint8_t {
    kExists,       ///< the folder is not empty, or the .mat file exists, and force was not given
    kCannotWrite,  ///< no permission, not a folder, an I/O error, the library failed
    kDiskFull,     ///< the disk is full or the file-size limit is reached (ENOSPC, EFBIG, EDQUOT)
    kTooLarge,     ///< a table does not fit a variable of a MAT level-5 file (2 GiB)
  };
  SessionExportError(Problem problem, const std::string& message)
      : std::runtime_error(message), problem_(problem) {}
  [[nodiscard]] Problem problem() const noexcept { return problem_; }

 private:
  Problem problem_;
};
/// "exists", "cannot write", "disk full", "too large".
const char* to_string(SessionExportError::Problem problem) noexcept;

/// How a column's values are typed, in the CSV and in the .mat file.
enum class ExportColumnType : std::uint8_t {
  kInteger,      ///< an exact integer below 2⁵³ (counts, seq, flags, counters): CSV digits; MAT double
  kInteger64,    ///< a 64-bit stamp (host_time_ns, device_time_us): CSV digits; MAT int64
  kReal,         ///< a double: CSV its shortest round-trip text; MAT double
  kSessionTime,  ///< session time from an exact count of ns (cell: std::int64_t ns): CSV seconds with
                 ///< 9 decimals, exact; MAT the double nearest to it (s)
  kText,         ///< UTF-8 text: CSV quoted as RFC 4180 asks; MAT a cell array of char (UTF-16)
  kUtc,          ///< ISO 8601 UTC with µs, "2026-01-05T09:00:01.250000Z": CSV only (MAT: from t_s and
                 ///< metadata.t0_utc)
};

/// One cell: absent (SQL NULL, not applicable, a counter the file predates: an empty CSV field,
/// NaN in a MAT double, 0 in a MAT int64), an integer, a real, or text.
using ExportCell = std::variant<std::monostate, std::int64_t, double, std::string>;

/// One column: its name is the CSV header and the MAT field, with its unit ("t_s", "c0_counts",
/// "actual_roll_deg", "r_m2ps4"); a name without a unit is a count, a flag, an index or text.
struct ExportColumn {
  std::string name;
  ExportColumnType type{ExportColumnType::kReal};
};

/// One table of the session, read row by row (the sample sets in chunks, never all at once).
class ExportTable {
 public:
  ExportTable(std::string name, std::vector<ExportColumn> columns, std::uint64_t rows)
      : name_(std::move(name)), columns_(std::move(columns)), rows_(rows) {}
  virtual ~ExportTable() = default;
  ExportTable(const ExportTable&) = delete;
  ExportTable& operator=(const ExportTable&) = delete;

  /// "samples": the file samples.csv, the MAT variable `samples`.
  [[nodiscard]] const std::string& name() const noexcept { return name_; }
  [[nodiscard]] const std::vector<ExportColumn>& columns() const noexcept { return columns_; }
  /// Rows it gives (SessionFileReader::counts() for the session's tables).
  [[nodiscard]] std::uint64_t rows() const noexcept { return rows_; }
  /// The next row, one cell per column, into `row`; false after the last row. Throws
  /// SessionFileError when the session file cannot be read.
  virtual bool next(std::vector<ExportCell>& row) = 0;

 private:
  std::string name_;
  std::vector<ExportColumn> columns_;
  std::uint64_t rows_{0};
};

/// One metadata entry: the key of the `metadata` table (or `t0_utc`, added by the export) and its
/// value (kInteger, kInteger64, kReal or kText).
struct ExportMetadataEntry {
  std::string key;
  ExportColumnType type{ExportColumnType::kText};
  ExportCell value;
};

/// The session's metadata in the order of rig/docs/session-file.md, plus `t0_utc`: the UTC of
/// session time 0, from start_utc (to the second) and the session time the recording started at
/// (its first `recorder` event; 0 without one). "" when start_utc is missing or unreadable.
std::vector<ExportMetadataEntry> session_export_metadata(const SessionFileReader& reader);

/// Every table of the session, in this order: metadata (key, value), calibration, channels,
/// channel_noise (when the file has the pipeline's settings), samples (counts), samples_mps2 (the
/// counts converted with the `channels` table's conversion), events, table_states, table_polls
/// (when the file has them), link_stats. `reader` must outlive them.
std::vector<std::unique_ptr<ExportTable>> session_export_tables(const SessionFileReader& reader);

struct SessionExportOptions {
  /// CSV: write into a folder that is not empty, replacing the files of an earlier export (and
  /// removing those of its tables this session has not); other files stay. MAT: replace the file.
  bool force{false};
};

/// One file written.
struct ExportedTable {
  std::string table;             ///< "samples"
  std::filesystem::path file;    ///< DIR/samples.csv, or the .mat file (one for every table)
  std::uint64_t rows{0};
  std::size_t columns{0};
};

struct SessionExportSummary {
  std::vector<ExportedTable> tables;
  /// What a reader of the export should know: the recording was not closed, a counter the file
  /// predates, no start_utc for the UTC columns.
  std::vector<std::string> notes;
  std::uintmax_t bytes{0};       ///< of every file written
};

/// Writes DIR/<table>.csv for every table of session_export_tables(), with a header row. DIR is
/// created when missing (with its parents); an existing DIR that is not empty is refused
/// (kExists, naming it) unless options.force. Throws SessionExportError, and SessionFileError when
/// the session file cannot be read to its end (nothing is written then either).
SessionExportSummary export_session_csv(const SessionFileReader& reader, const std::filesystem::path& dir,
                                        const SessionExportOptions& options);

/// Writes a MAT level-5 file, zlib-compressed (MATLAB 7 and later, GNU Octave, SciPy's loadmat):
/// one scalar struct per table with one field per column (column vectors; MAT double, int64, or a
/// cell array of char, ExportColumnType), and the struct `metadata` with one field per key. An
/// existing file is refused (kExists) unless options.force. A table too large for a level-5
/// variable is refused (kTooLarge: export it as CSV). Throws as export_session_csv().
SessionExportSummary export_session_mat(const SessionFileReader& reader, const std::filesystem::path& file,
                                        const SessionExportOptions& options);

}  // namespace redlab::rig
