#include "redlab/rig/session_export.hpp"

#include <fcntl.h>
#include <matio.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <limits>
#include <optional>
#include <string_view>

#include <fmt/format.h>

namespace redlab::rig {

namespace fs = std::filesystem;
using ExportProblem = SessionExportError::Problem;

namespace {

/// Sets read from the session file per query while the samples are exported.
constexpr std::size_t kExportSetsPerRead = 4096;
/// Buffer of a CSV file being written (bytes).
constexpr std::size_t kExportCsvBuffer = 1 << 20;
/// The largest variable of a MAT level-5 file (bytes): its sizes are 32-bit, and MATLAB refuses a
/// level-5 variable of 2 GiB or more.
constexpr double kExportMatVariableLimit = 2147483648.0;
/// Bytes of a MAT level-5 array's header (tag, flags, dimensions, name) a cell of text costs.
constexpr double kExportMatCellOverhead = 64.0;
/// Less free space than this counts as a full disk (bytes).
constexpr std::uintmax_t kExportNearlyFull = 1 << 20;
/// degrees per radian.
constexpr double kExportDegPerRad = 57.29577951308232;
/// The CSV files of an export, all tables a session can have (for --force's clean-up).
constexpr std::array<std::string_view, 10> kExportTableNames{
    "metadata", "calibration", "channels", "channel_noise", "samples", "samples_mps2",
    "events",   "table_states", "table_polls", "link_stats"};

/// A file-size limit must fail the write (EFBIG), not end the process (SIGXFSZ's default action).
void export_ignore_sigxfsz() noexcept {
  struct sigaction old {};
  if (::sigaction(SIGXFSZ, nullptr, &old) == 0 && (old.sa_flags & SA_SIGINFO) == 0 && old.sa_handler == SIG_DFL) {
    struct sigaction ignore {};
    ignore.sa_handler = SIG_IGN;
    sigemptyset(&ignore.sa_mask);
    (void)::sigaction(SIGXFSZ, &ignore, nullptr);
  }
}

/// Why writing `file` failed with `err`, when it is a full disk or the file-size limit; nullopt
/// otherwise. A library that loses errno (matio) is judged by the limit and the free space.
std::optional<std::string> export_full_disk(const fs::path& file, int err) {
  if (err == ENOSPC || err == EDQUOT) return std::string(std::strerror(err));
  rlimit limit{};
  if (::getrlimit(RLIMIT_FSIZE, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY) {
    std::error_code ec;
    const std::uintmax_t size = fs::file_size(file, ec);
    constexpr std::uintmax_t kWriteSlack = 1 << 16;  // one buffer's write past the limit
    if (err == EFBIG || (!ec && size + kWriteSlack > static_cast<std::uintmax_t>(limit.rlim_cur))) {
      return fmt::format("{}, the file-size limit of {} bytes is reached", std::strerror(EFBIG),
                         static_cast<std::uintmax_t>(limit.rlim_cur));
    }
  }
  if (err == EFBIG) return std::string(std::strerror(EFBIG));
  struct statvfs info {};
  const fs::path dir = file.parent_path().empty() ? fs::path(".") : file.parent_path();
  if (::statvfs(dir.c_str(), &info) == 0 &&
      static_cast<std::uintmax_t>(info.f_bavail) * info.f_frsize < kExportNearlyFull) {
    return std::string(std::strerror(ENOSPC));
  }
  return std::nullopt;
}

/// The error of a failed write of `file` (what the user asked for is `shown`).
SessionExportError export_write_error(const fs::path& file, const fs::path& shown, int err, const std::string& why) {
  if (const std::optional<std::string> full = export_full_disk(file, err)) {
    return {ExportProblem::kDiskFull,
            fmt::format("disk full writing {} ({}): free some space, raise the file-size limit (ulimit -f) or export "
                        "to another disk; the partial files were removed",
                        shown.string(), *full)};
  }
  return {ExportProblem::kCannotWrite,
          fmt::format("cannot write {} ({}): check the disk and the folder's permissions; the partial files were "
                      "removed",
                      shown.string(), why.empty() ? std::string(std::strerror(err)) : why)};
}

/// fsync of a file or folder; false on failure (errno set).
bool export_sync(const fs::path& p, bool directory) {
  const int fd = ::open(p.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDONLY) | O_CLOEXEC);
  if (fd < 0) return false;
  const bool ok = ::fsync(fd) == 0;
  ::close(fd);
  return ok;
}

/// The hidden name a file of the export is written under before it is renamed into place.
fs::path export_temporary(const fs::path& final_path) {
  return final_path.parent_path() / fmt::format(".{}.exporting-{}", final_path.filename().string(), ::getpid());
}

// ---------------------------------------------------------------------------------------------
// Times
// ---------------------------------------------------------------------------------------------

/// "2026-01-05T09:00:00Z" as seconds since 1970 (UTC); nullopt unless it is that form.
std::optional<std::int64_t> export_parse_utc(const std::string& text) {
  std::tm tm{};
  char z = '\0';
  int consumed = 0;
  if (std::sscanf(text.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%c%n", &tm.tm_year, &tm.tm_mon, &tm.tm_mday, &tm.tm_hour,
                  &tm.tm_min, &tm.tm_sec, &z, &consumed) != 7 ||
      z != 'Z' || static_cast<std::size_t>(consumed) != text.size()) {
    return std::nullopt;
  }
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  return static_cast<std::int64_t>(::timegm(&tm));
}

std::int64_t export_floor_div(std::int64_t a, std::int64_t b) {
  const std::int64_t q = a / b;
  return (a % b != 0 && (a < 0) != (b < 0)) ? q - 1 : q;
}

/// ISO 8601 UTC with µs of a session time, from the UTC of session time 0 (µs since 1970).
class ExportUtcClock {
 public:
  explicit ExportUtcClock(std::optional<std::int64_t> t0_us) : t0_us_(t0_us) {}
  [[nodiscard]] bool known() const { return t0_us_.has_value(); }
  [[nodiscard]] std::optional<std::int64_t> t0_us() const { return t0_us_; }
  /// "" when start_utc was not known.
  std::string text_ns(std::int64_t session_ns) {
    if (!t0_us_) return {};
    return text_us(*t0_us_ + export_floor_div(session_ns, 1000));
  }
  std::string text_s(double session_s) {
    if (!t0_us_ || !std::isfinite(session_s)) return {};
    return text_us(*t0_us_ + static_cast<std::int64_t>(std::llround(session_s * 1e6)));  // the nearest µs
  }
  std::string text_us(std::int64_t utc_us) {
    const std::int64_t secs = export_floor_div(utc_us, 1'000'000);
    const std::int64_t us = utc_us - secs * 1'000'000;
    if (secs != cached_s_ || prefix_.empty()) {
      const auto t = static_cast<std::time_t>(secs);
      std::tm tm{};
      gmtime_r(&t, &tm);
      std::array<char, 32> buf{};
      std::strftime(buf.data(), buf.size(), "%Y-%m-%dT%H:%M:%S", &tm);
      prefix_ = buf.data();
      cached_s_ = secs;
    }
    return fmt::format("{}.{:06d}Z", prefix_, us);
  }

 private:
  std::optional<std::int64_t> t0_us_;
  std::int64_t cached_s_{0};
  std::string prefix_;
};

/// The UTC of session time 0 (µs since 1970): start_utc was taken when the recording started, at
/// the session time of its first `recorder` event (0 without one).
std::optional<std::int64_t> export_t0_us(const SessionFileReader& r, const std::vector<RecordedEvent>& events) {
  const std::optional<std::int64_t> start = export_parse_utc(r.metadata().start_utc);
  if (!start) return std::nullopt;
  double start_session_s = 0.0;
  for (const RecordedEvent& e : events) {
    if (e.kind == RecordedEventKind::kRecorder) {
      start_session_s = e.t_s;
      break;
    }
  }
  return *start * 1'000'000 - static_cast<std::int64_t>(std::llround(start_session_s * 1e6));
}

// ---------------------------------------------------------------------------------------------
// Tables
// ---------------------------------------------------------------------------------------------

ExportCell export_int(std::int64_t v) { return ExportCell{v}; }
ExportCell export_uint(std::uint64_t v) { return ExportCell{static_cast<std::int64_t>(v)}; }
ExportCell export_real(double v) { return std::isnan(v) ? ExportCell{} : ExportCell{v}; }
ExportCell export_text(std::string v) { return ExportCell{std::move(v)}; }
ExportCell export_flag(bool v) { return ExportCell{std::int64_t{v ? 1 : 0}}; }

/// A table built whole (every table but the sample sets: they are small).
class ExportRowsTable final : public ExportTable {
 public:
  ExportRowsTable(std::string name, std::vector<ExportColumn> columns, std::vector<std::vector<ExportCell>> rows)
      : ExportTable(std::move(name), std::move(columns), rows.size()), rows_(std::move(rows)) {}
  bool next(std::vector<ExportCell>& row) override {
    if (next_ == rows_.size()) return false;
    row = std::move(rows_[next_++]);
    return true;
  }

 private:
  std::vector<std::vector<ExportCell>> rows_;
  std::size_t next_{0};
};

/// The sample sets, read from the file in chunks: counts (`samples`) or m/s² (`samples_mps2`).
class ExportSamplesTable final : public ExportTable {
 public:
  ExportSamplesTable(const SessionFileReader& r, bool mps2, std::optional<std::int64_t> t0_us, std::uint64_t rows)
      : ExportTable(mps2 ? "samples_mps2" : "samples", columns_of(r, mps2), rows),
        reader_(r),
        mps2_(mps2),
        utc_(t0_us),
        zero_ns_(r.metadata().session_clock_zero_ns),
        channels_(r.metadata().channels) {
    for (const SessionChannel& c : r.channels()) conversion_.push_back(c.conversion);
  }

  bool next(std::vector<ExportCell>& row) override {
    if (pos_ == buffer_.size()) {
      buffer_.clear();
      pos_ = 0;
      last_row_ = reader_.read_sets(last_row_, kExportSetsPerRead, buffer_);
      if (buffer_.empty()) return false;
    }
    const daq::RawSample& x = buffer_[pos_++];
    ++set_;
    const std::int64_t t_ns = x.host_time_ns - zero_ns_;
    row.clear();
    row.push_back(export_uint(set_));
    row.push_back(export_text(utc_.text_ns(t_ns)));
    row.push_back(export_int(t_ns));
    if (!mps2_) {
      row.push_back(export_int(x.seq));
      row.push_back(export_uint(x.device_time_us));
      row.push_back(export_int(x.host_time_ns));
      row.push_back(export_int(x.status));
      row.push_back(export_int(x.temperature_cC));
      row.push_back((x.status & daq::status_bit::kTemperatureValid) != 0 ? export_real(x.temperature_cC / 100.0)
                                                                          : ExportCell{});
    }
    for (int c = 0; c < channels_; ++c) {
      const std::int32_t counts = x.counts[static_cast<std::size_t>(c)];
      row.push_back(mps2_ ? export_real(conversion_[static_cast<std::size_t>(c)].to_mps2(counts))
                          : export_int(counts));
    }
    return true;
  }

 private:
  static std::vector<ExportColumn> columns_of(const SessionFileReader& r, bool mps2) {
    using T = ExportColumnType;
    std::vector<ExportColumn> c{{"set", T::kInteger}, {"utc", T::kUtc}, {"t_s", T::kSessionTime}};
    if (!mps2) {
      c.push_back({"seq", T::kInteger});
      c.push_back({"device_time_us", T::kInteger64});
      c.push_back({"host_time_ns", T::kInteger64});
      c.push_back({"status", T::kInteger});
      c.push_back({"temperature_cC", T::kInteger});
      c.push_back({"temperature_degC", T::kReal});
    }
    for (int i = 0; i < r.metadata().channels; ++i) {
      c.push_back({fmt::format("c{}_{}", i, mps2 ? "mps2" : "counts"), mps2 ? T::kReal : T::kInteger});
    }
    return c;
  }

  const SessionFileReader& reader_;
  bool mps2_;
  ExportUtcClock utc_;
  std::int64_t zero_ns_;
  int channels_;
  std::vector<NominalConversion> conversion_;
  std::vector<daq::RawSample> buffer_;
  std::size_t pos_{0};
  std::uint64_t last_row_{0};
  std::uint64_t set_{0};
};

std::vector<ExportMetadataEntry> export_metadata_entries(const SessionFileReader& r,
                                                         std::optional<std::int64_t> t0_us) {
  using T = ExportColumnType;
  const SessionMetadata& m = r.metadata();
  std::vector<ExportMetadataEntry> e;
  const auto text = [&](const char* key, const std::string& v) { e.push_back({key, T::kText, export_text(v)}); };
  const auto integer = [&](const char* key, std::int64_t v) { e.push_back({key, T::kInteger, export_int(v)}); };
  const auto real = [&](const char* key, double v) { e.push_back({key, T::kReal, export_real(v)}); };
  text("format", kSessionFormat);
  integer("schema_version", r.schema_version());
  text("lab", m.lab);
  text("group", m.group);
  text("operator", m.operator_name);
  text("rig", m.rig);
  text("rig_file", m.rig_file);
  text("rig_file_text", m.rig_file_text);
  text("block", m.block);
  integer("channels", m.channels);
  text("software", m.software);
  if (m.seed) e.push_back({"seed", T::kInteger64, export_uint(*m.seed)});
  real("rate_Hz", m.rate_Hz);
  text("source", m.source);
  text("start_utc", m.start_utc);
  e.push_back({"session_clock_zero_ns", T::kInteger64, export_int(m.session_clock_zero_ns)});
  integer("recorded_from_start", m.recorded_from_start ? 1 : 0);
  text("command_line", m.command_line);
  if (!m.end_utc.empty()) text("end_utc", m.end_utc);
  if (!m.end_reason.empty()) text("end_reason", m.end_reason);
  if (m.estimation) {
    const SessionEstimation& s = *m.estimation;
    real("nominal_sample_period_s", s.nominal_sample_period_s);
    real("fdi_p_fa", s.fdi.p_fa);
    real("fdi_cusum_drift", s.fdi.cusum_drift);
    real("fdi_cusum_rate", s.fdi.cusum_rate);
    integer("fdi_window", s.fdi.window);
    real("fdi_p_isolate", s.fdi.p_isolate);
    real("fdi_isolation_margin", s.fdi.isolation_margin);
    real("fdi_p_clear", s.fdi.p_clear);
    integer("fdi_confirm_samples", s.fdi.confirm_samples);
    real("fdi_noise_correlation", s.fdi.noise_correlation);
    integer("fdi_excludes", s.fdi_excludes ? 1 : 0);
    std::string R;
    for (int i = 0; i < 9; ++i) R += fmt::format("{}{}", i == 0 ? "" : " ", s.truth_R_BtoT(i / 3, i % 3));
    text("truth_R_BtoT", R);
    real("truth_offset_roll_rad", s.truth_offsets.roll_rad);
    real("truth_offset_pitch_rad", s.truth_offsets.pitch_rad);
  }
  ExportUtcClock utc(t0_us);
  text("t0_utc", t0_us ? utc.text_us(*t0_us) : std::string());
  return e;
}

std::unique_ptr<ExportTable> export_metadata_table(const std::vector<ExportMetadataEntry>& entries) {
  std::vector<std::vector<ExportCell>> rows;
  for (const ExportMetadataEntry& e : entries) {
    std::string value;
    if (const auto* i = std::get_if<std::int64_t>(&e.value)) {
      value = e.key == "seed" ? fmt::format("{}", static_cast<std::uint64_t>(*i)) : fmt::format("{}", *i);
    } else if (const auto* d = std::get_if<double>(&e.value)) {
      value = fmt::format("{}", *d);
    } else if (const auto* s = std::get_if<std::string>(&e.value)) {
      value = *s;
    }
    rows.push_back({export_text(e.key), export_text(std::move(value))});
  }
  return std::make_unique<ExportRowsTable>(
      "metadata", std::vector<ExportColumn>{{"key", ExportColumnType::kText}, {"value", ExportColumnType::kText}},
      std::move(rows));
}

std::unique_ptr<ExportTable> export_calibration_table(const SessionFileReader& r) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  for (const SessionCalibration& c : r.calibrations()) {
    rows.push_back({export_real(c.t_s), export_text(to_string(c.source)), export_text(c.path),
                    export_text(c.description), export_text(c.file_text)});
  }
  return std::make_unique<ExportRowsTable>(
      "calibration",
      std::vector<ExportColumn>{{"t_s", T::kReal}, {"source", T::kText}, {"path", T::kText}, {"description", T::kText},
                                {"file_text", T::kText}},
      std::move(rows));
}

std::unique_ptr<ExportTable> export_channels_table(const SessionFileReader& r) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  for (const SessionChannel& c : r.channels()) {
    rows.push_back({export_int(c.channel), export_text(c.label), export_int(c.sensor), export_text(c.sensor_name),
                    export_real(c.axis_inB.x()), export_real(c.axis_inB.y()), export_real(c.axis_inB.z()),
                    export_real(c.conversion.offset_counts), export_real(c.conversion.scale_mps2_per_count),
                    export_real(c.conversion.quadratic_per_mps2)});
  }
  return std::make_unique<ExportRowsTable>(
      "channels",
      std::vector<ExportColumn>{{"channel", T::kInteger},
                                {"label", T::kText},
                                {"sensor", T::kInteger},
                                {"sensor_name", T::kText},
                                {"axis_x", T::kReal},
                                {"axis_y", T::kReal},
                                {"axis_z", T::kReal},
                                {"offset_counts", T::kReal},
                                {"scale_mps2_per_count", T::kReal},
                                {"quadratic_per_mps2", T::kReal}},
      std::move(rows));
}

std::unique_ptr<ExportTable> export_noise_table(const SessionEstimation& e) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  const MatNN& R = e.noise_R_m2ps4;
  for (Eigen::Index i = 0; i < R.rows(); ++i) {
    for (Eigen::Index j = 0; j < R.cols(); ++j) rows.push_back({export_int(i), export_int(j), export_real(R(i, j))});
  }
  return std::make_unique<ExportRowsTable>(
      "channel_noise", std::vector<ExportColumn>{{"row", T::kInteger}, {"col", T::kInteger}, {"r_m2ps4", T::kReal}},
      std::move(rows));
}

std::unique_ptr<ExportTable> export_events_table(const std::vector<RecordedEvent>& events, ExportUtcClock utc,
                                                 std::int64_t zero_ns) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  std::int64_t id = 0;
  for (const RecordedEvent& e : events) {
    std::vector<ExportCell> row{export_int(++id),       export_text(utc.text_s(e.t_s)), export_real(e.t_s),
                                export_text(to_string(e.kind)), export_text(e.source), export_text(e.text)};
    const bool from_session = e.session_seq != 0;
    row.push_back(from_session ? export_uint(e.session_seq) : ExportCell{});
    row.push_back(from_session ? export_uint(e.command_id) : ExportCell{});
    row.push_back(from_session ? export_text(to_string(e.status)) : ExportCell{});
    if (e.fdi) {
      const FdiEvent& f = *e.fdi;
      row.push_back(export_text(to_string(f.kind)));
      row.push_back(export_int(f.time_ns - zero_ns));  // its t_s, exactly
      row.push_back(export_int(f.time_ns));
      row.push_back(export_int(f.sensor));
      row.push_back(export_int(f.samples_in_alarm));
      row.push_back(export_real(f.statistic));
      row.push_back(export_real(f.threshold));
      row.push_back(export_real(f.glr_best));
      row.push_back(export_real(f.glr_second));
      row.push_back(export_int(f.mask.bits()));
    } else {
      row.resize(row.size() + 10);
    }
    rows.push_back(std::move(row));
  }
  return std::make_unique<ExportRowsTable>("events",
                                           std::vector<ExportColumn>{{"event", T::kInteger},
                                                                     {"utc", T::kUtc},
                                                                     {"t_s", T::kReal},
                                                                     {"kind", T::kText},
                                                                     {"source", T::kText},
                                                                     {"text", T::kText},
                                                                     {"session_seq", T::kInteger},
                                                                     {"command_id", T::kInteger},
                                                                     {"status", T::kText},
                                                                     {"fdi_kind", T::kText},
                                                                     {"fdi_t_s", T::kSessionTime},
                                                                     {"fdi_host_time_ns", T::kInteger64},
                                                                     {"fdi_sensor", T::kInteger},
                                                                     {"fdi_samples_in_alarm", T::kInteger},
                                                                     {"fdi_statistic", T::kReal},
                                                                     {"fdi_threshold", T::kReal},
                                                                     {"fdi_glr_best", T::kReal},
                                                                     {"fdi_glr_second", T::kReal},
                                                                     {"fdi_mask", T::kInteger}},
                                           std::move(rows));
}

/// An angle (rad) as two cells: rad as stored, and degrees.
void export_angle(std::vector<ExportCell>& row, double rad) {
  row.push_back(export_real(rad));
  row.push_back(export_real(rad * kExportDegPerRad));
}

std::unique_ptr<ExportTable> export_table_states_table(const SessionFileReader& r, ExportUtcClock utc) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  std::int64_t id = 0;
  for (const RecordedTableState& s : r.table_states()) {
    std::vector<ExportCell> row{export_int(++id), export_text(utc.text_s(s.t_s)), export_real(s.t_s),
                                export_uint(s.polls), export_flag(s.connected), export_flag(s.have_status)};
    if (s.have_status) {
      const TableStatus& st = s.status;
      export_angle(row, st.target.roll_rad);
      export_angle(row, st.target.pitch_rad);
      export_angle(row, st.actual.roll_rad);
      export_angle(row, st.actual.pitch_rad);
      export_angle(row, st.rate.roll_rad_s);
      export_angle(row, st.rate.pitch_rad_s);
      for (const bool b : {st.in_position, st.moving, st.homing, st.homed, st.estop}) row.push_back(export_flag(b));
      row.push_back(export_int(static_cast<std::int64_t>(st.fault)));
      row.push_back(export_text(to_string(st.fault)));
      row.push_back(export_text(to_string(st.fault_axis)));
    } else {
      row.resize(row.size() + 20);
    }
    rows.push_back(std::move(row));
  }
  std::vector<ExportColumn> c{{"row", T::kInteger},   {"utc", T::kUtc},        {"t_s", T::kReal},
                              {"polls", T::kInteger}, {"connected", T::kInteger}, {"have_status", T::kInteger}};
  for (const char* a : {"target_roll", "target_pitch", "actual_roll", "actual_pitch"}) {
    c.push_back({fmt::format("{}_rad", a), T::kReal});
    c.push_back({fmt::format("{}_deg", a), T::kReal});
  }
  for (const char* a : {"rate_roll", "rate_pitch"}) {
    c.push_back({fmt::format("{}_rad_s", a), T::kReal});
    c.push_back({fmt::format("{}_deg_s", a), T::kReal});
  }
  for (const char* f : {"in_position", "moving", "homing", "homed", "estop", "fault_code"}) c.push_back({f, T::kInteger});
  c.push_back({"fault", T::kText});
  c.push_back({"fault_axis", T::kText});
  return std::make_unique<ExportRowsTable>("table_states", std::move(c), std::move(rows));
}

std::unique_ptr<ExportTable> export_table_polls_table(const SessionFileReader& r, ExportUtcClock utc) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  const std::int64_t zero = r.metadata().session_clock_zero_ns;
  std::int64_t id = 0;
  for (const TablePoll& p : r.table_polls()) {
    std::vector<ExportCell> row{export_int(++id),      export_text(utc.text_ns(p.time_ns - zero)),
                                export_int(p.time_ns - zero), export_int(p.time_ns),
                                export_flag(!p.gap),   export_flag(p.at_rest)};
    export_angle(row, p.roll_rad);
    export_angle(row, p.pitch_rad);
    rows.push_back(std::move(row));
  }
  return std::make_unique<ExportRowsTable>(
      "table_polls",
      std::vector<ExportColumn>{{"poll", T::kInteger},
                                {"utc", T::kUtc},
                                {"t_s", T::kSessionTime},
                                {"host_time_ns", T::kInteger64},
                                {"polled", T::kInteger},
                                {"at_rest", T::kInteger},
                                {"actual_roll_rad", T::kReal},
                                {"actual_roll_deg", T::kReal},
                                {"actual_pitch_rad", T::kReal},
                                {"actual_pitch_deg", T::kReal}},
      std::move(rows));
}

std::unique_ptr<ExportTable> export_link_stats_table(const SessionFileReader& r, ExportUtcClock utc) {
  using T = ExportColumnType;
  std::vector<std::vector<ExportCell>> rows;
  std::int64_t id = 0;
  for (const RecordedLinkStats& l : r.link_stats()) {
    std::vector<ExportCell> row{export_int(++id), export_text(utc.text_s(l.t_s)), export_real(l.t_s)};
    for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) {
      // A counter the file predates is absent, not 0.
      row.push_back(r.has_link_counter(i) ? export_uint(l.link.*kLinkCounterFields[i].member) : ExportCell{});
    }
    row.push_back(export_uint(l.tap_dropped));
    row.push_back(export_uint(l.max_queue_depth));
    rows.push_back(std::move(row));
  }
  std::vector<ExportColumn> c{{"row", T::kInteger}, {"utc", T::kUtc}, {"t_s", T::kReal}};
  for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) c.push_back({link_stats_column(i), T::kInteger});
  c.push_back({"tap_dropped", T::kInteger});
  c.push_back({"max_queue_depth", T::kInteger});
  return std::make_unique<ExportRowsTable>("link_stats", std::move(c), std::move(rows));
}

std::vector<std::string> export_notes(const SessionFileReader& r) {
  std::vector<std::string> notes;
  if (!r.closed()) {
    notes.push_back("the recording was not closed (killed, or stopped on a full disk): the export holds the batches "
                    "it committed");
  }
  for (const std::string& c : r.missing_link_counters()) {
    notes.push_back(fmt::format("the file was written before the link counter '{}' existed: its link_stats column is "
                                "empty",
                                c));
  }
  if (!export_parse_utc(r.metadata().start_utc)) {
    notes.push_back(fmt::format("the file's start_utc '{}' is not an ISO 8601 UTC time: the utc columns are empty",
                                r.metadata().start_utc));
  }
  return notes;
}

// ---------------------------------------------------------------------------------------------
// CSV
// ---------------------------------------------------------------------------------------------

/// The exact text of a session time of `ns` nanoseconds, in seconds: "-0.000000001", "12.500000000".
void export_append_seconds(fmt::memory_buffer& out, std::int64_t ns) {
  const bool negative = ns < 0;
  const std::uint64_t a = negative ? 0U - static_cast<std::uint64_t>(ns) : static_cast<std::uint64_t>(ns);
  fmt::format_to(std::back_inserter(out), "{}{}.{:09d}", negative ? "-" : "", a / 1'000'000'000U,
                 a % 1'000'000'000U);
}

/// A text field as RFC 4180 asks: in double quotes, its quotes doubled, when it holds a comma, a
/// quote, a line break or a leading or trailing space.
void export_append_csv_text(fmt::memory_buffer& out, const std::string& s) {
  const bool quote = s.find_first_of(",\"\r\n") != std::string::npos ||
                     (!s.empty() && (s.front() == ' ' || s.back() == ' '));
  if (!quote) {
    out.append(s.data(), s.data() + s.size());
    return;
  }
  out.push_back('"');
  for (const char c : s) {
    if (c == '"') out.push_back('"');
    out.push_back(c);
  }
  out.push_back('"');
}

void export_append_csv_cell(fmt::memory_buffer& out, const ExportCell& cell, ExportColumnType type) {
  if (const auto* i = std::get_if<std::int64_t>(&cell)) {
    if (type == ExportColumnType::kSessionTime) {
      export_append_seconds(out, *i);
    } else {
      fmt::format_to(std::back_inserter(out), "{}", *i);
    }
  } else if (const auto* d = std::get_if<double>(&cell)) {
    fmt::format_to(std::back_inserter(out), "{}", *d);  // the shortest text that reads back as it
  } else if (const auto* s = std::get_if<std::string>(&cell)) {
    export_append_csv_text(out, *s);
  }
}

/// One CSV file being written under its temporary name; the first failed write is kept.
class ExportCsvFile {
 public:
  ExportCsvFile(const fs::path& temporary, const fs::path& shown) : path_(temporary), shown_(shown) {
    file_ = std::fopen(temporary.c_str(), "wbx");
    if (file_ == nullptr) throw export_write_error(path_, shown_, errno, {});
    std::setvbuf(file_, nullptr, _IOFBF, kExportCsvBuffer);
  }
  ~ExportCsvFile() {
    if (file_ != nullptr) std::fclose(file_);
  }
  ExportCsvFile(const ExportCsvFile&) = delete;
  ExportCsvFile& operator=(const ExportCsvFile&) = delete;

  void write(const fmt::memory_buffer& b) {
    if (std::fwrite(b.data(), 1, b.size(), file_) != b.size()) fail();
  }
  /// Flushes, syncs and closes it; throws on failure.
  void finish() {
    if (std::fflush(file_) != 0) fail();
    if (::fsync(::fileno(file_)) != 0) fail();
    std::FILE* f = file_;
    file_ = nullptr;
    if (std::fclose(f) != 0) throw export_write_error(path_, shown_, errno, {});
  }

 private:
  [[noreturn]] void fail() {
    const int err = errno;
    std::fclose(file_);
    file_ = nullptr;
    throw export_write_error(path_, shown_, err, {});
  }

  fs::path path_;
  fs::path shown_;
  std::FILE* file_{nullptr};
};

std::uintmax_t export_write_csv(ExportTable& table, const fs::path& temporary, const fs::path& shown) {
  ExportCsvFile file(temporary, shown);
  const std::vector<ExportColumn>& columns = table.columns();
  fmt::memory_buffer line;
  for (std::size_t i = 0; i < columns.size(); ++i) {
    if (i != 0) line.push_back(',');
    export_append_csv_text(line, columns[i].name);
  }
  line.push_back('\n');
  std::vector<ExportCell> row;
  while (table.next(row)) {
    for (std::size_t i = 0; i < columns.size(); ++i) {
      if (i != 0) line.push_back(',');
      if (i < row.size()) export_append_csv_cell(line, row[i], columns[i].type);
    }
    line.push_back('\n');
    if (line.size() >= kExportCsvBuffer / 2) {
      file.write(line);
      line.clear();
    }
  }
  file.write(line);
  file.finish();
  std::error_code ec;
  const std::uintmax_t bytes = fs::file_size(temporary, ec);
  return ec ? 0 : bytes;
}

// ---------------------------------------------------------------------------------------------
// MAT
// ---------------------------------------------------------------------------------------------

/// matio's messages, kept for the error that follows instead of printed.
thread_local std::string g_export_matio_message;

void export_matio_log(int /*level*/, char* message) {
  g_export_matio_message = message != nullptr ? message : "";
}

/// UTF-8 as UTF-16 (MATLAB's char); a byte that is not UTF-8 becomes U+FFFD.
std::vector<mat_uint16_t> export_utf16(const std::string& s) {
  std::vector<mat_uint16_t> out;
  out.reserve(s.size());
  std::size_t i = 0;
  const auto byte = [&](std::size_t k) { return static_cast<unsigned char>(s[k]); };
  while (i < s.size()) {
    const unsigned char b = byte(i);
    std::uint32_t cp = 0xFFFD;
    std::size_t n = 1;
    if (b < 0x80) {
      cp = b;
    } else if ((b & 0xE0) == 0xC0) {
      n = 2;
    } else if ((b & 0xF0) == 0xE0) {
      n = 3;
    } else if ((b & 0xF8) == 0xF0) {
      n = 4;
    }
    if (n > 1) {
      bool ok = i + n <= s.size();
      std::uint32_t v = b & (0x7FU >> n);
      for (std::size_t k = 1; ok && k < n; ++k) {
        ok = (byte(i + k) & 0xC0) == 0x80;
        v = (v << 6) | (byte(i + k) & 0x3FU);
      }
      if (ok) {
        cp = v;
      } else {
        n = 1;
      }
    }
    i += n;
    if (cp >= 0x10000) {
      cp -= 0x10000;
      out.push_back(static_cast<mat_uint16_t>(0xD800 + (cp >> 10)));
      out.push_back(static_cast<mat_uint16_t>(0xDC00 + (cp & 0x3FF)));
    } else {
      out.push_back(static_cast<mat_uint16_t>(cp));
    }
  }
  return out;
}

/// A MATLAB char row vector (0×0 when empty), owned by the caller until handed to matio.
matvar_t* export_mat_char(const std::string& s) {
  std::vector<mat_uint16_t> u = export_utf16(s);
  std::array<std::size_t, 2> dims{u.empty() ? 0U : 1U, u.size()};
  return Mat_VarCreate(nullptr, MAT_C_CHAR, MAT_T_UINT16, 2, dims.data(), u.empty() ? nullptr : u.data(), 0);
}

/// A column vector of doubles (rows × 1) or of int64.
matvar_t* export_mat_doubles(std::vector<double>& v) {
  std::array<std::size_t, 2> dims{v.size(), 1};
  return Mat_VarCreate(nullptr, MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims.data(), v.empty() ? nullptr : v.data(), 0);
}
matvar_t* export_mat_int64s(std::vector<std::int64_t>& v) {
  std::array<std::size_t, 2> dims{v.size(), 1};
  return Mat_VarCreate(nullptr, MAT_C_INT64, MAT_T_INT64, 2, dims.data(), v.empty() ? nullptr : v.data(), 0);
}
/// A cell array (rows × 1) of char.
matvar_t* export_mat_cells(const std::vector<std::string>& v) {
  std::vector<matvar_t*> cells;
  cells.reserve(v.size());
  for (const std::string& s : v) cells.push_back(export_mat_char(s));
  std::array<std::size_t, 2> dims{v.size(), 1};
  return Mat_VarCreate(nullptr, MAT_C_CELL, MAT_T_CELL, 2, dims.data(), cells.empty() ? nullptr : cells.data(), 0);
}

/// Frees a matio variable at scope end.
struct ExportMatVar {
  matvar_t* v{nullptr};
  ExportMatVar() = default;
  explicit ExportMatVar(matvar_t* p) : v(p) {}
  ~ExportMatVar() {
    if (v != nullptr) Mat_VarFree(v);
  }
  ExportMatVar(const ExportMatVar&) = delete;
  ExportMatVar& operator=(const ExportMatVar&) = delete;
};

/// A struct (1×1) named `name` with the fields `names`, each set from `fields` (taken over).
matvar_t* export_mat_struct(const std::string& name, const std::vector<std::string>& names,
                            std::vector<matvar_t*>& fields) {
  std::vector<const char*> field_names;
  for (const std::string& n : names) field_names.push_back(n.c_str());
  field_names.push_back(nullptr);
  const std::array<std::size_t, 2> dims{1, 1};
  matvar_t* s = Mat_VarCreateStruct2(name.c_str(), 2, dims.data(), field_names.data());
  if (s == nullptr) {
    for (matvar_t*& f : fields) {
      Mat_VarFree(f);
      f = nullptr;
    }
    return nullptr;
  }
  for (std::size_t i = 0; i < fields.size(); ++i) {
    if (fields[i] != nullptr) Mat_VarSetStructFieldByIndex(s, i, 0, fields[i]);
    fields[i] = nullptr;
  }
  return s;
}

/// The bytes a column of `rows` values takes in a MAT variable (text: estimated after reading).
double export_mat_bytes(const ExportColumn& c, std::uint64_t rows) {
  return c.type == ExportColumnType::kUtc || c.type == ExportColumnType::kText ? 0.0 : 8.0 * static_cast<double>(rows);
}

/// Reads `table` whole into one MAT struct and writes it; returns false when matio fails.
void export_mat_table(mat_t* mat, ExportTable& table, const fs::path& temporary, const fs::path& shown) {
  const std::vector<ExportColumn>& columns = table.columns();
  double bytes = 0.0;
  for (const ExportColumn& c : columns) bytes += export_mat_bytes(c, table.rows());
  const auto too_large = [&](double b) {
    return SessionExportError(ExportProblem::kTooLarge,
                              fmt::format("{}: the table {} takes {:.2f} GB, more than the 2.15 GB a variable of a MAT "
                                          "level-5 file can hold; export it with --csv instead",
                                          shown.string(), table.name(), b / 1e9));
  };
  if (bytes >= kExportMatVariableLimit) throw too_large(bytes);
  struct Column {
    std::vector<double> reals;
    std::vector<std::int64_t> integers;
    std::vector<std::string> texts;
  };
  std::vector<Column> data(columns.size());
  std::vector<ExportCell> row;
  while (table.next(row)) {
    for (std::size_t i = 0; i < columns.size(); ++i) {
      const ExportCell empty;
      const ExportCell& cell = i < row.size() ? row[i] : empty;
      Column& col = data[i];
      switch (columns[i].type) {
        case ExportColumnType::kUtc: break;
        case ExportColumnType::kText: {
          const auto* s = std::get_if<std::string>(&cell);
          col.texts.push_back(s != nullptr ? *s : std::string());
          bytes += kExportMatCellOverhead + 2.0 * static_cast<double>(col.texts.back().size());
          break;
        }
        case ExportColumnType::kInteger64: {
          const auto* v = std::get_if<std::int64_t>(&cell);
          col.integers.push_back(v != nullptr ? *v : 0);
          break;
        }
        case ExportColumnType::kSessionTime: {
          const auto* v = std::get_if<std::int64_t>(&cell);
          // The nearest double to ns/1e9 (both exact below 2⁵³): what the CSV's 9 decimals read back as.
          col.reals.push_back(v != nullptr ? static_cast<double>(*v) / 1e9 : std::numeric_limits<double>::quiet_NaN());
          break;
        }
        case ExportColumnType::kInteger:
        case ExportColumnType::kReal: {
          if (const auto* v = std::get_if<std::int64_t>(&cell)) {
            col.reals.push_back(static_cast<double>(*v));
          } else if (const auto* d = std::get_if<double>(&cell)) {
            col.reals.push_back(*d);
          } else {
            col.reals.push_back(std::numeric_limits<double>::quiet_NaN());
          }
          break;
        }
      }
    }
    if (bytes >= kExportMatVariableLimit) throw too_large(bytes);
  }
  std::vector<std::string> names;
  std::vector<matvar_t*> fields;
  for (std::size_t i = 0; i < columns.size(); ++i) {
    Column& col = data[i];
    switch (columns[i].type) {
      case ExportColumnType::kUtc: continue;
      case ExportColumnType::kText: fields.push_back(export_mat_cells(col.texts)); break;
      case ExportColumnType::kInteger64: fields.push_back(export_mat_int64s(col.integers)); break;
      default: fields.push_back(export_mat_doubles(col.reals)); break;
    }
    names.push_back(columns[i].name);
    col = Column{};  // matio holds its copy
  }
  const ExportMatVar s(export_mat_struct(table.name(), names, fields));
  errno = 0;
  if (s.v == nullptr || Mat_VarWrite(mat, s.v, MAT_COMPRESSION_ZLIB) != 0) {
    throw export_write_error(temporary, shown, errno, g_export_matio_message);
  }
}

void export_mat_metadata(mat_t* mat, const std::vector<ExportMetadataEntry>& entries, const fs::path& temporary,
                         const fs::path& shown) {
  std::vector<std::string> names;
  std::vector<matvar_t*> fields;
  for (const ExportMetadataEntry& e : entries) {
    names.push_back(e.key);
    if (const auto* s = std::get_if<std::string>(&e.value)) {
      fields.push_back(export_mat_char(*s));
    } else if (const auto* i = std::get_if<std::int64_t>(&e.value)) {
      if (e.type == ExportColumnType::kInteger64) {
        std::vector<std::int64_t> v{*i};
        fields.push_back(export_mat_int64s(v));
      } else {
        std::vector<double> v{static_cast<double>(*i)};
        fields.push_back(export_mat_doubles(v));
      }
    } else {
      const auto* d = std::get_if<double>(&e.value);
      std::vector<double> v{d != nullptr ? *d : std::numeric_limits<double>::quiet_NaN()};
      fields.push_back(export_mat_doubles(v));
    }
  }
  const ExportMatVar s(export_mat_struct("metadata", names, fields));
  errno = 0;
  if (s.v == nullptr || Mat_VarWrite(mat, s.v, MAT_COMPRESSION_ZLIB) != 0) {
    throw export_write_error(temporary, shown, errno, g_export_matio_message);
  }
}

/// The names of the variables of a MAT file, read back; nullopt when it does not open.
std::optional<std::vector<std::string>> export_mat_variables(const fs::path& file) {
  mat_t* mat = Mat_Open(file.c_str(), MAT_ACC_RDONLY);
  if (mat == nullptr) return std::nullopt;
  std::vector<std::string> names;
  while (matvar_t* v = Mat_VarReadNextInfo(mat)) {
    names.emplace_back(v->name != nullptr ? v->name : "");
    Mat_VarFree(v);
  }
  Mat_Close(mat);
  return names;
}

/// Removes the files on scope exit unless released.
class ExportCleanup {
 public:
  ~ExportCleanup() {
    std::error_code ec;
    for (const fs::path& p : files_) fs::remove(p, ec);
    if (!dir_.empty()) fs::remove(dir_, ec);
  }
  void add(const fs::path& p) { files_.push_back(p); }
  void remove_dir_too(const fs::path& d) { dir_ = d; }
  void release() {
    files_.clear();
    dir_.clear();
  }

 private:
  std::vector<fs::path> files_;
  fs::path dir_;
};

}  // namespace

const char* to_string(SessionExportError::Problem problem) noexcept {
  switch (problem) {
    case ExportProblem::kExists: return "exists";
    case ExportProblem::kCannotWrite: return "cannot write";
    case ExportProblem::kDiskFull: return "disk full";
    case ExportProblem::kTooLarge: return "too large";
  }
  return "unknown";
}

std::vector<ExportMetadataEntry> session_export_metadata(const SessionFileReader& reader) {
  return export_metadata_entries(reader, export_t0_us(reader, reader.events()));
}

std::vector<std::unique_ptr<ExportTable>> session_export_tables(const SessionFileReader& reader) {
  const std::vector<RecordedEvent> events = reader.events();
  const std::optional<std::int64_t> t0_us = export_t0_us(reader, events);
  const ExportUtcClock utc(t0_us);
  const SessionCounts counts = reader.counts();
  std::vector<std::unique_ptr<ExportTable>> t;
  t.push_back(export_metadata_table(export_metadata_entries(reader, t0_us)));
  t.push_back(export_calibration_table(reader));
  t.push_back(export_channels_table(reader));
  if (reader.metadata().estimation) t.push_back(export_noise_table(*reader.metadata().estimation));
  t.push_back(std::make_unique<ExportSamplesTable>(reader, false, t0_us, counts.sets));
  t.push_back(std::make_unique<ExportSamplesTable>(reader, true, t0_us, counts.sets));
  t.push_back(export_events_table(events, utc, reader.metadata().session_clock_zero_ns));
  t.push_back(export_table_states_table(reader, utc));
  if (reader.has_table_polls()) t.push_back(export_table_polls_table(reader, utc));
  t.push_back(export_link_stats_table(reader, utc));
  return t;
}

SessionExportSummary export_session_csv(const SessionFileReader& reader, const fs::path& dir,
                                        const SessionExportOptions& options) {
  export_ignore_sigxfsz();
  if (dir.empty()) {
    throw SessionExportError(ExportProblem::kCannotWrite, "no folder given for the CSV files; give one, e.g. group3-csv");
  }
  const std::string shown = dir.string();
  std::error_code ec;
  ExportCleanup cleanup;
  const fs::file_status st = fs::status(dir, ec);
  if (fs::exists(st)) {
    if (!fs::is_directory(st)) {
      throw SessionExportError(ExportProblem::kCannotWrite,
                               fmt::format("{} exists and is not a folder; give a folder for the CSV files", shown));
    }
    if (!options.force && !fs::is_empty(dir, ec)) {
      throw SessionExportError(ExportProblem::kExists,
                               fmt::format("{} is not empty: an export never mixes its files with others; choose a "
                                           "new or empty folder, or give --force to replace an earlier export in it",
                                           shown));
    }
  } else {
    if (!fs::create_directories(dir, ec) || ec) {
      throw SessionExportError(ExportProblem::kCannotWrite,
                               fmt::format("cannot create the folder {} ({}); choose a folder you can write to", shown,
                                           ec ? ec.message() : std::string("it could not be created")));
    }
    cleanup.remove_dir_too(dir);
  }
  if (::access(dir.c_str(), W_OK | X_OK) != 0) {
    throw SessionExportError(ExportProblem::kCannotWrite,
                             fmt::format("cannot write into the folder {} ({}); choose a folder you can write to",
                                         shown, std::strerror(errno)));
  }
  SessionExportSummary summary;
  summary.notes = export_notes(reader);
  std::vector<std::pair<fs::path, fs::path>> written;  // temporary, final
  for (const std::unique_ptr<ExportTable>& table : session_export_tables(reader)) {
    const fs::path final_path = dir / (table->name() + ".csv");
    const fs::path temporary = export_temporary(final_path);
    fs::remove(temporary, ec);  // a leftover of a killed export of this very process id
    cleanup.add(temporary);
    summary.bytes += export_write_csv(*table, temporary, final_path);
    written.emplace_back(temporary, final_path);
    summary.tables.push_back({table->name(), final_path, table->rows(), table->columns().size()});
  }
  if (options.force) {
    // An earlier export's files of tables this session does not have.
    for (const std::string_view name : kExportTableNames) {
      const fs::path p = dir / (std::string(name) + ".csv");
      const bool ours = std::any_of(written.begin(), written.end(), [&](const auto& w) { return w.second == p; });
      if (!ours) fs::remove(p, ec);
    }
  }
  for (const auto& [temporary, final_path] : written) {
    if (::rename(temporary.c_str(), final_path.c_str()) != 0) {
      throw SessionExportError(ExportProblem::kCannotWrite,
                               fmt::format("cannot rename {} to {} ({}); check the folder's permissions",
                                           temporary.string(), final_path.string(), std::strerror(errno)));
    }
  }
  (void)export_sync(dir, true);
  cleanup.release();
  return summary;
}

SessionExportSummary export_session_mat(const SessionFileReader& reader, const fs::path& file,
                                        const SessionExportOptions& options) {
  export_ignore_sigxfsz();
  const std::string shown = file.string();
  if (file.empty() || !file.has_filename()) {
    throw SessionExportError(ExportProblem::kCannotWrite,
                             fmt::format("'{}': no file name given for the .mat file; give one, e.g. group3.mat", shown));
  }
  std::error_code ec;
  const fs::path dir = file.parent_path().empty() ? fs::path(".") : file.parent_path();
  if (!fs::is_directory(dir, ec)) {
    throw SessionExportError(ExportProblem::kCannotWrite,
                             fmt::format("cannot write {}: the folder '{}' does not exist; create it or choose another "
                                         "path",
                                         shown, dir.string()));
  }
  if (fs::is_directory(file, ec)) {
    throw SessionExportError(ExportProblem::kCannotWrite,
                             fmt::format("cannot write {}: it is a folder; give a file name, e.g. {}", shown,
                                         (file / "group3.mat").string()));
  }
  if (fs::exists(fs::symlink_status(file, ec)) && !options.force) {
    throw SessionExportError(ExportProblem::kExists,
                             fmt::format("{} already exists; choose another name, or give --force to replace it", shown));
  }
  if (::access(dir.c_str(), W_OK | X_OK) != 0) {
    throw SessionExportError(ExportProblem::kCannotWrite,
                             fmt::format("cannot write into the folder {} ({}); choose a folder you can write to",
                                         dir.string(), std::strerror(errno)));
  }
  SessionExportSummary summary;
  summary.notes = export_notes(reader);
  const fs::path temporary = dir / fmt::format(".{}.exporting-{}", file.filename().string(), ::getpid());
  fs::remove(temporary, ec);
  ExportCleanup cleanup;
  cleanup.add(temporary);
  Mat_LogInitFunc("redlab export", export_matio_log);
  g_export_matio_message.clear();
  const std::string header = fmt::format("MATLAB 5.0 MAT-file, redlab export of {}", reader.path().filename().string());
  mat_t* mat = Mat_CreateVer(temporary.c_str(), header.c_str(), MAT_FT_MAT5);
  if (mat == nullptr) throw export_write_error(temporary, file, errno, g_export_matio_message);
  std::vector<std::string> expected;
  try {
    for (const std::unique_ptr<ExportTable>& table : session_export_tables(reader)) {
      if (table->name() == "metadata") continue;  // the struct `metadata` holds one field per key instead
      export_mat_table(mat, *table, temporary, file);
      expected.push_back(table->name());
      summary.tables.push_back({table->name(), file, table->rows(), table->columns().size()});
    }
    const std::vector<ExportMetadataEntry> meta = session_export_metadata(reader);
    export_mat_metadata(mat, meta, temporary, file);
    expected.push_back("metadata");
    summary.tables.push_back({"metadata", file, 1, meta.size()});
  } catch (...) {
    Mat_Close(mat);
    throw;
  }
  errno = 0;
  if (Mat_Close(mat) != 0) throw export_write_error(temporary, file, errno, g_export_matio_message);
  // matio does not report every failed write: the file read back must hold every variable.
  const std::optional<std::vector<std::string>> found = export_mat_variables(temporary);
  if (!found || *found != expected) {
    throw export_write_error(temporary, file, EIO, "the file read back does not hold every table");
  }
  if (!export_sync(temporary, false)) throw export_write_error(temporary, file, errno, {});
  if (options.force) {
    if (::rename(temporary.c_str(), file.c_str()) != 0) throw export_write_error(temporary, file, errno, {});
  } else {
    // link() never replaces a file that appeared meanwhile.
    if (::link(temporary.c_str(), file.c_str()) != 0) {
      const int err = errno;
      if (err == EEXIST) {
        throw SessionExportError(ExportProblem::kExists, fmt::format("{} appeared while it was being written; choose "
                                                                     "another name",
                                                                     shown));
      }
      if (::rename(temporary.c_str(), file.c_str()) != 0) throw export_write_error(temporary, file, errno, {});
    }
    ::unlink(temporary.c_str());
  }
  (void)export_sync(dir, true);
  cleanup.release();
  summary.bytes = fs::file_size(file, ec);
  return summary;
}

}  // namespace redlab::rig
