// The session file (rig/session_file.hpp, rig/docs/session-file.md): every field of every row
// reads back bit for bit (sets at the limits of their types, events of every kind with their FDI
// fields, table states, link counters, metadata, calibration, channels); the file is SQLite in WAL
// mode with its schema version and application id; an existing file is never overwritten unless
// asked; a full disk (RLIMIT_FSIZE in a forked child) fails the batch and keeps the committed
// ones; and every file that is not a readable session is refused with a message naming it, never
// a crash.
#include <gtest/gtest.h>

#include <signal.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_setup.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using Problem = SessionFileError::Problem;

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab_sf_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in: " << text;
}

/// The simulated rig's configuration: its block and nominal conversion give the channels.
const SessionConfig& config() {
  static const SessionConfig c = simulated_session_config(SimBenchOptions{});
  return c;
}

SessionMetadata metadata() {
  SessionMetadata m;
  m.lab = "Lab 2: noise";
  m.group = "3";
  m.operator_name = "Ana Petrova";
  m.rig = "simulated rig";
  m.block = config().pipeline.block.name();
  m.channels = config().pipeline.block.channel_count();
  m.software = "redlab 0.1.0";
  m.seed = 18'446'744'073'709'551'615ULL;  // the largest seed: stored as the same 64 bits
  m.rate_Hz = 1.0 / 3.0;
  m.source = "simulated rig";
  m.start_utc = "2026-03-01T14:05:09Z";
  m.session_clock_zero_ns = -123'456'789'012LL;
  m.command_line = "redlab record --out 'a b.sqlite'";
  return m;
}

SessionCalibration nominal() {
  SessionCalibration c;
  c.description = "nominal datasheet conversion (no calibration file): nominal conversion";
  return c;
}

/// Writes a session of `sets` with the given batches; the writer is closed when it returns.
void write_session(const fs::path& path, const std::vector<daq::RawSample>& sets, std::size_t per_batch,
                   const SessionFileWriter::Options& o = {}) {
  const std::vector<SessionChannel> channels = session_channels(config());
  SessionFileWriter w(path, metadata(), nominal(), channels, o);
  for (std::size_t i = 0; i < sets.size(); i += per_batch) {
    const std::size_t n = std::min(per_batch, sets.size() - i);
    w.add_sets(std::span<const daq::RawSample>(sets).subspan(i, n));
    w.commit();
  }
  w.finish();
}

/// Sets at the limits of every field, then random ones; seq wraps from 2³² − 1 to 0.
std::vector<daq::RawSample> extreme_sets(int n) {
  std::vector<daq::RawSample> v;
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<std::int32_t> counts(std::numeric_limits<std::int32_t>::min(),
                                                     std::numeric_limits<std::int32_t>::max());
  for (int k = 0; k < n; ++k) {
    daq::RawSample x;
    x.seq = 0xFFFF'FFFDU + static_cast<std::uint32_t>(k);
    x.channel_count = 8;
    switch (k) {
      case 0:
        x.device_time_us = std::numeric_limits<std::uint64_t>::max();
        x.host_time_ns = std::numeric_limits<std::int64_t>::min();
        x.status = 0xFFFF;
        x.temperature_cC = std::numeric_limits<std::int16_t>::min();
        std::fill_n(x.counts.begin(), 8, std::numeric_limits<std::int32_t>::min());
        break;
      case 1:
        x.device_time_us = 1ULL << 63;
        x.host_time_ns = std::numeric_limits<std::int64_t>::max();
        x.status = 0;
        x.temperature_cC = std::numeric_limits<std::int16_t>::max();
        std::fill_n(x.counts.begin(), 8, std::numeric_limits<std::int32_t>::max());
        break;
      default:
        x.device_time_us = 1'000'000ULL + static_cast<std::uint64_t>(k) * 1000ULL;
        x.host_time_ns = 5'000'000'000LL + k * 1'000'000LL;
        x.status = static_cast<std::uint16_t>(k & 0xF);
        x.temperature_cC = static_cast<std::int16_t>(2150 - k);
        for (int c = 0; c < 8; ++c) x.counts[static_cast<std::size_t>(c)] = counts(rng);
    }
    v.push_back(x);
  }
  return v;
}

void expect_same_set(const daq::RawSample& a, const daq::RawSample& b, std::size_t i) {
  EXPECT_EQ(a.seq, b.seq) << "set " << i;
  EXPECT_EQ(a.device_time_us, b.device_time_us) << "set " << i;
  EXPECT_EQ(a.host_time_ns, b.host_time_ns) << "set " << i;
  EXPECT_EQ(a.status, b.status) << "set " << i;
  EXPECT_EQ(a.temperature_cC, b.temperature_cC) << "set " << i;
  EXPECT_EQ(a.channel_count, b.channel_count) << "set " << i;
  EXPECT_EQ(a.counts, b.counts) << "set " << i;
}

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

/// The problem and message opening `path` gives; kDamaged with "opened" when it opens.
std::pair<Problem, std::string> refusal(const fs::path& path) {
  try {
    const SessionFileReader r(path);
  } catch (const SessionFileError& e) {
    return {e.problem(), e.what()};
  }
  return {Problem::kDamaged, "opened"};
}

/// Runs `sql` on `path` with the plain SQLite library, as another program would.
void sqlite_exec(const fs::path& path, const std::string& sql) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  char* err = nullptr;
  EXPECT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
  sqlite3_free(err);
  sqlite3_close(db);
}

TEST(SessionFile, RoundTripKeepsEveryFieldOfEveryRowBitForBit) {
  const fs::path dir = temp_dir("round_trip");
  const fs::path path = dir / "s.sqlite";
  const std::vector<daq::RawSample> sets = extreme_sets(500);
  const std::vector<SessionChannel> channels = session_channels(config());
  SessionCalibration cal;
  cal.source = SessionCalibration::Source::kFile;
  cal.path = "cal/group3.toml";
  cal.description = "calibration file cal/group3.toml (…)";
  cal.file_text = "format = \"redlab calibration\"\n# ünïcode and a NUL-free text of any length\n";

  std::vector<RecordedEvent> events;
  for (int k = 0; k <= static_cast<int>(RecordedEventKind::kRecorder); ++k) {
    RecordedEvent e;
    e.t_s = 0.1 * k + 1e-12;
    e.kind = static_cast<RecordedEventKind>(k);
    e.source = "source " + std::to_string(k);
    e.text = "text with 'quotes', \"double\" and a newline\n" + std::to_string(k);
    if (k < static_cast<int>(RecordedEventKind::kNote)) {
      e.session_seq = static_cast<std::uint64_t>(k) + 1;
      e.command_id = static_cast<std::uint64_t>(k) * 7;
      e.status = k == 0 ? CommandStatus::kRefused : CommandStatus::kOk;
    }
    if (e.kind == RecordedEventKind::kFdi) {
      FdiEvent f;
      f.kind = FdiEvent::Kind::kIsolated;
      f.time_ns = 987'654'321'012LL;
      f.sensor = 2;
      f.samples_in_alarm = 9;
      f.statistic = 41.123456789012345;
      f.threshold = std::numeric_limits<double>::infinity();
      f.glr_best = 1e-300;
      f.glr_second = -0.0;
      f.mask = estimators::ChannelMask(0b1100'1111U);
      e.fdi = f;
    }
    events.push_back(e);
  }
  RecordedTableState ts;
  ts.t_s = 2.5;
  ts.polls = 17;
  ts.connected = true;
  ts.have_status = true;
  ts.status.target = {0.17453292519943295, -1.5707963267948966};
  ts.status.actual = {0.1745, -1.5707};
  ts.status.rate = {0.001, -0.002};
  ts.status.in_position = true;
  ts.status.homed = true;
  ts.status.estop = true;
  ts.status.fault = TableFault::kStall;
  ts.status.fault_axis = TableAxis::kPitch;
  RecordedTableState unknown;
  unknown.t_s = 0.05;
  RecordedLinkStats ls;
  ls.t_s = 1.0;
  std::uint64_t v = 1;
  for (const LinkCounterField& f : kLinkCounterFields) ls.link.*f.member = (v *= 3);
  ls.tap_dropped = 4;
  ls.max_queue_depth = 16'384;
  {
    SessionFileWriter w(path, metadata(), cal, channels);
    w.add_sets(std::span(sets).first(100));
    for (const RecordedEvent& e : events) w.add_event(e);
    w.add_table_state(unknown);
    w.commit();
    w.add_sets(std::span(sets).subspan(100));
    w.add_table_state(ts);
    w.add_link_stats(ls);
    w.set_metadata("end_utc", "2026-03-01T14:06:09Z");
    w.commit();
    EXPECT_EQ(w.batches(), 2U);
    EXPECT_EQ(w.committed().sets, sets.size());
    w.finish();
  }
  const SessionFileReader r(path);
  EXPECT_EQ(r.schema_version(), kSessionSchemaVersion);
  const SessionMetadata m = metadata();
  EXPECT_EQ(r.metadata().lab, m.lab);
  EXPECT_EQ(r.metadata().group, m.group);
  EXPECT_EQ(r.metadata().operator_name, m.operator_name);
  EXPECT_EQ(r.metadata().block, m.block);
  EXPECT_EQ(r.metadata().channels, 8);
  EXPECT_EQ(r.metadata().seed, m.seed);
  EXPECT_TRUE(same_bits(r.metadata().rate_Hz, m.rate_Hz));
  EXPECT_EQ(r.metadata().session_clock_zero_ns, m.session_clock_zero_ns);
  EXPECT_EQ(r.metadata().command_line, m.command_line);
  EXPECT_EQ(r.metadata().end_utc, "2026-03-01T14:06:09Z");
  EXPECT_TRUE(r.closed());
  ASSERT_EQ(r.calibrations().size(), 1U);
  EXPECT_EQ(r.calibrations()[0].source, SessionCalibration::Source::kFile);
  EXPECT_EQ(r.calibrations()[0].path, cal.path);
  EXPECT_EQ(r.calibrations()[0].file_text, cal.file_text);
  ASSERT_EQ(r.channels().size(), channels.size());
  for (std::size_t i = 0; i < channels.size(); ++i) {
    EXPECT_EQ(r.channels()[i].label, channels[i].label);
    EXPECT_EQ(r.channels()[i].sensor_name, channels[i].sensor_name);
    EXPECT_TRUE(same_bits(r.channels()[i].conversion.scale_mps2_per_count, channels[i].conversion.scale_mps2_per_count));
    EXPECT_TRUE(same_bits(r.channels()[i].conversion.offset_counts, channels[i].conversion.offset_counts));
    EXPECT_TRUE(same_bits(r.channels()[i].axis_inB.z(), channels[i].axis_inB.z()));
  }

  // Sets, in chunks as replay reads them.
  std::vector<daq::RawSample> back;
  std::uint64_t row = 0;
  for (;;) {
    const std::uint64_t last = r.read_sets(row, 77, back);
    if (last == row) break;
    row = last;
  }
  ASSERT_EQ(back.size(), sets.size());
  for (std::size_t i = 0; i < sets.size(); ++i) expect_same_set(back[i], sets[i], i);
  const SetSpan span = r.set_span();
  EXPECT_EQ(span.first_seq, 0xFFFF'FFFDU);
  EXPECT_EQ(span.last_seq, sets.back().seq);
  EXPECT_EQ(span.seq_breaks, 0U) << "2³² − 1 → 0 is the next sequence number";

  const std::vector<RecordedEvent> ev = r.events();
  ASSERT_EQ(ev.size(), events.size());
  for (std::size_t i = 0; i < ev.size(); ++i) {
    EXPECT_TRUE(same_bits(ev[i].t_s, events[i].t_s)) << i;
    EXPECT_EQ(ev[i].kind, events[i].kind) << i;
    EXPECT_EQ(ev[i].source, events[i].source) << i;
    EXPECT_EQ(ev[i].text, events[i].text) << i;
    EXPECT_EQ(ev[i].session_seq, events[i].session_seq) << i;
    EXPECT_EQ(ev[i].command_id, events[i].command_id) << i;
    EXPECT_EQ(ev[i].status, events[i].status) << i;
    ASSERT_EQ(ev[i].fdi.has_value(), events[i].fdi.has_value()) << i;
    if (ev[i].fdi) {
      const FdiEvent& a = *ev[i].fdi;
      const FdiEvent& b = *events[i].fdi;
      EXPECT_EQ(a.kind, b.kind);
      EXPECT_EQ(a.time_ns, b.time_ns);
      EXPECT_EQ(a.sensor, b.sensor);
      EXPECT_EQ(a.samples_in_alarm, b.samples_in_alarm);
      EXPECT_TRUE(same_bits(a.statistic, b.statistic));
      EXPECT_TRUE(same_bits(a.threshold, b.threshold));
      EXPECT_TRUE(same_bits(a.glr_best, b.glr_best));
      // SQLite stores a REAL without a fraction as an integer: −0 reads back as +0 (equal, sign lost).
      EXPECT_EQ(a.glr_second, b.glr_second);
      EXPECT_EQ(a.mask, b.mask);
    }
  }
  const std::vector<RecordedTableState> tb = r.table_states();
  ASSERT_EQ(tb.size(), 2U);
  EXPECT_FALSE(tb[0].have_status);
  EXPECT_FALSE(tb[0].connected);
  const TableStatus& s = tb[1].status;
  EXPECT_EQ(tb[1].polls, 17U);
  EXPECT_TRUE(same_bits(s.target.roll_rad, ts.status.target.roll_rad));
  EXPECT_TRUE(same_bits(s.target.pitch_rad, ts.status.target.pitch_rad));
  EXPECT_TRUE(same_bits(s.actual.pitch_rad, ts.status.actual.pitch_rad));
  EXPECT_TRUE(same_bits(s.rate.pitch_rad_s, ts.status.rate.pitch_rad_s));
  EXPECT_TRUE(s.in_position && s.homed && s.estop && !s.moving && !s.homing);
  EXPECT_EQ(s.fault, TableFault::kStall);
  EXPECT_EQ(s.fault_axis, TableAxis::kPitch);
  const std::vector<RecordedLinkStats> lk = r.link_stats();
  ASSERT_EQ(lk.size(), 1U);
  for (const LinkCounterField& f : kLinkCounterFields) EXPECT_EQ(lk[0].link.*f.member, ls.link.*f.member) << f.name;
  EXPECT_EQ(lk[0].tap_dropped, 4U);
  EXPECT_EQ(lk[0].max_queue_depth, 16'384U);
  const SessionCounts n = r.counts();
  EXPECT_EQ(n.sets, sets.size());
  EXPECT_EQ(n.events, events.size());
  EXPECT_EQ(n.table_states, 2U);
  EXPECT_EQ(n.link_stats, 1U);
  EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"});
}

TEST(SessionFile, IsWrittenInWalModeAndClosedAsOneFileWithItsSchemaVersionAndApplicationId) {
  const fs::path dir = temp_dir("pragmas");
  const fs::path path = dir / "s.sqlite";
  {
    const std::vector<SessionChannel> channels = session_channels(config());
    SessionFileWriter w(path, metadata(), nominal(), channels);
    w.add_sets(extreme_sets(10));
    w.commit();
    sqlite3* live = nullptr;
    ASSERT_EQ(sqlite3_open_v2(path.c_str(), &live, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
    sqlite3_stmt* q = nullptr;
    ASSERT_EQ(sqlite3_prepare_v2(live, "PRAGMA journal_mode", -1, &q, nullptr), SQLITE_OK);
    ASSERT_EQ(sqlite3_step(q), SQLITE_ROW);
    EXPECT_STREQ(reinterpret_cast<const char*>(sqlite3_column_text(q, 0)), "wal") << "while it is written";
    sqlite3_finalize(q);
    sqlite3_close(live);
    w.finish();
  }
  EXPECT_FALSE(fs::exists(path.string() + "-wal")) << "a closed file is one file to hand in";
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  const auto text = [&](const char* sql) {
    sqlite3_stmt* s = nullptr;
    EXPECT_EQ(sqlite3_prepare_v2(db, sql, -1, &s, nullptr), SQLITE_OK) << sql;
    std::string v;
    if (sqlite3_step(s) == SQLITE_ROW) v = reinterpret_cast<const char*>(sqlite3_column_text(s, 0));
    sqlite3_finalize(s);
    return v;
  };
  EXPECT_EQ(text("PRAGMA journal_mode"), "delete") << "once closed: reading it leaves nothing beside it";
  EXPECT_EQ(text("PRAGMA user_version"), std::to_string(kSessionSchemaVersion));
  EXPECT_EQ(text("PRAGMA application_id"), std::to_string(kSessionApplicationId));
  EXPECT_EQ(text("SELECT value FROM metadata WHERE key = 'format'"), kSessionFormat);
  EXPECT_EQ(text("SELECT count(*) FROM samples"), "10");
  EXPECT_EQ(text("SELECT group_concat(name) FROM pragma_table_info('samples')"),
            "id,seq,device_time_us,host_time_ns,status,temperature_cC,channel_count,c0,c1,c2,c3,c4,c5,c6,c7");
  sqlite3_close(db);
  // No temporary file of the creation is left beside it.
  int entries = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++entries;
    EXPECT_EQ(e.path().filename(), "s.sqlite");
  }
  EXPECT_EQ(entries, 1);
}

TEST(SessionFile, AnExistingFileIsNeverOverwrittenUnlessAsked) {
  const fs::path dir = temp_dir("exists");
  const fs::path path = dir / "g3.sqlite";
  write_session(path, extreme_sets(20), 20);
  try {
    write_session(path, extreme_sets(5), 5);
    ADD_FAILURE() << "an existing file was overwritten";
  } catch (const SessionFileError& e) {
    EXPECT_EQ(e.problem(), Problem::kExists);
    expect_has(e.what(), path.string());
    expect_has(e.what(), "never overwritten");
    expect_has(e.what(), "--force");
  }
  EXPECT_EQ(SessionFileReader(path).counts().sets, 20U) << "the recording is untouched";
  SessionFileWriter::Options o;
  o.overwrite = true;
  write_session(path, extreme_sets(5), 5, o);
  EXPECT_EQ(SessionFileReader(path).counts().sets, 5U);
  // A log left beside a name (a killed recording whose file was moved away) would be replayed
  // into a new file of that name: it counts as an existing file too.
  const fs::path orphan = dir / "orphan.sqlite";
  std::ofstream(orphan.string() + "-wal") << "log";
  try {
    write_session(orphan, extreme_sets(5), 5);
    ADD_FAILURE() << "a stale -wal was ignored";
  } catch (const SessionFileError& e) {
    EXPECT_EQ(e.problem(), Problem::kExists);
    expect_has(e.what(), "orphan.sqlite-wal");
  }
}

TEST(SessionFile, AFileThatCannotBeCreatedIsRefusedNamingTheFolder) {
  const fs::path dir = temp_dir("no_folder");
  try {
    write_session(dir / "missing" / "s.sqlite", extreme_sets(1), 1);
    ADD_FAILURE() << "created in a missing folder";
  } catch (const SessionFileError& e) {
    EXPECT_EQ(e.problem(), Problem::kCannotCreate);
    expect_has(e.what(), "does not exist");
  }
  daq::RawSample wrong = extreme_sets(1)[0];
  wrong.channel_count = 6;
  const std::vector<SessionChannel> channels = session_channels(config());
  SessionFileWriter w(dir / "w.sqlite", metadata(), nominal(), channels);
  EXPECT_THROW(w.add_sets(std::span(&wrong, 1)), std::invalid_argument);
}

TEST(SessionFile, AFullDiskFailsTheBatchAndKeepsEveryCommittedOne) {
  const fs::path dir = temp_dir("full");
  const fs::path path = dir / "s.sqlite";
  int pipe_fd[2];
  ASSERT_EQ(::pipe(pipe_fd), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    // A 96 KiB file-size limit: the creation fits, the log fills within a few batches.
    ::close(pipe_fd[0]);
    ::signal(SIGXFSZ, SIG_IGN);
    const rlimit limit{96 * 1024, 96 * 1024};
    ::setrlimit(RLIMIT_FSIZE, &limit);
    std::uint64_t committed = 0;
    int code = 1;
    std::string message;
    try {
      const std::vector<SessionChannel> channels = session_channels(config());
      SessionFileWriter w(path, metadata(), nominal(), channels);
      std::vector<daq::RawSample> batch = extreme_sets(200);
      for (int b = 0; b < 1000; ++b) {
        for (daq::RawSample& x : batch) x.seq += 200U;
        w.add_sets(batch);
        w.commit();
        committed = w.committed().sets;
      }
    } catch (const SessionFileError& e) {
      code = e.problem() == Problem::kDiskFull ? 0 : 2;
      message = e.what();
    }
    const std::string report = std::to_string(committed) + "\n" + message;
    (void)!::write(pipe_fd[1], report.data(), report.size());
    ::_exit(code);
  }
  ::close(pipe_fd[1]);
  std::string report;
  char buf[512];
  ssize_t got = 0;
  while ((got = ::read(pipe_fd[0], buf, sizeof buf)) > 0) report.append(buf, static_cast<std::size_t>(got));
  ::close(pipe_fd[0]);
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status)) << "the child died (SIGXFSZ?): " << report;
  EXPECT_EQ(WEXITSTATUS(status), 0) << report;
  const std::uint64_t committed = std::stoull(report.substr(0, report.find('\n')));
  const std::string message = report.substr(report.find('\n') + 1);
  std::printf("[ figures  ] %llu sets committed under a 96 KiB limit; message: %s\n",
              static_cast<unsigned long long>(committed), message.c_str());
  expect_has(message, "disk full writing " + path.string());
  expect_has(message, "File too large");
  EXPECT_GT(committed, 0U);
  const SessionFileReader r(path);
  EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"});
  EXPECT_EQ(r.counts().sets, committed) << "every committed batch, nothing of the failed one";
  EXPECT_EQ(r.set_span().seq_breaks, 0U);
  EXPECT_FALSE(r.closed());
}

TEST(SessionFile, WhatIsNotAReadableSessionIsRefusedNamingTheFileNeverACrash) {
  const fs::path dir = temp_dir("refusals");
  {
    const auto [p, m] = refusal(dir / "nothing.sqlite");
    EXPECT_EQ(p, Problem::kNotFound);
    expect_has(m, "no such file");
  }
  {
    const auto [p, m] = refusal(dir);
    EXPECT_EQ(p, Problem::kNotFound);
    expect_has(m, "is a folder");
    expect_has(m, "redlab session list");
  }
  const fs::path text = dir / "notes.sqlite";
  std::ofstream(text) << "group 3, lab 2: the table stuck at 40 degrees\n";
  {
    const auto [p, m] = refusal(text);
    EXPECT_EQ(p, Problem::kNotSqlite);
    expect_has(m, text.string());
    expect_has(m, "not an SQLite database");
  }
  const fs::path empty = dir / "empty.sqlite";
  std::ofstream{empty};
  EXPECT_EQ(refusal(empty).first, Problem::kNotSqlite) << "SQLite would take an empty file for an empty database";

  const fs::path other = dir / "photos.db";
  sqlite_exec(other, "CREATE TABLE albums (id INTEGER PRIMARY KEY, name TEXT); INSERT INTO albums (name) VALUES ('x');");
  {
    const auto [p, m] = refusal(other);
    EXPECT_EQ(p, Problem::kNotSession);
    expect_has(m, other.string());
    expect_has(m, "another program");
    expect_has(m, "albums");
  }
  const fs::path newer = dir / "newer.sqlite";
  write_session(newer, extreme_sets(3), 3);
  sqlite_exec(newer, "PRAGMA user_version = 2;");
  {
    const auto [p, m] = refusal(newer);
    EXPECT_EQ(p, Problem::kNewerSchema);
    expect_has(m, newer.string());
    expect_has(m, "schema version 2");
    expect_has(m, "newer redlab");
    expect_has(m, "redlab 0.1.0");
  }
  const fs::path dropped = dir / "dropped.sqlite";
  write_session(dropped, extreme_sets(3), 3);
  sqlite_exec(dropped, "DROP TABLE events;");
  {
    const auto [p, m] = refusal(dropped);
    EXPECT_EQ(p, Problem::kDamaged);
    expect_has(m, "lacks the table 'events'");
  }
  // Damage of every kind: the real header then garbage, a file cut short, bytes flipped at random.
  const fs::path good = dir / "good.sqlite";
  write_session(good, extreme_sets(2000), 500);
  std::string bytes;
  {
    std::ifstream in(good, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  ASSERT_GT(bytes.size(), 8192U);
  std::mt19937 rng(11);
  int refused = 0;
  int opened = 0;
  for (int k = 0; k < 40; ++k) {
    std::string damaged = bytes;
    if (k % 4 == 0) {
      damaged.resize(100 + rng() % (bytes.size() - 100));
    } else if (k % 4 == 1) {
      for (std::size_t i = 100; i < damaged.size(); ++i) damaged[i] = static_cast<char>(rng());
    } else {
      for (int f = 0; f < 1 + k; ++f) damaged[100 + rng() % (damaged.size() - 100)] ^= static_cast<char>(1 + rng() % 255);
    }
    const fs::path bad = dir / ("bad" + std::to_string(k) + ".sqlite");
    std::ofstream(bad, std::ios::binary) << damaged;
    try {
      const SessionFileReader r(bad);
      ++opened;
      // Whatever opens must read without crashing: either the rows or a SessionFileError.
      try {
        (void)r.counts();
        std::vector<daq::RawSample> sets;
        (void)r.read_sets(0, 10'000, sets);
        (void)r.events();
        (void)r.set_span();
      } catch (const SessionFileError& e) {
        EXPECT_EQ(e.problem(), Problem::kDamaged) << e.what();
        expect_has(e.what(), bad.string());
      }
      (void)r.integrity_check();
    } catch (const SessionFileError& e) {
      ++refused;
      expect_has(e.what(), bad.string());
    }
  }
  std::printf("[ figures  ] 40 damaged files: %d refused at open, %d opened and read without a crash\n", refused,
              opened);
  EXPECT_GT(refused, 0);
}

}  // namespace
}  // namespace redlab::rig
